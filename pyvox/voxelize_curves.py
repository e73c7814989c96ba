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

import numpy as np

from .curves import Curves, _segment_table
from .voxelize import _EMIT_CHUNK, _GROW, _U32, NODE_KINDS, NodeKind, _check, _launch, _place_args, _upload_counters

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


def _hull_bounds(c, table=None):
    """(2, 3) float64 box of every span's Bezier controls grown by its radius (float32, in
    C), padded by a few float32 ulps of the scene so rounding cannot put a sample outside
    it. ``table``: the span table (:func:`pyvox.curves._segment_table`), built if None."""
    from . import _ext
    idx, _ = table if table is not None else _segment_table(c.counts, c.offsets, c.closed, c.ends)
    lo, hi = np.full(3, np.inf, np.float32), np.full(3, -np.inf, np.float32)
    # b1 = p1 + (p2 - p0) / 6, b2 = p2 - (p3 - p1) / 6 in float32 (bindings/curves.c; the
    # numpy form is in tests/test05_curves_records.py)
    _ext.curve_bounds(np.ascontiguousarray(c.points, np.float32), np.ascontiguousarray(c.radius, np.float32),
                      np.ascontiguousarray(idx, np.int32), lo, hi)
    lo, hi = lo.astype(np.float64), hi.astype(np.float64)
    pad = 4 * np.finfo(np.float32).eps * max(float(np.abs(np.concatenate([lo, hi])).max()), 1e-30)
    return np.stack([lo - pad, hi + pad])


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

    def __init__(self, curves, orientation):
        self.curves = [c for c in curves if c.n_segments > 0]
        _check(len(self.curves) > 0, "the curves have no spans to voxelize")
        self.orientation = "tangents" if orientation == "auto" else orientation
        self.mat_counts = [int(c.material_ids.max()) + 1 for c in self.curves]
        self.n_materials = int(sum(self.mat_counts))
        self.n_input = int(sum(c.n_segments for c in self.curves))
        self.uses_disc = False
        self.split = False

    def bbox(self):
        # the span tables, kept for prepare() (which drops them): built once a voxelization
        self._tables = [_segment_table(c.counts, c.offsets, c.closed, c.ends) for c in self.curves]
        b = np.stack([_hull_bounds(c, t) for c, t in zip(self.curves, self._tables)])
        return np.stack([b[:, 0].min(0), b[:, 1].max(0)])

    def passes(self):
        return ["curves"]

    # ---- stage 2a/b -------------------------------------------------------------------
    def prepare(self, ctx):
        g, pool, K, q = ctx.grid, ctx.pool, ctx.K, ctx.queue
        subdiv = getattr(ctx, "subdivisions", None)
        self.subdivisions = 0 if subdiv is None else int(subdiv)
        self.rate8 = _F32(8.0 * ctx.sampling_rate)
        n_pts = sum(c.n_points for c in self.curves)
        S = self.n_input
        _check(n_pts < 2**32 - 1 and S < 2**32 - 1, "too many curve points (%d) or spans (%d)" % (n_pts, S))
        cp = np.empty((n_pts, 3), np.float32)
        rad = np.empty(n_pts, np.float32)
        seg = np.empty((S, 4), np.uint32)
        mats = np.empty(S, np.uint32) if ctx.n_materials > 1 else None
        po = so = 0
        mb = self.mat_base
        for c, nm in zip(self.curves, self.mat_counts):
            cp[po:po + c.n_points] = to_grid32(c.points, g.origin, g.h)
            rad[po:po + c.n_points] = (c.radius.astype(np.float64) / g.h).astype(np.float32)
            tables = getattr(self, "_tables", None)
            idx, cur = tables.pop(0) if tables else _segment_table(c.counts, c.offsets, c.closed, c.ends)
            seg[so:so + len(idx)] = idx.astype(np.uint32) + np.uint32(po)
            if mats is not None:
                mats[so:so + len(idx)] = c.material_ids[cur] + np.uint32(mb)
            del idx, cur
            po += c.n_points
            so += c.n_segments
            mb += nm
        self.b_cp = pool.upload("cv_cp", cp)
        self.b_seg = pool.upload("cv_seg", seg)
        self.b_rad = pool.upload("cv_rad", rad)
        self.b_mat = pool.upload("cv_mat", mats) if mats is not None else None
        adaptive = self.subdivisions == 0
        r_max = float(rad.max()) if n_pts else 0.0
        self.uses_disc = adaptive and math.pi * r_max * r_max * float(self.rate8) ** 2 > 1.0
        self.use_normals = self.orientation == "normals"
        self.b_nrm = self.b_disc = None
        if self.use_normals or self.uses_disc:
            nrm = np.concatenate([c.frame_normals() for c in self.curves]) if len(self.curves) > 1 \
                else self.curves[0].frame_normals()
            self.b_nrm = pool.upload("cv_nrm", np.ascontiguousarray(nrm, np.float32))
            # the frame kernels read the table whenever they run (see curve_emit.cl)
            self.b_disc = pool.upload("cv_disc", disc_directions())

        # pieces: none longer than half a block (or than STEPS_MAX steps)
        ctx.timer.ev("curve_prepare", K("curve_prepare", "curve_split")(
            q, *_launch(S), _U32(S), self.b_cp, self.b_seg, max_piece_length(g.V, ctx.sampling_rate),
            _U32(self.subdivisions), pool.get("cv_parts", 4 * S)))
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
            self.b_nseg = pool.upload("cv_nseg", node_seg)
            self.b_npart = pool.upload("cv_npart", node_part)
        else:
            m = S
        self.m = m
        ctx.timer.ev("curve_prepare", K("curve_prepare", "curve_prepare")(
            q, *_launch(m), _U32(m), self.b_cp, self.b_seg, self.b_nseg, self.b_npart, self.b_rad,
            self.rate8, _U32(self.subdivisions), _U32(DISC_MAX), pool.get("cv_pack", 4 * m)))
        pack, _ = pool.download("cv_pack", np.uint32, m)
        n = (pack & np.uint32(0xFFFF)).astype(np.int64) * (pack >> np.uint32(16)).astype(np.int64)
        if n.size and n.max() >= 2**31:
            i = int(np.argmax(n))
            span = int(node_seg[i]) if self.split else i
            raise ValueError("curve span %d needs %d samples; its radius is too wide for sampling_rate=%g "
                             "(lower sampling_rate or pass subdivisions)" % (span, int(n[i]), ctx.sampling_rate))
        self.node_n = n.astype(np.uint32)
        self.node_nd = (pack >> np.uint32(16)).astype(np.uint16)
        return self.node_n

    # ---- stage 1 ------------------------------------------------------------------------
    def _args(self, ctx):
        g = ctx.grid
        return (self.b_cp, self.b_seg, self.b_nseg, self.b_npart, self.b_rad, ctx.pool.get("cv_pack", 4 * self.m),
                _U32(g.nb[0]), _U32(g.nb[1]), _U32(g.nb[2]), np.float32(_GROW))

    def block_count(self, ctx):
        m, pool = self.m, ctx.pool
        ctx.timer.ev("vertex_map", ctx.K("curve_prepare", "curve_block_count")(
            ctx.queue, *_launch(m), _U32(m), *self._args(ctx), pool.get("cv_blocks", 4 * m)))
        counts, _ = pool.download("cv_blocks", np.uint32, m)
        _drop(pool, "cv_blocks")
        self.counts = counts
        return counts

    def block_write(self, ctx, offset_buf, pair_key_buf, pair_node_buf, offsets):
        m = self.m
        ctx.timer.ev("vertex_map", ctx.K("curve_prepare", "curve_block_write")(
            ctx.queue, *_launch(m), _U32(m), *self._args(ctx), offset_buf, pair_key_buf, _U32(self.base),
            pair_node_buf))
        # the block of a node whose box meets just one: its samples need no hash lookup
        one = self.counts == 1
        nb = np.full(m, 0xFFFFFFFF, np.uint32)
        if one.any():
            import pyopencl as cl
            end = int(offsets[-1] + self.counts[-1])
            pk = np.empty(end, np.uint32)
            cl.enqueue_copy(ctx.queue, pk, pair_key_buf)
            nb[one] = pk[offsets[one]]
            del pk
        self.node_block = nb
        self.counts = None

    # ---- stage 2c -------------------------------------------------------------------------
    #: device bytes a sample adds beyond its candidate slot (batch planning): moment records
    #: of ~1/8 the samples (88 bytes: mask and sums; flat fabric at 32 x 64: one a 10.6
    #: samples) and the sorted records (12 bytes each)
    bytes_per_sample = 16
    #: payload slots a sample needs, before a batch has measured it (a moment record has >= 3 samples)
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
        while True:
            cap = max(int(c["mask_cap"]), need)
            c["mask_cap"] = cap
            _upload_counters(pool, "cv_counters", start, base)
            rest = _place_args(c, g) + (
                    self.b_cp, self.b_seg, self.b_nseg, self.b_npart, pool.get("cv_pack", 4 * self.m), self.b_rad,
                    self.b_nrm, self.b_disc, self.rate8, _U32(self.subdivisions), np.int32(1 if self.use_normals else 0),
                    self.b_mat, c["skey"], c["aux"], c["orient"], c["mat"], c["mref"],
                    pool.get("masks", 64 * cap, keep=64 * base), pool.get("moms", 24 * cap), _U32(cap), pool.get("cv_counters", 4096),
                    c["brick_flag"])
            for kernel, chunk_node, j0, lb in plans:
                n_chunks = len(chunk_node)
                pool.upload("cv_chunk_node", chunk_node)
                pool.upload("cv_chunk_j0", j0)
                lb_buf = pool.upload("cv_chunk_lb", lb) if lb is not None else None  # the block's batch-local index
                ctx.timer.ev("emit", ctx.K("curve_emit", kernel)(
                    ctx.queue, *_launch(n_chunks), _U32(n_chunks), pool.get("cv_chunk_node", 4 * n_chunks),
                    pool.get("cv_chunk_j0", 4 * n_chunks), lb_buf, *rest))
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
    buf = pool._bufs.pop(name, None)
    if buf is not None:
        pool.current -= buf.size
        buf.release()


NODE_KINDS[Curves] = CurveNodes
