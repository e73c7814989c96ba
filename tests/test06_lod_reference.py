"""LoD builder: the C builder against the numpy reference, same random counters."""
import numpy as np
import pytest

from pyvox import lod, sggx
from pyvox.reference import lod as rlod
from pyvox.volume import SparseVolume


def families_volume(rs, n_side=4, jitter=0.1):
    """A dense n_side^3 block whose voxels hold fibers of one of 3 well-separated families."""
    g = np.stack(np.meshgrid(*[np.arange(n_side)] * 3, indexing="ij"), -1).reshape(-1, 3)
    n = len(g)
    axes = np.array([[1, 0, 0], [0.6, 0.8, 0], [0, 0, 1.0]])[rs.integers(0, 3, n)]
    S = np.array([sggx.fit(axes[i] + rs.normal(scale=jitter, size=(40, 3))) for i in range(n)])
    return SparseVolume(g, S, rs.uniform(0.1, 1, (n, 3)), count=rs.integers(1, 30, n),
                        material=rs.integers(0, 5, n))


def sparse_volume(rs, n=80, side=7):
    coords = np.unique(rs.integers(0, side, (n, 3)), axis=0)
    m = len(coords)
    S = sggx.from_normal(rs.normal(size=(m, 3)), rs.uniform(0.15, 0.6, m))
    S /= np.linalg.eigvalsh(sggx.to_matrix(S))[:, -1:]
    return SparseVolume(coords, S, rs.uniform(0, 1, (m, 3)), count=rs.integers(0, 9, m),
                        material=rs.integers(0, 3, m))


def assert_same(a, b, lobe_atol):
    assert len(a.levels) == len(b.levels)
    for la, lb in zip(a.levels[1:], b.levels[1:]):
        np.testing.assert_array_equal(la.coords, lb.coords)
        np.testing.assert_array_equal(la.dims, lb.dims)
        np.testing.assert_array_equal(la.material, lb.material)
        np.testing.assert_array_equal(la.weights > 0, lb.weights > 0)
        np.testing.assert_allclose(la.coverage, lb.coverage, rtol=0, atol=1e-6)
        np.testing.assert_allclose(la.occupancy, lb.occupancy, rtol=0, atol=1e-6)
        np.testing.assert_allclose(la.weights, lb.weights, rtol=0, atol=1e-6)
        np.testing.assert_allclose(la.lobes, lb.lobes, rtol=0, atol=lobe_atol)
        assert la.voxel_size == lb.voxel_size


def lobe_atol(kw):
    """float32 C against float64 numpy on unit-scale matrices. Matrix sums (average) agree
    to a few ulps; a refit, to samples or in closed form (the closed distance), goes through
    the eigenvectors of a moment matrix, whose float32 error is ~ulp / eigen-gap, and mixed
    families give gaps near 0.1 (the closed form's worst over 1080 random builds: 1.4e-6,
    review helper-28)."""
    return 1e-6 if kw["method"] == "average" else 1e-5


CASES = [
    dict(method="average"), dict(method="average", density="mean"),
    dict(method="fit"), dict(method="fit", density="mean", samples=32, bins=4),
    dict(method="sggxh", distance="histogram"), dict(method="sggxh", distance="histogram", max_lobes=2),
    dict(method="sggxh", distance="histogram", tolerance=0.05), dict(method="sggxh", distance="histogram", bins=16),
    dict(method="sggxh", distance="sliced"), dict(method="sggxh", distance="sliced", max_lobes=1),
    dict(method="sggxh", distance="sliced", tolerance=0.04, max_lobes=4),
    dict(method="sggxh", distance="closed"), dict(method="sggxh", distance="closed", max_lobes=2),
    dict(method="sggxh", distance="closed", tolerance=0.2, density="mean"),
    dict(method="sggxh", distance="histogram", mass="count"), dict(method="fit", mass="count"),
]


@pytest.mark.parametrize("case", CASES, ids=lambda c: "-".join("%s=%s" % kv for kv in c.items()))
def test01_c_matches_reference_on_families(rs, case):
    vol = families_volume(rs)
    kw = dict(levels=2, samples=64, bins=8, seed=7, progress=False)
    kw.update(case)
    c = lod.build_lod(vol, **kw)
    r = rlod.build_lod(vol, **kw)
    assert_same(c, r, lobe_atol=lobe_atol(kw))
    assert c.params == r.params


@pytest.mark.parametrize("method,distance", [("average", "histogram"), ("fit", "histogram"),
                                             ("sggxh", "histogram"), ("sggxh", "sliced"), ("sggxh", "closed")])
def test02_c_matches_reference_on_sparse_random(rs, method, distance):
    vol = sparse_volume(rs)
    kw = dict(levels=3, method=method, distance=distance, samples=48, bins=8, seed=3, progress=False)
    assert_same(lod.build_lod(vol, **kw), rlod.build_lod(vol, **kw), lobe_atol=lobe_atol(kw))


@pytest.mark.parametrize("distance", ["histogram", "sliced"])
@pytest.mark.parametrize("bins", [1, 8, 32])
def test03_sample_distance_matches_reference(rs, distance, bins):
    a = rs.normal(size=(500, 3))
    b = rs.normal(size=(300, 3)) * [1, 0.3, 0.3]
    dc = lod.lobe_distance(a, b, distance, bins)
    dr = rlod.lobe_distance(a, b, distance, bins)
    assert dc == pytest.approx(dr, rel=1e-5, abs=1e-7)
    if bins > 1:
        assert dc > 0.01


def test04b_closed_refit_of_degenerate_lobes_matches_reference():
    # rank-1 and rank-2 lobes, eigenvalues of 1e-4 and 1e-5, the isotropic lobe and one at
    # 1e-30 scale: the exact refit's rank-1 branch and tiny-eigenvalue paths, which the
    # families never reach (a C-only change there passed every test: review helper-28)
    octs = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)])
    S = np.array([[1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0], [1, 1, 0, 0, 0, 0],
                  [1, 0, 1e-4, 0, 0, 0], [1, 1, 1e-5, 0, 0, 0], sggx.from_normal([1, 1, 0], 0.3),
                  [1, 1, 1, 0, 0, 0]], np.float32)
    for scale in (1.0, 1e-30):
        vol = SparseVolume(octs, scale * S, np.full((8, 3), 0.5), count=[5, 3, 2, 4, 1, 6, 2, 3])
        for K in (1, 2, 3):
            kw = dict(levels=1, method="sggxh", distance="closed", max_lobes=K, progress=False)
            c, r = lod.build_lod(vol, **kw).levels[1], rlod.build_lod(vol, **kw).levels[1]
            np.testing.assert_allclose(c.lobes, r.lobes, rtol=0, atol=1e-5)
            np.testing.assert_array_equal(c.weights > 0, r.weights > 0)


def test04_closed_distance_matches_reference(rs):
    for _ in range(20):
        A, B = (sggx.from_normal(rs.normal(size=3), rs.uniform(0.01, 1)) for _ in range(2))
        assert lod.lobe_distance(A, B, "closed") == pytest.approx(rlod.closed_distance(A, B), rel=1e-5, abs=1e-7)

