"""Merged sample records (issue 4, emit.cl): a chunk's samples of one voxel, orientation and
triangle become one record with a count and an L3 mask. The records must give the very
bits the samples would: with mask slots to spare or too few, across batchings, and
through the C merge of batch runs."""
import sys

import numpy as np
import pytest
import trimesh

import pyvox
from pyvox.mesh import Mesh

from tests.conftest import benchmark_module
from tests.test04_mesh_voxelize import _same

V = sys.modules["pyvox.voxelize"]  # the module (pyvox.voxelize is also the function's name)


def _mesh(sub=4):
    tm = trimesh.creation.icosphere(sub)
    tm.vertices[:, 1] *= 0.7
    return Mesh(np.asarray(tm.vertices, np.float64), np.asarray(tm.faces, np.int64))


def test_records_merge_samples_and_count_them():
    v = pyvox.voxelize(_mesh(), resolution=96, progress=False)
    st = v.stats
    # flat triangles: many samples a record, and every sample counted once
    assert st["records"] * 4 < st["samples"]
    assert int(v.count.sum()) == st["samples"]
    assert v.count.min() >= 1


def test_mask_overflow_gives_the_same_volume(monkeypatch):
    m = _mesh()
    a = pyvox.voxelize(m, resolution=96, progress=False)
    monkeypatch.setattr(V.MeshNodes, "mask_estimate", lambda self, ids: 0)  # 1024 slots: most records split
    b = pyvox.voxelize(m, resolution=96, progress=False)
    assert a.stats["mask_overflow"] == 0 and b.stats["mask_overflow"] > 10000
    assert b.stats["records"] > a.stats["records"]
    assert _same(a, b)


def test_batches_merge_to_the_single_batch_volume():
    m = _mesh()
    a = pyvox.voxelize(m, resolution=128, voxels_per_block=16, progress=False)
    b = pyvox.voxelize(m, resolution=128, voxels_per_block=16, memory_budget=6 << 20, progress=False)
    assert a.stats["batches"] == 1 and b.stats["batches"] >= 4
    assert _same(a, b)
    lin = a.coords[:, 0] + a.dims[0] * (a.coords[:, 1].astype(np.int64) + a.dims[1] * a.coords[:, 2])
    assert np.all(np.diff(lin) > 0)


def _runs(rng, n, k):
    keys = rng.choice(50 * n, n, replace=False).astype(np.int64)
    parts = np.array_split(rng.permutation(keys), k)
    runs = []
    for p in parts:
        p = np.sort(p)
        runs.append({"lin": p, "a": np.stack([p, 2 * p, 3 * p], 1).astype(np.int32), "b": (p * 0.25).astype(np.float32)})
    return keys, runs


@pytest.mark.parametrize("k", [2, 5, 17])
def test_merge_runs_matches_a_sort(k):
    rng = np.random.default_rng(k)
    keys, runs = _runs(rng, 20000, k)
    m = V._merge_runs(runs, ("a", "b", "lin"), None)
    o = np.sort(keys)
    assert np.array_equal(m["lin"], o)
    assert np.array_equal(m["a"], np.stack([o, 2 * o, 3 * o], 1).astype(np.int32))
    assert np.array_equal(m["b"], (o * 0.25).astype(np.float32))
    n = V._merge_runs(runs, ("a", "b", "lin"), None, keep_lin=False)  # the keys not written
    assert "lin" not in n and np.array_equal(n["a"], m["a"]) and np.array_equal(n["b"], m["b"])
    own = [dict(r) for r in runs]  # merged a field at a time, each run's field dropped once merged
    c = V._merge_runs(own, ("a", "b", "lin"), None, consume=True)
    assert all(np.array_equal(c[f], m[f]) for f in ("a", "b", "lin")) and all(set(r) <= {"lin"} for r in own)


