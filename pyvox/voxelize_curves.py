"""Catmull-Rom curves in the voxelization pipeline: the :class:`CurveNodes` node kind.

A node is one uniform Catmull-Rom span (paper §3.2: the 4 control points it interpolates),
cut into pieces no longer than ``V/2`` voxels (the device counts the pieces, as the mesh
path splits triangles), so a node's box meets at most two blocks a side (plus its
radius) and never draws many samples it then discards. Kernels: ``clkernels/curve_prepare.cl`` (pieces, sample counts,
block pairs) and ``clkernels/curve_emit.cl`` (samples); everything after emission (hash
set, node lists, batching, gather, fit, coverage) is the shared pipeline of
:mod:`pyvox.voxelize`. Importing this module registers the kind for :class:`~pyvox.Curves`.

Samples per node: ``n_t`` steps along the piece, either the fixed ``subdivisions`` (the
paper's 60: centre-line samples only) or adaptive, the piece's speed bound over the
spacing (one L3 cell / ``sampling_rate``), so consecutive samples are never farther apart
than the spacing; in adaptive mode a curve whose cross-section area exceeds one
spacing^2 also fills its disc with ``n_d`` points a step. Orientation "auto" is tangents.
Curves draw no random numbers: the ``seed`` of :func:`pyvox.voxelize` does not change them.
"""
import math
import time

import numpy as np

from .constants import HOST_THREADS
from .curves import Curves, _segment_table
from .voxelize import (_EMIT_CHUNK, _GROW, _U32, NODE_KINDS, NodeKind, _check, _launch, _place_args, _run_enqueued,
                       _upload_counters)

#: Most cross-section points a step (a 16-bit field of the per-node record).
DISC_MAX = 65535
#: Disc directions tabulated: step ``it`` reads entries ``it .. it + n_d - 1``.
DISC_TABLE = 2 * 65536
#: Most steps a piece (16 bits); pieces are cut shorter when the rate asks for more.
STEPS_MAX = 65535
#: Host arrays are converted in chunks of this many rows (bounded temporaries).
_CHUNK = 1 << 22
_F32 = np.float32


def disc_directions(n=DISC_TABLE):
    """Unit directions of the sunflower disc set: angle ``i`` times the golden angle.

    Returns
    -------
    (n, 2) float32, ``(cos, sin)``
    """
    a = np.arange(n, dtype=np.float64) * (math.pi * (3.0 - math.sqrt(5.0)))
    return np.stack([np.cos(a), np.sin(a)], 1).astype(np.float32)


def max_piece_length(voxels_per_block, sampling_rate):
    """Longest piece (voxels): half a block, shorter when a piece would need over
    :data:`STEPS_MAX` steps at this rate. float32, as the kernel receives it."""
    return _F32(min(0.5 * voxels_per_block, 0.99 * STEPS_MAX / (8.0 * sampling_rate)))


def to_grid32(points, origin, h):
    """``((p - origin) / h)`` in float64, rounded to float32, in bounded chunks.

    Parameters
    ----------
    points : (P, 3) float, origin : (3,) float64, h : float

    Returns
    -------
    (P, 3) float32
    """
    out = np.empty((len(points), 3), np.float32)
    for a in range(0, len(points), _CHUNK):
        out[a:a + _CHUNK] = (np.asarray(points[a:a + _CHUNK], np.float64) - origin) / h
    return out


#: Control points a chunk (clkernels/include/pv/curve.h PV_CP_CHUNK): each chunk is stored
#: from its own origin cell (:func:`to_grid_cells`).
CP_CHUNK = 8


