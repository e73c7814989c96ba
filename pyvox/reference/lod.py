"""Numpy reference of the LoD builder (``bindings/lod_voxel.c``): all three methods and options.

One coarse voxel at a time, in float64, with the builder's random streams: the key of a
lobe's samples is one Philox block of ``(voxel low, voxel high, lobe id, level)`` under key
``(seed, PV_LOD_KEY_TAG)``, and samples come from :func:`sample_ndf` (``pv_lod_sample_ndf``). Grouping,
gathering, tie-breaking and the stopping rule follow the C code step by step, so both give
the same pyramid up to float32 rounding (and the same merge decisions wherever the closest
pair is not a near-tie). Slow on purpose; for tests on small pyramids.
"""
import numpy as np

from .. import rng, sggx
from ..lod import DENSITIES, DISTANCES, METHODS, builder_volume, check_params, leaf_mass
from ..volume import LodLevel, LodPyramid, linear_index

KEY_TAG = 0x4C6F4431
_R2, _R3 = np.float32(0.70710678), np.float32(0.57735027)
#: ``pv_lod_dirs``: 3 axes, 6 face diagonals, 4 body diagonals (float32 values as in C).
DIRS = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1],
                 [_R2, _R2, 0], [_R2, -_R2, 0], [_R2, 0, _R2], [_R2, 0, -_R2], [0, _R2, _R2], [0, _R2, -_R2],
                 [_R3, _R3, _R3], [-_R3, _R3, _R3], [_R3, -_R3, _R3], [_R3, _R3, -_R3]],
                dtype=np.float32).astype(np.float64)
IDENTITY = np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])


def lobe_key(seed, level, voxel, lobe):
    """(k0, k1) of ``pv_lod_key``."""
    voxel = int(voxel)
    c = np.array([voxel & 0xFFFFFFFF, voxel >> 32, lobe, level], dtype=np.uint32)
    r = rng.philox4x32(c, np.array([seed, KEY_TAG], dtype=np.uint32))
    return int(r[0]), int(r[1])


def histograms(d, bins, n_dirs):
    """Unit-mass histograms of ``|d . u|`` over the first ``n_dirs`` directions.

    Parameters
    ----------
    d : (n, 3) unit directions

    Returns
    -------
    (n_dirs, bins) float64
    """
    t = np.abs(d @ DIRS[:n_dirs].T)
    b = np.minimum(np.floor(t * bins).astype(np.int64), bins - 1)
    h = np.zeros((n_dirs, bins))
    for p in range(n_dirs):
        h[p] = np.bincount(b[:, p], minlength=bins)
    return h / d.shape[0]


def hist_distance(h1, h2):
    """Mean over directions of the W1 distance of two (P, B) unit-mass histograms."""
    B = h1.shape[1]
    c = np.cumsum(h1, axis=1)[:, :-1] - np.cumsum(h2, axis=1)[:, :-1]
    return float(np.mean(np.sum(np.abs(c), axis=1) / B))


def closed_distance(A, B):
    """``|| A / tr A - B / tr B ||_F`` of two (6,) matrices."""
    a = sggx.to_matrix(np.asarray(A, np.float64))
    b = sggx.to_matrix(np.asarray(B, np.float64))
    ta, tb = np.trace(a), np.trace(b)
    return float(np.linalg.norm((a / ta if ta > 0 else 0 * a) - (b / tb if tb > 0 else 0 * b)))


def lobe_distance(a, b, distance="histogram", bins=16):
    """Reference of :func:`pyvox.lod.lobe_distance`."""
    if distance == "closed":
        return closed_distance(a, b)
    n_dirs = 3 if distance == "histogram" else DIRS.shape[0]
    norm = lambda x: np.asarray(x, np.float64) / np.linalg.norm(np.asarray(x, np.float64), axis=1, keepdims=True)
    return hist_distance(histograms(norm(a), bins, n_dirs), histograms(norm(b), bins, n_dirs))


def _normalise(S):
    lam = np.linalg.eigvalsh(sggx.to_matrix(S))[-1]
    return S / lam if lam > 0 else S


PIVOT_EPS = 1e-9
BOUND_SLACK = 1.0001
ATTEMPTS = 64
_HALF_PI = float(np.float32(1.57079632679))


def acg_setup(S):
    """``pv_lod_acg_setup``: Cholesky factor ``(l00, l10, l11, l20, l21, l22)`` of ``S`` (pivots
    floored at ``1e-9 tr S``) and the acceptance bound ``lambda_max (1 + 1e-4) + 3 eps``."""
    xx, yy, zz, xy, xz, yz = (float(v) for v in S)
    eps = PIVOT_EPS * max(xx + yy + zz, 1e-30)
    l00 = np.sqrt(max(xx, eps))
    l10, l20 = xy / l00, xz / l00
    l11 = np.sqrt(max(yy - l10 * l10, eps))
    l21 = (yz - l20 * l10) / l11
    l22 = np.sqrt(max(zz - l20 * l20 - l21 * l21, eps))
    lam = max(float(np.linalg.eigvalsh(sggx.to_matrix(np.asarray(S, np.float64)))[-1]), 0.0)
    return np.array([[l00, 0, 0], [l10, l11, 0], [l20, l21, l22]]), lam * BOUND_SLACK + 3 * eps


