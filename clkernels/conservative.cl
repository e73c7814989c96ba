/* conservative.cl: the exact triangle/voxel overlap set (separating axes), for
 * `conservative=True`: point sampling misses voxels a triangle only grazes; this pass
 * finds every voxel a triangle's closed box test accepts, and the L3 cells it touches in
 * the voxels sampling missed, so those voxels get coverage and orientation too.
 * Coordinates are taken relative to each tested box (small numbers) before the test. */
#pragma OPENCL FP_CONTRACT OFF
#include <pv/tri.h>
#include <pv/grid.h>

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

/* The sampled voxels' bitmap over the valid blocks: bit lv of block rank r is bit lv % 32 of
 * word r PV_V3 / 32 + lv / 32. pv_voxel_block: voxel (x, y, z)'s block key; pv_voxel_word:
 * its word given its block's rank (PV_INVALID: the block is not valid, and no sample lies
 * there), and *bit. */
PV_FN uint pv_voxel_block(uint x, uint y, uint z, uint NBX, uint NBY)
{
    return (x >> PV_LOG2V) + NBX * ((y >> PV_LOG2V) + NBY * (z >> PV_LOG2V));
}

PV_FN uint pv_voxel_word(uint x, uint y, uint z, uint r, uint *bit)
{
    uint lv = (x & (PV_V - 1u)) + PV_V * ((y & (PV_V - 1u)) + PV_V * (z & (PV_V - 1u)));
    *bit = 1u << (lv & 31u);
    return r == PV_INVALID ? PV_INVALID : r * (PV_V3 / 32u) + lv / 32u;
}

