"""Plain-numpy oracles of the kernel stages, with the kernels' signatures, for tests.

Slow on purpose: each is a direct transcription of the math in DESIGN.md, so that a test
comparing a kernel against it checks the kernel, not a second copy of its tricks.
"""
