"""Catmull-Rom curve collections in CSR form: fibers, yarns, hair (DESIGN §3, paper §3.2).

A :class:`Curves` holds the control points of many uniform Catmull-Rom splines, one
``count`` per curve, with a radius per curve or per point, optional normals (the crimp
direction of a yarn: the paper's "main direction of crimp offset displacement"),
material ids and closed flags. What the voxelizer's kernels read comes from
:meth:`Curves.segments`: for every segment (one Catmull-Rom span, the paper's "node")
the four control point indices ``(p_{i-1}, p_i, p_{i+1}, p_{i+2})`` and its curve id.

End handling (``ends``):

``"duplicate"`` (default)
    An open curve of ``n`` points has ``n - 1`` segments and runs through every point;
    the missing neighbour of an end point is the end point itself.
``"phantom"``
    The first and last points of an open curve only shape the end tangents: ``n``
    points give ``n - 3`` segments, from point 1 to point ``n - 2``. This is how an exact
    conversion from B-splines or polylines is stored (:mod:`pyvox.curve_io`).

A closed curve of ``n`` points has ``n`` segments and its indices wrap, whatever ``ends``.
"""
import numpy as np

from .constants import HOST_THREADS

_ENDS = ("duplicate", "phantom")
#: Uniform Catmull-Rom basis: c(t) = [1, t, t^2, t^3] @ _CATMULL_ROM @ [p0, p1, p2, p3].
_CATMULL_ROM = 0.5 * np.array([[0, 2, 0, 0], [-1, 0, 1, 0], [2, -5, 4, -1], [-1, 3, -3, 1]], np.float64)


def _check(cond, msg):
    if not cond:
        raise ValueError(msg)


def _first_bad(mask):
    return int(np.flatnonzero(mask)[0])


# Points farther from (0, 0, 0) than this many times their extent are stored from their
# centre: float32 world coordinates would keep 4 bits fewer of the extent there (1/16 voxel
# at resolution 65536), and more the farther they lie.
_FAR = 16.0


def _stored_points(points, origin, stored):
    """(P, 3) float32 points from the origin, and the (3,) float64 origin (Curves' doc)."""
    if stored:  # already float32 from ``origin`` (subset, resample, files)
        return np.ascontiguousarray(points, dtype=np.float32), np.asarray(origin, np.float64).reshape(3).copy()
    p = np.asarray(points)
    if origin is None:
        origin = np.zeros(3)
        if p.dtype != np.float32 and p.ndim == 2 and p.shape[0] and p.shape[1] == 3 and np.isfinite(p).all():
            p64 = p.astype(np.float64, copy=False)
            lo, hi = p64.min(axis=0), p64.max(axis=0)
            centre = 0.5 * (lo + hi)
            if np.abs(centre).max() > _FAR * (hi - lo).max():
                origin = centre
    origin = np.asarray(origin, np.float64)
    _check(origin.size == 3, "origin must be 3 numbers, got %s" % (origin.tolist(),))
    origin = origin.reshape(3)
    _check(np.isfinite(origin).all(), "origin must be finite, got %s" % (origin,))
    if p.dtype.kind == "f" and p.dtype.itemsize > 4 and p.ndim == 2 and p.shape[1] == 3 and p.size:
        top = float(np.finfo(np.float32).max)
        with np.errstate(invalid="ignore", over="ignore"):  # bounds first: no (P, 3) temporary
            out = np.abs(np.concatenate([p.min(axis=0), p.max(axis=0)]) - np.tile(origin, 2)).max() > top
            far = (np.abs(p - origin).max(axis=1) > top) if out else None
        if out and far.any():  # finite here, but float32 (the stored points) would make it Inf
            i = int(np.flatnonzero(far)[0])
            raise ValueError("point %d is %s, past float32's range (about 3.4e38), in which curves are stored"
                             % (i, p[i].tolist()))
    if not origin.any():
        return np.ascontiguousarray(p, dtype=np.float32), origin.copy()
    return np.ascontiguousarray(np.asarray(p, np.float64) - origin, dtype=np.float32), origin.copy()


