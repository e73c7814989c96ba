"""SGGX microflake distributions in numpy (Heitz et al. 2015), the reference of ``pv/sggx.h``.

Every function here mirrors a function of the shared header ``clkernels/include/pv/sggx.h``
(used by the OpenCL kernels and the C extension) and is vectorized over leading axes.
``S`` is ``(..., 6)`` in the order ``[Sxx, Syy, Szz, Sxy, Sxz, Syz]``. Computation is in
float64; results agree with the float32 kernels within float32 tolerance.

Conventions: directions are axial (``D(m) == D(-m)``); in the phase functions ``wi`` and
``wo`` both point away from the scattering point.
"""
import numpy as np

from . import rng
from .constants import SGGX_EPS, SGGX_MIN_ROUGHNESS

__all__ = [
    "projected_area", "ndf", "sample_vndf", "sample_ndf", "phase_specular",
    "sample_phase_specular", "pdf_phase_specular", "phase_diffuse", "sample_phase_diffuse",
    "pdf_phase_diffuse", "phase_diffuse_quadrature", "from_normal",
    "from_tangent", "fit", "lobe_error", "encode8", "decode8", "decode8_raw", "eigen", "to_matrix", "from_matrix",
    "flake_area", "fiber_cross_section", "ndf_moment", "refit_exact", "carlson_rg", "NDF_ATTEMPTS",
]

NDF_ATTEMPTS = 64


# ---------------------------------------------------------------------------------------
# Validation and conversion
# ---------------------------------------------------------------------------------------

def _as_S(S, name="S"):
    S = np.asarray(S, dtype=np.float64)
    if S.ndim < 1 or S.shape[-1] != 6:
        raise ValueError("%s must have shape (..., 6) [Sxx, Syy, Szz, Sxy, Sxz, Syz], got %s"
                         % (name, S.shape))
    if not np.all(np.isfinite(S)):
        bad = np.argwhere(~np.isfinite(S).all(axis=-1))[0]
        raise ValueError("%s holds NaN or Inf at index %s" % (name, tuple(int(i) for i in bad)))
    return S


def _as_dir(v, name, unit=True):
    v = np.asarray(v, dtype=np.float64)
    if v.ndim < 1 or v.shape[-1] != 3:
        raise ValueError("%s must have shape (..., 3), got %s" % (name, v.shape))
    if not np.all(np.isfinite(v)):
        bad = np.argwhere(~np.isfinite(v).all(axis=-1))[0]
        raise ValueError("%s holds NaN or Inf at index %s" % (name, tuple(int(i) for i in bad)))
    if unit:
        n = np.linalg.norm(v, axis=-1, keepdims=True)
        if np.any(n <= 1e-30):
            bad = np.argwhere(n[..., 0] <= 1e-30)[0]
            raise ValueError("%s holds a zero vector at index %s" % (name, tuple(int(i) for i in bad)))
        v = v / n
    return v


def _as_u(u, k, name="u"):
    u = np.asarray(u, dtype=np.float64)
    if u.ndim < 1 or u.shape[-1] != k:
        raise ValueError("%s must have shape (..., %d), got %s" % (name, k, u.shape))
    if not np.all((u >= 0.0) & (u <= 1.0)):
        bad = np.argwhere(~((u >= 0.0) & (u <= 1.0)).all(axis=-1))[0]
        raise ValueError("%s must be in [0, 1] (no NaN); bad at index %s" % (name, tuple(int(i) for i in bad)))
    return u


def to_matrix(S):
    """(..., 6) to symmetric (..., 3, 3)."""
    S = np.asarray(S, dtype=np.float64)
    xx, yy, zz, xy, xz, yz = np.moveaxis(S, -1, 0)
    return np.stack([np.stack([xx, xy, xz], -1), np.stack([xy, yy, yz], -1),
                     np.stack([xz, yz, zz], -1)], -2)


def from_matrix(M):
    """Symmetric (..., 3, 3) to (..., 6)."""
    M = np.asarray(M, dtype=np.float64)
    return np.stack([M[..., 0, 0], M[..., 1, 1], M[..., 2, 2], M[..., 0, 1], M[..., 0, 2],
                     M[..., 1, 2]], -1)


def _quad(S, w):
    xx, yy, zz, xy, xz, yz = np.moveaxis(S, -1, 0)
    x, y, z = np.moveaxis(w, -1, 0)
    return x * x * xx + y * y * yy + z * z * zz + 2.0 * (x * y * xy + x * z * xz + y * z * yz)


def _mul(S, v):
    """``S v`` as ``pv_sggx_mul``."""
    xx, yy, zz, xy, xz, yz = np.moveaxis(S, -1, 0)
    x, y, z = np.moveaxis(v, -1, 0)
    return np.stack([xx * x + xy * y + xz * z, xy * x + yy * y + yz * z, xz * x + yz * y + zz * z], -1)


# Floor of a squared Cholesky pivot, as PV_SGGX_PIVOT_MIN.
_PIVOT_MIN = 1e-18


def _chol(S):
    """Lower Cholesky factor ``(l00, l10, l11, l20, l21, l22)`` of S, as ``pv_sggx_chol``."""
    xx, yy, zz, xy, xz, yz = np.moveaxis(S, -1, 0)
    l00 = np.sqrt(np.maximum(xx, _PIVOT_MIN))
    l10, l20 = xy / l00, xz / l00
    l11 = np.sqrt(np.maximum(yy - l10 * l10, _PIVOT_MIN))
    l21 = (yz - l20 * l10) / l11
    l22 = np.sqrt(np.maximum(zz - l20 * l20 - l21 * l21, _PIVOT_MIN))
    return l00, l10, l11, l20, l21, l22


