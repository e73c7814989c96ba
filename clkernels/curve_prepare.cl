/* curve_prepare.cl: stages 2a/2b and 1 (paper §3.1-3.2) for Catmull-Rom curves.
 *
 * A node is one piece of a span: span s (control point indices seg[4 s .. 4 s + 3] into
 * the control points, each chunk of 8 from its origin cell: pv/curve.h), piece j of k packed as part = j | k << 16 (NULL arrays: node i
 * is span i, whole). Kernels, one work-item per span or node:
 *   curve_split        pieces per span, so no piece is longer than max_len voxels (with
 *                      fixed subdivisions too: a piece that gets none of the span's n
 *                      samples is skipped, so a long span's blocks are those along it, not
 *                      its whole box's, which were millions at 65536);
 *   curve_prepare      samples per node: n_t steps along (its share of the span's fixed
 *                      `subdivisions`, see pv_piece_first, or the piece's speed bound /
 *                      spacing, spacing = one L3 cell / rate) times
 *                      n_d cross-section points (adaptive mode only: a disc whose area
 *                      exceeds one spacing^2 is filled), packed n_t | n_d << 16;
 *   curve_block_count, curve_block_write
 *                      the L1 blocks a node can touch: the box of its piece's Bezier
 *                      controls grown by the larger end radius and `grow`. A kernel and not
 *                      host numpy: nodes reach 1.6e8 (Table 3 "hanging"), whose pair
 *                      expansion in numpy takes several int64 temporaries per pair, and
 *                      the box comes from the same float32 hull as the sample counts.
 * Pieces are at most V/2 long, so a node's box meets at most 2 blocks a side. */
#pragma OPENCL FP_CONTRACT OFF
#include <pv/curve.h>
#include <pv/grid.h>

PV_FN void pv_node_of(uint i, const __global uint *node_seg, const __global uint *node_part, uint *s, uint *part)
{
    *s = node_seg ? node_seg[i] : i;
    *part = node_part ? node_part[i] : 0x10000u;
}

__kernel void curve_split(const uint n_seg,
                          __global const float *cp,       /* (P, 3) control points from their chunk's cell */
                          __global const int *corg,       /* (P / 8, 3) the chunks' origin cells (pv/curve.h) */
                          __global const uint *seg,       /* (S, 4) control point indices */
                          const float max_len,            /* longest piece, voxels */
                          __global uint *parts)           /* (S,) pieces of each span */
{
    uint s = get_global_id(0);
    if (s >= n_seg) return;
    pv_vec3 lo, hi;
    int o[3];
    float v = pv_piece_hull(pv_load_span_at(cp, corg, seg, s, o), 0.0f, 1.0f, &lo, &hi);
    uint k = 1u;
    if (v > max_len && isfinite(v)) k = (uint)pv_fminf(ceil(v / max_len), 65535.0f);
    /* with fixed subdivisions too: the pieces bound the blocks a node's box meets */
    parts[s] = k;
}

__kernel void curve_prepare(const uint m,
                            __global const float *cp,
                            __global const int *corg,
                            __global const uint *seg,
                            __global const uint *node_seg,   /* (m,) span of each node, or NULL */
                            __global const uint *node_part,  /* (m,) j | k << 16, or NULL */
                            __global const float *radius,    /* (P,) grid units */
                            const float rate8,               /* 8 * sampling_rate: 1 / spacing */
                            const uint subdivisions,         /* fixed n_t, or 0: adaptive */
                            const uint disc_max,             /* most cross-section points */
                            __global uint *pack)             /* (m,) n_t | n_d << 16; 0 = skipped */
{
    uint i = get_global_id(0);
    if (i >= m) return;
    uint s, part;
    pv_node_of(i, node_seg, node_part, &s, &part);
    float t0, dt;
    pv_piece_range(part, &t0, &dt);
    pv_vec3 lo, hi;
    int o[3];
    float v = pv_piece_hull(pv_load_span_at(cp, corg, seg, s, o), t0, dt, &lo, &hi);
    if (!(v > 0.0f) || !isfinite(v)) { pack[i] = 0u; return; }  /* zero-length span: skipped */
    uint nt, nd = 1u;
    if (subdivisions != 0u) {
        uint j = part & 0xffffu, k = part >> 16;
        nt = pv_piece_first(j + 1u, k, subdivisions) - pv_piece_first(j, k, subdivisions);
        if (nt == 0u) { pack[i] = 0u; return; }  /* none of the span's samples: no blocks either */
    } else {
        nt = (uint)clamp(ceil(v * rate8), 1.0f, 65535.0f);
        float r = pv_fmaxf(radius[seg[4 * s + 1]], radius[seg[4 * s + 2]]);
        float area = PV_PI * r * r * (rate8 * rate8);  /* cross-section, in spacing^2 */
        if (area > 1.0f) nd = (uint)pv_fminf(ceil(area), (float)disc_max);
    }
    pack[i] = nt | (nd << 16);
}