def sincos_2pi(u):
    """``pv_lod_sincos_2pi``: quadrant reduction and the same polynomials, in float64."""
    t = 4.0 * np.asarray(u, np.float64)
    q = np.floor(t + 0.5).astype(np.int64)
    x = (t - q) * _HALF_PI
    x2 = x * x
    sp = x * (1.0 + x2 * (-1.6666654611e-1 + x2 * (8.3321608736e-3 + x2 * -1.9515295891e-4)))
    cp = 1.0 + x2 * (-0.5 + x2 * (4.166664568298827e-2 + x2 * (-1.388731625493765e-3 + x2 * 2.443315711809948e-5)))
    odd = (q & 1) != 0
    sa, cb = np.where(odd, cp, sp), np.where(odd, sp, cp)
    return np.where(q & 2, -sa, sa), np.where((q + 1) & 2, -cb, cb)


def sample_ndf(S, n, key):
    """``pv_lod_sample_ndf``: ``n`` exact samples of ``D / integral D`` for one lobe.

    Angular-central-Gaussian rejection: ``v`` uniform on the sphere, candidate ``L v`` with
    ``L L^T = S``, accepted when ``u2^2 lambda < |L v|^2``; attempt ``a`` of sample ``j`` uses
    the Philox counter ``(j, a, 0, 0)`` under ``key``.

    Parameters
    ----------
    S : (6,) float
    n : int
    key : (2,) uint32

    Returns
    -------
    (n, 3) float64 unit vectors
    """
    Lm, bound = acg_setup(S)
    k = np.asarray(key, dtype=np.uint32).reshape(1, 2)
    out = np.zeros((n, 3))
    todo = np.arange(n, dtype=np.uint32)
    for a in range(ATTEMPTS):
        if todo.size == 0:
            break
        ctr = np.stack([todo, np.full_like(todo, a), np.zeros_like(todo), np.zeros_like(todo)], -1)
        u = rng.u01(rng.philox4x32(ctr, k)).astype(np.float64)
        vz = 1.0 - 2.0 * u[:, 0]
        rho = np.sqrt(np.maximum(1.0 - vz * vz, 0.0))
        s, c = sincos_2pi(u[:, 1])
        x = np.stack([rho * c, rho * s, vz], -1) @ Lm.T
        q = np.sum(x * x, axis=1)
        acc = (u[:, 2] ** 2 * bound < q) | (a == ATTEMPTS - 1)
        out[todo[acc]] = x[acc] / np.sqrt(q[acc])[:, None]
        todo = todo[~acc]
    return out


def _sample(S, key, N):
    return sample_ndf(S, N, key)


def _voxel(p, kids, cur, mass, voxel, level):
    """One coarse voxel: kids are (row, octant) in octant order."""
    K_in = cur.lobes.shape[1]
    T = np.ones((3, 4))
    cov = cur.coverage.astype(np.float64)
    for c, o in kids:
        ox, oy, oz = o & 1, (o >> 1) & 1, (o >> 2) & 1
        T[0, oy + 2 * oz] *= 1 - cov[c, 0]
        T[1, ox + 2 * oz] *= 1 - cov[c, 1]
        T[2, ox + 2 * oy] *= 1 - cov[c, 2]
    rows = [c for c, _ in kids]
    coverage = (np.mean(1 - T, axis=1) if p["density"] == "projection" else np.sum(cov[rows], axis=0) / 8)
    occupancy = np.sum(cur.occupancy[rows].astype(np.float64)) / 8
    vmass = float(np.sum(mass[rows]))
    best, material = -1.0, 0
    for c in rows:
        if mass[c] > best:
            best, material = mass[c], int(cur.material[c])
    # Gather, pooling bit-identical lobes.
    S, wa, wf, ids = [], [], [], []
    for c, o in kids:
        for l in range(K_in):
            wl = float(cur.weights[c, l])
            if not wl > 0:
                continue
            s32 = cur.lobes[c, l]
            hit = next((i for i, t in enumerate(S) if np.array_equal(t, s32)), None)
            if hit is not None:
                wa[hit] += mass[c] * wl
                wf[hit] += wl
                continue
            S.append(s32)
            wa.append(mass[c] * wl)
            wf.append(wl)
            ids.append(o * K_in + l)
    tot = sum(wa)
    use = wa if tot > 0 else wf
    tot = tot if tot > 0 else sum(wf)
    keep = [i for i in range(len(S)) if use[i] / tot > 0]
    S = [S[i].astype(np.float64) for i in keep]
    w = [use[i] / tot for i in keep]
    ids = [ids[i] for i in keep]
    n, N, method = len(S), p["samples"], p["method"]
    if n == 1:
        lobes, W = [S[0]], [1.0]
    elif method == "average":
        lobes, W = [_normalise(sum(wi * Si for wi, Si in zip(w, S)))], [1.0]
    elif method == "fit":
        d = np.concatenate([_sample(S[i], lobe_key(p["seed"], level, voxel, ids[i]), N) for i in range(n)])
        lobes, W = [sggx.fit(d, np.repeat(np.array(w) / N, N))], [1.0]
    elif n <= p["max_lobes"] and p["tolerance"] is None:
        lobes, W = S, w
    else:
        lobes, W = _sggxh(p, S, w, ids, voxel, level)
    order = np.argsort(-np.asarray(W), kind="stable")
    Wt = float(np.sum(W))
    K = p["max_lobes"] if method == "sggxh" else 1
    out_l = np.tile(IDENTITY, (K, 1))
    out_w = np.zeros(K)
    for k, i in enumerate(order):
        out_l[k], out_w[k] = lobes[i], W[i] / Wt
    return out_l, out_w, coverage, occupancy, material, vmass


