"""The tracer's lobe mixture: each lobe's weight is divided by its total flake area
(``pyvox.sggx.flake_area``, Carlson's R_G), so a voxel's lobes are drawn per unit of mass
and the image does not depend on how each lobe is scaled; the fiber phase draws by the
fibers' exact cross-section (``pyvox.sggx.fiber_cross_section``, ``pv_fiber_cross``)."""
import math
import os

import numpy as np
import pytest
from scipy import special

import pyvox
from pyvox import sggx
from pyvox.reference import render as ref
from pyvox.reference import scenes
from pyvox.render import mixture_weights

from tests.conftest import benchmark_module


def _random_psd(rs, n, spread=6.0):
    """(n, 6) SGGX rows with eigenvalues spread over ``10**-spread .. 1`` and random axes."""
    q, _ = np.linalg.qr(rs.normal(size=(n, 3, 3)))
    lam = 10.0 ** (-spread * rs.random((n, 3)))
    lam[:, 0] = 1.0
    M = np.einsum("nik,nk,njk->nij", q, lam, q)
    return sggx.from_matrix(M), np.sort(lam, axis=1)[:, ::-1]


def _sphere(n):
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    r = np.sqrt(1 - z * z)
    ph = np.pi * (1 + 5 ** 0.5) * i
    return np.stack([r * np.cos(ph), r * np.sin(ph), z], -1)


def test01_carlson_rg_matches_scipy_at_zeros_and_spreads(rs):
    x, y, z = rs.random((3, 20000)) ** 6
    x[:300] = 0.0
    y[:100] = 0.0       # two zeros in the first 100
    z[5000:5100] = x[5000:5100]  # ties
    got = sggx.carlson_rg(x, y, z)
    want = special.elliprg(x, y, z)
    np.testing.assert_allclose(got, want, rtol=1e-13)
    np.testing.assert_allclose(sggx.carlson_rg(y, z, x), got, rtol=1e-15)  # symmetric


def test03_flake_area_is_the_integral_of_d_and_of_sigma_over_pi(rs):
    # known lobes at largest eigenvalue 1: flat 2, a fiber's flakes pi, isotropic 4
    np.testing.assert_allclose(sggx.flake_area(lam=[[1, 0, 0], [1, 1, 0], [1, 1, 1]]), [2, math.pi, 4], rtol=1e-14)
    # (1 / pi) integral sigma(w) dw, by a fine Fibonacci sphere, for random lobes
    S, _ = _random_psd(rs, 20, spread=2.0)
    w = _sphere(400000)
    quad = np.array([4 * sggx.projected_area(np.broadcast_to(s, (len(w), 6)), w).mean() for s in S])
    np.testing.assert_allclose(sggx.flake_area(S), quad, rtol=2e-5)
    # integral D(m) dm over the sphere, where D is smooth enough for the rule
    Sm = S[np.argsort(-sggx.eigen(S)[0][:, 2])[:4]]
    dint = np.array([4 * np.pi * sggx.ndf(np.broadcast_to(s, (len(w), 6)), w).mean() for s in Sm])
    np.testing.assert_allclose(sggx.flake_area(Sm), dint, rtol=1e-3)
    # scale: A(c S) = sqrt(c) A(S)
    np.testing.assert_allclose(sggx.flake_area(0.04 * S), 0.2 * sggx.flake_area(S), rtol=1e-13)


def test03b_mixture_weights_in_c_match_the_numpy_flake_areas(rs):
    S, lam = _random_psd(rs, 3000, spread=6.0)
    S[:5] = [1, 1, 1, 0, 0, 0]                  # ties
    S[5:10] = sggx.from_normal([0, 0, 1], 1e-3)  # a flat lobe at the float32 floor
    lobes = S.reshape(1000, 3, 6).astype(np.float32)
    w = rs.random((1000, 3)).astype(np.float32)
    w[::7, 1] = 0.0
    got = mixture_weights(lobes, w)
    lam = np.linalg.eigvalsh(sggx.to_matrix(lobes.astype(np.float64)))
    want = w / sggx.flake_area(lam=lam)
    np.testing.assert_allclose(got, want, rtol=2e-6)
    assert np.all(got[::7, 1] == 0)


def _fiber_cross_c(S, w):
    from pyvox.native import ext
    return ext().tracer_sample("fiber_cross", np.ascontiguousarray(S, np.float32).reshape(-1, 6),
                               np.ascontiguousarray(w, np.float32).reshape(-1, 3), None)