/* Node i's piece: its control box [*a, *b] from the span's origin cell o, the box's grow *g
 * (the larger end radius + grow: the radius is linear between the end points) and its speed
 * bound (pv_piece_hull). */
PV_FN float pv_node_hull(uint i, const __global float *cp, const __global int *corg, const __global uint *seg,
                         const __global uint *node_seg, const __global uint *node_part,
                         const __global float *radius, float grow, pv_vec3 *a, pv_vec3 *b, float *g, int o[3])
{
    uint s, part;
    pv_node_of(i, node_seg, node_part, &s, &part);
    float t0, dt;
    pv_piece_range(part, &t0, &dt);
    *g = pv_fmaxf(radius[seg[4 * s + 1]], radius[seg[4 * s + 2]]) + grow;
    return pv_piece_hull(pv_load_span_at(cp, corg, seg, s, o), t0, dt, a, b);
}

/* The block range of node i's grown box; 0 when the node is skipped. The origin cell is a
 * multiple of V: a block is o / V + floor(x / V). */
PV_FN int pv_curve_blocks(uint i, const __global float *cp, const __global int *corg, const __global uint *seg,
                          const __global uint *node_seg, const __global uint *node_part,
                          const __global float *radius, const __global uint *pack,
                          uint NBX, uint NBY, uint NBZ, float grow, int *lo, int *hi)
{
    if (pack[i] == 0u) return 0;
    pv_vec3 a, b;
    float g;
    int o[3];
    pv_node_hull(i, cp, corg, seg, node_seg, node_part, radius, grow, &a, &b, &g, o);
    float inv = 1.0f / (float)PV_V;
    int nb[3] = {(int)NBX, (int)NBY, (int)NBZ};
    float mn[3] = {a.x, a.y, a.z}, mx[3] = {b.x, b.y, b.z};
    for (int k = 0; k < 3; ++k) {
        int ob = o[k] / (int)PV_V;  /* exact: o is a multiple of V */
        lo[k] = clamp(ob + (int)pv_floorf((mn[k] - g) * inv), 0, nb[k] - 1);
        hi[k] = clamp(ob + (int)pv_floorf((mx[k] + g) * inv), 0, nb[k] - 1);
    }
    return 1;
}

/* The node arguments of the kernels after curve_prepare: nodes, grid-space control points,
 * span table, node spans and pieces (or NULL), radii, and curve_prepare's sample packs. */
#define PV_NODE_ARGS const uint m, __global const float *cp, __global const int *corg, __global const uint *seg, \
    __global const uint *node_seg, __global const uint *node_part, __global const float *radius, \
    __global const uint *pack

__kernel void curve_block_count(PV_NODE_ARGS,
                                const uint NBX, const uint NBY, const uint NBZ,
                                const float grow,
                                __global uint *count,        /* (m,) blocks touched */
                                __global uint *single)       /* (m,) the block key where one, else PV_INVALID */
{
    uint i = get_global_id(0);
    if (i >= m) return;
    int lo[3], hi[3];
    if (!pv_curve_blocks(i, cp, corg, seg, node_seg, node_part, radius, pack, NBX, NBY, NBZ, grow, lo, hi)) {
        count[i] = 0u;
        single[i] = PV_INVALID;
        return;
    }
    uint k = (uint)((hi[0] - lo[0] + 1) * (hi[1] - lo[1] + 1) * (hi[2] - lo[2] + 1));
    count[i] = k;
    single[i] = k == 1u ? (uint)lo[0] + NBX * ((uint)lo[1] + NBY * (uint)lo[2]) : PV_INVALID;
}