__kernel void mark_voxels(const uint n, __global const int *coords,  /* (n, 3) */
                          __global const uint *table, __global const uint *slot_rank, const uint cap_mask,
                          const uint NBX, const uint NBY, __global uint *bits)
{
    uint i = get_global_id(0);
    if (i >= n) return;
    uint x = (uint)coords[3 * i], y = (uint)coords[3 * i + 1], z = (uint)coords[3 * i + 2], bit;
    uint w = pv_voxel_word(x, y, z, pv_block_rank(pv_voxel_block(x, y, z, NBX, NBY), table, slot_rank, cap_mask), &bit);
    if (w != PV_INVALID) atomic_or(&bits[w], bit);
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

/* One work-item per triangle, one pass: the (triangle, voxel) pairs whose voxel sampling
 * missed (mark_voxels' bits), appended at an atomic counter, (t, x, y, z) each; past cap
 * they are counted, not written (the host runs it again with room for all). The order is
 * the atomics': the host sorts the pairs. */
__kernel void overlap_missed(const uint n_tri,
                             __global const float *tri, __global const uint *tri_n,
                             const int DX, const int DY, const int DZ,
                             __global const uint *table, __global const uint *slot_rank, const uint cap_mask,
                             const uint NBX, const uint NBY, __global const uint *bits,
                             const uint cap, __global uint *counter, __global int *pairs)  /* (cap, 4) */
{
    uint t = get_global_id(0);
    if (t >= n_tri || tri_n[t] == 0u) return;
    pv_vec3 a, b, c;
    int lo[3], hi[3];
    pv_tri_range(tri, t, DX, DY, DZ, &a, &b, &c, lo, hi);
    /* the bitmap first: a sampled voxel (most of those the triangle touches) needs no
     * separating-axis test; the box's voxels share a block or a few, so the last block's
     * rank is kept rather than probed again a voxel */
    uint last_key = PV_INVALID, rank = PV_INVALID;
    /* rows along the axis of the normal's largest component, each cut to the voxels that can
     * meet the triangle's plane (|n . centre - d| <= r), widened by a voxel each way (the test
     * below includes the plane's axis: no voxel it accepts lies outside); coordinates from
     * the box's low corner keep the numbers small */
    float nv[3], av[3];
    {
        pv_vec3 n = pv_cross3(pv_sub3(b, a), pv_sub3(c, a));
        nv[0] = n.x; nv[1] = n.y; nv[2] = n.z;
        av[0] = a.x - (float)lo[0]; av[1] = a.y - (float)lo[1]; av[2] = a.z - (float)lo[2];
    }
    int ax = (fabs(nv[0]) >= fabs(nv[1]) && fabs(nv[0]) >= fabs(nv[2])) ? 0 : (fabs(nv[1]) >= fabs(nv[2]) ? 1 : 2);
    int au = ax == 0 ? 1 : 0, aw = ax == 2 ? 1 : 2;
#ifdef PV_VOXELS_EVERY_CELL  /* the loop over the box's every voxel it replaced (tests build it) */
    const int use_plane = 0;
#else
    const int use_plane = fabs(nv[ax]) > 0.0f && hi[ax] - lo[ax] >= 3;  /* short rows: the cut costs more than it saves */
#endif
    float dp = nv[0] * av[0] + nv[1] * av[1] + nv[2] * av[2];
    float rr = 0.5f * (fabs(nv[0]) + fabs(nv[1]) + fabs(nv[2]));
    int p[3];
    for (int iw = lo[aw]; iw <= hi[aw]; ++iw)
        for (int iu = lo[au]; iu <= hi[au]; ++iu) {
            int i0 = lo[ax], i1 = hi[ax];
            if (use_plane) {
                float rest = dp - nv[au] * ((float)(iu - lo[au]) + 0.5f) - nv[aw] * ((float)(iw - lo[aw]) + 0.5f);
                float u = (rest - rr) / nv[ax] - 0.5f, v = (rest + rr) / nv[ax] - 0.5f;
                float ulo = fmin(u, v), uhi = fmax(u, v);
                float span = (float)(hi[ax] - lo[ax]);
                if (ulo > span + 1.0f || uhi < -2.0f) continue;
                i0 = max(i0, lo[ax] + (int)floor(fmax(ulo, -2.0f)) - 1);
                i1 = min(i1, lo[ax] + (int)floor(fmin(uhi, span + 1.0f)) + 1);
            }
            p[au] = iu; p[aw] = iw;
            for (int i = i0; i <= i1; ++i) {
                p[ax] = i;
                int x = p[0], y = p[1], z = p[2];
                uint key = pv_voxel_block((uint)x, (uint)y, (uint)z, NBX, NBY), bit;
                if (key != last_key) { rank = pv_block_rank(key, table, slot_rank, cap_mask); last_key = key; }
                uint w = pv_voxel_word((uint)x, (uint)y, (uint)z, rank, &bit);
                if (w != PV_INVALID && (bits[w] & bit) != 0u) continue;
                if (pv_voxel_hit(a, b, c, x, y, z)) {
                    uint o = atomic_inc(counter);
                    if (o < cap) { pairs[4 * o] = (int)t; pairs[4 * o + 1] = x; pairs[4 * o + 2] = y; pairs[4 * o + 3] = z; }
                }
            }
        }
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
    /* a row's cells that can meet the triangle's plane (|n . centre - d| <= r), widened by a
     * cell each way: the exact test below then runs on those alone (it includes the plane's
     * axis, so no cell it accepts lies outside; a triangle that grazes the voxel -- the pairs
     * here are the voxels sampling missed -- crosses few of its 512 cells) */
    pv_vec3 nrm = pv_cross3(pv_sub3(b, a), pv_sub3(c, a));
    float d = nrm.x * a.x + nrm.y * a.y + nrm.z * a.z, r = 0.5f * (fabs(nrm.x) + fabs(nrm.y) + fabs(nrm.z));
#ifdef PV_L3_EVERY_CELL  /* the loop over the box's every cell it replaced (tests build it) */
    const int use_plane = 0;
#else
    int use_plane = fabs(nrm.x) > 1e-3f * (fabs(nrm.y) + fabs(nrm.z)) && fabs(nrm.x) > 0.0f;
#endif
    for (int z = lo[2]; z <= hi[2]; ++z)
        for (int y = lo[1]; y <= hi[1]; ++y) {
            int x0 = lo[0], x1 = hi[0];
            if (use_plane) {
                float rest = d - nrm.y * ((float)y + 0.5f) - nrm.z * ((float)z + 0.5f);
                float u = (rest - r) / nrm.x - 0.5f, v = (rest + r) / nrm.x - 0.5f;
                float ulo = fmin(u, v), uhi = fmax(u, v);
                if (ulo > 8.0f || uhi < -1.0f) continue;
                x0 = max(x0, (int)floor(fmax(ulo, -1.0f)) - 1);
                x1 = min(x1, (int)floor(fmin(uhi, 8.0f)) + 1);
            }
            for (int x = x0; x <= x1; ++x)
                if (pv_voxel_hit(a, b, c, x, y, z)) {
                    uint bit = (uint)(x + 8 * (y + 8 * z));
                    m[bit >> 5] |= 1u << (bit & 31u);
                }
        }
    for (int w = 0; w < 16; ++w) mask[16 * p + w] = m[w];
}
