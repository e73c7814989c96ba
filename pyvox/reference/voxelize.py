"""numpy reference of the mesh voxelization kernels (tri_prepare, emit, gather, fit,
coverage), plus exact triangle/box geometry for conservativeness checks. The stages after
emission (:func:`voxelize_samples`) are shared with the curve reference.

The sample positions are computed with the kernels' float32 operations in the same
order (the kernels are built without fused multiply-adds), so voxel sets, counts, L3
occupancy and coverage agree exactly; the SGGX fit uses float64 and exact face normals,
so lobes agree to float32 tolerance. Slow on purpose: one line per equation.
"""
import numpy as np

from .. import rng, sggx
from ..volume import linear_index

f32 = np.float32


def relative_triangles(tri):
    """The kernels' float32 triangles (``voxelize.py`` ``_pack_triangles``, pv/tri.h): each
    triangle's corners from its origin cell ``floor(C)`` (C the third corner), in float64
    then rounded to float32.

    Parameters
    ----------
    tri : (m, 3, 3) float64 grid-space corners

    Returns
    -------
    rel : (m, 3, 3) float32, org : (m, 3) int64
    """
    tri = np.asarray(tri, np.float64)
    org = np.floor(tri[:, 2])
    return (tri - org[:, None, :]).astype(f32), org.astype(np.int64)


def tri_prepare(tri, density, max_samples):
    """Per-triangle sample count and weight, as ``tri_prepare.cl``.

    Parameters
    ----------
    tri : (m, 3, 3) float32 corners (from their origin cell: :func:`relative_triangles`)
    density : float, (8 rate)^2

    Returns
    -------
    n : (m,) int64, w : (m,) float32
    """
    tri = np.asarray(tri, f32)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    e1, e2 = b - a, c - a
    cr = np.stack([e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1], e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2],
                   e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]], 1).astype(f32)
    dot = (cr[:, 0] * cr[:, 0] + cr[:, 1] * cr[:, 1]) + cr[:, 2] * cr[:, 2]
    area = f32(0.5) * np.sqrt(dot)
    want = (area * f32(density)).astype(f32)
    ok = (area > 0) & np.isfinite(want)
    n = np.where(ok, np.clip(np.ceil(want), 1, max_samples), 0).astype(np.int64)
    w = np.where(n > 0, np.minimum(want / np.maximum(n, 1).astype(f32), f32(1)), f32(0)).astype(f32)
    return n, w


def _bitrev32(j):
    j = np.asarray(j, np.uint32)
    x = np.zeros_like(j)
    for bit in range(32):
        x |= ((j >> np.uint32(bit)) & np.uint32(1)) << np.uint32(31 - bit)
    return x


def lattice_bits(n):
    """pv/tri.h pv_lattice_bits: the sample set's 2^kb bands for n points, floor(log2(n /
    512)) / 2 (0 below 2048)."""
    q = np.asarray(n, np.int64) >> 9
    k = np.zeros(q.shape, np.int64)
    while np.any(q >= 4):
        big = q >= 4
        q = np.where(big, q >> 2, q)
        k += big
    return k


def _lattice_u1(j, kb):
    """pv/tri.h pv_lattice_u1: band (j mod 2^kb) at the radical inverse of its kb bits, and
    within it the golden-ratio Kronecker sequence of j >> kb (32-bit fixed point)."""
    j = np.asarray(j, np.uint32)
    kb = np.asarray(kb, np.uint32)
    lo = j & ((np.uint32(1) << kb) - np.uint32(1))
    with np.errstate(over="ignore"):
        within = ((j >> kb) * np.uint32(2654435769)) >> kb
    return rng.u01(_bitrev32(lo) | within)


def _frac(x):
    return (x - np.floor(x)).astype(f32)


