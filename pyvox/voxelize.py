"""Host orchestration of the voxelization pipeline (DESIGN §3; paper §3).

Stages, each an OpenCL file: ``tri_prepare`` (sample counts, orientation), ``vertex_map``
(blocks each node touches, the valid-block hash set, per-block node lists), ``emit``
(samples), ``gather`` (counting sort by leaf voxel, segments), ``fit`` (SGGX per voxel),
``coverage`` (L3 occupancy, per-axis coverage). Batches of blocks are sized to the memory
budget; output never depends on the batching.
"""
import functools
import math
import threading
import time

import numpy as np

from . import cl as pcl
from .clmem import BufferPool
from .constants import HOST_THREADS
from .curves import Curves
from .mesh import Mesh
from .volume import SparseVolume, linear_index

_U32 = np.uint32
#: Device bytes per candidate sample: key, aux, orientation, mask slot (+ material); a
#: kind adds its share of sorted records and L3 masks (NodeKind.bytes_per_sample).
_BYTES_PER_CANDIDATE = 16
#: Grow of the block test (voxels): absorbs float32 rounding of sample positions.
_GROW = 0.125
#: Samples per curve emission work-group (one chunk of one node).
_EMIT_CHUNK = 64
#: Samples per triangle emission chunk (consecutive samples of the batch's triangles, merged
#: into records by the chunk's work-item or group): None picks 512 on CPU devices (fewer
#: records than 256 with the 32-entry merge cache: bunny 512 wall -9%, potted plant 256 -7%,
#: helmet 512 -5%, interleaved A/B) and 256 elsewhere (the GPU layout's work-group size);
#: the volume is the same bits whatever the chunk.
TRI_CHUNK = None
#: Candidates per gather work-item (histogram_span, scatter_span).
_GATHER_SPAN = 64


#: Work-group size of the 1-D kernels (global sizes are padded to a multiple; every kernel
#: checks its bound). None lets the driver choose.
_LOCAL = 64


def _launch(n):
    n = max(int(n), 1)
    if _LOCAL is None:
        return (n,), None
    return (-(-n // _LOCAL) * _LOCAL,), (_LOCAL,)


def _upload_counters(pool, name, start, mask_base, list_start=0):
    """An emitter's atomic counters, their own 4 KiB (their lines shared with nothing):
    [0] the next record slot, [16] the next mask slot, [32] the next orientation-list slot."""
    ctr = np.zeros(1024, np.uint32)
    ctr[0], ctr[16], ctr[32] = start, mask_base, list_start
    pool.upload(name, ctr)


def _run_enqueued(c):
    """An emitter's kernels are in the queue: run the batch's ``c["enqueued"]`` hook (once),
    which puts the previous batch's permutation behind them before the emitter waits."""
    hook = c.get("enqueued")
    if hook is not None:
        hook()


def _place_args(c, g):
    """The emit kernels' leading arguments (pv_place_sample's): batch ranks, hash set, block
    grid and origins, grid size."""
    return (_U32(c["r0"]), _U32(c["r1"]), c["table"], c["slot_rank"], _U32(c["cap_mask"]),
            _U32(c["NBX"]), _U32(c["NBY"]), c["block_org"], np.int32(g.dims[0]), np.int32(g.dims[1]), np.int32(g.dims[2]))


def _check(cond, msg):
    if not cond:
        raise ValueError(msg)


def _validate(resolution, voxels_per_block, sampling_rate, orientation, memory_budget, seed=0):
    _check(isinstance(resolution, (int, np.integer)) and not isinstance(resolution, bool),
           "resolution must be an integer, got %r" % (resolution,))
    _check(1 <= int(resolution) <= 65536, "resolution must lie in 1..65536, got %d" % resolution)
    _check(isinstance(voxels_per_block, (int, np.integer)) and 2 <= voxels_per_block <= 256
           and (voxels_per_block & (voxels_per_block - 1)) == 0,
           "voxels_per_block must be a power of two in 2..256, got %r" % (voxels_per_block,))
    _check(isinstance(sampling_rate, (int, float, np.integer, np.floating)) and not isinstance(sampling_rate, bool),
           "sampling_rate must be a number, got %r" % (sampling_rate,))
    _check(np.isfinite(sampling_rate) and 0 < sampling_rate <= 64,
           "sampling_rate must lie in (0, 64], got %r" % (sampling_rate,))
    _check(orientation in ("auto", "normals", "tangents"),
           "orientation must be 'auto', 'normals' or 'tangents', got %r" % (orientation,))
    if memory_budget is not None:
        _check(isinstance(memory_budget, (int, float, np.integer, np.floating)) and not isinstance(memory_budget, bool)
               and math.isfinite(memory_budget) and memory_budget >= 1 << 20,
               "memory_budget must be a finite number of bytes, at least 1 MiB, got %r" % (memory_budget,))
    _check(isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) and 0 <= int(seed) < 2**32,
           "seed must be an integer in 0 .. 2^32 - 1, got %r" % (seed,))


class Grid:
    """The sparse grid of a scene: origin, leaf voxel size, dims, blocks.

    ``resolution`` leaf voxels along the longest axis of the bounding box; the other axes
    get only the voxels (and blocks) they need.
    """

    def __init__(self, bbox, resolution, voxels_per_block):
        lo, hi = np.asarray(bbox[0], np.float64), np.asarray(bbox[1], np.float64)
        with np.errstate(over="ignore"):
            ext = hi - lo
        _check(np.all(np.isfinite(ext)), "the scene's extent %s overflows float64 (bounds %s .. %s)"
               % (ext.tolist(), lo.tolist(), hi.tolist()))
        longest = float(ext.max())
        if not longest > 0:  # a point-like scene: one voxel around it
            longest = max(1e-6, 1e-6 * float(np.abs(lo).max()))
        self.h = longest / resolution
        self.origin = lo
        self.dims = np.minimum(np.maximum(np.ceil(ext / self.h - 1e-9).astype(np.int64), 1), resolution)
        self.dims[int(np.argmax(ext))] = resolution
        self.V = int(voxels_per_block)
        self.log2V = int(round(math.log2(self.V)))
        self.nb = (self.dims + self.V - 1) // self.V
        _check(int(np.prod(self.nb)) < 2**32 - 1,
               "the grid has %d blocks, over the 2^32 block keys; use a larger voxels_per_block"
               % int(np.prod(self.nb)))

    def to_grid(self, p):
        """(p - origin) / h in float64 (a new array; in place on the difference)."""
        g = np.subtract(np.asarray(p, np.float64), self.origin)
        g /= self.h
        return g


def _scale_frames(f, scale):
    """glTF ``normalTexture.scale`` on (m, 9) frames T, B, N in place: the map's x and y times
    s before the normalization, i.e. d = s a T + s b B + c N. |s| <= 1 scales T and B; a larger
    one divides N by s instead (the same line, so the same axial lobe, where s T in float32
    would overflow the squared length past |s| ~ 1e19), s clipped to 1e6 (1e-6 rad)."""
    small = np.abs(scale) <= 1.0
    f[small, :6] *= scale[small, None]
    big = ~small
    f[big, 6:9] /= np.clip(scale[big], -1e6, 1e6)[:, None]


# Texture coordinates past this magnitude are moved by whole repeats, face by face, before
# the float32 upload: the kernels' wrap (pv_fracf, pv_frac8) converts to int, valid below
# 2^31, and a float32 u past 2^10 resolves less than 1/8192 of a repeat.
_UV_WRAP_FROM = 1024.0
_UV_SPAN_MAX = 2.0 ** 20


def _wrap_face_uvs(fuv, mesh_index=0):
    """A mapped mesh's corner texture coordinates, ``(n_faces, 3, 2)`` float64, with each face
    whose coordinates exceed ``_UV_WRAP_FROM`` in magnitude moved by a whole number of
    repeats (the floor of its corners' least u and least v): the map repeats with period 1,
    so its texels are the same, and every other face keeps its bits. A face whose
    coordinates span more than ``_UV_SPAN_MAX`` repeats is refused (float32 cannot place a
    sample on its map)."""
    far = np.abs(fuv).max(axis=(1, 2)) > _UV_WRAP_FROM
    if not far.any():
        return fuv
    fuv = np.array(fuv)
    lo = np.floor(fuv[far].min(axis=1))
    fuv[far] -= lo[:, None, :]
    span = fuv[far].max(axis=(1, 2))
    if (span > _UV_SPAN_MAX).any():
        k = int(np.argmax(span > _UV_SPAN_MAX))
        raise ValueError("mesh %d face %d: its texture coordinates span %.3g map repeats (at most %d): "
                         "the map cannot be sampled across it"
                         % (mesh_index, np.flatnonzero(far)[k], span[k], _UV_SPAN_MAX))
    return fuv


def _mapped_faces(mesh, map_attr, mesh_index=0):
    """A mapped mesh's per-face map data, computed once a mesh (``Mesh.derived``): its frames
    ``(m, 9)`` float64 (``face_frames`` with glTF's normal scale applied, zero on faces no map
    covers, which emit.cl reads as "the face's own orientation") and its corner texture
    coordinates ``(m, 3, 2)`` float64 (:func:`_wrap_face_uvs`; the potted plant: 12 ms a call)."""
    def make():
        f = np.array(mesh.face_frames())  # the mesh's is read-only
        if map_attr == "normal_map" and mesh.normal_scale is not None:
            _scale_frames(f, mesh.normal_scale)
        f[mesh.face_map() < 0] = 0.0
        return f, np.array(_wrap_face_uvs(mesh.uvs[mesh.faces], mesh_index))
    return mesh.derived(("voxelize.mapped_faces", map_attr), make)


def _mapped_faces32(mesh, map_attr):
    """:func:`_mapped_faces` as the kernels read it: (m, 6) float32 texture coordinates and
    (m, 9) float32 frames, once a mesh."""
    def make():
        f, uv = _mapped_faces(mesh, map_attr)
        return uv.astype(np.float32).reshape(-1, 6), f.astype(np.float32)
    return mesh.derived(("voxelize.mapped_faces32", map_attr), make)


def _pack_triangles(tri):
    """The kernels' triangles (``clkernels/include/pv/tri.h``): ``(m, 12)`` float32, each
    triangle's corners ``tri (m, 3, 3)`` float64 grid coordinates taken from its origin
    cell ``floor(C)`` (C the third corner), then the cell's int32 bits. Small numbers in
    float32 wherever the triangle lies (absolute float32 coordinates resolved 1/256 voxel
    at 65536), and a triangle moved by whole voxels gives the same floats. In C
    (``_ext.pack_triangles``; the potted plant's 153,761 triangles: 13 ms in numpy), the
    same bits as :func:`_pack_triangles_np`."""
    tri = np.ascontiguousarray(tri, np.float64)
    if tri.ndim == 3 and tri.shape[1:] == (3, 3):
        from . import _ext
        out = np.empty((len(tri), 12), np.float32)
        _ext.pack_triangles(tri, out)
        return out
    return _pack_triangles_np(tri)


def _pack_triangles_np(tri):
    """:func:`_pack_triangles` in numpy."""
    tri = np.asarray(tri, np.float64)
    org = np.floor(tri[:, 2])
    out = np.empty((len(tri), 4, 3), np.float32)
    np.subtract(tri, org[:, None, :], out=out[:, :3], casting="unsafe")  # in float64, then rounded
    out[:, 3].view(np.int32)[:] = org
    return out.reshape(-1, 12)


def _mesh_to_grid(grid, mesh):
    """(m, 3, 3) float64: mesh's corners in grid coordinates, ``grid.to_grid`` of its vertices
    taken by its faces (``_ext.mesh_to_grid``: the same bits in one pass)."""
    from . import _ext
    out = np.empty((mesh.n_faces, 3, 3))
    _ext.mesh_to_grid(np.ascontiguousarray(mesh.vertices, np.float64), np.ascontiguousarray(mesh.faces, np.int64),
                      np.ascontiguousarray(grid.origin, np.float64), float(grid.h), out)
    return out


def _cat(arrays):
    """np.concatenate, without the copy of a single array (one mesh: the potted plant's 11 MB
    of triangles, 1.7-7 ms a copy in isolation; no gain the VM's noise lets a whole call show)."""
    return arrays[0] if len(arrays) == 1 else np.concatenate(arrays)


def _subdivide(tri, extra, max_edge, edges=None):
    """Split triangles whose longest edge exceeds ``max_edge`` (grid units) 4-way at edge
    midpoints until none does; ``extra`` arrays (m, 3, k) of per-corner data are split
    alike, and (m, k) per-face arrays are inherited. Keeps every (triangle, block) pair
    small, so a pair never draws many samples it then discards. Returns the triangles, each
    one's parent, the split ``extra`` and each triangle's longest edge (float64). ``edges``:
    the input's longest edges where the caller has them (:func:`_longest_edges`)."""
    per_corner = {k: v for k, v in extra.items() if v is not None and v.ndim == 3}
    per_face = {k: v for k, v in extra.items() if v is not None and v.ndim != 3}
    parent = np.arange(len(tri))
    done_tri, done_parent, done_edge, done_corner = [], [], [], {k: [] for k in per_corner}
    e = _longest_edges(tri) if edges is None else edges
    if not (e > max_edge).any():  # nothing to split (most scenes): the arrays as they are
        return tri, parent, dict(extra), e
    while len(tri):
        e = _longest_edges(tri) if e is None else e
        big = e > max_edge
        keep = ~big  # np.compress: 2x faster than a boolean index over (m, 3, 3)
        done_tri.append(np.compress(keep, tri, axis=0)); done_parent.append(parent[keep]); done_edge.append(e[keep])
        for k in per_corner:
            done_corner[k].append(np.compress(keep, per_corner[k], axis=0))
        if not big.any():
            break
        tri, parent = _split4(tri[big]), np.repeat(parent[big], 4)
        per_corner = {k: _split4(v[big]) for k, v in per_corner.items()}
        e = None
    tri = np.concatenate(done_tri)
    parent = np.concatenate(done_parent)
    out = {k: np.concatenate(v) for k, v in done_corner.items()}
    out.update({k: v[parent] for k, v in per_face.items()})
    out.update({k: None for k, v in extra.items() if v is None})
    return tri, parent, out, np.concatenate(done_edge)


#: device bytes a triangle piece takes at the least: its packed corners (48), samples, weight,
#: orientation, rotation and quantized weight (24) and its block count (4), as fandisk's pieces
#: hold at 4096-16384 (76.0 bytes each, measured); no pair is counted, since a piece that
#: draws no sample (a zero-area sliver) has none (fandisk's have 1.68 pairs each)
_PIECE_BYTES_LEAST = 76


def _split_pieces(e, max_edge):
    """The triangles :func:`_subdivide` makes at ``max_edge`` of triangles whose longest edges
    are ``e``, counted before it runs (float): each split halves a triangle's every edge, so
    one of longest edge e > max_edge becomes 4^ceil(log2(e / max_edge)) pieces (the floor of
    the rounding's slack: never more than _subdivide makes)."""
    big = e > max_edge
    if not big.any():
        return float(len(e))
    lv = np.ceil(np.log2(e[big] / max_edge) - 1e-9)
    return float((~big).sum()) + float(np.power(4.0, np.maximum(lv, 1.0)).sum())


def _longest_edges(tri):
    """(m,) longest edge of (m, 3, 3) float64 triangles: np.linalg.norm's sum of squares
    (x, then y, then z) and square root, in C (``_ext.longest_edges``, 10x faster) or a
    coordinate column at a time in numpy (6x faster than norm over the rows: the reductions
    run over strided rows of three); the same bits."""
    if tri.dtype == np.float64 and tri.flags.c_contiguous and tri.ndim == 3:
        from . import _ext
        e = np.empty(len(tri))
        _ext.longest_edges(tri, e)
        return e
    return _longest_edges_np(tri)


def _plan_cells_np(tri, n, sizes):
    """(len(sizes), m) uint32: MeshNodes.plan_bounds's cell bounds of (m, 3, 3) triangles
    with ``n`` samples each, at each cube size, each capped by the one before (and by n)."""
    n = np.asarray(n).astype(np.float64)
    e = [tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 1], tri[:, 0] - tri[:, 2]]
    l1 = sum(np.abs(x).sum(axis=1) for x in e)
    a1 = np.abs(np.cross(e[0], -e[2])).sum(axis=1)
    out, prev = [], n
    for size in sizes:
        sd = 2.0 + 2.0 * _GROW / size
        prev = np.minimum(np.ceil(sd ** 3 + 0.5 * sd * sd * l1 / size + 0.5 * sd * a1 / (size * size)), prev)
        out.append(np.minimum(prev, 2**32 - 1).astype(np.uint32))
    return np.stack(out)


