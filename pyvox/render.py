"""The CPU volumetric path tracer's Python side: :class:`Camera` and :func:`render`.

The tracer itself is C (``bindings/tracer*.c``, DESIGN §6); this module validates the
input once, builds the tables the C code walks (a sparse tree of 8^3-child nodes over L1
blocks of 8^3 voxels, a per-axis majorant per block, per-axis extinction ``sigma_a``, env-map
cdfs) and runs it with the GIL released, threaded over tiles, polling a progress counter.
"""
import math
import os
import threading
import warnings
import weakref

import numpy as np

from .volume import LodLevel, LodPyramid, SparseVolume

__all__ = ["Camera", "render", "PHASES", "DENSITY_MODES"]

PHASES = {"isotropic": 0, "specular": 1, "diffuse": 2, "fiber": 3}
DENSITY_MODES = ("directional", "isotropic")
#: Coverage is clamped below 1 so sigma_a = -ln(1 - c) / h stays finite (13.8 / h at most).
COVERAGE_MAX = 1.0 - 1e-6
#: Russian roulette starts after this many scattering events (unbiased either way).
RR_DEPTH = 5
#: A block whose majorant optical depth per voxel exceeds this is tracked voxel by voxel
#: (exact) instead of by delta tracking, which would take that many null collisions per voxel.
REGULAR_DEPTH = 4.0
BLOCK = 8
#: Default longitudinal roughness of the fiber phase (pv/medium.h ``pv_fiber_rough_*``): the
#: tent half-width in ``wo . t``, about 6 degrees standard deviation near normal incidence.
FIBER_ROUGHNESS = 0.25
#: The tracer's sparse tree (bindings/tracer.h): node tiers of 8^3 children over L1 blocks
#: (64^3 and 512^3 voxels) under a dense top grid. Its memory follows the occupied blocks.
#: The top grid's cells are the L1 blocks themselves while there are at most FLAT_CELLS of
#: them (a 256^3 grid: one DDA over blocks, no tier to enter, 128 KiB), else 64^3 cells
#: while at most FLAT_CELLS of those (2048^3), else 512^3 cells, at most MAX_TOP_CELLS
#: (131072^3). Walking fewer tiers is cheaper on small, dense grids; skipping at 64^3 and
#: 512^3 is cheaper on large, sparse ones (benchmarks/bench_render_tree.py).
TIERS = 3
FLAT_CELLS = 1 << 15
MAX_TOP_CELLS = 1 << 24
#: A node is 8 uint64 child masks and 8 uint32 first-child indices: 24 uint32.
NODE_WORDS = 24
TILE = 16
#: Smallest sun angular radius in degrees. float32 directions resolve ~6e-8 rad, so a small
#: disc's edge blurs: Spot under a sun of irradiance 3, isotropic phase, mean radiance 0.2346
#: from 2 down to 0.01 degrees, 0.2345 at 1e-3, 0.2341 at 3e-4, 0.2328 at 1e-4 (-0.8%).
#: The Sun is 0.27 degrees.
MIN_SUN_RADIUS = 1e-3


def _vec3(v, name):
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (3,):
        raise ValueError("%s must be 3 numbers, got shape %s" % (name, a.shape))
    if not np.all(np.isfinite(a)):
        raise ValueError("%s must be finite, got %s" % (name, a.tolist()))
    return a


def _positive_int(v, name):
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise TypeError("%s must be an integer, got %r" % (name, v))
    if v < 1:
        raise ValueError("%s must be >= 1, got %d" % (name, v))
    return int(v)