def _basis(n):
    """Duff et al. 2017 orthonormal basis, as ``pv_basis3``."""
    x, y, z = np.moveaxis(n, -1, 0)
    sign = np.where(z >= 0.0, 1.0, -1.0)
    sign = np.where((z == 0.0) & np.signbit(z), -1.0, sign)
    a = -1.0 / (sign + z)
    b = x * y * a
    b1 = np.stack([1.0 + sign * x * x * a, sign * b, -sign * x], -1)
    b2 = np.stack([b, sign + y * y * a, -y], -1)
    return b1, b2


# ---------------------------------------------------------------------------------------
# Distribution
# ---------------------------------------------------------------------------------------

def projected_area(S, w):
    """Projected area ``sigma(w) = sqrt(w^T S w)``.

    Parameters
    ----------
    S : (..., 6) float
    w : (..., 3) float, unit (normalised here)

    Returns
    -------
    (...,) float64
    """
    S = _as_S(S)
    w = _as_dir(w, "w")
    return np.sqrt(np.maximum(_quad(S, w), 0.0))


def ndf(S, m):
    """The SGGX NDF ``D(m) = 1 / (pi sqrt(det S) (m^T S^-1 m)^2)``.

    ``D`` is not a unit pdf: ``integral <w, m>_+ D(m) dm = sigma(w)``.

    Parameters
    ----------
    S : (..., 6) float
    m : (..., 3) float, normalised here

    Returns
    -------
    (...,) float64
    """
    S = _as_S(S)
    m = _as_dir(m, "m")
    l00, l10, l11, l20, l21, l22 = _chol(S)
    x, y, z = np.moveaxis(m, -1, 0)
    y0 = x / l00
    y1 = (y - l10 * y0) / l11
    y2 = (z - l20 * y0 - l21 * y1) / l22
    q = y0 * y0 + y1 * y1 + y2 * y2
    with np.errstate(divide="ignore", over="ignore"):
        den = np.pi * (l00 * l11 * l22) * q * q
        return np.where((den > 0) & np.isfinite(den), 1.0 / np.where(den > 0, den, 1.0), 0.0)


def sample_vndf(S, wi, u):
    """Heitz's sampler of the visible NDF ``D_wi(m) = <wi, m>_+ D(m) / sigma(wi)``.

    Parameters
    ----------
    S : (..., 6) float
    wi : (..., 3) float, normalised here
    u : (..., 2) float in [0, 1)

    Returns
    -------
    m : (..., 3) float64, unit, with ``wi . m >= 0``
    """
    S = _as_S(S)
    wi = _as_dir(wi, "wi")
    u = _as_u(u, 2)
    return _vndf(S, wi, u[..., 0], u[..., 1])


def _vndf(S, wi, u1, u2):
    """Heitz's map through the Cholesky factor of S in the basis (wk, wj, wi), as the header."""
    r = np.sqrt(u1)
    phi = 2.0 * np.pi * u2
    uu, vv = r * np.cos(phi), r * np.sin(phi)
    ww = np.sqrt(np.maximum(1.0 - u1, 0.0))
    wk, wj = _basis(wi)
    Sk, Sj, Si = _mul(S, wk), _mul(S, wj), _mul(S, wi)
    dot = lambda a, b: np.sum(a * b, -1)
    l_ii = np.sqrt(np.maximum(dot(wi, Si), _PIVOT_MIN))
    l_ji, l_ki = dot(wj, Si) / l_ii, dot(wk, Si) / l_ii
    l_jj = np.sqrt(np.maximum(dot(wj, Sj) - l_ji * l_ji, _PIVOT_MIN))
    l_kj = (dot(wk, Sj) - l_ki * l_ji) / l_jj
    l_kk = np.sqrt(np.maximum(dot(wk, Sk) - l_ki * l_ki - l_kj * l_kj, 0.0))
    m = np.stack([uu * l_kk + vv * l_kj + ww * l_ki, vv * l_jj + ww * l_ji, ww * l_ii], -1)
    m /= np.linalg.norm(m, axis=-1, keepdims=True)
    return m[..., :1] * wk + m[..., 1:2] * wj + m[..., 2:3] * wi


def _sphere_uniform(u0, u1):
    z = 1.0 - 2.0 * u0
    r = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    phi = 2.0 * np.pi * u1
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], -1)


def _lambda_bound(S):
    """min(Gershgorin, Frobenius) bound of the largest eigenvalue, as ``pv_sggx_lambda_bound``."""
    A = np.abs(S)
    g = np.maximum(np.maximum(S[..., 0] + A[..., 3] + A[..., 4], S[..., 1] + A[..., 3] + A[..., 5]),
                   S[..., 2] + A[..., 4] + A[..., 5])
    f = np.sqrt(np.sum(S[..., :3] ** 2, -1) + 2.0 * np.sum(S[..., 3:] ** 2, -1))
    return np.minimum(g, f)


