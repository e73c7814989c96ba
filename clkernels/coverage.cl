/* coverage.cl: stage 5 (paper §3.5, eq. 12): one work-item per leaf voxel, its 512-bit L3
 * occupancy, occupancy = occupied cells / 512, per-axis coverage = fraction of the 64 L3
 * columns along each axis that hold an occupied cell (the projections onto the yz, xz
 * and xy planes), and its linear index in the grid (the volume's sort key); the mask and
 * the counts as pv/cover.h has them.
 *
 * The counts go back packed in one word a voxel (x, y and z columns of 64 in 7 bits each,
 * occupied cells of 512 in 10): 4 bytes where coverage and occupancy in float32 are 16;
 * the host expands them (bindings/merge.c unpack_coverage: k / 64 and k / 512, exact). The
 * voxel's coordinates are not written: the host has them from its linear index. Where the
 * fit runs eight voxels a work-item (CPU devices), fit.cl voxel_fit8_cov does this stage
 * too, reading each record once. */
#include <pv/cover.h>

__kernel void voxel_coverage(const uint n_vox,
                             __global const uint *vox_bin,
                             __global const uint *vox_start,
                             __global const uint *vox_count,
                             __global const uint *aux,         /* (n_records,) sorted by voxel */
                             __global const uint *mref,        /* (n_records,) mask slot of PV_REC_MASK records */
                             __global const uint *masks,       /* (n_masks, 16) */
                             __global const uint *brick_list,  /* (n_bricks,) lb * NBB + brick */
                             __global const int *block_org,    /* (nb_batch, 3) */
                             __global uint *covocc,            /* (n_vox,) cx | cy << 7 | cz << 14 | occ << 21 */
                             const uint DX, const uint DY,     /* grid size along x, y */
                             __global ulong *lin)              /* (n_vox,) x + DX (y + DY z) */
{
    uint i = get_global_id(0);
    if (i >= n_vox) return;
    ulong mw[8] = {0, 0, 0, 0, 0, 0, 0, 0};
    uint s0 = vox_start[i], s1 = s0 + vox_count[i];
    for (uint s = s0; s < s1; ++s) {
        uint a = aux[s];
        pv_cover_add(mw, a, (a & PV_REC_MASK) ? mref[s] : 0u, masks);
    }
    covocc[i] = pv_cover_pack(mw);
    lin[i] = pv_voxel_lin(vox_bin[i], brick_list, block_org, DX, DY);  /* the volume's sort key */
}

/* The batch's voxels in the volume's order: dst_f[i] = src_f[order[i]] for each per-voxel
 * array f (w_f 32-bit words a voxel), written at word offsets into buffers the gather no
 * longer needs, so the host reads them back already sorted. */
__kernel void voxel_permute(const uint n_vox, __global const uint *order,
                            __global const uint *s0, const uint w0, __global uint *d0, const uint o0,
                            __global const uint *s1, const uint w1, __global uint *d1, const uint o1,
                            __global const uint *s2, const uint w2, __global uint *d2, const uint o2,
                            __global const uint *s3, const uint w3, __global uint *d3, const uint o3,
                            __global const uint *s4, const uint w4, __global uint *d4, const uint o4,
                            __global const uint *s5, const uint w5, __global uint *d5, const uint o5,
                            __global const uint *s6, const uint w6, __global uint *d6, const uint o6)
{
    uint i = get_global_id(0);
    if (i >= n_vox) return;
    size_t j = order[i];
#ifdef PV_PREFETCH
    if (i + 16u < n_vox) {  /* the source rows of the work-item 16 on (a random gather) */
        size_t j2 = order[i + 16u];
#define PV_PF(s, w) if (w) PV_PREFETCH_LINE(s + (size_t)w * j2);
        PV_PF(s0, w0) PV_PF(s1, w1) PV_PF(s2, w2) PV_PF(s3, w3) PV_PF(s4, w4) PV_PF(s5, w5) PV_PF(s6, w6)
#undef PV_PF
    }
#endif
#define PV_PERM(s, w, d, o) if (w) for (uint k = 0u; k < w; ++k) d[(size_t)o + (size_t)w * i + k] = s[(size_t)w * j + k];
    PV_PERM(s0, w0, d0, o0) PV_PERM(s1, w1, d1, o1) PV_PERM(s2, w2, d2, o2) PV_PERM(s3, w3, d3, o3)
    PV_PERM(s4, w4, d4, o4) PV_PERM(s5, w5, d5, o5) PV_PERM(s6, w6, d6, o6)
#undef PV_PERM
}
