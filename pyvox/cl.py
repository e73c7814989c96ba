"""OpenCL device layer: discovery, selection and program building.

This is the only module that creates OpenCL contexts or builds programs; every other
module asks it for a context, a queue or a kernel. Kernels are the package's ``.cl``
files (``pyvox.clkernels``), built with ``-I`` on the shared headers (``pv/*.h``), and
memoized per context and sorted build options.
"""
import functools
import importlib.resources
import os
import threading

from .errors import BuildError, DeviceError

_LOCK = threading.Lock()


def _cl():
    try:
        import pyopencl
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise DeviceError(
            "pyopencl is not installed; `pip install pyopencl pocl-binary-distribution` "
            "gives a CPU OpenCL device (PoCL)") from exc
    return pyopencl


def kernel_dir():
    """Folder holding the package's ``.cl`` files (``include/pv`` below it).

    Installed, they are the package data ``pyvox.clkernels``; in a source checkout that
    is not installed, the repository's ``clkernels/`` beside the package.
    """
    try:
        return str(importlib.resources.files("pyvox.clkernels"))
    except ModuleNotFoundError:
        here = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "clkernels")
        if os.path.isdir(here):
            return here
        raise


def include_dir():
    return os.path.join(kernel_dir(), "include")


# ---------------------------------------------------------------------------------------
# Discovery and selection
# ---------------------------------------------------------------------------------------

def _all_devices():
    cl = _cl()
    try:
        platforms = cl.get_platforms()
    except cl.Error as exc:
        raise DeviceError(
            "no OpenCL platform found (%s). Install a vendor driver or the PoCL CPU "
            "device: `pip install pocl-binary-distribution`" % exc) from exc
    out = []
    for p in platforms:
        try:
            devs = p.get_devices()
        except cl.Error:
            continue
        out.extend(devs)
    return out


def _describe(index, d):
    cl = _cl()
    return {
        "index": index,
        "platform": d.platform.name.strip(),
        "name": d.name.strip(),
        "type": cl.device_type.to_string(d.type),
        "compute_units": int(d.max_compute_units),
        "global_mem_bytes": int(d.global_mem_size),
        "max_alloc_bytes": int(d.max_mem_alloc_size),
        "opencl_version": d.version.strip(),
        "driver_version": d.driver_version.strip(),
    }


def devices():
    """List the OpenCL devices pyvox can use, PoCL's CPU device included.

    Returns
    -------
    list of dict
        One per device: ``index``, ``platform``, ``name``, ``type`` (``"CPU"``, ``"GPU"``,
        ...), ``compute_units``, ``global_mem_bytes``, ``max_alloc_bytes``,
        ``opencl_version``, ``driver_version``.
    """
    return [_describe(i, d) for i, d in enumerate(_all_devices())]


def _matches(desc, spec):
    spec = spec.strip().lower()
    if spec.isdigit():
        return desc["index"] == int(spec)
    if spec in ("cpu", "gpu", "accelerator"):
        return spec.upper() in desc["type"].upper()
    hay = [desc["name"].lower(), desc["platform"].lower()]
    if "portable computing language" in hay[1]:
        hay.append("pocl")  # PoCL's platform name does not contain its usual short name
    return any(spec in h for h in hay)


def select_device(device=None):
    """Pick a device: the argument, else ``PYVOX_DEVICE``, else a GPU, else a CPU.

    Parameters
    ----------
    device : None, int, str or pyopencl.Device
        An index into :func:`devices`, ``"cpu"``/``"gpu"``, or a case-insensitive part of
        the device or platform name (``"pocl"``, ``"nvidia"``).

    Raises
    ------
    DeviceError
        When nothing matches; the message lists the devices that exist.
    """
    cl = _cl()
    if isinstance(device, cl.Device):
        return device
    devs = _all_devices()
    if not devs:
        raise DeviceError("no OpenCL device found; install a driver or "
                          "`pip install pocl-binary-distribution`")
    descs = [_describe(i, d) for i, d in enumerate(devs)]
    spec = device if device is not None else os.environ.get("PYVOX_DEVICE")
    if spec is not None and str(spec).strip() != "":
        hits = [d for d, s in zip(devs, descs) if _matches(s, str(spec))]
        if not hits:
            listing = "; ".join("%d: %s (%s, %s)" % (s["index"], s["name"], s["platform"],
                                                     s["type"]) for s in descs)
            source = "device" if device is not None else "PYVOX_DEVICE"
            raise DeviceError("%s=%r matches no OpenCL device. Available: %s"
                              % (source, spec, listing))
        return hits[0]
    gpus = [d for d, s in zip(devs, descs) if "GPU" in s["type"]]
    return (gpus or devs)[0]