def sample_ndf(S, n, seed=0, lobe=None):
    """Exact samples of the whole-sphere NDF, density ``D(m) / integral D``.

    ``wi`` is drawn with density proportional to ``sigma(wi)`` (uniform directions
    accepted with probability ``p = sigma(wi) / sqrt(bound)``), then ``m ~ D_wi``; the
    marginal of ``m`` is then proportional to ``D``. Streams as ``pv_sggx_sample_ndf``: key
    ``(seed, lobe)``; attempt ``a`` of sample ``j`` uses the uniforms ``(x, y, z, w)`` of
    counter ``(j, a, 0)``: ``x, y`` give ``wi``, ``z < p`` accepts, and the VNDF takes
    ``(z / p, w)`` (uniform given acceptance).

    Parameters
    ----------
    S : (6,) or (L, 6) float
    n : int, samples per lobe
    seed : int, uint32
    lobe : (L,) uint32, optional, lobe ids for the key (default ``arange(L)``)

    Returns
    -------
    (n, 3) or (L, n, 3) float64
    """
    S = _as_S(S)
    single = S.ndim == 1
    S = S.reshape(-1, 6)
    L = S.shape[0]
    lobe = np.arange(L, dtype=np.uint32) if lobe is None else np.asarray(lobe, dtype=np.uint32)
    if lobe.shape != (L,):
        raise ValueError("lobe must have shape (%d,), got %s" % (L, lobe.shape))
    n = int(n)
    if n < 0:
        raise ValueError("n must be >= 0, got %d" % n)
    Sb = np.broadcast_to(S[:, None, :], (L, n, 6))
    k0 = np.uint32(seed)
    k1 = np.broadcast_to(lobe[:, None], (L, n))
    j = np.broadcast_to(np.arange(n, dtype=np.uint32)[None, :], (L, n))
    bound = np.broadcast_to(np.maximum(_lambda_bound(S), 1e-30)[:, None], (L, n))
    wi = np.zeros((L, n, 3))
    u = np.zeros((L, n, 2))
    todo = np.ones((L, n), dtype=bool)
    for a in range(NDF_ATTEMPTS):
        idx = np.nonzero(todo)
        if idx[0].size == 0:
            break
        r = rng.rand4(k0, k1[idx], j[idx], np.uint32(a), np.uint32(0)).astype(np.float64)
        w = _sphere_uniform(r[:, 0], r[:, 1])
        s2 = _quad(Sb[idx], w)
        acc = r[:, 2] * r[:, 2] * bound[idx] < s2
        take = acc | (a == NDF_ATTEMPTS - 1)
        sel = tuple(i[take] for i in idx)
        wi[sel] = w[take]
        with np.errstate(divide="ignore", invalid="ignore"):
            u1 = np.where(acc, r[:, 2] * np.sqrt(bound[idx] / s2), r[:, 2])
        u[sel] = np.stack([u1, r[:, 3]], -1)[take]
        todo[sel] = False
    m = _vndf(Sb, wi, u[..., 0], u[..., 1])
    return m[0] if single else m


# ---------------------------------------------------------------------------------------
# Phase functions
# ---------------------------------------------------------------------------------------

