"""Triangle-mesh voxelization on OpenCL (PoCL): kernels against the numpy reference,
conservativeness against the exact overlap test, orientation, coverage, determinism,
extremes and bad input (issue 4)."""
import os

import sys

import numpy as np
import pytest
import trimesh

import pyvox
from pyvox.mesh import Mesh
from pyvox.reference import voxelize as rv
from pyvox.volume import linear_index
from pyvox.voxelize import Grid, MeshNodes

from tests.conftest import VOLUME_FIELDS, data_path, mapped_grid, same_bits


def _mesh(tm):
    return Mesh(np.asarray(tm.vertices, np.float64), np.asarray(tm.faces, np.int64))


def _sphere(sub=3):
    return _mesh(trimesh.creation.icosphere(sub))


def _reference(mesh, R, V, rate=1.0, seed=0):
    """The numpy pipeline on exactly the host's grid-space triangles (and their UVs and
    frames where the mesh has a normal map)."""
    k = MeshNodes([mesh], "normals")
    g = Grid(k.bbox(), R, V)
    tri, extra = k._assemble(g, 0, mesh.n_materials)
    t32, org = rv.relative_triangles(tri)  # the kernels' triangles (pv/tri.h)
    n, w = rv.tri_prepare(t32, MeshNodes.density(rate), 2**31)
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    ok = np.linalg.norm(nrm, axis=1) > 0
    nrm[ok] /= np.linalg.norm(nrm[ok], axis=1)[:, None]
    nrm[~ok] = (0, 0, 1)
    # the kernels read the UVs and frames as float32 (emit.cl tri_uv, tri_tbn)
    mp = {} if mesh.normal_map is None else {
        "uv": extra["uv"].astype(np.float32), "tbn": extra["tbn"].astype(np.float32), "nmap": mesh.normal_maps,
        "mapi": extra["mapi"]}
    r = rv.voxelize_mesh(t32, nrm, n, w, g.dims, seed=seed, material=extra["mat"], org=org, **mp)
    return r, g, tri


def _same(a, b):
    return same_bits(a, b)


# ---- kernels against the reference ------------------------------------------------------

@pytest.mark.parametrize("R,V,rate,budget", [(40, 8, 1.0, None), (64, 16, 0.5, 2 << 20), (24, 4, 2.0, 1 << 20)])
def test_kernels_match_reference(R, V, rate, budget):
    tm = trimesh.creation.icosphere(2)
    tm.vertices[:, 2] *= 0.6  # not a cube: short axes get fewer blocks
    mesh = _mesh(tm)
    v = pyvox.voxelize(mesh, resolution=R, voxels_per_block=V, sampling_rate=rate, memory_budget=budget,
                       progress=False)
    r, g, _ = _reference(mesh, R, V, rate)
    assert v.stats["batches"] >= (2 if budget else 1)
    assert tuple(v.dims) == tuple(g.dims) and g.dims[2] < R
    np.testing.assert_array_equal(v.coords, r["coords"])
    np.testing.assert_array_equal(v.count, r["count"])
    np.testing.assert_array_equal(v.coverage, r["coverage"].astype(np.float32))
    np.testing.assert_array_equal(v.occupancy, r["occupancy"].astype(np.float32))
    np.testing.assert_allclose(v.sggx, r["sggx"], atol=2e-4)
    assert v.stats["samples"] == int(r["count"].sum())


def _box_scene():
    """A 16^3 box in a 16^3 grid with three inner planes (on a block boundary, on a voxel
    boundary, inside voxels): corner and edge voxels whose faces hold equal or nearly equal
    samples, so their second moments have tied or close eigenvalues."""
    b = trimesh.creation.box(extents=[16, 16, 16])
    v, f, o = [np.asarray(b.vertices) + 8], [np.asarray(b.faces)], 8
    for P in ([[8, 1, 1], [8, 15, 1], [8, 15, 15], [8, 1, 15]], [[1, 5, 1], [15, 5, 1], [15, 5, 15], [1, 5, 15]],
              [[2.5, 2, 3], [2.5, 9, 3], [2.5, 9, 11], [2.5, 2, 11]]):
        v.append(np.array(P, float))
        f.append(np.array([[0, 1, 2], [0, 2, 3]]) + o)
        o += 4
    return Mesh(np.vstack(v), np.vstack(f))


def test_box_corners_match_reference():
    # An axis-aligned box: its corner voxels hold three faces (M = I / 3 where the counts are
    # equal), where the paper's s_k depend on the eigenbasis chosen. The kernels gave
    # diag(0.5, 1, 1) at a unit cube's voxel and differed from the reference by up to 0.49
    # at this scene's corners; then, with ties given one basis (pv_fit_canon), by 0.0076
    # where the counts were 130 : 127 : 128, from the 16-bit normal words' 1.5e-5 tilt of
    # every axis (now exact: PV_OCT_SCALE).
    cube = trimesh.creation.box(extents=[1, 1, 1])
    one = pyvox.voxelize(Mesh(np.asarray(cube.vertices) + 0.5, np.asarray(cube.faces)), resolution=1,
                         voxels_per_block=2, progress=False)
    np.testing.assert_allclose(one.sggx, [[1, 1, 1, 0, 0, 0]], atol=1e-6)
    mesh = _box_scene()
    v = pyvox.voxelize(mesh, resolution=16, voxels_per_block=8, progress=False)
    r, _, _ = _reference(mesh, 16, 8)
    np.testing.assert_array_equal(v.coords, r["coords"])
    np.testing.assert_array_equal(v.count, r["count"])
    np.testing.assert_allclose(v.sggx, r["sggx"], atol=1e-6)
    # the eight box corners: one lobe per its three faces' counts, near-isotropic
    c = np.asarray(v.coords)
    corner = np.all((c == 0) | (c == 15), axis=1)
    assert corner.sum() == 8
    assert np.all(np.asarray(v.sggx)[corner][:, :3] > 0.9) and np.abs(np.asarray(v.sggx)[corner][:, 3:]).max() < 1e-6


def test_materials_match_reference():
    a, b = trimesh.creation.icosphere(2), trimesh.creation.box((1.5, 1.5, 1.5))
    both = trimesh.util.concatenate([a, b])
    mid = np.r_[np.zeros(len(a.faces), np.int64), np.ones(len(b.faces), np.int64)]
    mesh = Mesh(both.vertices, both.faces, material_ids=mid)
    v = pyvox.voxelize(mesh, resolution=48, voxels_per_block=16, progress=False)
    r, _, _ = _reference(mesh, 48, 16)
    assert "materials" in v.stats["passes"]
    np.testing.assert_array_equal(v.coords, r["coords"])
    np.testing.assert_array_equal(v.material, r["material"])
    assert set(np.unique(v.material)) == {0, 1}
    single = pyvox.voxelize(_sphere(2), resolution=32, progress=False)
    assert "materials" not in single.stats["passes"] and "tangents" not in single.stats["passes"]


@pytest.mark.parametrize("float_map,R,budget", [(False, 48, None), (True, 40, 2 << 20)])
def test_normal_map_matches_reference(float_map, R, budget):
    mesh = mapped_grid(float_map=float_map)
    v = pyvox.voxelize(mesh, resolution=R, voxels_per_block=8, memory_budget=budget, progress=False)
    r, g, _ = _reference(mesh, R, 8)
    assert "normal_map" in v.stats["passes"] and ("normal_map_bytes" in v.stats["passes"]) != float_map
    assert v.stats["batches"] >= (2 if budget else 1)
    np.testing.assert_array_equal(v.coords, r["coords"])
    np.testing.assert_array_equal(v.count, r["count"])
    np.testing.assert_array_equal(v.coverage, r["coverage"].astype(np.float32))
    np.testing.assert_array_equal(v.occupancy, r["occupancy"].astype(np.float32))
    np.testing.assert_allclose(v.sggx, r["sggx"], atol=2e-4)
    # the map matters: the same mesh's flat normals give other lobes
    flat, _, _ = _reference(Mesh(mesh.vertices, mesh.faces), R, 8)
    np.testing.assert_array_equal(flat["coords"], r["coords"])
    assert np.abs(flat["sggx"] - r["sggx"]).max() > 0.05


@pytest.mark.parametrize("path", ["helmet/DamagedHelmet.glb", "plants/polyhaven_potted_plant_02.glb"])
def test_real_normal_maps_match_reference(path):
    # the helmet's one 2048^2 map; the potted plant's two 1024^2 maps, pot and leaves
    mesh = Mesh.load(data_path(path))
    assert len(mesh.normal_maps) == (1 if "helmet" in path else 2)
    v = pyvox.voxelize(mesh, resolution=48, voxels_per_block=16, progress=False)
    r, _, _ = _reference(mesh, 48, 16)
    np.testing.assert_array_equal(v.coords, r["coords"])
    np.testing.assert_array_equal(v.count, r["count"])
    np.testing.assert_allclose(v.sggx, r["sggx"], atol=2e-4)


# ---- conservativeness against the exact overlap test -------------------------------------

