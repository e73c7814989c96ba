"""Curve voxelization on PoCL: kernels against the numpy reference, orientation, coverage,
continuity, batching determinism, mixed scenes and bad input (issue 5)."""
import numpy as np
import pytest

import pyvox
from pyvox import sggx
from pyvox.reference import voxelize_curves as R
from pyvox.volume import linear_index

VC = __import__("sys").modules["pyvox.voxelize_curves"]

from tests.conftest import data_path

#: SGGX tolerance kernel vs reference: the kernel stores orientations as 16-bit octahedral
#: codes (0.003 degrees) and sums 2^-28 fixed point; the reference fits float64 vectors.
SGGX_TOL = 2e-4


def _reference(prims, vol, **kw):
    """Reference voxelization of Curves ``prims`` (a list) in ``vol``'s grid."""
    cp, seg, rad, nrm, mat, corg = R.grid_arrays(prims, vol.origin, vol.voxel_size, kw.pop("mat_base", 0),
                                                 V=vol.voxels_per_block)
    return R.voxelize_curves(cp, seg, rad, vol.dims, vol.voxels_per_block, normals=nrm,
                             seg_material=mat if kw.pop("materials", False) else None, corg=corg, **kw)


def _assert_same(vol, ref, materials=False):
    assert np.array_equal(vol.coords, ref["coords"])
    assert np.array_equal(vol.count, ref["count"])
    assert np.array_equal(vol.coverage, ref["coverage"].astype(np.float32))
    assert np.array_equal(vol.occupancy, ref["occupancy"].astype(np.float32))
    assert np.abs(vol.sggx - ref["sggx"]).max() < SGGX_TOL
    if materials:
        assert np.array_equal(vol.material, ref["material"])
    assert vol.stats["samples"] == ref["samples"]


def _wavy(rs, n_curves=3, n_pts=10):
    pts = []
    for _ in range(n_curves):
        t = np.linspace(0, 1, n_pts)[:, None]
        a, b = rs.uniform(-1, 1, 3), rs.uniform(-1, 1, 3)
        pts.append(a + (b - a) * t + 0.15 * np.sin(7 * t + rs.uniform(0, 6, 3)))
    return np.concatenate(pts)


def _principal(S):
    lam, vec = sggx.eigen(S)
    return vec[..., 0, :]


def _angle_deg(a, b):
    c = np.abs(np.sum(a * b, axis=-1)) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(c, 0, 1)))


# ---- kernels against the reference ------------------------------------------------------

CASES = {
    "thin adaptive": (dict(radius=0.002), dict(resolution=96, voxels_per_block=16)),
    "fixed 60": (dict(radius=0.002), dict(resolution=96, voxels_per_block=16, subdivisions=60)),
    # spans ~100 voxels long in 4-voxel pieces, 6 samples each: most pieces draw none
    "fixed 6, long spans": (dict(radius=0.002), dict(resolution=900, voxels_per_block=8, subdivisions=6)),
    "split pieces": (dict(radius=0.002), dict(resolution=200, voxels_per_block=8, sampling_rate=0.5)),
    "disc filled": (dict(radius=0.025), dict(resolution=64, voxels_per_block=16)),
    "normals": (dict(radius=0.002), dict(resolution=96, voxels_per_block=16, orientation="normals")),
    "closed, per-point radius": (dict(closed=True, radius="per-point"), dict(resolution=80, voxels_per_block=32)),
}


@pytest.mark.parametrize("name", list(CASES))
def test_kernels_match_reference(rs, name):
    ckw, vkw = CASES[name]
    pts = _wavy(rs)
    counts = [10, 10, 10]
    radius = ckw.get("radius")
    if radius == "per-point":
        radius = rs.uniform(0.001, 0.03, len(pts))
    c = pyvox.Curves(pts, counts, radius, closed=ckw.get("closed"))
    vol = pyvox.voxelize(c, progress=False, **vkw)
    ref = _reference([c], vol, sampling_rate=vkw.get("sampling_rate", 1.0), subdivisions=vkw.get("subdivisions"),
                     orientation=vkw.get("orientation", "tangents"))
    _assert_same(vol, ref)
    assert vol.orientation == vkw.get("orientation", "tangents")
    if name == "split pieces":
        assert ref["nodes"] > c.n_segments and vol.stats["nodes"]["curve spans"]["after_split"] == ref["nodes"]
    if name == "fixed 60":
        assert vol.stats["samples"] == 60 * c.n_segments
    if name == "fixed 6, long spans":
        assert vol.stats["samples"] == 6 * c.n_segments and ref["nodes"] > 6 * c.n_segments
        assert vol.stats["skipped_degenerate"] == 0


def test_fixed_subdivisions_of_long_spans_keep_to_blocks_along_them():
    # fixed subdivisions capped a span's pieces at their count, so a long span's few pieces each
    # put their whole box of blocks in the block map: one diagonal span at 1024 with 4 samples
    # listed ~130k blocks (millions at 65536, past any memory_budget; audit helper-20 F1). Pieces
    # are at most half a block whatever the samples, and those that draw none are skipped.
    c = pyvox.Curves([[0, 0, 0], [0, 0, 0], [1, 1, 1.0], [1, 1, 1.0]], [4], 1e-4)
    vol = pyvox.voxelize(c, resolution=1024, voxels_per_block=8, subdivisions=4, progress=False)
    assert vol.stats["samples"] == 12 and vol.stats["blocks"] <= 3 * 4 * 8 and len(vol.block_mask) == vol.stats["blocks"]
    assert vol.stats["skipped_degenerate"] == 0  # the empty pieces of live spans are not degenerate spans