def phase_specular(S, wi, wo):
    """Specular microflake phase ``f = D(h) / (4 sigma(wi))``, ``h = normalize(wi + wo)``.

    It is also the pdf of :func:`sample_phase_specular`. ``wi`` and ``wo`` both point
    away from the scattering point; ``wo == -wi`` (no half vector) gives 0.

    Parameters
    ----------
    S : (..., 6) float
    wi, wo : (..., 3) float, normalised here

    Returns
    -------
    (...,) float64, per steradian
    """
    S = _as_S(S)
    wi = _as_dir(wi, "wi")
    wo = _as_dir(wo, "wo")
    h = wi + wo
    l = np.linalg.norm(h, axis=-1, keepdims=True)
    ok = (l[..., 0] > 1e-6)
    h = np.where(ok[..., None], h / np.where(l > 0, l, 1.0), np.array([0.0, 0.0, 1.0]))
    sig = np.sqrt(np.maximum(_quad(S, wi), 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        f = ndf(S, h) / (4.0 * sig)
    return np.where(ok & (sig > 0), f, 0.0)


def pdf_phase_specular(S, wi, wo):
    """Pdf of :func:`sample_phase_specular`, per steradian: the phase itself.

    The sampler is exact: ``m ~ D_wi`` reflected has density ``D_wi(h) / (4 <wo, h>)``,
    which is ``D(h) / (4 sigma(wi))`` since ``<wi, h> = <wo, h>``.

    Parameters
    ----------
    S : (..., 6) float
    wi, wo : (..., 3) float, normalised here

    Returns
    -------
    (...,) float64
    """
    return phase_specular(S, wi, wo)


def sample_phase_specular(S, wi, u):
    """Sample ``wo`` from the specular phase: reflect ``wi`` about ``m ~ D_wi``.

    Parameters
    ----------
    S : (..., 6) float
    wi : (..., 3) float, normalised here
    u : (..., 2) float in [0, 1)

    Returns
    -------
    wo : (..., 3) float64, unit
    """
    S = _as_S(S)
    wi = _as_dir(wi, "wi")
    u = _as_u(u, 2)
    m = _vndf(S, wi, u[..., 0], u[..., 1])
    wo = 2.0 * np.sum(wi * m, -1, keepdims=True) * m - wi
    return wo / np.linalg.norm(wo, axis=-1, keepdims=True)


def _cosine_about(n, u1, u2):
    r = np.sqrt(u1)
    phi = 2.0 * np.pi * u2
    x, y, z = r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(1.0 - u1, 0.0))
    b1, b2 = _basis(n)
    return x[..., None] * b1 + y[..., None] * b2 + z[..., None] * n


def phase_diffuse(S, wi, wo, u):
    """One-sample unbiased estimate of the diffuse microflake phase.

    ``f(wi, wo) = (1/pi) integral <wo, m>_+ D_wi(m) dm``; with ``m ~ D_wi(u)`` the estimate
    is ``<wo, m>_+ / pi`` (Heitz et al. 2015). Average over ``u`` for the value, or use
    :func:`phase_diffuse_quadrature`.

    Parameters
    ----------
    S : (..., 6) float
    wi, wo : (..., 3) float, normalised here
    u : (..., 2) float in [0, 1)

    Returns
    -------
    (...,) float64, per steradian
    """
    S = _as_S(S)
    wi = _as_dir(wi, "wi")
    wo = _as_dir(wo, "wo")
    u = _as_u(u, 2)
    m = _vndf(S, wi, u[..., 0], u[..., 1])
    return np.maximum(np.sum(wo * m, -1), 0.0) / np.pi


def pdf_phase_diffuse(S, wi, wo, u):
    """Pdf of :func:`sample_phase_diffuse`: the phase itself, so the same one-sample
    unbiased estimate as :func:`phase_diffuse` (``pv_sggx_diffuse_pdf``). For its value
    use :func:`phase_diffuse_quadrature`.

    Returns
    -------
    (...,) float64
    """
    return phase_diffuse(S, wi, wo, u)


def phase_diffuse_quadrature(S, wi, wo, k=64):
    """The diffuse microflake phase's value, deterministically.

    ``f(wi, wo) = (1/pi) integral <wo, m>_+ D_wi(m) dm`` by the midpoint rule over a
    ``k x k`` grid of the VNDF sampler's unit square (the map pushes the square's
    uniform measure onto ``D_wi``), so the error falls like ``1 / k^2`` away from the
    kink of ``<wo, m>_+`` (measured: the integral over ``wo`` is within 2e-3 of 1 at
    k = 48 for roughness 0.01..1).

    Parameters
    ----------
    S : (6,) float, one lobe
    wi : (3,) float, normalised here
    wo : (n, 3) float, normalised here
    k : int >= 1

    Returns
    -------
    (n,) float64
    """
    S = _as_S(S)
    wi = _as_dir(wi, "wi")
    wo = _as_dir(wo, "wo")
    if S.shape != (6,) or wi.shape != (3,) or wo.ndim != 2:
        raise ValueError("phase_diffuse_quadrature takes one lobe (6,), one wi (3,) and wo (n, 3)")
    k = int(k)
    if k < 1:
        raise ValueError("k must be >= 1, got %d" % k)
    g = (np.arange(k) + 0.5) / k
    u1, u2 = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
    m = _vndf(np.broadcast_to(S, (k * k, 6)), np.broadcast_to(wi, (k * k, 3)), u1, u2)
    out = np.empty(len(wo))
    step = max(1, (1 << 22) // (k * k))
    for i in range(0, len(wo), step):
        out[i:i + step] = np.maximum(wo[i:i + step] @ m.T, 0.0).mean(1) / np.pi
    return out


def sample_phase_diffuse(S, wi, u):
    """Sample ``wo``: ``m ~ D_wi`` from ``u[..., :2]``, then cosine about ``m`` from ``u[..., 2:]``.

    Parameters
    ----------
    S : (..., 6) float
    wi : (..., 3) float, normalised here
    u : (..., 4) float in [0, 1)

    Returns
    -------
    wo : (..., 3) float64, unit
    """
    S = _as_S(S)
    wi = _as_dir(wi, "wi")
    u = _as_u(u, 4)
    m = _vndf(S, wi, u[..., 0], u[..., 1])
    return _cosine_about(m, u[..., 2], u[..., 3])


# ---------------------------------------------------------------------------------------
# Construction, fitting, storage
# ---------------------------------------------------------------------------------------

def _roughness(a):
    a = np.asarray(a, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError("roughness holds NaN or Inf")
    if np.any(a < 0):
        raise ValueError("roughness must be >= 0, got %g" % float(np.min(a)))
    return np.clip(a, SGGX_MIN_ROUGHNESS, 1.0)


def from_normal(n, roughness):
    """Surface-like lobe ``S = a^2 I + (1 - a^2) n n^T``.

    Parameters
    ----------
    n : (..., 3) float, normals (normalised here; zero vectors raise ValueError)
    roughness : (...) float >= 0, clamped to ``[SGGX_MIN_ROUGHNESS, 1]`` (1e-3: smaller
        values make the lobe indefinite once stored in float32)

    Returns
    -------
    (..., 6) float64
    """
    n = _as_dir(n, "n")
    a2 = _roughness(roughness)[..., None] ** 2
    k = 1.0 - a2
    x, y, z = np.moveaxis(n, -1, 0)
    eye = np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])
    nn = np.stack([x * x, y * y, z * z, x * y, x * z, y * z], -1)
    return a2 * eye + k * nn


def from_tangent(t, roughness):
    """Fiber-like lobe ``S = I - (1 - a^2) t t^T``.

    Parameters
    ----------
    t : (..., 3) float, tangents (normalised here; zero vectors raise ValueError)
    roughness : (...) float >= 0, clamped to ``[SGGX_MIN_ROUGHNESS, 1]``

    Returns
    -------
    (..., 6) float64
    """
    t = _as_dir(t, "t")
    k = 1.0 - _roughness(roughness)[..., None] ** 2
    x, y, z = np.moveaxis(t, -1, 0)
    eye = np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])
    tt = np.stack([x * x, y * y, z * z, x * y, x * z, y * z], -1)
    return eye - k * tt


def eigen(S):
    """Eigen-decomposition of symmetric S.

    Returns
    -------
    lam : (..., 3) float64, descending
    vec : (..., 3, 3) float64, ``vec[..., k, :]`` is the unit eigenvector of ``lam[..., k]``
    """
    S = _as_S(S)
    lam, V = np.linalg.eigh(to_matrix(S))
    return lam[..., ::-1], np.swapaxes(V, -1, -2)[..., ::-1, :]


def carlson_rg(x, y, z, steps=6):
    """Carlson's symmetric elliptic integral ``R_G(x, y, z)`` for x, y, z >= 0 (not all 0),
    ``(1 / 4 pi) integral over the sphere of sqrt(x w_x^2 + y w_y^2 + z w_z^2)`` (DLMF 19.16.3).

    ``2 R_G = z R_F - (x - z)(y - z) R_D / 3 + sqrt(x y / z)`` (DLMF 19.21.10) with z the
    middle value, so no term is negative; R_F and R_D by Carlson's duplication (1995), a
    fixed ``steps`` (each divides the arguments' spread by 4 and the series' error goes as
    the spread to the sixth: 4 steps leave 3e-12, 5 and more ~1e-15 on eigenvalues of
    random matrices). Agrees with ``scipy.special.elliprg`` to ~1e-15 (tested).
    """
    v = np.sort(np.stack(np.broadcast_arrays(*(np.asarray(t, np.float64) for t in (x, y, z))), -1), axis=-1)
    lo, mid, hi = v[..., 0], v[..., 1], v[..., 2]
    # a middle value of 0 means two zero arguments: R_G(0, 0, h) = sqrt(h) / 2
    zero = mid <= 0
    m = np.where(zero, 1.0, mid)
    rf, rd = _carlson_rf_rd(lo, hi, m, steps)
    rg = 0.5 * (m * rf - (lo - m) * (hi - m) * rd / 3.0 + np.sqrt(lo * hi / m))
    return np.where(zero, 0.5 * np.sqrt(hi), rg)