def _unravel(keys, dims):
    X, Y = int(dims[0]), int(dims[1])
    return np.stack([keys % X, keys // X % Y, keys // (X * Y)], 1)


def _area_recall(tri, found_keys, dims):
    """Fraction of the surface area inside the found voxels (triangles clipped to boxes)."""
    _, pairs = rv.overlap_voxels(tri, dims)
    cell = _unravel(pairs[:, 1], dims).astype(np.float64)
    area = rv.clipped_area(tri[pairs[:, 0]], cell, cell + 1.0)
    inside = np.isin(pairs[:, 1], found_keys)
    return area[inside].sum() / area.sum()


@pytest.mark.parametrize("R", [128, 256])
@pytest.mark.parametrize("name", ["meshes/spot.obj", "meshes/fandisk.obj", "meshes/stanford-bunny.obj",
                                  "plants/polyhaven_potted_plant_01.glb"])
def test_conservative_on_real_meshes(name, R):
    # the float32 kernels' sets against the float64 reference's: fandisk and the plant at
    # 256 each have a voxel the float64 triangles meet by less than float32 resolves (or
    # miss by less), decided on the host (conservative.cl PV_BORDERLINE)
    mesh = Mesh.load(data_path(*name.split("/")))
    v = pyvox.voxelize(mesh, resolution=R, progress=False)
    c = pyvox.voxelize(mesh, resolution=R, conservative=True, progress=False)
    k = MeshNodes([mesh], "normals")
    g = Grid(k.bbox(), R, 64)
    tri, _ = k._assemble(g, 0, mesh.n_materials)
    exact_keys, pairs = rv.overlap_voxels(tri, g.dims)
    keys_v = linear_index(v.coords, g.dims)
    # sampling never invents a voxel no triangle touches
    assert np.isin(keys_v, exact_keys).all()
    # conservative: exactly the overlap set, with orientation and coverage for all
    np.testing.assert_array_equal(linear_index(c.coords, g.dims), exact_keys)
    assert np.isfinite(c.sggx).all() and (c.coverage > 0).any(axis=1).all()
    assert c.stats["conservative_added"] == len(exact_keys) - len(keys_v)
    # an added voxel's lobe: the fit (sggx.fit, float64) of its triangles' normals
    added = c.count == 0
    pk = pairs[np.isin(pairs[:, 1], linear_index(c.coords[added], g.dims))]
    pk = pk[np.lexsort((pk[:, 0], pk[:, 1]))]
    _, first = np.unique(pk[:, 1], return_index=True)
    tt = tri[pk[:, 0]]
    want = pyvox.sggx.fit(np.cross(tt[:, 1] - tt[:, 0], tt[:, 2] - tt[:, 0]), offsets=np.append(first, len(pk)))
    assert len(first) == added.sum() > 100
    np.testing.assert_allclose(c.sggx[added], want, atol=2e-5)
    # area recall at the default rate
    rec = _area_recall(tri, keys_v, g.dims)
    assert rec >= 0.999, rec


def test_conservative_bitmap_gives_the_host_filters_voxels(monkeypatch):
    # the overlap kernels skip the voxels a device bitmap marks as sampled, or (bitmap over
    # its share of the budget) list every overlap for the host to filter: the same volume
    mesh = Mesh.load(data_path("meshes/spot.obj"))
    V_ = sys.modules["pyvox.voxelize"]
    out = {}
    for share in (0.0, 0.25):
        monkeypatch.setattr(V_, "CONSERVATIVE_BITMAP_SHARE", share)
        out[share] = pyvox.voxelize(mesh, resolution=128, voxels_per_block=32, conservative=True, progress=False)
    a, b = out[0.0], out[0.25]
    assert a.stats["conservative_added"] > 0
    assert a.stats["conservative_added"] == b.stats["conservative_added"]
    for f in ("coords", "sggx", "coverage", "occupancy", "count", "material"):
        assert same_bits(a, b, (f,), grid=False), f
    # fandisk at 256 has borderline pairs (test_conservative_on_real_meshes): both paths
    # decide them the same
    fan = Mesh.load(data_path("meshes/fandisk.obj"))
    for share in (0.0, 0.25):
        monkeypatch.setattr(V_, "CONSERVATIVE_BITMAP_SHARE", share)
        out[share] = pyvox.voxelize(fan, resolution=256, conservative=True, progress=False)
    assert _same(out[0.0], out[0.25])


def test_early_marks_give_the_late_marks_volume(monkeypatch):
    # EARLY_MARKS: the sampled voxels' bitmap marked from each batch's voxels on the device
    # (mark_voxels_lin) and overlap_missed started before the host merges the batches, or
    # marked from the merged coordinates afterwards (mark_voxels): the same volume, in one
    # batch or several, in a shard, and with the pairs' room too small at first (the retry)
    mesh = _sphere(3)
    V_ = sys.modules["pyvox.voxelize"]
    kw = dict(resolution=96, voxels_per_block=16, conservative=True, progress=False)
    n_blocks = len(V_.plan_blocks(mesh, resolution=96, voxels_per_block=16)["keys"])
    ran = []
    kernel = V_.pcl.kernel
    monkeypatch.setattr(V_.pcl, "kernel", lambda ctx, prog, name, options=(): ran.append(name) or kernel(
        ctx, prog, name, options))

    def run(early, **extra):
        monkeypatch.setattr(V_, "EARLY_MARKS", early)
        ran.clear()
        v = pyvox.voxelize(mesh, **kw, **extra)
        assert ("mark_voxels_lin" in ran) == (early is None) and ("mark_voxels" in ran) == (early is False)
        return v
    for extra in (dict(), dict(memory_budget=4 << 20), dict(blocks=(n_blocks // 3, n_blocks))):
        a, b = run(None, **extra), run(False, **extra)
        assert a.stats["conservative_added"] > 0, extra
        assert _same(a, b), extra
        if "memory_budget" in extra:
            assert a.stats["batches"] > 1
    ref = run(False)
    monkeypatch.setattr(V_, "_missed_cap", lambda n: 1)  # overlap_missed runs again with room for all
    assert _same(run(None), ref) and _same(run(False), ref)


def test_conservative_cells_by_rows_give_every_cells_test(monkeypatch):
    # overlap_l3 runs the exact cell test only on the cells of a row that can meet the
    # triangle's plane (widened by a cell); -DPV_L3_EVERY_CELL builds the loop over the box's
    # every cell: the same L3 masks, so the same coverage and occupancy of the added voxels
    from tests.test04_records import _build_with
    mesh = Mesh.load(data_path("meshes/spot.obj"))
    a = pyvox.voxelize(mesh, resolution=128, conservative=True, progress=False)
    _build_with(monkeypatch, "conservative", "-DPV_L3_EVERY_CELL")
    b = pyvox.voxelize(mesh, resolution=128, conservative=True, progress=False)
    assert a.stats["conservative_added"] > 1000
    added = a.count == 0
    assert (a.occupancy[added] > 0).all()
    for f in ("coords", "sggx", "coverage", "occupancy", "count", "material"):
        assert same_bits(a, b, (f,), grid=False), f


def _soup(seed=3):
    """Triangles that stress overlap_missed's cuts: random ones of every size, slivers, and
    axis-aligned ones with vertices on voxel faces (the grid is the soup's box at 160: a
    unit of 1/160), whose voxels the box test only touches."""
    rng = np.random.default_rng(seed)
    tris = []
    for s in (0.002, 0.01, 0.05, 0.3):
        c = rng.uniform(0.1, 0.9, (60, 1, 3))
        tris.append(c + rng.normal(0, s, (60, 3, 3)))
    c = rng.uniform(0.1, 0.9, (60, 1, 3))
    d = rng.normal(0, 0.2, (60, 1, 3))
    tris.append(np.concatenate([c, c + d, c + d * (1 + 1e-3) + rng.normal(0, 1e-4, (60, 1, 3))], 1))  # slivers
    q = rng.integers(16, 144, (60, 3, 3)).astype(np.float64) / 160.0
    ax = rng.integers(0, 3, 60)
    q[np.arange(60), :, ax] = q[np.arange(60), :1, ax]  # each in a plane x, y or z = k / 160
    tris.append(q)
    t = np.concatenate(tris)
    t = np.concatenate([t, [[[0, 0, 0], [1, 0, 0], [0, 1, 1]], [[1, 1, 1], [0, 1, 1], [1, 0, 0]]]])  # the box
    return Mesh(t.reshape(-1, 3), np.arange(3 * len(t)).reshape(-1, 3))


@pytest.mark.parametrize("scene", ["spot", "sphere", "soup"])
def test_conservative_voxels_by_rows_give_every_voxels_test(monkeypatch, scene):
    # overlap_missed visits, along the normal's largest axis, only the columns whose square
    # meets the triangle's projection and in them only the voxels that can meet its plane
    # (both cuts widened by eps); -DPV_VOXELS_EVERY_CELL builds the loop over the triangle
    # box's every voxel: the same pairs, the same volume. The icosphere's triangles are
    # large, spot's small; the soup mixes sizes, slivers and faces on voxel planes.
    from tests.test04_records import _build_with
    if scene == "spot":
        mesh = Mesh.load(data_path("meshes/spot.obj"))
    elif scene == "soup":
        mesh = _soup()
    else:
        tm = trimesh.creation.icosphere(1)
        mesh = Mesh(np.asarray(tm.vertices, np.float64), np.asarray(tm.faces, np.int64))
    a = pyvox.voxelize(mesh, resolution=160, conservative=True, progress=False)
    _build_with(monkeypatch, "conservative", "-DPV_VOXELS_EVERY_CELL")
    b = pyvox.voxelize(mesh, resolution=160, conservative=True, progress=False)
    assert a.stats["conservative_added"] > 500
    for f in ("coords", "sggx", "coverage", "occupancy", "count", "material"):
        assert same_bits(a, b, (f,), grid=False), f
    if scene == "soup":  # and the exact overlap set of the reference
        k = MeshNodes([mesh], "normals")
        g = Grid(k.bbox(), 160, 64)
        tri, _ = k._assemble(g, 0, 1)
        exact_keys, _ = rv.overlap_voxels(tri, g.dims)
        np.testing.assert_array_equal(linear_index(a.coords, g.dims), exact_keys)


def test_cover_counts_match_the_unpacked_bits():
    # the conservative voxels' coverage counts from 64-bit mask words (pv/cover.h's
    # pv_cover_pack, in numpy) equal the counts of the unpacked 8x8x8 cells
    _cover_counts = rv.cover_counts
    rng = np.random.default_rng(1)
    for density in (0.001, 0.02, 0.3, 1.0):
        bits = rng.random((500, 512)) < density
        vm = np.packbits(bits, axis=1, bitorder="little").view(np.uint32)
        b = bits.reshape(-1, 8, 8, 8)  # [z, y, x]
        want = (b.any(axis=3).sum(axis=(1, 2)), b.any(axis=2).sum(axis=(1, 2)), b.any(axis=1).sum(axis=(1, 2)),
                b.reshape(500, -1).sum(1))
        got = _cover_counts(np.ascontiguousarray(vm).view(np.uint64))
        for g, w in zip(got, want):
            assert np.array_equal(g, w), density


def test_longest_edges_in_c_give_numpys_bits():
    # _ext.longest_edges (the split test of every triangle, each call) against the numpy
    # columns it replaced: the same float64 operations in the same order, so the same bits,
    # at every scale, on degenerate triangles, and on a strided view (numpy's path)
    import importlib
    V_ = importlib.import_module("pyvox.voxelize")
    rng = np.random.default_rng(3)
    for scale in (1e-12, 1.0, 1e6):
        t = rng.normal(size=(20000, 3, 3)) * scale + rng.normal(size=(20000, 1, 3)) * 10 * scale
        t[:100, 1] = t[:100, 0]  # a zero-length edge
        t[100:200] = t[100:200, :1]  # a point
        got = V_._longest_edges(t)
        assert np.array_equal(got, V_._longest_edges_np(t)) and (got[100:200] == 0).all()
    view = np.repeat(t, 2, axis=0)[::2]
    assert not view.flags.c_contiguous and np.array_equal(V_._longest_edges(view), V_._longest_edges(t))


def test_mesh_to_grid_and_pack_triangles_in_c_give_numpys_bits():
    # _ext.mesh_to_grid (Grid.to_grid of the vertices, taken by the faces) and
    # _ext.pack_triangles (the kernels' triangles from their origin cells) against the numpy
    # they replaced, at offsets where the origin cell and float32 rounding matter, on
    # negative coordinates and at resolution 65536; a face index out of range is refused
    import importlib
    V_ = importlib.import_module("pyvox.voxelize")
    from pyvox.reference.voxelize import relative_triangles
    rng = np.random.default_rng(5)
    for scale, shift in ((1e-6, 0.0), (1.0, -3.7), (1e3, 1e6)):
        v = rng.normal(size=(5000, 3)) * scale + shift
        f = rng.integers(0, len(v), size=(20000, 3))
        mesh = Mesh(v, f)
        for res in (7, 1024, 65536):
            grid = V_.Grid(np.stack([v.min(0), v.max(0)]), res, 64 if res >= 64 else 1)
            tri = V_._mesh_to_grid(grid, mesh)
            want = np.take(grid.to_grid(mesh.vertices), mesh.faces, axis=0)
            assert tri.dtype == np.float64 and np.array_equal(tri.view(np.uint64), want.view(np.uint64))
            packed = V_._pack_triangles(tri)
            assert packed.dtype == np.float32 and np.array_equal(packed.view(np.uint32),
                                                                 V_._pack_triangles_np(tri).view(np.uint32))
            rel, org = relative_triangles(tri)  # the reference's reading of the same layout
            p3 = packed.reshape(-1, 4, 3)
            assert np.array_equal(p3[:, :3], rel) and np.array_equal(p3[:, 3].view(np.int32), org)
    # the packing alone on grid coordinates a voxelization never makes: negative cells, -0.0,
    # corners on cell faces, huge (still int32) cells
    t = rng.normal(size=(3000, 3, 3)) * 50.0
    t[:10] = -0.0
    t[10:20] = np.round(t[10:20])
    t[20:30] += 2.0e9
    assert np.array_equal(V_._pack_triangles(t).view(np.uint32), V_._pack_triangles_np(t).view(np.uint32))
    from pyvox import _ext
    with pytest.raises(ValueError, match="face 1 indexes vertex 9 of 3"):
        _ext.mesh_to_grid(np.zeros((3, 3)), np.array([[0, 1, 2], [0, 9, 1]], np.int64), np.zeros(3), 1.0,
                          np.empty((2, 3, 3)))


def test_plan_cells_in_c_give_numpys_bits():
    # _ext.plan_cells (the memory plan's voxel and brick bounds a triangle) against
    # _plan_cells_np: the same bits at every scale, with counts that cap the bound (0, small,
    # 2^32 - 1), on degenerate triangles, and the bricks capped by the voxels (that the
    # bound holds: test_memory_budget_holds_at_low_rates_and_conservative)
    import importlib
    V_ = importlib.import_module("pyvox.voxelize")
    from pyvox import _ext
    rng = np.random.default_rng(5)
    for scale in (1e-9, 0.3, 40.0, 3e4):
        t = rng.normal(size=(30000, 3, 3)) * scale + rng.normal(size=(30000, 1, 3)) * 100
        t[:100, 1] = t[:100, 0]
        t[100:200] = t[100:200, :1]
        n = rng.integers(0, 5000, len(t)).astype(np.uint32)
        n[:50] = 0
        n[200:300] = 2**32 - 1
        for sizes in ([1.0, 8.0], [1.0, 2.0, 4.0]):
            sz = np.array(sizes)
            got = np.empty((len(sz), len(t)), np.uint32)
            _ext.plan_cells(t, n, sz, float(V_._GROW), got)
            want = V_._plan_cells_np(t, n, sz)
            assert np.array_equal(got, want), (scale, sizes)
            assert (got[1:] <= got[:-1]).all() and (got[0] <= n).all() and (got[:, :50] == 0).all()
    out = np.empty((1, len(t)), np.uint32)
    for bad in ((t.astype(np.float32), n, np.array([1.0]), 0.125, out), (t.astype(">f8"), n, np.array([1.0]), 0.125, out),
                (t, n, np.array([1.0]), 0.125, np.empty((2, len(t)), np.uint32))):
        with pytest.raises(ValueError, match="plan_cells"):
            _ext.plan_cells(*bad)
    out.flags.writeable = False
    with pytest.raises(ValueError, match="plan_cells"):
        _ext.plan_cells(t, n, np.array([1.0]), 0.125, out)


def test_overlap_finish_matches_the_reference(ctx):
    # conservative.cl overlap_finish, a work-item a missed voxel: its pairs' L3 masks ORed
    # into packed coverage counts (the numpy reference rv.cover_counts) and its lobe fitted
    # to its triangles' unit normals (pv_sggx_fit, pyvox.native.fit on the host: the same
    # function, the same bits), on groups of 1 to 7 pairs, masks of every density, and a
    # zero normal (a skipped direction)
    import pyopencl as cl
    from pyvox import cl as pcl, native
    from pyvox.voxelize import _unpack_coverage
    rng = np.random.default_rng(7)
    sizes = rng.integers(1, 8, size=300)
    start = np.concatenate([[0], np.cumsum(sizes)]).astype(np.uint32)
    P = int(start[-1])
    bits = rng.random((P, 512)) < rng.choice([0.002, 0.05, 0.5, 1.0], size=P)[:, None]
    mask = np.packbits(bits, axis=1, bitorder="little").view(np.uint32).copy()
    nrm = rng.normal(size=(P, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm[5] = 0.0
    nrm = nrm.astype(np.float32)
    q = cl.CommandQueue(ctx)
    mf = cl.mem_flags
    bufs = [cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a) for a in (start, mask, nrm)]
    n = len(sizes)
    sggx, covocc = np.zeros((n, 6), np.float32), np.zeros(n, np.uint32)
    out = [cl.Buffer(ctx, mf.WRITE_ONLY, a.nbytes) for a in (sggx, covocc)]
    pcl.kernel(ctx, "conservative", "overlap_finish", ("-DPV_LOG2V=4",))(q, (n,), None, np.uint32(n), *bufs, *out)
    cl.enqueue_copy(q, sggx, out[0])
    cl.enqueue_copy(q, covocc, out[1])
    vm = np.bitwise_or.reduceat(mask, start[:-1].astype(np.int64), axis=0)
    cx, cy, cz, occ = rv.cover_counts(np.ascontiguousarray(vm).view(np.uint64))
    cov, occ_k = _unpack_coverage(covocc)
    np.testing.assert_array_equal(cov, np.stack([cx, cy, cz], 1) / 64.0)
    np.testing.assert_array_equal(occ_k, occ / 512.0)
    assert (occ == 512).any() and (occ < 16).any()
    np.testing.assert_array_equal(sggx, native.fit(nrm, None, start))


def test_host_float64_overlap_is_the_references():
    # voxelize._exact_overlap (the host's decision on the kernels' borderline pairs) against
    # the reference's separating-axis test, on triangles near and across their cells' faces
    rng = np.random.default_rng(8)
    cells = rng.integers(0, 50, (4000, 3))
    tri = cells[:, None, :] + rng.uniform(-0.6, 1.6, (4000, 3, 3))
    tri[:1000] = np.round(tri[:1000] * 4) / 4  # corners on faces and edges: touching counts
    got = sys.modules["pyvox.voxelize"]._exact_overlap(tri, cells)
    want = rv.tri_box_overlap(tri, cells.astype(np.float64), cells + 1.0)
    assert np.array_equal(got, want) and 0.2 < got.mean() < 0.95


# ---- orientation and coverage -------------------------------------------------------------

def test_sphere_orientation():
    mesh = _sphere(5)
    v = pyvox.voxelize(mesh, resolution=128, progress=False)
    lam, e = pyvox.sggx.eigen(v.sggx.astype(np.float64))
    axis = e[:, 0, :]  # eigenvector of the largest eigenvalue (rows, descending order)
    centre = v.origin + (v.coords + 0.5) * v.voxel_size
    radial = centre / np.linalg.norm(centre, axis=1)[:, None]
    ang = np.degrees(np.arccos(np.clip(np.abs(np.sum(axis * radial, axis=1)), 0, 1)))
    assert np.median(ang) < 2.0, np.median(ang)
    assert np.percentile(ang, 95) < 10.0, np.percentile(ang, 95)


def test_plane_coverage(rs):
    for trial in range(3):
        q, _ = np.linalg.qr(rs.normal(size=(3, 3)))
        n, u, w = q[:, 2], q[:, 0], q[:, 1]
        corners = np.array([-u - w, u - w, u + w, -u + w]) * 5.0
        v = pyvox.voxelize(Mesh(corners, np.array([[0, 1, 2], [0, 2, 3]])), resolution=64, progress=False)
        ax = int(np.argmax(np.abs(n)))
        # Along the axis closest to the normal the plane crosses every voxel column once:
        # the coverages of a column's voxels sum to 1 (a little more where the plane crosses
        # a voxel face inside an L3 column, which then counts in both voxels).
        centre = v.origin + (v.coords + 0.5) * v.voxel_size
        inner = (np.abs(centre @ u) < 4.0) & (np.abs(centre @ w) < 4.0)
        o = [a for a in range(3) if a != ax]
        _, col = np.unique(v.coords[:, o[0]] * 65536 + v.coords[:, o[1]], return_inverse=True)
        total = np.bincount(col, weights=v.coverage[:, ax])
        full = np.bincount(col, weights=~inner) == 0
        assert full.sum() > 500
        # measured: 5th percentile 0.95-0.97, median 1.0-1.02 (spacing c: 0.75 and 0.83)
        assert np.percentile(total[full], 5) >= 0.94, np.percentile(total[full], 5)
        assert 0.98 <= np.median(total[full]) <= 1.1, np.median(total[full])
        lam, e = pyvox.sggx.eigen(v.sggx[inner].astype(np.float64))
        assert np.median(np.abs(e[:, 0, :] @ n)) > np.cos(np.radians(1.0))


# ---- determinism --------------------------------------------------------------------------

def test_bit_identical_across_budgets_and_runs():
    mesh = _sphere(4)
    a = pyvox.voxelize(mesh, resolution=200, memory_budget=32 << 20, progress=False)
    b = pyvox.voxelize(mesh, resolution=200, memory_budget=4 << 30, progress=False)
    c = pyvox.voxelize(mesh, resolution=200, memory_budget=4 << 30, progress=False)
    assert a.stats["batches"] > 1 and b.stats["batches"] == 1
    assert _same(a, b) and _same(b, c)


def test_save_load_and_bad_files(tmp_path, monkeypatch):
    v = pyvox.voxelize(_sphere(2), resolution=32, progress=False)
    p = str(tmp_path / "v.npz")
    v.save(p)
    w = pyvox.load(p)
    assert _same(v, w) and w.voxel_size == v.voxel_size
    umask = os.umask(0)
    os.umask(umask)
    assert os.stat(p).st_mode & 0o777 == 0o666 & ~umask  # not mkstemp's 0600
    data = open(p, "rb").read()
    bad = tmp_path / "trunc.npz"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="trunc.npz"):
        pyvox.load(str(bad))
    # a save that fails midway leaves nothing behind and keeps the old file
    def broken(f, **kw):
        f.write(b"PK partial")
        raise OSError("disk full")
    monkeypatch.setattr(np, "savez_compressed", broken)
    with pytest.raises(OSError, match="disk full"):
        v.save(p)
    assert sorted(os.listdir(tmp_path)) == ["trunc.npz", "v.npz"]
    monkeypatch.undo()
    assert _same(pyvox.load(p), v)
    with pytest.raises(ValueError, match=".npz"):
        v.save(str(tmp_path / "v.vol"))
    # an OSError names the file the user asked for, not the temporary one
    (tmp_path / "afile").write_bytes(b"")
    with pytest.raises(OSError, match="cannot write .*afile/x.npz"):
        v.save(str(tmp_path / "afile" / "x.npz"))


def test_damaged_mesh_files_are_named(tmp_path):
    # a truncated OBJ (its last vertex cut: trimesh's scene transform fails) used to give
    # numpy's "operands could not be broadcast" with no file name
    bad = tmp_path / "cut.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nv 0 1\n")
    with pytest.raises(ValueError, match="cut.obj"):
        Mesh.load(str(bad))
    # a .gltf whose buffer file is missing names it (trimesh's bare 'gone.bin')
    (tmp_path / "t.gltf").write_text(
        '{"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],'
        ' "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],'
        ' "buffers": [{"uri": "gone.bin", "byteLength": 42}],'
        ' "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 36}, {"buffer": 0, "byteOffset": 36, "byteLength": 6}],'
        ' "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3", "max": [1, 1, 0],'
        ' "min": [0, 0, 0]}, {"bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR"}]}')
    with pytest.raises(ValueError, match="the file gone.bin it refers to is missing"):
        Mesh.load(str(tmp_path / "t.gltf"))


@pytest.mark.parametrize("kind", ["stl", "stl_ascii", "ply", "ply_ascii"])
def test_truncated_stl_and_ply_are_named_with_what_they_declare(tmp_path, kind):
    # trimesh read the first lines of a truncated ASCII PLY as the whole mesh (987 of 1280
    # faces at 90%, silently) and called a truncated STL one "with no triangles"
    ico = trimesh.creation.icosphere(3)
    whole = tmp_path / ("whole." + kind.split("_")[0])
    if kind == "stl_ascii":
        ico.export(str(whole), file_type="stl_ascii")
    else:
        ico.export(str(whole), **({"encoding": "ascii"} if kind == "ply_ascii" else {}))
    data = whole.read_bytes()
    assert len(Mesh.load(str(whole)).faces) == 1280
    want = {"stl": "declares 1280 triangles", "stl_ascii": "without its closing 'endsolid'",
            "ply": "declares 642 vertices, 1280 faces", "ply_ascii": "declares 642 vertices, 1280 faces"}[kind]
    for frac in (0.5, 0.9, 0.999):
        cut = tmp_path / ("cut." + kind.split("_")[0])
        cut.write_bytes(data[:int(len(data) * frac)])
        with pytest.raises(ValueError, match=want):
            Mesh.load(str(cut))


def test_an_obj_cut_inside_a_record_is_named(tmp_path):
    # an OBJ has no counts, and trimesh loaded a cut one silently (Spot cut at 60%: 1495 of
    # its 5856 faces); a cut inside a record leaves it short of fields, without its newline
    ico = trimesh.creation.icosphere(2)
    whole = tmp_path / "whole.obj"
    ico.export(str(whole))
    text = whole.read_text()
    assert len(Mesh.load(str(whole)).faces) == 320
    f = text.rindex("\nf ") + 1
    face = text[f:].split("\n", 1)[0].split()
    v = text.index("\nv ") + 1
    vert = text[v:].split("\n", 1)[0].split()
    cuts = {"face": text[:f] + " ".join(face[:3]),                  # two of a face's three indices
            "vertex": text[:v] + " ".join(vert[:3])}                # two of a vertex's coordinates
    if "/" in face[1]:
        cuts["index"] = text[:f] + " ".join(face[:3]) + " " + face[3].split("/")[0] + "/"
    for name, cut in cuts.items():
        p = tmp_path / ("cut_%s.obj" % name)
        p.write_text(cut)
        with pytest.raises(ValueError, match="ends inside a record.*truncated"):
            Mesh.load(str(p))
    p = tmp_path / "no_newline.obj"  # a whole file without its last newline still loads
    p.write_text(text.rstrip("\n"))
    assert len(Mesh.load(str(p)).faces) == 320


def test_load_names_files_that_are_not_volumes(tmp_path):
    import json
    v = pyvox.voxelize(_sphere(2), resolution=24, progress=False)
    good = tmp_path / "v.npz"
    v.save(str(good))
    (tmp_path / "text.npz").write_text("v 0 0 0\nf 1 1 1\n")
    np.save(tmp_path / "arr.npy", np.zeros(3))
    b = bytearray(good.read_bytes())
    mid = len(b) // 2
    b[mid:mid + 64] = bytes(64)
    (tmp_path / "flipped.npz").write_bytes(bytes(b))
    np.savez(tmp_path / "metalist.npz", __meta__=np.frombuffer(json.dumps([1, 2]).encode(), np.uint8))
    z = dict(np.load(good))
    z["lobes"] = z["lobes"][:, 0, :]
    np.savez(tmp_path / "lobes2d.npz", **z)
    z = dict(np.load(good))
    z["coverage"] = z["coverage"][:10]  # well-formed arrays that the volume's checks refuse
    np.savez(tmp_path / "short.npz", **z)
    z = dict(np.load(good))
    z["lobes"][3] = 0.0
    np.savez(tmp_path / "zerolobe.npz", **z)
    for name, what in (("text.npz", "not a pyvox file"), ("arr.npy", "not a pyvox file"),
                       ("flipped.npz", "truncated or corrupt"), ("metalist.npz", "not a pyvox file"),
                       ("lobes2d.npz", "malformed"), ("short.npz", "coverage must be"),
                       ("zerolobe.npz", "orientation data at voxel 3")):
        with pytest.raises(ValueError, match=what) as err:
            pyvox.load(str(tmp_path / name))
        assert name in str(err.value)
    with pytest.raises(IsADirectoryError, match="is a folder"):
        pyvox.load(str(tmp_path))
    assert _same(pyvox.load(str(good)), v)


# ---- extremes -------------------------------------------------------------------------------

def _two_small_spheres(gap):
    s = trimesh.creation.icosphere(3)
    a = s.copy()
    b = s.copy()
    b.vertices += (gap, 0, 0)
    return _mesh(trimesh.util.concatenate([a, b]))


def test_resolution_65536_memory_does_not_grow():
    # two unit spheres 2047 apart along x: at resolution 65536 each spans ~64 voxels; the
    # same geometry at resolution 1024 with the sampling rate 64x (the voxel 64x larger)
    # draws the same samples. Memory must follow the samples, not the grid's length.
    far = _two_small_spheres(2047.0)
    v = pyvox.voxelize(far, resolution=65536, sampling_rate=1.0, progress=False)
    assert tuple(v.dims)[0] == 65536 and len(v) > 0
    w = pyvox.voxelize(far, resolution=1024, sampling_rate=64.0, progress=False)
    ratio = v.stats["samples"] / w.stats["samples"]
    assert 0.99 < ratio < 1.01, ratio
    assert v.stats["peak_device_bytes"] <= 1.5 * w.stats["peak_device_bytes"]


def test_offset_and_tiny_triangles():
    base = _sphere(3)
    off = Mesh(base.vertices + 1e6, base.faces)
    a = pyvox.voxelize(base, resolution=64, progress=False)
    b = pyvox.voxelize(off, resolution=64, progress=False)
    # float64 host assembly: the offset scene is the same grid (1e6 rounds away ~1e-10 of a
    # unit, far below float32 grid coordinates' precision): the same volume bit for bit
    assert np.allclose(b.origin - a.origin, 1e6, rtol=0, atol=1e-6)
    assert same_bits(a, b, grid=False) and np.array_equal(a.dims, b.dims) and np.isfinite(b.sggx).all()
    tiny = np.array([[0, 0, 0], [1e-6, 0, 0], [0, 2e-6, 0], [1, 1, 1], [1, 1 + 1e-6, 1], [1, 1, 1 + 1e-6]])
    t = pyvox.voxelize(Mesh(tiny, np.array([[0, 1, 2], [3, 4, 5]])), resolution=16, progress=False)
    assert len(t) == 2 and np.isfinite(t.sggx).all() and (t.count == 1).all()


def _far_grid_scene(shift):
    """A sphere at x = shift in a grid 65536 voxels long (two tiny triangles pin the box to
    [0, 65536] x [0, 64]^2: voxel size 1, origin 0); coordinates dyadic, so the shift is exact."""
    s = trimesh.creation.icosphere(2)
    v = np.round((np.asarray(s.vertices) * 7.3 + [20.123, 20.37, 20.51]) * 2.0**16) / 2.0**16
    pins = np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [65536, 64, 64], [65535.99, 64, 64], [65536, 63.99, 64]])
    n = len(v)
    return Mesh(np.vstack([v + [shift, 0, 0], pins]),
                np.vstack([np.asarray(s.faces), [[n, n + 1, n + 2], [n + 3, n + 4, n + 5]]]))


@pytest.mark.parametrize("conservative", [False, True])
def test_whole_voxel_shifts_keep_the_bits_across_a_65536_grid(conservative):
    # DESIGN §2: precision must not fall with the place in the grid. The kernels' triangles
    # are taken from their own origin cell (pv/tri.h), so a mesh moved by whole voxels is
    # the same floats and the same volume, moved. With absolute float32 grid coordinates
    # (1/256 voxel apart at x ~ 65536) the far copies changed samples, voxels, coverage and
    # lobes (up to 5.9 degrees).
    def sphere_part(shift):
        v = pyvox.voxelize(_far_grid_scene(shift), resolution=65536, conservative=conservative, progress=False)
        assert np.array_equal(v.dims, [65536, 64, 64]) and v.voxel_size == 1.0 and (np.asarray(v.origin) == 0).all()
        c = np.asarray(v.coords)
        sel = (c[:, 0] >= shift) & (c[:, 0] < shift + 60) & (c[:, 1] > 2)
        return c[sel] - [int(shift), 0, 0], {f: np.asarray(getattr(v, f))[sel]
                                              for f in ("count", "sggx", "coverage", "occupancy")}
    c0, f0 = sphere_part(0.0)
    assert len(c0) > 300
    for shift in (1.0, 4097.0, 65472.0):
        c, f = sphere_part(shift)
        assert np.array_equal(c, c0), shift
        for k in f0:
            assert f[k].tobytes() == f0[k].tobytes(), (shift, k)


def test_vertices_no_face_uses_leave_the_grid():
    # the grid's box is the used vertices' (a file may carry stray ones): a far vertex no
    # face names, first or last in the array, changes nothing
    base = _sphere(2)
    a = pyvox.voxelize(base, resolution=40, progress=False)
    far = np.array([[50.0, -70.0, 9.0]])
    last = Mesh(np.vstack([base.vertices, far]), base.faces)
    first = Mesh(np.vstack([far, base.vertices]), base.faces + 1)
    for m in (last, first):
        b = pyvox.voxelize(m, resolution=40, progress=False)
        assert np.array_equal(a.origin, b.origin) and np.array_equal(a.dims, b.dims) and _same(a, b)


def test_normal_map_needs_uvs():
    with pytest.raises(ValueError, match="uvs"):
        Mesh(np.eye(3), np.array([[0, 1, 2]]), normal_map=np.ones((4, 4, 3)))


def test_normal_map_perturbs_orientation():
    # a flat quad whose map tilts every normal 45 degrees about the u axis
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    uv = V[:, :2].copy()
    F = np.array([[0, 1, 2], [0, 2, 3]])
    tilt = np.array([0.5, 0.5 + 0.5 * np.sin(np.pi / 4), 0.5 + 0.5 * np.cos(np.pi / 4)])
    nm = np.broadcast_to(tilt, (8, 8, 3)).copy()
    v = pyvox.voxelize(Mesh(V, F, uvs=uv, normal_map=nm), resolution=16, progress=False)
    assert "normal_map" in v.stats["passes"]
    lam, e = pyvox.sggx.eigen(v.sggx.astype(np.float64))
    d = e[:, 0, :]
    expect = np.array([0, np.sin(np.pi / 4), np.cos(np.pi / 4)])
    assert np.median(np.abs(d @ expect)) > np.cos(np.radians(2.0))


@pytest.mark.parametrize("shift", [3e9, -2.2e9, 1e12, 1e20])
def test_far_texture_coordinates_are_whole_repeats(shift):
    # a map repeats with period 1: UVs moved by a whole number of repeats read the same
    # texels. Past 2^31 the kernels' wrap used to convert out of int range and read far
    # outside the map (a segmentation fault); the host now moves far faces back.
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    F = np.array([[0, 1, 2], [0, 2, 3]])
    rng = np.random.default_rng(3)
    nm = rng.random((8, 8, 3)).astype(np.float32)
    uv = np.array([[0.25, 0.125], [2.75, 0.0625], [2.5, 3.0], [0.0, 2.875]])  # dyadic: shifts are exact
    whole = float(np.floor(shift))
    a = pyvox.voxelize(Mesh(V, F, uvs=uv, normal_map=nm), resolution=16, progress=False)
    b = pyvox.voxelize(Mesh(V, F, uvs=uv + whole, normal_map=nm), resolution=16, progress=False)
    if abs(whole) < 2.0 ** 52:  # the shift keeps the fractions: the same bits
        assert same_bits(a, b)
    else:  # 1e20 leaves no fraction in float64: it runs, with the texels at whole coordinates
        assert np.array_equal(a.coords, b.coords) and np.isfinite(b.sggx).all()


def test_texture_coordinates_spanning_too_many_repeats_are_refused():
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0]], float)
    uv = np.array([[0.0, 0.0], [3e6, 0.0], [0.0, 1.0]])
    m = Mesh(V, np.array([[0, 1, 2]]), uvs=uv, normal_map=np.full((4, 4, 3), 0.5))
    with pytest.raises(ValueError, match="face 0: its texture coordinates span 3e\\+06 map repeats"):
        pyvox.voxelize(m, resolution=8, progress=False)



