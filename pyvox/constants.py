"""Tolerances and numeric constants in one place (mirrors ``pv/common.h``)."""
import os as _os

#: Degenerate clamp of a fitted lobe: projected areas s_k >= SGGX_EPS * max s
#: (eigenvalue ratio >= 1e-6, so det S >= 1e-12 and D stays finite in float32).
SGGX_EPS = 1e-3
#: Smallest roughness accepted by ``from_normal`` / ``from_tangent``: the fit's eigenvalue
#: ratio (1e-6); smaller ones make float32 lobes indefinite (see ``pv/common.h``).
SGGX_MIN_ROUGHNESS = SGGX_EPS
#: Float32 agreement expected between the OpenCL kernels, the C extension and numpy.
FLOAT32_RTOL = 2e-5
#: Threads of the host-side C helpers (bindings/: the merge, the span table, grid
#: coordinates, bounds); their results do not depend on the count.
HOST_THREADS = max(1, min(8, _os.cpu_count() or 1))
