/* curve_emit.cl: stage 2c (paper §3.2, Table 1): sample emission along Catmull-Rom curves.
 *
 * One work-item per node (a piece j of k of one span) of the batch loops over its n_t
 * steps along and n_d cross-section points per step. Step `it` sits at the span parameter
 *     t = (j + (it + 1/2) / n_t) / k               (adaptive), or
 *     t = (first + it + 1/2) / subdivisions        (fixed: the span's samples, pv_piece_first),
 * where the tangent is T = c'(t)/|c'(t)| and the normal N is the linear blend of the end
 * points' frame normals (crimp directions or parallel transport, from the host), made
 * perpendicular to T. With n_d > 1 (a curve wider than the spacing) point p of the step
 * lies on the cross-section disc of radius r(t) at
 *     c(t) + r sqrt((p + 1/2) / n_d) (cos_q N + sin_q B),   B = T x N,
 * (cos_q, sin_q) = disc[p + it]: a sunflower (Vogel) set whose angles are multiples of
 * the golden angle, so the offset `it` turns each step's disc by one more golden angle;
 * the host tabulates the angles, keeping trigonometry out of the bit-exact path.
 * Weight per sample, in (0, 1]: the arc length it stands for over the spacing,
 * |c'(t)| dt * 8 rate (dt the parameter step), clamped to 1, times, for disc points, the disc area per
 * point over spacing^2, clamped to 1. A voxel's moments are thus length-weighted for thin
 * curves and volume-weighted for filled ones, as triangles are area-weighted.
 * Block lookup, batch keys, L3 index, aux, orientation, material and brick flags follow
 * emit.cl exactly (same hash probe, PV_INVALID for another batch's blocks). */
/* No fused multiply-adds: sample positions must be the same bits on every device and in
 * the numpy reference (pyvox/reference/voxelize_curves.py). */
#pragma OPENCL FP_CONTRACT OFF
#include <pv/curve.h>
#include <pv/tri.h>
#include <pv/grid.h>

/* hash lookup of a block key in the vertex map's table: its valid-block rank, or
 * PV_INVALID (emit.cl's probe, restated: that file is not a header) */
PV_FN uint pv_block_rank(uint key, const __global uint *table, const __global uint *slot_rank, uint cap_mask)
{
    uint x = key;
    x ^= x >> 16; x *= 0x7feb352du; x ^= x >> 15; x *= 0x846ca68bu; x ^= x >> 16;
    uint s = x & cap_mask;
    for (uint probe = 0u; probe <= cap_mask; ++probe) {
        uint k = table[s];
        if (k == key) return slot_rank[s];
        if (k == PV_INVALID) return PV_INVALID;
        s = (s + 1u) & cap_mask;
    }
    return PV_INVALID;
}

