"""SGGX library: identities, fit round trip, degenerate input, 8-bit storage, and the
agreement of the OpenCL kernels, the C extension and numpy on the same inputs."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pyvox import native, rng, sggx
from pyvox.constants import SGGX_EPS
from pyvox.reference.chi2 import sphere_integral

EPS32 = 2.0 ** -24
BACKENDS = ("c", "opencl")


def _lobes(n, seed, log_ratio):
    """n random normalised lobes, eigenvalues (1, 10^-U(0, log_ratio) x2), in float32."""
    R = Rotation.random(n, random_state=seed).as_matrix()
    g = np.random.default_rng(seed)
    lam = np.stack([np.ones(n), 10 ** -g.uniform(0, log_ratio, n), 10 ** -g.uniform(0, log_ratio, n)], 1)
    S = sggx.from_matrix(np.einsum("nij,nj,nkj->nik", R, lam, R)).astype(np.float32).astype(np.float64)
    l = np.linalg.eigvalsh(sggx.to_matrix(S))
    return S, l[:, 2] / l[:, 0]


def _dirs(n, seed):
    u = rng.rand4(seed, 1, np.arange(n), 0, 0).astype(np.float64)
    z = 1 - 2 * u[:, 0]
    r = np.sqrt(1 - z * z)
    d = np.stack([r * np.cos(2 * np.pi * u[:, 1]), r * np.sin(2 * np.pi * u[:, 1]), z], -1)
    return d.astype(np.float32).astype(np.float64), u[:, 2:].astype(np.float32)


def _call(backend, cl, op, *args):
    if backend == "c":
        return native.sggx(op, *args)
    if op in ("sigma", "ndf", "spec_eval", "diff_eval"):
        return cl.scalar(op, *args)
    if op in ("vndf", "spec_sample", "diff_sample"):
        return cl.sample(op, *args)
    if op in ("from_normal", "from_tangent"):
        return cl.construct(op, *args)
    if op == "eigen":
        return cl.eigen(*args)
    raise ValueError(op)


def _fit(backend, cl, d, w, off):
    if backend == "numpy":
        return sggx.fit(d, w, offsets=off)
    return native.fit(d, w, off) if backend == "c" else cl.fit(d, w, off)


def _pd(S):
    """Smallest eigenvalue / largest, computed in float64."""
    l = np.linalg.eigvalsh(sggx.to_matrix(np.asarray(S, dtype=np.float64)))
    return l[..., 0] / l[..., 2]


# ---- Identities ------------------------------------------------------------------------

@pytest.mark.parametrize("a", [0.01, 0.1, 1.0])
@pytest.mark.parametrize("kind", ["normal", "tangent"])
def test01_projected_area_is_the_integral_of_the_cosine_weighted_ndf(kind, a):
    """integral <w, m>_+ D(m) dm == sigma(w), by quadrature refined at the lobe."""
    axis = np.array([0.48, -0.6, 0.64])
    S = sggx.from_normal(axis, a) if kind == "normal" else sggx.from_tangent(axis, a)
    R = np.linalg.qr(np.stack([axis, [1, 0, 0], [0, 1, 0]], 1))[0].T[[1, 2, 0]]  # pole on axis
    for w in (axis, np.array([0.0, 0.8, 0.6]), np.array([1.0, 0.0, 0.0])):
        got = sphere_integral(lambda m: np.maximum(m @ w, 0.0) * sggx.ndf(S, m), R)
        assert got == pytest.approx(sggx.projected_area(S, w), rel=2e-5), w


# ---- Fit ---------------------------------------------------------------------------------

_FIT_LOBES = {
    "anisotropic": sggx.from_matrix(Rotation.random(random_state=4).as_matrix() @ np.diag([1.0, 0.25, 0.01])
                                    @ Rotation.random(random_state=4).as_matrix().T),
    "surface": sggx.from_normal([0.2, 0.9, -0.3], 0.3),
    "fiber": sggx.from_tangent([0.7, -0.1, 0.5], 0.3),
}


@pytest.mark.parametrize("name", list(_FIT_LOBES))
def test02_fit_round_trip_at_100k_samples(name, sggx_cl):
    S = _FIT_LOBES[name]
    d = sggx.sample_ndf(S, 100_000, seed=9)
    off = np.array([0, len(d)])
    for b in ("numpy", "c", "opencl"):
        ang, ratio = sggx.lobe_error(S, _fit(b, sggx_cl, d, None, off)[0])
        assert ang < 1.0 and ratio < 0.02, (b, ang, ratio)
    # tangents are fitted by the same rule (see sggx.fit: the lobe stores the directions)
    np.testing.assert_array_equal(sggx.fit(d, kind="tangents"), sggx.fit(d, kind="normals"))
    # the metric sees a 2 degree rotation and a 5% change of an area ratio
    lam, vec = sggx.eigen(S)
    R = Rotation.from_rotvec(np.radians(2.0) * np.cross(vec[0], vec[2])).as_matrix()
    assert sggx.lobe_error(S, sggx.from_matrix(R @ sggx.to_matrix(S) @ R.T))[0] == pytest.approx(2.0, abs=1e-6)
    lam[2] *= 1.05 ** 2
    ratio = sggx.lobe_error(S, sggx.from_matrix(np.einsum("ki,k,kj->ij", vec, lam, vec)))[1]
    assert ratio == pytest.approx(0.05, rel=1e-6)


def test03_fit_is_weighted_and_segmented(sggx_cl):
    """Weights act as repetition; segments are fitted independently."""
    g = np.random.default_rng(3)
    d = g.normal(size=(300, 3)) * [1.0, 0.4, 0.1]
    w = g.integers(0, 4, 300).astype(np.float64)
    off = np.array([0, 120, 120, 300])
    rep = [np.repeat(d[off[i]:off[i + 1]], w[off[i]:off[i + 1]].astype(int), 0) for i in range(3)]
    want = np.array([sggx.fit(r) if len(r) else [1, 1, 1, 0, 0, 0] for r in rep])
    for b in ("numpy", "c", "opencl"):
        np.testing.assert_allclose(_fit(b, sggx_cl, d, w, off), want, atol=2e-6, err_msg=b)


# ---- Degenerate and extreme input -------------------------------------------------------

def _degenerate_sets():
    v = np.array([0.3, -0.4, 0.5])
    return {
        "identical": np.tile(v, (1000, 1)),
        "antipodal": np.array([v, -v]),
        "one sample": v[None],
        "non-unit": v[None] * np.geomspace(1e-3, 1e3, 50)[:, None] * np.array([[1.0], [-1.0]]).repeat(25, 0),
        "two directions": np.array([v, [1.0, 0.0, 0.0]] * 10),
    }


@pytest.mark.parametrize("name", list(_degenerate_sets()))
def test04_degenerate_fits_are_finite_positive_definite_normalised(name, sggx_cl):
    d = _degenerate_sets()[name]
    off = np.array([0, len(d)])
    for b in ("numpy", "c", "opencl"):
        S = np.asarray(_fit(b, sggx_cl, d, None, off), dtype=np.float64)[0]
        assert np.all(np.isfinite(S)), b
        lam = np.linalg.eigvalsh(sggx.to_matrix(S))
        assert lam[2] == pytest.approx(1.0, abs=1e-5), b
        # the clamp: eigenvalues >= eps^2 of the largest (float32 rounding of the entries aside)
        assert lam[0] >= SGGX_EPS ** 2 * (1 - 0.2), (b, lam)
    v = d[0] / np.linalg.norm(d[0])
    if name != "two directions":  # the lobe's axis is the direction
        assert abs(sggx.eigen(sggx.fit(d))[1][0] @ v) == pytest.approx(1.0, abs=1e-9)


def _tied_sets():
    """Directions whose second moment has a repeated eigenvalue, and what the fit must give."""
    ax = np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 1], [-1, 0, 0], [0, -1, 0], [0, 0, -1]])
    return {
        # a box's corner voxel (three equal faces): M = I / 3; isotropic in any basis the
        # data suggest, diag(0.5, 1, 1) in the axes turned 45 degrees about x
        "cube": (ax, np.eye(3)),
        # one face twice the others' weight: M = diag(1/2, 1/4, 1/4), (y, z) tied; the
        # axes' basis gives s = (1/2, 1/4, 1/4), a basis turned 45 degrees (1/2, .35, .35)
        "corner 2:1:1": (np.array([[1.0, 0, 0], [1.0, 0, 0], [0, 1, 0], [0, 0, 1]]), np.diag([1.0, 0.25, 0.25])),
    }


@pytest.mark.parametrize("name", list(_tied_sets()))
def test04b_fit_at_tied_eigenvalues_is_the_same_everywhere_and_under_noise(name, sggx_cl):
    """pv_fit_canon / sggx.canonical_axes: where two eigenvalues of M are tied the fit takes
    one basis of the tied space that depends on the space alone, so numpy (float64), C and
    OpenCL (float32) agree, and noise far below the data's own does not move the lobe.
    Without it numpy gave the identity for the cube and S_zz = 0.55 under 1e-9 of noise,
    and the kernels diag(0.5, 1, 1) at a box's corner."""
    d, want = _tied_sets()[name]
    g = np.random.default_rng(7)
    for noise in (0.0, 1e-9, 1e-7, 1e-5):
        dn = d + noise * g.standard_normal(d.shape)
        off = np.array([0, len(dn)])
        for b in ("numpy", "c", "opencl"):
            S = np.asarray(_fit(b, sggx_cl, dn, None, off), np.float64)[0]
            np.testing.assert_allclose(sggx.to_matrix(S), want, atol=1e-4, err_msg="%s noise %g" % (b, noise))
    # turned: the tied space turns with the data and its basis is then the rule's (the
    # axes, or the untied axis' frame), the same in every backend
    R = Rotation.random(20, random_state=8).as_matrix()
    for Ri in R:
        dn = d @ Ri.T + 1e-7 * g.standard_normal(d.shape)
        off = np.array([0, len(dn)])
        got = [np.asarray(_fit(b, sggx_cl, dn, None, off), np.float64)[0] for b in ("numpy", "c", "opencl")]
        np.testing.assert_allclose(got[1], got[0], atol=1e-4)
        np.testing.assert_allclose(got[2], got[0], atol=1e-4)
    # a near tie that is data (1% apart) keeps its eigenvectors: the 2:1:1 corner with z at
    # 0.99 of y's weight gives s along the axes themselves
    if name == "corner 2:1:1":
        w = np.array([1.0, 1.0, 1.0, 0.99])
        S = sggx.fit(d @ R[0].T, w)
        M = R[0] @ np.diag([1.0, 0.25, 0.2475 ** 2 / 0.25 ** 2 * 0.25]) @ R[0].T
        np.testing.assert_allclose(sggx.to_matrix(S), M, atol=1e-9)


