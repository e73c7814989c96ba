"""Device buffers with accounting (current and peak bytes, reuse by capacity) and a cache
of idle buffers kept between calls.

The cache: a buffer of at least ``CACHE_MIN_BYTES`` that a pool frees or holds when it is
released goes to an idle list of its OpenCL context instead of back to the driver, and a
later pool of that context takes it for a request it fits (at most ``CACHE_FIT`` times the
request). Fresh memory on a CPU device costs a page fault a 4 KiB page when first written
(0.8 us a page on the 2-core VM; 11% of the CPU time of a warm run of the dragon at 512 went
to the kernel's page faults and unmapping), so repeated calls of a process (a benchmark's
rounds, a sequence of frames, a worker's tasks) write into memory that is mapped already.
Bounds: a pool made with ``limit`` (voxelize passes its ``memory_budget``) releases idle
buffers, oldest first, before a fresh allocation would take what it holds plus the idle
buffers past ``limit``; a released pool leaves at most CACHE_FIT x its own peak idle (and at
most ``limit``), the older calls' buffers released first: the process holds between calls
about what its last call used. ``clear_cache()`` hands every idle buffer back;
``BUFFER_CACHE = False`` (or ``PYVOX_BUFFER_CACHE=0`` in the environment) turns the cache
off. A cached buffer's contents are whatever its last user left: every stage writes before
it reads or fills explicitly (``zeros``, ``fill``), which the determinism tests check
(bit-identical volumes from fresh and reused buffers).
"""
import os
import threading

import numpy as np

#: keep idle buffers between calls (see the module docstring)
BUFFER_CACHE = os.environ.get("PYVOX_BUFFER_CACHE", "1") != "0"
#: smaller buffers are released as before (their pages are few; the lists stay short)
CACHE_MIN_BYTES = 1 << 20
#: an idle buffer serves a request of n bytes when it holds at most CACHE_FIT x n
CACHE_FIT = 1.25
#: keep each upload's event until its copy is done, so the host goes on (False: drop it at
#: once, which waits for every command queued ahead: the behaviour before session 29, kept
#: for benchmarks/bench_upload_wait.py's comparison)
HOLD_COPIES = True

_IDLE = {}  # context int_ptr -> [buffer], oldest first
_LOCK = threading.Lock()


def cached_bytes(ctx=None):
    """Bytes held by idle cached buffers (of context ``ctx``, or of every context)."""
    with _LOCK:
        lists = [_IDLE.get(ctx.int_ptr, [])] if ctx is not None else list(_IDLE.values())
        return sum(b.size for bufs in lists for b in bufs)


def clear_cache(ctx=None):
    """Release the idle cached buffers (of context ``ctx``, or of every context) to the
    driver. Returns the bytes released."""
    with _LOCK:
        keys = [ctx.int_ptr] if ctx is not None else list(_IDLE)
        bufs = [b for k in keys for b in _IDLE.pop(k, [])]
    total = sum(b.size for b in bufs)
    for b in bufs:
        b.release()
    return total


def _take(ctx, nbytes):
    """The smallest idle buffer of ``ctx`` that fits ``nbytes`` (within CACHE_FIT), removed
    from the idle list; None when none fits."""
    with _LOCK:
        bufs = _IDLE.get(ctx.int_ptr)
        if not bufs:
            return None
        best = None
        for i, b in enumerate(bufs):
            if nbytes <= b.size <= CACHE_FIT * nbytes and (best is None or b.size < bufs[best].size):
                best = i
        return bufs.pop(best) if best is not None else None


def _trim(ctx, keep):
    """Release ``ctx``'s oldest idle buffers until at most ``keep`` bytes stay idle."""
    out = []
    with _LOCK:
        bufs = _IDLE.get(ctx.int_ptr, [])
        total = sum(b.size for b in bufs)
        while bufs and total > max(0, keep):
            b = bufs.pop(0)
            total -= b.size
            out.append(b)
    for b in out:
        b.release()


