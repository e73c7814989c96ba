"""Numpy oracle of the curve sampling kernel's geometry: uniform Catmull-Rom spans and frames.

A span with control points ``p0, p1, p2, p3`` (indices from ``Curves.segments()``: ends
duplicated or phantom, closed curves wrapped) is, for ``t`` in [0, 1],

    c(t) = 1/2 [2 p1 + (p2 - p0) t + (2 p0 - 5 p1 + 4 p2 - p3) t^2 + (3 p1 - p0 - 3 p2 + p3) t^3]

(Catmull and Rom 1974, tension 1/2). It passes through ``p1`` at 0 and ``p2`` at 1 with
derivatives ``(p2 - p0)/2`` and ``(p3 - p1)/2``. The radius and the normal are linear
between the span's two inner points; the normal is then made perpendicular to the
tangent ``c'(t)/|c'(t)|``. The per-point normals are ``Curves.frame_normals()`` (given
crimp directions, or parallel transport: :func:`transport_normals` is the plain loop the
vectorized host code is tested against).
"""
import numpy as np


def catmull_rom(p0, p1, p2, p3, t):
    """Positions ``c(t)``: p* (..., 3), t broadcastable to (...,) -> (..., 3) float64."""
    t = np.asarray(t, np.float64)[..., None]
    return 0.5 * (2 * p1 + (p2 - p0) * t + (2 * p0 - 5 * p1 + 4 * p2 - p3) * t ** 2
                  + (3 * p1 - p0 - 3 * p2 + p3) * t ** 3)


def catmull_rom_derivative(p0, p1, p2, p3, t):
    """Derivatives ``c'(t)`` (per unit of t), same shapes as :func:`catmull_rom`."""
    t = np.asarray(t, np.float64)[..., None]
    return 0.5 * ((p2 - p0) + 2 * (2 * p0 - 5 * p1 + 4 * p2 - p3) * t
                  + 3 * (3 * p1 - p0 - 3 * p2 + p3) * t ** 2)


def subdivision_parameters(subdivisions):
    """The ``n`` parameters ``t_j = (j + 1/2) / n`` of a span cut into ``n`` equal steps."""
    n = int(subdivisions)
    if n < 1:
        raise ValueError("subdivisions must be >= 1, got %r" % subdivisions)
    return (np.arange(n) + 0.5) / n


def evaluate(curves, t):
    """Sample every span of ``curves`` at the parameters ``t``.

    Parameters
    ----------
    curves : pyvox.Curves
    t : (T,) float, parameters in [0, 1] (e.g. :func:`subdivision_parameters`)

    Returns
    -------
    position : (S, T, 3) float64
    tangent : (S, T, 3) float64, unit ``c'(t)`` (zero where the span is degenerate)
    normal : (S, T, 3) float64, unit, perpendicular to the tangent
    radius : (S, T) float64
    curve : (S,) int32, curve id of each span
    """
    idx, curve = curves.segments()
    t = np.asarray(t, np.float64).reshape(1, -1)
    p = curves.world_points()
    ctrl = [p[idx[:, k]][:, None, :] for k in range(4)]
    pos = catmull_rom(*ctrl, t)
    d = catmull_rom_derivative(*ctrl, t)
    length = np.linalg.norm(d, axis=-1, keepdims=True)
    tangent = np.where(length > 0, d / np.where(length > 0, length, 1), 0.0)
    fn = curves.frame_normals().astype(np.float64)
    w = t[..., None]
    n = (1 - w) * fn[idx[:, 1]][:, None, :] + w * fn[idx[:, 2]][:, None, :]
    n = n - np.sum(n * tangent, axis=-1, keepdims=True) * tangent
    nl = np.linalg.norm(n, axis=-1, keepdims=True)
    normal = np.where(nl > 1e-12, n / np.where(nl > 1e-12, nl, 1), fn[idx[:, 1]][:, None, :])
    r = curves.radius.astype(np.float64)
    radius = (1 - t) * r[idx[:, 1]][:, None] + t * r[idx[:, 2]][:, None]
    return pos, tangent, normal, radius, curve


def transport_normals(curves):
    """Parallel-transport normals at the control points, one curve and one step at a time.

    Same rule as the host's vectorized ``pyvox.curves.parallel_transport`` (double
    reflection, leftover twist of a closed curve spread evenly), written as the plain loop.

    Returns
    -------
    (P, 3) float64
    """
    t_all = curves.point_tangents()
    t_all = t_all / np.maximum(np.linalg.norm(t_all, axis=1, keepdims=True), 1e-300)
    x_all = curves.world_points()
    out = np.zeros_like(x_all)
    for c in range(curves.n_curves):
        o, n = int(curves.offsets[c]), int(curves.counts[c])
        x, t = x_all[o:o + n], t_all[o:o + n]
        axis = np.zeros(3)
        axis[np.argmin(np.abs(t[0]))] = 1.0
        nrm = [_normalize(axis - axis.dot(t[0]) * t[0])]
        for i in range(1, n):
            nrm.append(_reflect_twice(x[i - 1], x[i], t[i - 1], t[i], nrm[-1]))
        nrm = np.array(nrm)
        if curves.closed[c]:
            back = _reflect_twice(x[-1], x[0], t[-1], t[0], nrm[-1])
            phi = np.arctan2(np.cross(nrm[0], back).dot(t[0]), nrm[0].dot(back))
            for i in range(n):
                a = -phi * i / n
                nrm[i] = nrm[i] * np.cos(a) + np.cross(t[i], nrm[i]) * np.sin(a)
        out[o:o + n] = nrm
    return out


def _normalize(v):
    return v / np.linalg.norm(v)


def _reflect_twice(x0, x1, t0, t1, n0):
    v1 = x1 - x0
    c1 = v1.dot(v1)
    n_l, t_l = n0, t0
    if c1 > 0:
        n_l = n0 - 2 / c1 * v1.dot(n0) * v1
        t_l = t0 - 2 / c1 * v1.dot(t0) * v1
    v2 = t1 - t_l
    c2 = v2.dot(v2)
    n1 = n_l - 2 / c2 * v2.dot(n_l) * v2 if c2 > 0 else n_l
    return _normalize(n1 - n1.dot(t1) * t1)