def test04c_canonical_axes_keep_untied_and_fix_tied_bases():
    g = np.random.default_rng(9)
    R = Rotation.random(50, random_state=10).as_matrix()
    lam = np.stack([np.ones(50), g.uniform(0.1, 0.9, 50), g.uniform(0.0, 0.05, 50)], 1)
    M = np.einsum("nij,nj,nkj->nik", R, lam, R)
    vec = np.swapaxes(R, 1, 2)  # rows: eigenvectors
    np.testing.assert_array_equal(sggx.canonical_axes(M, vec), vec)  # no ties: kept
    # (y, z) tied: any in-plane basis in gives the same one out, orthonormal, x kept
    M2 = np.einsum("nij,nj,nkj->nik", R, np.stack([np.ones(50), np.full(50, 0.3), np.full(50, 0.3)], 1), R)
    th = g.uniform(0, np.pi, 50)
    c, s_ = np.cos(th)[:, None], np.sin(th)[:, None]
    turned = np.stack([R[:, :, 0], c * R[:, :, 1] + s_ * R[:, :, 2], -s_ * R[:, :, 1] + c * R[:, :, 2]], 1)
    a, b = sggx.canonical_axes(M2, vec), sggx.canonical_axes(M2, turned)
    np.testing.assert_allclose(a, b, atol=1e-12)
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", a, a), np.broadcast_to(np.eye(3), (50, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(np.abs(np.einsum("ni,ni->n", a[:, 0], R[:, :, 0])), 1.0, atol=1e-12)
    # all tied: the coordinate axes
    np.testing.assert_array_equal(sggx.canonical_axes(np.broadcast_to(np.eye(3), (50, 3, 3)), turned),
                                  np.broadcast_to(np.eye(3), (50, 3, 3)))