class Curves:
    """A collection of uniform Catmull-Rom curves.

    Parameters
    ----------
    points : (P, 3) float, control points of all curves, curve after curve
    counts : (C,) int, points per curve (each >= 2, closed ones >= 3, open ones >= 4
        with ``ends="phantom"``); they sum to P
    radius : float, (C,) or (P,) float, fiber radius per curve or per point (>= 0)
    normals : (P, 3) float, optional
        Crimp direction per point; when absent, :meth:`frame_normals` transports a
        rotation-minimising frame along each curve.
    material_ids : (C,) int, optional, material per curve (default 0)
    closed : bool or (C,) bool, optional, closed curves wrap (default open)
    ends : {"duplicate", "phantom"}, how open ends are completed (see the module doc)
    origin : (3,) float, optional
        The point ``points`` are stored from. Default: the centre of the points' box when
        they are given in float64 and lie farther from (0, 0, 0) than 16 times their own
        extent (a hair or fabric placed in a world scene), else (0, 0, 0). float32 storage then keeps
        2^-24 of the curves' extent, not of their distance from the world's origin.

    Attributes
    ----------
    points : (P, 3) float32, control points from ``origin`` (world: :meth:`world_points`)
    origin : (3,) float64
    counts : (C,) int64
    radius : (P,) float32, per-point radius
    normals : (P, 3) float32 or None
    material_ids : (C,) uint32
    closed : (C,) bool
    ends : str

    The arrays are read-only and fixed once the curves are made (checked once; an array
    passed in is copied where it would be shared): make a new ``Curves`` to change them.

    Raises
    ------
    ValueError
        Naming the curve or point index: fewer than 2 points in a curve, counts that do
        not sum to P, NaN or Inf points, negative or non-finite radius, bad shapes.
    """

    def __init__(self, points, counts, radius, normals=None, material_ids=None, closed=None,
                 ends="duplicate", origin=None, _stored=False):
        _check(ends in _ENDS, "ends must be one of %s, got %r" % (_ENDS, ends))
        self.ends = ends
        given = points if _stored else np.asarray(points)
        _check(_stored or given.dtype.kind in "fiu", "points must be real numbers, got dtype %s" % given.dtype)
        points, self.origin = _stored_points(given, origin, _stored)
        if not _stored and np.may_share_memory(points, given):  # the curves' own copy, as a Mesh keeps
            points = points.copy()
        _check(points.ndim == 2 and points.shape[1] == 3, "points must be (P, 3), got %s" % (points.shape,))
        counts_in = np.asarray(counts)
        _check(counts_in.ndim == 1, "counts must be 1-D, got shape %s" % (counts_in.shape,))
        _check(counts_in.size == 0 or np.issubdtype(counts_in.dtype, np.integer),
               "counts must be integers, got dtype %s" % counts_in.dtype)
        _check(counts_in.size == 0 or counts_in.dtype.kind == "i" or int(counts_in.max()) < 2**63,
               "counts must fit int64, got %r" % (counts_in.max() if counts_in.size else None))
        counts = counts_in.astype(np.int64)
        n_pts, n_cur = points.shape[0], counts.shape[0]
        if n_cur and counts.min() < 2:
            i = _first_bad(counts < 2)
            raise ValueError("curve %d has %d point(s); a curve needs at least 2" % (i, counts[i]))
        _check(int(counts.sum()) == n_pts,
               "counts sum to %d but there are %d points" % (int(counts.sum()), n_pts))
        bad = ~np.isfinite(points).all(axis=1)
        if bad.any():
            i = _first_bad(bad)
            raise ValueError("point %d (curve %d) is NaN or Inf" % (i, self._curve_of(counts, i)))
        self.points, self.counts = points, counts
        self.offsets = np.zeros(n_cur + 1, np.int64)
        np.cumsum(counts, out=self.offsets[1:])

        cl = np.asarray(False if closed is None else closed)
        _check(cl.dtype.kind in "bui", "closed must be a bool or bools (or 0/1), got %r" % (closed,))
        _check(cl.dtype.kind == "b" or np.isin(cl, (0, 1)).all(), "closed must be bools (or 0/1), got %r" % (closed,))
        if cl.ndim == 0:
            self.closed = np.full(n_cur, bool(cl), dtype=bool)
        else:
            self.closed = cl.astype(bool).reshape(-1)
            _check(self.closed.shape == (n_cur,), "closed must be a bool or (%d,) bools, got %s"
                   % (n_cur, np.shape(closed)))
        short = self.closed & (counts < 3)
        if short.any():
            i = _first_bad(short)
            raise ValueError("closed curve %d has %d points; a closed curve needs at least 3" % (i, counts[i]))
        if ends == "phantom" and n_cur:
            short = (~self.closed) & (counts < 4)
            if short.any():
                i = _first_bad(short)
                raise ValueError("open curve %d has %d points; ends='phantom' needs at least 4" % (i, counts[i]))

        self.radius = self._per_point_radius(radius)
        if normals is not None:
            given_n = normals
            normals = np.ascontiguousarray(normals, dtype=np.float32)
            if not _stored and isinstance(given_n, np.ndarray) and np.may_share_memory(normals, given_n):
                normals = normals.copy()
            _check(normals.shape == (n_pts, 3), "normals must be (%d, 3), got %s" % (n_pts, normals.shape))
            bad = ~np.isfinite(normals).all(axis=1)
            if bad.any():
                raise ValueError("normal %d is NaN or Inf" % _first_bad(bad))
        self.normals = normals
        if material_ids is None:
            self.material_ids = np.zeros(n_cur, np.uint32)
        else:
            m = np.asarray(material_ids)
            _check(m.shape == (n_cur,), "material_ids must be (%d,), got %s" % (n_cur, m.shape))
            _check(m.size == 0 or np.issubdtype(m.dtype, np.integer), "material_ids must be integers")
            if m.size and m.min() < 0:
                raise ValueError("material_ids[%d] is negative" % _first_bad(m < 0))
            if m.size and int(m.max()) > 2**32 - 2:  # uint32, and one past the largest still counts
                raise ValueError("material_ids[%d] is %d, past the uint32 ids the volume stores"
                                 % (_first_bad(m > 2**32 - 2), int(m.max())))
            self.material_ids = m.astype(np.uint32)
        self._segments = None
        self._freeze()

    def _freeze(self):
        # read-only copies, as a Mesh's: an edit in place would skip every check above (a NaN
        # point set afterwards was voxelized silently); arrays a caller passed are copied where
        # they would be shared, and views keep the flags of any array an internal caller shares
        for name in self._FIXED:
            a = self.__dict__.get(name)
            if isinstance(a, np.ndarray):
                a = a.view()
                a.flags.writeable = False
                object.__setattr__(self, name, a)
        self._sealed = True

    def __setstate__(self, state):  # pickle and deepcopy (Dask ships curves so) make writable arrays
        self.__dict__.update(state)
        self._freeze()

    #: the arrays a Curves fixes at construction (checked once; make a new Curves to change them)
    _FIXED = ("points", "counts", "offsets", "closed", "radius", "normals", "material_ids", "origin")

    def __setattr__(self, name, value):
        if name in self._FIXED and self.__dict__.get("_sealed"):
            raise AttributeError("Curves.%s is fixed once the curves are made (they are checked once): make a new "
                                 "Curves" % name)
        object.__setattr__(self, name, value)

    @staticmethod
    def _curve_of(counts, point):
        return int(np.searchsorted(np.cumsum(counts), point, side="right"))

    def _per_point_radius(self, radius):
        r = np.asarray(radius, dtype=np.float64)
        n_pts, n_cur = self.points.shape[0], self.counts.shape[0]
        f32max = float(np.finfo(np.float32).max)
        if r.ndim == 0:
            _check(np.isfinite(r) and r >= 0, "radius must be finite and >= 0, got %r" % float(r))
            _check(r <= f32max, "radius %r is past float32's range, in which curves are stored" % float(r))
            return np.full(n_pts, r, dtype=np.float32)
        _check(r.ndim == 1 and r.shape[0] in (n_cur, n_pts),
               "radius must be a scalar, (C,)=(%d,) or (P,)=(%d,), got %s" % (n_cur, n_pts, r.shape))
        bad = ~(np.isfinite(r) & (r >= 0) & (r <= f32max))
        what = "curve" if r.shape[0] == n_cur else "point"
        if bad.any():
            i = _first_bad(bad)
            raise ValueError("radius of %s %d is %r; it must be finite, >= 0 and within float32's range"
                             % (what, i, float(r[i])))
        if what == "curve":
            r = np.repeat(r, self.counts)
        return r.astype(np.float32)

    # ---- sizes -------------------------------------------------------------------------
    @property
    def n_curves(self):
        return int(self.counts.shape[0])

    @property
    def n_points(self):
        return int(self.points.shape[0])

    def world_points(self):
        """(P, 3) float64: the control points in world coordinates, ``points + origin``."""
        return self.points.astype(np.float64) + self.origin

    @property
    def segment_counts(self):
        """(C,) int64: segments per curve (closed: n, open: n - 1, phantom open: n - 3)."""
        open_loss = 3 if self.ends == "phantom" else 1
        return np.where(self.closed, self.counts, self.counts - open_loss)

    @property
    def n_segments(self):
        """Number of Catmull-Rom segments: the paper's node count (see procedural.py)."""
        return int(self.segment_counts.sum())

    @property
    def max_radius(self):
        return float(self.radius.max()) if self.n_points else 0.0

    # ---- what the kernel reads ---------------------------------------------------------
    def segments(self):
        """Control point indices and curve id of every segment.

        Returns
        -------
        index : (S, 4) int32, rows ``(p_{i-1}, p_i, p_{i+1}, p_{i+2})`` into ``points``,
            ends duplicated (or phantom), closed curves wrapped
        curve : (S,) int32, the curve each segment belongs to

        Both arrays are computed once and cached (vectorized: no loop over curves).
        """
        if self._segments is None:
            _check(self.n_points < 2**31, "%d points do not fit int32 indices; generate in chunks"
                   % self.n_points)
            self._segments = _segment_table(self.counts, self.offsets, self.closed, self.ends)
        return self._segments

    def segment_bounds(self):
        """Conservative box of every segment, grown by its largest radius.

        A Catmull-Rom span is a cubic Bezier with controls ``p_i, p_i + (p_{i+1} -
        p_{i-1})/6, p_{i+1} - (p_{i+2} - p_i)/6, p_{i+1}``; it lies in their convex hull,
        so their box bounds it (the control points alone do not: the spline overshoots).

        Returns
        -------
        lo, hi : (S, 3) float32, from ``origin``
        """
        idx, _ = self.segments()
        p = [self.points[idx[:, k]] for k in range(4)]
        b1 = p[1] + (p[2] - p[0]) / 6
        b2 = p[2] - (p[3] - p[1]) / 6
        lo = np.minimum(np.minimum(p[1], p[2]), np.minimum(b1, b2))
        hi = np.maximum(np.maximum(p[1], p[2]), np.maximum(b1, b2))
        r = np.maximum(self.radius[idx[:, 1]], self.radius[idx[:, 2]])[:, None]
        return lo - r, hi + r

    @property
    def bbox(self):
        """(2, 3) float64: box holding every curve and its radius (from segment_bounds)."""
        if self.n_points == 0:
            return np.zeros((2, 3))
        lo, hi = self.segment_bounds()
        return np.array([lo.min(axis=0), hi.max(axis=0)], dtype=np.float64) + self.origin

    def point_tangents(self):
        """(P, 3) float64: Catmull-Rom derivative at each control point, ``(p_{i+1} - p_{i-1}) / 2``.

        Open ends use the duplicated neighbour, closed curves wrap; phantom end points
        get their neighbour's difference.
        """
        p = self.points.astype(np.float64)
        i = np.arange(self.n_points)
        cid = np.repeat(np.arange(self.n_curves), self.counts)
        o, n = self.offsets[:-1][cid], self.counts[cid]
        k = i - o
        wrap = self.closed[cid]
        prev = np.where(wrap, o + (k - 1) % n, np.maximum(i - 1, o))
        nxt = np.where(wrap, o + (k + 1) % n, np.minimum(i + 1, o + n - 1))
        return 0.5 * (p[nxt] - p[prev])

    def frame_normals(self):
        """(P, 3) float32 unit normals at the control points, perpendicular to the tangents.

        Given ``normals`` (crimp directions) are made perpendicular to the tangent;
        otherwise a rotation-minimising (parallel-transport) frame is carried along each
        curve; on closed curves the leftover twist is spread evenly so the frame closes.
        """
        t = _unit(self.point_tangents())
        if self.normals is not None:
            n = self.normals.astype(np.float64)
            n = n - np.sum(n * t, axis=1, keepdims=True) * t
            return _unit(n, fallback=_any_perpendicular(t)).astype(np.float32)
        return parallel_transport(self.points.astype(np.float64), t, self.counts, self.offsets,
                                  self.closed).astype(np.float32)

    # ---- manipulation ------------------------------------------------------------------
    def resample(self, points_per_segment):
        """Denser control points on the same splines: ``k`` evaluations ``t = j/k`` a segment.

        Open curves keep their last point (``S_c k + 1`` points), closed ones get
        ``S_c k``; radius and normals are linear within a segment. The result uses
        ``ends="duplicate"``, so it is close to, not equal to, the original spline.

        Returns
        -------
        Curves
        """
        _check(isinstance(points_per_segment, (int, np.integer)) and not isinstance(points_per_segment, (bool, np.bool_)),
               "points_per_segment must be an integer, got %r" % (points_per_segment,))
        k = int(points_per_segment)
        _check(k >= 1, "points_per_segment must be >= 1, got %r" % points_per_segment)
        idx, curve = self.segments()
        u = np.arange(k) / k
        basis = np.stack([np.ones_like(u), u, u * u, u ** 3], axis=1) @ _CATMULL_ROM  # (k, 4)
        p = self.points.astype(np.float64)
        pts = np.einsum("kj,sjd->skd", basis, p[idx]).reshape(-1, 3)
        def lerp(a):
            return (1 - u)[None, :, None] * a[idx[:, 1]][:, None] + u[None, :, None] * a[idx[:, 2]][:, None]

        r = lerp(self.radius.astype(np.float64)[:, None]).reshape(-1)
        nrm = None if self.normals is None else lerp(self.normals.astype(np.float64)).reshape(-1, 3)
        seg_counts = self.segment_counts
        ends = np.flatnonzero(~self.closed)
        if ends.size:
            # Open curves: append the end point t = 1 of their last segment.
            last = idx[np.cumsum(seg_counts)[ends] - 1, 2]
            at = np.cumsum(seg_counts * k)[ends]
            pts = np.insert(pts, at, p[last], axis=0)
            r = np.insert(r, at, self.radius[last])
            if nrm is not None:
                nrm = np.insert(nrm, at, self.normals[last], axis=0)
        counts = seg_counts * k + np.where(self.closed, 0, 1)
        return Curves(pts.astype(np.float32), counts, r, nrm, self.material_ids, self.closed, origin=self.origin,
                      _stored=True)

    def subset(self, curve_ids):
        """A new Curves holding the listed curves, in that order.

        Parameters
        ----------
        curve_ids : (k,) int curve indices, or an (n_curves,) bool mask
        """
        raw = np.asarray(curve_ids)
        if raw.dtype == bool:
            if raw.shape != (self.n_curves,):
                raise ValueError("a bool curve mask must have shape (%d,), got %s" % (self.n_curves, raw.shape))
            raw = np.flatnonzero(raw)
        elif raw.size and not np.issubdtype(raw.dtype, np.integer):
            raise TypeError("curve_ids must be integers or a bool mask, got dtype %s" % raw.dtype)
        ids = raw.astype(np.int64).reshape(-1)
        if ids.size and (ids.min() < 0 or ids.max() >= self.n_curves):
            raise ValueError("curve id %d out of range 0..%d" % (int(ids[(ids < 0) | (ids >= self.n_curves)][0]),
                                                                 self.n_curves - 1))
        pick = _ranges(self.offsets[ids], self.counts[ids])
        return Curves(self.points[pick], self.counts[ids], self.radius[pick],
                      None if self.normals is None else self.normals[pick], self.material_ids[ids],
                      self.closed[ids], self.ends, origin=self.origin, _stored=True)

    @staticmethod
    def concatenate(parts):
        """Join Curves with the same ``ends`` into one (normals kept only if all have them)."""
        parts = list(parts)
        _check(parts, "concatenate needs at least one Curves")
        bad = next((i for i, c in enumerate(parts) if not isinstance(c, Curves)), None)
        if bad is not None:
            raise TypeError("concatenate joins Curves; parts[%d] is a %s" % (bad, type(parts[bad]).__name__))
        _check(len({c.ends for c in parts}) == 1, "cannot join curves with different ends modes")
        normals = None
        if all(c.normals is not None for c in parts):
            normals = np.concatenate([c.normals for c in parts])
        one = all(np.array_equal(c.origin, parts[0].origin) for c in parts)
        # one origin: the stored points as they are; several: world points, a new origin
        pts = np.concatenate([c.points if one else c.world_points() for c in parts])
        return Curves(pts, np.concatenate([c.counts for c in parts]),
                      np.concatenate([c.radius for c in parts]), normals,
                      np.concatenate([c.material_ids for c in parts]),
                      np.concatenate([c.closed for c in parts]), parts[0].ends,
                      origin=parts[0].origin if one else None, _stored=one)

    # ---- files -------------------------------------------------------------------------
    def save(self, path):
        """Write ``.npz`` (everything), ``.bcc`` (type C0) or ``.obj`` (``l`` polylines), atomically.

        BCC and OBJ keep points, counts and closed flags only.
        """
        from . import curve_io
        curve_io.save(self, path)

    @staticmethod
    def load(path, **options):
        """Read ``.tfx`` (TressFX 3/4), ``.bcc``, ``.obj`` polylines or pyvox ``.npz``.

        ``options`` go to the reader (see :func:`pyvox.curve_io.load`): e.g. ``radius``,
        ``convert="interpolate" | "exact"`` for B-spline and polyline BCC files.
        """
        from . import curve_io
        return curve_io.load(path, **options)

    def __eq__(self, other):
        if not isinstance(other, Curves):
            return NotImplemented
        same_n = (self.normals is None) == (other.normals is None)
        return (same_n and self.ends == other.ends and np.array_equal(self.counts, other.counts)
                and np.array_equal(self.origin, other.origin) and np.array_equal(self.points, other.points)
                and np.array_equal(self.radius, other.radius)
                and np.array_equal(self.material_ids, other.material_ids)
                and np.array_equal(self.closed, other.closed)
                and (self.normals is None or np.array_equal(self.normals, other.normals)))

    __hash__ = None

    def __repr__(self):
        return "Curves(%d curves, %d points, %d segments, max radius %.4g, %d closed)" % (
            self.n_curves, self.n_points, self.n_segments, self.max_radius, int(self.closed.sum()))