def test03c_fiber_cross_section_is_e_sin_over_the_lobes_tangents(rs):
    # the closed form R_G(mu_1, mu_2, 0) / R_G(lambda) against the mean |sin(w, t)| of
    # tangents drawn from D by the exact sampler, for sharp, planar, anisotropic, isotropic lobes
    # as tangent lobes (D peaks at the tangents): from_normal(t, a) is a sharp bundle along
    # t, from_tangent(t, a) (I - (1 - a^2) t t^T) spreads the tangents over the plane across t
    lobes = np.array([sggx.from_normal([1, 0, 0], 0.1), sggx.from_normal([0.6, 0.8, 0], 0.02),
                      sggx.from_tangent([0, 0, 1], 0.003), sggx.from_tangent([0.3, -0.4, 0.87], 0.3),
                      sggx.from_matrix(np.diag([1.0, 0.3, 0.05])), [1, 1, 1, 0, 0, 0]])
    w = _sphere(7)
    n = 40000
    for S in lobes:
        t = sggx.sample_ndf(S, n, seed=3)
        for wi in w:
            sin = np.sqrt(np.maximum(1 - (t @ wi) ** 2, 0))
            mc, se = sin.mean(), sin.std() / math.sqrt(n)
            got = float(sggx.fiber_cross_section(S, wi))
            assert abs(got - mc) < 4.5 * se + 1e-4, (S, wi, got, mc, se)
    # exact values: one tangent gives |sin|, the isotropic lobe pi / 4 from everywhere
    np.testing.assert_allclose(sggx.fiber_cross_section([1, 0, 0, 0, 0, 0], w), np.sqrt(1 - w[:, 0] ** 2), rtol=1e-12)
    np.testing.assert_allclose(sggx.fiber_cross_section([1, 1, 1, 0, 0, 0], w), math.pi / 4, rtol=1e-12)
    # scale-free, and 0 for a zero lobe
    S, _ = _random_psd(rs, 50, spread=3.0)
    ws = _sphere(50)
    np.testing.assert_allclose(sggx.fiber_cross_section(0.01 * S, ws), sggx.fiber_cross_section(S, ws), rtol=1e-12)
    assert sggx.fiber_cross_section(np.zeros(6), [0, 0, 1]) == 0.0


def test03d_fiber_cross_in_c_matches_numpy(rs):
    # pv_fiber_cross = flake area x E|sin| on the float32 lobes the tracer reads, over
    # spreads to 1e-8, the rank-1 and rank-2 edges, and directions along an eigenvector; its
    # R_G(mu_1, mu_2, 0) is Ramanujan-Cantrell's ellipse perimeter, 1.45e-5 off at worst
    # (at sqrt(mu_2 / mu_1) = 0.054) and exact at the ends
    S, _ = _random_psd(rs, 6000, spread=8.0)
    S[:100] = sggx.from_normal(_sphere(100), 1e-3)   # sharp bundles
    S[100:200] = sggx.from_tangent(_sphere(100), 1e-3)  # tangents over a plane
    S[200:300] = [1, 0, 0, 0, 0, 0]
    S[300:400] = [1, 1, 0, 0, 0, 0]
    S[400:500] = [1, 1, 1, 0, 0, 0]
    w = _sphere(6000)[rs.permutation(6000)]
    w[200:300] = [1, 0, 0]  # along the single tangent: no cross-section
    w[300:350] = [0, 0, 1]
    S32 = S.astype(np.float32)
    got = _fiber_cross_c(S32, w)
    want = sggx.flake_area(S32.astype(np.float64)) * sggx.fiber_cross_section(S32.astype(np.float64), w.astype(np.float32))
    np.testing.assert_allclose(got, want, rtol=1.6e-5, atol=1e-7)
    assert np.all(got[200:300] < 1e-6) and np.allclose(got[300:350], math.pi, rtol=1e-7)
    np.testing.assert_allclose(got[400:500], math.pi, rtol=1e-7)  # isotropic: 4 R_G(1, 1, 0)


