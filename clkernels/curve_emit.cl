/* curve_emit.cl: stage 2c (paper §3.2, Table 1): sample emission along Catmull-Rom curves.
 *
 * Work decomposition as emit.cl: one work-item per sample, one work-group per chunk of
 * PV_CHUNK consecutive samples of one node (a piece j of k of one span; the host lists
 * the chunks), so the node's data are uniform across a work-group and PoCL vectorizes the
 * work-item loop; the node's block is fixed per chunk when its grown box meets one block
 * (the common case), else looked up in the hash set per sample (the _multi kernels). Sample s of a node with n_d cross-section points is point
 * p = s mod n_d of step it = s / n_d, at the span parameter
 *     t = (j + (it + 1/2) / n_t) / k               (adaptive), or
 *     t = (first + it + 1/2) / subdivisions        (fixed: the span's samples, pv_piece_first),
 * where the tangent is T = c'(t)/|c'(t)| and the normal N is the linear blend of the end
 * points' frame normals (crimp directions or parallel transport, from the host), made
 * perpendicular to T. With n_d > 1 (a curve wider than the spacing) the point lies on the
 * cross-section disc of radius r(t) at
 *     c(t) + r sqrt((p + 1/2) / n_d) (cos_q N + sin_q B),   B = T x N,
 * (cos_q, sin_q) = disc[p + it]: a sunflower (Vogel) set whose angles are multiples of
 * the golden angle, so the offset `it` turns each step's disc by one more golden angle;
 * the host tabulates the angles, keeping trigonometry out of the bit-exact path.
 * Weight per sample, in (0, 1]: the arc length it stands for over the spacing,
 * |c'(t)| dt * 8 rate (dt the parameter step), clamped to 1, times, for disc points, the
 * disc area per point over spacing^2, clamped to 1; quantised as floor(65535 w + 1/2). A
 * voxel's moments are thus length-weighted for thin curves and volume-weighted for filled
 * ones, as triangles are area-weighted. Keys, L3 index, aux, orientation, material and
 * brick flags follow emit.cl (PV_INVALID for another batch's blocks). */
/* No fused multiply-adds: sample positions must be the same bits on every device and in
 * the numpy reference (pyvox/reference/voxelize_curves.py). */
#pragma OPENCL FP_CONTRACT OFF
#include <pv/curve.h>
#include <pv/grid.h>

#ifndef PV_CHUNK
#define PV_CHUNK 64
#endif


/* Builtin-free helpers (PoCL does not inline fabs/fmin/floor/copysign, and a call stops
 * the work-item loop from vectorizing; see pv_ifloor in pv/common.h). */
PV_FN float pv_absf(float x) { return x < 0.0f ? -x : x; }
PV_FN float pv_minf(float a, float b) { return a < b ? a : b; }
/* pv_oct_encode (pv/tri.h) without builtins: the same code for every unit vector but those
 * with a signed zero on the fold (where both codes decode to one direction). */
PV_FN uint pv_oct_encode_v(pv_vec3 n)
{
    float s = pv_absf(n.x) + pv_absf(n.y) + pv_absf(n.z);
    float x = n.x / s, y = n.y / s;
    if (n.z < 0.0f) {
        float ox = (1.0f - pv_absf(y)) * (x < 0.0f ? -1.0f : 1.0f);
        float oy = (1.0f - pv_absf(x)) * (y < 0.0f ? -1.0f : 1.0f);
        x = ox; y = oy;
    }
    float fx = x * 0.5f + 0.5f, fy = y * 0.5f + 0.5f;
    fx = fx < 0.0f ? 0.0f : (fx > 1.0f ? 1.0f : fx);
    fy = fy < 0.0f ? 0.0f : (fy > 1.0f ? 1.0f : fy);
    uint qx = (uint)(fx * 65535.0f + 0.5f), qy = (uint)(fy * 65535.0f + 0.5f);
    return (s > 0.0f) ? (qx | (qy << 16)) : 0x7fff7fffu;
}