def _ranges(starts, lengths):
    """Concatenated ``arange(s, s + n)`` for every (s, n), vectorized."""
    lengths = np.asarray(lengths, dtype=np.int64)
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, np.int64)
    first = np.repeat(np.asarray(starts, np.int64) - np.concatenate([[0], np.cumsum(lengths)[:-1]]), lengths)
    return first + np.arange(total)


def _segment_table(counts, offsets, closed, ends):
    """(S, 4) int32 control indices and (S,) int32 curve ids; see :meth:`Curves.segments`.

    In C (bindings/curves.c ``curve_segment_table``, threaded: flat fabric's 8.4 M spans
    0.22 -> 0.03 s) where every curve has the points its kind needs (as :class:`Curves`
    validates); else :func:`_segment_table_numpy`, whose results it gives exactly."""
    counts = np.ascontiguousarray(counts, np.int64)
    offsets = np.ascontiguousarray(offsets, np.int64)
    closed = np.ascontiguousarray(closed, bool)
    phantom = ends == "phantom"
    need = np.where(closed, 3, 4 if phantom else 2)
    if counts.size == 0 or counts.shape != closed.shape or np.any(counts < need) or int(offsets[-1]) >= 2**31:
        return _segment_table_numpy(counts, offsets, closed, ends)
    from . import _ext
    S = int(np.where(closed, counts, counts - (3 if phantom else 1)).sum())
    index = np.empty((S, 4), np.int32)
    curve = np.empty(S, np.int32)
    _ext.curve_segment_table(counts, offsets, closed, phantom, index, curve, HOST_THREADS)
    return index, curve


