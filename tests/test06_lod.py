"""LoD builder: orientation methods, distances, density rules, determinism, errors, CLI."""
import numpy as np
import pytest

import pyvox
from pyvox import lod, sggx
from pyvox.volume import LodLevel, SparseVolume, linear_index, load

OCT = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)])  # octant order


def fiber_lobe(rs, axis, spread=0.05, n=200):
    """A LoD-0 lobe fitted to tangents scattered about `axis` (pyvox's tangent convention:
    the lobe's NDF is the tangent distribution, principal axis = largest eigenvector)."""
    return sggx.fit(np.asarray(axis, float) + rs.normal(scale=spread, size=(n, 3)), kind="tangents")


def principal_axis(S):
    lam, vec = sggx.eigen(S)
    return vec[..., 0, :]


def angle_deg(a, b):
    c = abs(np.dot(a, b)) / np.linalg.norm(a) / np.linalg.norm(b)
    return np.degrees(np.arccos(min(c, 1.0)))


def random_volume(rs, side=16, fill=0.5):
    g = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)
    g = g[rs.uniform(size=len(g)) < fill]
    n = len(g)
    S = sggx.from_normal(rs.normal(size=(n, 3)), rs.uniform(0.1, 0.6, n))
    return SparseVolume(g, S, rs.uniform(0, 1, (n, 3)), count=rs.integers(0, 20, n), material=rs.integers(0, 4, n))


# ---- orientation methods ----------------------------------------------------------------

def three_families(rs):
    """7 children: x fibers (2 x count 25), y (3 x 10), z (2 x 5): masses 50:30:10 = 5:3:1."""
    axes = [(1, 0, 0)] * 2 + [(0, 1, 0)] * 3 + [(0, 0, 1)] * 2
    counts = [25, 25, 10, 10, 10, 5, 5]
    S = np.array([fiber_lobe(rs, a) for a in axes])
    return SparseVolume(OCT[:7], S, np.full((7, 3), 0.5), count=counts)


@pytest.mark.parametrize("distance", lod.DISTANCES)
def test01_three_families_5_3_1(rs, distance):
    vol = three_families(rs)
    lev = lod.build_lod(vol, levels=1, method="sggxh", max_lobes=3, distance=distance, progress=False).levels[1]
    assert lev.lobes.shape == (1, 3, 6)
    np.testing.assert_allclose(lev.weights[0], [5 / 9, 3 / 9, 1 / 9], rtol=1e-6)
    for k, axis in enumerate(np.eye(3)):
        assert angle_deg(principal_axis(lev.lobes[0, k]), axis) < 3.0
    for method in ("average", "fit"):
        one = lod.build_lod(vol, levels=1, method=method, max_lobes=3, progress=False).levels[1]
        assert one.lobes.shape == (1, 1, 6) and one.weights[0, 0] == 1.0
        # One lobe cannot hold three families: its NDF is far from every axis-aligned fiber.
        lam = sggx.eigen(one.lobes[0, 0])[0]
        assert lam[1] > 0.2


@pytest.mark.parametrize("distance", lod.DISTANCES)
@pytest.mark.parametrize("K", [2, 3, 4])
def test02_at_most_K_distinct_lobes_are_kept_exactly(rs, distance, K):
    """A 4^3 block whose voxels hold one of 2 distinct lobes: every level keeps both, bit for bit."""
    A, B = fiber_lobe(rs, (1, 0, 0)).astype(np.float32), fiber_lobe(rs, (0.3, 1, 0)).astype(np.float32)
    g = np.stack(np.meshgrid(*[np.arange(4)] * 3, indexing="ij"), -1).reshape(-1, 3)
    which = rs.integers(0, 2, len(g))
    which[:2] = [0, 1]
    count = rs.integers(1, 9, len(g))
    vol = SparseVolume(g, np.where(which[:, None] == 0, A, B), np.full((len(g), 3), 0.25), count=count)
    pyr = lod.build_lod(vol, levels=2, max_lobes=K, distance=distance, progress=False)
    for lev in pyr.levels[1:]:
        for i in range(len(lev)):
            used = lev.weights[i] > 0
            for S in lev.lobes[i, used]:
                assert np.array_equal(S, A) or np.array_equal(S, B)
    top = pyr.levels[2]
    mass_a = float(np.sum(count[which == 0]))
    assert (top.weights[0] > 0).sum() == 2
    wa = top.weights[0][0] if np.array_equal(top.lobes[0, 0], A) else top.weights[0][1]
    assert wa == pytest.approx(mass_a / count.sum(), rel=1e-6)


