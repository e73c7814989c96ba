"""Chi-square tests of every SGGX sampler, in numpy, the C extension and OpenCL.

One set of bins per case (lobe, incident direction), built from an independent pilot
sample and the density integrated numerically (pyvox.reference.chi2); the three
backends then draw from the same uniforms (Philox counters) and are tested against it.
Lobes: surface- and fiber-like of roughness 0.01 to 1 and a general anisotropic one,
each under a random rotation; incident directions over the whole sphere plus a grazing
one. Significance: ALPHA over all the tests of this file (Bonferroni).
"""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pyvox import native, rng, sggx
from pyvox.reference.chi2 import Chi2Bins

N = 200_000
N_PILOT = 20_000
ROUGHNESS = (0.01, 0.1, 0.5, 1.0)
BACKENDS = ("numpy", "c", "opencl")


def _lobes():
    rot = Rotation.random(2 * len(ROUGHNESS) + 1, random_state=11).as_matrix()
    out = []
    for i, a in enumerate(ROUGHNESS):
        out.append(("surface a=%g" % a, sggx.from_normal(rot[i][:, 2], a)))
        out.append(("fiber a=%g" % a, sggx.from_tangent(rot[len(ROUGHNESS) + i][:, 2], a)))
    R = rot[-1]
    out.append(("anisotropic", sggx.from_matrix(R @ np.diag([1.0, 0.25, 0.01]) @ R.T)))
    # float32 lobes: the backends see exactly these values, so does the density
    return [(name, S.astype(np.float32).astype(np.float64)) for name, S in out]


LOBES = _lobes()


def _incident(S, k):
    """k - 1 uniformly random directions and one grazing (perpendicular to the main axis)."""
    v = rng.rand4(5, k, np.arange(k - 1), 0, 0).astype(np.float64)
    z = 1.0 - 2.0 * v[:, 0]
    r = np.sqrt(1.0 - z * z)
    w = np.stack([r * np.cos(2 * np.pi * v[:, 1]), r * np.sin(2 * np.pi * v[:, 1]), z], -1)
    axis = sggx.eigen(S)[1][0]
    graze = np.cross(axis, [0.6, 0.0, 0.8])
    w = np.concatenate([w, graze[None] / np.linalg.norm(graze)])
    return w.astype(np.float32).astype(np.float64)


VNDF_CASES = [(name, S, wi) for name, S in LOBES for wi in _incident(S, 3)]
N_TESTS = len(BACKENDS) * (len(VNDF_CASES) + 3 * len(LOBES) + 4)  # + 4: test07's two samplers x two KS
ALPHA = 1e-3
THRESHOLD = ALPHA / N_TESTS


def _u(seed, n, k):
    """Philox uniforms (n, k) float32: key (seed, 99), counter (j, 0, 0)."""
    return rng.rand4(seed, 99, np.arange(n), 0, 0)[:, :k]


def _sample(backend, op, S, wi, u, cl):
    n = len(u)
    Sb, wib = np.broadcast_to(S, (n, 6)), np.broadcast_to(wi, (n, 3))
    if backend == "numpy":
        f = {"vndf": sggx.sample_vndf, "spec_sample": sggx.sample_phase_specular,
             "diff_sample": sggx.sample_phase_diffuse}[op]
        return f(S, wi, u)
    if backend == "c":
        return native.sggx(op, Sb, wib, u)
    return cl.sample(op, Sb, wib, u)


def _sample_ndf(backend, S, seed, n, cl):
    if backend == "numpy":
        return sggx.sample_ndf(S, n, seed=seed, lobe=[3])
    key = np.tile(np.array([seed, 3], dtype=np.uint32), (n, 1))
    j = np.arange(n, dtype=np.uint32)
    Sb = np.broadcast_to(S, (n, 6))
    return native.sggx("ndf_sample", Sb, key, j) if backend == "c" else cl.sample_ndf(Sb, key, j)


def _check(bins, samples, label):
    assert np.all(np.isfinite(samples)), label
    res = bins.test(samples)
    assert res.p_value > THRESHOLD, "%s: %r" % (label, res)
    return res


def _diffuse_pdf(S, wi, k=48):
    """The diffuse phase from its definition (1/pi) E_{m ~ D_wi} <wo, m>_+ (quadrature)."""
    return lambda wo: sggx.phase_diffuse_quadrature(S, wi, wo, k)