def _segment_table_numpy(counts, offsets, closed, ends):
    """:func:`_segment_table` in numpy (the reference of the C form).

    Works on per-point masks (is this point a curve's first / last?) and fixes only the
    few rows at curve ends, so it costs a handful of passes over P int32 values.
    """
    n_pts = int(offsets[-1])
    open_loss = 3 if ends == "phantom" else 1
    seg_counts = np.where(closed, counts, counts - open_loss)
    curve = np.repeat(np.arange(counts.shape[0], dtype=np.int32), seg_counts)
    first, last = offsets[:-1], offsets[1:] - 1
    is_first = np.zeros(n_pts, bool)
    is_first[first] = True
    is_last = np.zeros(n_pts, bool)
    is_last[last] = True
    # A segment starts at every point but the last `open_loss` of an open curve.
    starts = np.ones(n_pts, bool)
    for j in range(open_loss):
        starts[last[~closed] - j] = False
    i = np.flatnonzero(starts).astype(np.int32)
    index = np.empty((i.shape[0], 4), np.int32)
    if ends == "phantom":
        index[:] = i[:, None] + np.arange(4, dtype=np.int32)
    else:
        index[:, 0], index[:, 1], index[:, 2], index[:, 3] = i - 1, i, i + 1, i + 2
        open_first = np.flatnonzero(is_first[i])
        index[open_first, 0] = i[open_first]  # duplicated start (closed rows are redone below)
        fix = np.flatnonzero(is_last[np.minimum(i + 1, n_pts - 1)])
        index[fix, 3] = index[fix, 2]  # duplicated end
    wrap = np.flatnonzero(closed[curve]) if closed.any() else np.zeros(0, np.int64)
    if wrap.size:
        c = curve[wrap]
        k = i[wrap] - first[c]
        for j in range(4):
            index[wrap, j] = first[c] + (k - 1 + j) % counts[c]
    return index, curve