def _carlson_rf_rd(x, y, z, steps):
    """``R_F(x, y, z)`` and ``R_D(x, y, z)`` (z > 0) by the duplication theorem, for
    :func:`carlson_rg`: with its 6 steps R_F alone is only good to ~3e-11 at spreads like
    (0, 1, 1e-12) (review helper-26), which R_G's form (m R_F with m the middle value)
    does not feel; give it more steps before using it on its own."""
    x, y, z = (np.array(t, np.float64, copy=True) for t in np.broadcast_arrays(x, y, z))
    acc = np.zeros_like(z)
    fac = 1.0
    for _ in range(steps):
        sx, sy, sz = np.sqrt(x), np.sqrt(y), np.sqrt(z)
        lam = sx * sy + sy * sz + sz * sx
        acc += fac / (sz * (z + lam))
        fac *= 0.25
        x, y, z = 0.25 * (x + lam), 0.25 * (y + lam), 0.25 * (z + lam)
    a = (x + y + z) / 3.0
    X, Y = 1.0 - x / a, 1.0 - y / a
    Z = -(X + Y)
    e2, e3 = X * Y - Z * Z, X * Y * Z
    rf = (1.0 - e2 / 10.0 + e3 / 14.0 + e2 * e2 / 24.0 - 3.0 * e2 * e3 / 44.0) / np.sqrt(a)
    a = (x + y + 3.0 * z) / 5.0
    X, Y = 1.0 - x / a, 1.0 - y / a
    Z = -(X + Y) / 3.0
    xy, zz = X * Y, Z * Z
    e2 = xy - 6.0 * zz
    e3 = (3.0 * xy - 8.0 * zz) * Z
    e4 = 3.0 * (xy - zz) * zz
    e5 = xy * zz * Z
    rd = 3.0 * acc + fac * a ** -1.5 * (1.0 - 3.0 * e2 / 14.0 + e3 / 6.0 + 9.0 * e2 * e2 / 88.0 - 3.0 * e4 / 22.0
                                        - 9.0 * e2 * e3 / 52.0 + 3.0 * e5 / 26.0)
    return rf, rd


def flake_area(S=None, lam=None):
    """Total flake area of the lobe, ``integral D(m) dm = (1 / pi) integral sigma(w) dw
    = 4 R_G(lambda_1, lambda_2, lambda_3)`` (Cauchy's formula: the mean projected area of
    a convex body is a quarter of its area; ``lambda`` are the eigenvalues of S).

    D is not a unit density (DESIGN §4): a lobe's ``sigma(w) / flake_area`` is the
    projected area per unit flake area, which is what a mixture of lobes holding given
    amounts of flakes needs (the paper, §4.2, calls this normalization non-closed; Carlson's
    R_G is it). Scale: ``flake_area(c S) = sqrt(c) flake_area(S)``. Values at largest
    eigenvalue 1: a flat lobe (1, 0, 0) 2, a fiber's flakes (1, 1, 0) pi, isotropic 4.

    Parameters
    ----------
    S : (..., 6) float, or
    lam : (..., 3) float, its eigenvalues (clamped at 0)

    Returns
    -------
    (...,) float64
    """
    if lam is None:
        lam = np.linalg.eigvalsh(to_matrix(_as_S(S)))
    lam = np.maximum(np.asarray(lam, np.float64), 0.0)
    return 4.0 * carlson_rg(lam[..., 0], lam[..., 1], lam[..., 2])


def fiber_cross_section(S, w):
    """Mean cross-section of the fibers of tangent lobe S seen from ``w``: ``E|sin(w, t)|``
    over tangents ``t ~ D_S / flake_area(S)``, the length of fiber a ray across ``w`` meets
    per unit of fiber length and radius.

    Closed form: with ``t = L u / |L u|`` (``S = L L^T``, u uniform on the sphere) the
    density of t is ``D / flake_area``-weighted by ``|L u|``, so
    ``E|sin(w, t)| = E_u|w x L u| / E_u|L u| = R_G(mu_1, mu_2, 0) / R_G(lambda)`` with
    ``lambda`` the eigenvalues of S and ``mu`` those of ``P S P``, ``P = I - w w^T`` (S
    restricted to the plane across w; review helper-26). A single tangent gives ``|sin|``,
    the isotropic lobe ``pi / 4`` whatever ``w``. The C tracer draws the fiber phase's lobe
    with ``flake_area(S) E|sin|`` (``pv_fiber_cross``: R_G(mu_1, mu_2, 0) by Ramanujan-Cantrell, within 1.45e-5).

    Parameters
    ----------
    S : (..., 6) float
    w : (..., 3) float, unit direction

    Returns
    -------
    (...,) float64 in [0, 1]; 0 for a zero lobe
    """
    S = _as_S(S)
    w = _as_dir(w, "w")
    M = to_matrix(S)
    P = np.eye(3) - w[..., :, None] * w[..., None, :]
    mu = np.maximum(np.linalg.eigvalsh(P @ M @ P), 0.0)
    den = flake_area(S) / 4.0  # R_G(lambda)
    num = carlson_rg(mu[..., 1], mu[..., 2], np.zeros_like(mu[..., 0]))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)