def test03_K1_sggxh_equals_fit(rs):
    """K=1 merges everything into one pooled refit: the same samples, weights and order as
    `fit`, hence the same bits (a stronger check than "within sampling noise")."""
    vol = random_volume(rs, side=8)
    for distance in ("histogram", "sliced"):
        a = lod.build_lod(vol, levels=2, method="sggxh", max_lobes=1, distance=distance, samples=64, progress=False)
        b = lod.build_lod(vol, levels=2, method="fit", samples=64, progress=False)
        for la, lb in zip(a.levels[1:], b.levels[1:]):
            np.testing.assert_array_equal(la.lobes, lb.lobes)
    # With another seed the fit differs only by sampling noise.
    c = lod.build_lod(vol, levels=1, method="fit", samples=1024, seed=5, progress=False).levels[1]
    d = lod.build_lod(vol, levels=1, method="sggxh", max_lobes=1, samples=1024, seed=6, progress=False).levels[1]
    assert 0 < np.abs(c.lobes - d.lobes).max() < 0.1


def test04_K1_closed_is_the_limit_of_fit(rs):
    # the closed distance merges by the refit in closed form (exact NDF moments, no samples):
    # with K = 1 it is what `fit` tends to as its samples grow (error ~ 1 / sqrt(N)), and it
    # is not the weighted average of the matrices (the merge before session 27)
    vol = random_volume(rs, side=8)
    a = lod.build_lod(vol, levels=2, method="sggxh", max_lobes=1, distance="closed", progress=False)
    err = {}
    for n in (64, 4096):
        f = lod.build_lod(vol, levels=2, method="fit", samples=n, progress=False)
        err[n] = [float(np.abs(la.lobes - lf.lobes).mean()) for la, lf in zip(a.levels[1:], f.levels[1:])]
    for e64, e4096 in zip(err[64], err[4096]):
        assert e4096 < 0.2 * e64 and e4096 < 0.006, err
    b = lod.build_lod(vol, levels=2, method="average", progress=False)
    assert all(np.abs(la.lobes - lb.lobes).mean() > 0.01 for la, lb in zip(a.levels[1:], b.levels[1:]))


def test05_tolerance_is_adaptive_K(rs):
    """Near-duplicate lobes merge under a tolerance even below K; well-separated ones never."""
    S = np.array([fiber_lobe(rs, (1, 0, 0)) for _ in range(4)] + [fiber_lobe(rs, (0, 0, 1)) for _ in range(4)])
    vol = SparseVolume(OCT, S, np.full((8, 3), 0.5))
    for distance, tol in (("histogram", 0.05), ("sliced", 0.05), ("closed", 0.1)):
        n_used = lambda t, K=8: int((lod.build_lod(vol, levels=1, max_lobes=K, distance=distance, tolerance=t,
                                                   progress=False).levels[1].weights > 0).sum())
        assert n_used(None) == 8
        assert n_used(tol) == 2
        assert n_used(tol, K=3) == 2
        assert n_used(10.0) == 1
        assert n_used(0.0) == 8


# ---- distances -------------------------------------------------------------------------

@pytest.mark.parametrize("distance", ["histogram", "sliced"])
def test06_sample_distance_properties(rs, distance):
    a = sggx.sample_ndf(fiber_lobe(rs, (1, 0.2, 0)), 400, seed=1)
    b = sggx.sample_ndf(fiber_lobe(rs, (0, 1, 0.5)), 300, seed=2)
    flip = np.where(rs.uniform(size=(400, 1)) < 0.5, -1.0, 1.0)
    d_ab = lod.lobe_distance(a, b, distance)
    assert d_ab > 0.05
    assert lod.lobe_distance(b, a, distance) == d_ab
    assert lod.lobe_distance(a, a, distance) == 0.0
    assert lod.lobe_distance(a, flip * a, distance) == 0.0
    assert lod.lobe_distance(flip * a, b, distance) == d_ab


def test07_sliced_tells_mirror_images_apart(rs):
    """|d_a| histograms are blind to a mirror across a coordinate plane; the 13 cube directions are not."""
    a = sggx.sample_ndf(fiber_lobe(rs, (1, 1, 0), spread=0.02), 500, seed=3)
    mirror = a * [1, -1, 1]
    assert lod.lobe_distance(a, mirror, "histogram") == 0.0
    assert lod.lobe_distance(a, mirror, "sliced") > 0.1