def to_grid_cells(points, origin, h, V):
    """Grid coordinates from the origin cells of chunks of :data:`CP_CHUNK` points, as the
    kernels take them (``_ext.curve_to_grid`` with ``V``): chunk ``c``'s origin is
    ``O_c = V floor(min_i g_i / V)`` over its points' ``g = (p - origin) / h`` (float64), a
    multiple of the block size, and its points are ``float32(g - O_c)``, so their precision
    is float32's of the chunk's own extent, not of its place in the grid.

    Parameters
    ----------
    points : (P, 3) float, origin : (3,) float64, h : float, V : int voxels per block

    Returns
    -------
    cp : (P, 3) float32, corg : (ceil(P / CP_CHUNK), 3) int32
    """
    g = (np.asarray(points, np.float32).astype(np.float64) - np.asarray(origin, np.float64)) / h
    P = len(g)
    n = -(-P // CP_CHUNK)
    pad = np.full((n * CP_CHUNK - P, 3), np.inf)
    mn = np.concatenate([g, pad]).reshape(n, CP_CHUNK, 3).min(axis=1)
    O = V * np.floor(mn / V)
    return (g - np.repeat(O, CP_CHUNK, axis=0)[:P]).astype(np.float32), O.astype(np.int32)


class SpanSet:
    """Chosen spans of some curves, as the voxelizer sees them: a shard of a sharded
    voxelization (:func:`pyvox.voxelize` with more spans than ``shard_spans``).

    Each span keeps its four control points, radii, material id (already offset to the
    whole scene's numbering) and, where the voxelizer reads them, the normals of the
    whole curves, so a span samples exactly as it does among all the others.

    Parameters
    ----------
    points : (P, 3) float32 from ``origin`` (3,) float64 (as :class:`pyvox.Curves`' points),
    radius : (P,) float32, normals : (P, 3) float32 or None
    index : (S, 4) int32 control-point indices into ``points``
    span_material : (S,) uint32, n_materials : int, the whole scene's material count
    parts : None, or ((start, origin), ...): point ``start`` (a multiple of CP_CHUNK, the first
        0) onwards is stored from ``origin`` (3,) float64, up to the next part's start: the
        points of several Curves in their own floats (re-expressing them from one origin
        would round them again, and the shard would not be the one pass's bit for bit)
    speed_max : float or None, the whole scene's span speed bound (world units), so that fixed
        subdivisions' weights have the one pass's divisor (None: these spans' own)
    owned : (S,) bool or None, the spans this shard counts when they are skipped (a span
        meeting several shards' rows is in each of them)
    """

    def __init__(self, points, radius, normals, index, span_material, n_materials, origin=(0.0, 0.0, 0.0),
                 parts=None, speed_max=None, owned=None):
        self.points, self.radius, self.normals = points, radius, normals
        self.origin = np.asarray(origin, np.float64).reshape(3)
        self.index, self.span_material, self.n_materials = index, span_material, int(n_materials)
        self.parts = parts if parts is not None else ((0, self.origin),)
        _check(self.parts[0][0] == 0 and all(a % CP_CHUNK == 0 for a, _ in self.parts),
               "SpanSet parts must start at 0 and at multiples of %d points" % CP_CHUNK)
        self.speed_max = None if speed_max is None else float(speed_max)
        self.owned = owned
        _check(owned is None or len(owned) == len(index), "owned must hold a flag a span")

    @property
    def n_points(self):
        return len(self.points)

    @property
    def n_segments(self):
        return len(self.index)

    def frame_normals(self):
        _check(self.normals is not None, "this span set was made without normals")
        return self.normals


def _span_table(c):
    """(S, 4) int32 control indices and (S,) the row of each span's material, as the
    voxelizer takes them: a zero-length span (four equal control points) as four times its
    p1 (``_ext.curve_zero_spans``), so that the kernels skip it wherever its points' chunks
    lie; the Curves' own table is not changed."""
    if isinstance(c, SpanSet):
        return c.index, None
    from . import _ext
    idx, cur = _segment_table(c.counts, c.offsets, c.closed, c.ends)
    pts = np.ascontiguousarray(c.points, np.float32)
    if len(idx) and _ext.curve_zero_spans(pts, idx, None, HOST_THREADS):
        out = idx.copy()
        _ext.curve_zero_spans(pts, idx, out, HOST_THREADS)
        idx = out
    return idx, cur


def _span_materials(c, cur):
    return c.span_material if isinstance(c, SpanSet) else c.material_ids[cur]


def _point_parts(c):
    """(start, end, origin) of each run of ``c``'s points stored from one origin."""
    parts = getattr(c, "parts", None) or ((0, c.origin),)
    ends = [a for a, _ in parts[1:]] + [c.n_points]
    return [(int(a), int(b), np.asarray(o, np.float64)) for (a, o), b in zip(parts, ends)]


def _n_materials(c):
    return c.n_materials if isinstance(c, SpanSet) else int(c.material_ids.max()) + 1


def fills_discs(r_max, rate8):
    """Whether adaptive sampling fills some curve's cross-section disc: its area, ``r_max``
    (grid units, float32 as prepare() converts it) squared times pi, exceeds one spacing^2
    (``rate8 = 8 * sampling_rate``)."""
    return math.pi * float(r_max) * float(r_max) * float(rate8) ** 2 > 1.0


def _hull_bounds(c, table=None, speed=None):
    """(2, 3) float64 box of every span's Bezier controls grown by its radius (float32, in
    C), padded by a few float32 ulps of the scene so rounding cannot put a sample outside
    it. ``table``: the span table (:func:`pyvox.curves._segment_table`), built if None.
    ``speed``: a (1,) float64 array raised to the largest span speed bound (world units a
    unit of the span's parameter; :func:`fixed_weight_divisor`)."""
    from . import _ext
    _check(len(getattr(c, "parts", ())) <= 1, "_hull_bounds takes points stored from one origin")
    idx, _ = table if table is not None else _span_table(c)
    lo, hi = np.full(3, np.inf, np.float32), np.full(3, -np.inf, np.float32)
    # b1 = p1 + (p2 - p0) / 6, b2 = p2 - (p3 - p1) / 6 in float32 (bindings/curves.c; the
    # numpy form is in tests/test05_curves_records.py)
    args = (np.ascontiguousarray(c.points, np.float32), np.ascontiguousarray(c.radius, np.float32),
            np.ascontiguousarray(idx, np.int32), lo, hi, HOST_THREADS)
    _ext.curve_bounds(*(args + ((speed,) if speed is not None else ())))
    lo, hi = lo.astype(np.float64), hi.astype(np.float64)
    pad = 4 * np.finfo(np.float32).eps * max(float(np.abs(np.concatenate([lo, hi])).max()), 1e-30)
    return np.stack([lo - pad, hi + pad]) + c.origin  # the points are stored from c.origin


#: The largest divisor of fixed-subdivision weights (:func:`fixed_weight_divisor`): weights
#: follow arc length on spans up to this many times ``subdivisions / (8 rate)`` voxels (480
#: at 60 and rate 1) and are clamped past it, so that one very long span (a guide or warp
#: line across the grid) cannot push every other span's 16-bit weight to its last quanta: at
#: 64 a span of L voxels keeps ``65535 * 8 rate L / (64 subdivisions)`` quanta a sample (136
#: for L = 1 at 60), where an unbounded divisor left one (review of session 24).
WEIGHT_DIVISOR_MAX = 64.0


def fixed_weight_divisor(speed_max, h, rate8, subdivisions):
    """The divisor of every sample weight with fixed ``subdivisions``: a sample stands for
    ``|c'(t)| / subdivisions`` voxels of its span, ``|c'(t)| rate8 / subdivisions`` spacings,
    which is over 1 on spans longer than ``subdivisions / rate8`` voxels; the 16-bit weight
    holds at most 1, so all weights are divided by the scene's largest (from ``speed_max``,
    world units, a bound on every span's speed), at most :data:`WEIGHT_DIVISOR_MAX`, and stay
    in proportion to arc length. Lobes are normalised, so a common divisor changes nothing
    but the weights' rounding; it is 1 where no span is that long (the volume's bits then do
    not change). The volume's ``stats["curve_weight_divisor"]`` records it."""
    d = float(speed_max) / float(h) * float(rate8) / float(subdivisions)
    return min(max(1.0, d), WEIGHT_DIVISOR_MAX)


#: samples a moment record holds at least (curve_emit.cl PV_RUN_MIN): the batch plan's
#: bound on a node's payload slots
_RUN_MIN = 3


class CurveNodes(NodeKind):
    """Spans of one or more :class:`~pyvox.Curves` (clkernels/curve_prepare.cl, curve_emit.cl).

    Parameters
    ----------
    curves : list of Curves, one volume; material ids of each Curves are offset so that
        they stay apart from the others' (and from meshes')
    orientation : {"auto", "tangents", "normals"}; "auto" is tangents; "normals" uses the
        curves' crimp directions or, without them, a parallel-transport frame
    """
    name = "curve spans"
    moments = True

    def __init__(self, curves, orientation):
        self.curves = [c for c in curves if c.n_segments > 0]
        _check(len(self.curves) > 0, "the curves have no spans to voxelize")
        self.orientation = "tangents" if orientation == "auto" else orientation
        self.mat_counts = [_n_materials(c) for c in self.curves]
        self.n_materials = int(sum(self.mat_counts))
        self.n_input = int(sum(c.n_segments for c in self.curves))
        self.uses_disc = False
        self.split = False
        # the scene's largest span speed bound (fixed subdivisions' weights): a shard's span
        # sets carry the whole scene's; else bbox() finds it
        known = [getattr(c, "speed_max", None) for c in self.curves]
        self.speed_max = max(known) if known and None not in known else None

    def bbox(self):
        # the span tables, kept for prepare() (which drops them): built once a voxelization
        self._tables = [_span_table(c) for c in self.curves]
        speed = np.zeros(1)
        b = np.stack([_hull_bounds(c, t, speed) for c, t in zip(self.curves, self._tables)])
        if self.speed_max is None:
            self.speed_max = float(speed[0])
        return np.stack([b[:, 0].min(0), b[:, 1].max(0)])

    def passes(self):
        return ["curves"]

    # ---- stage 2a/b -------------------------------------------------------------------
    def prepare(self, ctx):
        g, pool, K, q = ctx.grid, ctx.pool, ctx.K, ctx.queue
        subdiv = getattr(ctx, "subdivisions", None)
        self.subdivisions = 0 if subdiv is None else int(subdiv)
        self.rate8 = _F32(8.0 * ctx.sampling_rate)
        # emission's rate8: with fixed subdivisions, divided by the weight divisor (only the
        # weights' len_scale reads it there; curve_emit.cl)
        self.weight_divisor = 1.0
        if self.subdivisions:
            if self.speed_max is None:  # a grid given without the scene's bounds
                speed = np.zeros(1)
                for c in self.curves:
                    _hull_bounds(c, None, speed)
                self.speed_max = float(speed[0])
            self.weight_divisor = fixed_weight_divisor(self.speed_max, g.h, self.rate8, self.subdivisions)
        self.rate8_emit = _F32(float(self.rate8) / self.weight_divisor)
        # each Curves' points from a multiple of CP_CHUNK, so that a chunk of points (one origin
        # cell, to_grid_cells) is one Curves'; the rows between are padding no span reads
        self.pt_base = np.cumsum([0] + [-(-c.n_points // CP_CHUNK) * CP_CHUNK for c in self.curves])
        n_pts = int(self.pt_base[-1])
        S = self.n_input
        _check(n_pts < 2**32 - 1 and S < 2**32 - 1, "too many curve points (%d) or spans (%d)" % (n_pts, S))
        cp = np.zeros((n_pts, 3), np.float32)
        rad = np.zeros(n_pts, np.float32)
        corg = np.zeros((n_pts // CP_CHUNK, 3), np.int32)
        seg = None
        mats = np.empty(S, np.uint32) if ctx.n_materials > 1 else None
        po = so = 0
        mb = self.mat_base
        from . import _ext
        for ci, (c, nm) in enumerate(zip(self.curves, self.mat_counts)):
            # to_grid_cells(c.points) and float32(r / h) in C, on threads (flat fabric: 0.45 -> 0.05 s);
            # the points are stored from c.origin: the grid's origin taken from it, in float64
            po = int(self.pt_base[ci])
            for a, b, o in _point_parts(c):  # a shard's span set: each Curves' points from its own origin
                origin = np.ascontiguousarray(np.asarray(g.origin, np.float64) - o, np.float64)
                c0 = (po + a) // CP_CHUNK
                _ext.curve_to_grid(np.ascontiguousarray(c.points[a:b], np.float32),
                                   np.ascontiguousarray(c.radius[a:b], np.float32), origin, float(g.h),
                                   cp[po + a:po + b], rad[po + a:po + b], HOST_THREADS, int(g.V),
                                   corg[c0:c0 + -(-(b - a) // CP_CHUNK)])
            tables = getattr(self, "_tables", None)
            idx, cur = tables.pop(0) if tables else _span_table(c)
            if len(self.curves) == 1 and idx.dtype == np.int32 and idx.flags.c_contiguous:
                seg = idx.view(np.uint32)  # the table itself (indices >= 0): no copy
            else:
                if seg is None:
                    seg = np.empty((S, 4), np.uint32)
                seg[so:so + len(idx)] = idx.astype(np.uint32) + np.uint32(po)
            if mats is not None:
                mats[so:so + len(idx)] = _span_materials(c, cur) + np.uint32(mb)
            del idx, cur
            so += c.n_segments
            mb += nm
        self.b_cp = pool.adopt("cv_cp", cp)
        self.b_corg = pool.adopt("cv_corg", corg)
        self.b_seg = pool.adopt("cv_seg", seg)
        self.b_rad = pool.adopt("cv_rad", rad)
        self.b_mat = pool.adopt("cv_mat", mats) if mats is not None else None
        adaptive = self.subdivisions == 0
        r_max = float(rad.max()) if n_pts else 0.0
        self.uses_disc = adaptive and fills_discs(r_max, self.rate8)
        self.use_normals = self.orientation == "normals"
        self.b_nrm = self.b_disc = None
        if self.use_normals or self.uses_disc:
            if len(self.curves) > 1:
                nrm = np.zeros((n_pts, 3), np.float32)
                for ci, c in enumerate(self.curves):
                    nrm[self.pt_base[ci]:self.pt_base[ci] + c.n_points] = c.frame_normals()
            else:
                nrm = self.curves[0].frame_normals()
            self.b_nrm = pool.adopt("cv_nrm", np.ascontiguousarray(nrm, np.float32))
            # the frame kernels read the table whenever they run (see curve_emit.cl)
            self.b_disc = pool.upload("cv_disc", disc_directions())

        # pieces: none longer than half a block (or than STEPS_MAX steps)
        ctx.timer.ev("curve_prepare", K("curve_prepare", "curve_split")(
            q, *_launch(S), _U32(S), self.b_cp, self.b_corg, self.b_seg, max_piece_length(g.V, ctx.sampling_rate),
            pool.get("cv_parts", 4 * S)))
        parts, _ = pool.download("cv_parts", np.uint32, S)
        _drop(pool, "cv_parts")
        self.split = bool(S and parts.max() > 1)
        self.b_nseg = self.b_npart = None
        if self.split:
            m = int(parts.sum(dtype=np.int64))
            _check(m < 2**32 - 1, "the curve spans split into %d nodes, over 2^32" % m)
            node_seg = np.repeat(np.arange(S, dtype=np.uint32), parts)
            first = np.repeat(np.cumsum(parts, dtype=np.int64) - parts, parts)
            node_part = (np.arange(m, dtype=np.int64) - first).astype(np.uint32) | (np.repeat(parts, parts) << np.uint32(16))
            del first
            self.b_nseg = pool.adopt("cv_nseg", node_seg)
            self.b_npart = pool.adopt("cv_npart", node_part)
        else:
            m = S
        self.m = m
        ctx.timer.ev("curve_prepare", K("curve_prepare", "curve_prepare")(
            q, *_launch(m), _U32(m), self.b_cp, self.b_corg, self.b_seg, self.b_nseg, self.b_npart, self.b_rad,
            self.rate8, _U32(self.subdivisions), _U32(DISC_MAX), pool.get("cv_pack", 4 * m)))
        pack, _ = pool.download("cv_pack", np.uint32, m)
        nd = pack >> np.uint32(16)
        n = (pack & np.uint32(0xFFFF)) * nd  # exact in uint32: both factors < 2^16
        if n.size and n.max() >= 2**31:
            i = int(np.argmax(n))
            span = int(node_seg[i]) if self.split else i
            raise ValueError("curve span %d needs %d samples; its radius is too wide for sampling_rate=%g "
                             "(lower sampling_rate or pass subdivisions)" % (span, int(n[i]), ctx.sampling_rate))
        self.node_n = n
        self.node_nd = nd.astype(np.uint16)
        # spans that draw no sample (zero length); a long span's pieces past its fixed samples are
        # skipped nodes, not skipped spans
        zero = np.flatnonzero(n == 0)
        if self.split and zero.size:
            segs, cnt = np.unique(node_seg[zero], return_counts=True)
            zero = segs[cnt == parts[segs]]
        # a shard counts only the spans it owns (a span meeting several shards' rows is in each)
        owned = [getattr(c, "owned", None) for c in self.curves]
        if zero.size and any(o is not None for o in owned):
            mask = np.concatenate([o if o is not None else np.ones(c.n_segments, bool)
                                   for o, c in zip(owned, self.curves)])
            zero = zero[mask[zero]]
        self.n_skipped = int(zero.size)
        return self.node_n

    def skipped(self, n):
        return self.n_skipped

    # ---- stage 1 ------------------------------------------------------------------------
    def _args(self, ctx):
        g = ctx.grid
        return (self.b_cp, self.b_corg, self.b_seg, self.b_nseg, self.b_npart, self.b_rad, ctx.pool.get("cv_pack", 4 * self.m),
                _U32(g.nb[0]), _U32(g.nb[1]), _U32(g.nb[2]), np.float32(_GROW))

    def block_count(self, ctx):
        m, pool = self.m, ctx.pool
        ctx.timer.ev("vertex_map", ctx.K("curve_prepare", "curve_block_count")(
            ctx.queue, *_launch(m), _U32(m), *self._args(ctx), pool.get("cv_blocks", 4 * m), pool.get("cv_single", 4 * m)))
        # the batch plan's bounds a node (plan_bounds), while the block counts come back
        g = ctx.grid
        ctx.timer.ev("vertex_map", ctx.K("curve_prepare", "curve_plan_bounds")(
            ctx.queue, *_launch(m), _U32(m), *self._args(ctx)[:7], np.float32(_GROW), np.float32(min(8, g.V)),
            _U32(_EMIT_CHUNK), _U32(_RUN_MIN),
            pool.get("cv_pb_vox", 4 * m), pool.get("cv_pb_bricks", 4 * m), pool.get("cv_pb_pay", 4 * m)))
        counts, _ = pool.download("cv_blocks", np.uint32, m)
        # the block of a node whose box meets just one: its samples need no hash lookup
        self.node_block, _ = pool.download("cv_single", np.uint32, m)
        self._bounds = tuple(pool.download(nm_, np.uint32, m)[0] for nm_ in ("cv_pb_vox", "cv_pb_bricks", "cv_pb_pay"))
        for nm_ in ("cv_blocks", "cv_single", "cv_pb_vox", "cv_pb_bricks", "cv_pb_pay"):
            _drop(pool, nm_)
        return counts

    def plan_bounds(self, grid):
        """Per node, for the batches' memory plan (uint32 each): the leaf voxels its samples
        can land in, the 8^3 bricks of those, and the moment records (payload slots: a
        mask and six sums each) it can make, from above (curve_prepare.cl
        ``curve_plan_bounds``: the cells its grown box or the neighbourhood of its tube
        meets, capped by its samples). Unlike a share a candidate, this holds at any rate
        (at rate 0.1 a fabric's voxels are 0.7x its samples)."""
        return self._bounds

    def block_write(self, ctx, offset_buf, pair_key_buf, pair_node_buf, offsets):
        m = self.m
        ctx.timer.ev("vertex_map", ctx.K("curve_prepare", "curve_block_write")(
            ctx.queue, *_launch(m), _U32(m), *self._args(ctx), offset_buf, pair_key_buf, _U32(self.base),
            pair_node_buf))

    # ---- stage 2c -------------------------------------------------------------------------
    #: payload slots a sample needs, before a batch has measured it (flat fabric at 32 x 64:
    #: one moment record a 10.6 samples); the batch plan bounds them from above
    #: (plan_bounds), and a batch that needs more than its guess is emitted again within that
    _PAYLOAD_GUESS = 1.0 / 8.0

    def emit(self, ctx, local_ids, cand_off, c):
        """Emit the batch's samples of nodes ``local_ids`` as records (curve_emit.cl).

        Records go to consecutive slots from ``cand_off[0]`` (at most one a sample: they fit
        the nodes' candidate range); the moment records' masks and sums go to payload slots
        after those of the kinds before it in ``pool "masks"`` / ``"moms"``. A batch whose
        payloads overflow the slots it was given is emitted again with room for all of them
        (the same records: the volume does not depend on the guess). Returns the slot range."""
        pool, g = ctx.pool, ctx.grid
        L = _EMIT_CHUNK
        nb = self.node_block[local_ids]
        single = nb != 0xFFFFFFFF
        frame = (self.node_nd[local_ids] > 1) | self.use_normals
        stem = "emit_curve%s" + ("_split" if self.split else "")
        plans = []
        for fr in (False, True):
            for one in (True, False):
                sel = (single == one) & (frame == fr)
                ids = local_ids[sel]
                if not len(ids):
                    continue
                kernel = (stem % ("_frame" if fr else "")) + ("" if one else "_multi")
                n = self.node_n[ids]
                lb = (np.searchsorted(c["keys"], nb[sel]) - c["r0"]).astype(np.uint32) if one else None
                if int(n.max()) <= L:  # one chunk a node (e.g. 60 subdivisions): no expansion
                    chunk_node, j0 = ids, np.zeros(len(ids), np.uint32)
                else:
                    nch = -(-n.astype(np.int64) // L)
                    j0 = ((np.arange(int(nch.sum()), dtype=np.int64) - np.repeat(np.cumsum(nch) - nch, nch)) * L).astype(np.uint32)
                    chunk_node = np.repeat(ids, nch)
                    lb = np.repeat(lb, nch) if one else None
                plans.append((kernel, chunk_node, j0, lb))
        n_s = int(self.node_n[local_ids].sum(dtype=np.int64))
        start = int(cand_off[0])
        base = int(c.get("mask_used", 0))  # payload slots the kinds before this one filled
        ratio = getattr(self, "_ratio", self._PAYLOAD_GUESS)
        need = base + max(1024, int(n_s * ratio * 1.25))
        if c.get("mask_room"):  # the slots the batch's memory plan gives the payloads (their bound: enough)
            need = min(need, max(int(c["mask_room"]), base + 1024))
        while True:
            cap = max(int(c["mask_cap"]), need)
            c["mask_cap"] = cap
            _upload_counters(pool, "cv_counters", start, base)
            rest = _place_args(c, g) + (
                    self.b_cp, self.b_corg, self.b_seg, self.b_nseg, self.b_npart, pool.get("cv_pack", 4 * self.m), self.b_rad,
                    self.b_nrm, self.b_disc, self.rate8_emit, _U32(self.subdivisions), np.int32(1 if self.use_normals else 0),
                    self.b_mat, c["skey"], c["aux"], c["orient"], c["mat"], c["mref"],
                    pool.get("masks", 64 * cap, keep=64 * base), pool.get("moms", 24 * cap), _U32(cap), pool.get("cv_counters", 4096),
                    c["brick_flag"])
            for kernel, chunk_node, j0, lb in plans:
                n_chunks = len(chunk_node)
                pool.upload("cv_chunk_node", chunk_node)
                pool.upload("cv_chunk_j0", j0)
                lb_buf = pool.upload("cv_chunk_lb", lb) if lb is not None else None  # the block's batch-local index
                ctx.timer.ev("emit", ctx.K("curve_emit", kernel)(
                    ctx.queue, *_launch(-(-n_chunks // ctx.curve_items)), _U32(n_chunks), pool.get("cv_chunk_node", 4 * n_chunks),
                    pool.get("cv_chunk_j0", 4 * n_chunks), lb_buf, *rest))
            _run_enqueued(c)
            cnt, _ = pool.download("cv_counters", np.uint32, 17)
            end, used = int(cnt[0]), int(cnt[16])
            if used <= cap:
                break
            need = used  # exact now: the same records, with room for their payloads
            ctx.payload_retries = getattr(ctx, "payload_retries", 0) + 1
        self._ratio = max(getattr(self, "_ratio", 0.0), (used - base) / max(1, n_s))
        c["mask_used"] = used
        ctx.masks = getattr(ctx, "masks", 0) + (used - base)
        return start, end


def _drop(pool, name):
    """Release a pool buffer the later stages no longer read (its bytes leave the scene's
    fixed share, so batches get them)."""
    pool.free(name)


NODE_KINDS[Curves] = CurveNodes
NODE_KINDS[SpanSet] = CurveNodes


# ---- sharded voxelization (scenes with more spans than one pass holds) -------------------

#: Most curve spans one pass of the pipeline holds: its host and device state grow by
#: ~100 bytes a span beside the batches, so more spans go in shards of block rows.
SHARD_SPANS = 1 << 24
#: Default batch memory of a sharded run on a CPU device (its buffers are host memory).
SHARD_CPU_BUDGET = 2 << 30
#: Shard voxels held in memory before the oldest shards' go to temporary files (read back,
#: memory-mapped, by the final merge): the finished shards of a scene whose volume nears the
#: host's memory then live in the page cache, which the running shard can reclaim.
SHARD_SPILL_BYTES = 1 << 30


class _Spill:
    """Shard runs (dicts of arrays), the oldest written to a temporary folder as ``.npy``
    files and memory-mapped back once those in memory exceed ``limit`` bytes."""

    def __init__(self, limit):
        self.limit, self.runs, self.dir, self.files = int(limit), [], None, 0

    def add(self, run):
        self.runs.append(run)
        held = [r for r in self.runs if not isinstance(r["lin"], np.memmap)]
        while held and sum(a.nbytes for r in held for a in r.values()) > self.limit:
            self._write(held.pop(0))

    def _write(self, run):
        import tempfile
        if self.dir is None:
            self.dir = tempfile.TemporaryDirectory(prefix="pyvox-shards-")
        for name in list(run):
            path = "%s/%d.npy" % (self.dir.name, self.files)
            self.files += 1
            np.save(path, np.ascontiguousarray(run[name]))
            run[name] = np.load(path, mmap_mode="r")

    @property
    def spilled_bytes(self):
        return int(sum(a.nbytes for r in self.runs for a in r.values() if isinstance(a, np.memmap)))

    def close(self):
        self.runs = []
        if self.dir is not None:
            self.dir.cleanup()
            self.dir = None


def _span_rows(c, idx, grid):
    """(4, S) int16 ``by0, by1, bz0, bz1``: the block rows each span's Bezier-control box,
    grown by its radius and one voxel, can meet, in float64 grid units (bindings/curves.c;
    the kernels' block test grows the float32 box by 1/8 voxel, so no block a span's
    samples reach is left out; blocks a side are at most 32768)."""
    from . import _ext
    out = np.empty((4, len(idx)), np.int16)
    _ext.curve_span_rows(np.ascontiguousarray(c.points, np.float32), np.ascontiguousarray(c.radius, np.float32),
                         np.ascontiguousarray(idx, np.int32),
                         np.ascontiguousarray(np.asarray(grid.origin, np.float64) - c.origin, np.float64),
                         float(grid.h), float(grid.V), np.ascontiguousarray(grid.nb, np.int64), out)
    return out


def _in_rows(rows, NBY, w0, w1):
    """(n,) int32 ascending: the spans (``rows`` from :func:`_span_rows`) that meet a block
    row ``w0 <= by + NBY*bz < w1`` (a span over three or more z rows of blocks counts its
    whole row interval, conservatively)."""
    from . import _ext
    off, spans = _ext.curve_shard_lists(rows, int(NBY), np.array([w0, w1], np.int64))
    return spans


def plan_row_shards(span_rows, n_rows, NBY, shard_spans):
    """Consecutive block-row ranges ``[(w0, w1), ...]`` covering ``0..n_rows``, each meeting
    at most ``shard_spans`` spans by the per-row counts (a row over it is a shard alone).

    Parameters
    ----------
    span_rows : list of (4, S) int16 from :func:`_span_rows`, one per curve set
    """
    from . import _ext
    per = np.zeros(n_rows, np.int64)
    for rows in span_rows:
        _ext.curve_row_counts(rows, int(NBY), per)
    shards, w0, acc = [], 0, 0
    for w in range(n_rows):
        if acc and acc + per[w] > shard_spans:
            shards.append((w0, w))
            w0, acc = w, 0
        acc += int(per[w])
    shards.append((w0, n_rows))
    return shards


def voxelize_shards(curves, resolution, voxels_per_block, sampling_rate, orientation, conservative, device,
                    memory_budget, progress, seed, subdivisions, shard_spans):
    """:func:`pyvox.voxelize` of curves in shards of block rows, each shard one pass of the
    pipeline over only the spans its rows meet (a :class:`SpanSet`). Same grid, same spans,
    same samples: the volume is bit-identical to one pass, in memory that grows with the
    largest shard, not with the scene (plus the curves and their span table); finished
    shards' voxels beyond :data:`SHARD_SPILL_BYTES` wait in temporary files."""
    import sys
    vx = sys.modules[__package__ + ".voxelize"]  # the module (pyvox.voxelize is the function)
    t_all = time.perf_counter()
    curves = [c for c in curves if c.n_segments > 0]
    _check(len(curves) > 0, "the curves have no spans to voxelize")
    vx._validate(resolution, voxels_per_block, sampling_rate, orientation, memory_budget, seed)
    vx._check_subdivisions(subdivisions)
    th = time.perf_counter()
    tables = [_span_table(c)[0] for c in curves]  # (S, 4) int32 each
    speed = np.zeros(1)  # the whole scene's span speed bound, for every shard (fixed weights)
    b = np.stack([_hull_bounds(c, (t, None), speed) for c, t in zip(curves, tables)])
    bb = np.stack([b[:, 0].min(0), b[:, 1].max(0)])
    _check(np.all(np.isfinite(bb)), "the scene bounds are not finite")
    grid = vx.Grid(bb, int(resolution), int(voxels_per_block))
    NBY, NBZ = int(grid.nb[1]), int(grid.nb[2])
    n_rows = NBY * NBZ
    rows = [_span_rows(c, t, grid) for c, t in zip(curves, tables)]
    # a span's curve from the curves' first spans (no (S,) table of curve ids kept)
    first_span = [np.concatenate([[0], np.cumsum(c.segment_counts)]) for c in curves]
    shards = plan_row_shards(rows, n_rows, NBY, int(shard_spans))
    # normals travel with a shard only where the kernels read them (normal orientation, or
    # curves wide enough to fill their disc): those of the whole curves (transport frames
    # depend on the whole curve); r_max is the largest radius as prepare() converts it
    # (both roundings are monotonic)
    r_max = max(float(np.float32(float(c.radius.max()) / grid.h)) for c in curves)
    need_nrm = orientation == "normals" or (subdivisions is None and fills_discs(r_max, _F32(8.0 * sampling_rate)))
    normals = [np.ascontiguousarray(c.frame_normals(), np.float32) for c in curves] if need_nrm else None
    mat_off = np.cumsum([0] + [_n_materials(c) for c in curves])
    if memory_budget is None:  # a CPU device's buffers share host memory with the scene and the shards' voxels
        import pyopencl as cl
        from . import cl as pcl
        dev = pcl.select_device(device)
        if dev.type & cl.device_type.CPU:
            memory_budget = min(vx.default_memory_budget(dev), SHARD_CPU_BUDGET)
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=len(shards), unit="shard", desc="voxelize", leave=False)
    from . import _ext
    starts = np.array([w for w, _ in shards] + [n_rows], np.int64)
    lists = [_ext.curve_shard_lists(rw, NBY, starts) for rw in rows]  # (offsets, spans) per curve set
    del rows
    plan_s = time.perf_counter() - th
    spill = _Spill(SHARD_SPILL_BYTES)
    try:
        return _run_shards(curves, shards, tables, lists, first_span, normals, need_nrm, mat_off, grid, spill, bar,
                           plan_s, t_all, resolution, voxels_per_block, sampling_rate, orientation, conservative,
                           device, memory_budget, seed, subdivisions, float(speed[0]))
    finally:
        spill.close()


def _join(parts, field):
    """One array of ``field`` from the parts of a shard (None stays None)."""
    if parts[0][field] is None:
        return None
    return np.concatenate([p[field] for p in parts]) if len(parts) > 1 else parts[0][field]


def _run_shards(curves, shards, tables, lists, first_span, normals, need_nrm, mat_off, grid, spill, bar, plan_s,
                t_all, resolution, voxels_per_block, sampling_rate, orientation, conservative, device, memory_budget,
                seed, subdivisions, speed_max):
    """The shard loop of :func:`voxelize_shards`: per shard its :class:`SpanSet` (points
    renumbered in C), one pass of the pipeline on its rows, its voxels to ``spill``; then
    the merge and the volume's stats (sums over the shards, peaks as maxima)."""
    import sys
    vx = sys.modules[__package__ + ".voxelize"]
    from . import _ext
    from .volume import SparseVolume, linear_index
    NBX, NBY = int(grid.nb[0]), int(grid.nb[1])
    # points go to a shard in whole chunks of CP_CHUNK, in their places (curve_subset_points with
    # chunk): its chunks are the scene's, so the kernels' origin cells and stored floats are too
    remaps = [np.full(-(-c.n_points // CP_CHUNK), -1, np.int32) for c in curves]
    seen = [np.zeros(c.n_segments, bool) for c in curves]  # spans an earlier shard holds (skip counts)
    metas, block_keys, shard_spans_used, subset_s = [], [], [], 0.0
    names = ("sggx", "coverage", "occupancy", "vox_samples", "lin", "vmat")  # coords: from lin
    for k, (w0, w1) in enumerate(shards):
        th = time.perf_counter()
        parts, base = [], 0
        for i, (c, idx, (off, lst)) in enumerate(zip(curves, tables, lists)):
            sel = lst[off[k]:off[k + 1]]
            if not len(sel):
                continue
            local = np.empty((len(sel), 4), np.int32)
            chunks = np.empty(min(len(remaps[i]), 4 * len(sel)), np.int32)
            n_c = _ext.curve_subset_points(idx, sel, remaps[i], local, chunks, CP_CHUNK)
            # the chunks' points; the rows past a Curves' last point repeat its last point, so
            # that the chunk's origin cell (the min over its points) is the one-pass one
            pid = np.minimum(chunks[:n_c, None] * CP_CHUNK + np.arange(CP_CHUNK, dtype=np.int32), c.n_points - 1).ravel()
            n_p = len(pid)
            if base:
                local += np.int32(base)
            cur = np.searchsorted(first_span[i], sel, side="right") - 1
            owned = ~seen[i][sel]
            seen[i][sel] = True
            parts.append({"points": c.points[pid], "radius": c.radius[pid], "start": base, "origin": c.origin,
                          "owned": owned,
                          "normals": normals[i][pid] if need_nrm else None, "index": local,
                          "span_material": (c.material_ids[cur] + np.uint32(mat_off[i])).astype(np.uint32)})
            base += n_p  # a multiple of CP_CHUNK: each part's chunks stay its own
            del local, pid
        subset_s += time.perf_counter() - th
        if not parts:
            if bar is not None:
                bar.update(1)
            continue
        spans = SpanSet(*(_join(parts, f) for f in ("points", "radius", "normals", "index", "span_material")),
                        int(mat_off[-1]), origin=parts[0]["origin"], parts=tuple((p["start"], p["origin"]) for p in parts),
                        speed_max=speed_max, owned=_join(parts, "owned"))  # the scene's divisor: the one pass's weights
        del parts
        shard_spans_used.append(spans.n_segments)
        v = vx._pipeline(spans, resolution, voxels_per_block, sampling_rate, orientation, conservative, device,
                         memory_budget, False, seed, None, plan_only=False, subdivisions=subdivisions, grid=grid,
                         block_rows=(w0, w1))
        del spans
        bm = v.block_mask.astype(np.int64)
        row = bm[:, 1] + NBY * bm[:, 2]
        block_keys.append(bm[(row >= w0) & (row < w1)])
        if len(v.coords):
            spill.add({"sggx": v.sggx, "coverage": v.coverage, "occupancy": v.occupancy,
                       "vox_samples": v.count, "vmat": v.material, "lin": linear_index(v.coords, grid.dims)})
        metas.append(v.stats)
        del v
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    th = time.perf_counter()
    empty = {"coords": np.zeros((0, 3), np.int32), "sggx": np.zeros((0, 6), np.float32),
             "coverage": np.zeros((0, 3), np.float32), "occupancy": np.zeros(0, np.float32),
             "vox_samples": np.zeros(0, np.uint32), "lin": np.zeros(0, np.int64), "vmat": np.zeros(0, np.uint32)}
    spilled = spill.spilled_bytes
    if len(spill.runs) == 1:  # a lone run is the volume: in memory, not a mapped file
        spill.runs = [{k: np.array(a) for k, a in spill.runs[0].items()}]
    vox = vx._merge_runs(spill.runs, names, empty, keep_lin=False, dims=grid.dims, consume=True)
    spill.runs = []
    merge_s = time.perf_counter() - th
    bmask = np.concatenate(block_keys).astype(np.int32) if block_keys else np.zeros((0, 3), np.int32)
    if len(bmask) > 1:  # key order (bx + NBX * row), as one pass lists them
        bmask = bmask[np.argsort(bmask[:, 0].astype(np.int64) + NBX * (bmask[:, 1] + NBY * bmask[:, 2].astype(np.int64)))]
    first = metas[0] if metas else {}
    dev_s, host_s = {}, {"shard_plan": plan_s, "shard_subsets": subset_s, "shard_merge": merge_s}
    for st in metas:
        for k, x in st["device_seconds"].items():
            dev_s[k] = dev_s.get(k, 0.0) + x
        for k, x in st["host_seconds"].items():
            host_s[k] = host_s.get(k, 0.0) + x
    tot = lambda key: int(sum(st.get(key, 0) for st in metas))
    vol = SparseVolume.trusted(vox["coords"], vox["sggx"], vox["coverage"], vox["vox_samples"], vox["occupancy"],
                               vox["vmat"], voxel_size=grid.h, origin=grid.origin, dims=grid.dims,
                               orientation=first.get("orientation_by_kind", {}).get(CurveNodes.name, "tangents")
                               if first else "tangents", voxels_per_block=grid.V, block_mask=bmask)
    wall = time.perf_counter() - t_all
    busy = float(sum(x for x in dev_s.values() if x == x))
    n_in = int(sum(c.n_segments for c in curves))
    vol.stats = {
        "seconds": wall, "device_busy_fraction": busy / wall if wall > 0 else 0.0,
        "device_seconds": dev_s, "host_seconds": host_s,
        "samples": int(vox["vox_samples"].sum(dtype=np.int64)), "records": tot("records"),
        "mask_overflow": tot("mask_overflow"), "payload_retries": tot("payload_retries"), "masks": tot("masks"),
        "candidates": tot("candidates"), "block_range": [0, len(bmask)], "voxels": int(len(vox["coords"])),
        "nodes": {CurveNodes.name: {"input": n_in, "after_split": int(sum(st["nodes"][CurveNodes.name]["after_split"]
                                                                          for st in metas))}},
        "triangles": 0, "triangles_after_split": 0, "skipped_degenerate": tot("skipped_degenerate"),
        "skipped_by_kind": {CurveNodes.name: tot("skipped_degenerate")},
        "conservative_added": tot("conservative_added"), "blocks": len(bmask), "batches": tot("batches"),
        "shards": len(metas), "shard_spans": shard_spans_used, "shard_spilled_bytes": spilled,
        "peak_device_bytes": int(max((st["peak_device_bytes"] for st in metas), default=0)),
        "memory_budget": int(first.get("memory_budget", 0)), "passes": list(first.get("passes", [])) + ["shards"],
        "orientation_by_kind": dict(first.get("orientation_by_kind", {})), "device": first.get("device", ""),
        "curve_weight_divisor": float(first.get("curve_weight_divisor", 1.0)),
    }
    return vol
