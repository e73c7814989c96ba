"""Numpy oracles of the path tracer's pieces (bindings/tracer*.c, pv/medium.h).

- :func:`optical_depth` / :func:`transmittance`: exact, by cutting each ray at every voxel
  plane (the medium is constant inside a voxel), against which delta, ratio and regular
  tracking are tested;
- :func:`slab_single_scatter`: the analytic single-scattering radiance of a homogeneous slab;
- :func:`latlong_dir`, :func:`latlong_uv`, :func:`envmap_texel_probs`: the lat-long map
  convention and its sampling probabilities;
- :func:`fiber_scatter`: the smooth fiber phase's cone scatter for a given tangent;
  :func:`fiber_rough_pdf` / :func:`fiber_rough_scatter`: the rough fiber's folded-tent
  longitudinal lobe, written from its definition (the density of ``s = wo . t`` by
  summing the tent's images, sampling by the tent's inverse cdf);
- :func:`tree_lookup`: the tracer's sparse block tree, decoded from its definition;
- :func:`path_trace`: a whole volumetric path tracer, vectorized over paths, written the
  plain way (one global majorant, delta tracking, phase sampling only: no light
  sampling, no MIS, no Russian roulette, no block DDA), so that it checks the C tracer's
  tricks statistically rather than repeating them.
"""

import sys

import numpy as np

from .. import sggx
from ..render import COVERAGE_MAX, FIBER_ROUGHNESS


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
    v = np.arctan2(np.hypot(d[..., 0], d[..., 2]), d[..., 1]) / np.pi
    return u, v


def envmap_texel_probs(env_map):
    """(H, W) probability of each texel under the tracer's env-map sampler."""
    H = env_map.shape[0]
    f = np.asarray(env_map, np.float64).max(axis=2) * np.sin(np.pi * (np.arange(H) + 0.5) / H)[:, None]
    return f / f.sum()