@pytest.mark.parametrize("name,S,wi", VNDF_CASES, ids=["%s wi%d" % (c[0], i % 3) for i, c in enumerate(VNDF_CASES)])
def test01_vndf_chi2(name, S, wi, sggx_cl):
    sigma = sggx.projected_area(S, wi)
    pdf = lambda m: np.maximum(m @ wi, 0.0) * sggx.ndf(S, m) / sigma
    bins = Chi2Bins(pdf, sggx.sample_vndf(S, wi, _u(1, N_PILOT, 2)))
    # integral <wi, m>_+ D(m) dm == sigma(wi): D_wi is a unit density
    assert abs(bins.integral - 1.0) < 1e-4, bins.integral
    u = _u(2, N, 2)
    for b in BACKENDS:
        m = _sample(b, "vndf", S, wi, u, sggx_cl)
        assert np.all(m @ wi >= -1e-6), "%s: VNDF sample below the incident hemisphere" % b
        _check(bins, m, "%s %s" % (b, name))


@pytest.mark.parametrize("name,S", LOBES, ids=[c[0] for c in LOBES])
def test02_ndf_chi2(name, S, sggx_cl):
    """The whole-sphere sampler against D / integral(D)."""
    pilot = sggx.sample_ndf(S, N_PILOT, seed=1)
    total = Chi2Bins(lambda m: sggx.ndf(S, m), pilot).integral
    bins = Chi2Bins(lambda m: sggx.ndf(S, m) / total, pilot)
    for b in BACKENDS:
        _check(bins, _sample_ndf(b, S, 2, N, sggx_cl), "%s %s" % (b, name))


@pytest.mark.parametrize("name,S", LOBES, ids=[c[0] for c in LOBES])
def test03_specular_phase_chi2(name, S, sggx_cl):
    wi = _incident(S, 2)[0]
    pdf = lambda wo: sggx.phase_specular(S, np.broadcast_to(wi, wo.shape), wo)
    bins = Chi2Bins(pdf, sggx.sample_phase_specular(S, wi, _u(1, N_PILOT, 2)))
    assert abs(bins.integral - 1.0) < 1e-4, "specular phase integrates to %r" % bins.integral
    u = _u(2, N, 2)
    for b in BACKENDS:
        _check(bins, _sample(b, "spec_sample", S, wi, u, sggx_cl), "%s %s" % (b, name))


@pytest.mark.parametrize("name,S", LOBES, ids=[c[0] for c in LOBES])
def test04_diffuse_phase_chi2(name, S, sggx_cl):
    wi = _incident(S, 2)[0]
    bins = Chi2Bins(_diffuse_pdf(S, wi), sggx.sample_phase_diffuse(S, wi, _u(1, N_PILOT, 4)))
    assert abs(bins.integral - 1.0) < 2e-3, "diffuse phase integrates to %r" % bins.integral
    u = _u(2, N, 4)
    for b in BACKENDS:
        _check(bins, _sample(b, "diff_sample", S, wi, u, sggx_cl), "%s %s" % (b, name))


def test05_diffuse_eval_is_the_mean_of_its_estimates():
    """phase_diffuse (and its pdf) is a one-sample estimate; its mean over u is the value
    phase_diffuse_quadrature gives."""
    name, S = LOBES[-1]
    wi = _incident(S, 2)[0]
    wo = np.array([[0.0, 0.0, 1.0], [0.6, -0.8, 0.0], -wi, wi])
    exact = _diffuse_pdf(S, wi, k=256)(wo)
    u = _u(4, N, 2).astype(np.float64)
    est = np.array([sggx.phase_diffuse(S, np.broadcast_to(wi, (N, 3)), np.broadcast_to(w, (N, 3)), u).mean()
                    for w in wo])
    se = np.array([sggx.phase_diffuse(S, np.broadcast_to(wi, (N, 3)), np.broadcast_to(w, (N, 3)), u).std()
                   for w in wo]) / np.sqrt(N)
    assert np.all(np.abs(est - exact) < 5 * se + 1e-5), (est, exact, se)
    # a coarse grid converges to the same value (error ~1/k^2)
    assert np.abs(_diffuse_pdf(S, wi, k=32)(wo) - exact).max() < 0.05 * exact.max()
    # pdf == value, for both phases
    Sb, wib = np.broadcast_to(S, (len(wo), 6)), np.broadcast_to(wi, (len(wo), 3))
    uu = u[:len(wo)]
    assert np.array_equal(sggx.pdf_phase_diffuse(Sb, wib, wo, uu), sggx.phase_diffuse(Sb, wib, wo, uu))
    assert np.array_equal(sggx.pdf_phase_specular(Sb, wib, wo), sggx.phase_specular(Sb, wib, wo))


# ---- The test can fail: two known-wrong samplers are rejected ---------------------------

