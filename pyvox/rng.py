"""Counter-based random numbers: Philox-4x32-10, the same streams as ``pv/rng.h``.

Every random number in pyvox is a pure function of a key and a counter, so numpy, the C
extension and OpenCL kernels draw identical values, and results do not depend on the
batching or the thread count.
"""
import numpy as np

_M0 = np.uint64(0xD2511F53)
_M1 = np.uint64(0xCD9E8D57)
_W0 = np.uint32(0x9E3779B9)
_W1 = np.uint32(0xBB67AE85)
_LO = np.uint64(0xFFFFFFFF)
_S32 = np.uint64(32)


def philox4x32(counter, key):
    """Philox-4x32-10 block function, vectorized.

    Parameters
    ----------
    counter : (..., 4) uint32
    key : (..., 2) uint32, broadcast against ``counter``

    Returns
    -------
    (..., 4) uint32
    """
    c = np.asarray(counter, dtype=np.uint32)
    k = np.asarray(key, dtype=np.uint32)
    shape = np.broadcast_shapes(c.shape[:-1], k.shape[:-1])
    c0, c1, c2, c3 = (np.broadcast_to(c[..., i], shape).astype(np.uint64) for i in range(4))
    k0 = np.broadcast_to(k[..., 0], shape).astype(np.uint32)
    k1 = np.broadcast_to(k[..., 1], shape).astype(np.uint32)
    with np.errstate(over="ignore"):
        for _ in range(10):
            p0 = _M0 * c0
            p1 = _M1 * c2
            n0 = (p1 >> _S32) ^ c1 ^ k0.astype(np.uint64)
            n1 = p1 & _LO
            n2 = (p0 >> _S32) ^ c3 ^ k1.astype(np.uint64)
            n3 = p0 & _LO
            c0, c1, c2, c3 = n0, n1, n2, n3
            k0 = k0 + _W0
            k1 = k1 + _W1
    return np.stack([c0, c1, c2, c3], axis=-1).astype(np.uint32)


def u01(x):
    """uint32 to float32 in [0, 1) from the 24 high bits (exact, as ``pv_u01``)."""
    return ((np.asarray(x, dtype=np.uint32) >> np.uint32(8)).astype(np.float32)
            * np.float32(1.0 / 16777216.0))


def rand4(k0, k1, c0, c1, c2):
    """Four uniforms in [0, 1) per counter, as ``pv_rand4``; arguments broadcast.

    Returns
    -------
    (..., 4) float32
    """
    k0, k1, c0, c1, c2 = np.broadcast_arrays(*(np.asarray(a, dtype=np.uint32)
                                               for a in (k0, k1, c0, c1, c2)))
    ctr = np.stack([c0, c1, c2, np.zeros_like(c0)], axis=-1)
    key = np.stack([k0, k1], axis=-1)
    return u01(philox4x32(ctr, key))