def test08_closed_distance_properties(rs):
    d = rs.normal(size=(300, 3)) * [1, 0.3, 0.1]
    A = sggx.fit(d)
    A_flip = sggx.fit(d * np.where(rs.uniform(size=(300, 1)) < 0.5, -1, 1))
    B = sggx.from_normal([0.0, 1.0, 0.2], 0.3)
    assert lod.lobe_distance(A, A_flip, "closed") == pytest.approx(0.0, abs=1e-6)
    assert lod.lobe_distance(A, 3 * A, "closed") == pytest.approx(0.0, abs=1e-6)
    assert lod.lobe_distance(A, B, "closed") == lod.lobe_distance(B, A, "closed") > 0.1
    # Sharp lobes: sqrt(2) sin(angle) between their axes.
    x, y = sggx.from_normal([1, 0, 0], 1e-4), sggx.from_normal([1, 1, 0], 1e-4)
    assert lod.lobe_distance(x, y, "closed") == pytest.approx(np.sqrt(2) * np.sin(np.pi / 4), rel=1e-4)


# ---- density rules ---------------------------------------------------------------------

def test09_sheet_face_on_stays_opaque_edge_on_stays_thin():
    """A one-voxel sheet z = 0 of 16 x 16 voxels; each leaf is covered 1 seen along z and 1/8 along x, y."""
    g = np.array([[x, y, 0] for y in range(16) for x in range(16)])
    S = np.tile(sggx.from_normal([0, 0, 1], 0.1), (len(g), 1))
    vol = SparseVolume(g, S, np.tile([1 / 8, 1 / 8, 1.0], (len(g), 1)), dims=(16, 16, 16))
    proj = lod.build_lod(vol, levels=4, method="average", progress=False)
    mean = lod.build_lod(vol, levels=4, method="average", density="mean", progress=False)
    edge = 1 / 8
    for k in range(1, 5):
        p, m = proj.levels[k], mean.levels[k]
        assert np.all(p.coverage[:, 2] == 1.0)            # face-on: opaque at every level
        assert np.allclose(m.coverage[:, 2], 0.5 ** k)    # the naive mean turns it see-through
        e = p.coverage[:, :2]
        assert np.allclose(e, e[0, 0]) and e[0, 0] < edge  # edge-on: thin, and thinner each level
        edge = e[0, 0]
        assert edge > 0.05


def test10_projection_rule_by_hand():
    # Two children stacked along x (octants 0, 1), coverage 0.5 on every axis.
    vol = SparseVolume(OCT[:2], np.tile(sggx.from_normal([0, 0, 1], 0.5), (2, 1)), np.full((2, 3), 0.5))
    lev = lod.build_lod(vol, levels=1, method="average", progress=False).levels[1]
    # along x: one column holds both, 1 - 0.5^2 = 0.75, over 4 columns; along y and z: two columns of 0.5.
    np.testing.assert_allclose(lev.coverage[0], [0.75 / 4, 0.25, 0.25])
    lev = lod.build_lod(vol, levels=1, method="average", density="mean", progress=False).levels[1]
    np.testing.assert_allclose(lev.coverage[0], [1 / 8, 1 / 8, 1 / 8])
    # A lone child counts the 7 missing ones as empty.
    one = SparseVolume([[3, 2, 5]], [sggx.from_normal([0, 1, 0], 0.5)], [[0.8, 0.4, 0.2]], occupancy=[0.4],
                       dims=(4, 4, 6))
    lev = lod.build_lod(one, levels=1, progress=False).levels[1]
    np.testing.assert_allclose(lev.coverage[0], [0.2, 0.1, 0.05])
    np.testing.assert_allclose(lev.occupancy[0], 0.05)
    np.testing.assert_array_equal(lev.coords[0], [1, 1, 2])


def test11_occupancy_material_and_mass(rs):
    cov = rs.uniform(0.1, 1, (8, 3))
    count = np.array([5, 9, 1, 3, 9, 2, 2, 2])
    mass = count * cov.mean(1)
    vol = SparseVolume(OCT, np.tile(sggx.from_normal([0, 0, 1], 0.3), (8, 1)), cov, count=count,
                       occupancy=rs.uniform(size=8), material=np.arange(8) + 10)
    lev = lod.build_lod(vol, levels=1, method="fit", progress=False).levels[1]
    assert lev.material[0] == 10 + int(np.argmax(mass))
    np.testing.assert_allclose(lev.occupancy[0], vol.occupancy.mean(), rtol=1e-6)
    # Massless children (count 0) still give a valid, normalised lobe.
    vol0 = SparseVolume(OCT[:3], [fiber_lobe(rs, (1, 0, 0)), fiber_lobe(rs, (0, 1, 0)), fiber_lobe(rs, (0, 0, 1))],
                        np.full((3, 3), 0.5), count=[0, 0, 0])
    lev0 = lod.build_lod(vol0, levels=1, progress=False).levels[1]
    np.testing.assert_allclose(lev0.weights[0], [1 / 3] * 3, rtol=1e-6)