def _longest_edges_np(tri):
    e = None
    for a, b in ((1, 0), (2, 1), (0, 2)):
        d = [tri[:, a, k] - tri[:, b, k] for k in range(3)]
        n = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        e = n if e is None else np.maximum(e, n)
    return e


def _split4(t):
    a, b, c = t[:, 0], t[:, 1], t[:, 2]
    ab, bc, ca = 0.5 * (a + b), 0.5 * (b + c), 0.5 * (c + a)
    out = np.empty((len(t), 4, 3, t.shape[2]), t.dtype)  # children (a ab ca) (ab b bc) (ca bc c) (ab bc ca)
    for i, corners in enumerate(((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))):
        for j, x in enumerate(corners):
            out[:, i, j] = x
    return out.reshape(-1, 3, t.shape[2])


class _Timer:
    """Per-stage device time from profiling events, host time from perf_counter."""

    def __init__(self):
        self.events = {}
        self.host = {}

    def ev(self, stage, event):
        if event is not None:
            self.events.setdefault(stage, []).append(event)
        return event

    def add_host(self, stage, seconds):
        self.host[stage] = self.host.get(stage, 0.0) + seconds

    def device_seconds(self):
        out = {}
        for stage, evs in self.events.items():
            total = 0.0
            for e in evs:
                try:
                    total += (e.profile.end - e.profile.start) * 1e-9
                except Exception:  # profiling unavailable on this queue
                    total = float("nan")
                    break
            out[stage] = total
        return out


class Ctx:
    """What a node kind needs from the pipeline: the queue, kernels, buffers, timer, grid.

    ``K(program, kernel)`` returns a kernel built with the scene's options; ``pool`` is the
    :class:`~pyvox.clmem.BufferPool` (named device buffers, peak accounting); ``density``
    is ``(8 * sampling_rate) ** 2`` samples per voxel^2 (spacing one L3 cell / rate);
    ``subdivisions`` is the fixed sample count per curve span, or None (adaptive)."""

    def __init__(self, queue, K, pool, timer, grid, sampling_rate, seed, n_materials, subdivisions=None):
        self.queue, self.K, self.pool, self.timer, self.grid = queue, K, pool, timer, grid
        self.sampling_rate = float(sampling_rate)
        self.density = float((8.0 * sampling_rate) ** 2)
        self.seed = int(seed)
        self.n_materials = int(n_materials)
        self.subdivisions = subdivisions


class NodeKind:
    """One kind of primitive in the pipeline (DESIGN §3): triangles, curve spans, ...

    A kind owns its nodes and the three kind-specific stages; everything after emission
    (valid-block hash set, node lists, batching, gather, fit, coverage) is shared.
    Node ids are global: kind ``k``'s node ``i`` is ``base + i``.

    Subclasses set ``name``, ``orientation``, ``n_materials`` and implement:

    - ``bbox()`` -> (2, 3) float64 world-space bounds (radius included);
    - ``options()`` -> list of build options the kind needs (e.g. ``-DPV_NORMAL_MAP``);
    - ``passes()`` -> list of pass names it runs (for ``stats["passes"]``);
    - ``prepare(ctx)`` -> (m,) uint32 samples per node (0: skipped), after converting to
      grid space (``ctx.grid.to_grid``) and uploading its data;
    - ``block_count(ctx)`` -> (m,) uint32 blocks each node touches (0 for skipped nodes),
      using the grown-box test with ``_GROW``;
    - ``block_write(ctx, offset_buf, pair_key_buf, pair_node_buf, offsets)``: write each
      node's (block key, ``base + i``) pairs from ``offset[i]`` (device buffers; ``offsets``
      is the same (m,) int64 on the host);
    - ``emit(ctx, local_ids, cand_off, common)``: enqueue emission of the samples of nodes
      ``local_ids`` ((k,) uint32, ascending), node ``local_ids[i]``'s candidates starting at
      ``cand_off[i]`` (uint32, absolute in the batch's candidate arrays). ``common`` holds
      the shared arguments (see :func:`voxelize`): ``r0, r1, table, slot_rank, cap_mask,
      keys`` (host, sorted valid block keys; rank = index), ``NBX, NBY, block_org, DX, DY, DZ, skey, aux, orient, mat, mref,
      mask_cap, brick_flag``. It writes records (pv/grid.h): by default one a candidate, with
      key ``lb * V^3 + lv`` or PV_INVALID (not this batch's block), aux = L3 index | weight
      << 16, octahedral orientation, global material (when ``n_materials > 1``), setting its
      brick flag; it returns None then. A kind that merges samples (clkernels/emit.cl,
      curve_emit.cl) returns the slot range ``(start, end)`` it wrote, within its
      candidates, and keeps the masks of multi-sample records in ``pool "masks"`` (and a
      curve's moment sums in ``pool "moms"``), from slot ``common["mask_used"]`` (the
      kinds before it) up to ``common["mask_cap"]``, and sets ``mask_used`` to its end;
    - optionally ``plan_bounds(grid)`` -> three (m,) uint32 arrays, after ``block_count``:
      per node, from above, the leaf voxels and 8^3 bricks its samples can land in and the
      mask slots (payloads) its records take, for the batches' memory plan
      (:class:`_MemoryPlan`; a kind without it is planned at ``bytes_per_sample`` a candidate);
    - optionally ``conservative(ctx, sampled_coords)`` (meshes only).
    """
    name = "nodes"
    orientation = "normals"
    n_materials = 1
    #: whether it writes moment records (fit.cl pv_is_moments: curve chunks)
    moments = False
    #: device bytes a sample adds beyond its candidate slot: sorted records and L3 masks
    #: (one record a sample: 12; see _BYTES_PER_CANDIDATE)
    bytes_per_sample = 12
    base = 0
    mat_base = 0
    m = 0
    n_input = 0

    def options(self):
        return []

    def passes(self):
        return []

    def skipped(self, n):
        """The user's primitives this kind skips, given its nodes' sample counts ``n``."""
        return int(np.count_nonzero(n == 0))

    def slot_pad(self, n):
        """Record slots beyond its ``n`` candidates a kind may write in one batch."""
        return 0

    def conservative(self, ctx, sampled):
        raise ValueError("conservative=True is defined for triangle meshes only, not for %s" % self.name)