def test_curves_far_from_the_world_origin_keep_their_precision(rs):
    # Curves given in float64 far from (0, 0, 0) (hair or fabric placed in a world scene) are
    # stored in float32 from their box's centre (Curves.origin): the voxels are those of the
    # same curves near the origin, and the kernels still match the reference. Stored as
    # float32 world coordinates they moved 1 voxel at an offset of 1e5 and became a
    # staircase at 1e6 (402 voxels instead of 966 here).
    t = np.linspace(0, 1, 20)[:, None]
    P = np.hstack([t, 0.3 * np.sin(5 * t), 0.2 * np.cos(3 * t)])
    near = pyvox.voxelize(pyvox.Curves(P, [20], 0.001), resolution=256, progress=False)
    assert not pyvox.Curves(P, [20], 0.001).origin.any()  # near the origin: stored as given, as before
    for off in (1e5, 1e6, 1e7):
        c = pyvox.Curves(P + off, [20], 0.001)
        assert np.abs(c.world_points() - (P + off)).max() < 1e-6 and np.abs(c.origin - off).max() < 1
        far = pyvox.voxelize(c, resolution=256, progress=False)
        np.testing.assert_allclose(far.origin - near.origin, off, rtol=0, atol=1e-6)
        assert np.array_equal(far.coords, near.coords) and np.array_equal(far.dims, near.dims), off
        np.testing.assert_allclose(far.count, near.count, rtol=0.02, atol=1)
        np.testing.assert_allclose(far.sggx, near.sggx, atol=2e-3)
    # the kernels against the reference on far curves, several batches and two curve sets
    # with different origins in one call (their points joined from one origin)
    pts = _wavy(rs)
    a = pyvox.Curves(pts + [3e5, -2e5, 1e5], [10, 10, 10], 0.01)
    b = pyvox.Curves(pts[::-1] * 0.5 + [3e5 + 0.4, -2e5, 1e5], [15, 15], 0.005)
    assert not np.array_equal(a.origin, b.origin)
    vol = pyvox.voxelize([a, b], resolution=96, voxels_per_block=16, memory_budget=8 << 20, progress=False)
    assert vol.stats["batches"] > 1
    _assert_same(vol, _reference([a, b], vol))
    joined = pyvox.Curves.concatenate([a, b])
    # two origins: one new one for the joined points, each within float32 of the joined extent
    np.testing.assert_allclose(joined.world_points(), np.vstack([a.world_points(), b.world_points()]), rtol=0,
                               atol=1e-6)
    sub = a.subset([2, 0])
    assert np.array_equal(sub.origin, a.origin) and np.array_equal(sub.points[:10], a.points[20:])


def _far_helix_scene(shift):
    """Six helices (dyadic float64 points) at x = shift in a grid 65536 voxels long, pinned to
    [0, 65536] x [0, 64]^2 by two tiny triangles (voxel size 1, origin 0)."""
    t = np.linspace(0, 6 * np.pi, 200)
    pts = [np.stack([20.123 + 40 * t / (6 * np.pi), 32.37 + (5 + 0.7 * k) * np.cos(t + k),
                     32.51 + (5 + 0.7 * k) * np.sin(t + k)], 1) for k in range(6)]
    P = np.round(np.vstack(pts) * 2.0**16) / 2.0**16 + [shift, 0, 0]
    pins = pyvox.Mesh(np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [65536, 64, 64], [65535.99, 64, 64],
                                [65536, 63.99, 64]]), np.array([[0, 1, 2], [3, 4, 5]]))
    return [pyvox.Curves(P, [200] * 6, 0.05), pins]


def test_curves_moved_by_whole_blocks_keep_the_bits_across_a_65536_grid():
    # DESIGN §2: precision must not fall with the place in the grid. The curve kernels take
    # each chunk of 8 control points from its origin cell (pv/curve.h, a multiple of the
    # block size), so curves moved by whole blocks are the same floats and the same volume,
    # moved. With absolute float32 grid coordinates (1/256 voxel apart near 65536) the copy at
    # 32768 lost 2 voxels and gained 2, and changed 32 sample counts, 93 coverages and the
    # lobes by 2e-3 (median relative Frobenius) of the 1144 voxels.
    def part(shift):
        v = pyvox.voxelize(_far_helix_scene(shift), resolution=65536, progress=False)
        assert np.array_equal(v.dims, [65536, 64, 64]) and v.voxel_size == 1.0 and v.voxels_per_block == 64
        c = np.asarray(v.coords)
        sel = (c[:, 0] >= shift + 10) & (c[:, 0] < shift + 70)
        return c[sel] - [shift, 0, 0], {f: np.asarray(getattr(v, f))[sel] for f in ("count", "sggx", "coverage", "occupancy")}
    c0, f0 = part(0)
    assert len(c0) > 1000
    for shift in (64, 4096, 32768, 65408):
        c, f = part(shift)
        assert np.array_equal(c, c0), shift
        for k in f0:
            assert f[k].tobytes() == f0[k].tobytes(), (shift, k)


def test_kernels_match_reference_on_tressfx_hair():
    c = pyvox.Curves.load(data_path("hair", "tfx3_tail.tfx"), radius=0.05)
    vol = pyvox.voxelize(c, resolution=128, voxels_per_block=16, progress=False)
    _assert_same(vol, _reference([c], vol))


def test_block_boxes_hold_every_sample(rs):
    """Each node's grown box (the pairs the vertex map registers) contains its samples:
    otherwise a sample could be lost or kept depending on the batching."""
    c = pyvox.Curves(_wavy(rs, 4, 8), [8] * 4, rs.uniform(0.0, 0.05, 32))
    cp, seg, rad, nrm, _ = R.grid_arrays([c], np.array([-1.5, -1.5, -1.5]), 3.0 / 256)
    V = 8
    node_seg, node_part = R.nodes(R.split_counts(cp, seg, np.float32(V / 2)))
    nt, nd = R.curve_prepare(cp, seg, node_seg, node_part, rad, 8.0, None, 65535)
    q, _, _, node = R.sample_curves(cp, seg, node_seg, node_part, nt, nd, rad, nrm, pyvox.voxelize_curves.disc_directions(),
                                    8.0, False)
    lo, hi = R.block_ranges(cp, seg, node_seg, node_part, rad, V, (10**6,) * 3, 0.125)
    blk = np.floor(q / V).astype(np.int64)
    assert (nd > 1).any() and len(q) > 10000
    assert np.all((blk >= lo[node]) & (blk <= hi[node]))
    # pieces are at most V/2 long: their boxes meet at most 2 blocks a side, plus the radius
    assert np.all(hi - lo <= 2)