_QUAD_V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
_QUAD_F = np.array([[0, 1, 2], [0, 2, 3]])


def _png_map():
    """A 4 x 4 tilted normal texture (a PIL image, as trimesh's glTF materials hold)."""
    from PIL import Image
    return Image.fromarray(np.tile(np.array([160, 128, 240], np.uint8), (4, 4, 1)))


def _unit_map(d, shape=(8, 8)):
    """A constant tangent-space map storing the direction d as (d + 1) / 2."""
    d = np.asarray(d, np.float64) / np.linalg.norm(d)
    return np.broadcast_to(((d + 1.0) / 2.0).astype(np.float32), shape + (3,)).copy()


def _principal(v):
    _, e = pyvox.sggx.eigen(v.sggx.astype(np.float64))
    return e[:, 0, :]


def test_coverage_of_a_plane_on_voxel_faces():
    # a quad lying on voxel faces covers every L3 column of its voxels: at rate 1 the points
    # must leave few empty (pv_lattice_point; the Hammersley points left 5.5% empty, down to
    # 0.72 coverage in a voxel, where rate 2 leaves none)
    v = pyvox.voxelize(Mesh(_QUAD_V, _QUAD_F), resolution=32, progress=False)
    cz = v.coverage[:, 2]
    assert len(v) == 1024 and tuple(v.dims) == (32, 32, 1)
    assert cz.mean() > 0.99 and cz.min() >= 0.9 and np.percentile(cz, 5) >= 0.95