class MeshNodes(NodeKind):
    """Triangles of one or more meshes (clkernels/tri_prepare.cl, vertex_map.cl, emit.cl)."""
    name = "triangles"
    #: flat-shaded triangles merge ~25 samples a record (bunny at 256: 19.8 M samples, 0.78 M
    #: records): sorted records and masks take ~3 bytes a sample; budget 8, plus 4 for the
    #: padding of record slots to cache lines. A normal map makes about one record a sample,
    #: unless its samples go to orientation lists (their own 4 bytes a candidate, counted
    #: apart), which make about one record in 9 samples (helmet at 512: 16.3 M for 146 M).

    @property
    def bytes_per_sample(self):
        return 16 if self.has_map and not self.lists else 12

    #: emission layout: None picks by device (CPU: one work-item a chunk, placing eight
    #: samples a step in float8; else a work-group a chunk, a work-item a sample); True /
    #: False force one (both give the same records)
    chunk_emit = None
    tri_chunk = 256  # the pipeline sets the device's (TRI_CHUNK)

    def chunk_per_work_item(self, device):
        return bool(self.chunk_emit) if self.chunk_emit is not None else _is_cpu(device)

    def slot_pad(self, n):
        # emit.cl pads each flush to whole lines of 16 slots; a chunk's last flush at most
        # 15 (two kernels, each with a partial last chunk)
        return 16 * (-(-n // self.tri_chunk) + 2)

    def __init__(self, meshes, orientation):
        self.meshes = list(meshes)
        self.orientation = "normals" if orientation == "auto" else orientation
        # the map of the lobes' orientation: a normal map perturbs normals, a tangent map
        # tangents; the other kind has nothing to act on
        self.map_attr = "tangent_map" if self.orientation == "tangents" else "normal_map"
        other = "normal_map" if self.orientation == "tangents" else "tangent_map"
        for i, m in enumerate(self.meshes):
            if getattr(m, other) is not None and getattr(m, self.map_attr) is None:
                raise ValueError("mesh %d carries a %s, which orientation=%s does not read (a %s perturbs %s); %s"
                                 % (i, other, repr(self.orientation) if orientation != "auto" else "'auto' (normals for a "
                                    "mesh)", other, "normals" if other == "normal_map" else "tangents",
                                    "load it with normal_map=False (pyvox voxelize --no-normal-map) or give a tangent_map"
                                    if other == "normal_map" else "voxelize it with orientation='tangents'"))
        # every mesh's maps, one list: a face's map is its mesh's first index here plus its own
        self.maps, self.map_base, self.mesh_mapped = [], [], []
        for m in self.meshes:
            # a mesh whose faces read none of its maps (map_faces all -1) is flat: no map pass for it
            fm = m.face_map() if getattr(m, self.map_attr) is not None else None
            self.mesh_mapped.append(fm is not None and bool((fm >= 0).any()))
            self.map_base.append(len(self.maps))
            if self.mesh_mapped[-1]:
                self.maps += list(getattr(m, self.map_attr + "s"))
        self.has_map = bool(self.maps)
        self.multi_map = len(self.maps) > 1
        texels = sum(a.shape[0] * a.shape[1] for a in self.maps)
        _check(texels < 2**31, "the %ss hold %d texels together; at most 2^31 - 1 fit the kernels' texel index"
               % (self.map_attr.replace("_", " "), texels))
        self.n_materials = int(sum(m.n_materials for m in self.meshes))
        self.n_input = int(sum(m.n_faces for m in self.meshes))

    def used_materials(self):
        """The global material ids the faces carry (a set; ``mat_base`` set)."""
        out, base = set(), self.mat_base
        for m in self.meshes:
            out.update(int(i) + base for i in np.unique(m.material_ids))
            base += m.n_materials
        return out

    def bbox(self):
        # the vertices the faces use (a mesh may hold others), a coordinate column at a
        # time: min / max over rows of three are 6x slower
        used = []
        for m in self.meshes:
            mask = np.zeros(len(m.vertices), bool)
            mask[m.faces.ravel()] = True
            used.append(m.vertices if mask.all() else m.vertices[mask])  # all used: no copy
        return np.array([[min(float(v[:, k].min()) for v in used) for k in range(3)],
                         [max(float(v[:, k].max()) for v in used) for k in range(3)]])

    def options(self):
        if not self.has_map:
            return []
        return (["-DPV_NORMAL_MAP"] + (["-DPV_LIST_RECORDS"] if self.lists else [])
                + (["-DPV_MAP_U8"] if self.packed_map is not None else [])
                + (["-DPV_MULTI_MAP"] if self.multi_map else [])
                + (["-DPV_MAP_NO_LOOKUP", "-DPV_LIST_UNIFORM_AS_LISTS"] if MAP_LOOKUP is False else [])
                + (["-DPV_MAP_REUSE=%du" % MAP_REUSE] if MAP_REUSE != 1 else []))

    @property
    def packed_map(self):
        """The maps' texels as packed bytes (Mesh.packed_map; emit.cl PV_MAP_U8), one map
        after another, unless ``PACKED_MAPS`` is False or some map's values are not all k / 255."""
        if PACKED_MAPS is False or not self.has_map:
            return None
        if "_packed" not in self.__dict__:
            packed = [m.packed_map(self.map_attr, k) for m, on in zip(self.meshes, self.mesh_mapped) if on
                      for k in range(len(getattr(m, self.map_attr + "s")))]
            self._packed = (None if any(p is None for p in packed) else
                            packed[0] if len(packed) == 1 else np.concatenate([p.ravel() for p in packed]))
        return self._packed

    @property
    def nmap(self):
        """The maps' float32 texels, (H, W, 3) for one map (read in place), (texels, 3) for several."""
        if not self.has_map:
            return None
        if len(self.maps) == 1:
            return self.maps[0]
        if "_nmap" not in self.__dict__:
            self._nmap = np.concatenate([a.reshape(-1, 3) for a in self.maps])
        return self._nmap

    def map_table(self):
        """(maps, 3) int32 (width, height, first texel) of each map in :attr:`nmap`."""
        size = np.array([a.shape[1::-1] for a in self.maps], np.int64).reshape(-1, 2)
        first = np.cumsum(size[:, 0] * size[:, 1]) - size[:, 0] * size[:, 1]
        return np.column_stack([size, first]).astype(np.int32)

    @property
    def lists(self):
        """Orientation-list records (emit.cl PV_LIST_RECORDS): with a normal map, unless
        ``LIST_RECORDS`` is False."""
        return self.has_map and LIST_RECORDS is not False

    def passes(self):
        p = []
        if self.orientation == "tangents" or self.has_map:
            p.append("tangents")
        if self.has_map:
            p.append(self.map_attr)
            if self.packed_map is not None:
                p.append(self.map_attr + "_bytes")
            if self.multi_map:
                p.append("multi_map")
        if self.lists:
            p.append("orientation_lists")
        return p

    def _assemble(self, grid, mat_base, global_materials, budget=None):
        """Grid-space triangles, split so none spans more than two blocks per axis, and
        their per-triangle data. With ``budget`` (device bytes), a split whose pieces alone
        would take more is refused before it is made (host memory and time grow with it:
        fandisk at 65536 had taken 105 s and 19 GiB of host memory to be refused later)."""
        mats, tans, uvs, tbns, mapi = [], [], [], [], []
        base = mat_base
        for mi, m in enumerate(self.meshes):
            mats.append(m.material_ids.astype(np.int64) + base)
            base += m.n_materials
            if self.orientation == "tangents":  # the triangles' own orientation (tri_prepare)
                tans.append(m.face_tangents())
            if self.has_map:
                # faces the map does not cover: a zero frame, which emit.cl reads as "the
                # face's own orientation" (pv_tri_mapped)
                if not self.mesh_mapped[mi]:
                    tbns.append(np.zeros((m.n_faces, 9)))
                    uvs.append(np.zeros((m.n_faces, 3, 2)))
                    mapi.append(np.full(m.n_faces, -1, np.int32))
                else:
                    f, uv = _mapped_faces(m, self.map_attr, mi)
                    fm = m.face_map()
                    tbns.append(f)
                    uvs.append(uv)
                    mapi.append(np.where(fm >= 0, fm + self.map_base[mi], -1).astype(np.int32))
        # to grid space a vertex at a time, then the corners: the same float64 operations
        # on each coordinate as on the corners, on a third of the values or fewer
        tri = _cat([_mesh_to_grid(grid, m) for m in self.meshes])
        extra = {"mat": _cat(mats) if global_materials > 1 else None,
                 "tan": _cat(tans) if tans else None,
                 "tbn": _cat(tbns) if self.has_map else None,
                 "uv": _cat(uvs) if self.has_map else None,
                 "mapi": _cat(mapi) if self.multi_map else None}
        edges = _longest_edges(tri)  # once, for the budget's count and the split
        if budget is not None:
            pieces = _split_pieces(edges, grid.V / 2.0)
            need = pieces * _PIECE_BYTES_LEAST
            _check(need <= budget,
                   "the mesh splits into %.4g triangles of at most half a block (%g voxels) at this resolution, "
                   "at least %.1f MiB of device memory (their arrays alone), over memory_budget=%.1f MiB; raise it to "
                   "at least %.1f MiB (the vertex map and the batches then need more), or use a larger "
                   "voxels_per_block or a lower resolution"
                   % (pieces, grid.V / 2.0, need / 2**20, budget / 2**20, math.ceil(need / 2**20 * 10) / 10))
        tri, self._parent, extra, self._longest = _subdivide(tri, extra, grid.V / 2.0, edges)
        return tri, extra

    @staticmethod
    def density(rate):
        """Samples per voxel^2 of surface: ``2 (8 rate)^2``, point spacing an L3 cell / (rate sqrt 2).

        A fine (L3) column along the axis closest to a plane's normal meets the plane in a
        parallelogram that holds a disc of radius c/2 (c the L3 cell); a stratified point set
        of spacing s has covering radius about s/sqrt(2), so s <= c/sqrt(2) puts a sample in
        every such column: rate 1 gives continuous per-axis coverage (measured on tilted planes,
        tests/test04_mesh_voxelize.py::test_plane_coverage; spacing c misses ~15% of columns)."""
        return 2.0 * (8.0 * rate) ** 2

    def prepare(self, ctx):
        g, pool = ctx.grid, ctx.pool
        self.tri, self.extra = self._assemble(g, self.mat_base, ctx.n_materials, budget=pool.limit)
        m = self.m = len(self.tri)
        max_edge = g.V / 2.0
        density = self.density(ctx.sampling_rate)
        max_samples = int(min(2**31, math.ceil(0.5 * max_edge * max_edge * density) + 1))
        self.b_tri = pool.adopt("tri", _pack_triangles(self.tri))
        b_tan = pool.adopt("tan", self.extra["tan"].astype(np.float32)) if self.extra["tan"] is not None else None
        if MAP_LOOKUP is False and self.has_map and self.orientation != "tangents":
            b_tan = None  # the triangle's orientation the samples keep: its normal, as flat shading's
        ctx.timer.ev("tri_prepare", ctx.K("tri_prepare", "tri_prepare")(
            ctx.queue, *_launch(m), _U32(m), self.b_tri, b_tan, np.float32(density), _U32(max_samples),
            pool.get("tri_n", 4 * m), pool.get("tri_w", 4 * m), pool.get("tri_orient", 4 * m),
            _U32(ctx.seed), pool.get("tri_rot", 8 * m), pool.get("tri_wq", 4 * m)))
        self.tri_n, _ = pool.download("tri_n", np.uint32, m)
        self.mat_tri = pool.adopt("tri_mat", self.extra["mat"].astype(np.uint32)) if ctx.n_materials > 1 else None
        if self.has_map:
            m0 = self.meshes[0]
            if (len(self.meshes) == 1 and self.mesh_mapped[0]
                    and self.extra["tbn"] is _mapped_faces(m0, self.map_attr, 0)[0]):
                uv32, tbn32 = _mapped_faces32(m0, self.map_attr)  # none split: the mesh's own, kept
            else:
                uv32, tbn32 = self.extra["uv"].astype(np.float32).reshape(-1, 6), self.extra["tbn"].astype(np.float32)
            pool.adopt("tri_uv", uv32)
            pool.adopt("tri_tbn", tbn32)
            packed = self.packed_map  # one map: read in place, no copy a call
            pool.adopt("nmap", packed if packed is not None else np.ascontiguousarray(self.nmap, np.float32))
            if self.multi_map:  # each triangle's map (w, h, first texel); uncovered faces' any (a zero frame)
                pool.adopt("tri_map", self.map_table()[np.maximum(self.extra["mapi"], 0)])
        return self.tri_n

    def skipped(self, n):
        """Faces whose every split part drew no sample (zero area): a degenerate face with a
        long edge is split like any other, into parts of zero area."""
        if not (n == 0).any():
            return 0
        drew = np.zeros(int(self._parent.max()) + 1, bool)
        drew[self._parent[n > 0]] = True
        return int(np.count_nonzero(~drew[np.unique(self._parent[n == 0])]))

    def _nb_args(self, g):
        return (_U32(g.nb[0]), _U32(g.nb[1]), _U32(g.nb[2]), np.float32(_GROW))

    def block_count(self, ctx):
        m, pool = self.m, ctx.pool
        ctx.timer.ev("vertex_map", ctx.K("vertex_map", "tri_block_count")(
            ctx.queue, *_launch(m), _U32(m), self.b_tri, pool.get("tri_n", 4 * m), *self._nb_args(ctx.grid),
            pool.get("tri_blocks", 4 * m), pool.get("tri_single", 4 * m)))
        counts, _ = pool.download("tri_blocks", np.uint32, m)
        # the block of a triangle that touches just one: its samples need no hash lookup
        self.tri_block, _ = pool.download("tri_single", np.uint32, m)
        pool.free("tri_single")
        return counts

    def block_write(self, ctx, offset_buf, pair_key_buf, pair_node_buf, offsets):
        m, pool = self.m, ctx.pool
        ctx.timer.ev("vertex_map", ctx.K("vertex_map", "tri_block_write")(
            ctx.queue, *_launch(m), _U32(m), self.b_tri, pool.get("tri_n", 4 * m), *self._nb_args(ctx.grid),
            offset_buf, pair_key_buf, _U32(self.base), pair_node_buf))

    def emit(self, ctx, local_ids, cand_off, c):
        """Emit the batch's samples of triangles ``local_ids`` as records (emit.cl).

        Records go to consecutive slots from ``cand_off[0]`` (at most one a sample, so they
        fit the triangles' candidate range); returns the slot range written."""
        pool, m, g = ctx.pool, self.m, ctx.grid
        L = self.tri_chunk
        tb = self.tri_block[local_ids]
        single = tb != 0xFFFFFFFF
        hm = self.has_map
        start = int(cand_off[0])
        n_s = int(self.tri_n[local_ids].sum(dtype=np.int64))  # at most: multi-block triangles share samples
        if not c["mask_cap"]:  # mask slots: what earlier batches used, or estimated from the triangles
            est = (int(n_s * c["mask_ratio"] * 1.25) if c["mask_ratio"]
                   else int(1.5 * self.mask_estimate(local_ids)))  # measured: masks made <= 1.45 x the estimate
            c["mask_cap"] = max(1024, est)
        base = int(c.get("mask_used", 0))  # mask slots the kinds before this one filled
        if c["mask_cap"] < base + 1024:
            c["mask_cap"] = base + max(1024, int(c["mask_cap"]))
        if c.get("mask_room"):  # the slots the batch's memory plan gives the masks (past them: inline records)
            c["mask_cap"] = min(c["mask_cap"], max(int(c["mask_room"]), base + 1024))
        cap = c["mask_cap"]
        # the orientation lists take olist's words of the same candidates (a word a listed
        # sample; a list past them would be written as inline records, exact)
        _upload_counters(pool, "emit_counters", start, base, list_start=_LIST_WORDS * start)
        rest = _place_args(c, g) + (
                self.b_tri, pool.get("tri_n", 4 * m), pool.get("tri_wq", 4 * m), pool.get("tri_orient", 4 * m),
                pool.get("tri_rot", 8 * m),
                self.mat_tri, pool._bufs.get("tri_uv") if hm else None, pool._bufs.get("tri_tbn") if hm else None,
                pool._bufs.get("nmap") if hm else None,
                np.int32(self.maps[0].shape[1] if hm else 0), np.int32(self.maps[0].shape[0] if hm else 0),
                pool._bufs.get("tri_map") if self.multi_map else None,
                c["skey"], c["aux"], c["orient"], c["mat"], c["mref"], pool.get("masks", 64 * cap, keep=64 * base), _U32(cap),
                pool.get("emit_counters", 4096), c["brick_flag"], c["olist"] if self.lists else None,
                _U32(_LIST_WORDS * (start + n_s) if self.lists else 0))
        # each kernel goes to the device as soon as its plan is made: the second plan's host
        # work runs beside the first kernel (the same queue, the same order, the same records)
        per_item = self.chunk_per_work_item(ctx.queue.device)
        for kernel, sel in (("emit_tri", single), ("emit_tri_multi", ~single)):
            ids = local_ids[sel]
            if not len(ids):
                continue
            # the selected triangles' samples back to back, in chunks of L (small ones share)
            st = np.zeros(len(ids) + 1, np.int64)
            np.cumsum(self.tri_n[ids], out=st[1:])
            total = int(st[-1])
            n_chunks = -(-total // L)
            first = np.searchsorted(st, np.arange(n_chunks, dtype=np.int64) * L, side="right") - 1
            pre = kernel[-5:]
            pool.upload("sel_tri" + pre, ids)
            pool.upload("sel_start" + pre, st.astype(np.uint32))
            pool.upload("chunk_first" + pre, first.astype(np.uint32))
            home_buf = None
            if kernel == "emit_tri":  # each triangle's block, batch-local
                lb = np.searchsorted(c["keys"], tb[sel]).astype(np.int64) - c["r0"]
            else:  # the block of each triangle's centroid: most of its samples need no hash lookup
                cv = np.clip(np.floor(self.tri[ids].mean(axis=1)).astype(np.int64), 0, g.dims - 1) // g.V
                home = (cv[:, 0] + c["NBX"] * (cv[:, 1] + c["NBY"] * cv[:, 2])).astype(np.int64)
                rk = np.searchsorted(c["keys"], home)
                found = (rk < len(c["keys"])) & (c["keys"][np.minimum(rk, len(c["keys"]) - 1)] == home)
                ok = found & (rk >= c["r0"]) & (rk < c["r1"])
                lb = np.where(ok, rk - c["r0"], 0xFFFFFFFF)
                home_buf = pool.upload("sel_home", home.astype(np.uint32))
            lb_buf = pool.upload("sel_lb" + pre, lb.astype(np.uint32))
            args = [_U32(len(ids)), _U32(total), pool.get("sel_tri" + pre, 4 * len(ids)),
                    pool.get("sel_start" + pre, 4 * (len(ids) + 1)), lb_buf, home_buf,
                    pool.get("chunk_first" + pre, 4 * n_chunks)]
            if per_item:  # one work-item a chunk, eight samples a step (emit.cl pv_emit_chunk)
                ctx.timer.ev("emit", ctx.K("emit", kernel.replace("emit_tri", "emit_tri_chunk"))(
                    ctx.queue, *_launch(n_chunks), _U32(n_chunks), *args, *rest))
            else:  # one work-group a chunk, a work-item a sample (pv_emit_group)
                ctx.timer.ev("emit", ctx.K("emit", kernel)(ctx.queue, (n_chunks * L,), (L,), *args, *rest))
        _run_enqueued(c)
        cnt, _ = pool.download("emit_counters", np.uint32, 33)
        end, n_masks = int(cnt[0]), int(cnt[16])
        if self.lists:  # list words asked for past the room (those entries became inline records: exact)
            asked = int(cnt[32]) - _LIST_WORDS * start
            ctx.list_overflow = getattr(ctx, "list_overflow", 0) + max(0, int(cnt[32]) - _LIST_WORDS * (start + n_s))
            ctx.list_samples = getattr(ctx, "list_samples", 0) + min(asked, _LIST_WORDS * n_s)
        # records past the mask slots were written as inline records (exact; more of them)
        ctx.mask_overflow = getattr(ctx, "mask_overflow", 0) + max(0, n_masks - cap)
        c["mask_ratio_seen"] = max(c.get("mask_ratio_seen", 0.0), (n_masks - base) / max(1, n_s))
        ctx.masks = getattr(ctx, "masks", 0) + min(n_masks, cap) - base
        c["mask_used"] = min(n_masks, cap)
        return start, end

    def mask_estimate(self, local_ids):
        """Records of more than one sample the triangles ``local_ids`` will make, from above:
        a chunk of a triangle is a strip across it, touching about its longest edge + 3
        voxels, and a record needs two samples (:meth:`_mask_estimates`' terms summed)."""
        return int(self._mask_estimates(local_ids).sum())

    def _mask_estimates(self, local_ids):
        """mask_estimate's terms, a triangle each (int64).

        With orientation lists (a normal map's default) a record is a voxel's samples of one
        triangle in a chunk, as on a flat-shaded triangle (the orientations go to the lists),
        so the flat rule holds: helmet and potted plant at 128-1024, masks made 0.36-0.62x
        the rule's terms, against 0.14-0.44x of the ``n / 6`` kept for the orientation-key
        merge (``LIST_RECORDS = False``, where records follow the texels)."""
        n = self.tri_n[local_ids].astype(np.int64)
        if self.has_map and not self.lists:
            return n / 6.0
        d = self._longest[local_ids]  # each triangle's longest edge in voxels (_subdivide's)
        chunks = -(-n // self.tri_chunk) + 1  # a triangle may straddle a chunk boundary
        return np.minimum(n // 2, chunks * (np.ceil(d).astype(np.int64) + 3))

    def plan_bounds(self, grid):
        """Per triangle, for the batches' memory plan (uint32 each): the leaf voxels its samples
        can land in, the 8^3 bricks of those, and the mask slots its records are given
        (1.5x :meth:`mask_estimate`, the emitter's own first guess; records past them are
        written inline: the same volume).

        Voxels: a voxel holding a sample lies within the triangle grown by the voxel (and
        _GROW's float32 slack) on every side, so the voxels are at most the volume of that
        Minkowski sum, ``s^3 + s^2/2 sum |e|_1 + s/2 |e1 x e2|_1`` for a cube of side ``s``
        (mixed volumes; the L1 norms are the cube's projections), and at most its samples.
        Bricks: the same in brick units. Unlike candidates a voxel, this holds at any rate.
        The voxels and bricks in C (``_ext.plan_cells``, 30x faster: 28 ms of host time
        between the vertex map and the first batch on the potted plant at 512, the device
        idle), :func:`_plan_cells_np` elsewhere; the same bits."""
        t = self.tri
        sizes = np.array([1.0, float(min(8, grid.V))])
        if t.dtype == np.float64 and t.flags.c_contiguous and t.ndim == 3 and self.tri_n.dtype == np.uint32:
            from . import _ext
            vb = np.empty((2, len(t)), np.uint32)
            _ext.plan_cells(t, np.ascontiguousarray(self.tri_n), sizes, float(_GROW), vb)
        else:
            vb = _plan_cells_np(t, self.tri_n, sizes)
        masks = np.minimum(np.ceil(1.5 * self._mask_estimates(np.arange(self.m))), 2**32 - 1).astype(np.uint32)
        return vb[0], vb[1], masks

    def conservative(self, ctx, sampled):
        return _conservative(ctx.queue, ctx.K, ctx.pool, self.b_tri, self.tri, self.m, ctx.grid, sampled,
                             self.extra["mat"], ctx.timer, getattr(ctx, "blocks_hash", None),
                             getattr(ctx, "missed_started", None), dirs=self.extra["tan"])

    def missed_start(self, ctx, bits, hash_args, n_sampled):
        """Enqueue overlap_missed over the bitmap ``bits`` of ``n_sampled`` voxels, for
        :meth:`conservative` to collect (``ctx.missed_started``)."""
        room = (ctx.pool.limit - ctx.pool.current - 4096) // 16 if ctx.pool.limit is not None else _missed_cap(n_sampled)
        cap = _missed_start(ctx.queue, ctx.K, ctx.pool, self.b_tri, self.m, ctx.grid, hash_args, bits,
                            max(1, min(_missed_cap(n_sampled), room)), ctx.timer)
        ctx.missed_started = (bits, hash_args, cap)


#: Node kinds beyond meshes register here: ``{class: factory(list_of_prims, orientation)}``.
NODE_KINDS = {Mesh: MeshNodes}


def _single_material(kinds):
    """The one global material id of every primitive in the scene, or None (several, or a
    kind that does not say which it uses)."""
    ids = set()
    for k in kinds:
        used = getattr(k, "used_materials", None)
        if used is None:
            return None
        ids |= used()
        if len(ids) > 1:
            return None
    return ids.pop() if len(ids) == 1 else None


def _kinds_of(prims, orientation):
    items = prims if isinstance(prims, (list, tuple)) else [prims]
    _check(len(items) > 0, "nothing to voxelize")
    groups = {}
    for i, p in enumerate(items):
        cls = next((c for c in NODE_KINDS if isinstance(p, c)), None)
        _check(cls is not None, "prims[%d] is a %s; expected %s" % (
            i, type(p).__name__, " or ".join("pyvox." + c.__name__ for c in NODE_KINDS)))
        groups.setdefault(cls, []).append(p)
    return [NODE_KINDS[c](g, orientation) for c, g in groups.items()]


#: numpy's transparent huge-page advice on the pipeline's host arrays while it runs: False
#: turns it off (restored after), None leaves numpy's default (on). On a VM that reports
#: free memory to its host (virtio-balloon free page reporting, as this project's), a huge
#: page comes from the reported 2-4 MiB blocks the host must back again at each fault
#: (measured 2.5 s a GiB), a 4 KiB page first from the unreported fragments and from
#: blocks freed moments ago (0.37 s a GiB); flat fabric 32 x 64: 17.2-17.4 -> 16.3-16.5 s,
#: system time 8.4-8.7 -> 5.8-6.7 s. On a machine without a balloon the 4 KiB faults cost
#: a little more than huge ones.
HUGE_PAGES = False
_pages_lock = threading.Lock()
_pages_state = [0, None]  # callers inside, numpy's setting before the first


def _set_numpy_hugepage(on):
    """numpy's huge-page advice for new arrays (its private switch, numpy >= 1.20); returns
    the previous setting, or None where this numpy has no switch."""
    core = getattr(np, "_core", None) or getattr(np, "core", None)
    setter = getattr(getattr(core, "multiarray", None), "_set_madvise_hugepage", None)
    return None if setter is None else bool(setter(bool(on)))


def _host_pages(fn):
    """Run ``fn`` with numpy's huge-page advice set to :data:`HUGE_PAGES` (None: untouched);
    nested and concurrent calls share one change, undone when the last one returns."""
    @functools.wraps(fn)
    def run(*args, **kwargs):
        if HUGE_PAGES is None:
            return fn(*args, **kwargs)
        with _pages_lock:
            if _pages_state[0] == 0:
                _pages_state[1] = _set_numpy_hugepage(HUGE_PAGES)
            _pages_state[0] += 1
        try:
            return fn(*args, **kwargs)
        finally:
            with _pages_lock:
                _pages_state[0] -= 1
                if _pages_state[0] == 0 and _pages_state[1] is not None:
                    _set_numpy_hugepage(_pages_state[1])
    return run


@_host_pages
def voxelize(prims, resolution=512, voxels_per_block=64, sampling_rate=1.0, orientation="auto",
             conservative=False, device=None, memory_budget=None, progress=True, seed=0, blocks=None,
             client=None, subdivisions=None, shard_spans=None):
    """Voxelize triangle meshes (and the other registered primitives) into a sparse SGGX
    volume (paper §3).

    Parameters
    ----------
    prims : Mesh, Curves, or a list of them (one volume; material ids kept apart)
    resolution : int in 1..65536, leaf voxels along the longest axis of the scene
    voxels_per_block : power of two in 2..256, leaf voxels per L1 block edge. The volume
        changes with it: triangles are split to half a block and each piece draws its own
        points; batching by ``memory_budget`` never splits a block, so the budget a scene
        needs grows with the block (its dearest block's samples)
    sampling_rate : float in (0, 64], sampling density relative to the default (1: point spacing
        an L3 cell / sqrt 2 on surfaces, an L3 cell along curves; continuous coverage)
    orientation : {"auto", "normals", "tangents"}; "auto" is normals for meshes and
        tangents for curves
    conservative : bool, add the voxels a triangle only grazes (exact overlap test)
    device : see :func:`pyvox.cl.select_device`
    memory_budget : int bytes of device memory the call may use, at least 1 MiB (default: a
        quarter of the device's memory, at most 8 max-allocation units): the scene's own
        buffers and each batch's; a budget the scene cannot keep to (its vertex map, or its
        own buffers and the largest block's batch) raises ValueError naming the least one
        that fits (the batches then change, the volume does not); it also bounds the idle buffers
        kept for the next call (:mod:`pyvox.clmem`: reused memory takes no page faults;
        ``pyvox.clmem.clear_cache()`` hands them back, ``PYVOX_BUFFER_CACHE=0`` keeps none)
    progress : bool, a progress bar over the batches
    seed : int in 0 .. 2^32 - 1, seed of the per-node point-set rotations (the same seed
        gives the same volume, bit for bit)
    blocks : (r0, r1) or None, voxelize only the valid L1 blocks of ranks r0..r1-1 (in block
        key order, as :func:`plan_blocks` lists them): one shard of a distributed run. The
        union of the shards' voxels is exactly the whole volume's.
    client : dask.distributed.Client, a scheduler address, or None; given, the blocks are
        sharded over the cluster's workers (:func:`pyvox.cluster.voxelize`, same result)
    subdivisions : int >= 1 or None, curves only: samples per span along its centre line
        (the paper's 60); None (default) follows the resolution and ``sampling_rate``
        (spacing <= one L3 cell / rate) and fills the cross-section of wide curves
    shard_spans : int or None, curves only: most spans one pass holds (default
        :data:`pyvox.voxelize_curves.SHARD_SPANS`, 2^24); a scene of more is voxelized in
        shards of L1 block rows, each a pass over just the spans its rows meet, so host
        memory follows the largest shard (plus the curves), not the scene. The volume is
        the same bit for bit.

    Returns
    -------
    SparseVolume
        With ``stats``: per-stage seconds, samples, voxels, blocks, batches, skipped
        degenerate primitives, peak device bytes and the passes that ran; ``records``
        (the units the gather sorted), ``fit_layout`` (the leaf fit kernels that ran),
        ``list_samples`` (samples whose orientations went to orientation lists),
        ``mask_overflow`` / ``list_overflow`` (records written inline because mask slots or
        orientation-list room ran out: exact, only slower); ``passes`` holds
        ``"normal_map_bytes"`` where an 8-bit normal map went to the device as packed bytes,
        and ``"multi_map"`` where the faces read several maps (emit.cl PV_MULTI_MAP).
    """
    _check(isinstance(conservative, (bool, np.bool_)), "conservative must be True or False, got %r" % (conservative,))
    _check(isinstance(progress, (bool, np.bool_)), "progress must be True or False, got %r" % (progress,))
    if client is not None:  # scale-out on Dask: same volume, one task per shard of blocks
        _check(shard_spans is None, "shard_spans is not passed to Dask workers (the cluster shards by blocks); "
               "voxelize without client")
        from . import cluster
        return cluster.voxelize(prims, client, resolution, voxels_per_block, sampling_rate, orientation,
                                conservative, device, memory_budget, progress, seed, blocks, subdivisions=subdivisions)
    items = prims if isinstance(prims, (list, tuple)) else [prims]
    from . import voxelize_curves as vc
    limit = vc.SHARD_SPANS if shard_spans is None else shard_spans
    _check(isinstance(limit, (int, np.integer)) and not isinstance(limit, bool) and limit >= 1,
           "shard_spans must be an integer >= 1, got %r" % (shard_spans,))
    if blocks is not None and shard_spans is not None:
        raise ValueError("shard_spans and blocks exclude each other: a block range is one pass")
    if subdivisions is not None and items and not any(isinstance(p, Curves) for p in items):
        import warnings
        warnings.warn("subdivisions applies to curves only; this scene has none (it has no effect)",
                      RuntimeWarning, stacklevel=2)
    if blocks is None and items and all(isinstance(p, Curves) for p in items):
        if sum(p.n_segments for p in items) > limit:
            return vc.voxelize_shards(items, resolution, voxels_per_block, sampling_rate, orientation, conservative,
                                      device, memory_budget, progress, seed, subdivisions, int(limit))
    elif blocks is None and items:  # shards are of curve-only scenes: say so where they would have applied
        spans = sum(p.n_segments for p in items if isinstance(p, Curves))
        if spans > limit or (shard_spans is not None and spans == 0):
            import warnings
            warnings.warn("shard_spans applies to scenes of curves only; this one (%d curve spans and %d other "
                          "primitives) runs in one pass" % (spans, sum(not isinstance(p, Curves) for p in items)),
                          RuntimeWarning, stacklevel=2)
    return _pipeline(prims, resolution, voxels_per_block, sampling_rate, orientation, conservative, device,
                     memory_budget, progress, seed, blocks, plan_only=False, subdivisions=subdivisions)


def plan_blocks(prims, resolution=512, voxels_per_block=64, sampling_rate=1.0, orientation="auto", device=None,
                memory_budget=None, seed=0, subdivisions=None):
    """The valid L1 blocks of a scene and the samples each will draw (stages 2a/b and 1
    only), for partitioning the work (pyvox.cluster).

    Returns
    -------
    dict with ``blocks`` (B, 3) int32 block coordinates in key order, ``keys`` (B,) uint32
    block keys ``bx + NBX (by + NBY bz)``, ``samples`` (B,) int64 candidate samples per block,
    ``dims`` (3,) grid voxels, ``voxels_per_block``, ``voxel_size``, ``origin``.
    """
    return _pipeline(prims, resolution, voxels_per_block, sampling_rate, orientation, False, device,
                     memory_budget, False, seed, None, plan_only=True, subdivisions=subdivisions)


@_host_pages
def _pipeline(prims, resolution, voxels_per_block, sampling_rate, orientation, conservative, device,
              memory_budget, progress, seed, blocks, plan_only, subdivisions=None, grid=None, block_rows=None):
    """The whole pipeline; ``grid`` (a :class:`Grid`) replaces the one the scene's bounds
    give, and ``block_rows=(w0, w1)`` keeps the valid blocks of rows ``w0 <= by + NBY*bz <
    w1`` (a shard of a sharded voxelization, whose nodes are the spans those rows meet)."""
    _validate(resolution, voxels_per_block, sampling_rate, orientation, memory_budget, seed)
    _check_subdivisions(subdivisions)
    t_all = time.perf_counter()
    timer = _Timer()

    # ---- host: scene assembly --------------------------------------------------------
    t0 = time.perf_counter()
    kinds = _kinds_of(prims, orientation)
    n_materials = 0
    for k in kinds:
        k.mat_base = n_materials
        n_materials += k.n_materials
    _check(n_materials <= 2**32 - 1, "the scene's primitives number their materials past uint32 (%d ids, each "
           "primitive's offset past the previous ones'); renumber them from 0" % n_materials)
    # one id for the whole scene (all faces 7, say): no material pass, every voxel that id
    only_material = _single_material(kinds) if n_materials > 1 else None
    if only_material is not None:
        n_materials = 1
    if grid is None:
        bb = np.stack([k.bbox() for k in kinds])
        _check(np.all(np.isfinite(bb)), "the scene bounds are not finite")
        grid = Grid(np.stack([bb[:, 0].min(0), bb[:, 1].max(0)]), int(resolution), int(voxels_per_block))
    orientations = sorted({k.orientation for k in kinds})
    vol_orientation = orientations[0] if len(orientations) == 1 else "mixed"
    passes = ["prepare", "vertex_map", "emit", "gather", "fit", "coverage"]
    if n_materials > 1:
        passes.append("materials")
    for k in kinds:
        passes += [p for p in k.passes() if p not in passes]
    timer.add_host("assemble", time.perf_counter() - t0)

    # ---- device setup ---------------------------------------------------------------
    import pyopencl as cl
    dev = pcl.select_device(device)
    ctx_cl = pcl.context(dev)
    queue = cl.CommandQueue(ctx_cl, properties=cl.command_queue_properties.PROFILING_ENABLE)
    # the batches' read-backs go on a queue of their own: batch i's voxels travel while the
    # device runs batch i + 1 (on PoCL the copy is page faults on fresh host memory, ~2.5 s
    # a GB on this project's VM, that a single queue would put between the batches' kernels)
    read_queue = cl.CommandQueue(ctx_cl, properties=cl.command_queue_properties.PROFILING_ENABLE)
    curve_items = int(CURVE_ITEMS) if CURVE_ITEMS is not None else (8 if _is_cpu(dev) else 1)
    fit_window = int(FIT8_WINDOW)
    _check(fit_window >= 8 and fit_window % 8 == 0, "FIT8_WINDOW must be a positive multiple of 8, got %r" % FIT8_WINDOW)
    tri_chunk = int(TRI_CHUNK) if TRI_CHUNK is not None else (512 if _is_cpu(dev) else 256)
    _check(8 <= tri_chunk <= 16383 and tri_chunk % 8 == 0, "TRI_CHUNK must be a multiple of 8 in [8, 16383], got %r" % TRI_CHUNK)
    _check(isinstance(MAP_REUSE, int) and not isinstance(MAP_REUSE, bool) and MAP_REUSE >= 1,
           "MAP_REUSE must be an int >= 1, got %r" % (MAP_REUSE,))
    _check(MAP_REUSE == 1 or all(k.chunk_per_work_item(dev) for k in kinds if getattr(k, "has_map", False)),
           "MAP_REUSE applies to the CPU emission layout only")
    for k in kinds:
        k.tri_chunk = tri_chunk
    opts = ["-DPV_LOG2V=%d" % grid.log2V, "-DPV_CHUNK=%d" % _EMIT_CHUNK, "-DPV_TRI_CHUNK=%d" % tri_chunk, "-DPV_GSPAN=%du" % _GATHER_SPAN,
            "-DPV_CURVE_ITEMS=%d" % curve_items, "-DPV_FIT8_WINDOW=%d" % fit_window]
    if n_materials > 1:
        opts.append("-DPV_MATERIALS")
    if _is_cpu(dev) if PREFETCH is None else PREFETCH:
        opts.append("-DPV_PREFETCH")
    for k in kinds:
        opts += [o for o in k.options() if o not in opts]
    moments = any(k.moments for k in kinds)
    if not moments:  # no moment records: fit.cl leaves their terms out
        opts.append("-DPV_NO_MOMENTS")
    K = lambda prog, name: pcl.kernel(ctx_cl, prog, name, opts)
    if memory_budget is None:
        memory_budget = default_memory_budget(dev)
    # limit: the batches' buffers and the idle ones a previous call left (clmem's cache) stay
    # within the budget together
    pool = BufferPool(ctx_cl, queue, host_memory=_is_cpu(dev), limit=memory_budget)
    # a CPU device's buffers are host memory: the batches' sorted voxels are written into
    # the host arrays the merge reads (USE_HOST_PTR), instead of into device buffers copied
    # into fresh host arrays (flat fabric 32 x 64: 1.3 GB copied, 0.75 GB of buffers)
    zero_copy = _is_cpu(dev) if ZERO_COPY is None else bool(ZERO_COPY)
    ctx = Ctx(queue, K, pool, timer, grid, sampling_rate, seed, n_materials, subdivisions)
    ctx.curve_items = curve_items

    # ---- stage 2a/b: per-node sample counts and orientation ----------------------------
    node_n = []
    base = 0
    for k in kinds:
        k.base = base
        node_n.append(np.asarray(k.prepare(ctx), np.uint32))
        base += k.m
    node_n = (node_n[0] if len(node_n) == 1 else np.concatenate(node_n)) if node_n else np.zeros(0, np.uint32)
    m = len(node_n)
    _check(m < 2**32 - 1, "too many nodes: %d" % m)
    skipped_by_kind = {}
    for k in kinds:
        skipped_by_kind[k.name] = skipped_by_kind.get(k.name, 0) + int(k.skipped(node_n[k.base:k.base + k.m]))
    skipped = sum(skipped_by_kind.values())

    # ---- stage 1: vertex map, valid blocks, node lists ---------------------------------
    NBX, NBY, NBZ = (int(x) for x in grid.nb)
    counts = [np.asarray(k.block_count(ctx), np.uint32) for k in kinds]
    counts = counts[0] if len(counts) == 1 else np.concatenate(counts)
    n_pairs = int(counts.sum(dtype=np.int64))
    _check(n_pairs < 2**32 - 1, "too many (node, block) pairs: %d" % n_pairs)
    # the vertex map's buffers from here on (pair keys, nodes, slots and node lists; the hash
    # set's table, counts, ranks and block list), refused before they are made
    n_keys_max = min(n_pairs, int(np.prod(grid.nb)))
    cap = 1 << max(4, int(math.ceil(math.log2(2 * max(n_keys_max, 1)))))
    # node_off: one buffer the kinds take in turn, its largest kind's; the blocks' own come
    # after the hash set
    vm_need = pool.current + 16 * n_pairs + 16 * cap + 4 * max([k.m for k in kinds] + [1]) + 12
    if vm_need > memory_budget:
        raise ValueError("the scene's vertex map (its %d triangle-block pairs and node lists) takes %.1f MiB of device "
                         "memory, over memory_budget=%.1f MiB; raise it to at least %.1f MiB (the batches then need "
                         "more)"
                         % (n_pairs, vm_need / 2**20, memory_budget / 2**20, math.ceil(vm_need / 2**20 * 10) / 10))
    off = np.zeros(m, np.uint32)  # exclusive prefix: exact in uint32, the total is below 2^32
    np.cumsum(counts[:-1], out=off[1:])
    for k in kinds:
        pool.upload("node_off", off[k.base:k.base + k.m])
        k.block_write(ctx, pool.get("node_off", 4 * max(k.m, 1)), pool.get("pair_key", 4 * n_pairs),
                      pool.get("pair_node", 4 * n_pairs), off[k.base:k.base + k.m])
    # the hash set (cap above): at most one slot per distinct block key, pairs capped by the
    # blocks the grid has
    pool.fill("table", 4 * cap, 0xFFFFFFFF)
    pool.zeros("slot_count", 4 * cap)
    timer.ev("vertex_map", K("vertex_map", "hash_insert")(queue, *_launch(n_pairs), _U32(n_pairs), pool.get("pair_key", 4 * n_pairs),
                                                        _U32(cap - 1), pool.get("table", 4 * cap), pool.get("slot_count", 4 * cap),
                                                        pool.get("pair_slot", 4 * n_pairs)))
    pool.zeros("n_blocks", 4)
    timer.ev("vertex_map", K("vertex_map", "hash_compact")(queue, *_launch(cap), _U32(cap), pool.get("table", 4 * cap),
                                                         pool.get("n_blocks", 4), pool.get("block_list", 4 * cap)))
    nbl, _ = pool.download("n_blocks", np.uint32, 1)
    n_blocks = int(nbl[0])
    keys, _ = pool.download("block_list", np.uint32, n_blocks)
    keys.sort()
    pool.upload("sorted_keys", keys)
    timer.ev("vertex_map", K("vertex_map", "hash_rank")(queue, *_launch(cap), _U32(cap), pool.get("table", 4 * cap),
                                                      pool.get("slot_count", 4 * cap), pool.get("sorted_keys", 4 * n_blocks),
                                                      _U32(n_blocks), pool.get("slot_rank", 4 * cap),
                                                      pool.get("block_count", 4 * n_blocks)))
    # the valid blocks' hash set, for lookups after the batches (the conservative pass)
    ctx.blocks_hash = (pool.get("table", 4 * cap), pool.get("slot_rank", 4 * cap), cap - 1, n_blocks, memory_budget)
    bcount, _ = pool.download("block_count", np.uint32, n_blocks)
    block_off = np.zeros(n_blocks + 1, np.int64)
    np.cumsum(bcount, out=block_off[1:])
    pool.upload("block_off", block_off.astype(np.uint32))
    pool.zeros("cursor", 4 * max(n_blocks, 1))
    timer.ev("vertex_map", K("vertex_map", "pair_scatter")(queue, *_launch(n_pairs), _U32(n_pairs), pool.get("pair_slot", 4 * n_pairs),
                                                         pool.get("pair_node", 4 * n_pairs), pool.get("slot_rank", 4 * cap),
                                                         pool.get("block_off", 4 * (n_blocks + 1)), pool.get("cursor", 4 * max(n_blocks, 1)),
                                                         pool.get("node_list", 4 * n_pairs)))
    node_list, _ = pool.download("node_list", np.uint32, n_pairs)
    pool.queue.finish()  # the node lists are read back; free what the batches do not use
    pool.free("pair_key", "pair_slot", "pair_node", "slot_count", "block_list", "cursor", "tri_blocks", "cv_blocks", "node_off",
              "node_list")
    bx = (keys % NBX).astype(np.int64)
    by = (keys // NBX % NBY).astype(np.int64)
    bz = (keys // (NBX * NBY)).astype(np.int64)
    block_org = np.stack([bx, by, bz], 1) * grid.V
    block_mask = np.stack([bx, by, bz], 1).astype(np.int32)

    # ---- batching by memory ------------------------------------------------------------
    from . import _ext
    per_block = np.zeros(n_blocks, np.int64)  # sum of node_n over each block's pairs (bindings/plan.c)
    _ext.block_samples(node_list, block_off, node_n, per_block)
    lists = any(getattr(k, "lists", False) for k in kinds)  # orientation lists: an olist word a candidate
    # conservative: the sampled voxels' bitmap, marked from each batch's voxels as its fit
    # ends, so that overlap_missed runs on the device while the host merges the batches
    # (allocated before the batches' budget is set: it lives through them)
    early_bits = early_args = None
    mesh_kinds = [k for k in kinds if isinstance(k, MeshNodes)]
    if conservative and mesh_kinds and EARLY_MARKS is not False:
        early_bits, early_args = _bitmap_args(pool, grid, getattr(ctx, "blocks_hash", None))
    fixed = pool.current  # the scene itself (nodes, hash set, that bitmap): not batched away
    avail = memory_budget - fixed  # what the batches may take
    max_blocks = (2**32 - 1) // (grid.V ** 3)
    if plan_only:
        pool.release()
        return {"blocks": block_mask, "keys": keys.copy(), "samples": per_block.astype(np.int64),
                "dims": grid.dims.copy(), "voxels_per_block": grid.V, "voxel_size": grid.h, "origin": grid.origin.copy()}
    r_lo, r_hi = 0, n_blocks
    if blocks is not None:
        _check(len(blocks) == 2 and 0 <= int(blocks[0]) <= int(blocks[1]) <= n_blocks,
               "blocks must be a rank range (r0, r1) within 0..%d, got %r" % (n_blocks, blocks))
        r_lo, r_hi = int(blocks[0]), int(blocks[1])
    if block_rows is not None:  # keys are bx + NBX * row, sorted: a row range is a rank range
        r_lo, r_hi = (int(x) for x in np.searchsorted(keys.astype(np.int64), np.asarray(block_rows, np.int64) * NBX))
    # each block's device bytes in a batch, from above (_MemoryPlan), and what a batch of
    # them holds at most: the batches are planned on those bytes
    mplan = _MemoryPlan(kinds, grid, node_n, node_list, block_off, per_block, bcount, n_materials > 1, lists,
                        zero_copy, tri_chunk)
    cost = mplan.cost
    # the least budget this call can keep to: the vertex map's peak so far (its pairs and
    # node lists), the scene's own buffers with the dearest block's batch (and with every
    # batch buffer at its largest over one-block batches), and the conservative pass's least
    big = r_lo + int(np.argmax(cost[r_lo:r_hi])) if r_hi > r_lo else None
    need = max(int(cost[big]) + mplan.batch_bytes, mplan.reserve([(b, b + 1) for b in range(r_lo, r_hi)])) \
        if big is not None else 0
    _check(big is None or per_block[big] <= 2**31,
           "block (%d, %d, %d) needs %d samples, over the 2^31 one batch can index; use a smaller "
           "voxels_per_block or a lower sampling_rate" % ((bx[big], by[big], bz[big], int(per_block[big]))
                                                          if big is not None else (0, 0, 0, 0)))
    cons_need = _conservative_least(mesh_kinds) if conservative else 0
    least = max(pool.peak, fixed + need, fixed + cons_need)  # > memory_budget exactly when a batch cannot fit
    if least > memory_budget:
        at_least = math.ceil(least / 2**20 * 10) / 10
        if fixed + need >= max(pool.peak, fixed + cons_need):
            raise ValueError(
                "block (%d, %d, %d) needs %d samples (%.1f MiB of device memory) beside the scene's own %.1f MiB "
                "on the device (triangles, node lists, block table, textures), over memory_budget=%.1f MiB; raise it "
                "to at least %.1f MiB, or use a smaller voxels_per_block (now %d; the volume changes with it) or a "
                "lower sampling_rate" % (bx[big], by[big], bz[big], int(per_block[big]), need / 2**20, fixed / 2**20,
                                         memory_budget / 2**20, at_least, grid.V))
        if fixed + cons_need >= pool.peak:
            raise ValueError(
                "the conservative pass needs %.1f MiB of device memory (its per-triangle overlap counts and one "
                "chunk of overlaps) beside the scene's own %.1f MiB, over memory_budget=%.1f MiB; raise it to at "
                "least %.1f MiB" % (cons_need / 2**20, fixed / 2**20, memory_budget / 2**20, at_least))
        raise ValueError("the scene's vertex map (its triangle-block pairs and node lists) takes %.1f MiB of device "
                         "memory, over memory_budget=%.1f MiB; raise it to at least %.1f MiB"
                         % (pool.peak / 2**20, memory_budget / 2**20, at_least))
    row_start = np.ones(n_blocks, bool)  # a block that starts a row of blocks (new (by, bz))
    if n_blocks > 1:
        row_start[1:] = (by[1:] != by[:-1]) | (bz[1:] != bz[:-1])
    # each batch within avail; the batch buffers, kept from batch to batch, take each one's
    # largest over the batches: plan tighter until those fit too (one-block batches do: least)
    limit = min(avail - mplan.batch_bytes, 28 * 2**31)  # >= 28 bytes a candidate: <= 2^31 a batch
    for _ in range(12):
        batches = _split_last(_plan_batches(cost, row_start, max(1, limit), max_blocks, r_lo, r_hi), per_block,
                              row_start)
        held = mplan.reserve(batches)
        if held <= avail or all(b1 - b0 <= 1 for b0, b1 in batches):
            break
        limit = int(limit * min(0.95, avail / held))
    else:
        batches = [(b, b + 1) for b in range(r_lo, r_hi)]

    # ---- stages 2c-5 per batch -----------------------------------------------------------
    bar = None
    if progress:
        from tqdm.auto import tqdm
        # the blocks' candidate samples (the node-count estimate the batches are planned from;
        # stats["samples"] counts those that were drawn)
        bar = tqdm(total=int(per_block[r_lo:r_hi].sum()), unit="candidate", unit_scale=True, desc="voxelize",
                   leave=False)
    pending, outs, read_events = [], [], []
    deferred = None  # (n_vox, fields, sort) of the batch whose permutation waits for the next emission

    def _read_back(deferred, read_events):
        """Permute a batch's voxels on the device, after the reads ``read_events`` of the
        previous one, and read them back on ``read_queue``; returns the reads' events."""
        n_v, flds, sort = deferred
        batch_out, evs = {}, []
        if zero_copy:  # the permutation writes the host arrays themselves
            hosts = {nm_: np.empty(w * n_v, dt) for nm_, dt, w in flds}
            dst = {nm_: cl.Buffer(ctx_cl, cl.mem_flags.USE_HOST_PTR | cl.mem_flags.WRITE_ONLY, hostbuf=hosts[nm_])
                   for nm_ in hosts} if n_v else None
            perm_ev = _permute_on_device(pool, K, timer, n_v, flds, sort, wait_for=read_events, dst=dst)
            for nm_, dt, w in flds:
                ev = None
                if n_v:
                    mapped, ev = cl.enqueue_map_buffer(read_queue, dst[nm_], cl.map_flags.READ, 0, (w * n_v,), dt,
                                                       wait_for=[perm_ev], is_blocking=False)
                    ev = _Mapped(hosts[nm_], mapped, dst[nm_], ev, read_queue)
                    evs.append(ev.event)
                batch_out[nm_] = (hosts[nm_], w, ev)
        else:
            perm_ev = _permute_on_device(pool, K, timer, n_v, flds, sort, wait_for=read_events)
            for nm_, dt, w in flds:
                host, ev = pool.download_at("out_" + nm_, dt, w * n_v, 0, blocking=False, queue=read_queue,
                                            wait_for=[perm_ev])
                batch_out[nm_] = (host, w, ev)
                if ev is not None:
                    evs.append(ev)
        pending.append(batch_out)
        th = time.perf_counter()
        while len(pending) > 1:
            outs.append(_finish(pending.pop(0)))
        timer.add_host("assemble", time.perf_counter() - th)
        return evs
    n_records_total, mask_ratio = 0, 0.0
    fit_layouts = set()  # the leaf fit kernels the batches ran
    NBB, BV = _nbb(grid.V), _bv(grid.V)
    mp = n_materials > 1
    # the per-voxel results a batch hands the merge: (name, dtype, words a voxel)
    fields = (("sggx", np.float32, 6), ("covocc", np.uint32, 1), ("vox_samples", np.uint32, 1),
              ("lin", np.int64, 1)) + ((("vmat", np.uint32, 1),) if mp else ())
    live = node_n > 0
    th = time.perf_counter()
    plan = []  # each batch's nodes and each kind's record slots
    if len(batches) == 1 and (r_lo, r_hi) == (0, n_blocks):
        b_off, b_nodes = np.array([0, int(live.sum())], np.int64), np.flatnonzero(live).astype(np.uint32)
    else:  # the nodes with a pair in each batch's blocks, in id order (bindings/plan.c)
        b_off, b_nodes = _ext.batch_nodes(node_list, block_off, np.array(batches, np.int64).reshape(-1, 2), m)
    for i_b, (b0, b1) in enumerate(batches):
        bt = b_nodes[b_off[i_b]:b_off[i_b + 1]]
        bt_n = node_n[bt].astype(np.int64)
        bt_off = np.zeros(len(bt), np.int64)
        if len(bt) > 1:
            np.cumsum(bt_n[:-1], out=bt_off[1:])
        # each kind's record slots: its candidates, plus the padding a merging kind needs
        regions, reg = [], 0
        for k in kinds:
            lo, hi = np.searchsorted(bt, [k.base, k.base + k.m])
            if hi > lo:
                n_k = int(bt_off[hi - 1] + bt_n[hi - 1] - bt_off[lo])
                regions.append((k, lo, hi, reg, n_k))
                reg += n_k + k.slot_pad(n_k)
        plan.append((b0, b1, bt, bt_off, regions, max(reg, 1)))
    # the record slots of the largest batch, allocated once: a buffer replaced batch after
    # batch costs a page fault a page each time (on this project's VM ~1-3 s a GiB)
    n_slots = max(p[-1] for p in plan) if plan else 1
    timer.add_host("batching", time.perf_counter() - th)
    # the batch buffers sized once for the largest batch's bounds (a buffer replaced as batches
    # grow holds its old and new memory at once, and is fresh memory: on a CPU device a page
    # fault a page); one batch sizes them on its counts, within the same bounds
    room = mplan.largest(batches) if batches else {}
    if len(plan) > 1:
        _reserve_batch_buffers(pool, n_slots, room, BV, NBB, mp, fields, not zero_copy)
    n_vox_total = 0
    for (b0, b1, bt, bt_off, regions, _) in plan:
        nbb = b1 - b0
        pool.upload("block_org", block_org[b0:b1].astype(np.int32))
        pool.zeros("brick_flag", 4 * nbb * NBB)
        common = {"r0": b0, "r1": b1, "table": pool.get("table", 4 * cap), "slot_rank": pool.get("slot_rank", 4 * cap),
                  "cap_mask": cap - 1, "keys": keys, "NBX": NBX, "NBY": NBY, "block_org": pool.get("block_org", 12 * nbb),
                  "skey": pool.get("skey", 4 * n_slots), "aux": pool.get("aux", 4 * n_slots),
                  "orient": pool.get("orient", 4 * n_slots), "mat": pool.get("mat", 4 * n_slots) if mp else None,
                  "mref": pool.get("mref", 4 * n_slots), "mask_cap": 0, "mask_ratio": mask_ratio,
                  "mask_room": room.get("masks"),
                  "olist": pool.get("olist", 4 * max(1, _LIST_WORDS) * n_slots) if lists else None,
                  "brick_flag": pool.get("brick_flag", 4 * nbb * NBB)}
        ranges = []  # the record slots each emitter wrote
        if deferred is not None:
            # the previous batch's permutation (sorted on the host meanwhile) goes in right
            # after the first emitter's kernels, before it waits for their counters: the
            # device runs it instead of waiting for the host between the two
            def _enqueued(d=deferred):
                common["enqueued"] = None
                read_events[:] = _read_back(d, list(read_events))
            common["enqueued"] = _enqueued
            deferred = None
        for k, lo, hi, reg, n_k in regions:
            offs = (bt_off[lo:hi] - bt_off[lo] + reg).astype(np.uint32)
            r = k.emit(ctx, (bt[lo:hi] - k.base).astype(np.uint32), offs, common)
            ranges.append(r if r is not None else (reg, reg + n_k))
        if common.get("enqueued"):  # no emitter ran
            common["enqueued"]()
        mask_cap = common["mask_cap"]
        mask_ratio = max(mask_ratio, common.get("mask_ratio_seen", 0.0))
        flags, _ = pool.download("brick_flag", np.uint32, nbb * NBB)
        th = time.perf_counter()
        brick_list = np.flatnonzero(flags).astype(np.uint32)
        n_bricks = len(brick_list)
        rank = np.full(nbb * NBB, 0xFFFFFFFF, np.uint32)
        rank[brick_list] = np.arange(n_bricks, dtype=np.uint32)
        timer.add_host("gather", time.perf_counter() - th)
        pool.upload("brick_rank", rank)
        pool.upload("brick_list", brick_list)
        pool.zeros("hist", 4 * n_bricks * BV)
        for g_lo, g_hi in ranges:
            if g_hi > g_lo:
                timer.ev("gather", K("gather", "histogram_span")(
                    queue, *_launch(-(-(g_hi - g_lo) // _GATHER_SPAN)), _U32(g_lo), _U32(g_hi), pool.get("skey", 4 * n_slots),
                    pool.get("brick_rank", 4 * nbb * NBB), pool.get("hist", 4 * n_bricks * BV)))
        timer.ev("gather", K("gather", "brick_totals")(queue, *_launch(n_bricks), _U32(n_bricks), pool.get("hist", 4 * n_bricks * BV),
                                                     pool.get("n_vox", 4 * n_bricks), pool.get("n_samp", 4 * n_bricks)))
        nv, _ = pool.download("n_vox", np.uint32, n_bricks)
        ns, _ = pool.download("n_samp", np.uint32, n_bricks)
        vo = np.zeros(n_bricks, np.int64)
        so = np.zeros(n_bricks, np.int64)
        if n_bricks > 1:
            np.cumsum(nv[:-1], out=vo[1:])
            np.cumsum(ns[:-1], out=so[1:])
        n_vox = int(nv.sum(dtype=np.int64))
        n_s = int(ns.sum(dtype=np.int64))  # records
        n_records_total += n_s
        pool.upload("vox_off", vo.astype(np.uint32))
        pool.upload("samp_off", so.astype(np.uint32))
        timer.ev("gather", K("gather", "brick_compact")(queue, *_launch(n_bricks), _U32(n_bricks), pool.get("hist", 4 * n_bricks * BV),
                                                      pool.get("vox_off", 4 * n_bricks), pool.get("samp_off", 4 * n_bricks),
                                                      pool.get("vox_bin", 4 * n_vox), pool.get("vox_start", 4 * n_vox),
                                                      pool.get("vox_count", 4 * n_vox)))
        for g_lo, g_hi in ranges:
            if g_hi > g_lo:
                timer.ev("gather", K("gather", "scatter_span")(
                    queue, *_launch(-(-(g_hi - g_lo) // _GATHER_SPAN)), _U32(g_lo), _U32(g_hi), pool.get("skey", 4 * n_slots),
                    pool.get("brick_rank", 4 * nbb * NBB), pool.get("hist", 4 * n_bricks * BV),
                    pool.get("aux", 4 * n_slots), pool.get("orient", 4 * n_slots),
                    pool.get("mat", 4 * n_slots) if mp else None, pool.get("mref", 4 * n_slots),
                    pool.get("s_aux", 4 * n_s), pool.get("s_orient", 4 * n_s),
                    pool.get("s_mat", 4 * n_s) if mp else None, pool.get("s_mref", 4 * n_s)))
        fit8 = _fit_eight_a_work_item(dev, n_s, n_vox, terms=not moments, lists=lists)  # the same bits whichever
        fk, fn = {"terms": ("voxel_fit_terms", n_vox), True: ("voxel_fit8", -(-n_vox // fit_window)),
                  False: ("voxel_fit", n_vox)}[fit8]
        fit_layouts.add(fk)
        b_start, b_count = pool.get("vox_start", 4 * n_vox), pool.get("vox_count", 4 * n_vox)
        b_aux, b_mref = pool.get("s_aux", 4 * n_s), pool.get("s_mref", 4 * n_s)
        fit_args = (_U32(n_vox), b_start, b_count, b_aux, pool.get("s_orient", 4 * n_s), b_mref, pool._bufs.get("moms"),
                    pool.get("olist", 4 * max(1, _LIST_WORDS) * n_slots) if lists else None,
                    pool.get("s_mat", 4 * n_s) if mp else None, pool.get("sggx", 24 * n_vox), pool.get("vmat", 4 * n_vox) if mp else None,
                    pool.get("vox_samples", 4 * n_vox))
        cov_args = (pool.get("vox_bin", 4 * n_vox), pool.get("masks", 64 * mask_cap), pool.get("brick_list", 4 * n_bricks),
                    pool.get("block_org", 12 * nbb), pool.get("covocc", 4 * n_vox), _U32(grid.dims[0]), _U32(grid.dims[1]),
                    pool.get("lin", 8 * n_vox))
        if fit8 is not False and FUSE_COVERAGE is not False:  # the fit and the coverage in one pass over the records
            timer.ev("fit", K("fit", fk + "_cov")(queue, *_launch(fn), *fit_args, *cov_args))
        else:
            timer.ev("fit", K("fit", fk)(queue, *_launch(fn), *fit_args))
            timer.ev("coverage", K("coverage", "voxel_coverage")(queue, *_launch(n_vox), _U32(n_vox), cov_args[0], b_start,
                                                               b_count, b_aux, b_mref, *cov_args[1:]))
        if early_bits is not None and n_vox:
            timer.ev("conservative", K("conservative", "mark_voxels_lin")(
                queue, *_launch(n_vox), _U32(n_vox), pool.get("lin", 8 * n_vox), _U32(grid.dims[0]),
                _U32(grid.dims[1]), *early_args, early_bits))
        n_vox_total += n_vox
        # The batch's voxels in the volume's order: the host sorts their linear indices (a
        # thread, while the device emits the next batch's samples), the device gathers them
        # (on a CPU device into the host arrays themselves; else into buffers "out_*", which
        # the next permutation overwrites only once these reads are done, read back on the
        # read-back queue while the device runs the next batch): each voxel once, in order.
        deferred = (n_vox, fields, _order_start(pool, n_vox, int(grid.dims[0])))
        if bar is not None:
            bar.update(int(per_block[b0:b1].sum()))
    if deferred is not None:
        read_events = _read_back(deferred, read_events)
    # overlap_missed starts while the batch buffers are still held: with what room they leave
    started = early_bits is not None and n_vox_total > 0 and memory_budget - pool.current >= 16 * 1024 + 4096
    if started:  # behind the last permutation on the queue
        mesh_kinds[0].missed_start(ctx, early_bits, early_args, n_vox_total)
    elif early_bits is not None:
        pool.free("ov_bits")
    th = time.perf_counter()
    while pending:
        outs.append(_finish(pending.pop(0)))
    read_queue.finish()
    if not started:
        queue.finish()  # else overlap_missed may still run: the conservative pass waits for it
    pool.settle()  # the uploads' host arrays go before the merge (its peak)
    # the batch buffers go back before the host merges the batches' voxels: the merge's
    # output and the runs are the peak, not the batch buffers as well
    pool.free(*[nm_ for nm_ in list(pool._bufs) if nm_ in _BATCH_BUFFERS or nm_.startswith(("out_", "cv_chunk_", "sel_", "chunk_first"))])
    if bar is not None:
        bar.close()
    names = ("sggx", "covocc", "vox_samples", "lin") + (("vmat",) if mp else ())
    empty = {"coords": np.zeros((0, 3), np.int32), "sggx": np.zeros((0, 6), np.float32),
             "covocc": np.zeros(0, np.uint32), "coverage": np.zeros((0, 3), np.float32),
             "occupancy": np.zeros(0, np.float32), "vox_samples": np.zeros(0, np.uint32), "lin": np.zeros(0, np.int64),
             "vmat": np.zeros(0, np.uint32)}
    # only the conservative merge needs the keys; coords come from the keys; each run's
    # field is dropped once merged (the peak is the runs plus one merged field)
    vox = _merge_runs(outs, names, empty, keep_lin=conservative, dims=grid.dims, consume=True)
    outs = None
    vox["coverage"], vox["occupancy"] = _unpack_coverage(vox.pop("covocc"))
    names = ("coords", "sggx", "coverage", "occupancy", "vox_samples", "lin") + (("vmat",) if mp else ())
    n_samples_total = int(vox["vox_samples"].sum(dtype=np.int64))
    n_added = 0
    if conservative:
        tc = time.perf_counter()
        for k in kinds:
            extra_vox = k.conservative(ctx, vox["coords"])
            if (r_lo, r_hi) != (0, n_blocks):  # a shard keeps the added voxels of its own blocks
                vb = extra_vox["coords"].astype(np.int64) // grid.V
                vk = vb[:, 0] + NBX * (vb[:, 1] + NBY * vb[:, 2])
                rk = np.searchsorted(keys.astype(np.int64), vk)
                inside = (rk >= r_lo) & (rk < r_hi)
                extra_vox = {nm_: a[inside] for nm_, a in extra_vox.items()}
            n_add = len(extra_vox["coords"])
            n_added += n_add
            run = {"coords": extra_vox["coords"].astype(np.int32), "sggx": extra_vox["sggx"].astype(np.float32),
                   "coverage": extra_vox["coverage"].astype(np.float32),
                   "occupancy": extra_vox["occupancy"].astype(np.float32), "vox_samples": np.zeros(n_add, np.uint32),
                   "lin": linear_index(extra_vox["coords"], grid.dims), "vmat": extra_vox["material"].astype(np.uint32)}
            vox = _merge_runs([vox, _sort_run(run, names)], names, empty)
        timer.add_host("conservative", time.perf_counter() - tc)
        passes.append("conservative")
    vmat = vox["vmat"] if mp else np.full(len(vox["coords"]), only_material or 0, np.uint32)
    vol = SparseVolume.trusted(vox["coords"], vox["sggx"], np.clip(vox["coverage"], 0, 1) if n_added else vox["coverage"],
                               vox["vox_samples"], vox["occupancy"], vmat, voxel_size=grid.h, origin=grid.origin,
                               dims=grid.dims, orientation=vol_orientation, voxels_per_block=grid.V,
                               block_mask=block_mask, tangent_materials=[
                                   (k.mat_base, k.mat_base + k.n_materials) for k in kinds if k.orientation == "tangents"]
                               if vol_orientation == "mixed" else None)
    timer.add_host("assemble", time.perf_counter() - th)
    dev_s = timer.device_seconds()
    wall = time.perf_counter() - t_all
    busy = float(sum(v for v in dev_s.values() if v == v))
    stats = {
        "seconds": wall,
        # share of the wall time the device spent in kernels: the rest is host work the
        # device did not overlap (scene assembly, read-back waits, final sort)
        "device_busy_fraction": busy / wall if wall > 0 else 0.0,
        "device_seconds": dev_s,
        "host_seconds": dict(timer.host),
        "samples": n_samples_total,
        # the gather's unit: one sample, or a run of one triangle's samples in one voxel
        "records": n_records_total,
        # multi-sample records that found no mask slot and were split into inline records
        "mask_overflow": int(getattr(ctx, "mask_overflow", 0)),
        "fit_layout": "+".join(sorted(fit_layouts)),
        "list_overflow": int(getattr(ctx, "list_overflow", 0)),
        # samples whose orientations went to orientation lists (a normal map's; an entry whose
        # samples share one orientation is a plain record instead)
        "list_samples": int(getattr(ctx, "list_samples", 0)),
        # curve batches emitted again because their moment records outgrew the payload slots
        "payload_retries": int(getattr(ctx, "payload_retries", 0)),
        "masks": int(getattr(ctx, "masks", 0)),
        "candidates": int(per_block[r_lo:r_hi].sum()),
        "block_range": [r_lo, r_hi],
        "voxels": int(len(vox["coords"])),
        "nodes": {k.name: {"input": int(k.n_input), "after_split": int(k.m)} for k in kinds},
        "triangles": int(sum(k.n_input for k in kinds if isinstance(k, MeshNodes))),
        "triangles_after_split": int(sum(k.m for k in kinds if isinstance(k, MeshNodes))),
        "skipped_degenerate": skipped, "skipped_by_kind": skipped_by_kind,
        "conservative_added": n_added,
        "blocks": n_blocks,
        "batches": len(batches),
        "peak_device_bytes": int(pool.peak),
        # buffers this call took from the cache a previous one left (bytes)
        "reused_device_bytes": int(pool.reused),
        "memory_budget": int(memory_budget),
        "passes": passes,
        "orientation_by_kind": {k.name: k.orientation for k in kinds},
        # fixed subdivisions: the divisor of every curve sample's weight (fixed_weight_divisor)
        "curve_weight_divisor": float(max([getattr(k, "weight_divisor", 1.0) for k in kinds] or [1.0])),
        "device": dev.name.strip(),
    }
    pool.release()
    vol.stats = stats
    return vol


#: Device buffers of the batch loop (records, their sort, per-voxel results), freed before the merge.
_BATCH_BUFFERS = frozenset((
    "skey", "aux", "orient", "mat", "mref", "masks", "moms", "olist", "s_aux", "s_orient", "s_mat", "s_mref", "hist",
    "vox_bin", "vox_start", "vox_count", "brick_flag", "brick_rank", "brick_list", "n_vox", "n_samp", "vox_off",
    "samp_off", "covocc", "sggx", "vox_samples", "lin", "vmat", "vox_order", "out_sggx", "out_covocc",
    "out_vox_samples", "out_lin", "out_vmat",
    "emit_counters", "cv_counters", "block_org"))


def _reserve_batch_buffers(pool, n_slots, room, BV, NBB, mp, fields, outs):
    """Size the buffers that follow a batch's records (at most ``n_slots``), voxels and
    bricks (``room``: :meth:`_MemoryPlan.largest` over the batches),
    the results (``fields``; with ``outs`` their read-back copies too) and the masks, before
    the first batch: no later batch replaces them (a replaced buffer holds its old and new
    memory at once, and is fresh memory: on a CPU device a page fault a page; flat fabric
    32 x 64: 0.8 GB of replaced buffers). The memory plan counts these bytes, so they stay
    within the budget; on a CPU device pages a batch does not write are never touched."""
    rv, rb = room["vox"], room["bricks"]
    for nm_ in ("s_aux", "s_orient", "s_mref") + (("s_mat",) if mp else ()):
        pool.get(nm_, 4 * n_slots)
    for nm_ in ("vox_bin", "vox_start", "vox_count", "vox_order"):
        pool.get(nm_, 4 * rv)
    for nm_, dt, w in fields:  # the results, and the read-back's device copies of them
        for name in (nm_, "out_" + nm_) if outs else (nm_,):
            pool.get(name, np.dtype(dt).itemsize * w * rv)
    for nm_ in ("n_vox", "n_samp", "vox_off", "samp_off", "brick_list"):
        pool.get(nm_, 4 * rb)
    pool.get("hist", 4 * BV * rb)
    pool.get("masks", 64 * room["masks"])
    if room.get("moms"):
        pool.get("moms", 24 * room["moms"])
    if room.get("chunks"):  # the curve emitter's chunk lists (CurveNodes.emit)
        for nm_ in ("cv_chunk_node", "cv_chunk_j0", "cv_chunk_lb"):
            pool.get(nm_, 4 * room["chunks"])
    for nm_ in ("brick_flag", "brick_rank"):
        pool.get(nm_, 4 * NBB * room["blocks"])
    pool.get("block_org", 12 * room["blocks"])


def _check_subdivisions(subdivisions):
    _check(subdivisions is None or (isinstance(subdivisions, (int, np.integer)) and not isinstance(subdivisions, bool)
                                    and 1 <= subdivisions <= 65535),
           "subdivisions must be None or an integer in 1..65535, got %r" % (subdivisions,))


def default_memory_budget(dev):
    """Batch memory when none is given: a quarter of the device's memory, at most 8
    max-allocation units."""
    return int(min(dev.global_mem_size // 4, 8 * dev.max_mem_alloc_size))


class _MemoryPlan:
    """The device bytes of the batches, from above, for planning them within the budget.

    A block's bytes (``cost``): its candidates' record slots (with the emitters' padding)
    and sorted records (at most one a slot), and, for triangles and curves, the voxels and
    bricks its nodes' samples can land in (``plan_bounds``: :meth:`MeshNodes.plan_bounds`,
    :meth:`CurveNodes.plan_bounds`; at most the block's V^3 voxels and its bricks), the
    mask slots they are given (a curve's moment records: a mask and six sums each), and a
    mesh's per-triangle emission arrays; a kind without bounds keeps a share a candidate
    (its ``bytes_per_sample`` + 8 for voxels and histogram). ``reserve(batches)``: the batch buffers' bytes when each
    is as large as the largest batch needs (they are kept from batch to batch; :meth:`largest`);
    ``batch_bytes``: a batch's fixed part (counters, the least mask slots, padding)."""

    def __init__(self, kinds, grid, node_n, node_list, block_off, per_block, bcount, mp, lists, zero_copy, tri_chunk):
        from . import _ext
        nb = len(per_block)
        NBB, BV = _nbb(grid.V), _bv(grid.V)
        self.rec_bytes = (_BYTES_PER_CANDIDATE + (4 if mp else 0) + (4 * _LIST_WORDS if lists else 0)  # slots
                          + 12 + (4 if mp else 0))  # s_aux, s_orient, s_mref (+ s_mat)
        self.vox_bytes = 16 + (40 + (4 if mp else 0)) * (1 if zero_copy else 2)  # bins, order; results (+ copies)
        self.brick_bytes = 4 * BV + 20  # histogram, totals, offsets, list
        self.block_bytes = 8 * NBB + 12  # brick flags and ranks, origin
        self.pair_bytes = 20  # the emitter's per-triangle selections
        self.batch_bytes = 4096 + 64 * 1024 + 48 * len(kinds) * self.rec_bytes + 4096
        z = lambda: np.zeros(nb, np.int64)
        self.slots, self.vox, self.bricks, self.masks, self.moms, self.soft = z(), z(), z(), z(), z(), z()
        self.chunks = z()  # the curve emitter's chunk lists (node, first sample, block: 12 bytes a chunk)
        for k in kinds:
            if len(kinds) == 1:
                cand = per_block
            else:
                sub = np.zeros(len(node_n), np.uint32)
                sub[k.base:k.base + k.m] = node_n[k.base:k.base + k.m]
                cand = z()
                _ext.block_samples(node_list, block_off, sub, cand)
            self.slots += cand + 16 * (-(-cand // tri_chunk)) if isinstance(k, MeshNodes) else cand
            if hasattr(k, "plan_bounds"):  # triangles and curves: voxels, bricks, payloads from above
                sums = []
                for arr in k.plan_bounds(grid):
                    if len(kinds) == 1:
                        full = arr
                    else:
                        full = np.zeros(len(node_n), np.uint32)
                        full[k.base:k.base + k.m] = arr
                    out = z()
                    _ext.block_samples(node_list, block_off, np.ascontiguousarray(full, np.uint32), out)
                    sums.append(out)
                vox = np.minimum(np.minimum(sums[0], cand), grid.V ** 3)
                self.vox += vox
                self.bricks += np.minimum(np.minimum(sums[1], vox), NBB)
                self.masks += sums[2]
                if getattr(k, "moments", False):  # a node's chunks of _EMIT_CHUNK: <= its samples / 64 + 1
                    self.chunks += -(-cand // _EMIT_CHUNK) + np.asarray(bcount, np.int64)
            else:
                self.soft += cand * max(0, k.bytes_per_sample + 8 - 12)
        if any(getattr(k, "moments", False) for k in kinds):  # six sums a slot too (moms, indexed as masks)
            self.moms = self.masks.copy()
        self.pairs = np.asarray(bcount, np.int64)
        self.cost = (self.slots * self.rec_bytes + self.vox * self.vox_bytes + self.bricks * self.brick_bytes
                     + 64 * self.masks + 24 * self.moms + 12 * self.chunks + self.pairs * self.pair_bytes
                     + self.block_bytes + self.soft)
        self._pre = {nm_: np.concatenate([[0], np.cumsum(getattr(self, nm_))])
                     for nm_ in ("slots", "vox", "bricks", "masks", "moms", "chunks", "pairs", "soft")}

    def largest(self, batches):
        """The bounds of a batch of blocks b0..b1-1 ({slots, vox, bricks, masks, moms, chunks,
        pairs, soft, blocks}), each the largest over ``batches`` (a non-empty list of (b0, b1))."""
        b = np.asarray(batches, np.int64)
        out = {nm_: int((p[b[:, 1]] - p[b[:, 0]]).max()) for nm_, p in self._pre.items()}
        out["blocks"] = int((b[:, 1] - b[:, 0]).max())
        out["masks"] += 1024
        if out["moms"]:
            out["moms"] = out["masks"]
        return out

    def reserve(self, batches):
        """Device bytes of the batch buffers sized for the largest of ``batches``, each buffer apart."""
        if not batches:
            return 0
        m = self.largest(batches)
        return (m["slots"] * self.rec_bytes + m["vox"] * self.vox_bytes + m["bricks"] * self.brick_bytes
                + 64 * m["masks"] + 24 * m["moms"] + 12 * m["chunks"] + m["pairs"] * self.pair_bytes
                + m["blocks"] * self.block_bytes + m["soft"] + self.batch_bytes)


#: device bytes a conservative pass needs beside the scene's own at the least (per-triangle
#: counts, offsets and selection, and a chunk of overlaps): see _conservative
_CONSERVATIVE_CHUNK_MIN = 1 << 18


def _conservative_least(mesh_kinds):
    return sum(12 * k.m for k in mesh_kinds) + _CONSERVATIVE_CHUNK_MIN if mesh_kinds else 0


def _plan_batches(per_block, row_start, cand_max, max_blocks, r_lo, r_hi):
    """Consecutive rank ranges of blocks, each within ``cand_max`` samples and ``max_blocks``.

    A batch that must end ends, where it can, before the last row of blocks it began, so
    that batches hold whole rows: the voxels of one grid row then come from one batch and
    the final merge (:func:`_merge_runs`) copies whole rows."""
    batches = []
    start, acc, last_row = r_lo, 0, None
    for b in range(r_lo, r_hi):
        need = int(per_block[b])
        if b > start and (acc + need > cand_max or b - start >= max_blocks):
            cut = last_row if (last_row is not None and last_row > start) else b
            batches.append((start, cut))
            start, acc, last_row = cut, int(per_block[cut:b].sum()), None
            if b > start and (acc + need > cand_max or b - start >= max_blocks):
                batches.append((start, b))
                start, acc = b, 0
        if row_start[b]:
            last_row = b
        acc += need
    if r_hi > r_lo:
        batches.append((start, r_hi))
    return batches


def _split_last(batches, per_block, row_start):
    """The last of several batches cut in two at a row of blocks near its middle samples:
    every batch's read-back travels while the device runs the next one, except the last's,
    which (with its fit and coverage) the host waits for before the final merge; half a
    batch there halves that wait."""
    if len(batches) < 2:
        return batches
    b0, b1 = batches[-1]
    c = np.cumsum(per_block[b0:b1], dtype=np.int64)
    rows = np.flatnonzero(row_start[b0 + 1:b1]) + b0 + 1  # blocks that start a row, inside the batch
    if not len(rows):
        return batches
    cut = int(rows[np.argmin(np.abs(c[rows - b0 - 1] - c[-1] // 2))])
    return batches[:-1] + [(b0, cut), (cut, b1)]


def _nbb(V):
    bs = min(8, V)
    return (V // bs) ** 3


def _bv(V):
    bs = min(8, V)
    return bs ** 3


class _Mapped:
    """A batch field the device wrote into host memory (a USE_HOST_PTR buffer) and its map
    event: ``wait()`` waits for the map, copies only if the map is not the host array
    itself (on PoCL it is) and unmaps and releases the buffer."""

    def __init__(self, host, mapped, buf, event, queue):
        self.host, self.mapped, self.buf, self.event, self.queue = host, mapped, buf, event, queue

    def wait(self):
        self.event.wait()
        if self.mapped.ctypes.data != self.host.ctypes.data:
            self.host[...] = self.mapped
        self.mapped.base.release(self.queue)
        self.buf.release()
        self.mapped = self.buf = None


def _finish(batch_out):
    """Wait for a batch's read-back (already sorted by linear index on the device)."""
    res = {}
    for nm_, (host, w, ev) in batch_out.items():
        if ev is not None:
            ev.wait()
        res[nm_] = host.reshape(-1, w) if w > 1 else host
    return res


#: the batches' read-back: None writes the sorted voxels straight into host arrays on a CPU
#: device (USE_HOST_PTR) and copies them from device buffers on a GPU; True / False force one
ZERO_COPY = None

#: curve chunks a work-item of curve_emit.cl takes (one slot reservation for their records):
#: None picks 8 on a CPU device (whose threads contend for the counters' cache line: 10%
#: of emit_curve in a profile at one a work-item) and 1 elsewhere; an int forces it (the same
#: records)
CURVE_ITEMS = None

#: voxel_fit8_cov (fit.cl): where the fit runs eight voxels a work-item, it does the coverage
#: stage too, reading each record and its payloads once (flat fabric 32 x 64: fit 2.2 +
#: coverage 1.1 s, mostly the random reads of moment and mask payloads); False keeps
#: voxel_coverage apart (the same bits)
FUSE_COVERAGE = None

#: software prefetches in the random gathers (fit.cl's payloads, coverage.cl voxel_permute's
#: rows): None turns them on for CPU devices (flat fabric 32 x 64: fit
#: 2.6 -> 2.3 s, permute 0.9 -> 0.6 s), True / False force them (the same bits)
PREFETCH = None

#: voxels a work-item of voxel_fit8 (fit.cl PV_FIT8_WINDOW, a multiple of 8): it fits them
#: eight at a time in order of their record counts, so the eight lanes of a step have like
#: counts (8: consecutive voxels, as they come); the same bits for any window
FIT8_WINDOW = 64

#: orientation-list records (emit.cl PV_LIST_RECORDS) for a normal-mapped mesh: a chunk's
#: samples of one voxel and triangle become one record whose orientations are listed apart
#: (one a sample), where each distinct orientation was a record of its own; None / True: on
#: with a normal map, False: off (the same bits)
LIST_RECORDS = None

#: a normal map whose values are all k / 255 (8-bit images) goes to the device as packed
#: bytes, 4 bytes a texel instead of 12 (emit.cl PV_MAP_U8: one load a bilinear tap
#: instead of three, decoded to the same floats); None / True: on where it applies,
#: False: float texels (the same bits)
PACKED_MAPS = None

#: False: a normal-mapped mesh's samples skip the map's lookup and keep their triangle's
#: orientation, through the same orientation lists (emit.cl PV_MAP_NO_LOOKUP; lists of one
#: orientation stay lists, PV_LIST_UNIFORM_AS_LISTS, where the map's become records). Not a
#: setting: the volume is then the flat-shaded one; benchmarks/bench_map_cost.py uses it
#: to price the lookup apart from the lists, and a test checks that those lists give the
#: flat-shaded volume's bits.
MAP_LOOKUP = True

#: k > 1: a step of eight samples of one triangle takes the previous step's words, lane for
#: lane, where that step was the same triangle's, for up to k - 1 steps after a lookup
#: (emit.cl PV_MAP_REUSE; steps that straddle two triangles look every lane up): about 1 / k
#: of the lookups, still a listed word a sample. Not a setting (new bits; the CPU layout
#: only): benchmarks/bench_map_rate.py --reuse prices "fewer orientation lookups than
#: positions" with it.
MAP_REUSE = 1

#: conservative runs: mark the sampled voxels' bitmap from each batch's voxels on the
#: device as its fit ends and start overlap_missed before the host merges the batches
#: (None / True); False marks from the merged coordinates afterwards (the same volume)
EARLY_MARKS = None

#: olist words a candidate sample (the emitters' room for orientation lists; 0 sends every
#: list to the inline fallback, which tests use)
_LIST_WORDS = 1

#: the leaf fit's layout: None picks by device and batch (on a CPU device clkernels/fit.cl
#: voxel_fit8, eight voxels a work-item in float8, for batches of at most 8 records a voxel
#: on average, and voxel_fit_terms, a voxel's terms eight at a time, for the others and for
#: orientation lists in scenes without curves; else voxel_fit, one voxel a work-item);
#: True / False / "terms" force one (the same bits)
FIT_EIGHT = None


def _fit_eight_a_work_item(dev, n_records, n_vox, terms=False, lists=False):
    """The leaf fit's layout: True for voxel_fit8, "terms" for voxel_fit_terms, False for
    voxel_fit. voxel_fit8's lanes step through their voxels' records together, so a lane
    with few waits for the one with most: worth it where voxels hold few records (fibers:
    1.6 a voxel, flat fabric 32 x 64 fit 4.8 -> 2.9 s), not where every sample is its own
    record (the normal-mapped helmet at 256, ~80 a voxel: 0.30 -> 0.49 s), nor where
    orientation lists (``lists``) hold many terms a record; there, in a scene without
    moment records (``terms``), voxel_fit_terms adds a voxel's terms eight at a time."""
    if FIT_EIGHT is not None:
        if FIT_EIGHT == "terms":
            _check(terms, "FIT_EIGHT='terms' needs a scene without moment records (no curves)")
        return FIT_EIGHT if FIT_EIGHT == "terms" else bool(FIT_EIGHT)
    if not _is_cpu(dev):
        return False
    if terms and (lists or n_records > 8 * n_vox):
        return "terms"
    return n_records <= 8 * n_vox


def _is_cpu(dev):
    """A CPU device (PoCL's): it runs a work-group as a loop over its work-items, which it
    does not vectorize, so the kernels' vector-typed layouts (emit.cl pv_emit_chunk, fit.cl
    voxel_fit8) pay there; GPUs keep a work-item a sample or a voxel."""
    import pyopencl as cl
    return bool(dev.type & cl.device_type.CPU)


def _unpack_coverage(covocc):
    """Per-axis coverage (n, 3) and occupancy (n,) float32 from coverage.cl's packed counts
    (columns of 64 along x, y, z in 7 bits each, occupied cells of 512 in 10): k / 64 and
    k / 512, the kernel's former float32 results bit for bit."""
    from . import _ext
    cov = np.empty((len(covocc), 3), np.float32)
    occ = np.empty(len(covocc), np.float32)
    _ext.unpack_coverage(np.ascontiguousarray(covocc, np.uint32), cov, occ, _MERGE_THREADS)
    return cov, occ


def _order_start(pool, n_vox, X):
    """Read a batch's linear indices back and start sorting them on a host thread
    (bindings/merge.c ``order_by_lin``: a counting sort on the grid rows, ``X`` voxels a row;
    ``np.argsort`` where the rows are too sparse). Returns the handle _permute_on_device
    takes: None when the voxels are in order already."""
    import threading
    from . import _ext
    if n_vox < 2:
        return None
    # read without waiting: the host goes on to the next batch while the device fits this one
    lin, ev = pool.download("lin", np.int64, n_vox, blocking=False)
    out = {}

    def work():
        try:
            ev.wait()
            if np.all(lin[1:] > lin[:-1]):
                out["order"] = None  # in order already
                return
            order = np.empty(n_vox, np.uint32)
            if not _ext.order_by_lin(lin, int(X), order):
                order = np.argsort(lin).astype(np.uint32)
            out["order"] = order
        except BaseException as exc:  # raised again by the join
            out["error"] = exc

    t = threading.Thread(target=work, name="pyvox-order", daemon=True)
    t.start()
    out["thread"] = t
    return out


def _permute_on_device(pool, K, timer, n_vox, fields, sort, wait_for=(), dst=None):
    """The batch's voxels sorted by linear index into buffers ``"out_" + field`` (device
    gather ``dst_f[i] = src_f[order[i]]``, ``order`` from the :func:`_order_start` handle
    ``sort``; a plain copy when it is None), after the events ``wait_for`` (the reads of the
    previous batch's copies), or into the buffers ``dst`` (field name to buffer). Returns
    the event the batch's read-backs wait for."""
    cl = pool._cl
    if dst is None:
        dst = {nm_: pool.get("out_" + nm_, np.dtype(dt).itemsize * w * n_vox) for nm_, dt, w in fields}
    if sort is not None:
        sort["thread"].join()
        if "error" in sort:
            raise sort["error"]
        if sort["order"] is None:
            sort = None
    if sort is None:
        evs = [cl.enqueue_copy(pool.queue, dst[nm_], pool.get(nm_, np.dtype(dt).itemsize * w * n_vox),
                               byte_count=max(4, np.dtype(dt).itemsize * w * n_vox), wait_for=list(wait_for) or None)
               for nm_, dt, w in fields]
        return cl.enqueue_marker(pool.queue, wait_for=evs)
    args = []
    for nm_, dt, w in fields:
        words = (np.dtype(dt).itemsize // 4) * w
        args.append((pool.get(nm_, 4 * words * n_vox), words, dst[nm_], 0))
    while len(args) < 7:
        args.append((None, 0, None, 0))
    pool.upload("vox_order", sort["order"])
    flat = []
    for src, w, d, off in args:
        flat += [src, _U32(w), d, _U32(off)]
    ev = K("coverage", "voxel_permute")(pool.queue, *_launch(n_vox), _U32(n_vox), pool.get("vox_order", 4 * n_vox), *flat,
                                        wait_for=list(wait_for) or None)
    timer.ev("coverage", ev)
    return ev


def _sort_run(run, names):
    lin = run["lin"]
    if len(lin) > 1 and np.any(lin[1:] <= lin[:-1]):
        order = np.argsort(lin)
        run = {nm_: np.take(run[nm_], order, axis=0) for nm_ in names}
    return run


#: threads of the host merge (bindings/merge.c cuts the keys into parts; the result does not
#: depend on their number). The merge writes fresh memory, mostly page faults, which threads
#: take in parallel.
_MERGE_THREADS = HOST_THREADS


def _merge_runs(runs, names, empty, keep_lin=True, dims=None, consume=False):
    """One voxel set from runs each sorted by ``lin`` (unique keys across runs): runs that
    follow each other are joined; interleaved ones are merged in C (bindings/merge.c), a
    block of consecutive voxels of one run at a time. ``keep_lin=False``: the merged keys
    are not written (``lin`` absent from the result; 8 of a voxel's 68 bytes). ``dims``
    (X, Y, Z): the runs carry no ``coords``; the merge writes them from the keys (12 bytes
    a voxel the device does not send back). ``consume``: interleaved runs are merged a
    field at a time and each run's field dropped once merged, so the peak is the runs plus
    one merged field, not twice the voxels."""
    from . import _ext
    runs = [r for r in runs if len(r["lin"])]
    out_names = tuple(names) + (("coords",) if dims is not None and "coords" not in names else ())
    if not runs:
        return {nm_: empty[nm_] for nm_ in out_names}
    lins = [r["lin"] for r in runs]
    ordered = all(lins[i][-1] < lins[i + 1][0] for i in range(len(lins) - 1))
    if ordered:
        out = runs[0] if len(runs) == 1 else \
            {nm_: np.concatenate([r.pop(nm_) if consume else r[nm_] for r in runs]) for nm_ in names
             if keep_lin or nm_ != "lin"}
        if dims is not None:
            out = dict(out)
            out["coords"] = np.empty((sum(len(x) for x in lins), 3), np.int32)
            _ext.merge_runs([np.ascontiguousarray(x, np.int64) for x in lins], [[] for _ in runs], None, [],
                            out["coords"], int(dims[0]), int(dims[1]), _MERGE_THREADS)
        return out
    n = sum(len(x) for x in lins)
    fields = [nm_ for nm_ in names if nm_ != "lin"]
    out = {nm_: np.empty((n,) + runs[0][nm_].shape[1:], runs[0][nm_].dtype) for nm_ in fields}
    if keep_lin:
        out["lin"] = np.empty(n, np.int64)
    if dims is not None:
        out["coords"] = np.empty((n, 3), np.int32)
    # one C merge of every field, or (consume) one a field, each run's field dropped once
    # merged; the keys and coords go with the first
    keys = [np.ascontiguousarray(x, np.int64) for x in lins]
    for i, group in enumerate(([[nm_] for nm_ in fields] if consume else []) or [fields]):
        first = i == 0
        _ext.merge_runs(keys, [[np.ascontiguousarray(r.pop(nm_) if consume else r[nm_], out[nm_].dtype) for nm_ in group]
                               for r in runs],
                        out["lin"] if keep_lin and first else None, [out[nm_] for nm_ in group],
                        *((out["coords"], int(dims[0]), int(dims[1])) if dims is not None and first else (None, 1, 1)),
                        _MERGE_THREADS)
    return out


#: the conservative pass marks the sampled voxels in a bitmap over the valid blocks (an
#: eighth of a byte a block voxel) so the overlap kernels list only the voxels sampling
#: missed, when the bitmap takes at most this share of the memory budget; else every
#: overlapping voxel comes back and the host tells them apart (the same voxels)
CONSERVATIVE_BITMAP_SHARE = 0.25


_BORDERLINE = 0x40000000  # conservative.cl PV_BORDERLINE: a pair within the float32 test's bound


def _exact_overlap(t, cells):
    """float64 separating-axis test (Akenine-Moller) of triangles ``t`` (k, 3, 3) in grid
    space against the closed voxels ``cells`` (k, 3) int: (k,) bool. The pipeline's own
    (the reference, pyvox/reference/voxelize.py tri_box_overlap, is the oracle it is
    tested against, as the kernels are)."""
    v = np.asarray(t, np.float64) - (np.asarray(cells, np.float64) + 0.5)[:, None, :]
    e = np.roll(v, -1, axis=1) - v  # v1 - v0, v2 - v1, v0 - v2
    eye = np.eye(3)
    axes = np.concatenate([np.broadcast_to(eye, (len(v), 3, 3)), np.cross(e[:, 0], e[:, 1])[:, None, :],
                           np.cross(eye[None, :, None, :], e[:, None, :, :]).reshape(len(v), 9, 3)], axis=1)
    p = np.einsum("kvi,kai->kav", v, axes)  # (k, 13 axes, 3 corners)
    r = 0.5 * np.abs(axes).sum(axis=2)
    return ~((p.min(axis=2) > r) | (p.max(axis=2) < -r)).any(axis=1)


def _decide_borderline(tri, pt, pv, border):
    """Which (triangle, voxel) pairs of the conservative kernels to keep: the sure ones, and
    of the ``border`` ones those the float64 triangles ``tri`` meet (None: keep all)."""
    if not border.any():
        return None
    keep = ~border
    keep[border] = _exact_overlap(tri[pt[border].astype(np.int64)], pv[border])
    return keep


def _bitmap_args(pool, grid, blocks_hash, extra=None):
    """The sampled-voxel bitmap of the conservative pass (a bit a voxel of the valid
    blocks), zeroed, and the hash-set arguments its kernels take; (None, None) when there
    is no hash set or the bitmap would take more than ``CONSERVATIVE_BITMAP_SHARE`` of the
    memory budget, or (``extra`` bytes given) it and ``extra`` would not fit in what the budget
    has left (the host then filters the overlap set instead)."""
    if blocks_hash is None:
        return None, None
    table, slot_rank, cap_mask, n_blocks, budget = blocks_hash
    nbytes = n_blocks * grid.V ** 3 // 8
    if nbytes > CONSERVATIVE_BITMAP_SHARE * budget or nbytes // 4 >= 2**32 - 1:  # uint32 word indices
        return None, None
    if extra is not None and pool.current + nbytes + extra > budget:
        return None, None
    NBX, NBY = (int(x) for x in grid.nb[:2])
    return pool.zeros("ov_bits", max(4, nbytes)), (table, slot_rank, _U32(cap_mask), _U32(NBX), _U32(NBY))


def _missed_start(queue, K, pool, b_tri, m, grid, hash_args, bits, cap, timer):
    """Enqueue overlap_missed: the (triangle, voxel) pairs of the exact overlap set whose
    voxel the bitmap does not hold, room for ``cap``; returns ``cap``."""
    D = tuple(np.int32(x) for x in grid.dims)
    pool.zeros("ov_counter", 4)
    timer.ev("conservative", K("conservative", "overlap_missed")(
        queue, *_launch(m), _U32(m), b_tri, pool.get("tri_n", 4 * m), *D, *hash_args, bits, _U32(cap),
        pool.get("ov_counter", 4), pool.get("ov_pairs", 16 * cap)))
    return cap


def _cut_runs(bounds, room, most=None):
    """Consecutive runs (a, b) of the items whose cumulative sizes are ``bounds`` ((n + 1,),
    from 0), each within ``room`` (at least one item) and at most ``most`` items."""
    n, runs, a = len(bounds) - 1, [], 0
    while a < n:
        b = int(np.searchsorted(bounds, bounds[a] + room, side="right")) - 1
        b = max(a + 1, min(n, b, a + most if most else n))
        runs.append((a, b))
        a = b
    return runs


def _missed_cap(n_sampled):
    return max(1 << 16, n_sampled // 4)


def _conservative(queue, K, pool, b_tri, tri, m, grid, sampled, tri_mat, timer, blocks_hash=None, started=None,
                  dirs=None):
    """Voxels the exact overlap test finds and sampling missed, with L3 coverage from the
    cells each overlapping triangle touches and a lobe fitted to those triangles' normals
    (or to ``dirs``, (m, 3) unit directions a triangle: its tangents).
    Their sample count is 0 (no samples landed there). ``blocks_hash``: (table buffer,
    slot_rank buffer, cap_mask, n_blocks, memory budget) of the vertex map, for the
    device-side bitmap of the sampled voxels. ``started``: (bitmap, hash arguments, cap)
    where the pipeline marked the batches' voxels and enqueued overlap_missed already
    (``EARLY_MARKS``)."""
    U = _U32
    D = tuple(np.int32(x) for x in grid.dims)
    bits = hash_args = None
    if started is not None:
        bits, hash_args, cap = started
    elif len(sampled):
        bits, hash_args = _bitmap_args(pool, grid, blocks_hash, extra=12 * len(sampled) + 16 * _missed_cap(len(sampled)))
        if bits is not None:
            n_s = len(sampled)
            timer.ev("conservative", K("conservative", "mark_voxels")(
                queue, *_launch(n_s), U(n_s), pool.adopt("ov_coords", np.ascontiguousarray(sampled, np.int32)),
                *hash_args, bits))
            cap = _missed_start(queue, K, pool, b_tri, m, grid, hash_args, bits, _missed_cap(n_s), timer)
    budget = blocks_hash[4] if blocks_hash is not None else pool.limit
    budget = budget if budget is not None else 2**62
    if bits is not None:  # one pass: the pairs whose voxel sampling missed, appended
        while True:
            n_p = int(pool.download("ov_counter", np.uint32, 1)[0][0])
            if n_p <= cap:
                break
            pool.free("ov_pairs")  # room for all, where the budget has it (else the host filters below)
            if pool.current + 16 * n_p + 4096 > budget:
                break
            cap = _missed_start(queue, K, pool, b_tri, m, grid, hash_args, bits, n_p, timer)
        if n_p > cap:
            pool.free("ov_bits", "ov_coords", "ov_pairs", "ov_counter")
            bits = None
    if bits is not None:
        pairs = pool.download("ov_pairs", np.int32, 4 * n_p)[0].reshape(-1, 4)
        pool.free("ov_bits", "ov_coords", "ov_pairs", "ov_counter")
        pt, pv = (pairs[:, 0] & ~_BORDERLINE).astype(np.uint32), np.ascontiguousarray(pairs[:, 1:])
        keep = _decide_borderline(tri, pt, pv, (pairs[:, 0] & _BORDERLINE) != 0)
        if keep is not None:
            pt, pv = pt[keep], pv[keep]
        pk = linear_index(pv, grid.dims)
    else:  # every overlapping voxel, counted then written; the host drops the sampled ones
        cnt_buf = pool.get("ov_count", 4 * m)
        timer.ev("conservative", K("conservative", "overlap_voxels")(
            queue, *_launch(m), U(m), np.int32(0), b_tri, pool.get("tri_n", 4 * m), *D, cnt_buf, None, None))
        counts, _ = pool.download("ov_count", np.uint32, m)
        P = int(counts.sum(dtype=np.int64))
        _check(P < 2**32 - 1, "too many (triangle, voxel) overlaps: %d" % P)
        tri_n, _ = pool.download("tri_n", np.uint32, m)
        have = np.sort(linear_index(sampled, grid.dims))
        # the triangles in runs whose overlaps fit what the budget leaves (one run: all of them);
        # a run's triangles keep their sample counts, the others read 0 (overlap_voxels skips them)
        room = max(12, budget - pool.current - 8 * m - 4096) // 12
        cum = np.concatenate([[0], np.cumsum(counts, dtype=np.int64)])
        runs = _cut_runs(cum, room)
        out_pt, out_pv, out_pk = [], [], []
        pool.get("ov_vox", 12 * max(1, max(int(cum[b] - cum[a]) for a, b in runs)))
        for a, b in runs:
            Pr = int(cum[b] - cum[a])
            if not Pr:
                continue
            sel_n = tri_n if (a, b) == (0, m) else np.where((np.arange(m) >= a) & (np.arange(m) < b), tri_n, 0).astype(np.uint32)
            off = np.zeros(m, np.uint32)
            off[a:b] = (cum[a:b] - cum[a]).astype(np.uint32)
            pool.upload("ov_off", off)
            timer.ev("conservative", K("conservative", "overlap_voxels")(
                queue, *_launch(m), U(m), np.int32(1), b_tri, pool.upload("ov_n", sel_n), *D, cnt_buf,
                pool.get("ov_off", 4 * m), pool.get("ov_vox", 12 * Pr)))
            vox, _ = pool.download("ov_vox", np.int32, 3 * Pr)
            vox = vox.reshape(-1, 3)
            pt_all = np.repeat(np.arange(a, b, dtype=np.uint32), counts[a:b])
            border = (vox[:, 0] & _BORDERLINE) != 0
            vox[:, 0] &= ~_BORDERLINE
            keep = _decide_borderline(tri, pt_all, vox, border)
            if keep is not None:
                pt_all, vox = pt_all[keep], vox[keep]
            keys = linear_index(vox, grid.dims)
            pos = np.searchsorted(have, keys)
            missed = (pos >= len(have)) | (have[np.minimum(pos, len(have) - 1)] != keys) if len(have) else np.ones(len(keys), bool)
            out_pt.append(pt_all[missed])
            out_pv.append(vox[missed])
            out_pk.append(keys[missed])
        pool.free("ov_vox", "ov_off", "ov_n", "ov_count")
        pt = np.concatenate(out_pt) if out_pt else np.zeros(0, np.uint32)
        pv = np.concatenate(out_pv) if out_pv else np.zeros((0, 3), np.int32)
        pk = np.concatenate(out_pk) if out_pk else np.zeros(0, np.int64)
    empty = {"coords": np.zeros((0, 3), np.int32), "sggx": np.zeros((0, 6), np.float32),
             "coverage": np.zeros((0, 3), np.float32), "occupancy": np.zeros(0, np.float32),
             "material": np.zeros(0, np.uint32)}
    if not len(pt):
        return empty
    o = np.lexsort((pt, pk))
    pt, pv, pk = pt[o], pv[o], pk[o]
    npair = len(pt)
    first = np.ones(npair, bool)
    first[1:] = pk[1:] != pk[:-1]
    start = np.flatnonzero(first)
    n_vox = len(start)
    t = tri[pt.astype(np.int64)]
    nrm = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]) if dirs is None else np.asarray(dirs, np.float64)[pt]
    # unit normals in float64 (a tiny triangle's float32 cross product may underflow); the
    # device ORs each voxel's pair masks into packed coverage counts and fits its lobe
    # (conservative.cl overlap_finish: pv/sggx.h pv_sggx_fit, pyvox.native.fit's function)
    ln = np.sqrt(np.einsum("ij,ij->i", nrm, nrm))
    nrm = nrm / np.where(ln > 0, ln, 1.0)[:, None]
    nrm = np.ascontiguousarray(nrm, np.float32)
    pv = np.ascontiguousarray(pv)
    # runs of whole voxels whose pairs (92 bytes each: triangle, voxel, mask, normal) and
    # voxels (32: start, lobe, coverage) fit what the budget leaves, each its share of it
    # (one run: all of them); each voxel's result depends on its own pairs only
    room = max(0, budget - pool.current - 4096)
    share = 92.0 * npair / (92.0 * npair + 32.0 * n_vox)
    pmax, vmax = max(1, int(room * share) // 92), max(1, int(room * (1 - share)) // 32 - 1)
    bounds = np.append(start, npair)
    cuts = _cut_runs(bounds, pmax, vmax)
    big_p = max(int(bounds[b1] - bounds[b0]) for b0, b1 in cuts)
    big_v = max(b1 - b0 for b0, b1 in cuts)
    for nm_, nb in (("ov_pt", 4 * big_p), ("ov_pv", 12 * big_p), ("ov_mask", 64 * big_p), ("ov_nrm", 12 * big_p),
                    ("ov_start", 4 * (big_v + 1)), ("ov_sggx", 24 * big_v), ("ov_covocc", 4 * big_v)):
        pool.get(nm_, nb)  # the largest run's, once
    S, covocc = np.empty(6 * n_vox, np.float32), np.empty(n_vox, np.uint32)
    for v0, v1 in cuts:
        p0, p1 = int(bounds[v0]), int(bounds[v1])
        np_, nv_ = p1 - p0, v1 - v0
        pool.upload("ov_pt", pt[p0:p1])
        pool.upload("ov_pv", pv[p0:p1])
        timer.ev("conservative", K("conservative", "overlap_l3")(
            queue, *_launch(np_), U(np_), b_tri, pool.get("ov_pt", 4 * np_), pool.get("ov_pv", 12 * np_),
            pool.get("ov_mask", 64 * np_)))
        pool.upload("ov_start", (bounds[v0:v1 + 1] - p0).astype(np.uint32))
        pool.upload("ov_nrm", nrm[p0:p1])
        timer.ev("conservative", K("conservative", "overlap_finish")(
            queue, *_launch(nv_), U(nv_), pool.get("ov_start", 4 * (nv_ + 1)), pool.get("ov_mask", 64 * np_),
            pool.get("ov_nrm", 12 * np_), pool.get("ov_sggx", 24 * nv_), pool.get("ov_covocc", 4 * nv_)))
        S[6 * v0:6 * v1] = pool.download("ov_sggx", np.float32, 6 * nv_)[0]
        covocc[v0:v1] = pool.download("ov_covocc", np.uint32, nv_)[0]
    pool.free("ov_pt", "ov_pv", "ov_mask", "ov_nrm", "ov_start", "ov_sggx", "ov_covocc")
    cov, occ = _unpack_coverage(covocc)  # float32, as the sampled voxels'
    mat = tri_mat[pt[start]].astype(np.uint32) if tri_mat is not None else np.zeros(n_vox, np.uint32)
    return {"coords": pv[start].astype(np.int32), "sggx": S.reshape(-1, 6), "coverage": cov, "occupancy": occ,
            "material": mat}
