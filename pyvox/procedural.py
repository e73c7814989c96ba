"""Procedural microgeometry as :class:`~pyvox.curves.Curves`: woven fabric, plied yarns, hair.

Fabric (:func:`fabric`) is a plain weave of warp yarns (along x) and weft yarns (along
y), each a bundle of plies twisted about the yarn axis, each ply a bundle of fibers
twisted about the ply axis with a radial density as in Zhao, Luan and Bala 2016
("Fitting procedural yarn models for realistic cloth rendering"):
``p(R) = (1 - 2 eps) ((e - e^(R/R_ply)) / (e - 1))^beta + eps`` over the ply disc.
The yarn centres carry a sinusoidal crimp (warp and weft alternate over and under), and
every fiber point gets the crimp direction as its normal (the paper's "main direction of
crimp offset displacement"). The flat patch is then bent isometrically in the xz-plane:
``"folded"`` over a cylinder, ``"hanging"`` into sinusoidal folds (a curtain whose folds
run along y).

Table 3 node counts. The paper's "nodes" are what its vertex map (§3.1) registers per
block and what the sampling step interpolates with 4 control points each: Catmull-Rom
segments. Subdivisions (60) are the samples taken along each node, so samples = nodes x
60. :data:`TABLE3` holds parameter sets whose segment counts (:func:`fabric_size`, computed
without generating) are within 0.2% of the paper's 8,359,496 / 8,227,286 / 163,237,089;
with 150 fibers a yarn (3 plies x 50) the control-point count differs from the segment
count by one point a fiber (0.1%), so either reading of "nodes" gives the same table.

Randomness comes from ``numpy.random.default_rng([seed, yarn])``: a yarn's fibers do not
depend on which chunk generates them, so ``chunks`` never changes the output.
"""
import math

import numpy as np

from .curves import Curves

#: The paper's Table 3 node counts.
PAPER_TABLE3_NODES = {"flat": 8_359_496, "folded": 8_227_286, "hanging": 163_237_089}
#: Parameters of :func:`fabric` that reproduce those counts (150 fibers a yarn).
TABLE3 = {
    "flat": dict(n_warp=30, n_weft=32, plies=3, fibers_per_ply=50, points_per_spacing=29),
    "folded": dict(n_warp=32, n_weft=33, plies=3, fibers_per_ply=50, points_per_spacing=26),
    "hanging": dict(n_warp=125, n_weft=128, plies=3, fibers_per_ply=50, points_per_spacing=34),
}
#: Samples per node in the paper's Table 3.
TABLE3_SUBDIVISIONS = 60
_KINDS = ("flat", "folded", "hanging")


def _positive_int(value, name, minimum=1):
    try:
        whole = not isinstance(value, (bool, np.bool_)) and math.isfinite(value) and int(value) == value
    except (TypeError, ValueError, OverflowError):
        whole = False
    if not whole or value < minimum:
        raise ValueError("%s must be an integer >= %d, got %r" % (name, minimum, value))
    return int(value)


def _finite(value, name):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError("%s must be a number, got %r" % (name, value)) from None
    if not math.isfinite(v):
        raise ValueError("%s must be finite, got %r" % (name, value))
    return v


def _seed(seed):
    return _positive_int(seed, "seed", 0)


def _positive(value, name, allow_zero=False):
    v = float(value)
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ValueError("%s must be finite and %s 0, got %r" % (name, ">=" if allow_zero else ">", value))
    return v


def fabric_size(n_warp=4, n_weft=4, plies=3, fibers_per_ply=8, points_per_spacing=8,
                subdivisions=TABLE3_SUBDIVISIONS, kind="flat"):
    """Sizes of :func:`fabric` with these parameters, computed without generating it.

    Returns
    -------
    dict with ``curves`` (fibers), ``points``, ``segments`` (nodes), ``samples``
    (segments x subdivisions), ``fibers_per_yarn`` and ``yarns``
    """
    if kind not in _KINDS:
        raise ValueError("kind must be one of %s, got %r" % (_KINDS, kind))
    nw, nf = _positive_int(n_warp, "n_warp"), _positive_int(n_weft, "n_weft")
    f = _positive_int(plies, "plies") * _positive_int(fibers_per_ply, "fibers_per_ply")
    k = _positive_int(points_per_spacing, "points_per_spacing")
    segments = f * (nw * nf * k + nf * nw * k)
    return {"yarns": nw + nf, "fibers_per_yarn": f, "curves": f * (nw + nf),
            "points": segments + f * (nw + nf), "segments": segments,
            "samples": segments * _positive_int(subdivisions, "subdivisions")}