def test_map_covers_only_its_faces():
    # a mapped quad beside a plain one: the plain quad keeps its face normal (it used to read
    # the map at uv (0, 0)); two meshes, or one mesh with map_faces, give the same volume
    tilt = np.array([0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])
    nm = _unit_map(tilt)
    mapped = Mesh(_QUAD_V, _QUAD_F, uvs=_QUAD_V[:, :2], normal_map=nm)
    plain = Mesh(_QUAD_V + (2, 0, 0), _QUAD_F)
    two = pyvox.voxelize([mapped, plain], resolution=48, voxels_per_block=8, progress=False)
    one_mesh = Mesh(np.r_[_QUAD_V, _QUAD_V + (2, 0, 0)], np.r_[_QUAD_F, _QUAD_F + 4],
                    uvs=np.r_[_QUAD_V[:, :2], np.zeros((4, 2))], material_ids=[0, 0, 1, 1], normal_map=nm,
                    map_faces=np.array([True, True, False, False]))
    one = pyvox.voxelize(one_mesh, resolution=48, voxels_per_block=8, progress=False)
    assert same_bits(one, two)
    d = _principal(one)
    on_map, off_map = one.material == 0, one.material == 1
    assert on_map.sum() > 100 and off_map.sum() > 100
    assert np.median(np.abs(d[on_map] @ tilt)) > np.cos(np.radians(2.0))
    assert np.abs(d[off_map, 2]).min() > np.cos(np.radians(1.0))
    r, _, _ = _reference(one_mesh, 48, 8)
    np.testing.assert_array_equal(one.coords, r["coords"])
    np.testing.assert_allclose(one.sggx, r["sggx"], atol=2e-4)


def _two_maps(n, float_second, seed=3):
    """mapped_grid's surface with two maps of other sizes: faces k % 3 = 0, 1, 2 read map 0,
    map 1 and none."""
    g = mapped_grid(seed=seed, n=n)
    rs = np.random.default_rng(seed + 1)
    if float_second:
        m1 = rs.random((5, 9, 3))
        m1[..., 2] = 0.5 + 0.5 * m1[..., 2]
    else:
        m1 = np.concatenate([rs.integers(0, 256, (5, 9, 2)), rs.integers(128, 256, (5, 9, 1))], -1) / 255.0
    mf = (np.arange(g.n_faces) % 3).astype(np.int32)
    mf[mf == 2] = -1
    return Mesh(g.vertices, g.faces, uvs=g.uvs, normal_map=[g.normal_map, m1], map_faces=mf)


@pytest.mark.parametrize("layout", ["default", "group", "modulo"])
@pytest.mark.parametrize("n,float_second,budget", [(5, False, None), (30, True, None), (30, False, 2 << 20)])
def test_several_maps_match_reference(monkeypatch, layout, n, float_second, budget):
    # each face reads its own map (emit.cl PV_MULTI_MAP: the maps' texels one after another,
    # each triangle's (width, height, first texel)): large triangles (n = 5: chunks of one
    # triangle, pv_map_orient8) and small ones (chunks of several, pv_map_orient8v, lanes of
    # other maps), the group layout's and the modulo wrap's scalar lookups, packed bytes and
    # float texels, one batch and several
    V = sys.modules["pyvox.voxelize"]  # the module (pyvox.voxelize is also the function)
    if layout == "group":
        monkeypatch.setattr(V.MeshNodes, "chunk_emit", False)
    elif layout == "modulo":
        kernel = V.pcl.kernel
        monkeypatch.setattr(V.pcl, "kernel", lambda ctx, prog, name, options=(): kernel(
            ctx, prog, name, tuple(options) + (("-DPV_MAP_MODULO",) if prog == "emit" else ())))
    mesh = _two_maps(n, float_second)
    v = pyvox.voxelize(mesh, resolution=48, voxels_per_block=8, memory_budget=budget, progress=False)
    assert {"normal_map", "multi_map"} <= set(v.stats["passes"])
    assert ("normal_map_bytes" in v.stats["passes"]) == (not float_second)
    assert v.stats["batches"] >= (2 if budget else 1)
    r, _, _ = _reference(mesh, 48, 8)
    np.testing.assert_array_equal(v.coords, r["coords"])
    np.testing.assert_array_equal(v.count, r["count"])
    np.testing.assert_array_equal(v.coverage, r["coverage"].astype(np.float32))
    np.testing.assert_array_equal(v.occupancy, r["occupancy"].astype(np.float32))
    np.testing.assert_allclose(v.sggx, r["sggx"], atol=2e-4)
    # map 1 matters: the same faces reading map 0 give other lobes
    mf = mesh.map_faces.copy()
    mf[mf == 1] = 0
    one = Mesh(mesh.vertices, mesh.faces, uvs=mesh.uvs, normal_map=mesh.normal_maps, map_faces=mf)
    assert np.abs(pyvox.voxelize(one, resolution=48, voxels_per_block=8, progress=False).sggx - v.sggx).max() > 0.05