def sample_positions(tri, n, seed, barycentrics=False):
    """All samples of every triangle: positions (float32, kernel order, in ``tri``'s
    coordinates: from each triangle's origin cell for :func:`relative_triangles`) and
    triangle ids; with ``barycentrics``, also each sample's (b0, b1) (float32, the weights
    of corners 0 and 1)."""
    tri = np.asarray(tri, f32)
    tid = np.repeat(np.arange(len(n), dtype=np.int64), n)
    start = np.repeat(np.cumsum(n) - n, n)
    j = (np.arange(tid.size) - start).astype(np.uint32)
    nn = n[tid].astype(f32)
    r = rng.rand4(seed, tid.astype(np.uint32), 0, 0, 0x7472)
    u0 = _frac(((j.astype(f32) + f32(0.5)) / nn).astype(f32) + r[:, 0])
    u1 = _frac(_lattice_u1(j, lattice_bits(n)[tid]) + r[:, 1])
    up = u1 > u0
    hx, hy = f32(0.5) * u0, f32(0.5) * u1
    b0 = np.where(up, hx, u0 - hy).astype(f32)
    b1 = np.where(up, u1 - hx, hy).astype(f32)
    A, B, C = tri[tid, 0], tri[tid, 1], tri[tid, 2]
    q = (C + ((A - C) * b0[:, None] + (B - C) * b1[:, None])).astype(f32)
    if barycentrics:
        return q, tid, b0, b1
    return q, tid


#: Codes a component of the octahedral word (pv/tri.h PV_OCT_SCALE): 0 is code 32767.
OCT_SCALE = 65534.0


def oct_quantize(d):
    """Unit directions ``d`` (N, 3) through the kernels' 32-bit octahedral orientation word
    (pv/tri.h pv_oct_encode, 16 bits an axis, then pv_oct_decode), in float64: the
    direction a sample's record holds (zero vectors give (0, 0, 1))."""
    d = np.asarray(d, np.float64)
    s = np.abs(d).sum(axis=1)
    ok = s > 0
    x = np.where(ok, d[:, 0] / np.where(ok, s, 1.0), 0.0)
    y = np.where(ok, d[:, 1] / np.where(ok, s, 1.0), 0.0)
    low = d[:, 2] < 0
    sx, sy = np.where(x < 0, -1.0, 1.0), np.where(y < 0, -1.0, 1.0)
    x, y = np.where(low, (1 - np.abs(y)) * sx, x), np.where(low, (1 - np.abs(x)) * sy, y)
    qx = np.floor(np.clip(x * 0.5 + 0.5, 0.0, 1.0) * OCT_SCALE + 0.5)
    qy = np.floor(np.clip(y * 0.5 + 0.5, 0.0, 1.0) * OCT_SCALE + 0.5)
    qx, qy = np.where(ok, qx, 32767.0), np.where(ok, qy, 32767.0)
    x, y = qx / OCT_SCALE * 2.0 - 1.0, qy / OCT_SCALE * 2.0 - 1.0
    z = 1.0 - np.abs(x) - np.abs(y)
    fold = z < 0
    sx, sy = np.where(x < 0, -1.0, 1.0), np.where(y < 0, -1.0, 1.0)
    x, y = np.where(fold, (1 - np.abs(y)) * sx, x), np.where(fold, (1 - np.abs(x)) * sy, y)
    o = np.stack([x, y, z], 1)
    return o / np.linalg.norm(o, axis=1, keepdims=True)