def _sggxh(p, S, w, ids, voxel, level):
    n, N, B = len(S), p["samples"], p["bins"]
    closed = p["distance"] == "closed"
    n_dirs = 3 if p["distance"] == "histogram" else DIRS.shape[0]
    cl = list(range(n))
    W = list(w)
    if closed:
        A = [w[i] * S[i] for i in range(n)]
        dist = lambda a, b: closed_distance(A[a], A[b])
    else:
        d = [_sample(S[i], lobe_key(p["seed"], level, voxel, ids[i]), N) for i in range(n)]
        H = [histograms(x, B, n_dirs) for x in d]
        dist = lambda a, b: hist_distance(H[a], H[b])
    D = {(i, j): dist(i, j) for i in range(n) for j in range(i + 1, n)}
    active = list(range(n))
    tol = p["tolerance"]
    while len(active) > 1:
        pairs = [(D[(active[x], active[y])], x, y) for x in range(len(active)) for y in range(x + 1, len(active))]
        best, ba, bb = pairs[0]
        for dxy, x, y in pairs:  # the first of equals in scan order wins
            if dxy < best:
                best, ba, bb = dxy, x, y
        if len(active) <= p["max_lobes"] and not (tol is not None and best <= tol):
            break
        a, b = active[ba], active[bb]
        wa, wb = W[a], W[b]
        if closed:
            A[a] = A[a] + A[b]
        else:
            H[a] = (wa * H[a] + wb * H[b]) / (wa + wb)
        W[a] = wa + wb
        cl = [a if c == b else c for c in cl]
        del active[bb]
        for c in active:
            if c != a:
                D[(min(a, c), max(a, c))] = dist(min(a, c), max(a, c))
    lobes = []
    for c in active:
        members = [i for i in range(n) if cl[i] == c]
        if len(members) == 1:
            lobes.append(S[c])
        elif closed:  # no samples: the refit in closed form
            lobes.append(sggx.refit_exact(np.array([S[i] for i in members]), np.array([w[i] for i in members])))
        else:
            lobes.append(sggx.fit(np.concatenate([d[i] for i in members]),
                                  np.concatenate([np.full(N, w[i] / N) for i in members])))
    return lobes, [W[c] for c in active]


def build_lod(volume, levels=3, method="sggxh", max_lobes=3, samples=32, bins=16, distance="histogram",
              tolerance=None, density="projection", threads=None, progress=False, seed=0, mass="count_coverage"):
    """Reference of :func:`pyvox.lod.build_lod` (``threads`` and ``progress`` are ignored)."""
    p = check_params(volume, levels, method, max_lobes, samples, bins, distance, tolerance, density, seed, mass)
    assert method in METHODS and distance in DISTANCES and density in DENSITIES
    out = [volume]
    source, coarse = builder_volume(volume)  # a mixed volume's tangent lobes as flakes
    cur, mass = source, leaf_mass(source, p["mass"])
    for k in range(1, p["levels"] + 1):
        pdims = (cur.dims + 1) // 2
        groups = {}
        for i, c in enumerate(cur.coords.astype(np.int64)):
            groups.setdefault(tuple(c // 2), []).append((i, int((c[0] & 1) + 2 * (c[1] & 1) + 4 * (c[2] & 1))))
        parents = sorted(groups, key=lambda pc: int(linear_index(np.array([pc]), pdims)[0]))
        res = [_voxel(p, sorted(groups[pc], key=lambda t: t[1]), cur, mass,
                      int(linear_index(np.array([pc]), pdims)[0]), k) for pc in parents]
        lobes, weights, cov, occ, mat, vmass = (np.array([r[i] for r in res]) for i in range(6))
        cur = LodLevel(np.array(parents, dtype=np.int32), lobes, weights, cov.astype(np.float32), occ, mat,
                       cur.voxel_size * 2.0, cur.origin, pdims, coarse)
        mass = vmass.astype(np.float64)
        out.append(cur)
    return LodPyramid(out, p)