def test_maps_of_several_meshes_are_one_list():
    # a call's meshes may each carry maps (the table's tea set beside a mapped table): the
    # same volume as one mesh with both maps
    a, b = mapped_grid(seed=1, n=12), mapped_grid(seed=2, n=9)
    b = Mesh(b.vertices + (1.5, 0, 0), b.faces, uvs=b.uvs, normal_map=b.normal_map)
    plain = Mesh(a.vertices + (0, 1.5, 0), a.faces)  # a call's meshes: material ids 0, 1, 2
    two = pyvox.voxelize([a, b, plain], resolution=40, progress=False)
    one = Mesh(np.r_[a.vertices, b.vertices, plain.vertices],
               np.r_[a.faces, b.faces + len(a.vertices), plain.faces + len(a.vertices) + len(b.vertices)],
               uvs=np.r_[a.uvs, b.uvs, np.zeros((len(plain.vertices), 2))],
               material_ids=np.r_[np.zeros(a.n_faces, int), np.ones(b.n_faces, int), np.full(a.n_faces, 2)],
               normal_map=[a.normal_map, b.normal_map],
               map_faces=np.r_[np.zeros(a.n_faces, int), np.ones(b.n_faces, int), np.full(a.n_faces, -1)])
    assert same_bits(pyvox.voxelize(one, resolution=40, progress=False), two)
    assert {"normal_map", "multi_map"} <= set(two.stats["passes"])
    assert "multi_map" not in pyvox.voxelize(a, resolution=16, progress=False).stats["passes"]


def test_normal_scale_scales_the_maps_tilt():
    # glTF normalTexture.scale: the map's x and y times s before the normalization; scale 0
    # is the face normal, and s = 0.5 halves tan(tilt)
    tilt = np.array([0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])
    nm = _unit_map(tilt)
    for s, want in ((0.0, (0.0, 0.0, 1.0)), (0.5, (0.0, 0.5, 1.0)), (1.0, tilt)):
        mesh = Mesh(_QUAD_V, _QUAD_F, uvs=_QUAD_V[:, :2], normal_map=nm, normal_scale=s)
        v = pyvox.voxelize(mesh, resolution=16, progress=False)
        w = np.asarray(want) / np.linalg.norm(want)
        assert np.median(np.abs(_principal(v) @ w)) > np.cos(np.radians(1.0)), s
        r, _, _ = _reference(mesh, 16, 64)
        np.testing.assert_allclose(v.sggx, r["sggx"], atol=2e-4)


def _glb_json(src):
    """GLB ``src``'s JSON chunk as a dict, and the bytes after it (the BIN chunk)."""
    import json
    import struct
    b = open(src, "rb").read()
    n = struct.unpack_from("<I", b, 12)[0]
    return json.loads(b[20:20 + n]), b[20 + n:]


def _edited_glb(src, dst, edit):
    """A copy of GLB ``src`` at ``dst`` with its JSON chunk passed through ``edit(doc)``."""
    import json
    import struct
    doc, rest = _glb_json(src)
    edit(doc)
    j = json.dumps(doc).encode()
    j += b" " * (-len(j) % 4)
    body = struct.pack("<I", len(j)) + b"JSON" + j + rest
    open(dst, "wb").write(b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body)
    return str(dst)


def test_gltf_normal_texture_fields(tmp_path):
    # what trimesh drops from a glTF normalTexture, read from the file's JSON: scale (the
    # leaves' 0.5), texCoord (1: trimesh has no such UVs, so flat, said), a name two materials
    # share with other settings (defaults, said), parts without UVs (flat, said)
    src = data_path("plants/polyhaven_potted_plant_02.glb")
    base = Mesh.load(src)
    assert len(base.normal_maps) == 2 and base.normal_scale is None
    leaves = next(i for i, mt in enumerate(_glb_json(src)[0]["materials"]) if "leaves" in mt["name"])

    def scale(doc):
        doc["materials"][leaves]["normalTexture"]["scale"] = 0.5
    m = Mesh.load(_edited_glb(src, tmp_path / "scale.glb", scale))
    on_leaves = m.normal_scale == 0.5
    assert 0 < on_leaves.sum() < m.n_faces and set(np.unique(m.normal_scale)) == {0.5, 1.0}
    np.testing.assert_array_equal(m.face_map(), base.face_map())
    assert len(np.unique(base.face_map()[on_leaves])) == 1  # the leaves' faces: one map

    def texcoord(doc):
        doc["materials"][leaves]["normalTexture"]["texCoord"] = 1
    with pytest.warns(UserWarning, match="other than TEXCOORD_0"):
        m = Mesh.load(_edited_glb(src, tmp_path / "tc.glb", texcoord))
    assert len(m.normal_maps) == 1
    assert (m.face_map()[on_leaves] == -1).all() and (m.face_map()[~on_leaves] == 0).all()

    def dupname(doc):
        doc["materials"][leaves]["normalTexture"]["scale"] = 0.5
        for mt in doc["materials"]:
            mt["name"] = "same"
    with pytest.warns(UserWarning, match="scale 1 and TEXCOORD_0 assumed"):
        m = Mesh.load(_edited_glb(src, tmp_path / "dup.glb", dupname))
    assert m.normal_scale is None and len(m.normal_maps) == 2

    def no_uvs(doc):
        for me in doc["meshes"]:
            for pr in me["primitives"]:
                pr["attributes"].pop("TEXCOORD_0", None)
    with pytest.warns(UserWarning, match="no UVs"):
        m = Mesh.load(_edited_glb(src, tmp_path / "nouv.glb", no_uvs))
    assert m.normal_map is None

    def unnamed(doc, both=0.5, leaf_tc=0):  # trimesh names such materials None
        for mt in doc["materials"]:
            mt.pop("name", None)
            mt["normalTexture"]["scale"] = both
        doc["materials"][leaves]["normalTexture"]["texCoord"] = leaf_tc
    m = Mesh.load(_edited_glb(src, tmp_path / "unnamed.glb", unnamed))  # they agree: their settings
    assert len(m.normal_maps) == 2 and set(np.unique(m.normal_scale)) == {0.5}
    with pytest.warns(UserWarning, match="lack of one"):  # they differ: defaults, said
        m = Mesh.load(_edited_glb(src, tmp_path / "unnamed2.glb", lambda d: unnamed(d, leaf_tc=1)))
    assert m.normal_scale is None and len(m.normal_maps) == 2


def test_zero_map_vectors_and_extreme_scales_keep_the_face():
    # a (0.5, 0.5, 0.5) texel (no direction), or a z-only map under scale 0, gives a sample
    # its face's own orientation (it used to be world +z), in the kernels and the reference
    # alike; a scale of 1e20 (s T's squared length past float32) gives the in-plane tilt, as
    # glTF's normalize((2c - 1) (s, s, 1)) does
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 0, 1], [0, 0, 1]], float)  # a vertical quad, normal +-y
    F = np.array([[0, 1, 2], [0, 2, 3]])
    flat = np.full((4, 4, 3), 0.5, np.float32)
    z_only = np.full((4, 4, 3), 0.5, np.float32)
    z_only[..., 2] = 1.0
    tilt = _unit_map(np.array([np.sin(0.3), 0.0, np.cos(0.3)]))
    for nm, sc, axis in ((flat, None, (0, 1, 0)), (z_only, 0.0, (0, 1, 0)), (tilt, 1e20, (1, 0, 0)),
                         (tilt, -1e20, (1, 0, 0)), (tilt, 1e6, (1, 0, 0))):
        mesh = Mesh(V, F, uvs=V[:, [0, 2]], normal_map=nm, normal_scale=sc)
        v = pyvox.voxelize(mesh, resolution=16, progress=False)
        assert np.abs(_principal(v) @ np.asarray(axis, float)).min() > np.cos(np.radians(1.0)), (sc, axis)
        r, _, _ = _reference(mesh, 16, 64)
        np.testing.assert_allclose(v.sggx, r["sggx"], atol=2e-4)


def test_mesh_arrays_are_fixed():
    # the frames are computed once, so a mesh's arrays cannot change under them: neither in
    # place nor by rebinding (which used to give the old frames' volume), nor through the
    # caller's array
    V = _QUAD_V.copy()
    m = Mesh(V, _QUAD_F, uvs=_QUAD_V[:, :2], normal_map=_unit_map((0.0, 0.0, 1.0)))
    m.face_frames()
    with pytest.raises(ValueError, match="read-only"):
        m.vertices[0, 0] = 5.0
    for name in ("vertices", "faces", "uvs", "normal_maps", "map_faces", "normal_scale"):
        with pytest.raises(AttributeError, match="make a new Mesh"):
            setattr(m, name, getattr(m, name))
    V[0, 0] = 5.0
    assert m.vertices[0, 0] == 0.0
    m.name = "renamed"  # not geometry


def test_faces_reading_no_map_run_flat():
    # map_faces all -1: no face reads a map, so no map pass (model what the scene needs)
    nm = _unit_map((0.3, 0.0, 1.0))
    none = Mesh(_QUAD_V, _QUAD_F, uvs=_QUAD_V[:, :2], normal_map=[nm, nm], map_faces=[-1, -1])
    v = pyvox.voxelize(none, resolution=16, progress=False)
    assert not {"normal_map", "multi_map", "orientation_lists"} & set(v.stats["passes"])
    assert same_bits(v, pyvox.voxelize(Mesh(_QUAD_V, _QUAD_F), resolution=16, progress=False))


def test_mirrored_uvs_keep_the_maps_v_axis():
    # a map tilting normals toward +v; on a quad whose u runs against x (a mirrored unwrap,
    # half of the Damaged Helmet) +v is still +y, so the tilt must be toward +y on both
    tilt = np.array([0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])
    nm = _unit_map(tilt)
    for uv in (_QUAD_V[:, :2], np.c_[1.0 - _QUAD_V[:, 0], _QUAD_V[:, 1]]):
        mesh = Mesh(_QUAD_V, _QUAD_F, uvs=uv, normal_map=nm)
        f = mesh.face_frames().reshape(-1, 3, 3)
        np.testing.assert_allclose(f[:, 1], np.tile([0, 1, 0], (2, 1)), atol=1e-12)  # B = dP/dv
        np.testing.assert_allclose(f[:, 0], np.tile([np.sign(uv[1, 0] - uv[0, 0]), 0, 0], (2, 1)), atol=1e-12)
        v = pyvox.voxelize(mesh, resolution=16, progress=False)
        assert np.median(np.abs(_principal(v) @ tilt)) > np.cos(np.radians(2.0))


def test_tangent_map_orients_tangents():
    # orientation="tangents" reads the tangent map: each sample's tangent is the map's
    # direction in the face frame (here 30 degrees from dP/du about the normal)
    a = np.radians(30.0)
    want = np.array([np.cos(a), np.sin(a), 0.0])
    plain = Mesh(_QUAD_V, _QUAD_F, uvs=_QUAD_V[:, :2])
    mapped = Mesh(_QUAD_V, _QUAD_F, uvs=_QUAD_V[:, :2], tangent_map=_unit_map(want))
    v0 = pyvox.voxelize(plain, resolution=16, orientation="tangents", progress=False)
    v1 = pyvox.voxelize(mapped, resolution=16, orientation="tangents", progress=False)
    assert "tangent_map" in v1.stats["passes"] and "tangent_map" not in v0.stats["passes"]
    assert np.median(np.abs(_principal(v0)[:, 0])) > np.cos(np.radians(1.0))
    assert np.median(np.abs(_principal(v1) @ want)) > np.cos(np.radians(2.0))


def test_conservative_tangents_keep_tangent_lobes():
    # the voxels conservative=True adds take their triangles' orientation of the run's kind:
    # tangents (in the sphere's tangent plane), like the sampled voxels, not normals
    tm = trimesh.creation.icosphere(3)
    mesh = Mesh(tm.vertices, tm.faces, uvs=0.5 + 0.5 * tm.vertices[:, :2])
    v = pyvox.voxelize(mesh, resolution=48, orientation="tangents", conservative=True, progress=False)
    added = v.count == 0
    assert added.sum() > 50
    centre = (v.coords + 0.5) * v.voxel_size + v.origin
    radial = centre / np.linalg.norm(centre, axis=1, keepdims=True)
    dot = np.abs(np.sum(_principal(v) * radial, axis=1))
    assert np.median(dot[~added]) < 0.1 and np.median(dot[added]) < 0.1