@pytest.mark.parametrize("k", [1, 2, 5])
def test_merge_runs_writes_coords_from_the_keys(k):
    rng = np.random.default_rng(10 + k)
    dims = (37, 23, 11)
    keys, runs = _runs(rng, 5000, k)
    keys %= 37 * 23 * 11
    keys = np.unique(keys)
    parts = [np.sort(p) for p in np.array_split(rng.permutation(keys), k)]
    if k == 2:  # runs that follow each other are joined, coords still from the keys
        parts = [keys[:1000], keys[1000:]]
    runs = [{"lin": p, "b": (p * 0.25).astype(np.float32)} for p in parts]
    m = V._merge_runs(runs, ("b", "lin"), None, keep_lin=False, dims=dims)
    x, t = keys % 37, keys // 37
    assert np.array_equal(m["coords"], np.stack([x, t % 23, t // 23], 1).astype(np.int32))
    assert np.array_equal(m["b"], (keys * 0.25).astype(np.float32))


@pytest.mark.parametrize("threads", [2, 3, 8])
def test_threaded_merge_gives_the_one_thread_merge(monkeypatch, threads):
    # bindings/merge.c cuts the keys into parts at keys of the longest run and merges the
    # parts on threads; each part writes its own rows, so the result is the one-thread
    # merge's. Runs of unequal length (one nearly empty), coords from the keys, and a voxel
    # in two runs still found when it sits at a cut.
    rng = np.random.default_rng(threads)
    dims = (1000, 1000, 1000)
    keys, runs = _runs(rng, 300000, 4)
    runs.append({"lin": np.sort(rng.choice(keys, 3, replace=False)) + 50 * 300000, "a": np.zeros((3, 3), np.int32),
                 "b": np.zeros(3, np.float32)})
    monkeypatch.setattr(V, "_MERGE_THREADS", 1)
    one = V._merge_runs([dict(r) for r in runs], ("a", "b", "lin"), None, dims=dims)
    monkeypatch.setattr(V, "_MERGE_THREADS", threads)
    many = V._merge_runs([dict(r) for r in runs], ("a", "b", "lin"), None, dims=dims)
    assert len(one["lin"]) == 300003 and np.all(np.diff(one["lin"]) > 0)
    assert all(np.array_equal(one[f], many[f]) for f in ("a", "b", "lin", "coords"))
    longest = max(runs, key=lambda r: len(r["lin"]))["lin"]
    cut = longest[len(longest) // threads]  # the first cut key
    twin = {"lin": np.array([cut], np.int64), "a": np.zeros((1, 3), np.int32), "b": np.zeros(1, np.float32)}
    with pytest.raises(ValueError, match="same voxel"):
        V._merge_runs([dict(r) for r in runs] + [twin], ("a", "b", "lin"), None)


def test_order_by_lin_sorts_rows_and_declines_sparse_ones():
    from pyvox import _ext
    rng = np.random.default_rng(4)
    X = 64
    for lin in (rng.choice(X * 500, 20000, replace=False).astype(np.int64),  # rows in any order, x shuffled
                np.arange(1000, dtype=np.int64)[::-1].copy()):
        order = np.empty(len(lin), np.uint32)
        assert _ext.order_by_lin(lin, X, order)
        assert np.array_equal(order, np.argsort(lin))
    sparse = np.array([0, 10 ** 12, 5], np.int64)  # rows far apart: a counting sort would not pay
    order = np.zeros(3, np.uint32)
    assert not _ext.order_by_lin(sparse, X, order) and not order.any()
    with pytest.raises(ValueError, match="twice"):
        _ext.order_by_lin(np.array([3, 70, 3], np.int64), X, np.empty(3, np.uint32))


def test_merge_runs_rejects_a_voxel_in_two_runs():
    a = {"lin": np.array([1, 5, 9], np.int64), "x": np.zeros(3, np.float32)}
    b = {"lin": np.array([2, 5], np.int64), "x": np.zeros(2, np.float32)}
    with pytest.raises(ValueError, match="same voxel"):
        V._merge_runs([a, b], ("x", "lin"), None)


def test_plan_batches_covers_ranks_within_budget_and_cuts_at_rows():
    rng = np.random.default_rng(3)
    n = 200
    need = rng.integers(1, 100, n)
    row_start = np.zeros(n, bool)
    row_start[::4] = True
    batches = V._plan_batches(need, row_start, 400, 10**9, 0, n)
    assert batches[0][0] == 0 and batches[-1][1] == n
    assert all(b0 < b1 for b0, b1 in batches)
    assert all(batches[i][1] == batches[i + 1][0] for i in range(len(batches) - 1))
    assert all(need[b0:b1].sum() <= 400 for b0, b1 in batches)
    # a batch that could end at a row start does
    cuts = [b1 for _, b1 in batches[:-1]]
    assert np.mean(row_start[cuts]) > 0.5


def test_batch_nodes_and_block_samples_match_numpy():
    # bindings/plan.c: each block's samples over its (node, block) pairs and each batch's
    # distinct nodes in id order, whatever order a block's pairs come in (the device's
    # atomics leave it open); batches may leave blocks out and blocks may be empty
    from pyvox import _ext
    rng = np.random.default_rng(3)
    m, B = 50_000, 300
    per = rng.integers(0, 900, B)
    per[[3, 77, 200]] = 0
    block_off = np.zeros(B + 1, np.int64)
    np.cumsum(per, out=block_off[1:])
    node_list = rng.integers(0, m, int(block_off[-1])).astype(np.uint32)
    node_n = rng.integers(0, 5000, m).astype(np.uint32)
    got = np.full(B, -1, np.int64)
    _ext.block_samples(node_list, block_off, node_n, got)
    want = np.array([node_n[node_list[a:b]].sum(dtype=np.int64) for a, b in zip(block_off[:-1], block_off[1:])])
    assert np.array_equal(got, want)
    ranges = np.array([[0, 40], [40, 41], [41, 41], [60, 150], [150, 300]], np.int64)
    offs, nodes = _ext.batch_nodes(node_list, block_off, ranges, m)
    assert offs[0] == 0 and offs[-1] == len(nodes) and len(offs) == len(ranges) + 1
    for k, (b0, b1) in enumerate(ranges):
        want = np.unique(node_list[block_off[b0]:block_off[b1]])
        assert np.array_equal(nodes[offs[k]:offs[k + 1]], want)
    with pytest.raises(ValueError, match="out of range"):
        _ext.batch_nodes(node_list, block_off, ranges, int(node_list.max()))
    with pytest.raises(ValueError, match="within the block ranks"):
        _ext.batch_nodes(node_list, block_off, np.array([[5, 2]], np.int64), m)


def test_split_last_halves_the_last_batch_at_a_row():
    # the last batch's read-back is the one the final merge waits for: _split_last cuts it
    # in two at the row start nearest its middle sample
    rng = np.random.default_rng(3)
    per_block = rng.integers(1, 1000, size=400).astype(np.int64)
    row_start = np.zeros(400, bool)
    row_start[::7] = True
    batches = V._plan_batches(per_block, row_start, 40000, 10 ** 6, 0, 400)
    split = V._split_last(batches, per_block, row_start)
    assert len(batches) >= 2 and split[:-2] == batches[:-1] and len(split) == len(batches) + 1
    (b0, cut), (c2, b1) = split[-2:]
    assert (b0, b1) == batches[-1] and cut == c2 and b0 < cut < b1 and row_start[cut]
    half = per_block[b0:b1].sum() / 2
    best = min(abs(per_block[b0:r].sum() - half) for r in range(b0 + 1, b1) if row_start[r])
    assert abs(per_block[b0:cut].sum() - half) == best
    assert V._split_last(batches[:1], per_block, row_start) == batches[:1]  # one batch: nothing to overlap


def _mapped_sphere():
    """_mesh(5) with longitude-latitude texture coordinates and a random normal map."""
    m = _mesh(5)
    d = m.vertices / np.linalg.norm(m.vertices, axis=1, keepdims=True)
    uv = np.column_stack([np.arctan2(d[:, 1], d[:, 0]) / (2 * np.pi) + 0.5, np.arccos(np.clip(d[:, 2], -1, 1)) / np.pi])
    nmap = np.random.default_rng(5).uniform(0.2, 0.8, size=(96, 128, 3)).astype(np.float32)
    return Mesh(m.vertices, m.faces, uvs=uv, normal_map=nmap)


@pytest.mark.parametrize("mapped", [False, True])
def test_mask_estimate_bounds_the_masks_made(mapped):
    # with a normal map the orientation lists keep a record a (voxel, triangle) of a chunk,
    # as flat shading does: the same estimate, neither short (records written inline) nor
    # far over (the memory plan reserving masks never made; n / 6 was 4-10x over)
    m = _mapped_sphere() if mapped else _mesh(5)
    for R in (64, 200):
        v = pyvox.voxelize(m, resolution=R, progress=False)
        assert ("orientation_lists" in v.stats["passes"]) == mapped
        k = V.MeshNodes([m], "normals")
        g = V.Grid(k.bbox(), R, 64)
        k.tri, k.extra = k._assemble(g, 0, 1)
        from pyvox.reference import voxelize as rv
        t32, _ = rv.relative_triangles(k.tri)
        k.tri_n, _ = rv.tri_prepare(t32, V.MeshNodes.density(1.0), 2**31)
        est = k.mask_estimate(np.flatnonzero(k.tri_n > 0))
        assert v.stats["mask_overflow"] == 0
        assert v.stats["masks"] <= 1.5 * est and est <= 4 * v.stats["masks"] + 1024


_PLATE_FACES = np.array([[0, 1, 2], [0, 2, 3]])


def _plate(seed, uvs=None, normal_map=None):
    """A unit square of two large triangles in a random orientation."""
    rot = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))[0]
    verts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float) @ rot.T
    return Mesh(verts, _PLATE_FACES, uvs=uvs, normal_map=normal_map)


def _build_with(monkeypatch, program, option):
    """From here on, clkernels/``program``.cl is built with ``option`` too (the code path a
    change replaced)."""
    kernel = V.pcl.kernel

    def with_option(ctx, prog, name, options=()):
        if prog == program:
            options = tuple(options) + (option,)
        return kernel(ctx, prog, name, options)

    monkeypatch.setattr(V.pcl, "kernel", with_option)


def _build_emit_with(monkeypatch, option):
    _build_with(monkeypatch, "emit", option)


def test_transposed_merge_order_halves_a_plates_records_and_keeps_its_bits(monkeypatch):
    # a chunk of one large triangle is a strip across the unit square whose consecutive
    # samples alternate between the two halves of u1; the merge visits it with stride
    # PV_MERGE_S (emit.cl), so the cache's last entry hits and evicts less. The order is
    # the merge's only: same samples, same sums, same volume.
    # With the 16-entry cache it was built for the transposed order halves the records; the
    # 32-entry default evicts less either way, and the order still saves a third.
    # (-DPV_PLAIN_ORDER: chunks in point order, the strips; the default band order's tiles
    # are compact already, test_band_order_... below.) The visit order is the hashed merge's
    # (-DPV_MERGE_HASHED; the direct merge's entries do not depend on it).
    plate = _plate(3)
    _build_emit_with(monkeypatch, "-DPV_MERGE_HASHED")
    _build_emit_with(monkeypatch, "-DPV_PLAIN_ORDER")
    a = pyvox.voxelize(plate, resolution=128, progress=False)
    _build_emit_with(monkeypatch, "-DPV_MERGE_S=1u")
    b = pyvox.voxelize(plate, resolution=128, progress=False)
    assert a.stats["samples"] == b.stats["samples"] > 10 ** 6
    assert 1.5 * a.stats["records"] < b.stats["records"]
    assert _same(a, b)
    monkeypatch.undo()
    _build_emit_with(monkeypatch, "-DPV_MERGE_HASHED")
    _build_emit_with(monkeypatch, "-DPV_PLAIN_ORDER")
    _build_emit_with(monkeypatch, "-DPV_AGG_SLOTS=16")
    _build_emit_with(monkeypatch, "-DPV_AGG_HASH_BITS=6")
    c = pyvox.voxelize(plate, resolution=128, progress=False)
    _build_emit_with(monkeypatch, "-DPV_MERGE_S=1u")
    d = pyvox.voxelize(plate, resolution=128, progress=False)
    assert 2 * c.stats["records"] < 1.05 * d.stats["records"]
    assert a.stats["records"] < c.stats["records"]  # the larger cache: fewer records
    assert _same(a, c) and _same(a, d)


@pytest.mark.parametrize("scene", ["plate", "sphere", "normal-map"])
def test_band_order_cuts_records_and_keeps_the_bits(monkeypatch, scene):
    # emit.cl pv_sample_j: a triangle of n >= 4 chunks of samples is cut into chunks band
    # by band (K = 2^kb bands of u1, K^2 chunks <= n), so a chunk is a compact tile of the
    # square, not a strip across it: fewer voxels a chunk, fewer records. A bijection of the
    # point indices: the same samples, the same volume bit for bit, in one batch or many
    # (multi-block triangles look their blocks up per sample), whatever the chunk size.
    if scene == "plate":
        prim, kw = _plate(5), dict(resolution=128)
    elif scene == "sphere":  # large triangles of several sizes, split at 32 voxels
        prim, kw = _mesh(1), dict(resolution=128)
    else:
        prim, kw = _mapped_scene("plate"), dict(resolution=128)
    a = pyvox.voxelize(prim, progress=False, **kw)
    a_b = pyvox.voxelize(prim, progress=False, memory_budget=48 << 20, **kw)
    monkeypatch.setattr(V, "TRI_CHUNK", 256)
    a_256 = pyvox.voxelize(prim, progress=False, **kw)
    monkeypatch.undo()
    _build_emit_with(monkeypatch, "-DPV_PLAIN_ORDER")
    b = pyvox.voxelize(prim, progress=False, **kw)
    assert a.stats["samples"] == b.stats["samples"] > 10 ** 6
    assert a_b.stats["batches"] >= 2
    assert 1.2 * a.stats["records"] < b.stats["records"]
    assert _same(a, b) and _same(a, a_b) and _same(a, a_256)


@pytest.mark.parametrize("scene", ["sphere", "normal-map"])
def test_chunk_sizes_give_the_same_bits(monkeypatch, scene):
    # TRI_CHUNK (512 on CPU devices, 256 elsewhere) only groups samples into records: integer
    # sums, the same volume; longer chunks merge more, so fewer records
    m = _mesh() if scene == "sphere" else _mapped_scene("plate")
    kw = dict(resolution=80, voxels_per_block=8)
    out = {}
    for L in (64, 256, 512):
        monkeypatch.setattr(V, "TRI_CHUNK", L)
        out[L] = pyvox.voxelize(m, progress=False, **kw)
    monkeypatch.setattr(V, "TRI_CHUNK", 12)
    with pytest.raises(ValueError, match="TRI_CHUNK"):
        pyvox.voxelize(m, progress=False, **kw)
    assert out[64].stats["records"] > out[256].stats["records"] > out[512].stats["records"]
    assert _same(out[64], out[256]) and _same(out[64], out[512])


def test_merge_cache_of_partial_lines_does_not_build(monkeypatch):
    # the host's record-slot bound pads one flush a chunk: a full cache must flush whole
    # 16-slot lines, so emit.cl refuses a PV_AGG_SLOTS that is not a multiple of 16
    from pyvox.errors import BuildError
    _build_emit_with(monkeypatch, "-DPV_AGG_SLOTS=24")
    with pytest.raises(BuildError, match="PV_AGG_SLOTS"):
        pyvox.voxelize(_mesh(2), resolution=32, progress=False)


@pytest.mark.parametrize("mapped", [False, True], ids=["flat", "normal-map"])
def test_hashed_merge_cache_gives_the_linear_scans_bits(monkeypatch, mapped):
    # the merge finds a sample's entry by one probe of a hashed index (emit.cl); a collision
    # can leave two records of one (voxel, orientation, triangle), which must sum to the
    # bits of one. -DPV_AGG_LINEAR builds the scan it replaced. A random normal map gives
    # every sample its own orientation: nearly every sample misses.
    nmap = None
    if mapped:
        nmap = np.random.default_rng(6).uniform(0.2, 0.8, size=(64, 64, 3)).astype(np.float32)
        nmap[..., 2] = 1.0
    plate = _plate(5, uvs=np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float), normal_map=nmap)
    monkeypatch.setattr(V, "LIST_RECORDS", False)  # the (voxel, orientation, triangle) cache
    a = pyvox.voxelize(plate, resolution=64, progress=False)
    _build_emit_with(monkeypatch, "-DPV_AGG_LINEAR")
    b = pyvox.voxelize(plate, resolution=64, progress=False)
    assert a.stats["samples"] == b.stats["samples"] > 10 ** 5
    if mapped:
        assert a.stats["records"] > 0.5 * a.stats["samples"]  # the map defeats the merging
    else:
        assert a.stats["records"] > b.stats["records"]  # collisions left twins: the case is exercised
    assert _same(a, b)