class Camera:
    """A pinhole camera; ``fov`` is the vertical field of view in degrees.

    Parameters
    ----------
    origin, target : (3,) float, eye position and the point it looks at
    up : (3,) float, approximate up direction (not parallel to ``target - origin``)
    fov : float in (0, 180), vertical field of view, degrees
    width, height : int >= 1, image size in pixels

    Image row 0 is the top; +x of the image is ``forward x up``.
    """

    def __init__(self, origin, target, up=(0.0, 1.0, 0.0), fov=40.0, width=256, height=256):
        self.origin = _vec3(origin, "camera origin")
        self.target = _vec3(target, "camera target")
        up = _vec3(up, "camera up")
        fov = float(fov)
        if not (np.isfinite(fov) and 0.0 < fov < 180.0):
            raise ValueError("camera fov must lie in (0, 180) degrees, got %r" % fov)
        self.fov = fov
        self.width = _positive_int(width, "camera width")
        self.height = _positive_int(height, "camera height")
        f = self.target - self.origin
        if np.linalg.norm(f) <= 1e-12 * max(1.0, np.abs(self.origin).max()):
            raise ValueError("camera target must differ from its origin")
        self.forward = f / np.linalg.norm(f)
        r = np.cross(self.forward, up)
        if np.linalg.norm(r) <= 1e-9 * np.linalg.norm(up):
            raise ValueError("camera up must not be parallel to the view direction")
        self.right = r / np.linalg.norm(r)
        self.up = np.cross(self.right, self.forward)

    @property
    def tan_half(self):
        return math.tan(math.radians(self.fov) / 2.0)

    @property
    def footprint_scale(self):
        """A camera ray's footprint per unit distance, ``2 tan(fov/2) / height``."""
        return 2.0 * self.tan_half / self.height

    @classmethod
    def frame(cls, volume, direction=(0.4, 0.5, 1.0), up=None, fov=40.0, width=256, height=256,
              margin=1.05):
        """A camera that looks at the centre of ``volume``'s box from ``direction``.

        The distance fits the box's bounding sphere (times ``margin``) in the narrower
        field of view.

        Parameters
        ----------
        volume : SparseVolume, LodLevel or LodPyramid (its level 0 sets the box)
        direction : (3,) float, from the centre towards the camera (normalised here)
        up : (3,) float or None; None is +y, or -z / +z for a view straight down / up (along
            +-y, where +y cannot be up), so that a top view frames as a plan with +z down
        fov, width, height : as :class:`Camera`
        margin : float, the bounding sphere's radius factor (< 1 crops the corners)

        Returns
        -------
        Camera
        """
        lev = _levels(volume)[0]
        lo = lev.origin
        hi = lev.origin + lev.dims * lev.voxel_size
        centre = 0.5 * (lo + hi)
        radius = 0.5 * float(np.linalg.norm(hi - lo))
        d = _vec3(direction, "direction")
        if np.linalg.norm(d) == 0:
            raise ValueError("direction must be non-zero")
        d = d / np.linalg.norm(d)
        if up is None:
            up = (0.0, 1.0, 0.0) if np.linalg.norm(np.cross(d, (0.0, 1.0, 0.0))) > 1e-6 else (0.0, 0.0, -np.sign(d[1]))
        half = math.radians(float(fov)) / 2.0
        if not 0.0 < half < math.pi / 2:
            raise ValueError("camera fov must lie in (0, 180) degrees, got %r" % fov)
        half_x = math.atan(math.tan(half) * _positive_int(width, "camera width") / _positive_int(height, "camera height"))
        dist = margin * radius / math.sin(min(half, half_x))
        return cls(centre + dist * d, centre, up, fov, width, height)

    def _pack(self):
        return np.concatenate([self.origin, self.forward, self.right, self.up,
                               [self.tan_half, self.width / self.height]]).astype(np.float64)

    def __repr__(self):
        return "Camera(origin=%s, target=%s, fov=%g, %dx%d)" % (
            self.origin.tolist(), self.target.tolist(), self.fov, self.width, self.height)


# ---------------------------------------------------------------------------------------
# Medium tables
# ---------------------------------------------------------------------------------------

def _levels(volume):
    if isinstance(volume, LodPyramid):
        return volume.levels
    if isinstance(volume, LodLevel):
        return [volume]
    raise TypeError("volume must be a SparseVolume, LodLevel or LodPyramid, got %s" % type(volume).__name__)


def _sigma(level, density_mode):
    """(N, 3) float32 sigma_a = -ln(1 - c_a) / h (DESIGN §6); isotropic: the mean of the axes."""
    c = np.minimum(level.coverage.astype(np.float64), COVERAGE_MAX)
    s = -np.log1p(-c) / level.voxel_size
    if density_mode == "isotropic":
        s = np.repeat(s.mean(axis=1, keepdims=True), 3, axis=1)
    return s.astype(np.float32)