#define PV_CEMIT_ARGS \
    const uint r0, const uint r1, __global const uint *table, __global const uint *slot_rank, \
    const uint cap_mask, const uint NBX, const uint NBY, __global const int *block_org, \
    const int DX, const int DY, const int DZ, \
    __global const float *cp, __global const uint *seg, __global const uint *node_seg, \
    __global const uint *node_part, __global const uint *pack, __global const float *radius, \
    __global const float *normals, __global const float *disc, const float rate8, \
    const uint subdivisions, const int use_normals, __global const uint *seg_mat, \
    __global uint *skey, __global uint *aux, __global uint *orient, __global uint *mat, __global uint *brick_flag
#define PV_CEMIT_PASS r0, r1, table, slot_rank, cap_mask, NBX, NBY, block_org, DX, DY, DZ, cp, seg, node_seg, \
    node_part, pack, radius, normals, disc, rate8, subdivisions, use_normals, seg_mat, skey, aux, orient, mat, brick_flag

/* Sample s of node `node` into candidate g. Three flags, constants after inlining, pick
 * the code a chunk needs, so no load sits under a branch (which would stop the work-item
 * loop from vectorizing): lookup (0: the block is lb_fixed; 1: from the hash set), frame
 * (1: N, B, radius and disc are read: orientation "normals" or n_d > 1; 0: n_d = 1) and
 * split (1: node_seg / node_part are read; 0: node i is span i, whole). */
PV_FN void pv_emit_curve_sample(uint node, uint s, uint g, uint lb_fixed, const int lookup, const int frame,
                                const int split, PV_CEMIT_ARGS)
{
    uint sg = node, part = 0x10000u;
    if (split) { sg = node_seg[node]; part = node_part[node]; }
    uint pj = part & 0xffffu, pk = part >> 16;
    uint nt = pack[node] & 0xffffu, nd = pack[node] >> 16;
    uint i1 = seg[4 * sg + 1], i2 = seg[4 * sg + 2];
    pv_span sp = pv_span_make(pv_load3(cp, seg[4 * sg]), pv_load3(cp, i1), pv_load3(cp, i2), pv_load3(cp, seg[4 * sg + 3]));
    uint it = s, p = 0u;
    if (frame) { it = s / nd; p = s - it * nd; }
    /* t and the arc length a sample stands for over the spacing (times |c'|): fixed and
     * adaptive forms, both computed (no branch) */
    uint first = split ? pv_piece_first(pj, pk, subdivisions ? subdivisions : 1u) : 0u;
    float num_f = (float)(first + it) + 0.5f;
    float num_a = (float)pj + ((float)it + 0.5f) / (float)nt;
    float t = subdivisions ? num_f / (float)subdivisions : num_a / (float)pk;
    float len_scale = subdivisions ? rate8 / (float)subdivisions : rate8 / (float)(nt * pk);
    pv_vec3 c = pv_span_at(sp, t);
    pv_vec3 d = pv_span_deriv(sp, t);
    /* |d| and pv_normalize3(d) from one square root (the same bits) */
    float l2 = pv_dot3(d, d), speed = pv_sqrtf(l2);
    float w = pv_minf(speed * len_scale, 1.0f);
    pv_vec3 T = (l2 > 1e-30f) ? pv_scale3(d, 1.0f / speed) : pv_v3(0.0f, 0.0f, 1.0f);
    pv_vec3 q = c, o = T;
    if (frame) {
        pv_vec3 na = pv_load3(normals, i1), nb = pv_load3(normals, i2);
        pv_vec3 N = pv_add3(na, pv_scale3(pv_sub3(nb, na), t));
        N = pv_normalize3(pv_sub3(N, pv_scale3(T, pv_dot3(N, T))));
        o = use_normals ? N : T;
        pv_vec3 B = pv_cross3(T, N);
        float ra = radius[i1], rb = radius[i2];
        float r = ra + t * (rb - ra);
        float wd = w * pv_minf(PV_PI * r * r * ((rate8 * rate8) / (float)nd), 1.0f);
        float rho = r * pv_sqrtf(((float)p + 0.5f) / (float)nd);
        float cq = disc[2 * (p + it)], sq = disc[2 * (p + it) + 1];
        pv_vec3 qd = pv_add3(c, pv_add3(pv_scale3(N, rho * cq), pv_scale3(B, rho * sq)));
        int filled = nd > 1u;
        q = filled ? qd : c;
        w = filled ? wd : w;
    }
    uint wq = (uint)(w * 65535.0f + 0.5f);
    wq = wq < 1u ? 1u : (wq > 65535u ? 65535u : wq);
    uint lv, l3;
    uint lb = pv_place_sample(q.x, q.y, q.z, DX, DY, DZ, lb_fixed, PV_INVALID, lookup, table, slot_rank, cap_mask, NBX, NBY, r0, r1,
                              block_org, &lv, &l3);
    if (lb == PV_INVALID) { skey[g] = PV_INVALID; return; }
    skey[g] = lb * PV_V3 + lv;
    aux[g] = l3 | (wq << 16);
    orient[g] = pv_oct_encode_v(o);
#ifdef PV_MATERIALS
    mat[g] = seg_mat[sg];
#endif
    brick_flag[lb * PV_NBB + pv_brick_of(lv)] = 1u;
}