@pytest.mark.parametrize("rate", [1.0, 2.5])
def test_samples_along_a_curve_are_at_most_one_spacing_apart(rs, rate):
    """Consecutive samples (within and across spans and pieces) are never farther apart
    than the spacing, one L3 cell / rate, and do not bunch below a tenth of it on average."""
    c = pyvox.Curves(_wavy(rs, 1, 12) * 20 + 30, [12], 0.0)
    cp, seg, rad, nrm, _ = R.grid_arrays([c], np.zeros(3), 1.0)
    node_seg, node_part = R.nodes(R.split_counts(cp, seg, np.float32(4.0)))
    nt, nd = R.curve_prepare(cp, seg, node_seg, node_part, rad, 8 * rate, None, 65535)
    q, _, w, _ = R.sample_curves(cp, seg, node_seg, node_part, nt, nd, rad, None, None, 8 * rate, False)
    step = np.linalg.norm(np.diff(q.astype(np.float64), axis=0), axis=1)
    assert len(node_seg) > len(seg) and np.all(nd == 1)
    assert step.max() <= 1.0 / (8 * rate) * (1 + 1e-4)
    assert step.mean() > 0.1 / (8 * rate)
    # length weights: their sum is the arc length in spacings (midpoint rule)
    assert abs(w.sum() - step.sum() * 8 * rate) < 0.01 * step.sum() * 8 * rate


def test_disc_points_are_uniform_over_the_cross_section():
    """Chi-square on the cross-section points of a wide straight fiber (radius 3 voxels):
    offsets from the axis over r fall evenly into 16 equal-area cells (4 annuli by r^2,
    4 sectors), for all samples and for one step alone."""
    from scipy.stats import chi2
    x = np.linspace(0, 8, 5)
    c = pyvox.Curves(np.stack([x, np.full(5, 10.0), np.full(5, 10.0)], 1), [5], 3.0)
    cp, seg, rad, nrm, _ = R.grid_arrays([c], np.zeros(3), 1.0)
    node_seg, node_part = R.nodes(R.split_counts(cp, seg, np.float32(8.0)))
    nt, nd = R.curve_prepare(cp, seg, node_seg, node_part, rad, 8.0, None, 65535)
    q, _, _, node = R.sample_curves(cp, seg, node_seg, node_part, nt, nd, rad, nrm,
                                    pyvox.voxelize_curves.disc_directions(), 8.0, False)
    assert np.all(nd == np.ceil(np.pi * 9 * 64))
    off = (q[:, 1:].astype(np.float64) - 10.0) / 3.0
    rho2 = np.sum(off ** 2, axis=1)
    assert rho2.max() <= 1 + 1e-5
    cell = np.minimum((rho2 * 4).astype(int), 3) * 4 + ((np.arctan2(off[:, 1], off[:, 0]) + np.pi) / (np.pi / 2)).astype(int) % 4
    for sel in (slice(None), slice(0, int(nd[0]))):
        h = np.bincount(cell[sel], minlength=16)
        e = h.sum() / 16.0
        assert np.sum((h - e) ** 2 / e) < chi2.ppf(0.999, 15), h


# ---- orientation ----------------------------------------------------------------------

def test_straight_fiber_tangent_axis_within_one_degree(rs):
    for _ in range(3):
        d = rs.normal(size=3)
        d /= np.linalg.norm(d)
        a = rs.uniform(-1, 1, 3)
        pts = a + d * np.linspace(0, 2.0, 9)[:, None]
        vol = pyvox.voxelize(pyvox.Curves(pts, [9], 0.0005), resolution=256, voxels_per_block=32, progress=False)
        assert len(vol) > 200
        assert _angle_deg(_principal(vol.sggx), d).max() < 1.0


def test_crimp_normals_orientation(rs):
    """orientation="normals" stores the crimp direction (made perpendicular to the tangent)."""
    d = np.array([1.0, 0.3, 0.0]) / np.linalg.norm([1.0, 0.3, 0.0])
    pts = d * np.linspace(0, 1, 6)[:, None]
    crimp = np.tile([0.2, 0.1, 1.0], (6, 1))
    c = pyvox.Curves(pts, [6], 0.0005, normals=crimp)
    vol = pyvox.voxelize(c, resolution=128, voxels_per_block=16, orientation="normals", progress=False)
    want = crimp[0] - crimp[0].dot(d) * d
    assert _angle_deg(_principal(vol.sggx), want).max() < 1.0
    auto = pyvox.voxelize(c, resolution=128, voxels_per_block=16, progress=False)
    assert auto.orientation == "tangents" and _angle_deg(_principal(auto.sggx), d).max() < 1.0


@pytest.mark.parametrize("pitch", [0.15, 0.6])
def test_helix_voxels_follow_its_pitch(pitch):
    """Tangent elevation of a helix of radius R and rise `pitch` a turn is
    atan(pitch / (2 pi R)); the azimuth is perpendicular to the radius at the voxel."""
    R_, turns = 0.5, 2.0
    s = np.linspace(0, 2 * np.pi * turns, int(24 * turns) + 1)
    pts = np.stack([R_ * np.cos(s), R_ * np.sin(s), pitch * s / (2 * np.pi)], 1)
    vol = pyvox.voxelize(pyvox.Curves(pts, [len(s)], 0.0005), resolution=192, voxels_per_block=32, progress=False)
    e = _principal(vol.sggx)
    e *= np.sign(e[:, 2:3] + 1e-12)
    elev = np.degrees(np.arcsin(np.clip(np.abs(e[:, 2]), 0, 1)))
    want = np.degrees(np.arctan(pitch / (2 * np.pi * R_)))
    centre = vol.origin + (vol.coords + 0.5) * vol.voxel_size
    phi = np.arctan2(centre[:, 1], centre[:, 0])
    tangent_xy = np.stack([-np.sin(phi), np.cos(phi)], 1)
    az_err = _angle_deg(np.concatenate([e[:, :2], np.zeros((len(e), 1))], 1),
                        np.concatenate([tangent_xy, np.zeros((len(e), 1))], 1))
    assert np.abs(elev - want).max() < 2.5
    assert np.percentile(az_err, 95) < 3.0