def convert_lobes(lobes, to):
    """Switch SGGX lobes between a tangent distribution and its fiber-like flake lobe.

    A tangent lobe with eigenvalues ``l_i`` (fitted to the fiber tangents, so sharp along
    the fiber) maps to the flake lobe of the same fibers, whose normals lie across the
    fiber: eigenvalues ``mu_i = sum(l) - l_i`` (a single tangent t gives ``I - t t^T``,
    Heitz's fiber-like SGGX; an isotropic lobe stays isotropic). ``to="tangents"`` is the
    inverse, ``l_i = sum(mu)/2 - mu_i``. Results are renormalised (largest eigenvalue 1)
    with eigenvalues clamped at ``1e-6`` of the largest, the clamp of ``pv_sggx_from_axes``.

    Parameters
    ----------
    lobes : (..., 6) float
    to : {"flakes", "tangents"}

    Returns
    -------
    (..., 6) float32
    """
    if to not in ("flakes", "tangents"):
        raise ValueError("to must be 'flakes' or 'tangents', got %r" % (to,))
    S = np.asarray(lobes)
    if S.ndim > 1 and S.size > 6 << 18:  # in chunks of 2^18 lobes: float64 temporaries stay ~100 MiB
        flat = S.reshape(-1, 6)
        out = np.empty(flat.shape, np.float32)
        for c0 in range(0, len(flat), 1 << 18):
            out[c0:c0 + (1 << 18)] = convert_lobes(flat[c0:c0 + (1 << 18)], to)
        return out.reshape(S.shape)
    S = np.asarray(S, dtype=np.float64)
    M = np.empty(S.shape[:-1] + (3, 3))
    M[..., 0, 0], M[..., 1, 1], M[..., 2, 2] = S[..., 0], S[..., 1], S[..., 2]
    M[..., 0, 1] = M[..., 1, 0] = S[..., 3]
    M[..., 0, 2] = M[..., 2, 0] = S[..., 4]
    M[..., 1, 2] = M[..., 2, 1] = S[..., 5]
    lam, E = np.linalg.eigh(M)
    tot = lam.sum(axis=-1, keepdims=True)
    mu = tot - lam if to == "flakes" else 0.5 * tot - lam
    top = np.maximum(mu.max(axis=-1, keepdims=True), 1e-30)
    mu = np.maximum(mu / top, 1e-6)
    R = np.einsum("...ik,...k,...jk->...ij", E, mu, E)
    out = np.stack([R[..., 0, 0], R[..., 1, 1], R[..., 2, 2], R[..., 0, 1], R[..., 0, 2], R[..., 1, 2]], axis=-1)
    return out.astype(np.float32)


def mixture_weights(lobes, weights):
    """The weights the tracer draws a voxel's lobe with: each lobe's weight divided by its
    total flake area (:func:`pyvox.sggx.flake_area`).

    The tracer picks lobe k with probability ~ ``w_k a_k(wi)``, ``a_k`` the area the lobe
    shows ``wi``: its projected area ``sigma_k(wi)`` for the flake phases, its fibers'
    cross-section ``A_k E|sin(wi, t)|`` (t ~ D_k, :func:`pyvox.sggx.fiber_cross_section`)
    for the fiber phase. Lobe weights are masses, amounts of surface or fiber, while ``a_k``
    depends on the lobe's scale (SGGX lobes are stored at largest eigenvalue 1, and a flat
    lobe's flakes then total 2, an isotropic lobe's 4): per unit of mass the area shown is
    ``a_k(wi) / A_k``. Dividing by ``A_k`` makes the mixture independent of how each lobe is
    scaled; without it a broad lobe was drawn up to twice as often as a sharp one of the
    same mass. Both phases divide by the area of the lobe they read, so one table serves
    them (until session 27 the fiber phase divided by the area of ``tr(S) I - S`` and
    measured ``sqrt(tr S - wi^T S wi)``: 0.92-1.08 times the exact cross-section).

    Parameters
    ----------
    lobes : (N, K, 6) float, the lobes the tracer reads (after :func:`convert_lobes`)
    weights : (N, K) float, lobe weights (0: unused)

    Returns
    -------
    (N, K) float32; ``weights`` itself when K is 1 (one lobe: nothing to choose). In C
    (``_ext.mixture_weights``: float32 Jacobi eigenvalues, Carlson's R_G in double, 0.3 s
    a million lobes here, ``benchmarks/bench_mixture.py``); :func:`pyvox.sggx.flake_area` is
    its numpy reference.
    """
    weights = np.ascontiguousarray(weights, dtype=np.float32)
    if weights.ndim != 2 or weights.shape[1] < 2:
        return weights
    from .native import ext
    out = np.empty_like(weights)
    ext().mixture_weights(np.ascontiguousarray(lobes, dtype=np.float32), weights, out)
    return out


_TABLES = weakref.WeakKeyDictionary()


def level_orientation(level, level0):
    """What ``level``'s lobes describe: its own orientation, or level 0's (``level0``) where it
    has none ("normals", "tangents" or "mixed"; only level 0 can be "mixed")."""
    return getattr(level, "orientation", None) or getattr(level0, "orientation", None) or "normals"