def test11b_mass_rules(rs):
    # K >= the children's lobes: kept exactly, weighted by their masses, count x mean coverage
    # (default) or count alone; the pyramid records the rule
    cov = rs.uniform(0.1, 1, (3, 3))
    count = np.array([4, 1, 7])
    vol = SparseVolume(OCT[:3], [fiber_lobe(rs, (1, 0, 0)), fiber_lobe(rs, (0, 1, 0)), fiber_lobe(rs, (0, 0, 1))],
                       cov, count=count)
    for rule, mass in (("count_coverage", count * cov.mean(1)), ("count", count.astype(float))):
        pyr = lod.build_lod(vol, levels=1, max_lobes=3, progress=False, mass=rule)
        lev = pyr.levels[1]
        np.testing.assert_allclose(np.sort(lev.weights[0]), np.sort(mass / mass.sum()), rtol=1e-6)
        np.testing.assert_allclose(lod.leaf_mass(vol, rule), mass)
        assert pyr.params["mass"] == rule
    with pytest.raises(ValueError, match="mass must be one of"):
        lod.build_lod(vol, levels=1, progress=False, mass="area")


def test12_level_structure(rs):
    vol = random_volume(rs, side=12, fill=0.3)
    pyr = pyvox.build_lod(vol, levels=4, samples=32, progress=False)
    assert len(pyr.levels) == 5 and pyr.levels[0] is vol
    dims = vol.dims
    for k, lev in enumerate(pyr.levels[1:], start=1):
        dims = (dims + 1) // 2
        np.testing.assert_array_equal(lev.dims, dims)
        assert lev.voxel_size == vol.voxel_size * 2 ** k
        key = linear_index(lev.coords, lev.dims)
        assert np.all(np.diff(key) > 0)
        below = np.unique(pyr.levels[k - 1].coords // 2, axis=0)
        np.testing.assert_array_equal(np.sort(key), np.sort(linear_index(below, dims)))
        np.testing.assert_allclose(lev.weights.sum(1), 1, rtol=1e-6)
        unused = lev.weights == 0
        assert np.all(lev.lobes[unused] == [1, 1, 1, 0, 0, 0])
        lam = np.linalg.eigvalsh(sggx.to_matrix(lev.lobes[~unused]))
        np.testing.assert_allclose(lam[:, -1], 1, atol=1e-5)
        assert np.all(lam[:, 0] > 0)
        assert np.all(np.diff(lev.weights, axis=1) <= 0)  # heaviest first
    assert len(pyr.levels[4]) == 1


# ---- determinism -----------------------------------------------------------------------

@pytest.mark.parametrize("method,distance,tolerance", [
    ("sggxh", "histogram", None), ("sggxh", "sliced", None), ("sggxh", "closed", None),
    ("sggxh", "histogram", 0.05), ("fit", "histogram", None), ("average", "histogram", None)])
def test13_bit_identical_threads_runs_batches(rs, method, distance, tolerance, monkeypatch):
    vol = random_volume(rs, side=12)
    kw = dict(levels=3, method=method, distance=distance, tolerance=tolerance, samples=32, progress=False)
    ref = lod.build_lod(vol, threads=1, **kw)
    monkeypatch.setattr(lod, "CHUNK", 7)
    others = [lod.build_lod(vol, threads=2, **kw), lod.build_lod(vol, threads=3, **kw), lod.build_lod(vol, threads=1, **kw)]
    for o in others:
        for a, b in zip(ref.levels[1:], o.levels[1:]):
            for name in ("coords", "lobes", "weights", "coverage", "occupancy", "material"):
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    if method == "fit" or distance != "closed" and method == "sggxh":   # the sampled ones
        seeded = lod.build_lod(vol, threads=2, seed=1, **kw)
        assert not np.array_equal(seeded.levels[1].lobes, ref.levels[1].lobes)


# ---- files and CLI -----------------------------------------------------------------------

def test14_save_load_and_cli(rs, tmp_path, capsys):
    from pyvox.cli import main
    vol = random_volume(rs, side=8)
    pyr = lod.build_lod(vol, levels=2, samples=32, tolerance=0.05, progress=False)
    pyr.save(str(tmp_path / "p.npz"))
    back = load(str(tmp_path / "p.npz"))
    assert back.params == pyr.params
    for a, b in zip(pyr.levels, back.levels):
        np.testing.assert_array_equal(a.lobes, b.lobes)
        np.testing.assert_array_equal(a.weights, b.weights)
    # level 0's block mask (a voxelized volume's) survives the pyramid's file: it was dropped
    mask = np.array([[1, 0, 1]], np.uint8)
    vol.block_mask = mask
    lod.LodPyramid([vol] + pyr.levels[1:], pyr.params).save(str(tmp_path / "m.npz"))
    np.testing.assert_array_equal(load(str(tmp_path / "m.npz")).levels[0].block_mask, mask)
    vol.block_mask = None
    vol.save(str(tmp_path / "v.npz"))
    rc = main(["lod", str(tmp_path / "v.npz"), "-o", str(tmp_path / "c.npz"), "--levels", "2", "--samples", "32",
               "--tolerance", "0.05", "--quiet"])
    assert rc == 0
    cli = load(str(tmp_path / "c.npz"))
    for a, b in zip(pyr.levels[1:], cli.levels[1:]):
        np.testing.assert_array_equal(a.lobes, b.lobes)
    assert main(["lod", str(tmp_path / "v.npz"), "-o", str(tmp_path / "d.npz"), "--method", "median"]) == 2
    assert "method" in capsys.readouterr().err
    rc = main(["lod", str(tmp_path / "v.npz"), "-o", str(tmp_path / "e.npz"), "--levels", "2", "--samples", "32",
               "--mass", "count", "--quiet"])
    assert rc == 0
    e = load(str(tmp_path / "e.npz"))
    assert e.params["mass"] == "count"
    want = lod.build_lod(vol, levels=2, samples=32, progress=False, mass="count")
    for a, b in zip(want.levels[1:], e.levels[1:]):
        np.testing.assert_array_equal(a.weights, b.weights)
    assert main(["lod", str(tmp_path / "v.npz"), "-o", str(tmp_path / "d.npz"), "--mass", "area"]) == 2
    assert "mass must be one of" in capsys.readouterr().err


# ---- bad input ----------------------------------------------------------------------------

def test15_bad_input(rs):
    vol = random_volume(rs, side=8)   # dims 8: at most 3 levels
    build = lambda v=vol, **kw: lod.build_lod(v, **dict(dict(progress=False, samples=8), **kw))
    with pytest.raises(ValueError, match="levels"):
        build(levels=0)
    with pytest.raises(ValueError, match="beyond what the resolution allows.*3 levels"):
        build(levels=4)
    with pytest.raises(TypeError, match="levels"):
        build(levels=2.0)
    with pytest.raises(ValueError, match="max_lobes"):
        build(max_lobes=0)
    with pytest.raises(ValueError, match="max_lobes"):
        build(max_lobes=9)
    with pytest.raises(ValueError, match="method"):
        build(method="median")
    with pytest.raises(ValueError, match="distance"):
        build(distance="kl")
    with pytest.raises(ValueError, match="density"):
        build(density="max")
    with pytest.raises(ValueError, match="samples"):
        build(samples=0)
    with pytest.raises(ValueError, match="bins"):
        build(bins=0)
    with pytest.raises(ValueError, match="tolerance"):
        build(tolerance=-1)
    with pytest.raises(ValueError, match="threads"):
        build(threads=0)
    with pytest.raises(ValueError, match="seed"):
        build(seed=-1)
    with pytest.raises(TypeError, match="SparseVolume"):
        build(LodLevel(vol.coords, vol.lobes, vol.weights, vol.coverage))
    S = vol.sggx.copy()
    S[5] = 0
    with pytest.raises(ValueError, match="orientation data at voxel 5"):
        build(SparseVolume(vol.coords, S, vol.coverage))
    S[5] = [1, 1, 1, 2, 0, 0]   # not positive semi-definite
    with pytest.raises(ValueError, match="voxel 5"):
        build(SparseVolume(vol.coords, S, vol.coverage))
    with pytest.raises(ValueError, match="int64 linear index"):  # keys would wrap (false duplicates, wrong order)
        SparseVolume([[0, 0, 0], [0, 0, 2**21]], [[1, 1, 1, 0, 0, 0]] * 2, [[1, 1, 1]] * 2, dims=(2**22,) * 3)
    assert len(SparseVolume([[0, 0, 0], [0, 0, 2**20]], [[1, 1, 1, 0, 0, 0]] * 2, [[1, 1, 1]] * 2, dims=(2**21 - 1,) * 3)) == 2
    S[5] = [1, 1, 1, 0.9, 0.9, -0.9]   # every 2x2 minor >= 0, an eigenvalue -0.8: the determinant tells
    with pytest.raises(ValueError, match="voxel 5.*semi-definite"):
        SparseVolume(vol.coords, S, vol.coverage)
    S[5] = [1, 1, 1, 2, 0, 0]
    # refused where the volume is made (it used to be taken, and fail only here), and here
    # for a volume changed after it was made
    with pytest.raises(ValueError, match="orientation data at voxel 5"):
        SparseVolume(vol.coords, S, vol.coverage)
    changed = SparseVolume(vol.coords, vol.sggx.copy(), vol.coverage)
    with pytest.raises(ValueError, match="read-only"):  # a volume's arrays are fixed once made
        changed.lobes[7, 0] = 0.0
    changed.lobes.flags.writeable = True  # one forced open is still checked where it is used
    changed.lobes[7, 0] = 0.0
    with pytest.raises(ValueError, match="orientation data at voxel 7"):
        build(changed)
    with pytest.raises(ValueError, match="no voxels"):
        build(SparseVolume(np.zeros((0, 3), int), np.zeros((0, 6)), np.zeros((0, 3))))
    with pytest.raises(ValueError, match="beyond"):
        build(SparseVolume([[0, 0, 0]], [[1, 1, 1, 0, 0, 0]], [[1, 1, 1]]), levels=1)
    with pytest.raises(ValueError, match="distance"):
        lod.lobe_distance(np.ones((3, 3)), np.ones((3, 3)), "kl")
    with pytest.raises(ValueError, match="shape"):
        lod.lobe_distance(np.ones(6), np.ones((3, 3)), "closed")
    # not lobes, not directions (audit helper-21 F8): they used to return numbers
    with pytest.raises(ValueError, match="lobe b"):
        lod.lobe_distance([1, 1, 1, 0, 0, 0], [1, 1, 1, 2, 0, 0], "closed")
    with pytest.raises(ValueError, match="zero direction"):
        lod.lobe_distance(np.ones((3, 3)), [[1, 0, 0], [0, 0, 0]], "histogram")
    with pytest.raises(ValueError, match="lobe 1"):
        lod.sample_ndf([[1, 1, 1, 0, 0, 0], [-1, -1, -1, 0, 0, 0]], 10, (0, 0))
    # a coarse level's lobes that carry weight must be SGGX matrices (audit helper-21 F5: zero
    # lobes were taken, and the tracer dropped their NaN samples, darkening the image 10x)
    pyr = build(random_volume(rs, side=8), levels=1, method="sggxh", max_lobes=2)
    L = pyr.levels[1]
    bad = L.lobes.copy()
    bad[3, 0] = 0.0
    with pytest.raises(ValueError, match="voxel 3, lobe 0"):
        LodLevel(L.coords, bad, L.weights, L.coverage, L.occupancy, L.material, L.voxel_size, L.origin, L.dims)
    w = L.weights.copy()
    w[3] = [1.0, 0.0]
    bad[3, 1] = 0.0  # an unused lobe (weight 0) is not read
    bad[3, 0] = L.lobes[3, 0]
    LodLevel(L.coords, bad, w, L.coverage, L.occupancy, L.material, L.voxel_size, L.origin, L.dims)


# ---- volumes from arrays -------------------------------------------------------------------

def test16_sparse_volume_from_arrays(rs):
    """Bring your own arrays: defaults, re-sorting by linear index, and a clear error naming
    the field (and voxel) for each kind of bad input."""
    coords = np.array([[2, 0, 1], [0, 0, 0], [1, 3, 0]])
    S = sggx.from_normal(rs.normal(size=(3, 3)), 0.3)
    cov = rs.uniform(size=(3, 3))
    v = pyvox.SparseVolume(coords, S, cov, voxel_size=0.5, origin=(1, 2, 3))
    np.testing.assert_array_equal(v.coords, [[0, 0, 0], [1, 3, 0], [2, 0, 1]])  # sorted by x + 3 (y + 4 z)
    np.testing.assert_allclose(v.sggx, S[[1, 2, 0]].astype(np.float32))
    np.testing.assert_array_equal(v.count, [1, 1, 1])
    np.testing.assert_allclose(v.occupancy, cov[[1, 2, 0]].min(axis=1).astype(np.float32))
    np.testing.assert_array_equal(v.dims, [3, 4, 2])
    np.testing.assert_allclose(v.bbox, [[1, 2, 3], [2.5, 4, 4]])
    assert v.count.dtype == np.uint32 and v.material.dtype == np.uint32
    ok = dict(coords=coords, sggx=S, coverage=cov)
    bad = [
        (dict(coords=coords[:, :2]), "coords must be"),
        (dict(coords=coords + 0.5), "coords must be integers"),
        (dict(coords=coords - [0, 1, 0]), r"coords must lie in \[0, .*: -1 at voxel 0"),
        (dict(coords=np.array([[0, 0, 0], [0, 0, 0], [1, 1, 1]])), "duplicate"),
        (dict(coords=np.array([[2**31, 0, 0], [0, 0, 0], [1, 1, 1]])), "coords must lie in"),
        (dict(sggx=S[:2]), "sggx must be"),
        (dict(sggx=np.where(np.arange(6) == 2, np.nan, S)), "sggx holds NaN or Inf at voxel 0"),
        (dict(coverage=cov * 2), r"coverage must lie in \[0, 1\]"),
        (dict(count=[1, -1, 2]), r"count must lie in \[0, .*at voxel 1"),
        (dict(count=[1, 2.5, 2]), "count must hold whole numbers"),
        (dict(count=[1, 2]), "count must be"),
        (dict(occupancy=[0.5, np.nan, 0.1]), "occupancy holds NaN"),
        (dict(occupancy=[0.5, 1.5, 0.1]), r"occupancy must lie in \[0, 1\]"),
        (dict(material=[0, 1, -3]), r"material must lie in .*at voxel 2"),
        (dict(voxel_size=0.0), "voxel_size"),
        (dict(origin=(0, np.inf, 0)), "origin"),
        (dict(dims=(3, 3, 2)), r"coords must lie in \[0, dims\)"),
        (dict(dims=(3, 0, 2)), "dims must lie in"),
        (dict(orientation="bitangents"), "orientation"),
    ]
    for kw, msg in bad:
        with pytest.raises(ValueError, match=msg):
            pyvox.SparseVolume(**dict(ok, **kw))


# ---- exact NDF moments (the closed distance's refit) ------------------------------------

def test33_ndf_moment_matches_samples_and_identities(rs):
    from scipy import special
    lobes = [sggx.from_normal([0.3, 0.5, 0.8], 0.1), sggx.from_tangent([1, 0, 0], 0.2),
             sggx.from_matrix(np.diag([1.0, 0.3, 0.01])), sggx.from_normal([0, 0, 1], 0.003)]
    n = 200000
    for S in lobes:
        d = sggx.sample_ndf(S, n, seed=2)
        dd = np.einsum("ni,nj->nij", d, d)
        mc, se = dd.mean(0), dd.std(0) / np.sqrt(n)
        M = sggx.ndf_moment(S)
        assert np.all(np.abs(M - mc) < 4.5 * se + 1e-6), (S, M, mc)
        assert abs(np.trace(M) - 1) < 1e-12
    np.testing.assert_allclose(sggx.ndf_moment([1, 1, 1, 0, 0, 0]), np.eye(3) / 3, atol=1e-14)
    np.testing.assert_allclose(sggx.ndf_moment([1, 0, 0, 0, 0, 0]), np.diag([1.0, 0, 0]), atol=1e-14)
    S = np.array(lobes)
    np.testing.assert_allclose(sggx.ndf_moment(0.02 * S), sggx.ndf_moment(S), atol=1e-13)
    # the identity it rests on: dR_G/dz = (R_F - z R_D / 3) / 4
    x, y, z = rs.random((3, 50)) + 1e-3
    h = 1e-6
    num = (special.elliprg(x, y, z + h) - special.elliprg(x, y, z - h)) / (2 * h)
    np.testing.assert_allclose(num, (special.elliprf(x, y, z) - z * special.elliprd(x, y, z) / 3) / 4, rtol=1e-7)


def test34_refit_exact_is_the_limit_of_fit():
    lobes = np.array([sggx.from_normal([0, 0, 1], 0.2), sggx.from_normal([1, 0, 1], 0.3),
                      sggx.from_tangent([0, 1, 0], 0.1)])
    w = np.array([0.5, 0.3, 0.2])
    exact = sggx.refit_exact(lobes, w)
    errs = []
    for n in (100, 10000, 160000):
        d = np.concatenate([sggx.sample_ndf(S, n, seed=i + 1) for i, S in enumerate(lobes)])
        errs.append(np.abs(sggx.fit(d, np.repeat(w / n, n)) - exact).max())
    assert errs[2] < 2e-3 and errs[2] < errs[1] < errs[0], errs
    np.testing.assert_allclose(sggx.refit_exact(lobes[:1]), lobes[0], atol=1e-12)  # one lobe: itself
    np.testing.assert_allclose(sggx.refit_exact(lobes, 3 * w), exact, atol=1e-14)   # scale of the weights
    with pytest.raises(ValueError, match="weights"):
        sggx.refit_exact(lobes, [1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match="lobes"):
        sggx.refit_exact(np.zeros((0, 6)))
    # a batch of mixtures (leading axes) is the loop over them, bit for bit; no mass: isotropic
    rng = np.random.default_rng(5)
    A = rng.normal(size=(4, 5, 3, 3, 3))
    M = np.einsum("...ij,...kj->...ik", A, A)
    batch = sggx.from_matrix(M)
    wb = rng.random((4, 5, 3))
    wb[1, 2] = 0.0
    out = sggx.refit_exact(batch, wb)
    assert out.shape == (4, 5, 6)
    for i in range(4):
        for j in range(5):
            assert np.array_equal(out[i, j], sggx.refit_exact(batch[i, j], wb[i, j])), (i, j)
    assert np.array_equal(out[1, 2], [1.0, 1.0, 1.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="weights"):
        sggx.refit_exact(batch, wb[:, :, :2])


def test35_levels_are_fixed_once_made(tmp_path):
    # render caches the tables it derives from a level (render._TABLES): a volume moved or
    # edited after its first render used to render as it was. Its arrays are read-only now,
    # copies of the caller's writeable ones (a later write to those used to reach the volume
    # past its checks: coverage 5 taken), and its fields are refused by assignment.
    c = np.array([[x, y, z] for x in range(4) for y in range(4) for z in range(4)])
    S = np.tile(np.float32([1, 1, 1, 0, 0, 0]), (64, 1))
    cov = np.full((64, 3), 0.5, np.float32)
    vol = SparseVolume(c, S, cov)
    cov[:] = 5.0
    S[:] = 0.0
    assert np.all(vol.coverage == 0.5) and np.all(vol.sggx[:, 0] == 1)
    for name, value in (("origin", np.ones(3)), ("voxel_size", 0.25), ("coverage", cov), ("count", vol.count),
                        ("orientation", "tangents"), ("dims", vol.dims)):
        with pytest.raises(AttributeError, match="%s is fixed" % name):
            setattr(vol, name, value)
    for a in (vol.coords, vol.lobes, vol.weights, vol.coverage, vol.occupancy, vol.material, vol.count,
              vol.origin, vol.dims, vol.sggx):
        with pytest.raises(ValueError, match="read-only"):
            a[...] = 0
    vol.stats["note"] = 1           # how it was made, and the block list, stay the caller's
    vol.block_mask = None
    pyr = pyvox.build_lod(vol, levels=1, progress=False)
    lev = pyr.levels[1]
    with pytest.raises(AttributeError, match="LodLevel.origin is fixed"):
        lev.origin = np.zeros(3)
    with pytest.raises(ValueError, match="read-only"):
        lev.weights[0] = 1.0
    # a level made from arrays the caller keeps writing
    lobes, w = lev.lobes.copy(), lev.weights.copy()
    mine = LodLevel(lev.coords, lobes, w, lev.coverage)
    lobes[:] = 0.0
    assert np.array_equal(mine.lobes, lev.lobes)
    # a loaded volume's arrays are read-only too, a voxelized one's as well
    vol.save(tmp_path / "v.npz")
    back = load(tmp_path / "v.npz")
    assert not back.coverage.flags.writeable and np.array_equal(back.coverage, vol.coverage)
    vox = pyvox.voxelize(pyvox.Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]]), resolution=8, progress=False)
    assert not vox.sggx.flags.writeable and not vox.coords.flags.writeable


def test36_copies_stay_fixed_and_views_of_writeable_memory_are_copied():
    # (helper-31's review) pickle's default protocol and deepcopy gave writeable arrays back,
    # and a read-only view (or broadcast) of a caller's writeable array was kept uncopied
    import copy
    import pickle
    c = np.array([[0, 0, 0], [1, 0, 0]])
    vol = SparseVolume(c, [[1, 1, 1, 0, 0, 0]] * 2, np.full((2, 3), 0.5))
    for back in (pickle.loads(pickle.dumps(vol)), pickle.loads(pickle.dumps(vol, protocol=5)), copy.deepcopy(vol)):
        assert np.array_equal(back.coverage, vol.coverage)
        with pytest.raises(ValueError, match="read-only"):
            back.coverage[0] = 2.0
        with pytest.raises(AttributeError, match="is fixed"):
            back.origin = np.ones(3)
    cov = np.full((2, 3), 0.5, np.float32)
    ro = cov.view()
    ro.flags.writeable = False
    row = np.ones(6, np.float32)
    v = SparseVolume(c, np.broadcast_to(row, (2, 6)), ro)
    cov[:] = 5.0
    row[:] = 0.0
    assert np.all(v.coverage == 0.5) and np.all(v.sggx[:, 0] == 1)
