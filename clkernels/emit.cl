/* emit.cl: stage 2c (paper §3.2, Table 1): sample emission.
 *
 * One work-item per triangle of the batch loops over its samples: sample j of triangle t
 * is a rotated Hammersley point through Heitz's square-to-triangle map. Its block comes
 * from the vertex map's hash set; a sample whose block belongs to another batch is
 * marked PV_INVALID here and kept by that batch, so every sample lands exactly once.
 * Output per candidate: the batch key (lb * V^3 + lv, or PV_INVALID), aux = L3 index
 * (9 bits) | quantised weight << 16, the octahedral orientation, the material (only when
 * PV_MATERIALS), and the occupied-brick flags for the counting sort.
 * Positions are float32 grid coordinates; the voxel is floor(p) clamped to the grid.
 *
 * Options: PV_MATERIALS (per-triangle material ids), PV_NORMAL_MAP (tangent-space map
 * through UVs; needs the per-triangle TBN frame). */
/* No fused multiply-adds: sample positions must be the same bits on every device and in
 * the numpy reference (pyvox/reference/voxelize.py). */
#pragma OPENCL FP_CONTRACT OFF
#include <pv/tri.h>
#include <pv/grid.h>

/* hash lookup of a block key in the vertex map's table: its valid-block rank, or
 * PV_INVALID when the key is not a valid block */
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

__kernel void emit_tri(const uint n_bt,                   /* triangles in this batch */
                       __global const uint *bt_tri,       /* (n_bt,) their ids */
                       __global const uint *bt_off,       /* (n_bt,) first candidate of each */
                       const uint r0, const uint r1,      /* the batch's valid-block ranks */
                       __global const uint *table,        /* vertex map hash set */
                       __global const uint *slot_rank,
                       const uint cap_mask,
                       const uint NBX, const uint NBY,
                       __global const int *block_org,     /* (r1 - r0, 3) block origin, voxels */
                       const int DX, const int DY, const int DZ,   /* grid size, voxels */
                       __global const float *tri,         /* (m, 9) */
                       __global const uint *tri_n,
                       __global const float *tri_w,
                       __global const uint *tri_orient,
                       __global const uint *tri_mat,      /* (m,) or NULL */
                       __global const float *tri_uv,      /* (m, 6) or NULL */
                       __global const float *tri_tbn,     /* (m, 9) T, B, N or NULL */
                       __global const float *nmap,        /* (H, W, 3) or NULL */
                       const int map_w, const int map_h,
                       const uint seed,
                       __global uint *skey,               /* (n_cand,) */
                       __global uint *aux,                /* (n_cand,) */
                       __global uint *orient,             /* (n_cand,) */
                       __global uint *mat,                /* (n_cand,) or NULL */
                       __global uint *brick_flag)         /* ((r1 - r0) * PV_NBB,) */
{
    uint i = get_global_id(0);
    if (i >= n_bt) return;
    uint t = bt_tri[i], n = tri_n[t], base = bt_off[i];
    pv_f4 r = pv_rand4(seed, t, 0u, 0u, 0x7472u);
    pv_vec3 A = pv_load3(tri, 3 * t), B = pv_load3(tri, 3 * t + 1), C = pv_load3(tri, 3 * t + 2);
    pv_vec3 CA = pv_sub3(A, C), CB = pv_sub3(B, C);
    uint wq = (uint)clamp(rint(tri_w[t] * 65535.0f), 1.0f, 65535.0f);
    uint o_face = tri_orient[t];
    uint last_key = PV_INVALID, last_lb = PV_INVALID, last_flag = PV_INVALID;
    int ox = 0, oy = 0, oz = 0;
    for (uint j = 0u; j < n; ++j) {
        uint g = base + j;
        float u0, u1, b0, b1;
        pv_hammersley(j, n, r.x, r.y, &u0, &u1);
        pv_square_to_triangle(u0, u1, &b0, &b1);
        /* relative to vertex C keeps the small terms exact before the one large add */
        pv_vec3 q = pv_add3(C, pv_add3(pv_scale3(CA, b0), pv_scale3(CB, b1)));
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
        uint o = o_face;
#ifdef PV_NORMAL_MAP
    {
        float b2 = 1.0f - b0 - b1;
        float u = tri_uv[6 * t] * b0 + tri_uv[6 * t + 2] * b1 + tri_uv[6 * t + 4] * b2;
        float v = tri_uv[6 * t + 1] * b0 + tri_uv[6 * t + 3] * b1 + tri_uv[6 * t + 5] * b2;
        /* repeat wrapping; image row 0 is the top (v = 1) */
        float fx = (u - floor(u)) * (float)map_w - 0.5f, fy = (1.0f - (v - floor(v))) * (float)map_h - 0.5f;
        int x0 = (int)floor(fx), y0 = (int)floor(fy);
        float ax = fx - (float)x0, ay = fy - (float)y0;
        float m[3] = {0.0f, 0.0f, 0.0f};
        for (int dy = 0; dy < 2; ++dy)
            for (int dx = 0; dx < 2; ++dx) {
                int xx = (x0 + dx) % map_w, yy = (y0 + dy) % map_h;
                xx += (xx < 0) ? map_w : 0; yy += (yy < 0) ? map_h : 0;
                float wgt = (dx ? ax : 1.0f - ax) * (dy ? ay : 1.0f - ay);
                __global const float *px = nmap + 3 * ((size_t)yy * (size_t)map_w + (size_t)xx);
                m[0] += wgt * px[0]; m[1] += wgt * px[1]; m[2] += wgt * px[2];
            }
        pv_vec3 T = pv_load3(tri_tbn, 3 * t), Bt = pv_load3(tri_tbn, 3 * t + 1), N = pv_load3(tri_tbn, 3 * t + 2);
        pv_vec3 d = pv_add3(pv_add3(pv_scale3(T, 2.0f * m[0] - 1.0f), pv_scale3(Bt, 2.0f * m[1] - 1.0f)),
                            pv_scale3(N, 2.0f * m[2] - 1.0f));
        o = pv_oct_encode(pv_normalize3(d));
    }
#endif
    orient[g] = o;
#ifdef PV_MATERIALS
    mat[g] = tri_mat[t];
#endif
    uint fi = last_lb * PV_NBB + pv_brick_of(lv);
    if (fi != last_flag) { brick_flag[fi] = 1u; last_flag = fi; }
    }
}