def lobe_map_for(phase, level, level0):
    """The conversion ``phase`` needs of ``level``'s lobes: None, "flakes" / "tangents"
    (:func:`convert_lobes` of every lobe), or "mixed-flakes" / "mixed-tangents" (of a mixed
    volume's tangent / flake voxels only, :meth:`SparseVolume.tangent_voxels`)."""
    orientation = level_orientation(level, level0)
    want = {"specular": "flakes", "diffuse": "flakes", "fiber": "tangents"}.get(phase)
    if want is None:  # isotropic: no lobe is read
        return None
    if orientation == "mixed":
        return "mixed-" + want
    have = "tangents" if orientation == "tangents" else "flakes"
    return None if have == want else want


def mapped_lobes(level, lobe_map):
    """``level.lobes`` converted as :func:`lobe_map_for` says (the level's own array for None)."""
    if lobe_map is None:
        return level.lobes
    if not lobe_map.startswith("mixed-"):
        return convert_lobes(level.lobes, lobe_map)
    to = lobe_map[len("mixed-"):]
    t = level.tangent_voxels()
    sel = t if to == "flakes" else ~t
    out = np.array(level.lobes)
    out[sel] = convert_lobes(out[sel], to)
    return out


def _local(c):
    """(n,) int64 index x + 8 (y + 8 z) of each (n, 3) cell among its parent's 8^3."""
    c = c & (BLOCK - 1)
    return c[:, 0] + BLOCK * (c[:, 1] + BLOCK * c[:, 2])


def _run_starts(a):
    """(n,) bool: where a sorted array's runs of equal values begin."""
    new = np.empty(a.size, bool)
    new[:1] = True
    np.not_equal(a[1:], a[:-1], out=new[1:])
    return new


def _tier(keys):
    """One tier of nodes over sorted unique child keys ``parent << 9 | local``.

    Returns (parent keys, sorted unique; nodes (n, 24) uint32: 8 uint64 masks as 16 uint32,
    then 8 first-child indices; first child of each node).
    """
    parent = keys >> 9
    local = keys & 511
    new = _run_starts(parent)
    first = np.flatnonzero(new)
    n = first.size
    word = (np.cumsum(new) - 1) * 8 + (local >> 6)  # node * 8 + mask word
    wfirst = np.flatnonzero(_run_starts(word))
    mask = np.zeros(n * 8, np.uint64)
    if keys.size:  # children are unique, so a word's bits OR as they add
        bits = np.left_shift(np.uint64(1), (local & 63).astype(np.uint64))
        mask[word[wfirst]] = np.bitwise_or.reduceat(bits, wfirst)
    count = np.bincount(word, minlength=n * 8)
    pre = np.cumsum(count) - count
    nodes = np.empty((n, NODE_WORDS), np.uint32)
    nodes[:, :16] = mask.reshape(n, 8).view(np.uint32)
    nodes[:, 16:] = pre.reshape(n, 8)
    return parent[first], nodes, first