def test_flat_merge_keyed_without_orientation_gives_the_same_records(monkeypatch):
    # without a normal map a sample's orientation is its triangle's, so the merge keys its
    # entries by (voxel, triangle) alone; -DPV_MERGE_KEYS_ORIENT hashes and compares the
    # orientation as well, as before: the same records (two materials: per-triangle ids).
    # Both through the hashed merge (the direct merge, keyed by (voxel, triangle) too, is the
    # default: the same volume)
    s = _mesh(3)
    prim = [_mesh(), Mesh(s.vertices * 0.3 + 0.4, s.faces)]
    kw = dict(resolution=96, voxels_per_block=16)
    direct = pyvox.voxelize(prim, progress=False, **kw)
    _build_emit_with(monkeypatch, "-DPV_MERGE_HASHED")
    a = pyvox.voxelize(prim, progress=False, **kw)
    _build_emit_with(monkeypatch, "-DPV_MERGE_KEYS_ORIENT")
    b = pyvox.voxelize(prim, progress=False, **kw)
    assert a.stats["samples"] == b.stats["samples"] > 10 ** 5 and len(np.unique(a.material)) == 2
    assert abs(a.stats["records"] - b.stats["records"]) < 0.01 * a.stats["records"]  # hash collisions differ
    assert _same(a, b) and _same(a, direct)


@pytest.mark.parametrize("scene", ["plate", "large-sphere"])
def test_home_block_keys_in_vector_form_give_the_per_lane_keys(monkeypatch, scene):
    # a step of one multi-block triangle whose eight samples all lie in its home block gets
    # its keys in vector form (pv_keys8u); -DPV_KEYS_PER_LANE looks every lane up as before.
    # The plate's two triangles cross blocks (8-voxel blocks), as do the sphere's large ones.
    m, kw = (_plate(9), dict(resolution=80, voxels_per_block=8)) if scene == "plate" else (_mesh(1), dict(resolution=128))
    a = pyvox.voxelize(m, progress=False, **kw)
    a_b = pyvox.voxelize(m, progress=False, memory_budget=(6 if scene == "plate" else 48) << 20, **kw)
    _build_emit_with(monkeypatch, "-DPV_KEYS_PER_LANE")
    b = pyvox.voxelize(m, progress=False, **kw)
    assert a.stats["samples"] == b.stats["samples"] > 10 ** 5 and a_b.stats["batches"] > 1
    assert a.stats["records"] == b.stats["records"]
    assert _same(a, b) and _same(a, a_b)


@pytest.mark.parametrize("scene", ["plate", "large-sphere", "normal-map-plate"])
def test_cached_block_keys_give_the_uncached_keys(monkeypatch, scene):
    # pv_keys8c: a multi-block triangle's blocks cached (key, batch-local block, origin) and
    # found by vector compares, where pv_keys8u probed the hash set lane by lane
    # (-DPV_KEYS_UNCACHED). The plate's two triangles cross up to 100 8-voxel blocks each,
    # so a 2-entry cache (-DPV_BCACHE=2) replaces entries on nearly every step; the small
    # budget puts a triangle's blocks in several batches (blocks of other batches cached as
    # such). The same keys: the same records and volume.
    if scene == "large-sphere":
        m, kw = _mesh(1), dict(resolution=128)
    else:
        nmap = np.random.default_rng(5).uniform(0.1, 0.9, size=(17, 13, 3)).astype(np.float32)
        m = (_plate(9) if scene == "plate" else
             _plate(9, uvs=np.array([[-0.4, 0], [1.3, 0], [1.3, 1.7], [-0.4, 1.7]], float), normal_map=nmap))
        kw = dict(resolution=80, voxels_per_block=8)
    budget = (48 if scene == "large-sphere" else 6) << 20
    out = {}
    for opt in (None, "-DPV_BCACHE=2", "-DPV_KEYS_UNCACHED"):
        if opt:
            monkeypatch.undo()
            _build_emit_with(monkeypatch, opt)
        out[opt] = (pyvox.voxelize(m, progress=False, **kw), pyvox.voxelize(m, progress=False, memory_budget=budget, **kw))
    a, a_b = out[None]
    assert a.stats["samples"] > 10 ** 5 and a_b.stats["batches"] > 1
    for opt in ("-DPV_BCACHE=2", "-DPV_KEYS_UNCACHED"):
        b, b_b = out[opt]
        assert b.stats["records"] == a.stats["records"] and b_b.stats["records"] == a_b.stats["records"]
        assert _same(a, b) and _same(a_b, b_b)
    assert _same(a, a_b)


@pytest.mark.parametrize("scene", ["sphere-materials", "fabric"])
def test_gather_cache_sizes_give_the_same_bits(monkeypatch, scene):
    # gather.cl's span cache (PV_GCACHE, 1; 8 before) only turns a bin's atomics into one
    # add: the segments hold the same records in another order, integer sums, the same bits
    if scene == "fabric":
        prim, kw = _small_fabric()
    else:
        s = _mesh(3)
        prim, kw = [_mesh(), Mesh(s.vertices * 0.3 + 0.4, s.faces)], dict(resolution=96, voxels_per_block=16)
    a = pyvox.voxelize(prim, progress=False, **kw)
    _build_with(monkeypatch, "gather", "-DPV_GCACHE=8")
    b = pyvox.voxelize(prim, progress=False, **kw)
    assert a.stats["samples"] == b.stats["samples"] > 10 ** 5
    assert _same(a, b)


def test_normal_map_wrap_by_compare_gives_the_modulo_bits(monkeypatch):
    # emit.cl wraps the bilinear texel indices by a compare (they are at most one texel
    # outside the map); -DPV_MAP_MODULO builds the integer-modulo wrap it replaced. UVs from
    # -1.3 to 2.7 repeat the map and cross every edge, negative ones included.
    uvs = np.array([[-1.3, -1.3], [2.7, -1.3], [2.7, 2.7], [-1.3, 2.7]])
    nmap = np.random.default_rng(12).uniform(0.1, 0.9, size=(7, 5, 3)).astype(np.float32)  # odd sizes
    a = pyvox.voxelize(_plate(11, uvs=uvs, normal_map=nmap), resolution=48, progress=False)
    flat = pyvox.voxelize(_plate(11), resolution=48, progress=False)
    assert not np.array_equal(a.sggx, flat.sggx)  # the map is in play
    _build_emit_with(monkeypatch, "-DPV_MAP_MODULO")
    b = pyvox.voxelize(_plate(11, uvs=uvs, normal_map=nmap), resolution=48, progress=False)
    assert _same(a, b)