def map_directions(b0, b1, uv, tbn, nmap):
    """emit.cl pv_map_orient in float64: the tangent-space normal map's direction at each
    sample (bilinear, repeat wrapping, image row 0 at v = 1).

    Parameters
    ----------
    b0, b1 : (N,) barycentric weights of corners 0 and 1 (corner 2 takes the rest)
    uv : (N, 3, 2) the corners' texture coordinates
    tbn : (N, 9) the triangle's frame, rows T, B, N
    nmap : (H, W, 3) float in [0, 1]

    Returns
    -------
    (N, 3) float64 unit directions (NaN where the map's vector is zero: emit.cl gives such a
    sample its face's own orientation)
    """
    b0, b1 = np.asarray(b0, np.float64), np.asarray(b1, np.float64)
    uv = np.asarray(uv, np.float64)
    nmap = np.asarray(nmap, np.float64)
    H, W = nmap.shape[:2]
    b2 = 1.0 - b0 - b1
    u = uv[:, 0, 0] * b0 + uv[:, 1, 0] * b1 + uv[:, 2, 0] * b2
    v = uv[:, 0, 1] * b0 + uv[:, 1, 1] * b1 + uv[:, 2, 1] * b2
    fx = (u - np.floor(u)) * W - 0.5
    fy = (1.0 - (v - np.floor(v))) * H - 0.5
    x0, y0 = np.floor(fx).astype(np.int64), np.floor(fy).astype(np.int64)
    ax, ay = (fx - x0)[:, None], (fy - y0)[:, None]
    x1, y1 = (x0 + 1) % W, (y0 + 1) % H
    x0, y0 = x0 % W, y0 % H
    m = ((1 - ax) * (1 - ay) * nmap[y0, x0] + ax * (1 - ay) * nmap[y0, x1]
         + (1 - ax) * ay * nmap[y1, x0] + ax * ay * nmap[y1, x1])
    f = np.asarray(tbn, np.float64).reshape(-1, 3, 3)
    t = 2.0 * m - 1.0  # the tangent-space vector
    d = np.einsum("nk,nki->ni", t, f)
    ln = np.linalg.norm(d, axis=1)
    ok = (ln > 1e-15) & (np.sum(t * t, axis=1) > 1e-12)  # emit.cl's zero tests
    d[ok] /= ln[ok, None]
    d[~ok] = np.nan
    return d


def voxelize_mesh(tri, normals, n, w, dims, seed=0, material=None, uv=None, tbn=None, nmap=None, mapi=None, org=None):
    """The whole per-sample pipeline in numpy.

    Parameters
    ----------
    tri : (m, 3, 3) float32 corners (after the host's subdivision), from the origin cells
        ``org`` (m, 3) int (:func:`relative_triangles`; None: grid coordinates)
    normals : (m, 3) float64 orientation per triangle
    n, w : from :func:`tri_prepare`
    dims : (3,) grid size in voxels
    material : (m,) int or None
    uv, tbn, nmap : a normal map (:func:`map_directions`) and each triangle's (m, 3, 2)
        corner UVs and (m, 9) frame: each sample's direction from the map instead of
        ``normals``, except on triangles whose frame is zero (faces the map does not cover);
        ``nmap`` may be a list of maps, with ``mapi`` (m,) int each triangle's (-1: none)

    Returns
    -------
    dict of coords (N,3) int32, count, sggx (N,6), coverage (N,3), occupancy, material,
    sorted by linear index.
    """
    q, tid, b0, b1 = sample_positions(tri, n, seed, barycentrics=True)
    wq = np.clip(np.rint(w[tid] * f32(65535)), 1, 65535) / 65535.0
    mat = None if material is None else np.asarray(material)[tid]
    if nmap is not None:  # each sample's own, through its record's orientation word
        f, uvs = np.asarray(tbn)[tid], np.asarray(uv)[tid]
        maps = list(nmap) if isinstance(nmap, (list, tuple)) else [nmap]
        ids = np.zeros(len(tid), np.int64) if mapi is None else np.asarray(mapi, np.int64)[tid]
        d = np.tile([0.0, 0.0, 1.0], (len(tid), 1))
        for k, img in enumerate(maps):
            sel = ids == k
            if sel.any():
                d[sel] = map_directions(b0[sel], b1[sel], uvs[sel], f[sel], img)
        zero = np.isnan(d[:, 0])  # the map's vector is zero there: the face's orientation
        d[zero] = (0.0, 0.0, 1.0)
        d = oct_quantize(d)
        flat = ~np.any(f[:, 6:9] != 0.0, axis=1) | zero  # a zero frame: a face the map does not cover
        d[flat] = np.asarray(normals)[tid[flat]]
    else:
        d = np.asarray(normals)[tid]
    return voxelize_samples(q, d, wq, dims, mat, org=None if org is None else np.asarray(org)[tid])


