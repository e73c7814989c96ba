"""Numpy oracles of the path tracer's pieces (bindings/tracer*.c, pv/medium.h).

- :func:`optical_depth` / :func:`transmittance`: exact, by cutting each ray at every voxel
  plane (the medium is constant inside a voxel), against which delta, ratio and regular
  tracking are tested;
- :func:`slab_single_scatter`: the analytic single-scattering radiance of a homogeneous slab;
- :func:`latlong_dir`, :func:`latlong_uv`, :func:`envmap_texel_probs`: the lat-long map
  convention and its sampling probabilities;
- :func:`fiber_scatter`: the fiber phase's cone scatter for a given tangent.
"""
import numpy as np

from ..render import COVERAGE_MAX


def sigma_axes(level, density_mode="directional"):
    """(N, 3) float64 sigma_a = -ln(1 - c_a) / h (isotropic: the mean, repeated)."""
    c = np.minimum(np.asarray(level.coverage, dtype=np.float64), COVERAGE_MAX)
    s = -np.log1p(-c) / level.voxel_size
    if density_mode == "isotropic":
        s = np.repeat(s.mean(axis=1, keepdims=True), 3, axis=1)
    return s


def optical_depth(level, origin, direction, density_scale=1.0, density_mode="directional"):
    """Exact optical depth along the half-line origin + t d, t >= 0, through one level.

    Parameters
    ----------
    level : LodLevel or SparseVolume
    origin : (3,) float, direction : (3,) float (normalised here)

    Returns
    -------
    float
    """
    o = np.asarray(origin, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    h = level.voxel_size
    dims = np.asarray(level.dims)
    sig = sigma_axes(level, density_mode) @ (d * d) * density_scale
    grid = {tuple(c): s for c, s in zip(level.coords.tolist(), sig)}
    ts = [0.0]
    for a in range(3):
        if d[a] != 0.0:
            planes = level.origin[a] + h * np.arange(dims[a] + 1)
            t = (planes - o[a]) / d[a]
            ts.extend(t[t > 0].tolist())
    ts = np.unique(np.asarray(ts))
    if ts.size < 2:
        return 0.0
    mid = 0.5 * (ts[:-1] + ts[1:])
    p = o[None, :] + mid[:, None] * d[None, :]
    g = np.floor((p - level.origin[None, :]) / h).astype(np.int64)
    tau = 0.0
    for cell, dt in zip(g.tolist(), np.diff(ts)):
        tau += grid.get(tuple(cell), 0.0) * dt
    return float(tau)


def transmittance(level, origins, directions, density_scale=1.0, density_mode="directional"):
    """(n,) float64 exp(-optical depth) per ray; origins and directions (n, 3)."""
    return np.array([np.exp(-optical_depth(level, o, d, density_scale, density_mode))
                     for o, d in zip(np.asarray(origins), np.asarray(directions))])


def slab_single_scatter(sigma_view, sigma_sun, thickness, mu_view, mu_sun, albedo, irradiance):
    """Single-scattered radiance leaving a homogeneous slab towards the viewer.

    Isotropic phase 1/(4 pi); the camera ray enters the top face at cosine ``mu_view``,
    the sun light at cosine ``mu_sun``; extinction ``sigma_view`` along the view ray (the
    collision density) and ``sigma_sun`` along the sun ray (directional media differ)::

        L = a E/(4 pi) sigma_v integral_0^{T/mu_v} exp(-sigma_v t - sigma_s t mu_v/mu_s) dt
    """
    k = sigma_view + sigma_sun * mu_view / mu_sun
    return albedo * irradiance / (4 * np.pi) * sigma_view * (1 - np.exp(-k * thickness / mu_view)) / k


def latlong_dir(u, v):
    """Direction of lat-long coordinates (Mitsuba's envmap convention, y up)."""
    theta, phi = np.pi * np.asarray(v, np.float64), 2 * np.pi * np.asarray(u, np.float64)
    return np.stack([np.sin(theta) * np.sin(phi), np.cos(theta), -np.sin(theta) * np.cos(phi)], axis=-1)


def latlong_uv(d):
    """(u, v) in [0, 1) x [0, 1] of unit directions (..., 3)."""
    d = np.asarray(d, np.float64)
    u = np.mod(np.arctan2(d[..., 0], -d[..., 2]) / (2 * np.pi), 1.0)
    v = np.arccos(np.clip(d[..., 1], -1, 1)) / np.pi
    return u, v


def envmap_texel_probs(env_map):
    """(H, W) probability of each texel under the tracer's env-map sampler."""
    H = env_map.shape[0]
    f = np.asarray(env_map, np.float64).max(axis=2) * np.sin(np.pi * (np.arange(H) + 0.5) / H)[:, None]
    return f / f.sum()


def fiber_scatter(t, wi, u):
    """wo on the cone wo . t = -wi . t at azimuth 2 pi u (any fixed azimuth origin)."""
    t = np.asarray(t, np.float64)
    wi = np.asarray(wi, np.float64)
    ct = -np.sum(wi * t, axis=-1, keepdims=True)
    a = np.where(np.abs(t[..., :1]) < 0.9, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
    b1 = np.cross(t, a)
    b1 /= np.linalg.norm(b1, axis=-1, keepdims=True)
    b2 = np.cross(t, b1)
    phi = 2 * np.pi * np.asarray(u)[..., None]
    st = np.sqrt(np.maximum(1 - ct ** 2, 0))
    return ct * t + st * (np.cos(phi) * b1 + np.sin(phi) * b2)
