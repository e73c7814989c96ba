"""The LoD builder's NDF sampler (pv_lod_sample_ndf): exactness (chi-square), C against numpy."""
import numpy as np
import pytest
from scipy import stats

from pyvox import lod, sggx
from pyvox.reference import lod as rlod


def rotation(rs):
    q, _ = np.linalg.qr(rs.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def lobes(rs):
    """Surface- and fiber-like lobes of several roughnesses along random axes, and a general
    anisotropic matrix (three distinct eigenvalues, random frame)."""
    out = [sggx.from_normal(rs.normal(size=3), a) for a in (0.15, 0.4, 0.9)]
    out += [sggx.from_tangent(rs.normal(size=3), a) for a in (0.15, 0.5)]
    R = rotation(rs)
    out.append(sggx.from_matrix(R @ np.diag([1.0, 0.3, 0.05]) @ R.T))
    return np.array(out)


def chi2_pvalue(S, m, frame, n_theta=16, n_phi=32, sub=12):
    """Pearson chi-square of samples m against D / integral D, binned in (cos theta, phi) of
    `frame` (a rotation, so no bin edge lines up with the lobe's axes). Expected counts
    integrate D on a sub x sub midpoint grid per bin; bins expecting < 5 are pooled."""
    u = m @ frame
    ct = np.clip(u[:, 2], -1, 1)
    ph = np.mod(np.arctan2(u[:, 1], u[:, 0]), 2 * np.pi)
    obs = np.histogram2d(ct, ph, bins=[n_theta, n_phi], range=[[-1, 1], [0, 2 * np.pi]])[0].ravel()
    ctg = -1 + (np.arange(n_theta * sub) + 0.5) * 2 / (n_theta * sub)
    phg = (np.arange(n_phi * sub) + 0.5) * 2 * np.pi / (n_phi * sub)
    C, P = np.meshgrid(ctg, phg, indexing="ij")
    st = np.sqrt(1 - C * C)
    w = np.stack([st * np.cos(P), st * np.sin(P), C], -1) @ frame.T
    dens = sggx.ndf(S, w).reshape(n_theta, sub, n_phi, sub).sum(axis=(1, 3)).ravel()
    exp = dens / dens.sum() * len(m)
    small = exp < 5
    o = np.append(obs[~small], obs[small].sum())
    e = np.append(exp[~small], exp[small].sum())
    if e[-1] == 0:
        o, e = o[:-1], e[:-1]
    chi2 = np.sum((o - e) ** 2 / e)
    return stats.chi2.sf(chi2, len(e) - 1)


def test01_builder_rounds_equal_scalar_sampler(rs):
    S = lobes(rs)
    key = rs.integers(0, 2**32, (len(S), 2), dtype=np.uint64).astype(np.uint32)
    a = lod.sample_ndf(S, 1000, key, "builder")
    b = lod.sample_ndf(S, 1000, key, "scalar")
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(np.linalg.norm(a, axis=-1), 1, atol=1e-6)


def test02_c_matches_numpy_reference(rs):
    """Same counters, same decisions: every sample agrees to float32 rounding, for lobes from
    isotropic to the sharpest the fit produces (eigenvalue ratio 1e-6) and a singular one."""
    S = np.concatenate([lobes(rs), [sggx.from_normal([0.3, -0.5, 0.8], 1e-3),
                                    sggx.from_tangent([0.2, 0.9, -0.1], 1e-3),
                                    [1.0, 0.0, 0.0, 0.0, 0.0, 0.0], [1.0, 1.0, 1.0, 0.0, 0.0, 0.0]]])
    S32 = S.astype(np.float32)
    key = rs.integers(0, 2**32, (len(S), 2), dtype=np.uint64).astype(np.uint32)
    c = lod.sample_ndf(S32, 2000, key)
    for i in range(len(S)):
        r = rlod.sample_ndf(S32[i], 2000, key[i])
        assert np.abs(c[i] - r).max() < 1e-5, i


@pytest.mark.parametrize("sampler", ["builder", "vndf"])
def test03_chi_square_against_ndf(rs, sampler):
    S = lobes(rs)
    key = rs.integers(0, 2**32, (len(S), 2), dtype=np.uint64).astype(np.uint32)
    m = lod.sample_ndf(S, 200_000, key, sampler).astype(np.float64)
    for i in range(len(S)):
        p = chi2_pvalue(S[i], m[i], rotation(rs))
        assert p > 1e-4, (i, p)


def test04_chi_square_has_power(rs):
    """The same test rejects a lobe 10% rougher, and the paper's sampler (wi uniform, then the
    VNDF), which is biased towards directions of small projected area."""
    S = sggx.from_normal(rs.normal(size=3), 0.3)
    frame = rotation(rs)
    m = lod.sample_ndf(sggx.from_normal(sggx.eigen(S)[1][0], 0.33), 200_000, [1, 2]).astype(np.float64)
    assert chi2_pvalue(S, m, frame) < 1e-6
    wi = rs.normal(size=(200_000, 3))
    m = sggx.sample_vndf(np.broadcast_to(S, (200_000, 6)), wi, rs.uniform(size=(200_000, 2)))
    assert chi2_pvalue(S, m, frame) < 1e-6
    assert chi2_pvalue(S, lod.sample_ndf(S, 200_000, [1, 2]).astype(np.float64), frame) > 1e-4


def test05_sign_symmetry_and_sharp_lobes(rs):
    """D(m) = D(-m): both hemispheres get half the samples; a sharp lobe's samples stay on its axis."""
    n = rs.normal(size=3)
    n /= np.linalg.norm(n)
    m = lod.sample_ndf(sggx.from_normal(n, 0.2), 100_000, [3, 4]).astype(np.float64)
    assert abs(np.mean(m @ n > 0) - 0.5) < 4 * 0.5 / np.sqrt(len(m))
    sharp = lod.sample_ndf(sggx.from_normal(n, 1e-3), 10_000, [5, 6]).astype(np.float64)
    assert np.min(np.abs(sharp @ n)) > 0.99


def test06_polynomial_sincos():
    """pv_lod_sincos_2pi (mirrored by the reference) against libm over all quadrants."""
    u = np.arange(1 << 16) / float(1 << 16)
    s, c = rlod.sincos_2pi(u)
    assert np.abs(s - np.sin(2 * np.pi * u)).max() < 2e-7
    assert np.abs(c - np.cos(2 * np.pi * u)).max() < 2e-7


def test07_bad_input():
    with pytest.raises(ValueError, match="sampler"):
        lod.sample_ndf([1, 1, 1, 0, 0, 0], 10, [0, 0], "uniform")
    with pytest.raises(ValueError, match="shape"):
        lod.sample_ndf(np.ones((2, 5)), 10, [0, 0])
    with pytest.raises(ValueError, match="NaN"):
        lod.sample_ndf([np.nan, 1, 1, 0, 0, 0], 10, [0, 0])
    with pytest.raises(ValueError, match="n must be"):
        lod.sample_ndf([1, 1, 1, 0, 0, 0], 0, [0, 0])


def test_sample_ndf_names_a_bad_key():
    for key in ((-1, 0), (2**32, 0), (0.5, 1)):
        with pytest.raises(ValueError, match="key must hold integers"):
            lod.sample_ndf([1, 1, 1, 0, 0, 0], 4, key)