def test_fixed_subdivisions_weigh_long_spans_by_their_length():
    """With fixed subdivisions a sample stands for |c'| / n voxels, which passes one spacing on
    long spans; weights were clamped there (a 16-voxel span's samples weighed half, S_xx/S_yy
    0.25 where two fibers cross one voxel for a voxel each: audit helper-20 F3). Now every
    weight is divided by the scene's largest, so they stay in proportion to arc length."""
    d = 0.5 + 0.3 / 64  # in the voxel both fibers cross
    A = np.stack([np.linspace(0, 1, 5), np.full(5, d), np.full(5, d)], 1)     # 4 spans of 16 voxels
    B = np.stack([np.full(65, d), np.linspace(0, 1, 65), np.full(65, d)], 1)  # 64 spans of 1 voxel
    c = pyvox.Curves(np.vstack([A, B]), [5, 65], 1e-6)
    vol = pyvox.voxelize(c, resolution=64, voxels_per_block=16, subdivisions=64, progress=False)
    cell = np.floor((np.full(3, d) - vol.origin) / vol.voxel_size).astype(int)
    i = np.flatnonzero((vol.coords == cell).all(1))[0]
    assert vol.count[i] == 4 + 64                 # A: 4 samples of 0.25 voxel, B: 64 of 1/64
    ratio = vol.sggx[i, 0] / vol.sggx[i, 1]
    assert abs(ratio - 1.0) < 5e-3, ratio
    assert 1.0 < vol.stats["curve_weight_divisor"] < VC.WEIGHT_DIVISOR_MAX
    ref = _reference([c], vol, subdivisions=64, weight_divisor=vol.stats["curve_weight_divisor"])
    _assert_same(vol, ref)
    assert np.abs(vol.sggx[i] - ref["sggx"][i]).max() < 1e-4
    # one far longer span elsewhere in the scene: the divisor stops at WEIGHT_DIVISOR_MAX, so
    # the short spans keep their weights' precision (unbounded, it left them one quantum)
    far = np.stack([np.linspace(-40, 40, 2), np.full(2, 3.0), np.full(2, 3.0)], 1)
    c2 = pyvox.Curves(np.vstack([A, B, far]), [5, 65, 2], 1e-6)
    vol2 = pyvox.voxelize(c2, resolution=4096, voxels_per_block=16, subdivisions=64, progress=False)
    assert vol2.stats["curve_weight_divisor"] == VC.WEIGHT_DIVISOR_MAX
    # short spans only: the divisor is 1 and the weights are those of before
    short = pyvox.voxelize(pyvox.Curves(B, [65], 1e-6), resolution=64, voxels_per_block=16, subdivisions=64,
                           progress=False)
    _assert_same(short, _reference([pyvox.Curves(B, [65], 1e-6)], short, subdivisions=64))


def test_length_weights_undo_uneven_parametrisation():
    """Two straight fibers cross the same voxels, one evenly parametrised along x, one
    along y with control points bunched at one end, so its samples are denser there. With
    length weights both directions weigh the same in every voxel they share."""
    x = np.linspace(0.0, 1.0, 6)
    y = np.array([0.0, 0.1, 0.18, 0.25, 0.31, 0.36, 0.41, 0.55, 0.75, 1.0])
    a = np.stack([x, np.full_like(x, 0.5001), np.full_like(x, 0.5001)], 1)
    b = np.stack([np.full_like(y, 0.5001), y, np.full_like(y, 0.5001)], 1)
    c = pyvox.Curves(np.concatenate([a, b]), [len(x), len(y)], 0.0005)
    # rate 8: a voxel's boundary cuts at most one sample step (1/64 voxel) off each end
    vol = pyvox.voxelize(c, resolution=8, voxels_per_block=8, sampling_rate=8.0, progress=False)
    both = np.all(vol.coords[:, :2] == 4, axis=1)  # the voxel the two fibers share
    assert both.sum() == 1
    S = vol.sggx[both][0]
    assert abs(S[0] - S[1]) < 0.04, S
    # the densities really differ: per unit length the y fiber has up to 1.6x the samples
    # (count weights would give S_yy / S_xx far from 1)
    y_only = (vol.coords[:, 0] == 4) & ~both
    assert vol.count[y_only].max() > 1.3 * vol.count[y_only].min()


# ---- coverage and continuity -----------------------------------------------------------

def test_thin_axis_fiber_coverage_is_its_l3_footprint():
    """A thin fiber along x fills one L3 column in each voxel: coverage along x 1/64,
    along y and z 8/64, occupancy 8/512."""
    x = np.linspace(0.0, 1.0, 5)
    pts = np.stack([x, np.full_like(x, 0.33), np.full_like(x, 0.71)], 1)
    c = pyvox.Curves(np.concatenate([pts, [[0.0, 0.0, 0.0], [0.0, 1.0, 1.0]]]), [5, 2], 0.0001)
    vol = pyvox.voxelize(c, resolution=32, voxels_per_block=8, progress=False)
    on = (vol.coords[:, 1] == int(0.33 * 32)) & (vol.coords[:, 2] == int(0.71 * 32)) & (vol.coords[:, 0] > 0)
    assert on.sum() == 31
    assert np.allclose(vol.coverage[on], [1 / 64, 8 / 64, 8 / 64])
    assert np.allclose(vol.occupancy[on], 8 / 512)