def top_tiers(dims):
    """Node tiers above the L1 blocks for a grid of ``dims`` voxels (see FLAT_CELLS): 0, 1 or 2."""
    dims = np.asarray(dims, np.int64)
    for tiers in range(TIERS - 1):
        cell = BLOCK << (3 * tiers)
        if math.prod(int(x) for x in (dims + cell - 1) // cell) <= FLAT_CELLS:
            return tiers
    return TIERS - 1


def level_tables(level, density_mode="directional", lobe_map=None, phase="specular"):
    """The tracer's tuple for one level (see ``bindings/tracer_py.c``), memoized per level.

    The voxels are put in block order (top cell, then the cells of each tier down to the
    voxel, each x fastest); the sparse tree (``bindings/tracer.h``) maps a voxel's grid position to its
    place in that order and ``voxel`` maps the place to the level's voxel id.

    Parameters
    ----------
    level : LodLevel or SparseVolume
    density_mode : {"directional", "isotropic"}
    lobe_map : None, "flakes", "tangents", "mixed-flakes" or "mixed-tangents" (:func:`lobe_map_for`)
    phase : the phase the tables are for: ``isotropic`` draws no lobe and gets the level's
        own weights, the others the weights of :func:`mixture_weights` (the same for all)

    Returns
    -------
    tuple: dims (3 ints), top dims (3 ints, ceil(dims / 8^(tiers + 1))), tiers
    (:func:`top_tiers`), voxel size, origin (3 floats), then top (top cells,) int32 (-1:
    empty), node0 / node1 / node2 (n_k, 24) uint32 (L1 blocks, 64^3 and 512^3 cells; the
    tiers above ``tiers`` empty), maj (n_0, 3) float32, voxel (N,) int32,
    sigma (N, 3) float32 in block order, lobes (N, K, 6) float32, weights (N, K) float32
    (:func:`mixture_weights`), material (N,) uint32 by voxel id
    """
    memo = _TABLES.setdefault(level, {})
    base = memo.get((density_mode, lobe_map)) or _base_tables(level, density_mode, lobe_map, memo)
    if phase == "isotropic":  # no lobe is drawn
        return base
    key = (density_mode, lobe_map, "mixture")
    if key not in memo:  # the tree, sigma and lobes are shared by the phases; only the weights differ
        memo[key] = base[:13] + (mixture_weights(base[12], base[13]),) + base[14:]
    return memo[key]


def _base_tables(level, density_mode, lobe_map, memo):
    """:func:`level_tables` with the level's own weights, memoized under ``(density_mode, lobe_map)``."""
    dims = level.dims.astype(np.int64)
    tiers = top_tiers(dims)
    cell = BLOCK << (3 * tiers)
    tdims = (dims + cell - 1) // cell
    ntop = math.prod(int(x) for x in tdims)
    if ntop > MAX_TOP_CELLS:
        raise ValueError("grid %s has %d top cells of 512^3 voxels; the tracer's top grid holds at most %d"
                         % (dims.tolist(), ntop, MAX_TOP_CELLS))
    n = len(level)
    sigma = _sigma(level, density_mode)
    lobes = mapped_lobes(level, lobe_map)
    weights, material = level.weights, level.material
    top = np.full(ntop, -1, np.int32)
    if n:
        c = level.coords.astype(np.int64)
        t = c // cell
        keys = t[:, 0] + tdims[0] * (t[:, 1] + tdims[1] * t[:, 2])
        for k in range(tiers, -1, -1):  # top cell, then the local index at each tier down to the voxel
            keys = keys << 9 | _local(c >> (3 * k))
        order = np.argsort(keys)
        keys = keys[order]
        voxel = order.astype(np.int32)
        sigma = np.ascontiguousarray(sigma[order])
        nodes = []
        for k in range(tiers + 1):
            keys, nd, first = _tier(keys)
            nodes.append(nd)
            if k == 0:
                maj = np.maximum.reduceat(sigma, first, axis=0).astype(np.float32)
        nodes += [np.zeros((0, NODE_WORDS), np.uint32)] * (TIERS - len(nodes))
        top[keys] = np.arange(keys.size, dtype=np.int32)
    else:
        # one dummy voxel keeps the voxel arrays non-empty; no node points at it
        nodes = [np.zeros((0, NODE_WORDS), np.uint32) for _ in range(TIERS)]
        maj = np.zeros((0, 3), np.float32)
        voxel = np.zeros(1, np.int32)
        sigma = np.zeros((1, 3), np.float32)
        lobes = np.array([[[1, 1, 1, 0, 0, 0]]], np.float32)
        weights = np.ones((1, 1), np.float32)
        material = np.zeros(1, np.uint32)
    t = (tuple(int(x) for x in dims), tuple(int(x) for x in tdims), tiers, float(level.voxel_size),
         tuple(float(x) for x in level.origin), top, nodes[0], nodes[1], nodes[2], maj, voxel,
         np.ascontiguousarray(sigma, dtype=np.float32), np.ascontiguousarray(lobes, dtype=np.float32),
         np.ascontiguousarray(weights, dtype=np.float32), np.ascontiguousarray(material, dtype=np.uint32))
    memo[(density_mode, lobe_map)] = t
    return t


def table_bytes(tables):
    """Bytes of a :func:`level_tables` tuple's walk structure (top grid, nodes, majorants,
    voxel order; not the per-voxel sigma, lobes, weights and material)."""
    return int(sum(a.nbytes for a in tables[5:11]))


# ---------------------------------------------------------------------------------------
# Lights and materials
# ---------------------------------------------------------------------------------------

def _rgb(v, name):
    a = np.asarray(v, dtype=np.float64)
    if a.ndim == 0:
        a = np.repeat(a, 3)
    if a.shape != (3,):
        raise ValueError("%s must be a number or an RGB triple, got shape %s" % (name, a.shape))
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ValueError("%s must be finite and >= 0, got %s" % (name, a.tolist()))
    return a


def envmap_cdfs(env_map):
    """Row and column cdfs of a lat-long map for ``pv_envmap_sample`` (pv/medium.h).

    Texel weight ``max(r, g, b) * sin(theta_row)``: every texel with any radiance can be
    sampled, and the sin(theta) of the lat-long area element is part of the density.

    Parameters
    ----------
    env_map : (H, W, 3) float

    Returns
    -------
    marg : (H + 1,) float32, cond : (H, W + 1) float32, power : float (integral of max(rgb) over the sphere)
    """
    H, W = env_map.shape[:2]
    theta = np.pi * (np.arange(H) + 0.5) / H
    f = env_map.max(axis=2).astype(np.float64) * np.sin(theta)[:, None]
    power = float(f.sum() * 2.0 * np.pi ** 2 / (W * H))
    if not f.sum() > 0:
        f = np.repeat(np.sin(theta)[:, None], W, axis=1)
    rows = f.sum(axis=1)
    marg = np.concatenate([[0.0], np.cumsum(rows)]) / rows.sum()
    safe = np.where(rows > 0, rows, 1.0)[:, None]
    cond = np.concatenate([np.zeros((H, 1)), np.cumsum(f, axis=1)], axis=1) / safe
    cond[rows <= 0] = np.linspace(0.0, 1.0, W + 1)
    marg[-1] = 1.0
    cond[:, -1] = 1.0
    return marg.astype(np.float32), np.ascontiguousarray(cond, dtype=np.float32), power


def _env(env):
    """(env_const (3,), env_map or None, marg, cond, power)."""
    if isinstance(env, (str, os.PathLike)):
        from .image import read_image
        env = read_image(env)
        if env.ndim == 3 and env.shape[2] == 4:
            env = env[:, :, :3]  # RGBA (pyvox's own renders, many HDRIs): the alpha plays no part
        if env.ndim != 3 or env.shape[2] != 3:
            raise ValueError("environment image must be RGB or RGBA, got shape %s" % (env.shape,))
    a = np.asarray(env, dtype=np.float64) if not np.isscalar(env) else np.float64(env)
    if np.ndim(a) <= 1:
        c = _rgb(a, "env")
        return c, None, None, None, 4.0 * np.pi * float(c.max())
    if a.ndim != 3 or a.shape[2] != 3 or a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError("env map must be an (H, W, 3) RGB lat-long array, got shape %s" % (a.shape,))
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ValueError("env map must be finite and >= 0")
    marg, cond, power = envmap_cdfs(a)
    return np.zeros(3), np.ascontiguousarray(a, dtype=np.float32), marg, cond, power


def _sun(sun):
    """(has_sun, direction (3,), omc = 1 - cos(radius), radiance (3,), power).

    ``sun`` is None, a dict with "direction" (towards the sun), "angular_radius" (degrees,
    > 0) and "color" (irradiance on a plane facing the sun, RGB), or that triple. The
    radiance inside the disc is color / solid angle, so the sun's size changes its
    shadows' softness, not its brightness.
    """
    if sun is None:
        return 0, np.zeros(3), 1.0, np.zeros(3), 0.0
    if isinstance(sun, dict):
        try:
            d, r, c = sun["direction"], sun["angular_radius"], sun.get("color", 1.0)
        except KeyError as exc:
            raise ValueError("sun needs the key %s" % exc) from exc
    else:
        try:
            d, r, c = sun
        except (TypeError, ValueError) as exc:
            raise ValueError("sun must be (direction, angular_radius_degrees, color) or a dict") from exc
    d = _vec3(d, "sun direction")
    if np.linalg.norm(d) == 0:
        raise ValueError("sun direction must be non-zero")
    r = float(r)
    if not (np.isfinite(r) and 0.0 < r < 90.0):
        raise ValueError("sun angular_radius must lie in (0, 90) degrees, got %r" % r)
    if r < MIN_SUN_RADIUS:
        raise ValueError("sun angular_radius %r degrees is below %g degrees, under which the tracer's float32 "
                         "directions cannot tell the disc's edge (use %g or more: the Sun is 0.27)"
                         % (r, MIN_SUN_RADIUS, MIN_SUN_RADIUS))
    c = _rgb(c, "sun color")
    # 1 - cos r in double and without cancellation; the tracer keeps it, not cos r, whose
    # float32 rounds to 1 below ~0.014 degrees (the disc went black there)
    omc = 2.0 * math.sin(0.5 * math.radians(r)) ** 2
    omega = 2.0 * math.pi * omc
    return 1, d / np.linalg.norm(d), omc, c / omega, float(c.max())


def _albedo(albedo, levels):
    a = np.asarray(albedo, dtype=np.float64)
    if a.ndim == 0 or a.shape == (3,):
        table = _rgb(a, "albedo")[None, :]
        if a.ndim == 1 and len(set(a.tolist())) > 1 and any(len(lev) and int(lev.material.max()) == 2 for lev in levels):
            import warnings
            warnings.warn("albedo %s is read as one RGB colour for every voxel, though the volume's material ids "
                          "are 0, 1, 2: a grey albedo per material is a (3, 1) table (np.reshape(albedo, (3, 1)))"
                          % (a.tolist(),), RuntimeWarning, stacklevel=3)
    elif a.ndim == 1:
        table = np.repeat(a[:, None], 3, axis=1)
    elif a.ndim == 2 and a.shape[1] in (1, 3):
        table = np.repeat(a, 3 // a.shape[1], axis=1)
    else:
        raise ValueError("albedo must be a number, an RGB triple or a table (M,) / (M, 1) / (M, 3) per material id, "
                         "got shape %s" % (a.shape,))
    if table.shape[0] < 1 or not np.all(np.isfinite(table)) or np.any(table < 0) or np.any(table > 1):
        raise ValueError("albedo values must lie in [0, 1]")
    if table.shape[0] > 1:
        for k, lev in enumerate(levels):
            if len(lev) and int(lev.material.max()) >= table.shape[0]:
                raise ValueError("level %d uses material id %d but the albedo table has %d rows"
                                 % (k, int(lev.material.max()), table.shape[0]))
    return np.ascontiguousarray(table, dtype=np.float32)


# ---------------------------------------------------------------------------------------
# render
# ---------------------------------------------------------------------------------------

def _fiber_roughness(beta):
    try:
        beta = float(beta)
    except (TypeError, ValueError) as exc:
        raise ValueError("fiber_roughness must be a number in [0, 1], got %r" % (beta,)) from exc
    if not 0.0 <= beta <= 1.0:
        raise ValueError("fiber_roughness must lie in [0, 1] (0: smooth fiber), got %r" % beta)
    return beta


def _threads(threads):
    if threads is None:
        try:
            return max(1, len(os.sched_getaffinity(0)))
        except AttributeError:  # pragma: no cover - not Linux
            return max(1, os.cpu_count() or 1)
    return _positive_int(threads, "threads")


def prepare(volume, camera, spp=64, lod="auto", phase="specular", albedo=0.9, env=1.0, sun=None,
            density_scale=1.0, density_mode="directional", max_depth=64, seed=0, threads=None, mis=True,
            regular_depth=REGULAR_DEPTH, fiber_roughness=FIBER_ROUGHNESS):
    """Validate :func:`render`'s arguments and pack them for the C tracer.

    Returns the argument tuple ``(levels, cam, ints, flts, env_map, marg, cond, albedo)``
    shared by ``_ext.render`` and ``_ext.tracer_probe``.
    """
    levels = _levels(volume)
    if not isinstance(camera, Camera):
        raise TypeError("camera must be a pyvox.Camera, got %s" % type(camera).__name__)
    spp = _positive_int(spp, "spp")
    if phase not in PHASES:
        raise ValueError("phase must be one of %s, got %r" % (sorted(PHASES), phase))
    if density_mode not in DENSITY_MODES:
        raise ValueError("density_mode must be one of %s, got %r" % (DENSITY_MODES, density_mode))
    if lod == "auto":
        lod_fixed = -1
    elif isinstance(lod, (int, np.integer)) and not isinstance(lod, bool):
        if not 0 <= lod < len(levels):
            raise ValueError("lod must be 'auto' or a level in [0, %d), got %d" % (len(levels), lod))
        lod_fixed = int(lod)
    else:
        raise ValueError("lod must be 'auto' or an integer level, got %r" % (lod,))
    density_scale = float(density_scale)
    if not (np.isfinite(density_scale) and density_scale >= 0):
        raise ValueError("density_scale must be finite and >= 0, got %r" % density_scale)
    if isinstance(max_depth, bool) or not isinstance(max_depth, (int, np.integer)) or max_depth < 0:
        raise ValueError("max_depth must be an integer >= 0, got %r" % (max_depth,))
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2 ** 32:
        raise ValueError("seed must be an integer in [0, 2**32), got %r" % (seed,))
    fiber_roughness = _fiber_roughness(fiber_roughness)
    if len(levels) > 16:
        raise ValueError("the tracer takes at most 16 levels, got %d" % len(levels))
    if any(lev.max_lobes > 32 for lev in levels):
        raise ValueError("the tracer takes at most 32 lobes per voxel")
    if lod_fixed >= 0:  # one level drawn: only its tables
        lev = levels[lod_fixed]
        tables, lod_fixed = (level_tables(lev, density_mode, lobe_map_for(phase, lev, levels[0]), phase),), 0
    else:
        tables = tuple(level_tables(lev, density_mode, lobe_map_for(phase, lev, levels[0]), phase) for lev in levels)
    env_const, env_map, marg, cond, env_power = _env(env)
    has_sun, sun_dir, sun_omc, sun_rad, sun_power = _sun(sun)
    p_sun = sun_power / (sun_power + env_power) if has_sun and sun_power + env_power > 0 else 0.0
    table = _albedo(albedo, levels)
    ints = np.array([camera.width, camera.height, spp, seed, max_depth, RR_DEPTH, int(bool(mis)), PHASES[phase],
                     lod_fixed, _threads(threads), TILE], np.int64)
    flts = np.concatenate([[density_scale, camera.footprint_scale, float(regular_depth), p_sun, has_sun],
                           sun_dir, [sun_omc], sun_rad, env_const,
                           [fiber_roughness]]).astype(np.float64)
    return (tables, camera._pack(), ints, flts, env_map, marg, cond, table)


def render(volume, camera, spp=64, lod="auto", phase="specular", albedo=0.9, env=1.0, sun=None,
           density_scale=1.0, density_mode="directional", max_depth=64, seed=0, threads=None, progress=True,
           mis=True, fiber_roughness=FIBER_ROUGHNESS):
    """Path-trace a sparse volume or LoD pyramid (DESIGN §6).

    Parameters
    ----------
    volume : SparseVolume, LodLevel or LodPyramid
    camera : Camera
    spp : int >= 1, samples per pixel
    lod : "auto" or int. "auto" picks, at each point of a path, the level whose voxels
        match the camera footprint ``s * 2 tan(fov/2) / height`` at path length ``s``
        (level ``floor(log2(footprint / h))``, clamped); an integer renders that level only.
    phase : {"specular", "diffuse", "fiber", "isotropic"}. SGGX microflake phases use the
        lobes as flake normals; tangent volumes are converted (:func:`convert_lobes`).
        "fiber" draws a tangent from the lobe and scatters on its cone (pv/medium.h).
    albedo : float, RGB triple, or (M,) / (M, 1) / (M, 3) table indexed by material id (three numbers
        are one RGB colour; a grey albedo per material of three materials is (3, 1): it warns)
    env : float, RGB triple, (H, W, 3) lat-long radiance array, or an image path
    sun : None, dict(direction, angular_radius (degrees), color (irradiance RGB)), or that triple
    density_scale : float >= 0, multiplies every extinction
    density_mode : {"directional", "isotropic"}, sigma_t(w) = sum_a w_a^2 sigma_a or the mean of the axes
    max_depth : int >= 0, most scattering events per path (0: transmittance only)
    seed : int in [0, 2**32)
    threads : int or None (all available cores); images are identical for any value
    progress : bool, show a tqdm bar
    mis : bool, light sampling with MIS (power heuristic); False: phase sampling only
    fiber_roughness : float in [0, 1], the fiber phase's longitudinal roughness: ``wo . t``
        spreads about the smooth cone's ``-wi . t`` with a tent of this half-width (folded at
        +-1; reciprocal, energy conserving). 0 is the smooth fiber, a delta on the cone that
        light sampling cannot reach, so a small sun is found only by phase sampling (noisy).

    Returns
    -------
    (height, width, 4) float32: linear RGB radiance and alpha (the fraction of camera
    rays that meet the medium, an estimate of 1 - transmittance).
    """
    from .native import ext
    args = prepare(volume, camera, spp, lod, phase, albedo, env, sun, density_scale, density_mode, max_depth,
                   seed, threads, mis, fiber_roughness=fiber_roughness)
    out = np.zeros((camera.height, camera.width, 4), np.float32)
    counter = np.zeros(3, np.int64)  # pixels done, cancel flag, non-finite samples dropped
    lib = ext()
    failure = []

    def run():
        try:
            lib.render(*args, out, counter)
        except BaseException as exc:  # re-raised in the caller's thread
            failure.append(exc)

    # the tracer runs on a thread, with or without the bar, so that the caller's thread can
    # take Ctrl-C (a C call from this thread holds Python's signal handling until it returns)
    worker = threading.Thread(target=run, daemon=True)
    total = camera.width * camera.height
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=total, unit="px", desc="render")
    else:
        bar = None
    try:
        worker.start()
        try:
            while worker.is_alive():
                worker.join(0.1)
                if bar is not None:
                    bar.update(int(counter[0]) - bar.n)
        except KeyboardInterrupt:
            counter[1] = 1  # the C workers stop after their current tile
            worker.join()
            raise
        if bar is not None:
            bar.update(int(counter[0]) - bar.n)
    finally:
        if bar is not None:
            bar.close()
    if failure:
        raise failure[0]
    if counter[2]:
        warnings.warn("render: %d of %d samples were NaN or Inf (radiance past float32's range, or broken volume "
                      "data) and counted as 0, which darkens their pixels" % (int(counter[2]), total * spp),
                      RuntimeWarning, stacklevel=2)
    return out
