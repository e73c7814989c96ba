"""The C extension's batch entry points (``pyvox._ext``), validated here.

These call the C build of the shared headers ``pv/*.h`` on numpy arrays; the tests use
them to check that C, OpenCL and numpy agree. Inputs are float32 (uint32 for keys,
counters and offsets), first axis the batch.
"""
import numpy as np

try:
    from . import _ext
except ImportError as exc:  # pragma: no cover - only when run from an unbuilt tree
    _ext = None
    _EXT_ERROR = exc


def ext():
    """The compiled module, or an ImportError that says how to build it."""
    if _ext is None:
        raise ImportError("pyvox's C extension is not built (%s); install the package with "
                          "`pip install .`" % _EXT_ERROR)
    return _ext


def _f32(a, shape_tail, name, n=None):
    a = np.ascontiguousarray(a, dtype=np.float32)
    if a.shape[1:] != tuple(shape_tail) or (n is not None and a.shape[0] != n):
        raise ValueError("%s must have shape (%s, %s), got %s" % (
            name, "n" if n is None else n, ", ".join(map(str, shape_tail)), a.shape))
    return a


def _u32(a, shape_tail, name, n):
    a = np.ascontiguousarray(a, dtype=np.uint32)
    if a.shape != (n,) + tuple(shape_tail):
        raise ValueError("%s must have shape %s, got %s" % (name, (n,) + tuple(shape_tail), a.shape))
    return a


def philox4x32(counter, key):
    """Philox-4x32-10 of ``pv/rng.h``: (n, 4) uint32 counters, (n, 2) uint32 keys."""
    c = np.ascontiguousarray(counter, dtype=np.uint32).reshape(-1, 4)
    k = _u32(np.asarray(key).reshape(-1, 2), (2,), "key", c.shape[0])
    return ext().philox4x32(c, k)


def sggx(op, S, *args):
    """Batch call of one ``pv/sggx.h`` function; see ``sggx_batch.cl`` for the ops.

    ``op`` in {"sigma", "ndf", "spec_eval", "diff_eval", "vndf", "spec_sample",
    "diff_sample", "ndf_sample", "from_normal", "from_tangent", "eigen", "encode8",
    "decode8"}. For "fit" use :func:`fit`.
    """
    if op in ("from_normal", "from_tangent"):
        v = _f32(S, (3,), "v")
        return ext().sggx(op, v, _f32(args[0], (), "roughness", v.shape[0]))
    if op == "decode8":
        return ext().sggx(op, _u32(S, (6,), "bytes", np.shape(S)[0]))
    S = _f32(S, (6,), "S")
    n = S.shape[0]
    tails = {"sigma": [(3,)], "ndf": [(3,)], "spec_eval": [(3,), (3,)],
             "diff_eval": [(3,), (3,), (2,)], "vndf": [(3,), (2,)], "spec_sample": [(3,), (2,)],
             "diff_sample": [(3,), (4,)], "eigen": [], "encode8": []}
    if op == "ndf_sample":
        return ext().sggx(op, S, _u32(args[0], (2,), "key", n), _u32(args[1], (), "j", n))
    if op not in tails:
        raise ValueError("unknown op %r" % (op,))
    if len(args) != len(tails[op]):
        raise TypeError("%s takes %d arrays after S" % (op, len(tails[op])))
    arrs = [_f32(a, t, "arg%d" % i, n) for i, (a, t) in enumerate(zip(args, tails[op]))]
    return ext().sggx(op, S, *arrs)


def fit(directions, weights, offsets):
    """``pv_sggx_fit`` per segment: (m, 3) directions, (m,) weights or None, (k+1,) offsets."""
    d = _f32(directions, (3,), "directions")
    w = None if weights is None else _f32(weights, (), "weights", d.shape[0])
    off = np.ascontiguousarray(offsets, dtype=np.uint32)
    if off.ndim != 1 or off.size < 1 or off[-1] > d.shape[0] or np.any(np.diff(off.astype(np.int64)) < 0):
        raise ValueError("offsets must be non-decreasing and end at most at %d" % d.shape[0])
    return ext().sggx("fit", d, w, off)