class BufferPool:
    """Named device buffers that grow on demand and report peak device memory.

    ``get(name, nbytes)`` returns a buffer of at least ``nbytes`` (reused when big
    enough, replaced by one at least 1.5x its size when not: fresh device memory costs a
    page fault a page on a CPU device); ``upload(name, array)`` copies a host array into one
    without waiting (the caller must not write the array until the queue has passed the copy:
    the pool holds the copy's event, and with it the array, until then).
    ``current`` and ``peak`` count the bytes asked for (what the call needs; a cached
    buffer may be up to CACHE_FIT times larger). ``limit``: the most bytes this pool's
    buffers and the context's idle cached ones may hold together (see the module docstring);
    None: no bound at allocation.
    """

    def __init__(self, ctx, queue, host_memory=False, limit=None):
        import pyopencl as cl
        self._cl = cl
        self.ctx, self.queue = ctx, queue
        self._bufs = {}
        self._asked = {}  # name -> bytes counted in current
        # host_memory: the device's memory is the host's (a CPU device), so adopt() hands
        # the device a host array itself instead of a copy
        self.host_memory = bool(host_memory)
        self._adopted = {}
        self._retired = []  # freed buffers the cache takes once the queue is done with them
        self._copies = []  # the events of host copies in flight (upload): deleting one waits for it
        self.limit = None if limit is None else int(limit)
        self.current = 0
        self.peak = 0
        self.reused = 0  # bytes of the buffers taken from the cache
        if self.limit is not None:
            _trim(ctx, self.limit)

    def _held(self):
        """Bytes this pool holds: its buffers and the freed ones not yet handed back."""
        return sum(b.size for b in self._bufs.values()) + sum(b.size for b in self._retired)

    def _alloc(self, nbytes):
        if BUFFER_CACHE and nbytes >= CACHE_MIN_BYTES:
            buf = _take(self.ctx, nbytes)
            if buf is not None:
                self.reused += buf.size
                return buf
            if self.limit is not None:
                _trim(self.ctx, self.limit - self._held() - nbytes)
        return self._cl.Buffer(self.ctx, self._cl.mem_flags.READ_WRITE, nbytes)

    def _retire(self, name, buf):
        """A buffer leaves the pool: to the cache when the pool is released, else back to
        the driver now."""
        if BUFFER_CACHE and buf.size >= CACHE_MIN_BYTES and name not in self._adopted:
            self._retired.append(buf)
        else:
            buf.release()
        self._drop_adopted(name)

    def get(self, name, nbytes, keep=0):
        """Buffer ``name`` of at least ``nbytes``; a replaced buffer's first ``keep`` bytes
        are copied into the new one (device to device, on the queue). With nothing to keep,
        the replaced buffer leaves the pool first, so it is not counted beside its successor."""
        nbytes = max(int(nbytes), 4)
        old = self._bufs.get(name)
        if old is not None and old.size >= nbytes:
            return old
        if old is not None:  # grown by half at least: batch after batch, few replacements
            nbytes = max(nbytes, old.size + old.size // 2)
            if not keep:
                self.free(name)
                old = None
        buf = self._alloc(nbytes)
        self.current += nbytes
        self.peak = max(self.peak, self.current)
        if old is not None:
            if keep:
                self._cl.enqueue_copy(self.queue, buf, old, byte_count=int(min(keep, old.size)))
            self.current -= self._asked.pop(name)
            self._retire(name, old)
        self._bufs[name] = buf
        self._asked[name] = nbytes
        return buf

    def free(self, *names):
        """Release the named buffers (a later ``get`` allocates afresh, or takes one from
        the cache once this pool is released)."""
        for name in names:
            buf = self._bufs.pop(name, None)
            if buf is not None:
                self.current -= self._asked.pop(name)
                self._retire(name, buf)

    def upload(self, name, array, wait_for=None):
        """Buffer ``name`` (grown as :meth:`get` does) with ``array`` copied in, enqueued on
        the pool's queue without waiting for it: the host goes on while the device works.
        The caller must not write ``array`` until the queue has passed the copy (the pool
        keeps the copy's event, and with it the array, until then).

        pyopencl's event of a copy from host memory (a NannyEvent) waits for the copy when
        it is deleted: dropped at once, as before session 29, it made every "non-blocking"
        upload wait for all the work queued ahead of it (on PoCL the host stood still
        through each batch's emission: 2.3 s of the helmet's 3.0 s at 512 in 48 batches)."""
        a = np.ascontiguousarray(array)
        buf = self.get(name, a.nbytes)
        if a.nbytes:
            ev = self._cl.enqueue_copy(self.queue, buf, a, is_blocking=False, wait_for=wait_for)
            if HOLD_COPIES:
                self._hold(ev)
        return buf

    def _hold(self, event):
        """Keep a host copy's event (and its host array) until the copy is done: the done
        ones are let go at each new one (the queue runs in order, so from the front, a status
        query each, no wait) and all of them after a blocking read or :meth:`settle`."""
        self._let_go_done()
        self._copies.append(event)

    def _let_go_done(self):
        """Drop the events of the copies done (complete, or ended by an error: < 0), oldest first."""
        k, n = 0, len(self._copies)
        while k < n and self._copies[k].command_execution_status <= self._cl.command_execution_status.COMPLETE:
            k += 1
        if k:
            del self._copies[:k]

    def settle(self):
        """Wait for the host copies still in flight (their arrays may then be written or
        freed)."""
        if self._copies:
            self._cl.wait_for_events(self._copies)
            self._copies = []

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
        self._asked[name] = buf.size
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
            if blocking and (queue is None or queue is self.queue):
                self._copies = []  # the queue runs in order: every copy before this read is done
            return host, ev
        return host, None

    def _drop_adopted(self, name):
        """Let go of an adopted array once no queued command can read it."""
        if name in self._adopted:
            self.queue.finish()
            del self._adopted[name]

    def release(self):
        """Hand every buffer back: those the cache takes to the context's idle list (once
        the pool's queue has finished: call this after every other queue that used them
        has), the rest to the driver."""
        self.settle()
        names = list(self._bufs)
        for name in names:
            self._retire(name, self._bufs.pop(name))
        self._asked.clear()
        if self._adopted:
            self.queue.finish()
            self._adopted.clear()
        if self._retired:
            self.queue.finish()
            with _LOCK:
                _IDLE.setdefault(self.ctx.int_ptr, []).extend(self._retired)
            self._retired = []
            # the idle buffers a later call may take: at most what this call held at its
            # peak (older calls' leftovers go first), and within the limit
            keep = int(CACHE_FIT * self.peak)
            _trim(self.ctx, min(self.limit, keep) if self.limit is not None else keep)
        self.current = 0