@pytest.mark.parametrize("rate", [1.0, 4.0])
def test_thin_diagonal_fiber_coverage_matches_its_l3_footprint(rate):
    """Samples sit on the centre line, spaced at most 1/(8 rate) voxel: every L3 cell the
    line crosses for longer than that is occupied, and no cell it does not cross. So each
    voxel's occupancy and per-axis coverage lie between those of the two cell sets
    (crossed cells from a dense float64 walk along the line)."""
    d = np.array([0.8, 0.5, 0.33])
    pts = 0.05 + d * np.linspace(0, 1, 5)[:, None]
    c = pyvox.Curves(pts, [5], 1e-5)
    vol = pyvox.voxelize(c, resolution=24, voxels_per_block=8, sampling_rate=rate, progress=False)
    n = 2_000_000
    g = (pts[0].astype(np.float32) + d * np.linspace(0, 1, n)[:, None] - vol.origin) / vol.voxel_size
    step = np.linalg.norm(g[1] - g[0])
    cells, run = np.unique(np.floor(g * 8).astype(np.int64), axis=0, return_counts=True)
    vox, l3 = cells // 8, cells % 8
    uk, inv = np.unique(linear_index(vox, vol.dims), return_inverse=True)
    bit = l3[:, 0] + 8 * (l3[:, 1] + 8 * l3[:, 2])

    def footprint(sel):
        bits = np.zeros((len(uk), 512), bool)
        bits[inv[sel], bit[sel]] = True
        o = bits.reshape(-1, 8, 8, 8)
        return bits.sum(1) / 512.0, np.stack([o.any(3).sum((1, 2)), o.any(2).sum((1, 2)), o.any(1).sum((1, 2))], 1) / 64.0

    occ_all, cov_all = footprint(np.ones(len(cells), bool))
    occ_must, cov_must = footprint(run * step > 1.0 / (8 * rate) + 2 * step)
    vk = linear_index(vol.coords, vol.dims)
    assert np.isin(vk, uk).all()  # no voxel off the line
    at = np.searchsorted(uk, vk)
    missing = np.setdiff1d(np.arange(len(uk)), at)
    assert np.all(occ_must[missing] == 0)  # a voxel left out holds no long crossing
    tol = 1e-6
    assert np.all(vol.occupancy <= occ_all[at] + tol) and np.all(vol.occupancy >= occ_must[at] - tol)
    assert np.all(vol.coverage <= cov_all[at] + tol) and np.all(vol.coverage >= cov_must[at] - tol)
    assert occ_must.sum() > 0.2 * occ_all.sum()  # the lower bound is not vacuous


def test_no_gap_at_resolution_4096(rs):
    """A long curve at resolution 4096, default rate: every voxel in which the curve runs
    for more than one spacing (1/8 voxel) in one stretch holds samples, and consecutive
    voxels along the curve are neighbours."""
    t = np.linspace(0, 1, 24)
    pts = np.stack([t, 0.02 * np.sin(9 * t), 0.015 * np.cos(7 * t)], 1)
    c = pyvox.Curves(pts, [24], 1e-6)
    vol = pyvox.voxelize(c, resolution=4096, voxels_per_block=64, progress=False)
    have = set(linear_index(vol.coords, vol.dims).tolist())
    from pyvox.reference.curves import evaluate
    u = np.linspace(0, 1, 8000, endpoint=False)
    pos = evaluate(c, u)[0].reshape(-1, 3)
    g = (pos - vol.origin) / vol.voxel_size
    vox = np.floor(g).astype(np.int64)
    key = linear_index(np.clip(vox, 0, vol.dims - 1), vol.dims)
    step = np.linalg.norm(np.diff(g, axis=0), axis=1)
    assert step.max() < 0.05
    # stretches of constant voxel, their lengths
    change = np.flatnonzero(np.diff(key)) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(key)]])
    run_len = np.array([step[a:b - 1].sum() for a, b in zip(starts, ends)])
    must = {int(key[a]) for a, L in zip(starts, run_len) if L > 0.125 + 0.05}
    assert len(must) > 3000
    assert must <= have
    walk = vox[starts]
    assert np.abs(np.diff(walk, axis=0)).max() <= 1


def test_disc_filled_fiber_fills_its_cross_section():
    r = 2.5  # voxels
    x = np.linspace(0.0, 1.0, 5)
    pts = np.stack([x, np.full_like(x, 0.5), np.full_like(x, 0.5)], 1)
    c = pyvox.Curves(pts, [5], r / 40.0)
    vol = pyvox.voxelize(c, resolution=40, voxels_per_block=8, progress=False)
    centre = vol.origin + (vol.coords + 0.5) * vol.voxel_size
    dist = np.hypot(centre[:, 1] - 0.5, centre[:, 2] - 0.5) / vol.voxel_size
    assert dist.max() < r + 0.9
    inner = (dist < r - 0.9) & (np.abs(centre[:, 0] - 0.5) < 0.5 - vol.voxel_size)
    assert inner.sum() >= 4 * 30
    assert vol.coverage[inner].min() > 0.9 and vol.coverage[inner].mean() > 0.98
    assert vol.occupancy[inner].min() > 0.8
    # every voxel inside the disc is there
    ys, zs = np.meshgrid(np.arange(vol.dims[1]), np.arange(vol.dims[2]), indexing="ij")
    yc = vol.origin[1] + (ys + 0.5) * vol.voxel_size
    zc = vol.origin[2] + (zs + 0.5) * vol.voxel_size
    inside = np.hypot(yc - 0.5, zc - 0.5) / vol.voxel_size < r - 0.9
    assert (vol.coords[:, 0] == 10).sum() >= inside.sum()
    assert _angle_deg(_principal(vol.sggx), np.array([1.0, 0, 0])).max() < 1.0


# ---- batching, runs, mixed scenes ------------------------------------------------------

@pytest.mark.parametrize("rate, budget_mib", [(0.1, 12), (0.25, 64)])
def test_memory_budget_holds_for_curves_at_any_rate(rate, budget_mib):
    # the batches' bytes from above for curves as for triangles (a node's voxels, bricks and
    # moment records: curve_plan_bounds), not a share a candidate: at rate 0.1 a fabric's
    # voxels are 0.7x its samples, and the old plan peaked at 1.5x a 12 MiB budget (1.26x
    # 64 MiB at rate 0.25; at rate 1 the Table 3 flat fabric at 32 x 64 took 6017 MiB of a
    # 5526 MiB default); the volume is the default budget's, bit for bit, and the mixed
    # scene's too
    fab = pyvox.procedural.fabric("flat", n_warp=8, n_weft=8)
    kw = dict(resolution=256, sampling_rate=rate, progress=False)
    budget = budget_mib << 20
    v = pyvox.voxelize(fab, memory_budget=budget, **kw)
    assert v.stats["batches"] > 1 and v.stats["peak_device_bytes"] <= budget
    w = pyvox.voxelize(fab, **kw)
    assert w.stats["batches"] == 1
    for f in ("coords", "count", "sggx", "coverage", "occupancy", "material"):
        assert np.array_equal(getattr(v, f), getattr(w, f)), f
    if rate == 0.25:  # a mesh beside the curves: its masks and the curves' payloads share slots
        import trimesh
        t = trimesh.creation.icosphere(3)
        lo, hi = fab.bbox
        mesh = pyvox.Mesh(t.vertices * 0.2 * (hi - lo).max() + (lo + hi) / 2, t.faces)
        a = pyvox.voxelize([fab, mesh], memory_budget=budget, **kw)
        b = pyvox.voxelize([fab, mesh], **kw)
        assert a.stats["batches"] > 1 and a.stats["peak_device_bytes"] <= budget
        for f in ("coords", "count", "sggx", "coverage", "occupancy", "material"):
            assert np.array_equal(getattr(a, f), getattr(b, f)), f


