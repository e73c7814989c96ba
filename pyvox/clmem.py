"""Device buffers with accounting: current and peak bytes, reuse by capacity."""
import numpy as np


class BufferPool:
    """Named device buffers that grow on demand and report peak device memory.

    ``get(name, nbytes)`` returns a buffer of at least ``nbytes`` (reused when big
    enough, replaced by one at least 1.5x its size when not: fresh device memory costs a
    page fault a page on a CPU device); ``upload(name, array)`` copies a host array into one.
    """

    def __init__(self, ctx, queue, host_memory=False):
        import pyopencl as cl
        self._cl = cl
        self.ctx, self.queue = ctx, queue
        self._bufs = {}
        # host_memory: the device's memory is the host's (a CPU device), so adopt() hands
        # the device a host array itself instead of a copy
        self.host_memory = bool(host_memory)
        self._adopted = {}
        self.current = 0
        self.peak = 0

    def get(self, name, nbytes, keep=0):
        """Buffer ``name`` of at least ``nbytes``; a replaced buffer's first ``keep`` bytes
        are copied into the new one (device to device, on the queue)."""
        nbytes = max(int(nbytes), 4)
        old = self._bufs.get(name)
        if old is not None and old.size >= nbytes:
            return old
        if old is not None:  # grown by half at least: batch after batch, few replacements
            nbytes = max(nbytes, old.size + old.size // 2)
        buf = self._cl.Buffer(self.ctx, self._cl.mem_flags.READ_WRITE, nbytes)
        self.current += nbytes
        self.peak = max(self.peak, self.current)
        if old is not None:
            if keep:
                self._cl.enqueue_copy(self.queue, buf, old, byte_count=int(min(keep, old.size)))
            self.current -= old.size
            old.release()
            self._drop_adopted(name)
        self._bufs[name] = buf
        return buf

    def free(self, *names):
        """Release the named buffers (a later ``get`` allocates afresh)."""
        for name in names:
            buf = self._bufs.pop(name, None)
            if buf is not None:
                self.current -= buf.size
                buf.release()
                self._drop_adopted(name)

    def upload(self, name, array, wait_for=None):
        a = np.ascontiguousarray(array)
        buf = self.get(name, a.nbytes)
        if a.nbytes:
            self._cl.enqueue_copy(self.queue, buf, a, is_blocking=False, wait_for=wait_for)
        return buf

    def adopt(self, name, array):
        """A read-only buffer ``name`` holding ``array``: on a device whose memory is the
        host's, the array itself (USE_HOST_PTR: no copy, no second set of pages), kept
        alive by the pool until the buffer is freed; elsewhere (or when ``name`` exists
        already) an upload. The caller must not write the array while the buffer lives."""
        a = np.ascontiguousarray(array)
        if not self.host_memory or name in self._bufs or a.nbytes == 0:
            return self.upload(name, a)
        mf = self._cl.mem_flags
        buf = self._cl.Buffer(self.ctx, mf.READ_ONLY | mf.USE_HOST_PTR, hostbuf=a)
        self._bufs[name] = buf
        self._adopted[name] = a
        self.current += buf.size
        self.peak = max(self.peak, self.current)
        return buf

    def zeros(self, name, nbytes):
        buf = self.get(name, nbytes)
        self._cl.enqueue_fill_buffer(self.queue, buf, np.uint32(0), 0, max(int(nbytes), 4) // 4 * 4)
        return buf

    def fill(self, name, nbytes, value):
        buf = self.get(name, nbytes)
        self._cl.enqueue_fill_buffer(self.queue, buf, np.uint32(value), 0, max(int(nbytes), 4) // 4 * 4)
        return buf

    def download(self, name, dtype, count, blocking=True):
        return self.download_at(name, dtype, count, 0, blocking)

    def download_at(self, name, dtype, count, offset, blocking=True, queue=None, wait_for=None):
        """``count`` items of ``dtype`` from byte ``offset`` of buffer ``name`` (on ``queue``,
        default the pool's, after the events ``wait_for``)."""
        host = np.empty(int(count), dtype=dtype)
        if count:
            ev = self._cl.enqueue_copy(queue or self.queue, host, self._bufs[name], src_offset=int(offset),
                                       is_blocking=blocking, wait_for=wait_for)
            return host, ev
        return host, None

    def _drop_adopted(self, name):
        """Let go of an adopted array once no queued command can read it."""
        if name in self._adopted:
            self.queue.finish()
            del self._adopted[name]

    def release(self):
        for b in self._bufs.values():
            b.release()
        self._bufs.clear()
        if self._adopted:
            self.queue.finish()
            self._adopted.clear()
        self.current = 0