def fabric(kind="flat", n_warp=4, n_weft=4, spacing=1.0, yarn_radius=0.3, crimp=None, plies=3,
           fibers_per_ply=8, fiber_radius=None, ply_twist=0.5, fiber_twist=1.0, density_eps=0.1,
           density_beta=2.0, points_per_spacing=8, fold_angle=math.pi, fold_radius=None,
           fold_wavelength=None, fold_amplitude=1.0, seed=0, chunks=False):
    """A woven patch of explicit fibers.

    Parameters
    ----------
    kind : {"flat", "folded", "hanging"}
    n_warp, n_weft : int, yarns along x (warp) and along y (weft)
    spacing : float, distance between neighbouring yarn centres; the patch is
        ``n_weft * spacing`` by ``n_warp * spacing`` before bending
    yarn_radius : float, radius of a yarn's cross-section
    crimp : float, amplitude of the yarn centres' sine (default ``yarn_radius``: warp and
        weft touch at the crossings)
    plies, fibers_per_ply : int, plies a yarn and fibers a ply
    fiber_radius : float, default ``0.8 * ply_radius / sqrt(fibers_per_ply)``
    ply_twist : float, turns of the plies about the yarn axis per unit length
    fiber_twist : float, turns of the fibers about their ply axis per unit length
    density_eps, density_beta : float, Zhao et al.'s radial fiber density
    points_per_spacing : int, control points a fiber gets per yarn spacing
    fold_angle, fold_radius : "folded": the arc wrapped over the cylinder (radians)
        and its radius (default: half the patch length wraps it)
    fold_wavelength, fold_amplitude : "hanging": fold period (default a quarter of
        the patch length) and the largest slope angle of the folds (radians)
    seed : int
    chunks : bool or int, when true return an iterator of Curves, ``chunks`` yarns
        each (``True``: one), warp yarns first; the huge Table 3 "hanging" patch fits
        memory this way

    Returns
    -------
    Curves (or an iterator of Curves), material id 0 for warp fibers and 1 for weft,
    crimp normals per point, fiber radius per curve. Sizes: :func:`fabric_size`.
    """
    size = fabric_size(n_warp, n_weft, plies, fibers_per_ply, points_per_spacing, kind=kind)
    spacing = _positive(spacing, "spacing")
    yarn_radius = _positive(yarn_radius, "yarn_radius")
    crimp = yarn_radius if crimp is None else _positive(crimp, "crimp", allow_zero=True)
    length_x, length_y = int(n_weft) * spacing, int(n_warp) * spacing
    geo = dict(spacing=spacing, yarn_radius=yarn_radius, crimp=crimp, plies=int(plies),
               fibers_per_ply=int(fibers_per_ply), ply_twist=_finite(ply_twist, "ply_twist"),
               fiber_twist=_finite(fiber_twist, "fiber_twist"),
               eps=_positive(density_eps, "density_eps", allow_zero=True),
               beta=_positive(density_beta, "density_beta"), k=int(points_per_spacing),
               n_warp=int(n_warp), n_weft=int(n_weft), seed=_seed(seed))
    geo["fiber_radius"] = (_positive(fiber_radius, "fiber_radius") if fiber_radius is not None else
                           0.8 * _ply_geometry(yarn_radius, int(plies))[1] / math.sqrt(int(fibers_per_ply)))
    profile = _Profile(kind, length_x, fold_angle, fold_radius, fold_wavelength, fold_amplitude)
    per = 1 if chunks is True else (_positive_int(chunks, "chunks") if chunks else size["yarns"])
    pieces = _fabric_chunks(geo, profile, size["yarns"], per)
    return pieces if chunks else Curves.concatenate(list(pieces))


def _fabric_chunks(geo, profile, n_yarns, per):
    for first in range(0, n_yarns, per):
        yield Curves.concatenate([_yarn(geo, profile, y) for y in range(first, min(first + per, n_yarns))])


def _ply_geometry(yarn_radius, plies):
    """(distance of ply centres from the yarn axis, ply radius): plies packed in a ring."""
    if plies == 1:
        return 0.0, yarn_radius
    s = math.sin(math.pi / plies)
    r = yarn_radius * s / (1 + s)
    return yarn_radius - r, r


def _radial_samples(rng, n, eps, beta):
    """n points on the unit disc with Zhao et al.'s density in R (rejection sampling)."""
    out = np.empty((0, 2))
    while out.shape[0] < n:
        m = 2 * (n - out.shape[0]) + 16
        r = np.sqrt(rng.random(m))
        a = 2 * np.pi * rng.random(m)
        p = (1 - 2 * eps) * ((np.e - np.exp(r)) / (np.e - 1)) ** beta + eps
        keep = rng.random(m) * max(1 - eps, eps) < p
        out = np.concatenate([out, np.stack([r * np.cos(a), r * np.sin(a)], axis=1)[keep]])
    return out[:n]