def test_least_curve_budget_named_by_the_error_holds():
    # a budget too small is refused naming the least that fits; that one runs within itself
    # (the curve emitter's chunk lists, 12 bytes a chunk, were unplanned: a hanging fabric
    # at its least budget went 8 KB over, at the upload of cv_chunk_j0), with the default's bits
    import re
    fab = pyvox.procedural.fabric("hanging", n_warp=3, n_weft=3, plies=1, fibers_per_ply=3)
    kw = dict(resolution=256, sampling_rate=0.1, progress=False)
    with pytest.raises(ValueError, match="raise it to at least") as exc:
        pyvox.voxelize(fab, memory_budget=4 << 20, **kw)
    least = int(float(re.search(r"at least ([0-9.]+) MiB", str(exc.value)).group(1)) * 2**20)
    v = pyvox.voxelize(fab, memory_budget=least, **kw)
    assert v.stats["batches"] > 1 and v.stats["peak_device_bytes"] <= least
    w = pyvox.voxelize(fab, **kw)
    for f in ("coords", "count", "sggx", "coverage", "occupancy", "material"):
        assert np.array_equal(getattr(v, f), getattr(w, f)), f


def test_deterministic_across_memory_budgets_and_runs():
    fab = pyvox.procedural.fabric("folded")
    kw = dict(resolution=384, voxels_per_block=16, subdivisions=500, progress=False)
    a = pyvox.voxelize(fab, **kw)
    b = pyvox.voxelize(fab, memory_budget=32 << 20, **kw)
    c = pyvox.voxelize(fab, memory_budget=32 << 20, **kw)
    assert a.stats["batches"] == 1 and b.stats["batches"] > 1
    for v in (b, c):
        for f in ("coords", "count", "sggx", "coverage", "occupancy", "material"):
            assert np.array_equal(getattr(a, f), getattr(v, f)), f
    assert set(np.unique(a.material)) == {0, 1}  # warp and weft


def test_mixed_mesh_and_curves_keep_materials_apart(rs):
    """One volume of a mesh (material 0) and two Curves (materials 1..2 and 3): the curve
    voxels are exactly the reference's in the shared grid, with offset material ids."""
    quad = pyvox.Mesh(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float) + [0, 0, -0.6],
                      np.array([[0, 1, 2], [0, 2, 3]]))
    pts = _wavy(rs, 2, 8) * 0.4 + [0.5, 0.5, 0.3]
    c1 = pyvox.Curves(pts, [8, 8], 0.002, material_ids=[0, 1])
    c2 = pyvox.Curves(_wavy(rs, 1, 8) * 0.4 + [0.5, 0.5, 0.3], [8], 0.002)
    vol = pyvox.voxelize([quad, c1, c2], resolution=64, voxels_per_block=16, progress=False)
    assert vol.orientation == "mixed"
    z_plane = int(np.floor((-0.6 - vol.origin[2]) / vol.voxel_size))
    mesh_vox = vol.coords[:, 2] <= z_plane
    assert np.all(vol.material[mesh_vox] == 0) and mesh_vox.sum() > 1000
    assert set(np.unique(vol.material[~mesh_vox])) == {1, 2, 3}
    ref = _reference([c1, c2], vol, mat_base=1, materials=True)
    sub = pyvox.SparseVolume(vol.coords[~mesh_vox], vol.sggx[~mesh_vox], vol.coverage[~mesh_vox],
                             vol.count[~mesh_vox], vol.occupancy[~mesh_vox], vol.material[~mesh_vox],
                             dims=vol.dims)
    assert np.array_equal(sub.coords, ref["coords"]) and np.array_equal(sub.material, ref["material"])
    assert np.array_equal(sub.count, ref["count"]) and np.abs(sub.sggx - ref["sggx"]).max() < SGGX_TOL


def test_fibers_from_the_knitted_tube_voxelize():
    yarns = pyvox.Curves.load(data_path("curves", "knittube.bcc"), radius=0.05)
    fib = pyvox.procedural.fibers_from_yarns(yarns.subset([0, 1]), plies=2, fibers_per_ply=3, points_per_segment=1)
    vol = pyvox.voxelize(fib, resolution=128, voxels_per_block=16, subdivisions=8, progress=False)
    assert vol.stats["samples"] == 8 * fib.n_segments
    assert len(vol) > 1000 and vol.stats["skipped_degenerate"] == 0


def test_shard_spans_with_a_mesh_in_the_scene_says_it_runs_in_one_pass(rs):
    # shards are of curve-only scenes; with a mesh beside the curves shard_spans was ignored
    # without a word (audit helper-20 F4)
    quad = pyvox.Mesh(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float), np.array([[0, 1, 2], [0, 2, 3]]))
    c = pyvox.Curves(_wavy(rs, 3, 10) * 0.4 + 0.5, [10] * 3, 0.002)
    with pytest.warns(RuntimeWarning, match="shard_spans applies to scenes of curves only.*27 curve spans"):
        vol = pyvox.voxelize([quad, c], resolution=32, voxels_per_block=8, shard_spans=5, progress=False)
    assert "shards" not in vol.stats
    with pytest.raises(ValueError, match="shard_spans must be an integer"):  # checked whatever the scene
        pyvox.voxelize([quad, c], resolution=32, voxels_per_block=8, shard_spans="abc", progress=False)
    with pytest.raises(ValueError, match="shard_spans and blocks exclude each other"):
        pyvox.voxelize(c, resolution=32, voxels_per_block=8, shard_spans=5, blocks=(0, 1), progress=False)


