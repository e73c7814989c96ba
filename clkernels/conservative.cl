/* conservative.cl: the exact triangle/voxel overlap set (separating axes), for
 * `conservative=True`: point sampling misses voxels a triangle only grazes; this pass
 * finds every voxel a triangle's closed box test accepts, and the L3 cells it touches in
 * the voxels sampling missed, so those voxels get coverage and orientation too.
 * Coordinates are taken relative to each tested box (small numbers) before the test. */
#pragma OPENCL FP_CONTRACT OFF
#include <pv/tri.h>

PV_FN void pv_tri_range(const __global float *tri, uint t, int DX, int DY, int DZ,
                        pv_vec3 *a, pv_vec3 *b, pv_vec3 *c, int lo[3], int hi[3])
{
    *a = pv_load3(tri, 3 * t); *b = pv_load3(tri, 3 * t + 1); *c = pv_load3(tri, 3 * t + 2);
    int d[3] = {DX, DY, DZ};
    float mn[3] = {fmin(a->x, fmin(b->x, c->x)), fmin(a->y, fmin(b->y, c->y)), fmin(a->z, fmin(b->z, c->z))};
    float mx[3] = {fmax(a->x, fmax(b->x, c->x)), fmax(a->y, fmax(b->y, c->y)), fmax(a->z, fmax(b->z, c->z))};
    for (int k = 0; k < 3; ++k) {
        lo[k] = clamp((int)floor(mn[k]), 0, d[k] - 1);
        hi[k] = clamp((int)floor(mx[k]), 0, d[k] - 1);
        /* a corner exactly on a voxel face also touches the voxel below it */
        if ((float)lo[k] == mn[k] && lo[k] > 0) lo[k] -= 1;
    }
}

PV_FN int pv_voxel_hit(pv_vec3 a, pv_vec3 b, pv_vec3 c, int x, int y, int z)
{
    pv_vec3 o = pv_v3((float)x + 0.5f, (float)y + 0.5f, (float)z + 0.5f);
    return pv_tri_box_overlap(a, b, c, o, pv_v3(0.5f, 0.5f, 0.5f));
}

/* One work-item per triangle: how many voxels it overlaps (mode 0) or write them (mode 1). */
__kernel void overlap_voxels(const uint n_tri, const int mode,
                             __global const float *tri,       /* (m, 9) grid space */
                             __global const uint *tri_n,      /* (m,) 0 = skipped */
                             const int DX, const int DY, const int DZ,
                             __global uint *count,            /* (m,) mode 0 */
                             __global const uint *offset,     /* (m,) mode 1 */
                             __global int *voxels)            /* (P, 3) mode 1 */
{
    uint t = get_global_id(0);
    if (t >= n_tri) return;
    if (tri_n[t] == 0u) { if (mode == 0) count[t] = 0u; return; }
    pv_vec3 a, b, c;
    int lo[3], hi[3];
    pv_tri_range(tri, t, DX, DY, DZ, &a, &b, &c, lo, hi);
    uint k = 0u, o = (mode == 1) ? offset[t] : 0u;
    for (int z = lo[2]; z <= hi[2]; ++z)
        for (int y = lo[1]; y <= hi[1]; ++y)
            for (int x = lo[0]; x <= hi[0]; ++x)
                if (pv_voxel_hit(a, b, c, x, y, z)) {
                    if (mode == 1) { voxels[3 * (o + k)] = x; voxels[3 * (o + k) + 1] = y; voxels[3 * (o + k) + 2] = z; }
                    ++k;
                }
    if (mode == 0) count[t] = k;
}

/* One work-item per (triangle, voxel) pair: the 512-bit mask of the voxel's L3 cells the
 * triangle overlaps, bit x + 8(y + 8z). */
__kernel void overlap_l3(const uint n_pairs,
                         __global const float *tri,
                         __global const uint *pair_tri,     /* (P,) */
                         __global const int *pair_vox,      /* (P, 3) */
                         __global uint *mask)               /* (P, 16) */
{
    uint p = get_global_id(0);
    if (p >= n_pairs) return;
    uint t = pair_tri[p];
    float vx = (float)pair_vox[3 * p], vy = (float)pair_vox[3 * p + 1], vz = (float)pair_vox[3 * p + 2];
    /* voxel-local, in L3 units */
    pv_vec3 a = pv_scale3(pv_sub3(pv_load3(tri, 3 * t), pv_v3(vx, vy, vz)), 8.0f);
    pv_vec3 b = pv_scale3(pv_sub3(pv_load3(tri, 3 * t + 1), pv_v3(vx, vy, vz)), 8.0f);
    pv_vec3 c = pv_scale3(pv_sub3(pv_load3(tri, 3 * t + 2), pv_v3(vx, vy, vz)), 8.0f);
    uint m[16];
    for (int w = 0; w < 16; ++w) m[w] = 0u;
    int lo[3], hi[3];
    float mn[3] = {fmin(a.x, fmin(b.x, c.x)), fmin(a.y, fmin(b.y, c.y)), fmin(a.z, fmin(b.z, c.z))};
    float mx[3] = {fmax(a.x, fmax(b.x, c.x)), fmax(a.y, fmax(b.y, c.y)), fmax(a.z, fmax(b.z, c.z))};
    for (int k = 0; k < 3; ++k) {
        lo[k] = clamp((int)floor(mn[k]) - 1, 0, 7);
        hi[k] = clamp((int)floor(mx[k]), 0, 7);
    }
    for (int z = lo[2]; z <= hi[2]; ++z)
        for (int y = lo[1]; y <= hi[1]; ++y)
            for (int x = lo[0]; x <= hi[0]; ++x)
                if (pv_voxel_hit(a, b, c, x, y, z)) {
                    uint bit = (uint)(x + 8 * (y + 8 * z));
                    m[bit >> 5] |= 1u << (bit & 31u);
                }
    for (int w = 0; w < 16; ++w) mask[16 * p + w] = m[w];
}