#: Groups of at least this many samples are one moment record (clkernels/curve_emit.cl PV_RUN_MIN).
RUN_MIN = 3


def fit_runs(d, w, offsets, run):
    """The fit of fit.cl over records: voxel ``i`` holds samples ``offsets[i]:offsets[i+1]``
    (directions ``d`` (N, 3), weights ``w`` (N,)), grouped into runs by ``run`` (N,) int
    (None: every sample its own record). A run of ``RUN_MIN`` or more samples is a moment
    record: with ``m = sum w d d^T`` over it, it adds ``sqrt(tr(m) e^T m e)`` to the projected
    area along ``e`` where its samples would add ``sum w |e . d|``; the second moment is the
    samples'. float64 throughout.

    Returns
    -------
    (k, 6) float64 SGGX, as :func:`pyvox.sggx.fit`
    """
    if run is None:
        return sggx.fit(d, weights=w, offsets=offsets)
    d = np.asarray(d, np.float64)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    w = np.asarray(w, np.float64)
    offsets = np.asarray(offsets, np.int64)
    k = len(offsets) - 1
    seg = np.repeat(np.arange(k), np.diff(offsets))
    dd, vec, wsum = sggx.moment_axes(d, w, seg, k)
    ids, inv, size = np.unique(run, return_inverse=True, return_counts=True)
    moment = size[inv] >= RUN_MIN
    s = np.zeros((k, 3))
    one = ~moment
    np.add.at(s, seg[one], w[one, None] * np.abs(np.einsum("nki,ni->nk", vec[seg[one]], d[one])))
    if moment.any():
        r_seg = np.zeros(len(ids), np.int64)
        r_seg[inv[moment]] = seg[moment]
        m = np.zeros((len(ids), 6))
        np.add.at(m, inv[moment], w[moment, None] * dd[moment])
        used = size >= RUN_MIN
        m, r_seg = m[used], r_seg[used]
        e = vec[r_seg]  # (r, 3, 3): the voxel's axes
        mm = sggx.to_matrix(m)
        q = np.einsum("rki,rij,rkj->rk", e, mm, e)
        np.add.at(s, r_seg, np.sqrt(np.maximum((m[:, 0] + m[:, 1] + m[:, 2])[:, None] * q, 0.0)))
    S = sggx.from_axes(vec, s)
    S[wsum <= 0] = [1.0, 1.0, 1.0, 0.0, 0.0, 0.0]
    return S