__kernel void emit_curve(const uint n_bt,                   /* nodes in this batch */
                         __global const uint *bt_node,      /* (n_bt,) their ids */
                         __global const uint *bt_off,       /* (n_bt,) first candidate of each */
                         const uint r0, const uint r1,      /* the batch's valid-block ranks */
                         __global const uint *table,        /* vertex map hash set */
                         __global const uint *slot_rank,
                         const uint cap_mask,
                         const uint NBX, const uint NBY,
                         __global const int *block_org,     /* (r1 - r0, 3) block origin, voxels */
                         const int DX, const int DY, const int DZ,   /* grid size, voxels */
                         __global const float *cp,          /* (P, 3) grid-space control points */
                         __global const uint *seg,          /* (S, 4) control point indices */
                         __global const uint *node_seg,     /* (m,) or NULL: node i = span i */
                         __global const uint *node_part,    /* (m,) j | k << 16, or NULL */
                         __global const uint *pack,         /* (m,) n_t | n_d << 16 */
                         __global const float *radius,      /* (P,) grid units */
                         __global const float *normals,     /* (P, 3) frame normals, or NULL */
                         __global const float *disc,        /* (2 * 65536, 2) cos, sin, or NULL */
                         const float rate8,                 /* 8 * sampling_rate */
                         const uint subdivisions,           /* fixed samples a span, or 0 */
                         const int use_normals,             /* orientation: N (1) or T (0) */
                         __global const uint *seg_mat,      /* (S,) global material, or NULL */
                         __global uint *skey,               /* (n_cand,) */
                         __global uint *aux,                /* (n_cand,) */
                         __global uint *orient,             /* (n_cand,) */
                         __global uint *mat,                /* (n_cand,) or NULL */
                         __global uint *brick_flag)         /* ((r1 - r0) * PV_NBB,) */
{
    uint i = get_global_id(0);
    if (i >= n_bt) return;
    uint node = bt_node[i], base = bt_off[i];
    uint s = node_seg ? node_seg[node] : node;
    uint part = node_part ? node_part[node] : 0x10000u;
    uint pj = part & 0xffffu, pk = part >> 16;
    uint nt = pack[node] & 0xffffu, nd = pack[node] >> 16;
    uint i1 = seg[4 * s + 1], i2 = seg[4 * s + 2];
    pv_span sp = pv_span_make(pv_load3(cp, seg[4 * s]), pv_load3(cp, i1), pv_load3(cp, i2), pv_load3(cp, seg[4 * s + 3]));
    float ra = radius[i1], rb = radius[i2];
    pv_vec3 na = pv_v3(0.0f, 0.0f, 1.0f), nb = na;
    if (normals) { na = pv_load3(normals, i1); nb = pv_load3(normals, i2); }
    /* |c'| times len_scale: the arc length a sample stands for, over the spacing */
    uint first = subdivisions ? pv_piece_first(pj, pk, subdivisions) : 0u;
    float len_scale = subdivisions ? rate8 / (float)subdivisions : rate8 / (float)(nt * pk);
    float area_scale = (rate8 * rate8) / (float)nd;
    int frame = use_normals || nd > 1u;  /* N and B are needed */
#ifdef PV_MATERIALS
    uint m_id = seg_mat[s];
#endif
    uint last_key = PV_INVALID, last_lb = PV_INVALID, last_flag = PV_INVALID;
    int ox = 0, oy = 0, oz = 0;
    uint g = base;
    for (uint it = 0u; it < nt; ++it) {
        float t = subdivisions ? ((float)(first + it) + 0.5f) / (float)subdivisions
                               : ((float)pj + ((float)it + 0.5f) / (float)nt) / (float)pk;
        pv_vec3 c = pv_span_at(sp, t);
        pv_vec3 d = pv_span_deriv(sp, t);
        /* |d| and pv_normalize3(d) from one square root (the same bits) */
        float l2 = pv_dot3(d, d), speed = sqrt(l2);
        float wl = fmin(speed * len_scale, 1.0f);
        pv_vec3 T = (l2 > 1e-30f) ? pv_scale3(d, 1.0f / speed) : pv_v3(0.0f, 0.0f, 1.0f);
        pv_vec3 N = na, B = na;
        if (frame) {
            N = pv_add3(na, pv_scale3(pv_sub3(nb, na), t));
            N = pv_normalize3(pv_sub3(N, pv_scale3(T, pv_dot3(N, T))));
            B = pv_cross3(T, N);
        }
        float r = ra + t * (rb - ra);
        uint o = pv_oct_encode(use_normals ? N : T);
        float wa = (nd > 1u) ? fmin(PV_PI * r * r * area_scale, 1.0f) : 1.0f;
        uint wq = (uint)clamp(rint(wl * wa * 65535.0f), 1.0f, 65535.0f);
        for (uint p = 0u; p < nd; ++p, ++g) {
            pv_vec3 q = c;
            if (nd > 1u) {
                float rho = r * sqrt(((float)p + 0.5f) / (float)nd);
                float cq = disc[2 * (p + it)], sq = disc[2 * (p + it) + 1];
                q = pv_add3(c, pv_add3(pv_scale3(N, rho * cq), pv_scale3(B, rho * sq)));
            }
            int ix = clamp((int)floor(q.x), 0, DX - 1), iy = clamp((int)floor(q.y), 0, DY - 1), iz = clamp((int)floor(q.z), 0, DZ - 1);
            uint bk = ((uint)ix >> PV_LOG2V) + NBX * (((uint)iy >> PV_LOG2V) + NBY * ((uint)iz >> PV_LOG2V));
            if (bk != last_key) {
                uint rank = pv_block_rank(bk, table, slot_rank, cap_mask);
                last_key = bk;
                last_lb = (rank != PV_INVALID && rank >= r0 && rank < r1) ? rank - r0 : PV_INVALID;
                if (last_lb != PV_INVALID) { ox = block_org[3 * last_lb]; oy = block_org[3 * last_lb + 1]; oz = block_org[3 * last_lb + 2]; }
            }
            if (last_lb == PV_INVALID) { skey[g] = PV_INVALID; continue; }
            uint lv = (uint)(ix - ox) + PV_V * ((uint)(iy - oy) + PV_V * (uint)(iz - oz));
            /* L3 sub-cell from the position inside the voxel (clamped voxels use the edge cell) */
            int cx = clamp((int)floor((q.x - (float)ix) * 8.0f), 0, 7);
            int cy = clamp((int)floor((q.y - (float)iy) * 8.0f), 0, 7);
            int cz = clamp((int)floor((q.z - (float)iz) * 8.0f), 0, 7);
            skey[g] = last_lb * PV_V3 + lv;
            aux[g] = ((uint)cx + 8u * ((uint)cy + 8u * (uint)cz)) | (wq << 16);
            orient[g] = o;
#ifdef PV_MATERIALS
            mat[g] = m_id;
#endif
            uint fi = last_lb * PV_NBB + pv_brick_of(lv);
            if (fi != last_flag) { brick_flag[fi] = 1u; last_flag = fi; }
        }
    }
}