def test04_mixture_weights_draw_per_unit_of_mass():
    # equal masses of a flat lobe (normal z) and of isotropic flakes, seen from z: the flat
    # lobe shows sigma / A = 1 / 2 of its area, the isotropic 1 / 4, so it is drawn 2 / 3 of
    # the time (the weights alone would draw each half the time)
    flat = sggx.from_normal([0, 0, 1], 1e-3)
    lobes = np.array([[flat, [1, 1, 1, 0, 0, 0]]], np.float32)
    w = mixture_weights(lobes, np.array([[0.5, 0.5]], np.float32))
    a = w[0] * sggx.projected_area(lobes[0], [[0, 0, 1], [0, 0, 1]])
    assert abs(a[0] / a.sum() - 2 / 3) < 1e-3
    # fibers: a bundle of tangents along x against isotropic tangents, seen across (from
    # z): the cross-section per unit length is |sin| = 1 against E|sin| = pi / 4
    tan = sggx.from_normal([1, 0, 0], 1e-3)
    lobes = np.array([[tan, [1, 1, 1, 0, 0, 0]]], np.float32)
    w = mixture_weights(lobes, np.array([[0.5, 0.5]], np.float32))
    a = w[0] * _fiber_cross_c(lobes[0], [[0, 0, 1], [0, 0, 1]])
    assert abs(a[0] / a.sum() - 1 / (1 + math.pi / 4)) < 2e-3
    # one lobe a voxel: nothing to choose, the weights pass as they are
    one = np.ones((3, 1), np.float32)
    assert mixture_weights(np.ones((3, 1, 6), np.float32), one) is one


@pytest.mark.parametrize("fiber", [False, True])
def test05_mixture_weights_do_not_depend_on_a_lobes_scale(rs, fiber):
    S, _ = _random_psd(rs, 600, spread=3.0)
    lobes = S.reshape(200, 3, 6)
    wts = rs.random((200, 3)).astype(np.float32)
    wts[:20, 2] = 0.0
    scale = np.exp(rs.uniform(-3, 0, (200, 3, 1)))
    wi = _sphere(200)[:, None, :].repeat(3, 1)

    def draw(lb):
        w = mixture_weights(lb, wts).astype(np.float64)
        area = _fiber_cross_c(lb, wi).reshape(w.shape) if fiber else sggx.projected_area(lb, wi)
        a = w * area
        return a / a.sum(1, keepdims=True)

    np.testing.assert_allclose(draw(lobes * scale), draw(lobes), rtol=2e-6, atol=1e-7)
    assert np.all(draw(lobes)[:20, 2] == 0)
    # down to lobes at 1e-30, which the Jacobi solver's absolute threshold left unrotated
    # (review helper-28): the areas scale as sqrt(c), so the weights as 1 / sqrt(c)
    tiny = mixture_weights((lobes * 1e-30).astype(np.float32), wts).astype(np.float64)
    np.testing.assert_allclose(tiny * 1e-15, mixture_weights(lobes, wts), rtol=2e-5)


def _two_lobe_level(n=8, iso_scale=1.0, orientation="normals", roughness=0.05):
    """A block of n^3 voxels, each half a sharp lobe (normal z; tangent x for tangent lobes)
    and half an isotropic lobe of the same mass; ``iso_scale`` scales the isotropic one."""
    base = scenes.blob(n, coverage=0.6, roughness=0.05, orientation=orientation)
    m = len(base)
    flat = sggx.from_normal([1, 0, 0] if orientation == "tangents" else [0, 0, 1], roughness)
    lobes = np.empty((m, 2, 6), np.float32)
    lobes[:, 0] = flat
    lobes[:, 1] = iso_scale * np.array([1, 1, 1, 0, 0, 0])
    w = np.full((m, 2), 0.5, np.float32)
    return pyvox.LodLevel(base.coords, lobes, w, base.coverage, base.occupancy, base.material,
                          voxel_size=base.voxel_size, origin=base.origin, dims=base.dims), base


def test06_render_does_not_depend_on_a_lobes_scale():
    # the phase functions are scale-invariant (D / sigma); with the weights divided by the
    # flake areas the mixture is too: scaling the isotropic lobe by 0.05 leaves the image
    # (before, that lobe's draws fell by sqrt(0.05), and the image darkened by 23%)
    a, base = _two_lobe_level()
    b, _ = _two_lobe_level(iso_scale=0.05)
    pa = pyvox.LodPyramid([base, a])
    pb = pyvox.LodPyramid([base, b])
    cam = pyvox.Camera((0.5, 1.2, 2.0), (0.5, 0.5, 0.5), fov=35, width=24, height=24)
    kw = dict(spp=64, lod=1, phase="specular", albedo=0.8, env=0.2, progress=False,
              sun=dict(direction=(0.0, 1.0, 0.3), angular_radius=5.0, color=3.0))
    ia, ib = pyvox.render(pa, cam, **kw), pyvox.render(pb, cam, **kw)
    mask = ia[..., 3] > 0.5
    assert mask.sum() > 100
    ma, mb = ia[..., :3][mask].mean(), ib[..., :3][mask].mean()
    assert abs(ma - mb) < 2e-3 * ma, (ma, mb)
    # and the mixture is drawn at all: the flat lobe alone gives another image
    flat_only = pyvox.LodLevel(a.coords, a.lobes[:, :1], np.ones((len(a), 1), np.float32), a.coverage,
                               a.occupancy, a.material, voxel_size=a.voxel_size, origin=a.origin, dims=a.dims)
    mf = pyvox.render(pyvox.LodPyramid([base, flat_only]), cam, **kw)[..., :3][mask].mean()
    assert abs(mf - ma) > 0.05 * ma, (mf, ma)