def _yarn(geo, profile, yarn):
    """Fibers of one yarn: warp yarns are 0..n_warp-1, weft yarns follow."""
    sp, k = geo["spacing"], geo["k"]
    warp = yarn < geo["n_warp"]
    j = yarn if warp else yarn - geo["n_warp"]
    crossings = geo["n_weft"] if warp else geo["n_warp"]
    s = np.linspace(0.0, crossings * sp, crossings * k + 1)
    # Centre line and its crimp in the flat patch: z = +-crimp cos(pi (s/spacing - 1/2) + pi j).
    phase = np.pi * (s / sp - 0.5) + np.pi * j
    sign = 1.0 if warp else -1.0
    z = sign * geo["crimp"] * np.cos(phase)
    dz = -sign * geo["crimp"] * np.pi / sp * np.sin(phase)
    along = np.stack([np.ones_like(s), dz], axis=1) / np.sqrt(1 + dz * dz)[:, None]  # (along, z)
    # Cross-section axes: N = crimp direction (z made perpendicular), B = the in-plane side.
    n_al, n_z = -along[:, 1] * along[:, 0], 1 - along[:, 1] ** 2
    nn = np.sqrt(n_al ** 2 + n_z ** 2)
    n_al, n_z = n_al / nn, n_z / nn

    rng = np.random.default_rng([geo["seed"], yarn])
    plies, fpp = geo["plies"], geo["fibers_per_ply"]
    ply_c, ply_r = _ply_geometry(geo["yarn_radius"], plies)
    disc = _radial_samples(rng, plies * fpp, geo["eps"], geo["beta"]) * ply_r
    r_f = np.hypot(disc[:, 0], disc[:, 1])[:, None]
    theta0 = np.arctan2(disc[:, 1], disc[:, 0])[:, None]
    ply_of = np.repeat(np.arange(plies), fpp)[:, None]
    start = 2 * np.pi * rng.random()
    phi = start + 2 * np.pi * ply_of / plies + 2 * np.pi * geo["ply_twist"] * s[None, :]
    theta = theta0 + phi + 2 * np.pi * geo["fiber_twist"] * s[None, :]
    u = ply_c * np.cos(phi) + r_f * np.cos(theta)  # along N
    v = ply_c * np.sin(phi) + r_f * np.sin(theta)  # along B (the in-plane side axis)

    # Flat-patch coordinates (x, y, z) of every fiber point, then the bend.
    side = (j + 0.5) * sp
    a_flat, z_flat = s[None, :] + u * n_al[None, :], z[None, :] + u * n_z[None, :]
    if warp:
        x, y = a_flat, np.broadcast_to(side, a_flat.shape) - v
        nx, ny = np.broadcast_to(n_al, x.shape), np.zeros_like(x)
    else:
        x, y = np.broadcast_to(side, a_flat.shape) + v, a_flat
        nx, ny = np.zeros_like(x), np.broadcast_to(n_al, x.shape)
    nz = np.broadcast_to(n_z, x.shape)
    pts, nrm = profile.bend(x, y, z_flat, nx, ny, nz)
    f = plies * fpp
    return Curves(pts.reshape(-1, 3), np.full(f, s.shape[0]), np.full(f, geo["fiber_radius"]),
                  normals=nrm.reshape(-1, 3), material_ids=np.full(f, 0 if warp else 1))