def test_cli_names_zero_length_curve_spans(tmp_path, capsys):
    # they were called "zero-area faces", with a hint about conservative=True (audit helper-20 F7)
    from pyvox.cli import main
    obj = tmp_path / "deg.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 2 2 2\nl 1 2 3\nl 4 4\n")
    rc = main(["voxelize", str(obj), "-o", str(tmp_path / "deg.npz"), "--resolution", "32", "--curve-radius", "0.01",
               "--quiet"])
    err = capsys.readouterr().err
    assert rc == 0 and "zero-length curve spans drew no samples" in err and "faces" not in err, err


def test_cli_voxelizes_a_tressfx_file(tmp_path):
    from pyvox.cli import main
    out = tmp_path / "tail.npz"
    rc = main(["voxelize", data_path("hair", "tfx3_tail.tfx"), "-o", str(out), "--resolution", "64",
               "--voxels-per-block", "16", "--subdivisions", "8", "--curve-radius", "0.05", "--quiet"])
    vol = pyvox.load(str(out))
    assert rc == 0 and len(vol) > 100 and vol.orientation == "tangents" and vol.stats["samples"] == 8 * 474 * 15


# ---- bad input ---------------------------------------------------------------------------

@pytest.mark.parametrize("kw,match", [
    (dict(subdivisions=0), "subdivisions"),
    (dict(subdivisions=2.5), "subdivisions"),
    (dict(subdivisions=True), "subdivisions"),
    (dict(subdivisions=70000), "subdivisions"),
    (dict(orientation="binormals"), "orientation"),
])
def test_bad_arguments(rs, kw, match):
    c = pyvox.Curves(_wavy(rs, 1, 4), [4], 0.01)
    with pytest.raises(ValueError, match=match):
        pyvox.voxelize(c, resolution=32, progress=False, **kw)


def test_bad_curves_are_rejected_before_voxelizing(rs):
    with pytest.raises(ValueError, match="curve 1 has 1 point"):
        pyvox.Curves(np.zeros((5, 3)), [4, 1], 0.1)
    with pytest.raises(ValueError, match="radius of point 2"):
        pyvox.Curves(rs.normal(size=(4, 3)), [4], [0.1, 0.1, -1, 0.1])
    with pytest.raises(ValueError, match="radius of curve 0"):
        pyvox.Curves(rs.normal(size=(4, 3)), [4], [np.nan])
    with pytest.raises(ValueError, match="sum to 5"):
        pyvox.Curves(rs.normal(size=(4, 3)), [2, 3], 0.1)
    p = rs.normal(size=(4, 3))
    p[3, 1] = np.nan
    with pytest.raises(ValueError, match="point 3"):
        pyvox.Curves(p, [4], 0.1)
    with pytest.raises(ValueError, match="prims\\[1\\]"):
        pyvox.voxelize([pyvox.Curves(p[:3], [3], 0.1), "hair.tfx"], progress=False)


def test_degenerate_spans_are_skipped_and_counted():
    p = np.array([[0, 0, 0], [0, 0, 0], [0, 0, 0], [1, 1, 1], [1, 1, 1], [2, 1, 1.0]])
    c = pyvox.Curves(p, [3, 3], 0.001)
    vol = pyvox.voxelize(c, resolution=32, voxels_per_block=8, progress=False)
    assert vol.stats["skipped_degenerate"] == 2 and len(vol) > 10


@pytest.mark.parametrize("sub", [None, 8])
def test_zero_length_spans_across_chunks_are_skipped(sub):
    # a zero-length span whose points lie in two chunks of 8 (two origin cells) came out of
    # rounding with a speed bound of noise and drew samples: 6 of 40 such spans (review of
    # session 24); the host now writes them as four times p1
    rs = np.random.RandomState(5)
    pts = []
    for _ in range(40):
        a = rs.uniform(-1, 1, 3)
        b = a + rs.uniform(-0.3, 0.3, 3)
        pts.append(np.stack([a, a, a, b, b + 0.01]))
    c = pyvox.Curves(np.concatenate(pts), [5] * 40, 0.003)
    idx, _ = c.segments()
    q = c.points[idx]
    zero = int((q == q[:, 1:2]).all(axis=(1, 2)).sum())
    vol = pyvox.voxelize(c, resolution=256, voxels_per_block=16, subdivisions=sub, progress=False)
    assert zero == 40 and vol.stats["skipped_degenerate"] == zero
    _assert_same(vol, _reference([c], vol, subdivisions=sub, weight_divisor=vol.stats["curve_weight_divisor"]))
    assert np.array_equal(c.segments()[0], idx)  # the curves' own table is left as it is