def test_packed_texels_decode_to_the_float_of_every_byte(ctx):
    # pv/texel.h: an 8-bit map's texels go to the device as bytes; pv_u8_unit (scalar and
    # float8) must give back the float32 k / 255 of numpy's correctly rounded division for
    # every k (a plain product by 1/255 misses 126 of the 256)
    import pyopencl as cl
    from pyvox import cl as pcl
    from pyvox.mesh import UNIT_BYTES, _pack_unit_bytes
    src = """#include <pv/texel.h>
    __kernel void f(__global float *a, __global float *b) {
        uint k = get_global_id(0);
        a[k] = pv_u8_unit(k);
        if (k % 8u == 0u) vstore8(pv_u8_unit8((uint8)(k) + (uint8)(0u, 1u, 2u, 3u, 4u, 5u, 6u, 7u)), 0, b + k);
    }"""
    prg = pcl.build_source(ctx, src, "texel_test.cl")
    q = cl.CommandQueue(ctx)
    mf = cl.mem_flags
    a, b = (cl.Buffer(ctx, mf.WRITE_ONLY, 4 * 256) for _ in range(2))
    prg.f(q, (256,), None, a, b)
    ha, hb = np.empty(256, np.float32), np.empty(256, np.float32)
    cl.enqueue_copy(q, ha, a)
    cl.enqueue_copy(q, hb, b)
    want = np.arange(256, dtype=np.float32) / np.float32(255)
    assert np.array_equal(UNIT_BYTES.view(np.uint32), want.view(np.uint32))
    assert np.array_equal(ha.view(np.uint32), want.view(np.uint32))
    assert np.array_equal(hb.view(np.uint32), want.view(np.uint32))
    assert not np.array_equal((np.arange(256, dtype=np.float32) * np.float32(1 / 255)).view(np.uint32),
                              want.view(np.uint32))
    # the host packs a map of such values, and declines any other
    img = np.random.default_rng(3).integers(0, 256, size=(5, 7, 3))
    packed = _pack_unit_bytes(UNIT_BYTES[img])
    assert packed.dtype == np.uint32 and packed.shape == (5, 7)
    assert np.array_equal(packed, img[..., 0] | (img[..., 1] << 8) | (img[..., 2] << 16))
    off = UNIT_BYTES[img].copy()
    off[2, 3, 1] = np.nextafter(off[2, 3, 1], np.float32(1))
    assert _pack_unit_bytes(off) is None


@pytest.mark.parametrize("scene", ["normal-map", "fabric"])
def test_lane_builtins_give_the_library_calls_bits(monkeypatch, scene):
    # pv/common.h: the float8 layouts take fma and sqrt lane by lane from clang's scalar
    # builtins (one vfmadd / vsqrtps) where PoCL calls its library out of line; both are
    # correctly rounded, so the map's texel decode and normalisation (emission) and the
    # fits' decodes, rotations and projected areas give the same bits (-DPV_LIBRARY_CALLS
    # builds the calls)
    if scene == "normal-map":
        img = np.random.default_rng(41).integers(0, 256, size=(33, 27, 3))
        prim = _plate(19, uvs=np.array([[0, 0], [2.1, 0], [2.1, 1.9], [0, 1.9]], float),
                      normal_map=(img / 255.0).astype(np.float32))
        kw = dict(resolution=64, voxels_per_block=8)
        monkeypatch.setattr(V, "FIT_EIGHT", "terms")
    else:
        prim, kw = _small_fabric()
        monkeypatch.setattr(V, "FIT_EIGHT", True)
    a = pyvox.voxelize(prim, progress=False, **kw)
    kernel = V.pcl.kernel
    monkeypatch.setattr(V.pcl, "kernel", lambda ctx, prog, name, options=(): kernel(
        ctx, prog, name, tuple(options) + ("-DPV_LIBRARY_CALLS",)))
    b = pyvox.voxelize(prim, progress=False, **kw)
    assert a.stats["samples"] > 10 ** 5
    if scene == "normal-map":
        assert "normal_map_bytes" in a.stats["passes"] and "voxel_fit_terms" in a.stats["fit_layout"]
    else:
        assert "voxel_fit8" in a.stats["fit_layout"]
    assert _same(a, b)


def _uv_sphere_mesh(nmap, sub=4):
    """An icosphere (small triangles: chunks over several of them) with spherical UVs
    crossing the map's edges."""
    s = _mesh(sub)
    v = s.vertices / np.linalg.norm(s.vertices, axis=1, keepdims=True)
    uvs = np.stack([2.0 * np.arctan2(v[:, 1], v[:, 0]) / np.pi, 1.5 * v[:, 2]], 1)
    return Mesh(s.vertices, s.faces, uvs=uvs, normal_map=nmap)


@pytest.mark.parametrize("scene", ["plate", "sphere"])
def test_packed_normal_map_gives_the_float_maps_bits(monkeypatch, scene):
    # an 8-bit map goes to the device as packed bytes (PACKED_MAPS; emit.cl PV_MAP_U8) and
    # decodes to the floats the float map holds: the same volume, bit for bit. The sphere's
    # chunks span several triangles (pv_map_orient8v: each lane its own triangle's UVs and
    # frame), the plate's one triangle (pv_map_orient8).
    img = np.random.default_rng(31).integers(0, 256, size=(37, 29, 3))
    img[4:20, 3:15] = (128, 128, 255)  # a flat patch
    nmap = (img.astype(np.float32) / 255.0).astype(np.float32)
    if scene == "plate":
        m = _plate(17, uvs=np.array([[-0.3, 0], [1.7, 0], [1.7, 2.2], [-0.3, 2.2]], float), normal_map=nmap)
    else:
        m = _uv_sphere_mesh(nmap)
    assert m.packed_normal_map() is not None
    kw = dict(resolution=64, voxels_per_block=8)
    a = pyvox.voxelize(m, progress=False, **kw)
    monkeypatch.setattr(V, "PACKED_MAPS", False)
    b = pyvox.voxelize(m, progress=False, **kw)
    assert "normal_map_bytes" in a.stats["passes"] and "normal_map_bytes" not in b.stats["passes"]
    flat = pyvox.voxelize(Mesh(m.vertices, m.faces), progress=False, **kw)
    assert a.stats["samples"] == b.stats["samples"] > 10 ** 5
    assert not np.array_equal(a.sggx, flat.sggx)  # the map is in play
    assert _same(a, b)
    with pytest.raises(ValueError, match="read-only"):
        m.normal_map[0, 0, 0] = 0.5  # the packed form stays the map's


@pytest.mark.parametrize("scene", ["sphere", "plate", "normal-map", "normal-map-sphere"])
def test_chunk_and_group_emitters_give_the_same_records(monkeypatch, scene):
    # emit.cl has two layouts of one emission: a work-group a chunk, a work-item a sample
    # (pv_emit_group, for GPUs) and a work-item a chunk placing eight samples a step in
    # float8 (pv_emit_chunk, PoCL's CPU device). Same samples, cells, orientations and merge:
    # the same records and volume. The sphere's small triangles share chunks (the scalar
    # branch); the plate's two triangles cross blocks (hash lookups per lane). The group
    # layout merges through the hashed index: the records are compared with the chunk
    # layout's hashed merge (-DPV_MERGE_HASHED), the volume with its direct merge too.
    if scene == "sphere":
        m, kw = _mesh(), dict(resolution=96, voxels_per_block=16)
    elif scene == "normal-map-sphere":  # chunks over several small triangles, each lane its own map frame
        nmap = np.random.default_rng(10).uniform(0.1, 0.9, size=(23, 31, 3)).astype(np.float32)
        m, kw = _uv_sphere_mesh(nmap), dict(resolution=96, voxels_per_block=16)
    else:
        nmap = None
        if scene == "normal-map":
            nmap = np.random.default_rng(8).uniform(0.1, 0.9, size=(33, 47, 3)).astype(np.float32)
        m = _plate(9, uvs=np.array([[-0.4, 0], [1.3, 0], [1.3, 1.7], [-0.4, 1.7]], float), normal_map=nmap)
        kw = dict(resolution=80, voxels_per_block=8)
    out = {}
    monkeypatch.setattr(V.MeshNodes, "chunk_emit", True)
    direct = pyvox.voxelize(m, progress=False, **kw)
    _build_emit_with(monkeypatch, "-DPV_MERGE_HASHED")
    for flag in (False, True):
        monkeypatch.setattr(V.MeshNodes, "chunk_emit", flag)
        out[flag] = pyvox.voxelize(m, progress=False, **kw)
        out[flag, "batched"] = pyvox.voxelize(m, progress=False, memory_budget=6 << 20, **kw)
    a, b = out[False], out[True]
    assert _same(a, direct)
    assert a.stats["samples"] == b.stats["samples"] > 10 ** 5
    assert a.stats["records"] == b.stats["records"] and a.stats["mask_overflow"] == b.stats["mask_overflow"] == 0
    if scene.startswith("normal-map"):  # nearly every sample its own orientation: listed, few records
        assert a.stats["records"] < 0.1 * a.stats["samples"] and a.stats["list_overflow"] == 0
    assert _same(a, b)
    assert out[False, "batched"].stats["batches"] > 1
    assert _same(out[False, "batched"], a) and _same(out[True, "batched"], a)