class _Profile:
    """Isometric bend of the patch in the xz-plane: arc length x -> (P(x), slope psi(x))."""

    def __init__(self, kind, length, fold_angle, fold_radius, fold_wavelength, fold_amplitude):
        if kind not in _KINDS:
            raise ValueError("kind must be one of %s, got %r" % (_KINDS, kind))
        self.kind = kind
        if kind == "flat":
            return
        grid = np.linspace(-length, 2 * length, 3 * 16384 + 1)  # fibers stick out past the ends
        if kind == "folded":
            angle = _positive(fold_angle, "fold_angle")
            radius = length / (2 * angle) if fold_radius is None else _positive(fold_radius, "fold_radius")
            psi = -np.clip((grid - length / 2) / radius, -angle / 2, angle / 2)
        else:
            lam = length / 4 if fold_wavelength is None else _positive(fold_wavelength, "fold_wavelength")
            psi = _positive(fold_amplitude, "fold_amplitude", allow_zero=True) * np.sin(2 * np.pi * grid / lam)
        # Positions by the cumulative trapezoid rule, anchored at x = 0.
        step = grid[1] - grid[0]
        px = np.concatenate([[0], np.cumsum(0.5 * step * (np.cos(psi[1:]) + np.cos(psi[:-1])))])
        pz = np.concatenate([[0], np.cumsum(0.5 * step * (np.sin(psi[1:]) + np.sin(psi[:-1])))])
        zero = np.searchsorted(grid, 0.0)
        self.grid, self.psi, self.px, self.pz = grid, psi, px - px[zero], pz - pz[zero]

    def bend(self, x, y, z, nx, ny, nz):
        """Map flat points (x, y, z) and vectors (nx, ny, nz); returns (..., 3) float32 arrays."""
        if self.kind == "flat":
            return (np.stack([x, y, z], axis=-1).astype(np.float32),
                    np.stack([nx, ny, nz], axis=-1).astype(np.float32))
        psi = np.interp(x, self.grid, self.psi)
        c, s = np.cos(psi), np.sin(psi)
        px, pz = np.interp(x, self.grid, self.px), np.interp(x, self.grid, self.pz)
        pts = np.stack([px - z * s, y, pz + z * c], axis=-1)
        nrm = np.stack([nx * c - nz * s, ny, nx * s + nz * c], axis=-1)
        return pts.astype(np.float32), nrm.astype(np.float32)


