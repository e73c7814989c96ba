/* emit.cl: stage 2c (paper §3.2, Table 1): sample emission.
 *
 * One work-item per sample, one work-group per chunk of PV_CHUNK consecutive samples of
 * one triangle (the host lists the chunks), so the per-triangle data are uniform across
 * a work-group (PoCL's vectorizer does not vectorize this body today: its remarks
 * name the pv_vec3 arithmetic; the chunking still saves the per-sample lookups). Sample j of triangle t is a
 * rotated Hammersley point through Heitz's square-to-triangle map. Its block is the
 * triangle's own when the triangle touches one block (tri_block, the common case: one
 * lookup a chunk), else it comes from the vertex map's hash set per sample; a sample whose
 * block belongs to another batch is marked PV_INVALID here and kept by that batch, so
 * every sample lands exactly once.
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

#ifndef PV_CHUNK
#define PV_CHUNK 64
#endif

/* The shared body of both emission kernels: sample j of triangle t into candidate g.
 * lookup = 0 (a compile-time constant after inlining): the block is the triangle's own,
 * batch-local index lb_fixed, and the body has no loop;
 * lookup = 1: the block comes from the hash set per sample (triangles over several blocks). */
#define PV_EMIT_ARGS \
    const uint r0, const uint r1, __global const uint *table, __global const uint *slot_rank, \
    const uint cap_mask, const uint NBX, const uint NBY, __global const int *block_org, \
    const int DX, const int DY, const int DZ, __global const float *tri, __global const uint *tri_n, \
    __global const uint *tri_wq, __global const uint *tri_orient, __global const float *tri_rot, \
    __global const uint *tri_mat, __global const float *tri_uv, __global const float *tri_tbn, \
    __global const float *nmap, const int map_w, const int map_h, \
    __global uint *skey, __global uint *aux, __global uint *orient, __global uint *mat, __global uint *brick_flag
#define PV_EMIT_PASS r0, r1, table, slot_rank, cap_mask, NBX, NBY, block_org, DX, DY, DZ, tri, tri_n, tri_wq, \
    tri_orient, tri_rot, tri_mat, tri_uv, tri_tbn, nmap, map_w, map_h, skey, aux, orient, mat, brick_flag

PV_FN void pv_emit_sample(uint t, uint n, uint j, uint g, uint lb_fixed, const int lookup, PV_EMIT_ARGS)
{
    float rx = tri_rot[2 * t], ry = tri_rot[2 * t + 1];
    pv_vec3 A = pv_load3(tri, 3 * t), B = pv_load3(tri, 3 * t + 1), C = pv_load3(tri, 3 * t + 2);
    pv_vec3 CA = pv_sub3(A, C), CB = pv_sub3(B, C);
    float u0, u1, b0, b1;
    pv_hammersley(j, n, rx, ry, &u0, &u1);
    pv_square_to_triangle(u0, u1, &b0, &b1);
    /* relative to vertex C keeps the small terms exact before the one large add */
    pv_vec3 q = pv_add3(C, pv_add3(pv_scale3(CA, b0), pv_scale3(CB, b1)));
    uint lv, l3;
    uint lb = pv_place_sample(q.x, q.y, q.z, DX, DY, DZ, lb_fixed, lookup, table, slot_rank, cap_mask, NBX, NBY, r0, r1,
                              block_org, &lv, &l3);
    if (lb == PV_INVALID) { skey[g] = PV_INVALID; return; }
    uint wq = tri_wq[t];
    skey[g] = lb * PV_V3 + lv;
    aux[g] = l3 | (wq << 16);
    uint o = tri_orient[t];
#ifdef PV_NORMAL_MAP
    {
        float b2 = 1.0f - b0 - b1;
        float u = tri_uv[6 * t] * b0 + tri_uv[6 * t + 2] * b1 + tri_uv[6 * t + 4] * b2;
        float v = tri_uv[6 * t + 1] * b0 + tri_uv[6 * t + 3] * b1 + tri_uv[6 * t + 5] * b2;
        /* repeat wrapping; image row 0 is the top (v = 1) */
        float fx = pv_fracf(u) * (float)map_w - 0.5f, fy = (1.0f - pv_fracf(v)) * (float)map_h - 0.5f;
        int x0 = pv_ifloor(fx), y0 = pv_ifloor(fy);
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
    brick_flag[lb * PV_NBB + pv_brick_of(lv)] = 1u;
}

/* Chunks of triangles that touch one block (chunk_lb: its batch-local index). */
__kernel __attribute__((reqd_work_group_size(PV_CHUNK, 1, 1)))
void emit_tri(const uint n_chunks,
              __global const uint *chunk_tri,    /* (n_chunks,) triangle of each chunk */
              __global const uint *chunk_j0,     /* (n_chunks,) its first sample index */
              __global const uint *chunk_base,   /* (n_chunks,) candidate slot of sample j0 */
              __global const uint *chunk_lb,     /* (n_chunks,) batch-local block */
              PV_EMIT_ARGS)
{
    uint c = get_group_id(0);
    if (c >= n_chunks) return;
    uint t = chunk_tri[c], n = tri_n[t];
    uint j = chunk_j0[c] + get_local_id(0);
    if (j < n) pv_emit_sample(t, n, j, chunk_base[c] + get_local_id(0), chunk_lb[c], 0, PV_EMIT_PASS);
}

/* Chunks of triangles over several blocks: a hash lookup per sample. */
__kernel __attribute__((reqd_work_group_size(PV_CHUNK, 1, 1)))
void emit_tri_multi(const uint n_chunks,
                    __global const uint *chunk_tri,
                    __global const uint *chunk_j0,
                    __global const uint *chunk_base,
                    PV_EMIT_ARGS)
{
    uint c = get_group_id(0);
    if (c >= n_chunks) return;
    uint t = chunk_tri[c], n = tri_n[t];
    uint j = chunk_j0[c] + get_local_id(0);
    if (j < n) pv_emit_sample(t, n, j, chunk_base[c] + get_local_id(0), PV_INVALID, 1, PV_EMIT_PASS);
}