@pytest.mark.parametrize("scene", ["sphere", "large-sphere", "normal-map-sphere"])
def test_one_triangle_steps_of_shared_chunks_give_the_per_lane_records(monkeypatch, scene):
    # pv_emit_chunk, a chunk over several triangles: a step of eight samples of one triangle
    # broadcasts its data (-DPV_MULTI_PER_LANE reads it lane by lane, as every step did).
    # The same samples (band order included: the large sphere's triangles span 4 chunks
    # and more), keys (one block or hash lookups), orientations: the same records, the same
    # volume, in one batch or several
    if scene == "sphere":
        m, kw = _mesh(), dict(resolution=96, voxels_per_block=16)
    elif scene == "large-sphere":
        m, kw = _mesh(1), dict(resolution=128)
    else:
        nmap = np.random.default_rng(12).uniform(0.1, 0.9, size=(23, 31, 3)).astype(np.float32)
        m, kw = _uv_sphere_mesh(nmap), dict(resolution=96, voxels_per_block=16)
    a = pyvox.voxelize(m, progress=False, **kw)
    a_b = pyvox.voxelize(m, progress=False, memory_budget=(48 if scene == "large-sphere" else 6) << 20, **kw)
    _build_emit_with(monkeypatch, "-DPV_MULTI_PER_LANE")
    b = pyvox.voxelize(m, progress=False, **kw)
    assert a.stats["samples"] == b.stats["samples"] > 10 ** 5
    assert a.stats["records"] == b.stats["records"]
    assert a_b.stats["batches"] > 1
    assert _same(a, b) and _same(a, a_b)


def _small_fabric(**kw):
    """A flat fabric of 3 x 3 yarns, 2 plies of 6 fibers, at resolution 96 in 16-voxel blocks
    and 60 subdivisions (``kw`` adds voxelize arguments): (prim, voxelize kwargs)."""
    import pyvox.procedural
    prim = pyvox.procedural.fabric("flat", n_warp=3, n_weft=3, plies=2, fibers_per_ply=6)
    return prim, dict(resolution=96, voxels_per_block=16, subdivisions=60, **kw)


@pytest.mark.parametrize("steps", ["squared", "plain"])
@pytest.mark.parametrize("scene", ["sphere", "fabric"])
def test_power_step_axes_give_the_jacobi_lobes(monkeypatch, scene, steps):
    # pv_eigen_axes3 (power steps and one 2x2 rotation, Jacobi when they do not converge)
    # replaces cyclic Jacobi in the leaf fit: the same lobes to float32 rounding, on a
    # curved surface (where neighbouring normals differ) and on crossing fibers; the steps
    # of (S / tr)^4 (default) or of S (-DPV_POWER_PLAIN)
    import pyvox.procedural
    if scene == "sphere":
        prim, kw = _mesh(4), dict(resolution=96)
    else:
        prim = pyvox.procedural.fabric("flat", n_warp=3, n_weft=3, plies=2, fibers_per_ply=6)
        kw = dict(resolution=128, voxels_per_block=16, subdivisions=60)
    if steps == "plain":
        _build_with(monkeypatch, "fit", "-DPV_POWER_PLAIN")
    a = pyvox.voxelize(prim, progress=False, **kw)
    monkeypatch.undo()
    _build_with(monkeypatch, "fit", "-DPV_FIT_JACOBI")
    b = pyvox.voxelize(prim, progress=False, **kw)
    assert np.array_equal(a.coords, b.coords) and len(a) > 10 ** 4
    # measured: 4.8e-7 (both scenes, squared steps; sphere, plain), 2.3e-6 (fabric, plain)
    assert np.abs(a.sggx - b.sggx).max() < 1e-5


@pytest.mark.parametrize("scene", ["sphere-materials", "normal-map", "fabric", "fabric-adaptive"])
def test_eight_voxel_fit_gives_the_one_voxel_fits_bits(monkeypatch, scene):
    # fit.cl voxel_fit8 (CPU devices: eight voxels a work-item, float8 lanes) against
    # voxel_fit (one a work-item): the same operations lane for lane, so the same lobes,
    # sample counts and materials bit for bit. Materials; a normal map (a record a sample,
    # many a voxel: the steps past the kept terms are read again); crossing fibers (lanes
    # whose power steps fail take Jacobi) with sample and moment records.
    import pyvox.procedural
    if scene == "sphere-materials":
        a, b = _mesh(3), _mesh(4)
        b = Mesh(b.vertices * 0.8 + 0.3, b.faces)
        prim, kw = [a, b], dict(resolution=64)
    elif scene == "normal-map":
        nmap = np.random.default_rng(4).uniform(0.1, 0.9, size=(40, 40, 3)).astype(np.float32)
        prim, kw = _plate(2, uvs=np.array([[0, 0], [3, 0], [3, 3], [0, 3]], float), normal_map=nmap), dict(resolution=24)
    else:
        prim = pyvox.procedural.fabric("flat", n_warp=3, n_weft=3, plies=2, fibers_per_ply=6)
        kw = dict(resolution=96, voxels_per_block=16, subdivisions=60 if scene == "fabric" else None)
    out = {}
    layouts = (False, True) if scene.startswith("fabric") else (False, True, "terms")  # terms: no moments
    if scene == "normal-map":
        monkeypatch.setattr(V, "LIST_RECORDS", False)  # a record a sample (the lists: below)
    for flag in layouts:
        monkeypatch.setattr(V, "FIT_EIGHT", flag)
        out[flag] = pyvox.voxelize(prim, progress=False, **kw)
        assert out[flag].stats["fit_layout"] == {False: "voxel_fit", True: "voxel_fit8", "terms": "voxel_fit_terms"}[flag]
    a = out[False]
    assert len(a) > 500
    if scene == "normal-map":
        assert a.stats["records"] > 20 * len(a)  # many records a voxel
    if scene == "sphere-materials":
        assert len(np.unique(a.material)) == 2
    for flag in layouts[1:]:
        assert _same(a, out[flag])
    if scene.startswith("fabric"):
        monkeypatch.setattr(V, "FIT_EIGHT", "terms")
        with pytest.raises(ValueError, match="moment records"):
            pyvox.voxelize(prim, progress=False, **kw)


def _mapped_scene(kind):
    """A normal-mapped scene: a plate (two large triangles, UVs repeating a random map) or
    that plate with a second, unmapped mesh (two materials)."""
    nmap = np.random.default_rng(21).uniform(0.1, 0.9, size=(48, 40, 3)).astype(np.float32)
    nmap[8:30, 5:25] = (0.5, 0.5, 1.0)  # a flat patch: runs of one orientation
    plate = _plate(13, uvs=np.array([[0, 0], [2.5, 0], [2.5, 2.5], [0, 2.5]], float), normal_map=nmap)
    if kind == "plate":
        return plate
    s = _mesh(3)
    return [plate, Mesh(s.vertices * 0.3 + 0.4, s.faces)]


@pytest.mark.parametrize("scene", ["plate", "plate-and-sphere"])
def test_orientation_lists_give_the_per_orientation_records_bits(monkeypatch, scene):
    # emit.cl PV_LIST_RECORDS: with a normal map, a chunk's samples of one voxel and triangle
    # become one record whose orientations go to olist as runs (orientation, count). The fit
    # (each layout) adds the same integer terms as records of one orientation each: the same
    # volume bit for bit, in one batch or several, with far fewer records to sort.
    prim = _mapped_scene(scene)
    kw = dict(resolution=72, voxels_per_block=8)
    out = {}
    for lists in (False, None):
        monkeypatch.setattr(V, "LIST_RECORDS", lists)
        for layout in (False, True, "terms"):
            monkeypatch.setattr(V, "FIT_EIGHT", layout)
            out[lists, layout] = pyvox.voxelize(prim, progress=False, **kw)
        out[lists, "batched"] = pyvox.voxelize(prim, progress=False, memory_budget=8 << 20, **kw)
    ref = out[False, False]
    assert ref.stats["samples"] > 10 ** 5 and len(ref) > 2000
    assert out[None, False].stats["records"] * 4 < ref.stats["records"]
    assert out[None, False].stats["list_overflow"] == 0
    assert "orientation_lists" in out[None, False].stats["passes"] and "orientation_lists" not in ref.stats["passes"]
    assert out[None, "batched"].stats["batches"] > 1
    if scene == "plate-and-sphere":
        assert len(np.unique(ref.material)) == 2
    for k, v in out.items():
        assert v.stats["samples"] == ref.stats["samples"]
        assert _same(ref, v), k


def test_steps_of_other_batches_skip_the_lookup_and_keep_the_bits(monkeypatch):
    # emit.cl: a step of eight samples that all fall in other batches' blocks (a triangle
    # across batches is placed in each) takes no map lookup; the merges skip those samples,
    # so the volume is the one that looks every step up (-DPV_LOOKUP_EVERY_STEP), in one
    # batch or many (the plate's two triangles cross every batch)
    prim = _mapped_scene("plate-and-sphere")
    kw = dict(resolution=72, voxels_per_block=8, progress=False)
    out = {}
    for budget in (None, 8 << 20):
        out["skip", budget] = pyvox.voxelize(prim, memory_budget=budget, **kw)
    _build_emit_with(monkeypatch, "-DPV_LOOKUP_EVERY_STEP")
    for budget in (None, 8 << 20):
        out["every", budget] = pyvox.voxelize(prim, memory_budget=budget, **kw)
    ref = out["every", None]
    assert ref.stats["batches"] == 1 and out["skip", 8 << 20].stats["batches"] > 4
    assert "orientation_lists" in ref.stats["passes"] and len(ref) > 2000
    for k, v in out.items():
        assert v.stats["samples"] == ref.stats["samples"] and _same(ref, v), k