def _cone_dir(t, ct, u):
    """The unit direction at cosine ``ct`` to ``t`` and azimuth 2 pi u (any fixed origin)."""
    a = np.where(np.abs(t[..., :1]) < 0.9, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
    b1 = np.cross(t, a)
    b1 /= np.linalg.norm(b1, axis=-1, keepdims=True)
    b2 = np.cross(t, b1)
    phi = 2 * np.pi * np.asarray(u)[..., None]
    st = np.sqrt(np.maximum(1 - ct ** 2, 0))
    return ct * t + st * (np.cos(phi) * b1 + np.sin(phi) * b2)


def fiber_scatter(t, wi, u):
    """wo on the cone wo . t = -wi . t at azimuth 2 pi u (any fixed azimuth origin)."""
    t = np.asarray(t, np.float64)
    wi = np.asarray(wi, np.float64)
    return _cone_dir(t, -np.sum(wi * t, axis=-1, keepdims=True), u)


def fiber_rough_pdf(t, wi, wo, beta):
    """Solid-angle density of the rough fiber's scatter wi -> wo off tangent t.

    ``s = wo . t`` has the density of ``s0 + beta x`` (``s0 = -wi . t``, x ~ tent on
    [-1, 1]) reflected into [-1, 1] at both ends; the azimuth about t is uniform and the
    solid angle element is ``ds dphi``, so the density is that of s over ``2 pi``.
    """
    t, wi, wo = (np.asarray(a, np.float64) for a in (t, wi, wo))
    s0 = -np.sum(wi * t, axis=-1)
    s = np.sum(wo * t, axis=-1)
    k = np.zeros(np.broadcast(s, s0).shape)
    for image in (s, 2.0 - s, -2.0 - s):  # the unfolded positions that land on s
        k += np.maximum(1.0 - np.abs(image - s0) / beta, 0.0) / beta
    return k / (2 * np.pi)


def fiber_rough_scatter(t, wi, beta, u1, u2):
    """wo with ``wo . t`` drawn from the folded tent about ``-wi . t`` and azimuth 2 pi u2."""
    t = np.asarray(t, np.float64)
    wi = np.asarray(wi, np.float64)
    u1 = np.asarray(u1, np.float64)
    x = np.where(u1 < 0.5, np.sqrt(2 * u1) - 1, 1 - np.sqrt(np.maximum(2 - 2 * u1, 0)))
    s = -np.sum(wi * t, axis=-1) + beta * x
    s = np.where(s > 1, 2 - s, np.where(s < -1, -2 - s, s))
    return _cone_dir(t, np.clip(s, -1, 1)[..., None], u2)


# ---------------------------------------------------------------------------------------
# A plain path tracer
# ---------------------------------------------------------------------------------------

def _env_lookup(env, d):
    """Radiance (n, 3) of a constant (3,) or lat-long (H, W, 3) environment, nearest texel."""
    env = np.asarray(env, np.float64)
    if env.ndim == 1:
        return np.broadcast_to(env, d.shape).copy()
    H, W = env.shape[:2]
    u, v = latlong_uv(d)
    col = np.minimum((u * W).astype(np.int64), W - 1)
    row = np.minimum((v * H).astype(np.int64), H - 1)
    return env[row, col]


def _sun_radiance(sun, d):
    """(n, 3) radiance of a sun (as :func:`pyvox.render` takes it, parsed by its ``_sun``)
    seen along unit directions d: inside the cone where 1 - cos theta <= 1 - cos r, in
    float64."""
    from ..render import _sun
    has, a, omc, radiance, _ = _sun(sun)
    if not has:
        return np.zeros(d.shape)
    inside = (d @ a > 0) & (np.sum(np.cross(d, a) ** 2, axis=1) <= omc * (2.0 - omc))
    return inside[:, None] * np.asarray(radiance, np.float64)[None, :]


def _dense_index(level):
    """(X, Y, Z) int64 voxel id per grid cell, -1 where empty."""
    idx = np.full(tuple(int(x) for x in level.dims), -1, np.int64)
    if len(level):
        c = level.coords
        idx[c[:, 0], c[:, 1], c[:, 2]] = np.arange(len(level))
    return idx


def _fiber_sample(S, wi, rs, attempts=64, beta=0.0):
    """Tangent t ~ D(t) |sin(wi, t)| by rejection from exact NDF samples, then the cone
    (``beta`` 0) or the rough fiber's lobe."""
    n = S.shape[0]
    t = np.zeros((n, 3))
    todo = np.arange(n)
    for a in range(attempts):
        c = sggx.sample_ndf(S[todo], 1, seed=int(rs.integers(0, 2 ** 32)),
                            lobe=np.arange(todo.size, dtype=np.uint32))[:, 0]
        t[todo] = c
        sin = np.sqrt(np.maximum(1 - np.sum(c * wi[todo], axis=1) ** 2, 0))
        todo = todo[rs.random(todo.size) >= sin]
        if not todo.size:
            break
    if beta > 0:
        return fiber_rough_scatter(t, wi, beta, rs.random(n), rs.random(n))
    return fiber_scatter(t, wi, rs.random(n))


def _lobes_read(lev, v, level0, phase):
    """The lobes of voxels ``v`` (None: all) of ``lev`` as the phase reads them (tangent or
    flake lobes), float64: a mixed volume's voxels each by their own kind."""
    from ..render import convert_lobes
    lobes = np.asarray(lev.lobes if v is None else lev.lobes[v], np.float64)
    orientation = getattr(lev, "orientation", None) or getattr(level0, "orientation", None) or "normals"
    if phase not in ("specular", "diffuse", "fiber"):
        return lobes
    to = "tangents" if phase == "fiber" else "flakes"
    if orientation == "mixed":
        t = lev.tangent_voxels() if v is None else lev.tangent_voxels()[v]
        conv = ~t if to == "tangents" else t
    else:
        conv = np.full(len(lobes), orientation == ("normals" if to == "tangents" else "tangents"))
    out = lobes.copy()
    out[conv] = convert_lobes(lobes[conv], to)
    return out


def _flake_area_quadrature(lobes, n=4096):
    """(..., ) total flake area of (..., 6) lobes, ``(1 / pi) integral sigma(w) dw``, by a
    Fibonacci-sphere rule of ``n`` points (``pyvox.sggx.flake_area`` has it in closed form)."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    r = np.sqrt(1 - z * z)
    ph = np.pi * (1 + 5 ** 0.5) * i
    w = np.stack([r * np.cos(ph), r * np.sin(ph), z], -1)
    S = np.asarray(lobes, np.float64)
    flat = S.reshape(-1, 6)
    out = np.empty(len(flat))
    ww = np.stack([w[:, 0] ** 2, w[:, 1] ** 2, w[:, 2] ** 2, 2 * w[:, 0] * w[:, 1], 2 * w[:, 0] * w[:, 2],
                   2 * w[:, 1] * w[:, 2]])
    for b in range(0, len(flat), 256):
        out[b:b + 256] = 4 * np.sqrt(np.maximum(flat[b:b + 256] @ ww, 0)).mean(-1)
    return out.reshape(S.shape[:-1])


def path_trace(volume, camera, spp, lod="auto", phase="isotropic", albedo=0.9, env=1.0, sun=None,
               density_scale=1.0, density_mode="directional", max_depth=64, seed=0,
               fiber_roughness=FIBER_ROUGHNESS):
    """Reference estimate of :func:`pyvox.render`, with per-pixel variances.

    Same model as the C tracer (DESIGN §6): per-axis extinction from coverage, the lobe
    mixture (lobe chosen with probability ~ weight x projected area / flake area), LoD level chosen by
    the footprint ``s * camera.footprint_scale`` at path length ``s``; but sampled the
    plain way: delta tracking against one majorant for the whole pyramid, directions from
    the phase function only, radiance collected when a path escapes.

    Parameters
    ----------
    volume : SparseVolume, LodLevel or LodPyramid
    camera : pyvox.Camera
    spp : int, paths per pixel
    lod, phase, density_scale, density_mode, max_depth : as :func:`pyvox.render`
    albedo : float, (3,) or (M, 3) per material id
    env : float, (3,) constant or (H, W, 3) lat-long radiance
    sun : None or dict(direction, angular_radius (degrees), color)
    seed : int, numpy Generator seed

    Returns
    -------
    mean : (H, W, 4) float64, RGB and alpha
    var : (H, W, 4) float64, variance of each mean
    """
    from ..render import _levels
    rs = np.random.default_rng(seed)
    levels = _levels(volume)
    sig = [sigma_axes(lev, density_mode) * density_scale for lev in levels]
    index = [_dense_index(lev) for lev in levels]
    smax = np.max([s.max(axis=0) if len(s) else np.zeros(3) for s in sig], axis=0)  # (3,) per axis
    h0 = levels[0].voxel_size
    alb = np.asarray(albedo, np.float64)
    alb = np.broadcast_to(alb, (3,))[None, :] if alb.ndim <= 1 and alb.size in (1, 3) else alb.reshape(-1, 3)
    envv = np.asarray(env, np.float64)
    envv = np.broadcast_to(envv, (3,)) if envv.ndim == 0 else envv
    W, H = camera.width, camera.height
    n = W * H * spp
    pix = np.repeat(np.arange(W * H), spp)
    px, py = pix % W, pix // W
    sx = (2 * (px + rs.random(n)) / W - 1) * camera.tan_half * (W / H)
    sy = (1 - 2 * (py + rs.random(n)) / H) * camera.tan_half
    d = camera.forward[None, :] + sx[:, None] * camera.right[None, :] + sy[:, None] * camera.up[None, :]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.broadcast_to(camera.origin, (n, 3)).copy()
    s = np.zeros(n)                       # path length so far (the footprint grows with it)
    thr = np.ones((n, 3))
    L = np.zeros((n, 3))
    alpha = np.zeros(n)
    alive = np.arange(n)
    areas = {}                            # level -> (N, K) flake areas of its lobes
    for depth in range(max_depth + 1):
        if alive.size == 0:
            break
        # ---- free flight: delta tracking against the global directional majorant
        da, oa, sa = d[alive], o[alive], s[alive]
        maj = (da * da) @ smax
        t = np.zeros(alive.size)
        hit = np.full(alive.size, -1, np.int64)
        lev_hit = np.zeros(alive.size, np.int64)
        todo = np.nonzero(maj > 0)[0]
        # distance to leave the grid box (all levels share it, up to rounding of dims)
        lo = levels[0].origin
        hi = lo + levels[0].dims * h0
        with np.errstate(divide="ignore", invalid="ignore"):
            far = np.where(da != 0, np.maximum((lo - oa) / da, (hi - oa) / da), np.inf)
        t_exit = far.min(axis=1)
        while todo.size:
            t[todo] -= np.log1p(-rs.random(todo.size)) / maj[todo]
            out = t[todo] >= t_exit[todo]
            todo = todo[~out]
            if not todo.size:
                break
            p = oa[todo] + t[todo, None] * da[todo]
            if lod == "auto":
                fp = (sa[todo] + t[todo]) * camera.footprint_scale
                with np.errstate(divide="ignore"):
                    k = np.floor(np.log2(np.maximum(fp, 1e-300) / h0))
                k = np.clip(k, 0, len(levels) - 1).astype(np.int64)
            else:
                k = np.full(todo.size, int(lod), np.int64)
            st = np.zeros(todo.size)
            vid = np.full(todo.size, -1, np.int64)
            for kk in np.unique(k):
                sel = np.nonzero(k == kk)[0]
                lev = levels[kk]
                g = np.floor((p[sel] - lev.origin) / lev.voxel_size).astype(np.int64)
                inside = np.all((g >= 0) & (g < lev.dims), axis=1)
                v = np.full(sel.size, -1, np.int64)
                gi = g[inside]
                v[inside] = index[kk][gi[:, 0], gi[:, 1], gi[:, 2]]
                ok = v >= 0
                st[sel[ok]] = (da[todo[sel[ok]]] ** 2 * sig[kk][v[ok]]).sum(axis=1)
                vid[sel] = v
            real = rs.random(todo.size) * maj[todo] < st
            hit[todo[real]] = vid[real]
            lev_hit[todo[real]] = k[real]
            todo = todo[~real]
        esc = hit < 0
        ids = alive[esc]
        L[ids] += thr[ids] * (_env_lookup(envv, d[ids]) + _sun_radiance(sun, d[ids]))
        if depth == 0:
            alpha[alive[~esc]] = 1.0
        col = ~esc
        alive, t, hit, lev_hit = alive[col], t[col], hit[col], lev_hit[col]
        if depth == max_depth or alive.size == 0:
            break
        # ---- scattering: albedo, lobe choice, phase sampling
        o[alive] += t[:, None] * d[alive]
        s[alive] += t
        wi = -d[alive]
        wo = np.empty_like(wi)
        for kk in np.unique(lev_hit):
            sel = np.nonzero(lev_hit == kk)[0]
            lev = levels[kk]
            v = hit[sel]
            mat = lev.material[v]
            thr[alive[sel]] *= alb[np.minimum(mat, alb.shape[0] - 1)] if alb.shape[0] > 1 else alb[0]
            if phase == "isotropic":
                z = 1 - 2 * rs.random(sel.size)
                r = np.sqrt(np.maximum(1 - z * z, 0))
                ph = 2 * np.pi * rs.random(sel.size)
                wo[sel] = np.stack([r * np.cos(ph), r * np.sin(ph), z], 1)
                continue
            lobes = _lobes_read(lev, v, levels[0], phase)  # (m, K, 6)
            w = wi[sel][:, None, :]
            if phase == "fiber":
                # the fibers' cross-section per unit of length, E|sin(wi, t)| over the lobe's
                # tangents (closed form; the C tracer: flake area x it, over weights / flake area)
                a = lev.weights[v] * sggx.fiber_cross_section(lobes, np.broadcast_to(w, lobes.shape[:2] + (3,)))
            else:
                # per unit of mass: sigma divided by the lobe's flake area, here by quadrature
                # of (1 / pi) integral sigma (the C tracer's weights: Carlson's R_G)
                a = lev.weights[v] * sggx.projected_area(lobes, np.broadcast_to(w, lobes.shape[:2] + (3,)))
                if lobes.shape[1] > 1:
                    if kk not in areas:
                        areas[kk] = _flake_area_quadrature(_lobes_read(lev, None, levels[0], phase))
                    a = a / areas[kk][v]
            cdf = np.cumsum(a, axis=1)
            u = rs.random(sel.size) * cdf[:, -1]
            kl = np.minimum((cdf <= u[:, None]).sum(axis=1), lobes.shape[1] - 1)
            S = lobes[np.arange(sel.size), kl]
            if phase == "specular":
                wo[sel] = sggx.sample_phase_specular(S, wi[sel], rs.random((sel.size, 2)))
            elif phase == "diffuse":
                wo[sel] = sggx.sample_phase_diffuse(S, wi[sel], rs.random((sel.size, 4)))
            else:
                wo[sel] = _fiber_sample(S, wi[sel], rs, beta=fiber_roughness)
        d[alive] = wo
    out = np.concatenate([L, alpha[:, None]], axis=1).reshape(H * W, spp, 4)
    mean = out.mean(axis=1)
    var = out.var(axis=1, ddof=1) / spp if spp > 1 else np.full_like(mean, np.inf)
    return mean.reshape(H, W, 4), var.reshape(H, W, 4)


def tree_lookup(tables, coords):
    """Block-ordered position of each grid cell in a :func:`pyvox.render.level_tables` tuple's
    sparse tree, or -1 for an empty cell: the C tracer's ``pv_child`` walk (bindings/tracer.h),
    written from the layout's definition (bit ``loc`` of a node's masks marks child ``loc``;
    its index is the node's first child plus the set bits before it, counted here one by one).

    Parameters
    ----------
    tables : tuple from ``level_tables``
    coords : (n, 3) int voxel coordinates inside the grid

    Returns
    -------
    (n,) int64
    """
    tdims, tiers, top, nodes = tables[1], tables[2], tables[5], tables[6:9]
    out = np.full(len(coords), -1, np.int64)
    for i, c in enumerate(np.asarray(coords, np.int64).tolist()):
        t = [x // 8 ** (tiers + 1) for x in c]
        idx = int(top[t[0] + tdims[0] * (t[1] + tdims[1] * t[2])])
        for tier in range(tiers, -1, -1):
            if idx < 0:
                break
            s = 3 * tier
            loc = sum(((c[a] >> s) & 7) << (3 * a) for a in range(3))
            row = nodes[tier][idx]
            lo, hi = (0, 1) if sys.byteorder == "little" else (1, 0)  # a uint64 seen as two uint32
            masks = [int(row[2 * w + lo]) | int(row[2 * w + hi]) << 32 for w in range(8)]
            if not (masks[loc >> 6] >> (loc & 63)) & 1:
                idx = -1
                break
            below = sum(bin(m).count("1") for m in masks[:loc >> 6]) + bin(masks[loc >> 6] & ((1 << (loc & 63)) - 1)).count("1")
            idx = int(row[16]) + below
        out[i] = idx
    return out