def fibers_from_yarns(curves, plies=3, fibers_per_ply=16, yarn_radius=None, fiber_radius=None,
                      ply_twist=0.5, fiber_twist=1.0, density_eps=0.1, density_beta=2.0,
                      points_per_segment=4, seed=0):
    """Expand yarn centre curves into explicit fibers (plies twisted about the yarn axis).

    The centre curves are resampled (``points_per_segment``), framed by parallel
    transport (or their given normals), and every fiber follows
    ``c(s) + u(s) N(s) + v(s) B(s)`` with ``(u, v)`` the ply-and-fiber helix of
    :func:`fabric`, ``s`` the arc length. Closed yarns stay closed: their twists are
    rounded to a whole number of turns over the loop.

    Parameters
    ----------
    curves : Curves, yarn centre lines (e.g. ``Curves.load(".../knittube.bcc")``)
    plies, fibers_per_ply : int
    yarn_radius : float, default the curves' own radius (which must then be > 0)
    fiber_radius : float, default ``0.8 * ply_radius / sqrt(fibers_per_ply)``
    ply_twist, fiber_twist : float, turns per unit length
    density_eps, density_beta : float, radial fiber density (see :func:`fabric`)
    points_per_segment : int, fiber control points per yarn segment
    seed : int

    Returns
    -------
    Curves, ``plies * fibers_per_ply`` fibers per yarn, yarn after yarn; material ids,
    closed flags and (as normals) the yarn frame normals are inherited.
    """
    if not isinstance(curves, Curves):
        raise TypeError("curves must be a pyvox.Curves, got %s" % type(curves).__name__)
    plies = _positive_int(plies, "plies")
    fpp = _positive_int(fibers_per_ply, "fibers_per_ply")
    if curves.n_curves == 0:
        raise ValueError("fibers_from_yarns: the yarn curves are empty")
    ply_twist, fiber_twist = _finite(ply_twist, "ply_twist"), _finite(fiber_twist, "fiber_twist")
    seed = _seed(seed)
    if yarn_radius is None:
        if curves.n_points and curves.radius.min() <= 0:
            raise ValueError("the yarn curves have zero radius: pass yarn_radius")
        r_yarn = None
    else:
        r_yarn = _positive(yarn_radius, "yarn_radius")
    dense = curves.resample(_positive_int(points_per_segment, "points_per_segment"))
    pts = dense.world_points()
    tangent = dense.point_tangents()
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-300)
    normal = dense.frame_normals().astype(np.float64)
    binormal = np.cross(tangent, normal)
    yr = dense.radius.astype(np.float64) if r_yarn is None else np.full(dense.n_points, r_yarn)
    f = plies * fpp
    pieces = []
    for c in range(dense.n_curves):
        o, n = int(dense.offsets[c]), int(dense.counts[c])
        seg = np.linalg.norm(np.diff(pts[o:o + n], axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        pt, ft = float(ply_twist), float(fiber_twist)
        if dense.closed[c]:
            loop = s[-1] + np.linalg.norm(pts[o] - pts[o + n - 1])
            pt, ft = round(pt * loop) / loop, round(ft * loop) / loop
        rng = np.random.default_rng([int(seed), c])
        ply_c, ply_r = _ply_geometry(1.0, plies)
        disc = _radial_samples(rng, f, _positive(density_eps, "density_eps", True),
                               _positive(density_beta, "density_beta")) * ply_r
        r_f = np.hypot(disc[:, 0], disc[:, 1])[:, None]
        phi = (2 * np.pi * rng.random() + 2 * np.pi * np.repeat(np.arange(plies), fpp)[:, None] / plies
               + 2 * np.pi * pt * s[None, :])
        theta = np.arctan2(disc[:, 1], disc[:, 0])[:, None] + phi + 2 * np.pi * ft * s[None, :]
        scale = yr[o:o + n][None, :]
        u = scale * (ply_c * np.cos(phi) + r_f * np.cos(theta))
        v = scale * (ply_c * np.sin(phi) + r_f * np.sin(theta))
        fib = pts[o:o + n][None] + u[..., None] * normal[o:o + n][None] + v[..., None] * binormal[o:o + n][None]
        pieces.append((fib.reshape(-1, 3), np.broadcast_to(normal[o:o + n], (f, n, 3)).reshape(-1, 3),
                       (scale[0] if fiber_radius is None else None)))
    counts = np.repeat(dense.counts, f)
    if fiber_radius is None:
        # Default: scales with the yarn radius, per point.
        radius = np.concatenate([np.tile(p[2], f) for p in pieces]) * 0.8 * _ply_geometry(1.0, plies)[1] / math.sqrt(fpp)
    else:
        radius = _positive(fiber_radius, "fiber_radius")
    return Curves(np.concatenate([p[0] for p in pieces]) if pieces else np.zeros((0, 3)), counts, radius,
                  normals=np.concatenate([p[1] for p in pieces]) if pieces else np.zeros((0, 3)),
                  material_ids=np.repeat(dense.material_ids, f), closed=np.repeat(dense.closed, f))


def hair(n_strands=500, points_per_strand=16, length=1.0, scalp_radius=1.0, cap_angle=1.2,
         gravity=2.0, curl_radius=0.03, curl_turns=3.0, radius=0.004, seed=0):
    """A procedural hairstyle: strands grown from a spherical scalp cap, bent by gravity, curled.

    Roots are uniform on the cap of half-angle ``cap_angle`` about +y; each strand starts
    along the scalp normal, turns towards -y at a rate ``gravity`` (per unit length),
    never enters the scalp, and winds ``curl_turns`` helix turns of radius growing to
    ``curl_radius`` about its own parallel-transport frame. Lengths vary by +-20%.

    Returns
    -------
    Curves, ``n_strands`` open curves of ``points_per_strand`` points, radius ``radius``
    """
    n = _positive_int(n_strands, "n_strands")
    m = _positive_int(points_per_strand, "points_per_strand", 2)
    length, scalp = _positive(length, "length"), _positive(scalp_radius, "scalp_radius")
    cap = _positive(cap_angle, "cap_angle")
    g = _positive(gravity, "gravity", allow_zero=True)
    rng = np.random.default_rng(_seed(seed))
    cos_t = 1 - rng.random(n) * (1 - math.cos(min(cap, math.pi)))
    sin_t = np.sqrt(1 - cos_t ** 2)
    az = 2 * np.pi * rng.random(n)
    root_n = np.stack([sin_t * np.cos(az), cos_t, sin_t * np.sin(az)], axis=1)
    step = (length * (0.8 + 0.4 * rng.random(n)) / (m - 1))[:, None]
    pts = np.empty((n, m, 3))
    pts[:, 0] = root_n * scalp
    d = root_n.copy()
    down = np.array([0.0, -1.0, 0.0])
    for i in range(1, m):
        d = d + g * step * down
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        p = pts[:, i - 1] + step * d
        rad = np.linalg.norm(p, axis=1, keepdims=True)
        pts[:, i] = np.where(rad < scalp * 1.01, p / rad * scalp * 1.01, p)
    base = Curves(pts.reshape(-1, 3), np.full(n, m), radius)
    t = base.point_tangents()
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-300)
    nrm = base.frame_normals().astype(np.float64)
    bin_ = np.cross(t, nrm)
    w = np.linspace(0.0, 1.0, m)[None, :]
    ang = (2 * np.pi * _positive(curl_turns, "curl_turns", True) * w + 2 * np.pi * rng.random(n)[:, None]).reshape(-1)
    amp = (_positive(curl_radius, "curl_radius", True) * np.minimum(1.0, 3 * w) * np.ones((n, 1))).reshape(-1, 1)
    curled = base.world_points() + amp * (np.cos(ang)[:, None] * nrm + np.sin(ang)[:, None] * bin_)
    return Curves(curled, np.full(n, m), radius)