@pytest.mark.parametrize("what", ["roughness 1e-4", "eigenvalue ratio 1e-6"])
def test05_extreme_lobes_give_finite_results_everywhere(what, sggx_cl):
    n = 4000
    d, u = _dirs(n, 21)
    if what == "roughness 1e-4":
        Ss = {b: np.concatenate([_call(b, sggx_cl, "from_normal", d, np.full(n, 1e-4)),
                                 _call(b, sggx_cl, "from_tangent", d, np.full(n, 1e-4))]).astype(np.float64)
              for b in BACKENDS}
        Ss["numpy"] = np.concatenate([sggx.from_normal(d, 1e-4), sggx.from_tangent(d, 1e-4)]).astype(np.float32)
    else:
        S, _ = _lobes(2 * n, 22, 6.0)
        S[:n] = sggx.from_matrix(np.einsum("nij,j,nkj->nik", Rotation.random(n, random_state=2).as_matrix(),
                                           [1.0, 1e-6, 1e-6], Rotation.random(n, random_state=2).as_matrix()))
        Ss = {b: S.astype(np.float32) for b in ("numpy",) + BACKENDS}
    d, u = np.concatenate([d, d]), np.concatenate([u, u])
    for b, S in Ss.items():
        assert np.all(_pd(S) > 0), "%s: an indefinite lobe" % b
        S = S.astype(np.float64)
        if b == "numpy":
            out = [sggx.ndf(S, d), sggx.projected_area(S, d), sggx.sample_vndf(S, d, u),
                   sggx.phase_specular(S, d, -d[::-1]), sggx.sample_ndf(S[:64], 4, seed=1)]
        else:
            key = np.zeros((len(S), 2), np.uint32)
            j = np.arange(len(S), dtype=np.uint32)
            ndf_sample = native.sggx("ndf_sample", S, key, j) if b == "c" else sggx_cl.sample_ndf(S, key, j)
            out = [_call(b, sggx_cl, "ndf", S, d), _call(b, sggx_cl, "sigma", S, d),
                   _call(b, sggx_cl, "vndf", S, d, u), _call(b, sggx_cl, "spec_eval", S, d, -d[::-1]),
                   _call(b, sggx_cl, "spec_sample", S, d, u), ndf_sample]
        for k, o in enumerate(out):
            assert np.all(np.isfinite(o)), "%s: output %d not finite" % (b, k)
        assert np.all(out[0] >= 0)