@pytest.mark.parametrize("phase", ["specular", "fiber"])
def test07_c_tracer_matches_the_reference_on_a_two_lobe_mixture(phase):
    # a sharp lobe beside an isotropic one of the same mass (flake areas 2.2 and 4): the
    # reference divides by flake areas it integrates itself (a quadrature of sigma), or for
    # fibers draws by the closed-form E|sin| (the C tracer: Ramanujan-Cantrell); with the weights alone the
    # C image was 10% (specular) and 6% (fiber) off. Roughness 0.2: the reference finds the
    # sun by phase sampling alone
    level, base = _two_lobe_level(orientation="tangents" if phase == "fiber" else "normals", roughness=0.2)
    pyr = pyvox.LodPyramid([base, level])
    cam = pyvox.Camera((0.5, 1.2, 2.0), (0.5, 0.5, 0.5), fov=20, width=8, height=8)  # inside the block
    kw = dict(phase=phase, albedo=0.85, env=0.2, density_scale=1.0, lod=1, max_depth=12,
              sun=dict(direction=(0.0, 1.0, 0.3), angular_radius=15, color=3.0))
    m, var = ref.path_trace(pyr, cam, 3000, seed=5, **kw)
    reps = np.stack([pyvox.render(pyr, cam, spp=64, seed=1000 + k, progress=False, **kw) for k in range(24)])
    c, se = reps.mean(axis=0), reps.std(axis=0, ddof=1) / math.sqrt(len(reps))
    z = (c - m) / np.sqrt(var + se ** 2 + 1e-12)
    # the image means: their standard error is ~0.5% here, the old weighting's bias 6-10%
    diff = c[..., :3].mean(-1) - m[..., :3].mean(-1)
    z_mean = diff.sum() / math.sqrt((var[..., :3].mean(-1) + se[..., :3].mean(-1) ** 2).sum())
    assert abs(z_mean) < 4, (z_mean, c[..., :3].mean(), m[..., :3].mean())
    assert np.all(np.abs(z) < 5) and (z[..., :3] ** 2).mean() < 1.6, (np.abs(z).max(), (z ** 2).mean())


def test08_render_builds_the_weights_of_its_phase():
    # prepare() hands the tracer the weights of the lobes it reads: divided by the flake
    # areas of the tangent lobes for the fiber phase and of the flake lobes for the
    # microflake phases, the level's own for the isotropic phase; a phase switch on one
    # pyramid keeps them apart
    import importlib
    R = importlib.import_module("pyvox.render")
    tan, base_t = _two_lobe_level(orientation="tangents", roughness=0.2)
    flat, base_n = _two_lobe_level(roughness=0.2)
    cam = pyvox.Camera((0.5, 1.2, 2.0), (0.5, 0.5, 0.5), fov=20, width=4, height=4)
    for level, base, phases in ((tan, base_t, ("fiber", "specular", "isotropic", "fiber")),
                                (flat, base_n, ("specular", "fiber", "diffuse", "isotropic"))):
        pyr = pyvox.LodPyramid([base, level])
        seen = {}
        for phase in phases:
            tables = R.prepare(pyr, cam, spp=1, lod=1, phase=phase)[0]
            w = tables[0][13]
            lobes = tables[0][12]
            if phase == "isotropic":
                np.testing.assert_array_equal(w, level.weights)
                continue
            np.testing.assert_array_equal(w, mixture_weights(lobes, level.weights))
            seen[phase == "fiber"] = w
        # the two lobe maps (tangents and flakes) have other areas, so other weights
        assert np.abs(seen[True] - seen[False]).max() > 1e-3 * seen[True].max()