__kernel void curve_block_write(PV_NODE_ARGS,
                                const uint NBX, const uint NBY, const uint NBZ,
                                const float grow,
                                __global const uint *offset,  /* (m,) exclusive prefix of count */
                                __global uint *pair_key,      /* (P,) block key */
                                const uint node_base,         /* global id of node 0 */
                                __global uint *pair_node)     /* (P,) node_base + i */
{
    uint i = get_global_id(0);
    if (i >= m) return;
    int lo[3], hi[3];
    if (!pv_curve_blocks(i, cp, corg, seg, node_seg, node_part, radius, pack, NBX, NBY, NBZ, grow, lo, hi)) return;
    uint o = offset[i];
    for (int z = lo[2]; z <= hi[2]; ++z)
        for (int y = lo[1]; y <= hi[1]; ++y)
            for (int x = lo[0]; x <= hi[0]; ++x) {
                pair_key[o] = (uint)x + NBX * ((uint)y + NBY * (uint)z);
                pair_node[o] = node_base + i;
                ++o;
            }
}

/* The batch plan's bounds for node i (pyvox/voxelize.py _MemoryPlan), from above: the leaf
 * voxels its samples can land in, the bricks (cells of side `brick`) of those, and the
 * moment records (payload slots) it can make.
 * A cell of side s that holds a sample meets the node's grown box (the block test's), so
 * cells <= the box's cells; and it lies within s sqrt(3) of the node's tube (its piece's
 * points within g = the larger end radius + grow of the centre line, of length <= the
 * speed bound v), so cells <= Vol(tube of radius g + s sqrt 3) / s^3 <= (pi rho^2 v +
 * 4/3 pi rho^3) / s^3 (the volume of a curve's neighbourhood; cells are disjoint). Both
 * in float32 with 1e-3 slack and rounded up, capped by the samples n (voxels), by the voxels
 * (bricks), and the payloads by n / PV_RUN_MIN (a moment record holds >= 3 of the
 * chunk's samples) and by the voxels times the node's chunks of `chunk` samples. */
PV_FN float pv_cells_bound(pv_vec3 lo, pv_vec3 hi, float g, float v, float s)
{
    float inv = 1.0f / s, box = 1.0f;
    float mn[3] = {lo.x, lo.y, lo.z}, mx[3] = {hi.x, hi.y, hi.z};
    for (int k = 0; k < 3; ++k)
        box *= pv_floorf((mx[k] + g) * inv) - pv_floorf((mn[k] - g) * inv) + 1.0f;
    float rho = (g + 1.7320508f * s) * inv, len = v * inv;
    float tube = PV_PI * rho * rho * len + 4.18879020f * rho * rho * rho;
    return ceil(pv_fminf(box, tube) * 1.001f) + 1.0f;
}

__kernel void curve_plan_bounds(PV_NODE_ARGS,
                                const float grow,
                                const float brick,       /* a brick's side in voxels */
                                const uint chunk,        /* samples a chunk (curve_emit.cl PV_CHUNK) */
                                const uint run_min,      /* samples a moment record holds at least */
                                __global uint *vox,      /* (m,) */
                                __global uint *bricks,   /* (m,) */
                                __global uint *payload)  /* (m,) */
{
    uint i = get_global_id(0);
    if (i >= m) return;
    uint p = pack[i];
    uint n = (p & 0xffffu) * (p >> 16);
    if (n == 0u) { vox[i] = bricks[i] = payload[i] = 0u; return; }
    pv_vec3 lo, hi;
    float g;
    int o[3];
    float v = pv_node_hull(i, cp, corg, seg, node_seg, node_part, radius, grow, &lo, &hi, &g, o);  /* from o: the
        bounds count cells between floors, which a shift by whole blocks keeps */
    float fv = pv_fminf(pv_cells_bound(lo, hi, g, v, 1.0f), (float)n);
    float fb = pv_fminf(pv_cells_bound(lo, hi, g, v, brick), fv);
    uint nv = (uint)fv, chunks = (n + chunk - 1u) / chunk;
    vox[i] = nv;
    bricks[i] = (uint)fb;
    payload[i] = (uint)pv_fminf((float)(n / run_min), (float)nv * (float)chunks);
}