@pytest.mark.parametrize("call", [
    lambda: sggx.fit([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]),
    lambda: sggx.fit([[np.nan, 0.0, 1.0]]),
    lambda: sggx.from_normal([0.0, 0.0, 0.0], 0.5),
    lambda: sggx.from_tangent([1.0, np.inf, 0.0], 0.5),
    lambda: sggx.from_normal([0.0, 0.0, 1.0], np.nan),
    lambda: sggx.ndf([1, 1, 1, 0, 0, np.nan], [0, 0, 1]),
    lambda: sggx.projected_area([1, 1, 1, 0, 0, 0], [0, 0, 0]),
    lambda: sggx.sample_vndf([1, 1, 1, 0, 0, 0], [np.nan, 0, 1], [0.5, 0.5]),
    lambda: sggx.phase_specular([1, 1, 1, 0, 0, 0], [0, 0, 1], [0, 0, 0]),
    lambda: sggx.sample_ndf([1, 1, 1, 0, 0, np.nan], 4),
    lambda: sggx.encode8([1, 1, 1, 0, np.nan, 0]),
    lambda: sggx.fit([[1.0, 0.0, 0.0]], weights=[np.nan]),
    lambda: sggx.fit([[1.0, 0.0, 0.0]], kind="binormals"),
    lambda: sggx.sample_vndf([1, 1, 1, 0, 0, 0], [0, 0, 1], [np.nan, 0.5]),
    lambda: sggx.sample_phase_diffuse([1, 1, 1, 0, 0, 0], [0, 0, 1], [0.5, 0.5, 1.5, 0.5]),
    lambda: sggx.phase_diffuse_quadrature([1, 1, 1, 0, 0, 0], [0, 0, 1], [[0, 0, 0]]),
], ids=lambda f: "")
def test06_zero_and_nan_input_raise_value_error(call):
    with pytest.raises(ValueError):
        call()