def test_gltf_parts_without_the_texture_keep_face_normals(tmp_path):
    from PIL import Image
    tilt = np.array([0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])
    tex = np.rint(_unit_map(tilt) * 255).astype(np.uint8)
    other = np.rint(_unit_map((0.3, 0.0, 1.0)) * 255).astype(np.uint8)

    def part(off, img=None, uv=True):
        V = _QUAD_V + off
        if not uv:
            return trimesh.Trimesh(V, _QUAD_F, process=False)
        mat = trimesh.visual.material.PBRMaterial(normalTexture=Image.fromarray(img) if img is not None else None)
        return trimesh.Trimesh(V, _QUAD_F, visual=trimesh.visual.TextureVisuals(uv=_QUAD_V[:, :2], material=mat),
                               process=False)
    def scene(spec, name):
        sc = trimesh.Scene()
        for i, (img, uv) in enumerate(spec):
            sc.add_geometry(part((2 * i, 0, 0), img, uv), geom_name="p%d" % i)
        path = str(tmp_path / name)
        sc.export(path)
        return path
    # one texture on two parts: their map; a part without it, or without UVs, stays flat
    # (a part without UVs used to drop the map for all)
    mesh = Mesh.load(scene([(tex, True), (None, True), (None, False), (tex, True)], "parts.glb"))
    np.testing.assert_array_equal(mesh.normal_map, tex / np.float32(255))
    x = mesh.triangles()[:, :, 0].mean(1)
    np.testing.assert_array_equal(mesh.map_faces, (x < 2) | ((x > 6) & (x < 8)))
    # two different textures: a map each, on the faces of the part that carries it
    two = Mesh.load(scene([(tex, True), (other, True), (None, True), (tex, True)], "two.glb"))
    assert len(two.normal_maps) == 2 and two.map_faces.dtype == np.int32
    np.testing.assert_array_equal(two.normal_maps[1], other / np.float32(255))
    part = np.floor(two.triangles()[:, :, 0].mean(1) / 2).astype(int)  # the scene's part (dump keeps no order)
    np.testing.assert_array_equal(two.map_faces, np.array([0, 1, -1, 0])[part])
    v2 = pyvox.voxelize(two, resolution=64, progress=False)
    d2 = _principal(v2)
    cx2 = (v2.coords[:, 0] + 0.5) * v2.voxel_size + v2.origin[0]
    want = np.array([0.3, 0.0, 1.0]) / np.linalg.norm([0.3, 0.0, 1.0])
    for i, axis in enumerate((tilt, want, (0.0, 0.0, 1.0), tilt)):
        sel = (cx2 > 2 * i + 0.05) & (cx2 < 2 * i + 0.95)
        assert sel.sum() > 20 and np.median(np.abs(d2[sel] @ axis)) > np.cos(np.radians(2.0)), i
    v = pyvox.voxelize(mesh, resolution=64, progress=False)
    d = _principal(v)
    cx = (v.coords[:, 0] + 0.5) * v.voxel_size + v.origin[0]
    for i in range(4):
        sel = (cx > 2 * i + 0.05) & (cx < 2 * i + 0.95)
        assert sel.sum() > 20
        if i in (0, 3):
            assert np.median(np.abs(d[sel] @ tilt)) > np.cos(np.radians(2.0)), i
        else:
            assert np.abs(d[sel, 2]).min() > np.cos(np.radians(1.0)), i


# ---- bad input ------------------------------------------------------------------------------

@pytest.mark.parametrize("make,match", [
    (lambda: Mesh([[0, 0, 0], [1, 0, np.nan], [0, 1, 0]], [[0, 1, 2]]), "NaN or Inf"),
    (lambda: Mesh([[0, 0, 0], [1, 0, np.inf], [0, 1, 0]], [[0, 1, 2]]), "NaN or Inf"),
    (lambda: Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 3]]), "out of range"),
    (lambda: Mesh(np.zeros((0, 3)), np.zeros((0, 3), int)), "empty"),
    (lambda: Mesh(np.eye(3), np.zeros((0, 3), int)), "no faces"),
    (lambda: pyvox.voxelize(_sphere(1), resolution=0), "resolution"),
    (lambda: pyvox.voxelize(_sphere(1), resolution=70000), "resolution"),
    (lambda: pyvox.voxelize(_sphere(1), orientation="bogus"), "orientation"),
    (lambda: pyvox.voxelize(_sphere(1), sampling_rate=0), "sampling_rate"),
    (lambda: pyvox.voxelize(_sphere(1), sampling_rate="1"), "sampling_rate must be a number"),
    (lambda: pyvox.voxelize([]), "nothing"),
    (lambda: pyvox.voxelize("bunny.obj"), "pyvox.Mesh"),
    (lambda: pyvox.voxelize(_sphere(1), resolution=64, memory_budget=1 << 20, sampling_rate=64), r"over the 2\^31"),
    (lambda: pyvox.voxelize(_sphere(2), resolution=64, memory_budget=1 << 20, sampling_rate=4), "over memory_budget"),
    (lambda: pyvox.voxelize(_sphere(1), resolution=16, memory_budget=float("inf")), "memory_budget"),
    (lambda: pyvox.voxelize(_sphere(1), resolution=16, memory_budget="64"), "memory_budget"),
    (lambda: pyvox.voxelize(_sphere(1), resolution=16, seed=-1), "seed"),
    (lambda: pyvox.voxelize(_sphere(1), resolution=16, seed=2**32), "seed"),
    (lambda: pyvox.voxelize(_sphere(1), resolution=16, seed=1.5), "seed"),
    (lambda: pyvox.voxelize(Mesh([[-1e308, 0, 0], [1e308, 0, 0], [0, 1e308, 0]], [[0, 1, 2]]), resolution=16),
     "extent"),
    (lambda: _quad_map(-np.ones((8, 8, 3))), r"normal_map values must lie in \[0, 1\]"),
    (lambda: _quad_map(np.full((8, 8, 3), 1.5)), r"\(map \+ 1\) / 2"),
    (lambda: _quad_map(np.zeros((0, 0, 3))), "normal_map is empty"),
    (lambda: _quad_map(np.zeros((4, 4, 3), np.int32)), "unsigned integers"),
    (lambda: _quad_map(np.full((4, 4, 3), np.nan, np.float32)), "NaN"),
    (lambda: pyvox.voxelize(_quad_map(np.full((4, 4, 3), 0.5)), resolution=8, orientation="tangents"),
     "carries a normal_map, which orientation='tangents' does not read"),
    (lambda: pyvox.voxelize(Mesh(_QUAD_V, _QUAD_F, uvs=_QUAD_V[:, :2], tangent_map=np.full((4, 4, 3), 0.5)),
                            resolution=8), "orientation='tangents'"),
    (lambda: Mesh(_QUAD_V, _QUAD_F, uvs=_QUAD_V[:, :2], normal_map=np.full((4, 4, 3), 0.5), map_faces=[0.5, 0]),
     "map_faces must be"),
    (lambda: Mesh(_QUAD_V, _QUAD_F, uvs=_QUAD_V[:, :2], normal_map=np.full((4, 4, 3), 0.5), map_faces=[1, 0]),
     r"map_faces\[0\] = 1 is not a map index in \[-1, 1\)"),
    (lambda: Mesh(_QUAD_V, _QUAD_F, uvs=_QUAD_V[:, :2], normal_map=[np.full((4, 4, 3), 0.5)] * 2), "2 maps need map_faces"),
    (lambda: Mesh(_QUAD_V, _QUAD_F, uvs=_QUAD_V[:, :2], normal_map=[np.full((4, 4, 3), 0.5)] * 2,
                  map_faces=np.ones(2, bool)), "must name each face's map"),
    (lambda: Mesh(_QUAD_V, _QUAD_F, uvs=_QUAD_V[:, :2], normal_map=[np.full((4, 4, 3), 0.5), np.full((2, 2, 3), 2.0)],
                  map_faces=[0, 1]), r"normal_map\[1\] values must lie"),
    (lambda: Mesh(_QUAD_V, _QUAD_F, uvs=_QUAD_V[:, :2], normal_map=[]), "normal_map is an empty list"),
    (lambda: Mesh(_QUAD_V, _QUAD_F, uvs=_QUAD_V[:, :2], normal_map=[np.full((4, 4, 3), 0.5), None], map_faces=[0, 1]),
     r"normal_map\[1\] is None"),
    (lambda: Mesh(_QUAD_V, _QUAD_F, uvs=_QUAD_V[:, :2], normal_map=np.full((4, 4, 3), 0.5), normal_scale=[1, 2, 3]),
     r"normal_scale must be a number or \(2,\)"),
    (lambda: Mesh(_QUAD_V, _QUAD_F, uvs=_QUAD_V[:, :2], normal_scale=2.0), "normal_scale needs a normal_map"),
    (lambda: Mesh(_QUAD_V, _QUAD_F, map_faces=np.ones(2, bool)), "map_faces needs"),
    (lambda: pyvox.voxelize(Mesh(_QUAD_V, _QUAD_F), resolution=8, conservative="no"), "conservative must be True or False"),
    (lambda: pyvox.voxelize(Mesh(_QUAD_V, _QUAD_F), resolution=8, progress="no"), "progress must be True or False"),
    (lambda: pyvox.voxelize(Mesh(_QUAD_V, _QUAD_F, uvs=_QUAD_V[:, :2], tangent_map=np.full((4, 4, 3), 0.5)),
                            resolution=8, orientation="auto"), r"orientation='auto' \(normals for a mesh\)"),
])
def test_bad_input(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def _quad_map(nmap):
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    return Mesh(V, [[0, 1, 2], [0, 2, 3]], uvs=V[:, :2], normal_map=nmap)


def test_normal_map_integer_texels_are_unit_fractions():
    # a uint8 map is k / 255 (Mesh.load's conversion), a uint16 map k / 65535: the same
    # volume as the float map of those values, and an 8-bit map still goes packed
    img = np.random.default_rng(3).integers(0, 256, (12, 10, 3)).astype(np.uint8)
    u8, f = _quad_map(img), _quad_map(img.astype(np.float32) / np.float32(255))
    assert np.array_equal(u8.normal_map, f.normal_map) and u8.packed_normal_map() is not None
    a = pyvox.voxelize(u8, resolution=24, progress=False)
    b = pyvox.voxelize(f, resolution=24, progress=False)
    assert _same(a, b) and "normal_map_bytes" in a.stats["passes"]
    w = (img.astype(np.uint16) * 257)  # k / 255 == 257 k / 65535
    assert np.allclose(_quad_map(w).normal_map, f.normal_map, atol=1e-7, rtol=0)
    rgba = np.concatenate([img, np.full(img.shape[:2] + (1,), 255, np.uint8)], 2)
    assert np.array_equal(_quad_map(rgba).normal_map, f.normal_map)  # alpha ignored


@pytest.mark.parametrize("res,vpb,short", [(160, 8, 2 << 20), (256, 16, 3 << 20), (200, 64, 8 << 20)])
def test_memory_budget_errors_name_budgets_that_lead_to_one_that_works(res, vpb, short):
    # a budget too small for the scene (its split triangles, its vertex map, or its own
    # buffers and the largest block's batch) is refused before that stage allocates, with the
    # least budget the stage needs; a budget that passes one stage may be refused at the next,
    # with a larger figure. The last figure runs, stays within itself, and gives the default
    # budget's volume bit for bit
    import re
    m = _sphere(4)
    least, tries = short, 0
    while True:
        try:
            v = pyvox.voxelize(m, resolution=res, voxels_per_block=vpb, memory_budget=least, progress=False)
            break
        except ValueError as err:
            assert "over memory_budget" in str(err) and tries < 3, err
            named = int(float(re.search(r"at least ([0-9.]+) MiB", str(err)).group(1)) * 2**20)
            assert named > least
            least, tries = named, tries + 1
    assert tries >= 1
    assert v.stats["peak_device_bytes"] <= least and v.stats["batches"] > 1
    assert _same(v, pyvox.voxelize(m, resolution=res, voxels_per_block=vpb, progress=False))


def test_budgets_are_refused_before_the_split_and_the_vertex_map_allocate(monkeypatch):
    # a mesh whose half-block pieces alone would outgrow the budget is refused before it is
    # split (fandisk at 65536 had taken 105 s and 19 GiB of host memory to be refused after
    # its vertex map), and a vertex map over the budget before its pairs are allocated
    V = sys.modules["pyvox.voxelize"]
    tri = Mesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float), np.array([[0, 1, 2]]))
    pieces = V._split_pieces(V._longest_edges(np.array([[[0, 0, 0], [65536, 0, 0], [0, 65536, 0]]], float)), 32.0)
    assert pieces == 4.0 ** 12  # 2^16 / 32 = 2^11 per axis; the hypotenuse takes one level more

    def no_split(*a, **k):
        raise AssertionError("split")
    monkeypatch.setattr(V, "_subdivide", no_split)
    with pytest.raises(ValueError, match=r"splits into 1.678e\+07 triangles.*at least 1216\.0 MiB"):
        pyvox.voxelize(tri, resolution=65536, memory_budget=256 << 20, progress=False)
    monkeypatch.undo()

    def no_pairs(*a, **k):
        raise AssertionError("pairs")
    m = _sphere(4)
    monkeypatch.setattr(MeshNodes, "block_write", no_pairs)
    with pytest.raises(ValueError, match="vertex map .* over memory_budget=2.0 MiB"):
        pyvox.voxelize(m, resolution=160, voxels_per_block=8, memory_budget=2 << 20, progress=False)


