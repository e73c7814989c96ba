"""Curve records (clkernels/curve_emit.cl): a chunk's samples in one voxel become
moment records, which keep the voxel set and change only how the fit sums (issue 5)."""
import numpy as np
import pytest

import pyvox
from pyvox import procedural
from pyvox.reference import voxelize_curves as R

from tests.test04_mesh_voxelize import _same
from tests.test04_records import _build_with
from tests.test05_curves_voxelize import SGGX_TOL, _angle_deg, _principal, _reference
from tests.conftest import same_bits

VC = __import__("sys").modules["pyvox.voxelize_curves"]

#: every sample its own record: the emission before samples were merged
ONE_A_SAMPLE = "-DPV_RUN_MIN=65u"


def _build_curve_emit_with(monkeypatch, option):
    _build_with(monkeypatch, "curve_emit", option)


def _fabric():
    return procedural.fabric("flat", n_warp=3, n_weft=3, plies=2, fibers_per_ply=6)


_FAB_GRID = dict(resolution=128, voxels_per_block=16, subdivisions=60)


def _voxel_fields_equal(a, b):
    return same_bits(a, b, ("coords", "count", "coverage", "occupancy", "material"), grid=False)


def test_runs_merge_samples_and_keep_the_voxel_set(monkeypatch):
    fab = _fabric()
    a = pyvox.voxelize(fab, progress=False, **_FAB_GRID)
    _build_curve_emit_with(monkeypatch, ONE_A_SAMPLE)
    b = pyvox.voxelize(fab, progress=False, **_FAB_GRID)
    assert a.stats["samples"] == b.stats["samples"] == b.stats["records"] > 10 ** 5
    assert a.stats["records"] < b.stats["records"] / 3 and a.stats["masks"] > 0 == b.stats["masks"]
    assert _voxel_fields_equal(a, b)
    # the lobes move by the groups' bend only: principal tangent axes within 2 degrees
    assert 0 < np.abs(a.sggx - b.sggx).max() < 0.1
    assert np.percentile(_angle_deg(_principal(a.sggx), _principal(b.sggx)), 99) < 2.0


def test_one_record_a_sample_matches_the_per_sample_reference(monkeypatch):
    fab = _fabric()
    _build_curve_emit_with(monkeypatch, ONE_A_SAMPLE)
    vol = pyvox.voxelize(fab, progress=False, **_FAB_GRID)
    ref = _reference([fab], vol, subdivisions=60, merge_runs=False)
    merged = _reference([fab], vol, subdivisions=60)
    assert np.abs(vol.sggx - ref["sggx"]).max() < SGGX_TOL
    assert np.abs(vol.sggx - merged["sggx"]).max() > 10 * SGGX_TOL  # the two rules differ here


def test_a_straight_runs_moment_record_is_exact(rs):
    # sqrt(tr(m) e^T m e) = sum w |e . T| when every T of the group is the same
    d = rs.normal(size=3)
    pts = np.linspace(0, 1, 8)[:, None] * d / np.linalg.norm(d)
    fib = pyvox.Curves(pts, [8], 0.001)
    vol = pyvox.voxelize(fib, resolution=64, voxels_per_block=16, progress=False)
    assert vol.stats["masks"] > 0
    ref = _reference([fib], vol, merge_runs=False)
    assert np.abs(vol.sggx - ref["sggx"]).max() < SGGX_TOL


def _canonical(ids):
    """Group ids renumbered in order of first appearance."""
    seen = {}
    return [seen.setdefault(int(i), len(seen)) for i in ids]


def test_sample_groups_are_a_chunks_samples_in_one_voxel():
    a, b = [0.5, 0.5, 0.5], [1.5, 0.5, 0.5]
    q = np.array([a] * 5 + [b] * 2 + [a] * 3, np.float32)
    node = np.array([0] * 4 + [1] * 6)
    run = R.sample_runs(q, node, (4, 4, 4), chunk=2)
    # node 0: two chunks of one voxel; node 1: chunks [a b], [b a], [a a]
    assert _canonical(run) == [0, 0, 1, 1, 2, 3, 4, 5, 6, 6]
    # a chunk that leaves a voxel and comes back: one group a voxel
    q = np.array([a, a, b, a, b, b, a], np.float32)
    assert _canonical(R.sample_runs(q, np.zeros(7, int), (4, 4, 4), chunk=64)) == [0, 0, 1, 0, 1, 1, 0]


def test_payload_overflow_emits_the_batch_again_with_the_same_bits(monkeypatch):
    fab = _fabric()
    monkeypatch.setattr(VC.CurveNodes, "_PAYLOAD_GUESS", 1.0)
    a = pyvox.voxelize(fab, progress=False, **_FAB_GRID)
    monkeypatch.setattr(VC.CurveNodes, "_PAYLOAD_GUESS", 1e-9)
    b = pyvox.voxelize(fab, progress=False, **_FAB_GRID)
    assert a.stats["payload_retries"] == 0 < b.stats["payload_retries"]
    assert _same(a, b)


def test_moment_records_are_batch_independent():
    fab = _fabric()
    a = pyvox.voxelize(fab, progress=False, **_FAB_GRID)
    b = pyvox.voxelize(fab, progress=False, memory_budget=8 << 20, **_FAB_GRID)
    assert a.stats["batches"] == 1 < b.stats["batches"]
    assert _same(a, b)