def _vndf_transposed(S, wi, u):
    """Heitz's map with the matrix applied transposed (Mitsuba 3.9.1, issue #1728)."""
    r, phi = np.sqrt(u[:, 0]), 2 * np.pi * u[:, 1]
    uvw = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1 - u[:, 0])], -1)
    wk, wj = sggx._basis(wi)
    B = np.stack([wk, wj, wi])  # rows
    Sl = B @ sggx.to_matrix(S) @ B.T
    L = np.linalg.cholesky(Sl[::-1, ::-1])[::-1, ::-1]  # upper factor in (k, j, i) order
    m = uvw @ L  # L^T (u, v, w): the transposed application
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    return m @ B


def test06_chi2_rejects_known_wrong_samplers():
    name, S = LOBES[-1]
    wi = _incident(S, 3)[0]
    sigma = sggx.projected_area(S, wi)
    pdf = lambda m: np.maximum(m @ wi, 0.0) * sggx.ndf(S, m) / sigma
    bins = Chi2Bins(pdf, sggx.sample_vndf(S, wi, _u(1, N_PILOT, 2)))
    res = bins.test(_vndf_transposed(S, wi, _u(2, N, 2).astype(np.float64)))
    assert res.p_value < THRESHOLD, res
    # the paper's NDF sampler: uniform wi, then m ~ D_wi, is biased towards large sigma
    pilot = sggx.sample_ndf(S, N_PILOT, seed=1)
    total = Chi2Bins(lambda m: sggx.ndf(S, m), pilot).integral
    bins = Chi2Bins(lambda m: sggx.ndf(S, m) / total, pilot)
    u = _u(3, N, 4).astype(np.float64)
    z = 1 - 2 * u[:, 0]
    w = np.stack([np.sqrt(1 - z * z) * np.cos(2 * np.pi * u[:, 1]), np.sqrt(1 - z * z) * np.sin(2 * np.pi * u[:, 1]), z], -1)
    res = bins.test(sggx.sample_vndf(S, w, u[:, 2:]))
    assert res.p_value < THRESHOLD, res


def test07_clamped_surface_lobes_sample_their_slopes(sggx_cl):
    """The lobe every flat triangle fits sits at the clamp (roughness SGGX_MIN_ROUGHNESS, an
    eigenvalue ratio of 1e-6), where the binned density above cannot be integrated (the
    harness finds 0.964 for D_wi there). It is tested through GGX's slopes instead: S = a^2 I
    + (1 - a^2) n n^T is GGX of roughness a about n, and at normal incidence D_wi = <n, m> D
    makes the slope t = tan(theta_m) / a distributed as t / (1 + t^2)^2, so u = t^2 / (1 +
    t^2) = s^2 / (s^2 + a^2 c^2) (s, c: sine and cosine of m to n) is uniform, and so is the
    azimuth about n, for any a. The whole-sphere NDF sampler (m ~ D, no cosine) gives the
    same u within O(a^2 log(1 / a)) ~ 1e-5. Kolmogorov-Smirnov in all three backends, and a
    sampler of the wrong roughness (2a) must fail."""
    from scipy import stats
    from pyvox.constants import SGGX_MIN_ROUGHNESS
    a = SGGX_MIN_ROUGHNESS
    R = Rotation.random(1, random_state=23).as_matrix()[0]
    n, t1, t2 = R[:, 2], R[:, 0], R[:, 1]
    S = sggx.from_normal(n, a).astype(np.float32).astype(np.float64)
    wrong = sggx.from_normal(n, 2 * a).astype(np.float32).astype(np.float64)
    wi = n.astype(np.float32).astype(np.float64)

    def uniforms(m):
        m = np.asarray(m, np.float64)
        m = m / np.linalg.norm(m, axis=1, keepdims=True)
        c = np.abs(m @ n)
        s2 = np.sum(np.cross(m, n) ** 2, axis=1)  # not 1 - c^2: float32 samples' c is 1 - 5e-7 at t ~ 1
        u = s2 / (s2 + a * a * c * c)
        sign = np.where(m @ n < 0, -1.0, 1.0)  # the whole sphere: fold -m onto +m
        phi = (np.arctan2(sign * (m @ t2), sign * (m @ t1)) / (2 * np.pi)) % 1.0
        return u, phi

    u2 = _u(7, N, 2)
    for b in BACKENDS:
        for what, m in (("vndf", _sample(b, "vndf", S, wi, u2, sggx_cl)),
                        ("ndf", _sample_ndf(b, S, 7, N, sggx_cl))):
            assert np.all(np.isfinite(m)), (b, what)
            u, phi = uniforms(m)
            for name, x in (("slope", u), ("azimuth", phi)):
                p = stats.kstest(x, "uniform").pvalue
                assert p > THRESHOLD, "%s %s %s: KS p = %g" % (b, what, name, p)
    u, _ = uniforms(_sample("numpy", "vndf", wrong, wi, u2, None))
    assert stats.kstest(u, "uniform").pvalue < THRESHOLD  # the test can fail