@pytest.mark.parametrize("scene", ["sphere", "slivers", "mesh-and-curves"])
def test_a_budget_of_a_runs_own_peak_is_never_refused(scene):
    # the checks before the split and the vertex map are lower bounds of what those stages
    # allocate (review helper-35: zero-area slivers draw no pairs; the kinds share one
    # node-offset buffer), so the peak a run reached is a budget that runs, with its bits
    from pyvox import procedural
    s = _sphere(4)
    if scene == "sphere":
        prims, kw = Mesh(s.vertices, s.faces), dict(resolution=128, voxels_per_block=16)
    elif scene == "slivers":  # a triangle and 400 long faces of zero area (a repeated corner)
        a = np.random.default_rng(3).uniform(0, 1, (400, 3))
        d = np.random.default_rng(4).normal(size=(400, 3))
        v = np.concatenate([[[0, 0, 0], [1, 0, 0], [0, 1, 0]], a, a + 0.6 * d])
        f = np.concatenate([[[0, 1, 2]], np.stack([3 + np.arange(400), 403 + np.arange(400), 403 + np.arange(400)], 1)])
        prims, kw = Mesh(v, f), dict(resolution=256, voxels_per_block=8)
    else:
        prims = [Mesh(s.vertices, s.faces), procedural.fabric("flat", n_warp=4, n_weft=4, plies=2, fibers_per_ply=3)]
        kw = dict(resolution=96, voxels_per_block=8)
    held = []
    count = MeshNodes.block_count

    def spy(self, ctx):  # the scene's device bytes once its pieces are made and counted
        out = count(self, ctx)
        held.append((self.m, ctx.pool.current))
        return out
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(MeshNodes, "block_count", spy)
        ref = pyvox.voxelize(prims, progress=False, **kw)
    pieces, current = held[0]
    assert pieces * sys.modules["pyvox.voxelize"]._PIECE_BYTES_LEAST <= current  # the split check's bound
    v = pyvox.voxelize(prims, progress=False, memory_budget=ref.stats["peak_device_bytes"], **kw)
    assert v.stats["peak_device_bytes"] <= ref.stats["peak_device_bytes"] and _same(v, ref)


@pytest.mark.parametrize("rate,vpb,budget,conservative,share", [
    (0.25, 64, 6 << 20, False, None), (0.25, 64, 8 << 20, True, None), (0.25, 64, 8 << 20, True, 0.0),
    (1.0, 32, 16 << 20, False, None)])
def test_memory_budget_holds_at_low_rates_and_conservative(monkeypatch, rate, vpb, budget, conservative, share):
    # the batches' bytes are planned from above at any rate (at 0.25 a voxel holds few
    # samples: its buffers and the masks outweigh a candidate's share; the audit's icosphere
    # at 768, rate 0.25 and 48 MiB peaked at 62 MiB), and the conservative pass's overlaps go
    # in runs within what the budget leaves (it was counted nowhere: 80 MiB under 32), with
    # the bitmap or (share 0) the host's filter; the volume is the default budget's, bit for bit
    if share is not None:
        monkeypatch.setattr(sys.modules["pyvox.voxelize"], "CONSERVATIVE_BITMAP_SHARE", share)
    m = _sphere(4)
    kw = dict(resolution=256, voxels_per_block=vpb, sampling_rate=rate, conservative=conservative, progress=False)
    v = pyvox.voxelize(m, memory_budget=budget, **kw)
    assert v.stats["batches"] > 1 and v.stats["peak_device_bytes"] <= budget
    w = pyvox.voxelize(m, **kw)
    assert w.stats["batches"] == 1 and _same(v, w)
    if conservative:
        assert v.stats["conservative_added"] > 1000


def test_load_names_folders_and_formats_and_saves_take_any_case(tmp_path):
    # helper-34 D2, D10: a folder is not a corrupt mesh, nor an unknown format a truncated
    # one; a volume saves and loads as .NPZ as well
    with pytest.raises(IsADirectoryError):
        Mesh.load(str(tmp_path))
    (tmp_path / "m.fbx").write_bytes(b"Kaydara FBX Binary  \x00")
    with pytest.raises(ValueError, match="not one trimesh reads") as err:
        Mesh.load(str(tmp_path / "m.fbx"))
    assert "corrupt" not in str(err.value)
    v = pyvox.voxelize(_sphere(1), resolution=16, progress=False)
    v.save(str(tmp_path / "V.NPZ"))
    assert _same(v, pyvox.load(str(tmp_path / "V.NPZ")))


def test_cli_voxelize(tmp_path):
    import subprocess
    import sys
    src = tmp_path / "s.obj"
    trimesh.creation.icosphere(2).export(str(src))
    out = tmp_path / "s.npz"
    # cwd: the installed package, not the source tree (which holds no built extension)
    r = subprocess.run([sys.executable, "-m", "pyvox", "voxelize", str(src), "-o", str(out), "--resolution", "48"],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "voxels" in r.stdout and "samples" in r.stdout
    v = pyvox.load(str(out))
    assert len(v) > 0 and v.dims.max() == 48
    # --no-normal-map: a mapped file flat-shaded, and the tangents it then allows
    quad = trimesh.Trimesh(_QUAD_V, _QUAD_F, process=False, visual=trimesh.visual.TextureVisuals(
        uv=_QUAD_V[:, :2], material=trimesh.visual.material.PBRMaterial(normalTexture=_png_map())))
    quad.export(str(tmp_path / "q.glb"))
    for flat in (False, True):
        r = subprocess.run([sys.executable, "-m", "pyvox", "voxelize", str(tmp_path / "q.glb"), "-o", str(out),
                            "--resolution", "16", "--orientation", "tangents", "--quiet"]
                           + (["--no-normal-map"] if flat else []), capture_output=True, text=True, timeout=300,
                           cwd=tmp_path)
        assert (r.returncode == 0) == flat and ("--no-normal-map" in r.stderr) != flat, r.stderr
    r = subprocess.run([sys.executable, "-m", "pyvox", "voxelize", str(tmp_path / "none.obj"), "-o", str(out)],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode != 0 and "none.obj" in r.stderr
    # errors a user makes: one line and status 2, no traceback, nothing written
    (tmp_path / "afile").write_bytes(b"")
    for extra, what in ((["--device", "no-such-device"], "no-such-device"), (["--seed", "-1"], "seed"),
                        (["--memory-budget", "0"], "--memory-budget is in MiB"),
                        (["--memory-budget", "inf"], "--memory-budget is in MiB"),
                        (["-o", str(tmp_path / "v.vox")], "npz"), (["-o", str(tmp_path / "afile" / "v.npz")], "afile")):
        args = ["-o", str(tmp_path / "new.npz")] + extra if extra[0] != "-o" else extra
        r = subprocess.run([sys.executable, "-m", "pyvox", "voxelize", str(src), "--resolution", "24", "--quiet"] + args,
                           capture_output=True, text=True, timeout=300, cwd=tmp_path)
        assert r.returncode == 2 and what in r.stderr and "Traceback" not in r.stderr, (extra, r.stderr)
    assert not (tmp_path / "new.npz").exists() and not (tmp_path / "v.vox").exists()
    # zero-area faces are in no volume: the summary says how many
    with open(src, "a") as f:
        f.write("f 1 1 2\nf 3 3 3\n")
    r = subprocess.run([sys.executable, "-m", "pyvox", "voxelize", str(src), "-o", str(out), "--resolution", "24",
                        "--quiet"], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0 and "2 degenerate faces (zero area" in r.stderr, r.stderr


def test_helmet_normal_map_from_gltf():
    mesh = Mesh.load(data_path("helmet", "DamagedHelmet.glb"))
    assert mesh.normal_map is not None and mesh.uvs is not None
    flat = Mesh(mesh.vertices, mesh.faces, uvs=mesh.uvs, material_ids=mesh.material_ids)
    a = pyvox.voxelize(mesh, resolution=48, progress=False)
    b = pyvox.voxelize(flat, resolution=48, progress=False)
    assert "normal_map" in a.stats["passes"] and "normal_map" not in b.stats["passes"]
    np.testing.assert_array_equal(a.coords, b.coords)  # the map moves orientations, not samples
    # the map's detail spreads the lobes: on average less concentrated than face normals
    la, _ = pyvox.sggx.eigen(a.sggx.astype(np.float64))
    lb, _ = pyvox.sggx.eigen(b.sggx.astype(np.float64))
    assert np.mean(la[:, 1] / la[:, 0]) > np.mean(lb[:, 1] / lb[:, 0])


@pytest.mark.parametrize("n", [4096, 10007])
def test_triangle_sampler_uniform_chi2(n):
    """The rotated-Hammersley square-to-triangle points (kernel bits == reference bits, see
    test_kernels_match_reference) are uniform over the triangle: chi-square over 256
    equal-area sub-triangles, for a power-of-two and a prime count."""
    from scipy import stats
    tri = np.array([[[0.3, 0.1, 0.0], [7.9, 1.3, 0.5], [2.2, 6.1, 1.7]]], np.float32)
    pv_rates = []
    for seed in range(3):
        q, _ = rv.sample_positions(tri, np.array([n]), seed)
        A, B, C = tri[0].astype(np.float64)
        # barycentrics of each sample, then the sub-triangle of a 16x16 split
        M = np.stack([A - C, B - C], 1)
        b, *_ = np.linalg.lstsq(M, (q - C).T, rcond=None)
        b0, b1 = b
        k = 16
        i, j = np.floor(b0 * k).astype(int), np.floor(b1 * k).astype(int)
        i, j = np.clip(i, 0, k - 1), np.clip(j, 0, k - 1)
        upper = (b0 * k - i) + (b1 * k - j) > 1.0
        cell = (i * k + j) * 2 + upper
        counts = np.bincount(cell, minlength=2 * k * k)
        valid = np.zeros((k, k, 2), bool)
        for a in range(k):
            for c in range(k - a):
                valid[a, c, 0] = True
                if a + c < k - 1:
                    valid[a, c, 1] = True
        valid = valid.reshape(-1)
        assert counts[~valid].sum() <= 2  # (rounding at the hypotenuse)
        obs = counts[valid]
        assert len(obs) == k * k
        pv_rates.append(stats.chisquare(obs).pvalue)
    assert min(pv_rates) > 1e-3, pv_rates


def test_load_keeps_the_files_vertex_normals_and_each_parts_uvs(tmp_path):
    # helper-34 B4: an OBJ's vn (here +z on faces wound clockwise, whose geometric normal is
    # -z) orient the face normals, as Mesh(normals=) does; a glTF node's rotation moves them.
    # B3: a part without UVs leaves the other parts theirs (their tangents follow dP/du)
    obj = tmp_path / "cw.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvn 0 0 1\nf 1//1 3//1 2//1\nf 1//1 4//1 3//1\n")
    m = Mesh.load(str(obj))
    np.testing.assert_array_equal(m.normals, np.tile([0.0, 0.0, 1.0], (4, 1)))
    np.testing.assert_array_equal(m.face_normals()[0], np.tile([0.0, 0.0, 1.0], (2, 1)))
    assert Mesh.load(data_path("meshes/spot.obj")).normals is None  # no vn: the winding alone
    rot = trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])
    sc = trimesh.Scene()
    sc.add_geometry(trimesh.Trimesh(_QUAD_V, _QUAD_F, vertex_normals=np.tile([0.0, 0.0, 1.0], (4, 1)), process=False),
                    geom_name="q", transform=rot)
    sc.export(str(tmp_path / "rot.glb"))
    g = Mesh.load(str(tmp_path / "rot.glb"))
    np.testing.assert_allclose(g.normals, np.tile([0.0, -1.0, 0.0], (4, 1)), atol=1e-7)
    sc = trimesh.Scene()  # a non-uniform scale: the inverse transpose, not the transform, moves normals
    sc.add_geometry(trimesh.Trimesh(_QUAD_V, _QUAD_F, vertex_normals=np.tile([0.6, 0.0, 0.8], (4, 1)), process=False),
                    geom_name="q", transform=np.diag([2.0, 1.0, 1.0, 1.0]))
    sc.export(str(tmp_path / "wide.glb"))
    want = np.array([0.3, 0.0, 0.8]) / np.linalg.norm([0.3, 0.0, 0.8])
    np.testing.assert_allclose(Mesh.load(str(tmp_path / "wide.glb")).normals, np.tile(want, (4, 1)), atol=1e-6)
    flat = np.diag([2.0, 1.0, 0.0, 1.0])  # a node scaled to 0 along z: singular, its normals by the adjugate
    sc = trimesh.Scene()
    sc.add_geometry(trimesh.Trimesh(_QUAD_V, _QUAD_F, vertex_normals=np.tile([0.0, 0.6, 0.8], (4, 1)), process=False),
                    geom_name="q", transform=flat)
    sc.export(str(tmp_path / "flat.glb"))
    np.testing.assert_allclose(Mesh.load(str(tmp_path / "flat.glb")).normals, np.tile([0.0, 0.0, 1.0], (4, 1)),
                               atol=1e-7)
    q = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    a = trimesh.Trimesh(q, [[0, 1, 2], [0, 2, 3]], visual=trimesh.visual.TextureVisuals(uv=q[:, [1, 0]]), process=False)
    b = trimesh.Trimesh(q + [3, 0, 0], [[0, 1, 2], [0, 2, 3]], process=False)
    for parts in ([a], [a, b]):
        sc = trimesh.Scene()
        for i, p in enumerate(parts):
            sc.add_geometry(p, geom_name="p%d" % i)
        sc.export(str(tmp_path / "uv.glb"))
        t = Mesh.load(str(tmp_path / "uv.glb")).face_tangents()
        x = Mesh.load(str(tmp_path / "uv.glb")).triangles()[:, :, 0].mean(1)
        np.testing.assert_allclose(t[x < 1.5], np.tile([0.0, 1.0, 0.0], ((x < 1.5).sum(), 1)), atol=1e-12)  # dP/du