def test07_errors_name_the_bad_index():
    d = np.ones((5, 3))
    d[3] = 0.0
    with pytest.raises(ValueError, match=r"directions .*index \(3,\)"):
        sggx.fit(d)


# ---- 8-bit storage -----------------------------------------------------------------------

def _same_bytes_up_to_ties(b32, b, S, label):
    """float32 encoders write numpy's bytes, except one step off where the exact code
    value x * 255 lies within float32 rounding of a half-integer (a rounding tie)."""
    s = np.sqrt(np.clip(S[:, :3], 0.0, 1.0))
    den = np.stack([s[:, 0] * s[:, 1], s[:, 0] * s[:, 2], s[:, 1] * s[:, 2]], -1)
    r = np.where(den > 0, S[:, 3:] / np.where(den > 0, den, 1.0), 0.0)
    x = np.concatenate([s, 0.5 * (np.clip(r, -1, 1) + 1)], 1) * 255.0
    diff = b32.astype(np.int64) - b.astype(np.int64)
    tie = np.abs(x - np.floor(x) - 0.5) < 1e-4
    assert np.abs(diff).max() <= 1, label
    assert np.all(tie[diff != 0]), (label, x[diff != 0])
    assert np.count_nonzero(diff) <= 1e-3 * diff.size, label


def test08_encode8_error_bound_and_positive_definite(sggx_cl):
    S, _ = _lobes(20_000, 31, 6.0)
    b = sggx.encode8(S)
    raw = sggx.decode8_raw(b)
    E = raw - S
    delta = 1.0 / 510.0
    assert np.abs(E[:, :3]).max() <= 2 * delta + delta ** 2 + 1e-12
    assert np.abs(E[:, 3:]).max() <= (1 / 255.0) * (1 + delta) ** 2 + 2 * delta + delta ** 2 + 1e-12
    e2 = np.abs(np.linalg.eigvalsh(sggx.to_matrix(E))).max(1)
    assert e2.max() <= 0.0205
    dec = sggx.decode8(b)
    err = np.abs(np.linalg.eigvalsh(sggx.to_matrix(dec - S))).max(1)
    assert np.all(err <= 3.02 * e2 + 1e-6)
    assert np.all(_pd(dec) >= SGGX_EPS ** 2 * (1 - 1e-6))
    top = np.linalg.eigvalsh(sggx.to_matrix(dec))[:, 2]
    np.testing.assert_allclose(top, 1.0, atol=1e-12)
    # the C and OpenCL codecs write the same bytes and decode to PD lobes
    for bk in BACKENDS:
        if bk == "c":
            b32, back = native.sggx("encode8", S), native.sggx("decode8", b)
        else:
            b32, back = sggx_cl.codec8(S)
        _same_bytes_up_to_ties(b32, b, S, bk)
        # OpenCL decodes its own bytes, C decodes numpy's
        want = dec if bk == "c" else sggx.decode8(b32)
        np.testing.assert_allclose(back, want, atol=2e-6, err_msg=bk)
        assert np.all(_pd(back) > 0), bk


# ---- OpenCL, C and numpy agree ----------------------------------------------------------