def _unit(v, fallback=None):
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    small = norm[..., 0] < 1e-12
    out = v / np.where(norm < 1e-12, 1.0, norm)
    if small.any():
        out[small] = fallback[small] if fallback is not None else np.array([1.0, 0.0, 0.0])
    return out


def _any_perpendicular(t):
    """A unit vector perpendicular to each t: the axis least aligned with t, projected."""
    axis = np.zeros_like(t)
    axis[np.arange(t.shape[0]), np.argmin(np.abs(t), axis=1)] = 1.0
    n = axis - np.sum(axis * t, axis=1, keepdims=True) * t
    return _unit(n)


def parallel_transport(points, tangents, counts, offsets, closed):
    """Rotation-minimising normals along every curve (double reflection, Wang et al. 2008).

    The walk along each curve in C (``_ext.curve_transport``, curves on threads: one curve of
    100k points took 6.0 s in the numpy loop over its points), the closing correction of
    closed curves vectorized; :func:`parallel_transport_numpy` is the numpy form.

    Parameters
    ----------
    points, tangents : (P, 3) float64, control points and unit tangents
    counts, offsets : (C,), (C+1,) int64
    closed : (C,) bool

    Returns
    -------
    normals : (P, 3) float64, unit, perpendicular to the tangents
    """
    from . import _ext
    points = np.ascontiguousarray(points, np.float64)
    tangents = np.ascontiguousarray(tangents, np.float64)
    normals = np.zeros_like(points)
    if points.shape[0] == 0:
        return normals
    _ext.curve_transport(points, tangents, np.ascontiguousarray(counts, np.int64),
                         np.ascontiguousarray(offsets, np.int64), normals, HOST_THREADS)
    return _close_frames(points, tangents, counts, offsets, closed, normals)