@functools.lru_cache(maxsize=None)
def _context_for(device):
    cl = _cl()
    return cl.Context([device])


def context(device=None):
    """The (memoized) context of the selected device."""
    return _context_for(select_device(device))


def queue(device=None, out_of_order=False, profiling=False):
    """A new command queue on ``context(device)``."""
    cl = _cl()
    ctx = context(device)
    props = 0
    if out_of_order:
        props |= cl.command_queue_properties.OUT_OF_ORDER_EXEC_MODE_ENABLE
    if profiling:
        props |= cl.command_queue_properties.PROFILING_ENABLE
    return cl.CommandQueue(ctx, properties=props)


# ---------------------------------------------------------------------------------------
# Program building
# ---------------------------------------------------------------------------------------

_PROGRAMS = {}


def build_program(ctx, name, options=()):
    """Build ``clkernels/<name>.cl`` for ``ctx``, memoized on (context, name, options).

    ``options`` are extra compiler flags (``"-DFOO=1"``); they are sorted so the memo key
    and pyopencl's on-disk binary cache key do not depend on their order.

    Raises
    ------
    BuildError
        With the file name and the compiler log when the build fails.
    """
    opts = tuple(sorted(str(o) for o in options))
    key = (ctx.int_ptr, name, opts)
    with _LOCK:
        prg = _PROGRAMS.get(key)
        if prg is not None:
            return prg
    path = os.path.join(kernel_dir(), name + ".cl")
    try:
        with open(path, "r", encoding="utf-8") as f:
            src = f.read()
    except OSError as exc:
        raise BuildError("OpenCL source %s not found in %s" % (name + ".cl", kernel_dir())) from exc
    prg = build_source(ctx, src, path, opts)
    with _LOCK:
        _PROGRAMS[key] = prg
    return prg


#: (file, options, description, was_cached, seconds) of every build in this process.
BUILD_LOG = []


def build_source(ctx, src, filename, options=()):
    """Build OpenCL source ``src`` with the shared include path; not memoized.

    Raises
    ------
    BuildError
        Naming ``filename`` and carrying the compiler log.
    """
    cl = _cl()
    full = ["-I", include_dir(), "-cl-std=CL1.2"] + list(options)
    try:
        prg = cl.Program(ctx, src).build(options=full)
    except cl.RuntimeError as exc:
        raise BuildError("building %s failed:\n%s" % (filename, exc)) from exc
    info = getattr(prg, "_build_duration_info", None) or ("", False, float("nan"))
    BUILD_LOG.append((filename, tuple(options)) + tuple(info))
    return prg


_KERNELS = {}


def kernel(ctx, program, name, options=()):
    """The kernel ``name`` of ``clkernels/<program>.cl``, built on first use and memoized.

    One kernel object per (context, program, options, name): pyopencl creates a new
    kernel on every attribute access, which costs a compiler-side lookup each time.
    Kernel objects carry their arguments, so callers that run from several host threads
    must take their own (``pyopencl.Kernel(build_program(...), name)``).
    """
    cl = _cl()
    opts = tuple(sorted(str(o) for o in options))
    key = (ctx.int_ptr, program, opts, name)
    knl = _KERNELS.get(key)
    if knl is None:
        knl = cl.Kernel(build_program(ctx, program, opts), name)
        with _LOCK:
            _KERNELS[key] = knl
    return knl