def ndf_moment(S):
    """Exact second moment ``E[m m^T]`` of the lobe's normalised NDF (``m ~ D / flake_area``).

    With ``m = L u / |L u|`` (``S = L L^T``, u uniform on the sphere) ``E[f(m)] =
    E_u[|L u| f(m)] / E_u|L u|``. In the eigenbasis of S the moment is then diagonal with
    ``c_i = lambda_i E_u[u_i^2 / |L u|] / R_G(lambda) = 2 lambda_i dR_G / dlambda_i / R_G``,
    and ``dR_G(x, y, z) / dz = (R_F(x, y, z) - z R_D(x, y, z) / 3) / 4`` (tested against a
    difference quotient of scipy's R_G). The trace is 1. This is what the sample moment of
    :func:`fit` tends to, so a refit of several lobes needs no samples
    (:func:`refit_exact`).

    Parameters
    ----------
    S : (..., 6) float

    Returns
    -------
    (..., 3, 3) float64; ``e e^T`` for a rank-1 lobe ``e e^T``
    """
    S = _as_S(S)
    lam, V = np.linalg.eigh(to_matrix(S))  # ascending
    lam = np.maximum(lam, 0.0)
    rank1 = lam[..., 1] <= 0
    c = np.zeros(lam.shape)
    for i in range(3):
        x, y, z = lam[..., (i + 1) % 3], lam[..., (i + 2) % 3], lam[..., i]
        ok = (z > 0) & ~rank1
        zs = np.where(ok, z, 1.0)
        xs, ys = np.where(ok, x, 1.0), np.where(ok, y, 1.0)
        rf, rd = _carlson_rf_rd(xs, ys, zs, 8)
        c[..., i] = np.where(ok, z * (rf - z * rd / 3.0), 0.0)
    c[rank1] = [0.0, 0.0, 1.0]
    c = c / c.sum(-1, keepdims=True)
    return np.einsum("...ik,...k,...jk->...ij", V, c, V)


def refit_exact(lobes, weights=None):
    """:func:`fit` of a weighted mixture of lobes in closed form: what the fit of their pooled
    NDF samples tends to as the samples grow, with no samples.

    ``M = sum w_i E_i[m m^T]`` (:func:`ndf_moment`), its eigenvectors ``e_k``, and the mean
    ``|e_k . m|`` of each lobe, ``2 sigma_i(e_k) / flake_area_i``: ``s_k = sum w_i sigma_i(e_k)
    / R_G(lambda_i)``, then ``S = sum s_k^2 e_k e_k^T`` as :func:`fit`. The LoD builder's
    ``closed`` distance merges lobes with it (``refit_exact`` in ``bindings/lod_voxel.c``);
    :func:`pyvox.export.mitsuba` writes it for a voxel of several lobes.

    Parameters
    ----------
    lobes : (..., n, 6) float, n >= 1 (a batch of mixtures: leading axes)
    weights : (..., n) float >= 0, optional (equal); a mixture whose weights are all 0 gives
        the isotropic lobe, as :func:`from_axes` does for no area

    Returns
    -------
    (..., 6) float64
    """
    S = _as_S(lobes)
    if S.ndim < 2 or S.shape[-2] == 0:
        raise ValueError("lobes must have shape (..., n, 6) with n >= 1, got %s" % (S.shape,))
    w = np.ones(S.shape[:-1]) if weights is None else np.asarray(weights, np.float64)
    if w.shape != S.shape[:-1] or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError("weights must be %s finite and >= 0, got shape %s" % (S.shape[:-1], w.shape))
    batch, n = S.shape[:-2], S.shape[-2]
    S = S.reshape(-1, n, 6)
    w = w.reshape(-1, n)
    M = np.einsum("bn,bnij->bij", w, ndf_moment(S))
    _, V = np.linalg.eigh(M)
    vec = canonical_axes(M, np.swapaxes(V, -1, -2)[:, ::-1, :])  # ties: one basis, as fit
    rg = flake_area(S) / 4.0  # R_G(lambda)
    keep = rg > 0
    sig = projected_area(S[:, :, None, :], vec[:, None, :, :])  # (b, n, 3)
    coef = np.where(keep, w / np.where(keep, rg, 1.0), 0.0)
    s = np.einsum("bn,bnk->bk", coef, sig)
    return from_axes(vec, s).reshape(batch + (6,))


def from_axes(vec, s, eps=SGGX_EPS):
    """``S = sum_k s_k^2 e_k e_k^T`` with ``s_k >= eps * max s``, largest eigenvalue 1.

    Parameters
    ----------
    vec : (..., 3, 3) rows are the axes ``e_k``
    s : (..., 3) projected areas (any positive scale)
    """
    s = np.asarray(s, dtype=np.float64)
    smax = np.max(s, axis=-1, keepdims=True)
    ok = smax[..., 0] > 0
    smax = np.where(smax > 0, smax, 1.0)
    s = np.maximum(s, eps * smax) / smax
    M = np.einsum("...k,...ki,...kj->...ij", s * s, vec, vec)
    out = from_matrix(M)
    return np.where(ok[..., None], out, np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0]))


def lobe_error(S_true, S_est, gap=1e-3):
    """How far a lobe is from another: principal axes and projected-area ratios.

    Parameters
    ----------
    S_true, S_est : (6,) float
    gap : float, eigenvalues of ``S_true`` closer than this are one (degenerate) axis,
        whose direction is not compared (a surface or fiber lobe has one distinct axis)

    Returns
    -------
    axis_deg : float, largest angle (degrees) between a distinct principal axis of
        ``S_true`` and the same-rank axis of ``S_est``
    area_ratio : float, largest relative error of ``sigma(e_k) / sigma(e_0)`` over the
        principal axes ``e_k`` of ``S_true``
    """
    lam, vec = eigen(S_true)
    _, vf = eigen(S_est)
    distinct = [k for k in range(3) if all(abs(lam[k] - lam[j]) > gap for j in range(3) if j != k)]
    ang = max((float(np.degrees(np.arccos(min(1.0, abs(float(vec[k] @ vf[k])))))) for k in distinct),
              default=0.0)
    ratio_true = projected_area(S_true, vec) / projected_area(S_true, vec[0])
    ratio_est = projected_area(S_est, vec) / projected_area(S_est, vec[0])
    return ang, float(np.max(np.abs(ratio_est / ratio_true - 1.0)))