def voxelize_samples(q, directions, weights, dims, material=None, runs=None, org=None):
    """Gather, fit and coverage of a sample set, as gather.cl, fit.cl and coverage.cl.

    Shared by every primitive's reference (triangles here, curves in
    :mod:`pyvox.reference.voxelize_curves`): the kernels after emission are the same.

    Parameters
    ----------
    q : (N, 3) float32 sample positions: grid coordinates, or from the cells ``org`` (N, 3)
        int (a triangle's origin, pv/tri.h): voxel ``org + floor(q)``
    directions : (N, 3) float orientation vector of each sample
    weights : (N,) float in (0, 1], the quantised per-sample weight
    dims : (3,) grid size in voxels
    material : (N,) int or None
    runs : (N,) int or None, the record each sample belongs to (see :func:`fit_runs`;
        curves: :func:`pyvox.reference.voxelize_curves.sample_runs`); None: one a sample

    Returns
    -------
    dict of coords (V,3) int32, count, sggx (V,6), coverage (V,3), occupancy, material,
    sorted by linear index.
    """
    dims = np.asarray(dims, np.int64)
    q = np.asarray(q, f32)
    o = np.zeros((len(q), 3), np.int64) if org is None else np.asarray(org, np.int64)
    ix = np.clip(o + np.floor(q).astype(np.int64), 0, dims - 1)
    l3 = np.clip(np.floor((q - (ix - o).astype(f32)) * f32(8)).astype(np.int64), 0, 7)
    key = linear_index(ix, dims)
    order = np.argsort(key, kind="stable")
    key, ix, l3 = key[order], ix[order], l3[order]
    d = np.asarray(directions, np.float64)[order]
    wq = np.asarray(weights, np.float64)[order]
    uniq, start, count = np.unique(key, return_index=True, return_counts=True)
    S = fit_runs(d, wq, np.append(start, len(key)), None if runs is None else np.asarray(runs)[order])
    cell = l3[:, 0] + 8 * (l3[:, 1] + 8 * l3[:, 2])
    vox = np.repeat(np.arange(len(uniq)), count)
    occ = np.zeros((len(uniq), 512), bool)
    occ[vox, cell] = True
    o = occ.reshape(-1, 8, 8, 8)  # [voxel, z, y, x]
    cov = np.stack([o.any(axis=3).sum(axis=(1, 2)), o.any(axis=2).sum(axis=(1, 2)), o.any(axis=1).sum(axis=(1, 2))], 1) / 64.0
    mat = np.zeros(len(uniq), np.uint32)
    if material is not None:
        mt = np.asarray(material)[order]
        for i in range(len(uniq)):  # most frequent id, ties to the smallest
            vals, cnt = np.unique(mt[start[i]:start[i] + count[i]], return_counts=True)
            mat[i] = vals[np.argmax(cnt)]
    return {"coords": ix[start].astype(np.int32), "count": count, "sggx": S, "coverage": cov,
            "occupancy": occ.sum(axis=1) / 512.0, "material": mat}


# ---------------------------------------------------------------------------------------
# Exact geometry
# ---------------------------------------------------------------------------------------

def tri_box_overlap(tri, lo, hi):
    """Separating-axis test (Akenine-Moller 2001) of triangles against closed boxes.

    Parameters
    ----------
    tri : (k, 3, 3) float64, lo, hi : (k, 3) float64 box corners

    Returns
    -------
    (k,) bool
    """
    c = 0.5 * (lo + hi)
    h = 0.5 * (hi - lo)
    v = tri - c[:, None, :]
    e = np.stack([v[:, 1] - v[:, 0], v[:, 2] - v[:, 1], v[:, 0] - v[:, 2]], 1)
    axes = [np.broadcast_to(np.eye(3)[i], (len(tri), 3)) for i in range(3)]
    axes.append(np.cross(e[:, 0], e[:, 1]))
    for i in range(3):
        for k in range(3):
            axes.append(np.cross(np.eye(3)[i][None, :], e[:, k]))
    ok = np.ones(len(tri), bool)
    for a in axes:
        p = np.einsum("kvi,ki->kv", v, a)
        r = np.einsum("ki,ki->k", h, np.abs(a))
        ok &= ~((p.min(axis=1) > r) | (p.max(axis=1) < -r))
    return ok


