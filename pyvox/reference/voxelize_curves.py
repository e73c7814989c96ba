"""numpy reference of the curve voxelization kernels (curve_prepare.cl, curve_emit.cl).

Every float32 operation of ``pv/curve.h`` and the kernels is restated here in the same
order (the kernels are built without fused multiply-adds), so pieces, sample counts,
sample positions, L3 cells and weights agree bit for bit; the stages after emission are
:func:`pyvox.reference.voxelize.voxelize_samples`, shared with the triangles. Inputs are
the grid-space arrays the host uploads (control points, span table, radius in voxels,
frame normals). Slow on purpose: one line per equation.
"""
import numpy as np

from .voxelize import voxelize_samples

f32 = np.float32
_PI = f32(np.pi)
_THIRD = f32(1) / f32(3)


# ---- pv/vec3.h on (n, 3) float32 arrays ------------------------------------------------

def _dot(a, b):
    return (a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]) + a[:, 2] * b[:, 2]


def _len(a):
    return np.sqrt(_dot(a, a))


def _scale(a, s):
    return a * np.asarray(s, f32).reshape(-1, 1)


def _normalize(a):
    l2 = _dot(a, a)
    ok = l2 > f32(1e-30)
    inv = f32(1) / np.sqrt(np.where(ok, l2, f32(1)))
    return np.where(ok[:, None], _scale(a, inv), np.array([0, 0, 1], f32))


def _cross(a, b):
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], 1)


# ---- pv/curve.h --------------------------------------------------------------------------

#: control points a chunk (pv/curve.h PV_CP_CHUNK)
CP_CHUNK = 8


