"""SGGX as written in the paper (Heitz et al. 2015), transcribed plainly in float64.

The oracle of ``pyvox.sggx`` and ``pv/sggx.h``, which restate these formulas in a
backward-stable form (Cholesky factors instead of ``det S`` and ``S^-1``); the tests
check that both forms give the same numbers on well-conditioned lobes. Loops over
elements are fine here: clarity over speed.
"""
import numpy as np

from ..sggx import _basis, from_matrix, to_matrix  # noqa: F401  (same frame as the header)

__all__ = ["projected_area", "ndf", "sample_vndf", "phase_specular", "fit"]


def projected_area(S, w):
    """``sigma(w) = sqrt(w^T S w)``; S (..., 6), w (..., 3) unit -> (...,) float64."""
    M = to_matrix(S)
    return np.sqrt(np.einsum("...i,...ij,...j->...", w, M, w))


def ndf(S, m):
    """``D(m) = 1 / (pi sqrt(det S) (m^T S^-1 m)^2)``; S (..., 6), m (..., 3) unit."""
    M = to_matrix(S)
    q = np.einsum("...i,...ij,...j->...", m, np.linalg.inv(M), m)
    return 1.0 / (np.pi * np.sqrt(np.linalg.det(M)) * q * q)


def sample_vndf(S, wi, u):
    """Heitz et al. 2015, Appendix (DESIGN.md §4), one element at a time.

    Parameters
    ----------
    S : (n, 6), wi : (n, 3) unit, u : (n, 2) in [0, 1)

    Returns
    -------
    (n, 3) float64
    """
    S, wi, u = (np.atleast_2d(np.asarray(a, dtype=np.float64)) for a in (S, wi, u))
    wk_all, wj_all = _basis(wi)
    out = np.empty((len(S), 3))
    for n in range(len(S)):
        M = to_matrix(S[n])
        wk, wj, w_i = wk_all[n], wj_all[n], wi[n]
        Skk, Sjj, Sii = wk @ M @ wk, wj @ M @ wj, w_i @ M @ w_i
        Skj, Ski, Sji = wk @ M @ wj, wk @ M @ w_i, wj @ M @ w_i
        tmp = np.sqrt(Sjj * Sii - Sji * Sji)
        Mk = np.array([np.sqrt(abs(np.linalg.det(M))) / tmp, 0.0, 0.0])
        Mj = np.array([-(Ski * Sji - Skj * Sii) / (np.sqrt(Sii) * tmp), tmp / np.sqrt(Sii), 0.0])
        Mi = np.array([Ski, Sji, Sii]) / np.sqrt(Sii)
        r, phi = np.sqrt(u[n, 0]), 2.0 * np.pi * u[n, 1]
        uu, vv = r * np.cos(phi), r * np.sin(phi)
        ww = np.sqrt(1.0 - uu * uu - vv * vv)
        m = uu * Mk + vv * Mj + ww * Mi
        m /= np.linalg.norm(m)
        out[n] = m[0] * wk + m[1] * wj + m[2] * w_i
    return out


def phase_specular(S, wi, wo):
    """``D(h) / (4 sigma(wi))``, ``h = (wi + wo) / |wi + wo|``."""
    h = wi + wo
    h = h / np.linalg.norm(h, axis=-1, keepdims=True)
    return ndf(S, h) / (4.0 * projected_area(S, wi))


def fit(d, eps=1e-3):
    """Paper §4.1 with pyvox's projected areas and clamp: one lobe from (n, 3) directions."""
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    M = d.T @ d / len(d)
    _, V = np.linalg.eigh(M)
    s = np.array([np.mean(np.abs(d @ V[:, k])) for k in range(3)])
    s = np.maximum(s, eps * s.max()) / s.max()
    return from_matrix(sum(s[k] ** 2 * np.outer(V[:, k], V[:, k]) for k in range(3)))