def test_mesh_masks_and_curve_payloads_share_a_batch(monkeypatch):
    # a plate's merged records keep their L3 masks in the payload slots before the curves':
    # its voxels are those of the same scene whose curves write no payloads, and the curve
    # voxels match the reference
    plate = pyvox.Mesh(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float) + [0, 0, -0.3],
                       np.array([[0, 1, 2], [0, 2, 3]]))
    fab = procedural.fabric("flat", n_warp=2, n_weft=2, plies=2, fibers_per_ply=3)
    lo, hi = fab.bbox
    fab = pyvox.Curves((fab.points - lo) / (hi - lo).max() * 0.8 + 0.1, fab.counts, fab.radius / (hi - lo).max() * 0.8)
    grid = dict(resolution=128, voxels_per_block=16, subdivisions=60, progress=False)
    vol = pyvox.voxelize([plate, fab], **grid)
    assert vol.stats["batches"] == 1 and vol.stats["masks"] > 100
    z_plane = int(np.floor((-0.3 - vol.origin[2]) / vol.voxel_size))
    mv = vol.coords[:, 2] <= z_plane
    _build_curve_emit_with(monkeypatch, ONE_A_SAMPLE)
    alone = pyvox.voxelize([plate, fab], **grid)
    assert np.array_equal(alone.coords, vol.coords) and mv.sum() > 1000
    for f in ("coverage", "occupancy", "count", "sggx"):
        assert np.array_equal(getattr(alone, f)[mv], getattr(vol, f)[mv]), f
    ref = _reference([fab], vol, subdivisions=60, mat_base=1)
    assert np.array_equal(vol.coords[~mv], ref["coords"])
    assert np.array_equal(vol.coverage[~mv], ref["coverage"].astype(np.float32))
    assert np.abs(vol.sggx[~mv] - ref["sggx"]).max() < SGGX_TOL


def _hull_bounds_numpy(c):
    """The numpy form of bindings/curves.c (the expression it replaced)."""
    from pyvox.curves import _segment_table
    idx, _ = _segment_table(c.counts, c.offsets, c.closed, c.ends)
    p0, p1, p2, p3 = (c.points[idx[:, k]] for k in range(4))
    r = np.maximum(c.radius[idx[:, 1]], c.radius[idx[:, 2]])[:, None]
    sixth = np.float32(1.0 / 6.0)
    b1, b2 = p1 + (p2 - p0) * sixth, p2 - (p3 - p1) * sixth
    lo = (np.minimum(np.minimum(p1, p2), np.minimum(b1, b2)) - r).min(0)
    hi = (np.maximum(np.maximum(p1, p2), np.maximum(b1, b2)) + r).max(0)
    return lo, hi


@pytest.mark.parametrize("kind", ["fabric", "closed", "phantom", "per-point radius"])
def test_curve_bounds_in_c_equal_the_numpy_expression(rs, kind):
    if kind == "fabric":
        c = _fabric()
    else:
        pts = rs.normal(size=(60, 3)) * 10 ** rs.uniform(-3, 3)
        counts = [5, 7, 12, 36]
        radius = rs.uniform(0.001, 0.1, 60) if kind == "per-point radius" else 0.01
        c = pyvox.Curves(pts, counts, radius, closed=[True, False, True, False] if kind == "closed" else None,
                         ends="phantom" if kind == "phantom" else "duplicate")
    lo, hi = np.full(3, np.inf, np.float32), np.full(3, -np.inf, np.float32)
    from pyvox import _ext
    from pyvox.curves import _segment_table
    idx, _ = _segment_table(c.counts, c.offsets, c.closed, c.ends)
    _ext.curve_bounds(np.ascontiguousarray(c.points, np.float32), np.ascontiguousarray(c.radius, np.float32),
                      np.ascontiguousarray(idx, np.int32), lo, hi)
    nlo, nhi = _hull_bounds_numpy(c)
    assert np.array_equal(lo, nlo) and np.array_equal(hi, nhi)
    with pytest.raises(ValueError, match="out of range"):
        _ext.curve_bounds(np.ascontiguousarray(c.points, np.float32), np.ascontiguousarray(c.radius, np.float32),
                          np.ascontiguousarray(idx + c.n_points, np.int32), lo, hi)


@pytest.mark.parametrize("scene", ["fabric", "fabric-adaptive", "thick"])
def test_chunks_a_work_item_give_the_same_records(monkeypatch, scene):
    # curve_emit.cl collects the groups of PV_CURVE_ITEMS chunks before one slot
    # reservation (8 on a CPU device); a group stays within its chunk, so 1, 3 and 8 chunks
    # a work-item give the same volume bit for bit: single- and multi-block chunks,
    # materials, nodes of several chunks (adaptive), filled discs (the frame kernels)
    if scene == "thick":
        t = np.linspace(0, 4 * np.pi, 40)
        pts = np.stack([np.cos(t), np.sin(t), 0.15 * t], 1)
        prim, kw = pyvox.Curves(pts, [len(pts)], 0.03), dict(resolution=96, voxels_per_block=16)
    else:
        prim = _fabric()
        kw = dict(_FAB_GRID, subdivisions=60) if scene == "fabric" else dict(resolution=64, voxels_per_block=16)
    out = {}
    for items in (1, 3, 8):
        monkeypatch.setattr(__import__("sys").modules["pyvox.voxelize"], "CURVE_ITEMS", items)
        out[items] = pyvox.voxelize(prim, progress=False, **kw)
    a = out[1]
    assert len(a) > 1000 and a.stats["masks"] > 0
    assert _same(a, out[3]) and _same(a, out[8])