/* emit_curve[_multi][_frame][_split]: the kernels the host picks per chunk. Single-block
 * chunks take chunk_lb (the block's batch-local index); _multi ones look blocks up. */
#define PV_CURVE_KERNEL(NAME, FRAME, SPLIT)                                                              \
__kernel __attribute__((reqd_work_group_size(PV_CHUNK, 1, 1)))                                          \
void NAME(const uint n_chunks,                                                                          \
          __global const uint *chunk_node,   /* (n_chunks,) node of each chunk */                       \
          __global const uint *chunk_j0,     /* (n_chunks,) its first sample index */                   \
          __global const uint *chunk_base,   /* (n_chunks,) candidate slot of sample j0 */              \
          __global const uint *chunk_lb,     /* (n_chunks,) batch-local block */                        \
          PV_CEMIT_ARGS)                                                                                \
{                                                                                                       \
    uint c = get_group_id(0);                                                                           \
    if (c >= n_chunks) return;                                                                          \
    uint node = chunk_node[c], n = (pack[node] & 0xffffu) * (pack[node] >> 16);                         \
    uint s = chunk_j0[c] + get_local_id(0);                                                             \
    if (s < n) pv_emit_curve_sample(node, s, chunk_base[c] + get_local_id(0), chunk_lb[c], 0, FRAME, SPLIT, \
                                    PV_CEMIT_PASS);                                                     \
}                                                                                                       \
__kernel __attribute__((reqd_work_group_size(PV_CHUNK, 1, 1)))                                          \
void NAME##_multi(const uint n_chunks, __global const uint *chunk_node, __global const uint *chunk_j0,   \
                  __global const uint *chunk_base, __global const uint *chunk_lb, PV_CEMIT_ARGS)         \
{                                                                                                       \
    uint c = get_group_id(0);                                                                           \
    if (c >= n_chunks) return;                                                                          \
    uint node = chunk_node[c], n = (pack[node] & 0xffffu) * (pack[node] >> 16);                         \
    uint s = chunk_j0[c] + get_local_id(0);                                                             \
    if (s < n) pv_emit_curve_sample(node, s, chunk_base[c] + get_local_id(0), PV_INVALID, 1, FRAME, SPLIT, \
                                    PV_CEMIT_PASS);                                                     \
}

PV_CURVE_KERNEL(emit_curve, 0, 0)
PV_CURVE_KERNEL(emit_curve_frame, 1, 0)
PV_CURVE_KERNEL(emit_curve_split, 0, 1)
PV_CURVE_KERNEL(emit_curve_frame_split, 1, 1)
