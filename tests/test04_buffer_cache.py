"""The cache of idle device buffers between calls (pyvox/clmem.py): a later call writes into
buffers an earlier one left, so every stage must write before it reads. Poisoned buffers
(every byte 0xA5) must give the volume fresh ones give, bit for bit, for each kind of scene
and path (meshes flat and normal-mapped, several batches, materials, conservative, curves);
and the cache must stay within its bounds."""
import numpy as np
import pyopencl as cl
import pytest
import trimesh

import pyvox
from pyvox import clmem, procedural
from pyvox.mesh import Mesh
from tests.conftest import mapped_grid, same_bits

_FIELDS = ("coords", "lobes", "coverage", "occupancy", "count", "material", "block_mask", "dims", "origin")


def _same(a, b):
    return same_bits(a, b, _FIELDS)


def _poison():
    """Every idle cached buffer filled with 0xA5 bytes; returns their bytes."""
    total = 0
    for bufs in list(clmem._IDLE.values()):
        for b in bufs:
            q = cl.CommandQueue(b.context)
            cl.enqueue_fill_buffer(q, b, np.uint8(0xA5), 0, b.size)
            q.finish()
            total += b.size
    return total


def _sphere():
    s = trimesh.creation.icosphere(subdivisions=4)
    return Mesh(np.asarray(s.vertices), np.asarray(s.faces))


_CASES = {
    "sphere-batches-conservative": (_sphere, dict(resolution=160, memory_budget=32 << 20, conservative=True)),
    "map-u8-materials": (lambda: mapped_grid(materials=True), dict(resolution=96)),
    "map-float-batches": (lambda: mapped_grid(float_map=True, materials=True),
                          dict(resolution=128, voxels_per_block=16, memory_budget=16 << 20)),  # buffers of >= 1 MiB
    "curves": (lambda: procedural.fabric("hanging", n_warp=4, n_weft=4, plies=2, fibers_per_ply=3,
                                         points_per_spacing=6), dict(resolution=96, voxels_per_block=8)),
}


@pytest.mark.parametrize("case", list(_CASES))
def test_poisoned_cached_buffers_give_the_fresh_volume(case, monkeypatch):
    make, kw = _CASES[case]
    prims = make()
    monkeypatch.setattr(clmem, "BUFFER_CACHE", False)
    clmem.clear_cache()
    fresh = pyvox.voxelize(prims, progress=False, **kw)
    assert fresh.stats["reused_device_bytes"] == 0 and clmem.cached_bytes() == 0
    monkeypatch.setattr(clmem, "BUFFER_CACHE", True)
    pyvox.voxelize(prims, progress=False, **kw)  # leaves its buffers idle
    assert _poison() > 0
    again = pyvox.voxelize(prims, progress=False, **kw)
    assert again.stats["reused_device_bytes"] > 0
    if "batches" in case:
        assert again.stats["batches"] > 1
    if case.startswith("map"):  # the 8-bit map takes the packed path, the float one does not
        assert ("normal_map_bytes" in again.stats["passes"]) == ("u8" in case)
        assert "materials" in again.stats["passes"]
    assert len(fresh.coords) > 100 and _same(fresh, again)
    assert again.stats["samples"] == fresh.stats["samples"] and again.stats["records"] == fresh.stats["records"]


def test_cache_bounds_and_clear():
    mesh = _sphere()
    clmem.clear_cache()
    big = pyvox.voxelize(mesh, resolution=200, progress=False)
    held = clmem.cached_bytes()
    # idle after a call: at most (1.25x) what it held at its peak
    assert 0 < held <= clmem.CACHE_FIT * big.stats["peak_device_bytes"] <= big.stats["memory_budget"]
    # a smaller call after it: the larger call's leftovers go back
    tiny = pyvox.voxelize(mesh, resolution=40, progress=False)
    assert clmem.cached_bytes() <= clmem.CACHE_FIT * tiny.stats["peak_device_bytes"] < held
    # a call with a small budget leaves the idle buffers within it (the larger ones go back)
    small = pyvox.voxelize(mesh, resolution=200, memory_budget=32 << 20, progress=False)
    assert small.stats["batches"] > 1 and clmem.cached_bytes() <= 32 << 20
    assert clmem.clear_cache() >= 0 and clmem.cached_bytes() == 0
    # a pool with a limit releases idle buffers before a fresh one would pass it
    q = cl.CommandQueue(cl.Context([pyvox.select_device()]))  # a context of its own: no other idle buffers
    p = clmem.BufferPool(q.context, q, limit=6 << 20)
    p.get("a", 4 << 20)
    p.release()
    assert clmem.cached_bytes(q.context) == 4 << 20
    p = clmem.BufferPool(q.context, q, limit=6 << 20)
    p.get("b", 3 << 20)  # 4 MiB idle fit 3 MiB? no (over 1.25x): a fresh one, the idle one released first
    assert p.reused == 0 and clmem.cached_bytes(q.context) == 0
    p.get("c", 4 << 20)
    p.release()
    assert clmem.cached_bytes(q.context) <= 6 << 20
    p = clmem.BufferPool(q.context, q, limit=64 << 20)
    p.get("d", int(3.5 * (1 << 20)))  # the idle 4 MiB buffer fits 3.5 MiB
    assert p.reused == 4 << 20
    p.release()
    clmem.clear_cache()


