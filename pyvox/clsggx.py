"""Host side of ``sggx_batch.cl``: the OpenCL build of ``pv/sggx.h`` on numpy arrays.

Used by the tests and the benchmarks to compare the kernels with C and numpy; the
pipeline stages include the same header in their own kernels.
"""
import numpy as np

from . import cl as pcl

_SCALAR = {"sigma": 0, "ndf": 1, "spec_eval": 2, "diff_eval": 3}
_SAMPLE = {"vndf": 0, "spec_sample": 1, "diff_sample": 2}


class _Kernels:
    def __init__(self, ctx):
        self._ctx = ctx
        pcl.build_program(ctx, "sggx_batch")

    def __getattr__(self, name):
        return pcl.kernel(self._ctx, "sggx_batch", name)


class SGGXKernels:
    """Run the ``sggx_batch.cl`` kernels on one device.

    Parameters
    ----------
    device : see :func:`pyvox.cl.select_device`
    """

    def __init__(self, device=None):
        import pyopencl as cl
        self._cl = cl
        self.ctx = pcl.context(device)
        self.queue = cl.CommandQueue(self.ctx)
        self.prg = _Kernels(self.ctx)

    def _in(self, a, dtype):
        a = np.ascontiguousarray(a, dtype=dtype)
        if a.size == 0:
            a = np.zeros(1, dtype=dtype)
        return self._cl.Buffer(self.ctx, self._cl.mem_flags.READ_ONLY | self._cl.mem_flags.COPY_HOST_PTR, hostbuf=a)

    def _out(self, shape, dtype):
        host = np.empty(shape, dtype=dtype)
        buf = self._cl.Buffer(self.ctx, self._cl.mem_flags.WRITE_ONLY, max(host.nbytes, 4))
        return host, buf

    def _run(self, knl, n, *args):
        knl(self.queue, (max(int(n), 1),), None, np.uint32(n), *args)

    def _fetch(self, host, buf):
        self._cl.enqueue_copy(self.queue, host, buf)
        self.queue.finish()
        return host

    def philox4x32(self, counter, key):
        c = np.ascontiguousarray(counter, dtype=np.uint32).reshape(-1, 4)
        n = c.shape[0]
        host, buf = self._out((n, 4), np.uint32)
        self._run(self.prg.philox4x32, n, self._in(c, np.uint32), self._in(key, np.uint32), buf)
        return self._fetch(host, buf)

    def scalar(self, op, S, a, b=None, u=None):
        n = len(S)
        host, buf = self._out((n,), np.float32)
        f = np.float32
        self._run(self.prg.sggx_scalar, n, np.int32(_SCALAR[op]), self._in(S, f), self._in(a, f),
                  self._in(b if b is not None else np.zeros((n, 3)), f),
                  self._in(u if u is not None else np.zeros((n, 2)), f), buf)
        return self._fetch(host, buf)

    def sample(self, op, S, wi, u):
        n = len(S)
        host, buf = self._out((n, 3), np.float32)
        f = np.float32
        self._run(self.prg.sggx_sample, n, np.int32(_SAMPLE[op]), self._in(S, f), self._in(wi, f),
                  self._in(u, f), buf)
        return self._fetch(host, buf)

    def sample_ndf(self, S, key, j):
        n = len(S)
        host, buf = self._out((n, 3), np.float32)
        self._run(self.prg.sggx_sample_ndf, n, self._in(S, np.float32), self._in(key, np.uint32),
                  self._in(j, np.uint32), buf)
        return self._fetch(host, buf)

    def fit(self, d, w, offsets):
        off = np.ascontiguousarray(offsets, dtype=np.uint32)
        n = off.size - 1
        host, buf = self._out((n, 6), np.float32)
        wbuf = None if w is None else self._in(w, np.float32)
        self._run(self.prg.sggx_fit, n, self._in(d, np.float32), wbuf, self._in(off, np.uint32), buf)
        return self._fetch(host, buf)

    def eigen(self, S):
        n = len(S)
        lam, lbuf = self._out((n, 3), np.float32)
        vec, vbuf = self._out((n, 3, 3), np.float32)
        self._run(self.prg.sggx_eigen, n, self._in(S, np.float32), lbuf, vbuf)
        self._fetch(lam, lbuf)
        return lam, self._fetch(vec, vbuf)

    def construct(self, op, v, a):
        n = len(v)
        host, buf = self._out((n, 6), np.float32)
        self._run(self.prg.sggx_construct, n, np.int32(0 if op == "from_normal" else 1),
                  self._in(v, np.float32), self._in(a, np.float32), buf)
        return self._fetch(host, buf)

    def codec8(self, S):
        n = len(S)
        b, bbuf = self._out((n, 6), np.uint8)
        back, backbuf = self._out((n, 6), np.float32)
        self._run(self.prg.sggx_codec8, n, self._in(S, np.float32), bbuf, backbuf)
        self._fetch(b, bbuf)
        return b, self._fetch(back, backbuf)