def overlap_voxels(tri, dims):
    """Exact set of voxels (linear indices) each triangle overlaps (closed boxes).

    Returns
    -------
    keys : (K,) int64 unique voxel linear indices
    pairs : (P, 2) int64 (triangle, voxel key) of every overlapping pair
    """
    tri = np.asarray(tri, np.float64)
    dims = np.asarray(dims, np.int64)
    mn = tri.min(axis=1)
    # a corner exactly on a voxel face also touches the voxel below it (closed boxes)
    lo = np.clip(np.floor(mn).astype(np.int64) - (np.floor(mn) == mn), 0, dims - 1)
    hi = np.clip(np.floor(tri.max(axis=1)).astype(np.int64), 0, dims - 1)
    ext = hi - lo + 1
    out_t, out_k = [], []
    for shape in np.unique(ext, axis=0):
        sel = np.flatnonzero((ext == shape).all(axis=1))
        g = np.stack(np.meshgrid(*[np.arange(s) for s in shape], indexing="ij"), -1).reshape(-1, 3)
        t = np.repeat(sel, len(g))
        cell = lo[t] + np.tile(g, (len(sel), 1))
        hit = tri_box_overlap(tri[t], cell.astype(np.float64), cell + 1.0)
        out_t.append(t[hit])
        out_k.append(linear_index(cell[hit], dims))
    t = np.concatenate(out_t)
    k = np.concatenate(out_k)
    return np.unique(k), np.stack([t, k], 1)


def clipped_area(tri, lo, hi):
    """Area of each triangle inside its box (Sutherland-Hodgman against 6 planes).

    Parameters
    ----------
    tri : (k, 3, 3) float64, lo, hi : (k, 3)

    Returns
    -------
    (k,) float64
    """
    k = len(tri)
    poly = np.full((k, 9, 3), np.nan)
    poly[:, :3] = tri
    cnt = np.full(k, 3)
    for axis in range(3):
        for side in (0, 1):
            plane = lo[:, axis] if side == 0 else hi[:, axis]
            sgn = 1.0 if side == 0 else -1.0
            new = np.full_like(poly, np.nan)
            ncnt = np.zeros(k, np.int64)
            for i in range(9):
                j = (i + 1)
                cur = poly[:, i]
                nxt = np.where((j < cnt)[:, None], poly[:, np.minimum(j, 8)], poly[:, 0])
                valid = i < cnt
                dc = sgn * (cur[:, axis] - plane)
                dn = sgn * (nxt[:, axis] - plane)
                inc, inn = dc >= 0, dn >= 0
                # keep the current vertex when inside
                m = valid & inc
                new[m, ncnt[m]] = cur[m]
                ncnt += m
                # add the crossing point when the edge crosses the plane
                m = valid & (inc != inn)
                tt = np.where(m, dc / np.where(m, dc - dn, 1.0), 0.0)
                x = cur + tt[:, None] * (nxt - cur)
                new[m, np.minimum(ncnt[m], 8)] = x[m]
                ncnt += m
            poly, cnt = new, np.minimum(ncnt, 9)
    area = np.zeros(k)
    for i in range(1, 8):
        m = (i + 1) < cnt
        a = np.cross(poly[:, i] - poly[:, 0], poly[:, i + 1] - poly[:, 0])
        area += np.where(m, 0.5 * np.linalg.norm(np.nan_to_num(a), axis=1), 0.0)
    return area


def _popcount64(x):
    """Set bits of each uint64 (SWAR: numpy before 2.0 has no bitwise_count)."""
    u = np.uint64
    x = x - ((x >> u(1)) & u(0x5555555555555555))
    x = (x & u(0x3333333333333333)) + ((x >> u(2)) & u(0x3333333333333333))
    x = (x + (x >> u(4))) & u(0x0F0F0F0F0F0F0F0F)
    return ((x * u(0x0101010101010101)) >> u(56)).astype(np.int64)


def cover_counts(w):
    """pv/cover.h pv_cover_pack's counts (coverage.cl, fit.cl voxel_fit8_cov, conservative.cl
    overlap_finish) in numpy for masks ``w`` (n, 8) uint64 (word z: the z plane, byte y,
    bit x): columns along x, y, z holding an occupied L3 cell, and occupied cells; each
    (n,) int64."""
    u = np.uint64
    t = w | (w >> u(4))
    t |= t >> u(2)
    t |= t >> u(1)
    cx = _popcount64(t & u(0x0101010101010101)).sum(axis=1)   # non-zero bytes: x columns
    y = w | (w >> u(32))
    y |= y >> u(16)
    y |= y >> u(8)
    cy = _popcount64(y & u(0xFF)).sum(axis=1)                  # x positions any row of a plane holds
    cz = _popcount64(np.bitwise_or.reduce(w, axis=1))          # (x, y) columns along z
    return cx, cy, cz, _popcount64(w).sum(axis=1)