def test_load_names_each_material_ids_part(tmp_path):
    # helper-34 B2: the ids follow trimesh's node order (not the file's); part_names says
    # which part each id is
    sc = trimesh.Scene()
    for i, n in enumerate(["zeta", "alpha", "mid"]):
        b = trimesh.creation.box((1, 1, 1))
        b.apply_translation([3 * i, 0, 0])
        sc.add_geometry(b, node_name=n, geom_name=n)
    sc.export(str(tmp_path / "three.glb"))
    m = Mesh.load(str(tmp_path / "three.glb"))
    assert sorted(m.part_names) == ["alpha", "mid", "zeta"]
    x = {"zeta": 0.0, "alpha": 3.0, "mid": 6.0}
    for k, name in enumerate(m.part_names):
        assert m.triangles()[m.material_ids == k][:, :, 0].mean() == pytest.approx(x[name])
    with pytest.raises(ValueError, match="part_names must be 1 strings"):
        Mesh(_QUAD_V, _QUAD_F, part_names=["a", "b"])
    with pytest.raises(AttributeError, match="fixed"):
        m.part_names = ("a", "b", "c")
    import pickle
    assert pickle.loads(pickle.dumps(m)).part_names == m.part_names


def test_passes_are_what_the_scene_needs():
    # one material, normals, no map: no material, tangent or map pass; a second material
    # adds the material pass; a normal map needs the tangent frame and its lookup
    one = pyvox.voxelize(_sphere(2), resolution=24, progress=False)
    assert not {"materials", "tangents", "normal_map", "orientation_lists"} & set(one.stats["passes"])
    two = pyvox.voxelize([_sphere(2), Mesh(_sphere(1).vertices * 0.5, _sphere(1).faces)], resolution=24,
                         progress=False)
    assert "materials" in two.stats["passes"] and "tangents" not in two.stats["passes"]
    mapped = pyvox.voxelize(_quad_map(np.full((4, 4, 3), 0.5, np.float32)), resolution=24, progress=False)
    assert {"tangents", "normal_map"} <= set(mapped.stats["passes"]) and "materials" not in mapped.stats["passes"]


def test_one_material_id_that_is_not_zero_runs_no_material_pass(monkeypatch):
    # every face 7 (or two meshes whose faces all carry one global id): one material, so no
    # material pass, and every voxel holds that id: the volume the pass gives, bit for bit
    s = _sphere(3)
    seven = Mesh(s.vertices, s.faces, material_ids=np.full(len(s.faces), 7))
    kw = dict(resolution=48, progress=False, conservative=True)
    v = pyvox.voxelize(seven, **kw)
    assert "materials" not in v.stats["passes"] and v.stats["conservative_added"] > 0
    assert (v.material == 7).all() and len(v) > 1000
    monkeypatch.setattr(sys.modules["pyvox.voxelize"], "_single_material", lambda kinds: None)
    w = pyvox.voxelize(seven, **kw)
    assert "materials" in w.stats["passes"] and _same(v, w)
    plain = pyvox.voxelize(Mesh(s.vertices, s.faces), **kw)
    assert (plain.material == 0).all()
    assert same_bits(v, plain, tuple(f for f in VOLUME_FIELDS if f != "material"))


def test_non_cubic_grids_get_only_the_blocks_they_need():
    # a 4 x 2 x 0.25 slab at resolution 64, 8 voxels a block: 64 x 32 x 4 voxels, so 8 x 4
    # x 1 blocks at most, and only those the slab's faces meet
    box = trimesh.creation.box(extents=(4.0, 2.0, 0.25))
    v = pyvox.voxelize(Mesh(box.vertices, box.faces), resolution=64, voxels_per_block=8, progress=False)
    assert tuple(v.dims) == (64, 32, 4)
    bm = np.asarray(v.block_mask)
    assert bm.shape[1] == 3 and (bm.max(axis=0) < (8, 4, 1)).all() and v.stats["blocks"] == len(bm) <= 32
    assert (v.coords.max(axis=0) < v.dims).all()


def test_load_refuses_other_format_versions(tmp_path):
    import json
    v = pyvox.voxelize(_sphere(1), resolution=16, progress=False)
    p = tmp_path / "v.npz"
    v.save(str(p))
    z = dict(np.load(p))
    meta = json.loads(bytes(z["__meta__"]).decode())
    assert meta["version"] == pyvox.volume.FORMAT_VERSION
    meta["version"] = pyvox.volume.FORMAT_VERSION + 1
    z["__meta__"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    np.savez(tmp_path / "w.npz", **z)
    with pytest.raises(ValueError, match="format version"):
        pyvox.load(str(tmp_path / "w.npz"))


def test_vertex_map_matches_the_reference():
    # vertex_map.cl (the valid blocks and every block's node list, seen through the plan's
    # per-block candidate sums) against pyvox.reference.voxelize.block_pairs on the float32
    # triangles the kernels read; a sphere and a large sloped triangle that crosses blocks
    s = _sphere(3)
    big = np.array([[-1.1, -0.9, -0.8], [1.2, -0.7, 0.9], [0.1, 1.1, -0.3]])
    mesh = Mesh(np.vstack([s.vertices, big]), np.vstack([s.faces, [[len(s.vertices), len(s.vertices) + 1,
                                                                    len(s.vertices) + 2]]]))
    R, Vb = 96, 16
    plan = sys.modules["pyvox.voxelize"].plan_blocks(mesh, resolution=R, voxels_per_block=Vb)
    k = MeshNodes([mesh], "normals")
    g = Grid(k.bbox(), R, Vb)
    tri, _ = k._assemble(g, 0, 1)
    tri32, org = rv.relative_triangles(tri)
    density = MeshNodes.density(1.0)
    n, _ = rv.tri_prepare(tri32, density, int(np.ceil(0.5 * (Vb / 2.0) ** 2 * density) + 1))
    pairs = rv.block_pairs(tri32.astype(np.float64), Vb, g.nb, sys.modules["pyvox.voxelize"]._GROW, org=org)
    keys = np.unique(pairs[:, 1])
    np.testing.assert_array_equal(np.asarray(plan["keys"], np.int64), keys)
    want = np.bincount(np.searchsorted(keys, pairs[:, 1]), weights=n[pairs[:, 0]], minlength=len(keys))
    np.testing.assert_array_equal(np.asarray(plan["samples"], np.int64), want.astype(np.int64))
    assert len(keys) > 20 and (np.bincount(pairs[:, 0]) > 1).sum() > 10  # triangles across blocks


def test_subdivide_keeps_the_surface():
    # _subdivide (triangles split 4-way until no edge exceeds half a block): the children of
    # a triangle tile it -- their areas sum to its area, their corners lie in it -- and no
    # child edge is longer than the bound
    V_ = sys.modules["pyvox.voxelize"]
    rng = np.random.default_rng(4)
    tri = rng.uniform(0, 40, (60, 3, 3))
    out, parent, _, edge = V_._subdivide(tri, {"mat": None}, 8.0)
    assert len(out) > 4 * len(tri) and (edge <= 8.0).all()
    assert np.allclose(edge, V_._longest_edges(out))

    def area(t):
        return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    np.testing.assert_allclose(np.bincount(parent, weights=area(out), minlength=len(tri)), area(tri), rtol=1e-12)
    p = tri[parent]  # each child corner as barycentrics of its parent: all in [0, 1]
    A = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]], 2)  # (k, 3, 2)
    for c in range(3):
        sol = np.array([np.linalg.lstsq(A[i], out[i, c] - p[i, 0], rcond=None)[0] for i in range(len(out))])
        res = np.einsum("kij,kj->ki", A, sol) - (out[:, c] - p[:, 0])
        assert np.abs(res).max() < 1e-9  # in the parent's plane
        assert (sol >= -1e-12).all() and (sol.sum(1) <= 1 + 1e-12).all()  # inside it


def _spy_kernels(monkeypatch, program, names):
    """Record every call of ``program``'s kernels ``names`` in the pipeline: a list of
    (name, args), each buffer argument read back (uint32) once the kernel is done."""
    import pyopencl as cl
    import pyvox.cl as PCL
    seen, orig = [], PCL.kernel

    class Spy:
        def __init__(self, k, name):
            self.k, self.name = k, name

        def __getattr__(self, a):
            return getattr(self.k, a)

        def __call__(self, queue, g, l, *args):
            ev = self.k(queue, g, l, *args)
            ev.wait()
            host = [np.empty(a.size // 4, np.uint32) if isinstance(a, cl.Buffer) else a for a in args]
            for h, a in zip(host, args):
                if isinstance(a, cl.Buffer):
                    cl.enqueue_copy(queue, h, a)
            seen.append((self.name, host))
            return ev

    def spy(ctx, prog, name, options=()):
        k = orig(ctx, prog, name, options)
        return Spy(k, name) if prog == program and name in names else k
    monkeypatch.setattr(PCL, "kernel", spy)
    return seen


def test_tri_prepare_matches_the_reference(monkeypatch):
    # tri_prepare.cl's sample counts and weights against pyvox.reference.voxelize.tri_prepare
    # (the same float32 operations: exact), degenerate triangles included
    seen = _spy_kernels(monkeypatch, "tri_prepare", ("tri_prepare",))
    s = _sphere(3)
    faces = np.vstack([s.faces, [[0, 0, 1], [2, 3, 3]]])  # two zero-area triangles
    mesh = Mesh(s.vertices, faces)
    v = pyvox.voxelize(mesh, resolution=80, voxels_per_block=16, progress=False)
    (_, args), = seen
    m = int(args[0])
    tri32 = args[1][:12 * m].view(np.float32).reshape(m, 12)[:, :9].reshape(m, 3, 3)
    n, w = rv.tri_prepare(tri32, float(args[3]), int(args[4]))
    np.testing.assert_array_equal(args[5][:m], n)
    np.testing.assert_array_equal(args[6][:m].view(np.float32), w)
    assert n.sum() == v.stats["samples"] and (n == 0).sum() > 2  # the two faces' split parts
    assert v.stats["skipped_degenerate"] == 2  # counted as the user's faces, not their parts


def test_gather_matches_the_reference(monkeypatch):
    # gather.cl (histogram_span, brick_totals, brick_compact, scatter_span) on each batch's
    # records against pyvox.reference.voxelize.gather_records: the same voxels in bin order,
    # the same segments, and each segment the same records (aux, orientation) as a multiset
    seen = _spy_kernels(monkeypatch, "gather", ("brick_compact", "scatter_span"))
    mesh = _sphere(4)
    for budget in (None, 4 << 20):
        seen.clear()
        v = pyvox.voxelize(mesh, resolution=96, voxels_per_block=16, memory_budget=budget, progress=False)
        compacts = [h for n, h in seen if n == "brick_compact"]
        scatters = [h for n, h in seen if n == "scatter_span"]
        assert len(compacts) == v.stats["batches"] and len(scatters) >= len(compacts)
        checked = 0
        for comp, sc in zip(compacts, scatters):  # one emitter (triangles): one scatter a batch
            n_vox = len(comp[4])
            g_lo, g_hi, skey, rank, _, aux, orient = sc[0], sc[1], sc[2], sc[3], sc[4], sc[5], sc[6]
            s_aux, s_orient = sc[9], sc[10]
            vb, vs, vc, order = rv.gather_records(skey[int(g_lo):int(g_hi)], rank, 16)
            n = len(vb)
            assert n <= n_vox
            np.testing.assert_array_equal(comp[4][:n], vb)
            np.testing.assert_array_equal(comp[5][:n], vs)
            np.testing.assert_array_equal(comp[6][:n], vc)
            order = order + int(g_lo)
            want = aux[order].astype(np.uint64) << 32 | orient[order]
            got = s_aux[:len(order)].astype(np.uint64) << 32 | s_orient[:len(order)]
            seg = np.repeat(np.arange(n), vc)  # each sorted record's voxel: compare segments as sets
            assert np.array_equal(got[np.lexsort((got, seg))], want[np.lexsort((want, seg))])
            checked += n
        assert checked == len(v) > 1000