def test_concurrent_calls_share_the_cache_safely():
    """Calls from several threads take and return buffers of one context at once: each gets
    its sequential volume (a buffer is handed on only once its queue is done with it)."""
    import threading
    scenes = [(_sphere(), dict(resolution=120, voxels_per_block=16, memory_budget=32 << 20)),
              (mapped_grid(materials=True), dict(resolution=80))]
    want = [pyvox.voxelize(p, progress=False, **kw) for p, kw in scenes]
    _poison()
    got, errors = {}, []

    def work(i):
        try:
            for r in range(3):
                p, kw = scenes[i]
                got[(i, r)] = pyvox.voxelize(p, progress=False, **kw)
        except BaseException as exc:  # reported below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(len(scenes))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert all(_same(got[(i, r)], want[i]) for i in range(len(scenes)) for r in range(3))
    assert any(got[k].stats["reused_device_bytes"] > 0 for k in got)


_SPIN = """__kernel void spin(__global float *a, int n)
{
    int i = get_global_id(0);
    float x = a[i];
    for (int k = 0; k < n; ++k) x = x * 1.0000001f + 1e-7f;
    a[i] = x;
}"""


def test_upload_does_not_wait_for_queued_work():
    """An upload is enqueued and the host goes on: pyopencl's event of a host copy waits for
    the copy when deleted, and before session 29 the pool dropped it at once, so every
    upload waited for all the kernels queued ahead of it (the host stood still through
    each batch's emission). The copy still lands, in queue order, and release settles it."""
    ctx = cl.Context([pyvox.select_device()])
    q = cl.CommandQueue(ctx)
    k = cl.Kernel(cl.Program(ctx, _SPIN).build(), "spin")
    work = cl.Buffer(ctx, cl.mem_flags.READ_WRITE, 4 * 64)
    cl.enqueue_fill_buffer(q, work, np.float32(0), 0, 4 * 64)
    data = np.arange(1000, dtype=np.uint32)
    for n in (1 << 22, 1 << 24, 1 << 26):  # long enough to be running when the upload returns
        p = clmem.BufferPool(ctx, q)
        ev = k(q, (64,), None, work, np.int32(n))
        p.upload("x", data)
        running = ev.command_execution_status != cl.command_execution_status.COMPLETE
        held = len(p._copies)
        q.finish()
        if running:
            break
        p.release()
    assert running, "upload waited for the kernel queued before it"
    assert held == 1  # the copy's event, held while the kernel ran
    p.upload("y", data[:10])  # a done copy is let go as the next comes
    assert len(p._copies) == 1
    p.download("y", np.uint32, 10)  # after a blocking read on the queue, none is held
    assert p._copies == []
    out = np.empty_like(data)
    cl.enqueue_copy(q, out, p.get("x", data.nbytes))
    assert np.array_equal(out, data)
    p.release()
    assert p._copies == []


def test_mesh_pickle_and_copy_stay_fixed_and_leave_the_caches():
    """A pickled or copied Mesh (Dask ships meshes so) keeps its arrays read-only and leaves
    its derived caches behind (face frames, packed maps, the voxelizer's mapped-face data),
    and voxelizes to the original's bits."""
    import copy
    import pickle
    mesh = mapped_grid()
    vol = pyvox.voxelize(mesh, resolution=48, progress=False)  # fills the caches
    assert mesh.__dict__.get("_derived") and mesh.__dict__.get("_packed_maps")
    for twin in (pickle.loads(pickle.dumps(mesh)), copy.deepcopy(mesh)):
        assert "_derived" not in twin.__dict__ and "_packed_maps" not in twin.__dict__
        for name in ("vertices", "faces", "uvs"):
            with pytest.raises(ValueError, match="read-only"):
                getattr(twin, name)[0] = 0
        with pytest.raises(ValueError, match="read-only"):
            twin.normal_maps[0][0, 0, 0] = 0.5
        with pytest.raises(AttributeError, match="is fixed"):
            twin.vertices = np.zeros((3, 3))
        assert _same(pyvox.voxelize(twin, resolution=48, progress=False), vol)