def block_pairs(tri, V, nb, grow, org=None):
    """The vertex map's (triangle, L1 block) pairs, as ``vertex_map.cl``: a triangle
    touches a block when it overlaps the block's box grown by ``grow`` voxels.

    Parameters
    ----------
    tri : (m, 3, 3) float corners, from the origin cells ``org`` (m, 3) int (None: grid
    coordinates); V : int voxels per block edge; nb : (3,) int blocks per axis; grow : float

    Returns
    -------
    (P, 2) int64 (triangle, block key ``bx + NBX (by + NBY bz)``), by triangle then key
    """
    tri = np.asarray(tri, np.float64)
    nb = np.asarray(nb, np.int64)
    o = np.zeros((len(tri), 3), np.int64) if org is None else np.asarray(org, np.int64)
    lo = np.clip((o + np.floor(tri.min(axis=1) - grow).astype(np.int64)) // V, 0, nb - 1)
    hi = np.clip((o + np.floor(tri.max(axis=1) + grow).astype(np.int64)) // V, 0, nb - 1)
    out = []
    for t in range(len(tri)):
        g = np.stack(np.meshgrid(*[np.arange(lo[t, k], hi[t, k] + 1) for k in range(3)], indexing="ij"), -1)
        g = g.reshape(-1, 3)
        b = g * V - o[t]
        hit = tri_box_overlap(np.repeat(tri[t:t + 1], len(g), 0), b - grow, b + V + grow)
        b = g[hit]
        keys = np.sort(b[:, 0] + nb[0] * (b[:, 1] + nb[1] * b[:, 2]))
        out.append(np.stack([np.full(len(keys), t), keys], 1))
    return np.concatenate(out) if out else np.zeros((0, 2), np.int64)


def gather_records(skey, brick_rank, V):
    """The gather (``gather.cl``): a counting sort of records by leaf voxel over the
    occupied 8^3 bricks.

    Parameters
    ----------
    skey : (n,) uint32 record keys ``block * V^3 + x + V (y + V z)`` (0xFFFFFFFF: none)
    brick_rank : (blocks * bricks a block,) uint32 rank of each occupied brick
    V : int voxels per block edge

    Returns
    -------
    vox_bin : (n_vox,) bin ``rank * BV + voxel in brick`` of each voxel, ascending;
    vox_start, vox_count : (n_vox,) each voxel's segment of the sorted records;
    order : (n_records,) a stable sort of the valid records into those segments (the
    kernels' order inside a segment is the atomics', so compare segments as sets)
    """
    skey = np.asarray(skey, np.int64)
    lg = int(round(np.log2(V)))
    bs = min(8, V)
    nbs = V // bs
    ok = np.flatnonzero(skey != 0xFFFFFFFF)
    k = skey[ok]
    lb, lv = k >> (3 * lg), k & (V ** 3 - 1)
    x, y, z = lv & (V - 1), (lv >> lg) & (V - 1), lv >> (2 * lg)
    brick = x // bs + nbs * (y // bs + nbs * (z // bs))
    inb = x % bs + bs * (y % bs + bs * (z % bs))
    b = np.asarray(brick_rank, np.int64)[lb * nbs ** 3 + brick] * bs ** 3 + inb
    order = np.argsort(b, kind="stable")
    vox_bin, vox_count = np.unique(b, return_counts=True)
    vox_start = np.concatenate([[0], np.cumsum(vox_count)[:-1]]).astype(np.int64)
    return vox_bin, vox_start, vox_count, ok[order]