def test09_evaluations_agree_within_float32_conditioning(sggx_cl):
    """sigma, D and the specular phase agree to 32 eps32 cond(S) relative.

    That is float32 backward stability (the result is exact for S + E, |E| ~ eps |S|)
    times the condition number; measured, the largest ratio is 8.4 eps32 cond(S). Lobes up
    to cond(S) = 1e4 (roughness 0.01); sharper ones are bounded in test10.
    """
    S, kappa = _lobes(40_000, 41, 4.0)
    d, u = _dirs(len(S), 42)
    m = sggx.sample_vndf(S, d, u).astype(np.float32).astype(np.float64)  # where D matters
    wo = sggx.sample_phase_specular(S, d, u).astype(np.float32).astype(np.float64)
    ref = {"sigma": sggx.projected_area(S, d), "ndf": sggx.ndf(S, m), "spec_eval": sggx.phase_specular(S, d, wo)}
    tol = 32 * EPS32 * kappa
    for b in BACKENDS:
        got = {"sigma": _call(b, sggx_cl, "sigma", S, d), "ndf": _call(b, sggx_cl, "ndf", S, m),
               "spec_eval": _call(b, sggx_cl, "spec_eval", S, d, wo)}
        for op in ref:
            rel = np.abs(got[op] - ref[op]) / ref[op]
            assert np.all(rel <= tol), (b, op, float((rel / tol).max()))


def test10_sharpest_lobes_are_bounded():
    """At the clamp (cond 1e6) D keeps 5% (measured 1.4%); float32 storage allows no better."""
    S, kappa = _lobes(20_000, 51, 6.0)
    keep = kappa > 1e5
    S = S[keep]
    d, u = _dirs(len(S), 52)
    m = sggx.sample_vndf(S, d, u).astype(np.float32).astype(np.float64)
    rel = np.abs(native.sggx("ndf", S, m) - sggx.ndf(S, m)) / sggx.ndf(S, m)
    assert rel.max() < 0.05


def test11_samplers_agree_on_the_same_uniforms(sggx_cl):
    """VNDF and both phase samplers: |difference| <= 32 eps32 cond(S) (measured <= 4.4)."""
    S, kappa = _lobes(40_000, 61, 4.0)
    d, u = _dirs(len(S), 62)
    u4 = rng.rand4(63, 0, np.arange(len(S)), 0, 0)
    ref = {"vndf": sggx.sample_vndf(S, d, u), "spec_sample": sggx.sample_phase_specular(S, d, u),
           "diff_sample": sggx.sample_phase_diffuse(S, d, u4)}
    args = {"vndf": u, "spec_sample": u, "diff_sample": u4}
    tol = 32 * EPS32 * kappa
    for b in BACKENDS:
        for op in ref:
            err = np.linalg.norm(_call(b, sggx_cl, op, S, d, args[op]) - ref[op], axis=1)
            assert np.all(err <= tol), (b, op, float((err / tol).max()))
    est = sggx.phase_diffuse(S, d, ref["vndf"], u)
    for b in BACKENDS:
        got = _call(b, sggx_cl, "diff_eval", S, d, ref["vndf"], u)
        assert np.all(np.abs(got - est) <= tol / np.pi), b


def test12_ndf_sampler_streams_agree(sggx_cl):
    """Same key and counters: float32 and float64 may decide an acceptance differently
    where z^2 bound is within rounding of sigma^2 (odds ~1e-7 an attempt). Bound: at most
    1e-4 of the samples differ (measured: none of 2e5); the others agree like the VNDF."""
    S, kappa = _lobes(400, 71, 4.0)
    n = 500
    ref = sggx.sample_ndf(S, n, seed=5, lobe=np.arange(400) + 1000)  # (400, n, 3)
    Sb = np.repeat(S, n, 0)
    key = np.stack([np.full(len(Sb), 5), np.repeat(np.arange(400) + 1000, n)], 1).astype(np.uint32)
    j = np.tile(np.arange(n), 400).astype(np.uint32)
    tol = np.repeat(64 * EPS32 * kappa, n)
    for b in BACKENDS:
        got = native.sggx("ndf_sample", Sb, key, j) if b == "c" else sggx_cl.sample_ndf(Sb, key, j)
        err = np.linalg.norm(got - ref.reshape(-1, 3), axis=1)
        differ = err > tol
        assert differ.sum() <= 1e-4 * len(err), (b, int(differ.sum()))