def parallel_transport_numpy(points, tangents, counts, offsets, closed):
    """:func:`parallel_transport` in numpy, vectorized across curves (step ``k`` advances
    every curve longer than ``k`` at once): the reference of the C walk."""
    normals = np.zeros_like(points)
    if points.shape[0] == 0:
        return normals
    starts = offsets[:-1]
    normals[starts] = _any_perpendicular(tangents[starts])
    order = np.argsort(-counts, kind="stable")
    sorted_counts = counts[order]
    for k in range(1, int(counts.max())):
        act = order[: int(np.searchsorted(-sorted_counts, -k, side="left"))]
        i = starts[act] + k
        normals[i] = _transport(points[i - 1], points[i], tangents[i - 1], tangents[i], normals[i - 1])
    return _close_frames(points, tangents, counts, offsets, closed, normals)


def _close_frames(points, tangents, counts, offsets, closed, normals):
    """A closed curve's frames turned back, evenly along it, by the angle they miss by."""
    starts = offsets[:-1]
    if closed.any():
        c = np.flatnonzero(closed)
        first, last = starts[c], starts[c] + counts[c] - 1
        back = _transport(points[last], points[first], tangents[last], tangents[first], normals[last])
        t0, n0 = tangents[first], normals[first]
        phi = np.arctan2(np.sum(np.cross(n0, back) * t0, axis=1), np.sum(n0 * back, axis=1))
        idx = _ranges(first, counts[c])
        frac = (idx - np.repeat(first, counts[c])) / np.repeat(counts[c], counts[c])
        a = -np.repeat(phi, counts[c]) * frac
        t, n = tangents[idx], normals[idx]
        normals[idx] = n * np.cos(a)[:, None] + np.cross(t, n) * np.sin(a)[:, None]
    return normals


def _transport(x0, x1, t0, t1, n0):
    """Carry normal n0 from (x0, t0) to (x1, t1) by two reflections, then re-orthonormalise."""
    v1 = x1 - x0
    c1 = np.sum(v1 * v1, axis=1, keepdims=True)
    s1 = np.where(c1 > 0, 2.0 / np.where(c1 > 0, c1, 1.0), 0.0)
    n_l = n0 - s1 * np.sum(v1 * n0, axis=1, keepdims=True) * v1
    t_l = t0 - s1 * np.sum(v1 * t0, axis=1, keepdims=True) * v1
    v2 = t1 - t_l
    c2 = np.sum(v2 * v2, axis=1, keepdims=True)
    s2 = np.where(c2 > 0, 2.0 / np.where(c2 > 0, c2, 1.0), 0.0)
    n1 = n_l - s2 * np.sum(v2 * n_l, axis=1, keepdims=True) * v2
    n1 = n1 - np.sum(n1 * t1, axis=1, keepdims=True) * t1
    return _unit(n1, fallback=_any_perpendicular(t1))