@pytest.mark.parametrize("layout", [False, True, "terms"])
def test_one_orientation_lists_as_plain_records_keep_the_bits(monkeypatch, layout):
    # emit.cl pv_agg_flush: an entry whose samples all share one orientation word (the map's
    # flat patch, texels of one value) is written as a mask record of count c, not a list of
    # c equal words (-DPV_LIST_UNIFORM_AS_LISTS): the fit's c x term is the list's sum, so
    # the same volume with fewer listed samples, in one batch or several
    prim = _mapped_scene("plate-and-sphere")
    kw = dict(resolution=72, voxels_per_block=8)
    monkeypatch.setattr(V, "FIT_EIGHT", layout)
    a = pyvox.voxelize(prim, progress=False, **kw)
    ab = pyvox.voxelize(prim, progress=False, memory_budget=8 << 20, **kw)
    _build_emit_with(monkeypatch, "-DPV_LIST_UNIFORM_AS_LISTS")
    b = pyvox.voxelize(prim, progress=False, **kw)
    assert ab.stats["batches"] > 1 and a.stats["list_overflow"] == b.stats["list_overflow"] == 0
    assert a.stats["records"] == b.stats["records"]
    assert b.stats["list_samples"] > a.stats["list_samples"] + 1000 > 2000  # the flat patch's
    assert _same(a, b) and _same(a, ab)


def test_list_groups_read_in_place_give_the_queued_terms_bits(monkeypatch):
    # fit.cl voxel_fit_terms adds a list's whole groups of eight words straight from olist
    # (one sample a lane, no run test); -DPV_LIST_QUEUED queues every word as before (runs
    # of equal words one term): integer sums, the same bits
    prim = _mapped_scene("plate-and-sphere")
    kw = dict(resolution=72, voxels_per_block=8)
    monkeypatch.setattr(V, "FIT_EIGHT", "terms")
    a = pyvox.voxelize(prim, progress=False, **kw)
    kernel = V.pcl.kernel
    monkeypatch.setattr(V.pcl, "kernel", lambda ctx, prog, name, options=(): kernel(
        ctx, prog, name, tuple(options) + (("-DPV_LIST_QUEUED",) if prog == "fit" else ())))
    b = pyvox.voxelize(prim, progress=False, **kw)
    assert "orientation_lists" in a.stats["passes"] and "voxel_fit_terms" in a.stats["fit_layout"]
    assert a.stats["samples"] > 8 * a.stats["records"]  # lists of eight words and more
    assert _same(a, b)


@pytest.mark.parametrize("layout", [False, "terms"])
def test_lists_without_the_maps_lookup_give_the_flat_volumes_bits(monkeypatch, layout):
    # MAP_LOOKUP False (emit.cl PV_MAP_NO_LOOKUP, what benchmarks/bench_map_cost.py uses to
    # price the lookup): a mapped mesh's samples keep their triangle's orientation but still
    # go through the orientation lists; their integer terms must be the flat-shaded volume's
    # (no map, no lists) bit for bit, in one batch or several
    prim = _mapped_scene("plate-and-sphere")
    flat = [Mesh(prim[0].vertices, prim[0].faces, uvs=prim[0].uvs), prim[1]]
    kw = dict(resolution=72, voxels_per_block=8)
    monkeypatch.setattr(V, "FIT_EIGHT", layout)
    ref = pyvox.voxelize(flat, progress=False, **kw)
    mapped = pyvox.voxelize(prim, progress=False, **kw)
    monkeypatch.setattr(V, "MAP_LOOKUP", False)
    for budget in (None, 8 << 20):
        v = pyvox.voxelize(prim, progress=False, memory_budget=budget, **kw)
        assert "orientation_lists" in v.stats["passes"] and "orientation_lists" not in ref.stats["passes"]
        assert budget is None or v.stats["batches"] > 1
        assert _same(ref, v), budget
    assert not np.array_equal(mapped.sggx, ref.sggx)  # the map does change the lobes


def test_map_reuse_keeps_the_samples_and_moves_only_the_lobes(monkeypatch):
    # MAP_REUSE k (emit.cl PV_MAP_REUSE, what benchmarks/bench_map_rate.py --reuse prices):
    # a chunk of one triangle looks the map up every k-th step and reuses those words, so
    # the samples' positions -- voxels, counts, coverage, occupancy -- are the default's
    # bits; only the lobes move, and further the fewer the lookups
    prim = _mapped_scene("plate")
    kw = dict(resolution=64, voxels_per_block=8)
    ref = pyvox.voxelize(prim, progress=False, **kw)
    w = np.array([1, 1, 1, 2, 2, 2], np.float64)
    err = {}
    for k in (2, 8):
        monkeypatch.setattr(V, "MAP_REUSE", k)
        v = pyvox.voxelize(prim, progress=False, **kw)
        assert np.array_equal(v.coords, ref.coords) and np.array_equal(v.coverage, ref.coverage)
        assert np.array_equal(v.occupancy, ref.occupancy) and v.stats["samples"] == ref.stats["samples"]
        d = np.sqrt((((v.sggx - ref.sggx).astype(np.float64)) ** 2 * w).sum(1) / (ref.sggx.astype(np.float64) ** 2 * w).sum(1))
        err[k] = float(np.median(d))
    assert 0 < err[2] < err[8], err  # a random map: 0.09 and 0.38 here
    monkeypatch.setattr(V, "MAP_REUSE", 0)
    with pytest.raises(ValueError, match="MAP_REUSE"):
        pyvox.voxelize(prim, progress=False, **kw)
    monkeypatch.setattr(V, "MAP_REUSE", 2)
    monkeypatch.setattr(V.MeshNodes, "chunk_emit", False)  # the GPUs' layout: not modelled there
    with pytest.raises(ValueError, match="CPU emission layout"):
        pyvox.voxelize(prim, progress=False, **kw)