def span_origin(seg, corg):
    """The origin cell ((n, 3) int64) of spans ``seg``: that of their p1's chunk of control
    points (pv/curve.h pv_load_span_at); zeros when ``corg`` is None (grid coordinates)."""
    seg = np.asarray(seg)
    if corg is None:
        return np.zeros((len(seg), 3), np.int64)
    return np.asarray(corg, np.int64)[seg[:, 1] // CP_CHUNK]


def span_coefficients(cp, seg, corg=None):
    """``(p1, a1, a2, a3)`` of spans ``seg`` ((n, 4) indices into (P, 3) float32 ``cp``),
    from each span's origin cell when ``cp`` is stored from the chunks' cells ``corg``
    ((P / 8, 3) int, ``pyvox.voxelize_curves.to_grid_cells``; None: grid coordinates)."""
    cp = np.asarray(cp, f32)
    p0, p1, p2, p3 = (cp[seg[:, k]] for k in range(4))
    if corg is not None:  # pv_cp_from: another chunk's point adds the exact difference of the two cells
        corg = np.asarray(corg, np.int64)
        c1 = seg[:, 1] // CP_CHUNK
        o = corg[c1]

        def moved(p, k):
            c = seg[:, k] // CP_CHUNK
            return np.where((c == c1)[:, None], p, p + (corg[c] - o).astype(f32))
        p0, p2, p3 = moved(p0, 0), moved(p2, 2), moved(p3, 3)
    d0, d2, d3 = p0 - p1, p2 - p1, p3 - p1
    a1 = (d2 - d0) * f32(0.5)
    a2 = ((d0 * f32(2) + d2 * f32(4)) - d3) * f32(0.5)
    a3 = (d3 - (d0 + d2 * f32(3))) * f32(0.5)
    return p1, a1, a2, a3


def span_offset(co, t):
    _, a1, a2, a3 = co
    return _scale(a1 + _scale(a2 + _scale(a3, t), t), t)


def span_deriv(co, t):
    _, a1, a2, a3 = co
    return a1 + _scale(a2 * f32(2) + _scale(a3 * f32(3), t), t)


def piece_hull(co, t0, dt):
    """Speed bound and Bezier-control box of pieces ``[t0, t0 + dt]`` (pv_piece_hull).

    Returns
    -------
    v : (n,) float32, lo, hi : (n, 3) float32
    """
    p1, _, a2, a3 = co
    t0, dt = np.asarray(t0, f32), np.asarray(dt, f32)
    c0 = span_offset(co, t0)
    A1 = _scale(span_deriv(co, t0), dt)
    A2 = _scale(a2 + _scale(a3, f32(3) * t0), dt * dt)
    A3 = _scale(a3, (dt * dt) * dt)
    D1 = A1 + A2
    D2 = D1 + (A2 + A3 * f32(3))
    v = np.fmax(_len(A1), np.fmax(_len(D1), _len(D2)))
    b1 = c0 + A1 * _THIRD
    b3 = c0 + (A1 + (A2 + A3))
    b2 = b3 - D2 * _THIRD
    lo = p1 + np.fmin(np.fmin(c0, b1), np.fmin(b2, b3))
    hi = p1 + np.fmax(np.fmax(c0, b1), np.fmax(b2, b3))
    return v, lo, hi


def piece_first(j, k, n):
    """First sample of piece j of k when a span has n fixed samples (pv_piece_first)."""
    j, k = np.asarray(j, np.int64), np.asarray(k, np.int64)
    return (2 * j * int(n) + k - 1) // (2 * k)


def piece_range(part):
    part = np.asarray(part, np.uint32)
    j, k = (part & np.uint32(0xFFFF)).astype(f32), (part >> np.uint32(16)).astype(f32)
    return j / k, f32(1) / k


# ---- curve_prepare.cl --------------------------------------------------------------------

def split_counts(cp, seg, max_len, corg=None):
    """Pieces per span (curve_split): ``ceil(v / max_len)`` when the speed bound exceeds it
    (with fixed subdivisions too: pieces that draw none of the span's samples are skipped,
    :func:`curve_prepare`)."""
    n = len(seg)
    v, _, _ = piece_hull(span_coefficients(cp, seg, corg), np.zeros(n, f32), np.ones(n, f32))
    big = (v > f32(max_len)) & np.isfinite(v)
    k = np.fmin(np.ceil(np.where(big, v, f32(0)) / f32(max_len)), f32(65535))
    k = np.where(big, k, 1).astype(np.uint32)
    return k


def nodes(parts):
    """Span and packed piece ``j | k << 16`` of every node, from :func:`split_counts`."""
    parts = np.asarray(parts, np.int64)
    node_seg = np.repeat(np.arange(len(parts), dtype=np.uint32), parts)
    j = np.arange(int(parts.sum())) - np.repeat(np.cumsum(parts) - parts, parts)
    return node_seg, (j | (np.repeat(parts, parts) << 16)).astype(np.uint32)


def curve_prepare(cp, seg, node_seg, node_part, radius, rate8, subdivisions, disc_max, corg=None):
    """Steps ``n_t`` and cross-section points ``n_d`` per node (0, 1 for skipped nodes).

    Returns
    -------
    nt, nd : (m,) int64
    """
    s = np.asarray(seg)[node_seg]
    t0, dt = piece_range(node_part)
    v, _, _ = piece_hull(span_coefficients(cp, s, corg), t0, dt)
    live = (v > 0) & np.isfinite(v)
    rate8 = f32(rate8)
    if subdivisions:
        part = np.asarray(node_part, np.int64)
        j, k = part & 0xFFFF, part >> 16
        nt = piece_first(j + 1, k, subdivisions) - piece_first(j, k, subdivisions)
        nd = np.ones(len(s), np.int64)
    else:
        nt = np.clip(np.ceil(np.where(live, v, 0) * rate8), 1, 65535).astype(np.int64)
        r = np.fmax(radius[s[:, 1]], radius[s[:, 2]])
        area = ((_PI * r) * r) * (rate8 * rate8)
        nd = np.where(area > 1, np.fmin(np.ceil(area), f32(disc_max)), 1).astype(np.int64)
    live &= nt > 0  # a piece with none of a span's fixed samples: skipped
    return np.where(live, nt, 0), np.where(live, nd, 1)


def block_ranges(cp, seg, node_seg, node_part, radius, V, nb, grow, corg=None):
    """Inclusive block ranges ``lo, hi`` ((m, 3) int64) of each node's grown box."""
    s = np.asarray(seg)[node_seg]
    t0, dt = piece_range(node_part)
    _, a, b = piece_hull(span_coefficients(cp, s, corg), t0, dt)
    g = (np.fmax(radius[s[:, 1]], radius[s[:, 2]]) + f32(grow))[:, None]
    inv = f32(1) / f32(V)
    nb = np.asarray(nb, np.int64)
    ob = span_origin(s, corg) // int(V)  # the cells are multiples of V
    lo = np.clip(ob + np.floor((a - g) * inv).astype(np.int64), 0, nb - 1)
    hi = np.clip(ob + np.floor((b + g) * inv).astype(np.int64), 0, nb - 1)
    return lo, hi


# ---- curve_emit.cl ---------------------------------------------------------------------

def speed_bound(cp, seg, corg=None):
    """The largest span speed bound |c'(t)| <= max of the derivative's Bezier controls
    ((p2 - p0) / 2, 3 (p2 - p1) - (p3 - p1) / 2 - (p2 - p0) / 2, (p3 - p1) / 2), in grid units,
    float64 (bindings/curves.c pv_speed_bound from the world points)."""
    seg = np.asarray(seg, np.int64)
    g = np.asarray(cp, np.float64)
    if corg is not None:
        g = g + np.repeat(np.asarray(corg, np.float64), CP_CHUNK, axis=0)[:len(g)]
    p0, p1, p2, p3 = (g[seg[:, k]] for k in range(4))
    c0, c2 = 0.5 * (p2 - p0), 0.5 * (p3 - p1)
    c1 = 3.0 * (p2 - p1) - c0 - c2
    return float(np.sqrt(max((c * c).sum(axis=1).max() for c in (c0, c1, c2))))


def sample_curves(cp, seg, node_seg, node_part, nt, nd, radius, normals, disc, rate8, use_normals,
                  subdivisions=None, corg=None, weight_divisor=1.0):
    """Every sample of every node, in the kernel's order (node, step, disc point).

    Returns
    -------
    q : (N, 3) float32 positions (from the span's origin cell with ``corg``: add
    ``span_origin(seg[node_seg[node]], corg)``), d : (N, 3) float32 orientation (T or N),
    wq : (N,) float64 quantised weight, node : (N,) int64
    """
    cp = np.asarray(cp, f32)
    rate8 = f32(rate8)
    nt, nd = np.asarray(nt, np.int64), np.asarray(nd, np.int64)
    # one row per step
    step_node = np.repeat(np.arange(len(nt)), nt)
    it = (np.arange(len(step_node)) - np.repeat(np.cumsum(nt) - nt, nt)).astype(f32)
    s = np.asarray(seg)[np.asarray(node_seg)[step_node]]
    part = np.asarray(node_part, np.uint32)[step_node]
    pj, pk = (part & np.uint32(0xFFFF)), (part >> np.uint32(16))
    snt, snd = nt[step_node], nd[step_node]
    co = span_coefficients(cp, s, corg)
    if subdivisions:
        first = piece_first(pj, pk, subdivisions)
        t = ((first + it.astype(np.int64)).astype(f32) + f32(0.5)) / f32(subdivisions)
        len_scale = np.full(len(t), f32(float(rate8) / weight_divisor) / f32(subdivisions), f32)
    else:
        t = (pj.astype(f32) + (it + f32(0.5)) / snt.astype(f32)) / pk.astype(f32)
        len_scale = rate8 / (snt.astype(np.uint32) * pk).astype(f32)
    c = co[0] + span_offset(co, t)
    d = span_deriv(co, t)
    wl = np.fmin(_len(d) * len_scale, f32(1))
    T = _normalize(d)
    r = radius[s[:, 1]] + t * (radius[s[:, 2]] - radius[s[:, 1]])
    if normals is not None:
        na, nb = normals[s[:, 1]], normals[s[:, 2]]
        N = na + _scale(nb - na, t)
        N = _normalize(N - _scale(T, _dot(N, T)))
        B = _cross(T, N)
    area_scale = (rate8 * rate8) / snd.astype(f32)
    wa = np.where(snd > 1, np.fmin(((_PI * r) * r) * area_scale, f32(1)), f32(1))
    wq = np.clip(np.floor((wl * wa) * f32(65535) + f32(0.5)), 1, 65535) / 65535.0
    o = N if use_normals else T
    # one row per sample
    rep = snd
    row = np.repeat(np.arange(len(step_node)), rep)
    p = np.arange(len(row)) - np.repeat(np.cumsum(rep) - rep, rep)
    q = c[row]
    disc_rows = snd[row] > 1
    if disc_rows.any():
        k = row[disc_rows]
        pp = p[disc_rows]
        rho = r[k] * np.sqrt((pp.astype(f32) + f32(0.5)) / snd[k].astype(f32))
        idx = pp + it[k].astype(np.int64)
        cq, sq = disc[idx, 0], disc[idx, 1]
        q = q.copy()
        q[disc_rows] = c[k] + (_scale(N[k], rho * cq) + _scale(B[k], rho * sq))
    return q, o[row], wq[row], step_node[row]


def sample_runs(q, node, dims, chunk=64, org=None):
    """The record of each sample (curve_emit.cl): the samples of one chunk of ``chunk``
    consecutive samples of a node that fall in one voxel are one group.

    Parameters
    ----------
    q : (N, 3) float32 positions, node : (N,) int, in :func:`sample_curves`' order;
    org : (N, 3) int or None, the cell ``q`` is from

    Returns
    -------
    (N,) int64 group id
    """
    node = np.asarray(node, np.int64)
    n = len(node)
    if n == 0:
        return np.zeros(0, np.int64)
    first = np.ones(n, bool)
    first[1:] = node[1:] != node[:-1]
    start = np.maximum.accumulate(np.where(first, np.arange(n), 0))
    ck = (np.arange(n) - start) // chunk
    dims = np.asarray(dims, np.int64)
    o = 0 if org is None else np.asarray(org, np.int64)
    ix = np.clip(o + np.floor(np.asarray(q, f32)).astype(np.int64), 0, dims - 1)
    key = ix[:, 0] + dims[0] * (ix[:, 1] + dims[1] * ix[:, 2])
    chunk_id = np.cumsum(first | np.concatenate([[True], ck[1:] != ck[:-1]])) - 1
    _, group = np.unique(np.stack([chunk_id, key], 1), axis=0, return_inverse=True)
    return group.reshape(-1).astype(np.int64)


def voxelize_curves(cp, seg, radius, dims, V, sampling_rate=1.0, subdivisions=None, normals=None,
                    orientation="tangents", seg_material=None, merge_runs=True, corg=None, weight_divisor=None):
    """The whole per-sample curve pipeline in numpy.

    Parameters
    ----------
    cp : (P, 3) float32 control points: grid coordinates (``pyvox.voxelize_curves.to_grid32``)
        or, with ``corg`` ((P / 8, 3) int), from their chunks' origin cells as the kernels
        take them (``to_grid_cells``; :func:`grid_arrays` with ``V``)
    seg : (S, 4) int control point indices (``Curves.segments()``)
    radius : (P,) float32 radius in voxels
    dims : (3,) grid size, V : voxels per block
    subdivisions : int or None (adaptive)
    normals : (P, 3) float32 frame normals (``Curves.frame_normals()``), needed for
        ``orientation="normals"`` and for disc-filled curves
    seg_material : (S,) int or None
    weight_divisor : float or None, the divisor of fixed-subdivision weights (None: from this
        scene's speed bound, :func:`speed_bound`, capped as ``fixed_weight_divisor`` caps it;
        the kernels' own is ``stats["curve_weight_divisor"]``, from the world points)
    merge_runs : bool, fit a chunk's samples in one voxel as the kernels' moment records (:func:`sample_runs`);
        False: every sample its own record (the kernels built with ``-DPV_RUN_MIN=65u``)

    Returns
    -------
    dict as :func:`pyvox.reference.voxelize.voxelize_samples`, plus ``nodes``, ``samples``
    """
    from ..voxelize_curves import DISC_MAX, WEIGHT_DIVISOR_MAX, disc_directions, max_piece_length
    seg = np.asarray(seg, np.int64)
    radius = np.asarray(radius, f32)
    rate8 = f32(8.0 * sampling_rate)
    parts = split_counts(cp, seg, max_piece_length(V, sampling_rate), corg)
    node_seg, node_part = nodes(parts)
    nt, nd = curve_prepare(cp, seg, node_seg, node_part, radius, rate8, subdivisions, DISC_MAX, corg)
    nd = np.where(nt > 0, nd, 0)
    disc = disc_directions() if (nd > 1).any() else None
    nrm = None if normals is None else np.asarray(normals, f32)
    # fixed subdivisions: weights divided by the largest (a speed bound of every span, here
    # from the grid coordinates in float64), so that they stay in proportion to arc length
    if weight_divisor is None:
        weight_divisor = (min(max(1.0, speed_bound(cp, seg, corg) * float(rate8) / subdivisions), WEIGHT_DIVISOR_MAX)
                          if subdivisions and len(seg) else 1.0)
    div = float(weight_divisor)
    q, d, wq, node = sample_curves(cp, seg, node_seg, node_part, nt, nd, radius, nrm, disc, rate8,
                                   orientation == "normals", subdivisions, corg, weight_divisor=div)
    org = None if corg is None else span_origin(seg[node_seg[node]], corg)
    mat = None if seg_material is None else np.asarray(seg_material)[node_seg[node]]
    out = voxelize_samples(q, d, wq, dims, mat, runs=sample_runs(q, node, dims, org=org) if merge_runs else None,
                           org=org)
    out["nodes"] = len(node_seg)
    out["samples"] = len(q)
    return out


def grid_arrays(curves, origin, h, mat_base=0, V=None):
    """What the host uploads for a list of Curves, in grid space: control points, span
    table (indices offset per Curves), radius in voxels, frame normals and the global
    material of every span (each Curves' ids offset past the previous ones').

    With ``V`` (voxels per block), as the kernels take them: each Curves' points from a
    multiple of 8 (zero rows between), every chunk of 8 from its origin cell
    (``pyvox.voxelize_curves.to_grid_cells``), and those cells as a sixth array.

    Returns
    -------
    cp (P,3) float32, seg (S,4) int64, radius (P,) float32, normals (P,3) float32,
    seg_material (S,) int64[, corg (P / 8, 3) int32]
    """
    from ..voxelize_curves import to_grid32, to_grid_cells
    curves = list(curves)
    cps, segs, rads, nrms, mats, orgs = [], [], [], [], [], []
    po, mb = 0, int(mat_base)
    for c in curves:
        seg, cur = c.segments()
        # a zero-length span (four equal control points) as four times its p1, as the host
        # uploads it (voxelize_curves._span_table)
        q = np.asarray(c.points, f32)[seg]
        zero = (q == q[:, 1:2]).all(axis=(1, 2))
        if zero.any():
            seg = seg.copy()
            seg[zero] = seg[zero, 1:2]
        o = np.asarray(origin, np.float64) - c.origin  # points from c.origin
        n = c.n_points if V is None else -(-c.n_points // CP_CHUNK) * CP_CHUNK
        pad = np.zeros((n - c.n_points, 3), f32)
        if V is None:
            cps.append(to_grid32(c.points, o, h))
        else:
            cp, corg = to_grid_cells(c.points, o, h, V)
            cps.append(np.concatenate([cp, pad]))
            orgs.append(corg)
        segs.append(seg.astype(np.int64) + po)
        rads.append(np.concatenate([(c.radius.astype(np.float64) / h).astype(f32), pad[:, 0]]))
        nrms.append(np.concatenate([c.frame_normals(), pad]))
        mats.append(c.material_ids[cur].astype(np.int64) + mb)
        po += n
        mb += int(c.material_ids.max()) + 1
    out = (np.concatenate(cps), np.concatenate(segs), np.concatenate(rads), np.concatenate(nrms),
           np.concatenate(mats))
    return out if V is None else out + (np.concatenate(orgs),)