def test13_construction_eigen_fit_agree(sggx_cl):
    n = 20_000
    d, _ = _dirs(n, 81)
    a = rng.rand4(82, 0, np.arange(n), 0, 0)[:, 0].astype(np.float64)
    S, _ = _lobes(n, 83, 4.0)
    lam64, vec64 = sggx.eigen(S)
    gap = np.minimum(np.abs(lam64[:, 0] - lam64[:, 1]), np.abs(lam64[:, 1] - lam64[:, 2]))
    g = np.random.default_rng(84)
    off = np.concatenate([[0], np.cumsum(g.integers(1, 200, 300))])
    dirs = g.normal(size=(off[-1], 3)) * [1.0, 0.3, 0.05]
    w = g.random(off[-1])
    fit64 = sggx.fit(dirs, w, offsets=off)
    for b in BACKENDS:
        # a priori: normalising n costs <= 4.5 u a component, n_a n_b then <= 10 u, the
        # product with k = 1 - a^2 and the sum with a^2 add ~3 u: <= 13 u on entries <= 1
        # (measured 5.1 u)
        for op, f in (("from_normal", sggx.from_normal), ("from_tangent", sggx.from_tangent)):
            np.testing.assert_allclose(_call(b, sggx_cl, op, d, a), f(d, a), rtol=0, atol=13 * EPS32, err_msg=b)
        lam, vec = _call(b, sggx_cl, "eigen", S)
        # Jacobi is backward stable: eigenvalues to ~eps |S|, eigenvectors to ~eps / gap
        # (measured 2.4 eps and 1.7 eps / gap)
        assert np.abs(lam - lam64).max() <= 8 * EPS32, b
        ev = np.minimum(np.linalg.norm(vec - vec64, axis=2), np.linalg.norm(vec + vec64, axis=2)).max(1)
        assert np.all(ev * gap <= 8 * EPS32), b
        # fit: Kahan sums, then Jacobi (measured 3e-7)
        np.testing.assert_allclose(_fit(b, sggx_cl, dirs, w, off), fit64, atol=2e-6, err_msg=b)


def test14_benchmark_quick_run_writes_its_table(tmp_path):
    """benchmarks/bench_sggx.py --quick runs and its fit error falls with N."""
    import importlib.util
    import json
    import os

    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks", "bench_sggx.py")
    spec = importlib.util.spec_from_file_location("bench_sggx", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = tmp_path / "sggx.json"
    bench.main(["--quick", "--json", str(out)])
    res = json.loads(out.read_text())
    rows = res["fit_error"]
    assert [r["N"] for r in rows] == sorted(r["N"] for r in rows)
    assert rows[-1]["axis_deg_max"] < min(1.0, rows[0]["axis_deg_median"])
    assert rows[-1]["area_ratio_max"] < min(0.02, rows[0]["area_ratio_median"])
    assert {r["op"].split()[0] for r in res["throughput"]} == {"vndf", "ndf_sample", "fit"}
    assert all(v > 0 for r in res["throughput"] for v in r["per_s"].values())


def test15_numpy_matches_the_plain_transcription_of_the_paper():
    """pyvox.sggx (Cholesky forms) == pyvox.reference.sggx (det, inverse, Heitz's Mk/Mj/Mi)
    in float64, on lobes up to cond 1e4: the stable forms are the same maps."""
    from pyvox.reference import sggx as ref

    S, kappa = _lobes(300, 91, 4.0)
    d, u = _dirs(len(S), 92)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    u = u.astype(np.float64)
    m = sggx.sample_vndf(S, d, u)
    wo = sggx.sample_phase_specular(S, d, u)
    tol = 1e-13 * kappa  # ~450 eps64 cond(S); measured <= 8e-16 cond(S)
    np.testing.assert_allclose(sggx.projected_area(S, d), ref.projected_area(S, d), rtol=1e-13)
    assert np.all(np.abs(sggx.ndf(S, m) / ref.ndf(S, m) - 1) <= tol)
    assert np.all(np.abs(sggx.phase_specular(S, d, wo) / ref.phase_specular(S, d, wo) - 1) <= tol)
    assert np.all(np.linalg.norm(m - ref.sample_vndf(S, d, u), axis=1) <= tol)
    g = np.random.default_rng(93)
    for k in range(20):
        x = g.normal(size=(50 + 10 * k, 3)) * g.uniform(0.05, 1.0, 3)
        np.testing.assert_allclose(sggx.fit(x), ref.fit(x), atol=1e-12)