def _two_planes(n):
    """Two planes (z = 0.3 and 0.7) of n x n quads, their faces interleaved in index order,
    the lower plane's faces mapped (a smooth 16 x 16 map), the upper's not; and the same
    mesh without the map."""
    g = np.stack(np.meshgrid(np.linspace(0.1, 0.9, n + 1), np.linspace(0.1, 0.9, n + 1), indexing="ij"), -1).reshape(-1, 2)
    q = np.arange(n * n)
    a = (q // n) * (n + 1) + q % n
    quad = np.concatenate([np.stack([a, a + n + 1, a + n + 2], 1), np.stack([a, a + n + 2, a + 1], 1)])
    verts = np.concatenate([np.c_[g, np.full(len(g), 0.3)], np.c_[g, np.full(len(g), 0.7)]])
    faces = np.empty((2 * len(quad), 3), np.int64)
    faces[0::2], faces[1::2] = quad, quad + len(g)  # lower and upper faces interleaved
    u = (np.arange(16) + 0.5) / 16  # a smooth map: normals tilted by up to ~17 degrees
    tx, ty = 0.3 * np.sin(2 * np.pi * u)[None, :], 0.3 * np.cos(2 * np.pi * u)[:, None]
    t = np.stack(np.broadcast_arrays(tx, ty, np.ones((16, 16))), -1)
    nmap = (0.5 + 0.5 * t / np.linalg.norm(t, axis=-1, keepdims=True)).astype(np.float32)
    mapped = np.zeros(len(faces), bool)
    mapped[0::2] = True
    return (Mesh(verts, faces, uvs=np.concatenate([g, g]), normal_map=nmap, map_faces=mapped), Mesh(verts, faces))


@pytest.mark.parametrize("n", [24, 8])
def test_map_reuse_stays_within_a_triangle(monkeypatch, n):
    # MAP_REUSE: a step takes the previous step's words only where both are one triangle's.
    # n = 24: faces of ~200 samples, so chunks hold several triangles (interleaved in index
    # order, the two planes' faces share chunks); n = 8: faces of ~2600 samples, chunks of
    # one triangle. The upper plane's voxels keep its face orientation's bits, the lower
    # plane's take no word of the upper's, and reusing a lookup once (K = 2) moves the
    # lower plane's lobes (a smooth map) by little. A copy before a chunk's first step (of
    # stack garbage) fails the upper plane's check at n = 8, a copy across a chunk's
    # triangles (42757de) at n = 24
    mesh, flat_mesh = _two_planes(n)
    kw = dict(resolution=64, voxels_per_block=64)
    ref = pyvox.voxelize(mesh, progress=False, **kw)
    flat = pyvox.voxelize(flat_mesh, progress=False, **kw)
    z = (ref.coords[:, 2] + 0.5) * ref.voxel_size + ref.origin[2]
    up = z > 0.5
    assert up.sum() > 100 and (~up).sum() > 100
    assert np.array_equal(flat.sggx[up], ref.sggx[up])
    w = np.array([1, 1, 1, 2, 2, 2], np.float64)
    for k in (2, 4):
        monkeypatch.setattr(V, "MAP_REUSE", k)
        v = pyvox.voxelize(mesh, progress=False, **kw)
        assert np.array_equal(v.coords, ref.coords) and np.array_equal(v.coverage, ref.coverage)
        assert np.array_equal(v.sggx[up], ref.sggx[up])  # the unmapped plane: its face's lobes
        # the mapped plane's lobes moved (fewer lookups), yet none is its flat face's
        assert not np.array_equal(v.sggx[~up], ref.sggx[~up])
        assert not (v.sggx[~up] == flat.sggx[~up]).all(1).any()
        if k == 2:
            A, B = ref.sggx[~up].astype(np.float64), v.sggx[~up].astype(np.float64)
            err = np.median(np.sqrt(((B - A) ** 2 * w).sum(1) / (A ** 2 * w).sum(1)))
            assert err < 0.01, err  # 0.0011 (n = 24) and 0.0025 (n = 8) here


def test_orientation_lists_past_their_room_become_inline_records(monkeypatch):
    # no olist room (_LIST_WORDS 0) or no mask slots: every list entry is written as one
    # inline record a sample instead (its orientation and cell), the same terms and cells
    prim = _mapped_scene("plate")
    kw = dict(resolution=64, voxels_per_block=8)
    monkeypatch.setattr(V, "FIT_EIGHT", "terms")
    a = pyvox.voxelize(prim, progress=False, **kw)
    monkeypatch.setattr(V, "_LIST_WORDS", 0)
    b = pyvox.voxelize(prim, progress=False, **kw)
    assert b.stats["list_overflow"] > 0 and b.stats["records"] > 4 * a.stats["records"]
    assert _same(a, b)
    monkeypatch.setattr(V, "_LIST_WORDS", 1)
    monkeypatch.setattr(V.MeshNodes, "mask_estimate", lambda self, ids: 0)  # 1024 mask slots
    c = pyvox.voxelize(prim, progress=False, **kw)
    assert c.stats["mask_overflow"] > 0 and c.stats["records"] > 2 * a.stats["records"]
    assert _same(a, c)


@pytest.mark.parametrize("scene", ["sphere-materials", "mesh-masks", "fabric"])
def test_fit_with_coverage_gives_the_separate_stages_bits(monkeypatch, scene):
    # fit.cl voxel_fit8_cov ORs each record's mask (pv/cover.h) while the fit reads it:
    # the same coverage, occupancy, coordinates and lobes as voxel_fit8 then voxel_coverage,
    # for sample records, mesh multi-sample records with masks and curve moment records
    if scene == "sphere-materials":
        a, b = _mesh(3), _mesh(4)
        prim, kw = [a, Mesh(b.vertices * 0.8 + 0.3, b.faces)], dict(resolution=64)
    elif scene == "mesh-masks":
        prim, kw = _mesh(4), dict(resolution=40)
    else:
        prim, kw = _small_fabric()
    monkeypatch.setattr(V, "FIT_EIGHT", True)
    out = {}
    for flag in (False, None):
        monkeypatch.setattr(V, "FUSE_COVERAGE", flag)
        out[flag] = pyvox.voxelize(prim, progress=False, **kw)
    a, b = out[False], out[None]
    assert len(a) > 500 and 0 < a.occupancy.min() and a.coverage.max() > 0.25
    if scene == "mesh-masks":
        assert a.stats["masks"] > 0
    assert _same(a, b)


@pytest.mark.parametrize("scene", ["mesh-masks", "fabric"])
def test_fit_windows_give_the_same_bits(monkeypatch, scene):
    # voxel_fit8(_cov) hands a window of FIT8_WINDOW voxels to its lanes in order of their
    # record counts (8: as they come); a lane's results are its voxel's alone, so every
    # window gives the same volume bit for bit (meshes: counts from 1 to dozens)
    prim, kw = (_mesh(4), dict(resolution=40)) if scene == "mesh-masks" else _small_fabric()
    monkeypatch.setattr(V, "FIT_EIGHT", True)
    out = {}
    for w in (8, 24, 64):
        monkeypatch.setattr(V, "FIT8_WINDOW", w)
        out[w] = pyvox.voxelize(prim, progress=False, **kw)
    assert len(out[8]) > 500
    assert _same(out[8], out[24]) and _same(out[8], out[64])
    monkeypatch.setattr(V, "FIT8_WINDOW", 12)
    with pytest.raises(ValueError, match="FIT8_WINDOW"):
        pyvox.voxelize(prim, progress=False, **kw)


@pytest.mark.parametrize("scene", ["mesh-masks", "fabric"])
def test_prefetches_leave_the_bits(monkeypatch, scene):
    # PREFETCH (-DPV_PREFETCH, on for CPU devices) adds software prefetches to the fit's
    # payload reads and to voxel_permute's gather: hints only, the same volume bit for bit,
    # over several batches (the permutation runs once a batch)
    from pyvox import cl as pcl
    if scene == "mesh-masks":
        prim, kw = _mesh(4), dict(resolution=64, voxels_per_block=16, memory_budget=6 << 20)
    else:
        prim, kw = _small_fabric(memory_budget=6 << 20)
    out = {}
    for flag in (False, True):
        monkeypatch.setattr(V, "PREFETCH", flag)
        n_builds = len(pcl.BUILD_LOG)
        out[flag] = pyvox.voxelize(prim, progress=False, **kw)
        opts = [o for entry in pcl.BUILD_LOG[n_builds:] for o in entry[1]]
        assert ("-DPV_PREFETCH" in opts) == flag or not opts  # built with the flag (or built already)
    a, b = out[False], out[True]
    assert a.stats["batches"] >= 2 and len(a) > 500
    assert _same(a, b)


@pytest.mark.parametrize("threads", [1, 3])
def test_unpack_coverage_expands_the_packed_counts(threads):
    # coverage.cl sends per-axis column counts (of 64) and occupied cells (of 512) packed in
    # one word a voxel; the host expands them to k / 64 and k / 512 (exact in float32)
    from pyvox import _ext
    rng = np.random.default_rng(threads)
    n = 200003
    c = rng.integers(0, 65, size=(n, 3)).astype(np.uint32)
    k = rng.integers(0, 513, size=n).astype(np.uint32)
    w = c[:, 0] | (c[:, 1] << 7) | (c[:, 2] << 14) | (k << 21)
    cov, occ = np.empty((n, 3), np.float32), np.empty(n, np.float32)
    _ext.unpack_coverage(w, cov, occ, threads)
    assert np.array_equal(cov, c.astype(np.float32) / np.float32(64)) and np.array_equal(occ, k.astype(np.float32) / np.float32(512))
    w[n // 2] = 65  # 65 of 64 columns: a word coverage.cl cannot write
    with pytest.raises(ValueError, match="over its range"):
        _ext.unpack_coverage(w, cov, occ, threads)


def test_timeline_script_times_every_stage(tmp_path):
    # benchmarks/timeline.py: every command of one voxelization by its profiling events
    import json
    import os
    import subprocess
    tm = trimesh.creation.icosphere(3)
    path = tmp_path / "ball.obj"
    tm.export(path)
    out = tmp_path / "tl.json"
    script = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks", "timeline.py")
    r = subprocess.run([sys.executable, script, "--mesh", str(path), "--resolution", "48", "--json", str(out),
                        "--gaps", "0"], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert r.returncode == 0, r.stderr
    d = json.loads(out.read_text())
    # the idle gaps: each inside the span, together the span less the busy union
    assert all(0 <= at <= d["span"] and sec > 0 for at, sec, _ in d["gaps"])
    assert abs(sum(g[1] for g in d["gaps"]) - (d["span"] - d["covered"])) < 1e-6
    assert "idle gaps over 0 ms" in r.stdout
    names = {c["command"] for c in d["commands"]}
    assert {"voxel_permute", "read"} <= names and names & {"emit_tri", "emit_tri_chunk"}
    assert names & {"voxel_coverage", "voxel_fit8_cov"}  # coverage on its own or in the fit's pass
    assert d["stats"]["voxels"] > 1000 and 0 < d["covered"] <= d["span"] + 1e-6
    assert "| voxel_permute |" in r.stdout
    assert not names & {"overlap_missed", "overlap_voxels"}
    # --conservative: the conservative pass's kernels among the commands
    r = subprocess.run([sys.executable, script, "--mesh", str(path), "--resolution", "48", "--json", str(out),
                        "--conservative"], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert r.returncode == 0, r.stderr
    d = json.loads(out.read_text())
    assert {c["command"] for c in d["commands"]} & {"overlap_missed", "overlap_voxels"}
    assert "conservative" in d["stats"]["passes"]
    # --budget: several batches; the host-only ends on PoCL's clock (CLOCK_MONOTONIC_RAW) fall
    # inside the wall time with the span, and the reads' hidden part within the reads (the
    # interval logic: test_timeline_intervals)
    r = subprocess.run([sys.executable, script, "--mesh", str(path), "--resolution", "128", "--json", str(out),
                        "--budget", "64"], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert r.returncode == 0, r.stderr
    d = json.loads(out.read_text())
    assert d["stats"]["batches"] > 1
    if d["host_only_before"] is not None:  # None: a device clock that is not the host's (not PoCL's)
        assert 0 <= d["host_only_before"] and 0 <= d["host_only_after"]
        assert d["host_only_before"] + d["span"] + d["host_only_after"] <= d["wall"] + 1e-3
    assert 0 <= d["read_hidden_seconds"] <= d["read_seconds"] + 1e-9 and d["read_seconds"] > 0


def test_timeline_intervals():
    # benchmarks/timeline.py's interval union and intersection against a brute-force count
    # over integer points
    import importlib.util
    import os
    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks", "timeline.py")
    spec = importlib.util.spec_from_file_location("pv_timeline", path)
    tl = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tl)
    rng = np.random.default_rng(3)
    for _ in range(300):
        a = [tuple(sorted(rng.integers(0, 60, 2))) for _ in range(rng.integers(0, 6))]
        b = [tuple(sorted(rng.integers(0, 60, 2))) for _ in range(rng.integers(0, 6))]
        ua, ub = tl._union(a), tl._union(b)
        pa = np.zeros(60, bool)
        pb = np.zeros(60, bool)
        for s0, s1 in a:
            pa[s0:s1] = True
        for s0, s1 in b:
            pb[s0:s1] = True
        assert sum(e - s for s, e in ua) == pa.sum()
        assert all(ua[i][1] < ua[i + 1][0] for i in range(len(ua) - 1))  # disjoint, sorted
        assert tl._intersection(ua, ub) == (pa & pb).sum()


@pytest.mark.parametrize("scene", ["fabric", "sphere-materials"])
def test_host_array_read_back_gives_the_device_copy_bits(monkeypatch, scene):
    # On a CPU device the batches' sorted voxels are written by the permutation straight
    # into the host arrays the merge reads (USE_HOST_PTR buffers, mapped then released);
    # elsewhere they are copied from device buffers. Same volume bit for bit, over several
    # batches (the buffers the first batch sizes for the largest must hold every later one).
    import pyvox.procedural
    if scene == "fabric":
        prim = pyvox.procedural.fabric("flat")
        kw = dict(resolution=256, voxels_per_block=16, subdivisions=60, memory_budget=16 << 20)
    else:
        a, b = _mesh(3), _mesh(4)
        prim, kw = [a, Mesh(b.vertices * 0.8 + 0.3, b.faces)], dict(resolution=96, voxels_per_block=16,
                                                                      memory_budget=24 << 20)
    out = {}
    for flag in (False, True):
        monkeypatch.setattr(V, "ZERO_COPY", flag)
        out[flag] = pyvox.voxelize(prim, progress=False, **kw)
    whole = pyvox.voxelize(prim, progress=False, **dict(kw, memory_budget=1 << 30))
    assert out[False].stats["batches"] >= 3 and whole.stats["batches"] == 1
    assert len(whole) > 1000 and _same(out[False], out[True]) and _same(out[True], whole)


def test_huge_page_switch_is_restored(monkeypatch):
    # voxelize turns numpy's huge-page advice off while it runs (HUGE_PAGES = False) and
    # gives numpy back its setting afterwards, after an error too, and nested calls share
    # one change
    def current():
        prev = V._set_numpy_hugepage(False)
        V._set_numpy_hugepage(prev)
        return prev
    if V._set_numpy_hugepage(True) is None:
        pytest.skip("this numpy has no huge-page switch")
    seen = []

    @V._host_pages
    def probe(depth, fail=False):
        seen.append(current())
        if depth:
            probe(depth - 1, fail)
            seen.append(current())
        elif fail:
            raise RuntimeError("inner")
    probe(2)
    assert seen == [False, False, False, False, False] and current() is True
    with pytest.raises(RuntimeError):
        probe(1, fail=True)
    assert current() is True
    with pytest.raises(ValueError, match="resolution"):
        pyvox.voxelize(_mesh(2), resolution=0, progress=False)
    assert current() is True
    monkeypatch.setattr(V, "HUGE_PAGES", None)  # None leaves numpy's setting alone
    seen.clear()
    probe(0)
    assert seen == [True]


@pytest.mark.parametrize("scene", ["sphere", "large-sphere", "materials", "normal-map-sphere"])
@pytest.mark.parametrize("option", ["", "-DPV_DIRECT_SLOTS=12", "-DPV_AGG_SLOTS=16"])
def test_direct_merge_gives_the_hashed_merges_bits(monkeypatch, scene, option):
    # pv_merge_direct: a flat-shaded chunk whose voxels fit a box of PV_DIRECT_SLOTS finds
    # each sample's entry by its offset in the box (the current triangle's entries; a chunk's
    # triangles come in order), with no hashing: one entry a (voxel, triangle), so no twins
    # and fewer records, the same counts and cells. -DPV_MERGE_HASHED builds the hashed
    # merge alone. A box of 12 sends most chunks to the hashed merge (both in one run); a
    # cache of 16 entries fills inside the direct loop (a flush mid-chunk). Small triangles
    # in 16-voxel blocks (chunks over several triangles and blocks), large ones (one-triangle
    # chunks), per-face materials, and a normal map (orientation lists: each entry's samples
    # listed in the order they came); one batch or several.
    if scene == "normal-map-sphere":
        nmap = np.random.default_rng(14).uniform(0.1, 0.9, size=(23, 31, 3)).astype(np.float32)
        m, kw = _uv_sphere_mesh(nmap), dict(resolution=96, voxels_per_block=16)
    elif scene == "sphere":
        m, kw = _mesh(), dict(resolution=96, voxels_per_block=16)
    elif scene == "large-sphere":
        m, kw = _mesh(1), dict(resolution=128)
    else:
        s = _mesh(3)
        mats = (np.arange(s.n_faces) * 7919 % 3).astype(np.int64)
        m, kw = Mesh(s.vertices, s.faces, material_ids=mats), dict(resolution=80, voxels_per_block=16)
    if option:
        _build_emit_with(monkeypatch, option)
    a = pyvox.voxelize(m, progress=False, **kw)
    a_b = pyvox.voxelize(m, progress=False, memory_budget=(48 if scene == "large-sphere" else 6) << 20, **kw)
    _build_emit_with(monkeypatch, "-DPV_MERGE_HASHED")
    b = pyvox.voxelize(m, progress=False, **kw)
    assert a.stats["samples"] == b.stats["samples"] > 10 ** 5
    if not option:
        assert a.stats["records"] < b.stats["records"]
    assert a_b.stats["batches"] > 1
    assert _same(a, b) and _same(a, a_b)
    if scene == "materials":
        assert len(np.unique(a.material)) == 3


def test_map_floor_walks_the_pipelines_samples():
    # benchmarks/bench_map_floor.py: the bare lookup kernel must walk the very sample set
    # the emission does (its floor is priced against the pipeline's runs), run emit.cl's
    # lookup (the words differ from the placement's alone) and be deterministic
    BF = benchmark_module("bench_map_floor")
    prim = _mapped_scene("plate")
    fl = BF.Floor(prim, 72)
    v = pyvox.voxelize(prim, resolution=72, progress=False)
    assert fl.samples == v.stats["samples"] > 10 ** 5
    n = fl.tri_n.astype(np.int64)[fl.chunk_tri]  # each chunk's points j0 .. j0 + 511 of its triangle's n
    assert np.all(fl.chunk_j0 < n) and np.minimum(512, n - fl.chunk_j0).sum() == fl.samples
    words = {}
    for mode in BF.MODES + ("lookup",):
        fl.run(mode)
        w = fl.chunk_words()
        assert mode not in words or np.array_equal(words[mode], w)
        words[mode] = w
    assert (words["place"] != words["lookup"]).mean() > 0.9


def test_map_rate_errors_measure_what_they_say():
    # benchmarks/bench_map_rate.py prices sampling_rate by these errors against a reference:
    # zero against itself, the relative Frobenius distance of the lobes (0.1 for S x 1.1),
    # the mean coverage / occupancy differences, and a refusal for different voxel sets
    BR = benchmark_module("bench_map_rate")
    prim = _mapped_scene("plate")
    ref = pyvox.voxelize(prim, resolution=48, sampling_rate=2.0, conservative=True, progress=False)
    low = pyvox.voxelize(prim, resolution=48, sampling_rate=0.5, conservative=True, progress=False)
    assert BR.errors(ref, ref) == (0.0, 0.0, 0.0, 0.0)
    cov = np.clip(ref.coverage - 0.25, 0.0, 1.0)
    scaled = pyvox.SparseVolume(ref.coords, ref.sggx * 1.1, cov, occupancy=ref.occupancy * 0.5,
                                voxel_size=ref.voxel_size, origin=ref.origin, dims=ref.dims)
    med, p95, c, o = BR.errors(scaled, ref)
    assert abs(med - 0.1) < 1e-6 and abs(p95 - 0.1) < 1e-6
    assert abs(c - np.abs(cov - ref.coverage).mean()) < 1e-6 and abs(o - 0.5 * ref.occupancy.mean()) < 1e-6
    med, p95, c, o = BR.errors(low, ref)
    assert 0.0 < med <= p95 and c > 0.0
    part = pyvox.SparseVolume(ref.coords[1:], ref.sggx[1:], ref.coverage[1:], voxel_size=ref.voxel_size,
                              origin=ref.origin, dims=ref.dims)
    with pytest.raises(AssertionError, match="different voxels"):
        BR.errors(part, ref)
