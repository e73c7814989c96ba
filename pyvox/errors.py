"""Exceptions raised by pyvox."""


class PyvoxError(Exception):
    """Base class of pyvox's own errors."""


class DeviceError(PyvoxError, RuntimeError):
    """No usable OpenCL device, or the requested one does not exist."""


class BuildError(PyvoxError, RuntimeError):
    """An OpenCL program failed to build; the message carries the compiler log."""