#: Eigenvalues of a fit's second moment closer than ``FIT_TIE max + FIT_TIE_ABS tr`` are
#: one (clkernels/include/pv/sggx.h PV_FIT_TIE, PV_FIT_TIE_ABS; see :func:`canonical_axes`).
FIT_TIE = 1e-3
FIT_TIE_ABS = 1e-6


def canonical_axes(M, vec):
    """The fit's axes where the second moment does not fix them (pv/sggx.h ``pv_fit_canon``).

    The projected areas ``s_k = sum w |e_k . d|`` depend on which eigenbasis of ``M`` is
    taken where ``M`` has a repeated eigenvalue (a box's corner voxel, ``M = I / 3``: the
    identity in the axes' basis, ``diag(0.5, 1, 1)`` in one turned 45 degrees), and
    rounding alone would pick it. Where two eigenvalues are tied (``|l_i - l_j| <= FIT_TIE
    max(l_i, l_j) + FIT_TIE_ABS tr M``) the basis is one that depends on the tied space
    alone, the same on every device: all three tied, the coordinate axes; one pair tied
    (the closer pair where two are), the untied eigenvector ``x``, ``u = x x a / |x x a|``
    and ``v = x x u`` with ``a`` the x axis, or the y axis where ``|x_x| > 0.9``. Elsewhere
    the eigenvectors are kept.

    Parameters
    ----------
    M : (k, 3, 3) float64 second moments (any positive scale)
    vec : (k, 3, 3) float64 unit eigenvectors, one a row

    Returns
    -------
    (k, 3, 3) float64 axes, one a row
    """
    vec = np.array(vec, dtype=np.float64)
    lam = np.einsum("kri,kij,krj->kr", vec, M, vec)
    ta = FIT_TIE_ABS * np.trace(M, axis1=1, axis2=2)

    def tied(a, b):
        return np.abs(a - b) <= FIT_TIE * np.maximum(a, b) + ta

    l0, l1, l2 = lam[:, 0], lam[:, 1], lam[:, 2]
    t01, t02, t12 = tied(l0, l1), tied(l0, l2), tied(l1, l2)
    big = np.inf
    g01 = np.where(t01, np.abs(l0 - l1), big)
    g02 = np.where(t02, np.abs(l0 - l2), big)
    g12 = np.where(t12, np.abs(l1 - l2), big)
    pair = (t01 | t02 | t12) & ~(t01 & t02 & t12)
    untied = np.where((g01 <= g02) & (g01 <= g12), 2, np.where(g02 <= g12, 1, 0))
    x = vec[np.arange(len(vec)), untied]
    a = np.where((np.abs(x[:, 0]) <= 0.9)[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    u = np.cross(x, a)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(x, u)
    out = vec.copy()
    out[pair] = np.stack([x, u, v], 1)[pair]
    out[t01 & t02 & t12] = np.eye(3)
    return out


def moment_axes(d, w, seg, k):
    """Per-segment second moments of unit directions and their principal axes (the first
    half of :func:`fit`; tied eigenvalues take :func:`canonical_axes`).

    Parameters
    ----------
    d : (n, 3) float64 unit directions, w : (n,) float64 weights, seg : (n,) int segment of
    each direction, k : number of segments

    Returns
    -------
    dd : (n, 6) ``d d^T`` of each direction in SGGX order, vec : (k, 3, 3) float64 axes
    (rows, largest eigenvalue first), wsum : (k,) float64 weight of each segment
    """
    dd = np.stack([d[:, 0] ** 2, d[:, 1] ** 2, d[:, 2] ** 2, d[:, 0] * d[:, 1], d[:, 0] * d[:, 2],
                   d[:, 1] * d[:, 2]], -1)
    M = np.zeros((k, 6))
    np.add.at(M, seg, w[:, None] * dd)
    wsum = np.zeros(k)
    np.add.at(wsum, seg, w)
    Mm = to_matrix(M / np.where(wsum > 0, wsum, 1.0)[:, None])
    _, vec = np.linalg.eigh(Mm)
    return dd, canonical_axes(Mm, np.swapaxes(vec, -1, -2)[:, ::-1, :]), wsum


def fit(directions, weights=None, kind="normals", offsets=None):
    """Fit one SGGX lobe to orientation samples (paper §3.4, §4.1).

    ``M = sum w d d^T / sum w`` (sign-invariant), its eigenvectors ``e_k``, projected areas
    ``s_k = sum w |e_k . d| / sum w``, ``S = sum s_k^2 e_k e_k^T`` clamped at
    ``s_k >= 1e-3 max s`` and normalised to a largest eigenvalue of 1. ``kind`` names what
    the directions are; the rule is the same for both, because the lobe stores the axial
    distribution of the directions themselves (normals for surfaces, tangents for fibers),
    which is what sampling the lobe must return.

    Why tangents are fitted as directions. The paper stores tangent distributions (§4),
    the fiber phase of the renderer draws a tangent from the lobe and scatters off that
    fiber, and SGGX-H re-fits pooled lobe samples, so the lobe must reproduce the tangent
    distribution; with ``d ~ D`` the rule is exact in expectation (``E |e . d| = 2
    sigma(e) / integral D``, so ``s_k`` is proportional to ``sigma(e_k)``). The
    alternative, the fibers' microflake lobe (``s_k = mean sqrt(1 - (e_k . t)^2)``, the
    form of :func:`from_tangent`), spreads the tangent into the band of its normals: the
    tangent itself can then no longer be sampled, and the round trip of SGGX-H is lost.
    A fiber-like microflake lobe for SGGX shading is ``from_tangent`` of a sampled tangent.

    Parameters
    ----------
    directions : (n, 3) float, any non-zero length (normalised here)
    weights : (n,) float >= 0, optional
    kind : {"normals", "tangents"}
    offsets : (k+1,) int, optional; fit each segment ``directions[offsets[i]:offsets[i+1]]``

    Returns
    -------
    (6,) float64, or (k, 6) with ``offsets``
    """
    if kind not in ("normals", "tangents"):
        raise ValueError("kind must be 'normals' or 'tangents', got %r" % (kind,))
    d = _as_dir(directions, "directions")
    if d.ndim != 2:
        raise ValueError("directions must have shape (n, 3), got %s" % (d.shape,))
    n = d.shape[0]
    if weights is None:
        w = np.ones(n)
    else:
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (n,):
            raise ValueError("weights must have shape (%d,), got %s" % (n, w.shape))
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError("weights must be finite and >= 0")
    if offsets is None:
        if n == 0:
            raise ValueError("fit needs at least one direction")
        offsets = np.array([0, n])
        single = True
    else:
        offsets = np.asarray(offsets, dtype=np.int64)
        if offsets.ndim != 1 or offsets.size < 1 or offsets[0] != 0 or offsets[-1] != n or np.any(np.diff(offsets) < 0):
            raise ValueError("offsets must be non-decreasing, start at 0 and end at %d" % n)
        single = False
    seg = np.repeat(np.arange(offsets.size - 1), np.diff(offsets))
    k = offsets.size - 1
    _, vec, wsum = moment_axes(d, w, seg, k)
    s = np.zeros((k, 3))
    np.add.at(s, seg, w[:, None] * np.abs(np.einsum("nki,ni->nk", vec[seg], d)))
    S = from_axes(vec, s)
    S[wsum <= 0] = [1.0, 1.0, 1.0, 0.0, 0.0, 0.0]
    return S[0] if single else S


def encode8(S):
    """Paper eq. 17: ``sigma_a = sqrt(S_aa)``, ``r_ab = S_ab / sqrt(S_aa S_bb)``, a byte each.

    ``S`` must be normalised (largest eigenvalue 1, as every pyvox lobe is).

    Error bound. Rounding ``sigma`` to a step of 1/255 moves it by at most
    ``delta = 1/510`` and ``r`` by at most 1/255, so the raw decoded matrix (before the
    repair of :func:`decode8`) has entry errors at most ``2 delta + delta^2 = 0.00393``
    on the diagonal and ``(1/255)(1 + delta)^2 + 2 delta + delta^2 = 0.00787`` off it;
    its spectral error is then ``||E||_2 <= ||E||_F <= 0.0205``. The repair (eigenvalues
    clamped at 1e-6 of the largest, then scaled to a largest eigenvalue of 1) adds at
    most twice that, so ``||decode8(encode8(S)) - S||_2 <= 3.02 ||E||_2 + 1e-6 <= 0.062``.
    (Measured over 2e4 random lobes: entry error 0.0081, spectral 0.0088.) The bound is
    absolute: a lobe sharper than about roughness 0.06 (eigenvalues below 0.004) loses
    its small eigenvalues to rounding.

    Parameters
    ----------
    S : (..., 6) float, normalised

    Returns
    -------
    (..., 6) uint8 ``[sx, sy, sz, rxy, rxz, ryz]``
    """
    S = _as_S(S)
    s = np.sqrt(np.clip(S[..., :3], 0.0, 1.0))
    sx, sy, sz = s[..., 0], s[..., 1], s[..., 2]
    den = np.stack([sx * sy, sx * sz, sy * sz], -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(den > 0, S[..., 3:] / den, 0.0)
    q = lambda x: np.clip(np.floor(x * 255.0 + 0.5), 0, 255).astype(np.uint8)
    return np.concatenate([q(s), q(0.5 * (np.clip(r, -1.0, 1.0) + 1.0))], -1)


def decode8_raw(b):
    """The matrix the bytes of :func:`encode8` spell, before any repair (may be indefinite).

    Parameters
    ----------
    b : (..., 6) uint8

    Returns
    -------
    (..., 6) float64
    """
    b = np.asarray(b)
    if b.ndim < 1 or b.shape[-1] != 6:
        raise ValueError("b must have shape (..., 6), got %s" % (b.shape,))
    b = b.astype(np.float64)
    s = b[..., :3] / 255.0
    r = b[..., 3:] / 127.5 - 1.0
    sx, sy, sz = s[..., 0], s[..., 1], s[..., 2]
    return np.stack([sx * sx, sy * sy, sz * sz, r[..., 0] * sx * sy, r[..., 1] * sx * sz,
                     r[..., 2] * sy * sz], -1)


def decode8(b):
    """Inverse of :func:`encode8`, repaired to be positive definite and normalised.

    The raw matrix's eigenvalues are clamped at ``1e-6`` of the largest (the clamp of
    :func:`fit`) and scaled so the largest is 1; see :func:`encode8` for the error bound.

    Parameters
    ----------
    b : (..., 6) uint8

    Returns
    -------
    (..., 6) float64
    """
    lam, V = np.linalg.eigh(to_matrix(decode8_raw(b)))
    lam = lam[..., ::-1]
    vec = np.swapaxes(V, -1, -2)[..., ::-1, :]
    top = np.maximum(lam[..., :1], 1e-30)
    return from_axes(vec, np.sqrt(np.maximum(lam, 0.0) / top))