def test09_degenerate_lobes_keep_their_weight():
    lobes = np.array([[[1, 1, 1, 0, 0, 0], [0, 0, 0, 0, 0, 0]], [[1, 0, 0, 0, 0, 0], [np.nan] * 6]], np.float32)
    w = np.full((2, 2), 0.5, np.float32)
    out = mixture_weights(lobes, w)
    assert np.all(np.isfinite(out)) and out[0, 1] == 0.5 and out[1, 1] == 0.5


ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test10_bench_mixture_quick_runs(tmp_path):
    # benchmarks/bench_mixture.py --quick: both rules rendered, timed and scored side by side
    import os
    data = os.environ.get("PYVOX_DATA") or os.path.join(ROOT, "..", "shared", "data")
    if not os.path.exists(os.path.join(data, "meshes", "spot.obj")):
        pytest.skip("../shared/data (Spot) not present")
    bench_mixture = benchmark_module("bench_mixture")
    out = tmp_path / "mixture.json"
    bench_mixture.main(["--quick", "--json", str(out)])
    import json
    rows = json.loads(out.read_text())["rows"]
    assert [r["level"] for r in rows] == [1, 2, 3]
    assert all(r["lobes"] > r["voxels"] and r["weights_s"] > 0 and r["render_weights_s"] > 0 for r in rows)
    # the rules give other images (the FLIPs differ), both near the other's error
    assert any(r["flip_mass"] != r["flip_weights"] for r in rows)
    assert all(abs(r["flip_mass"] - r["flip_weights"]) < 0.05 for r in rows)


def test11_bench_fiber_cross_quick_runs(tmp_path):
    # benchmarks/bench_fiber_cross.py --quick: the per-call timing and its check against
    # numpy, and fiber renders of a pyramid whose voxels hold several lobes
    import json
    bench_fiber_cross = benchmark_module("bench_fiber_cross")
    out = tmp_path / "fiber_cross.json"
    bench_fiber_cross.main(["--quick", "--json", str(out)])
    res = json.loads(out.read_text())
    assert res["cross"]["c_ns"] > 0 and res["cross"]["max_rel"] < 1.6e-5
    assert [r["level"] for r in res["rows"]] == [1, 2, 3]
    assert all(r["multi_lobe"] > 0 and r["render_s"] > 0 and 0 < r["mean"] < 10 for r in res["rows"])


@pytest.mark.parametrize("phase", ["specular", "fiber"])
def test12_the_tracers_lobe_choice_follows_the_exact_areas(phase):
    # pv_choose_lobe inverts the cdf of w_k a_k(wi): with u on a fine grid the share of each
    # lobe is its probability to 1 / M. A planar (tangents over a plane) and a sharp lobe
    # beside isotropic ones of the same mass, 48 directions: the shares must be those of the
    # closed forms, sigma / A (flakes) or E|sin| (fibers); session 26's fiber rule
    # (sqrt(tr S - wi^T S wi) over the area of tr(S) I - S) is up to 0.018 away here
    from pyvox.native import ext
    M = 20000
    lobes = np.array([[sggx.from_tangent([0.2, 0.3, 0.93], 0.003), [1, 1, 1, 0, 0, 0]],
                      [sggx.from_normal([0.6, 0.0, 0.8], 0.05), [1, 1, 1, 0, 0, 0]]], np.float32)
    w = mixture_weights(lobes, np.full((2, 2), 0.5, np.float32))
    wi = _sphere(48)
    u = ((np.arange(M) + 0.5) / M).astype(np.float32)
    code = {"specular": 1, "fiber": 3}[phase]
    S64 = lobes.astype(np.float64)
    for v in range(2):
        n = len(wi) * M
        got = ext().tracer_sample("choose_lobe", np.repeat(lobes[v:v + 1], n, 0),
                                  (np.repeat(w[v:v + 1], n, 0), np.repeat(wi, M, 0).astype(np.float32), np.tile(u, len(wi))),
                                  None, float(code))
        share = (got.reshape(len(wi), M) == 0).mean(1)
        Sb = np.broadcast_to(S64[v][None], (len(wi), 2, 6))
        wb = np.broadcast_to(wi[:, None, :], (len(wi), 2, 3))
        if phase == "fiber":  # per unit of mass: E|sin| over each lobe's tangents
            a = sggx.fiber_cross_section(Sb, wb)
            old = np.sqrt(np.maximum(Sb[..., :3].sum(-1) - sggx.projected_area(Sb, wb) ** 2, 0))
            flk = np.concatenate([Sb[..., :3].sum(-1, keepdims=True) - Sb[..., :3], -Sb[..., 3:]], -1)
            old = old / sggx.flake_area(flk)
            p_old = old[:, 0] / old.sum(1)
        else:
            a = sggx.projected_area(Sb, wb) / sggx.flake_area(Sb)
        p = a[:, 0] / a.sum(1)
        np.testing.assert_allclose(share, p, atol=1.0 / M + 1e-5)
        if phase == "fiber" and v == 0:
            assert np.abs(p_old - p).max() > 0.01  # the test tells the rules apart