def test_mixed_volumes_render_build_and_export_each_voxel_by_its_kind(rs, tmp_path):
    """A mesh-and-curves volume ("mixed") holds flake lobes in the mesh voxels and tangent
    lobes in the curve voxels (tangent_materials names their material ids). render used to
    read every lobe as the phase's kind (the hair's tangents as flake normals under the
    specular phase, FLIP 0.05 off), build_lod pooled the two kinds, and the export wrote
    tangents as flakes. Now each voxel is converted by its kind: a mixed volume renders as the
    volume of one kind its voxels convert to, and its pyramid is that of the flake volume."""
    from pyvox.reference import lod as ref_lod
    from pyvox.render import convert_lobes
    quad = pyvox.Mesh(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float) + [0, 0, -0.6],
                      np.array([[0, 1, 2], [0, 2, 3]]))
    c1 = pyvox.Curves(_wavy(rs, 2, 8) * 0.4 + [0.5, 0.5, 0.3], [8, 8], 0.004, material_ids=[0, 1])
    c2 = pyvox.Curves(_wavy(rs, 1, 8) * 0.4 + [0.5, 0.5, 0.3], [8], 0.004)
    vol = pyvox.voxelize([quad, c1, c2], resolution=32, voxels_per_block=8, progress=False)
    assert vol.orientation == "mixed" and vol.tangent_materials == ((1, 4),)
    t = vol.tangent_voxels()
    assert np.array_equal(t, vol.material >= 1) and 0 < t.sum() < len(vol)

    def as_one_kind(to, orientation):
        S = np.array(vol.sggx)
        sel = t if to == "flakes" else ~t
        S[sel] = convert_lobes(S[sel], to)
        return pyvox.SparseVolume(vol.coords, S, vol.coverage, vol.count, vol.occupancy, vol.material,
                                  vol.voxel_size, vol.origin, vol.dims, orientation)
    flakes, tangents = as_one_kind("flakes", "normals"), as_one_kind("tangents", "tangents")
    cam = pyvox.Camera.frame(vol, width=12, height=12)
    for phase, same in (("specular", flakes), ("fiber", tangents)):
        img = pyvox.render(vol, cam, spp=2, phase=phase, progress=False)
        np.testing.assert_array_equal(img, pyvox.render(same, cam, spp=2, phase=phase, progress=False))
    as_read = pyvox.SparseVolume(vol.coords, vol.sggx, vol.coverage, vol.count, vol.occupancy, vol.material,
                                 vol.voxel_size, vol.origin, vol.dims, "normals")   # what render did
    assert not np.array_equal(pyvox.render(vol, cam, spp=2, progress=False),
                              pyvox.render(as_read, cam, spp=2, progress=False))
    # the pyramid: level 0 as it is, coarse levels the flake volume's, said "normals"
    pyr, want = pyvox.build_lod(vol, levels=2, progress=False), pyvox.build_lod(flakes, levels=2, progress=False)
    assert pyr.levels[0] is vol
    for a, b in zip(pyr.levels[1:], want.levels[1:]):
        assert a.orientation == "normals" and np.array_equal(a.lobes, b.lobes) and np.array_equal(a.weights, b.weights)
    for a, b in zip(ref_lod.build_lod(vol, levels=2).levels[1:], ref_lod.build_lod(flakes, levels=2).levels[1:]):
        assert a.orientation == "normals" and np.array_equal(a.lobes, b.lobes)
    img = pyvox.render(pyr, cam, spp=2, lod=2, phase="fiber", progress=False)  # coarse flakes -> tangents
    np.testing.assert_array_equal(img, pyvox.render(want, cam, spp=2, lod=2, phase="fiber", progress=False))
    # files keep both: the ranges and each level's orientation
    pyr.save(tmp_path / "p.npz")
    back = pyvox.load(tmp_path / "p.npz")
    assert back.levels[0].tangent_materials == ((1, 4),) and [lev.orientation for lev in back.levels[1:]] == ["normals"] * 2
    np.testing.assert_array_equal(pyvox.render(back, cam, spp=2, lod=1, progress=False),
                                  pyvox.render(pyr, cam, spp=2, lod=1, progress=False))
    vol.save(tmp_path / "v.npz")
    assert pyvox.load(tmp_path / "v.npz").tangent_materials == ((1, 4),)
    # the export's S.vol: flake lobes of every voxel
    from pyvox import export
    export.mitsuba(vol, str(tmp_path / "m"), phase="sggx")
    ref = export.mitsuba(flakes, str(tmp_path / "f"), phase="sggx")
    assert ref and open(tmp_path / "m" / "S.vol", "rb").read() == open(tmp_path / "f" / "S.vol", "rb").read()
    with pytest.raises(ValueError, match="needs tangent_materials"):
        pyvox.SparseVolume(vol.coords, vol.sggx, vol.coverage, orientation="mixed")
    with pytest.raises(ValueError, match="for a 'mixed' volume only"):
        pyvox.SparseVolume(vol.coords, vol.sggx, vol.coverage, tangent_materials=[(1, 4)])


def test_coarse_levels_say_what_their_lobes_describe(rs, tmp_path):
    # (helper-31's review) a curve pyramid's coarse level used on its own (render(level),
    # export.mitsuba(level)) read its tangent lobes as flakes: the levels had no orientation
    # and a bare level fell back to "normals". They carry level 0's now ("normals" for mixed).
    from pyvox import export
    from pyvox.render import convert_lobes
    from pyvox.volume import LodLevel, LodPyramid
    c = pyvox.Curves(_wavy(rs, 3, 10) * 0.4 + 0.5, [10] * 3, 0.004)
    vol = pyvox.voxelize(c, resolution=32, voxels_per_block=8, progress=False)
    pyr = pyvox.build_lod(vol, levels=2, progress=False)
    assert [lev.orientation for lev in pyr.levels[1:]] == ["tangents", "tangents"]
    cam = pyvox.Camera.frame(vol, width=10, height=10)
    np.testing.assert_array_equal(pyvox.render(pyr.levels[1], cam, spp=2, progress=False),
                                  pyvox.render(pyr, cam, spp=2, lod=1, progress=False))
    export.mitsuba(pyr.levels[1], str(tmp_path / "m"), phase="sggx")
    lev = pyr.levels[1]
    from tests.test07_render_mitsuba import read_vol
    got = read_vol(tmp_path / "m" / "S.vol")[0]
    S = export.single_lobes(convert_lobes(lev.lobes, "flakes"), lev.weights)
    np.testing.assert_allclose(got[lev.coords[:, 2], lev.coords[:, 1], lev.coords[:, 0]], S, rtol=1e-6, atol=1e-7)
    # a hand-made coarse level under a mixed level 0 must say its kind; no range, no mixed volume
    quad = pyvox.Mesh(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0]], float) + [0, 0, -0.2], np.array([[0, 1, 2]]))
    mixed = pyvox.voxelize([quad, c], resolution=32, voxels_per_block=8, progress=False)
    mp = pyvox.build_lod(mixed, levels=1, progress=False)
    l1 = mp.levels[1]
    bare = LodLevel(l1.coords, l1.lobes, l1.weights, l1.coverage, l1.occupancy, l1.material, l1.voxel_size,
                    l1.origin, l1.dims)
    with pytest.raises(ValueError, match="must say what its lobes describe"):
        LodPyramid([mixed, bare])
    with pytest.raises(ValueError, match="one or more"):
        pyvox.SparseVolume(mixed.coords, mixed.sggx, mixed.coverage, orientation="mixed", tangent_materials=[])
