/* coverage.cl: stage 5 (paper §3.5, eq. 12): one work-item per leaf voxel, its 512-bit L3
 * occupancy, occupancy = occupied cells / 512, per-axis coverage = fraction of the 64 L3
 * columns along each axis that hold an occupied cell (the projections onto the yz, xz
 * and xy planes), and its linear index in the grid (the volume's sort key).
 *
 * The mask is 64 bytes, byte y + 8z holding the 8 cells along x, read as 8 words (one a
 * z plane): a column along x is a non-zero byte; along y, the OR of the 8 bytes of a z
 * plane; along z, the OR of the 8 words.
 *
 * The counts go back packed in one word a voxel (x, y and z columns of 64 in 7 bits each,
 * occupied cells of 512 in 10): 4 bytes where coverage and occupancy in float32 are 16;
 * the host expands them (bindings/merge.c unpack_coverage: k / 64 and k / 512, exact). The
 * voxel's coordinates are not written: the host has them from its linear index. */
#include <pv/grid.h>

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
    /* the mask as 8 words, word z holding byte y (bit x) of cells (x, y, z) */
    ulong mw[8] = {0, 0, 0, 0, 0, 0, 0, 0};
    uint s0 = vox_start[i], s1 = s0 + vox_count[i];
    for (uint s = s0; s < s1; ++s) {
        uint a = aux[s];
        if (a & PV_REC_MASK) {
            const __global uint *mk = masks + 16 * (size_t)mref[s];
            for (int k = 0; k < 8; ++k) mw[k] |= (ulong)mk[2 * k] | ((ulong)mk[2 * k + 1] << 32);
        } else {
            uint l3 = a & 511u;
            mw[l3 >> 6] |= (ulong)1 << (l3 & 63u);
        }
    }
    const ulong lo = 0x0101010101010101UL;
    uint occ = 0u, cx = 0u, cy = 0u;
    ulong zor = 0;
    for (int z = 0; z < 8; ++z) {
        ulong w = mw[z];
        occ += (uint)pv_popcount64(w);
        ulong t = w | (w >> 4); t |= t >> 2; t |= t >> 1;
        cx += (uint)pv_popcount64(t & lo);          /* non-zero bytes: x columns of this z plane */
        ulong y = w | (w >> 32); y |= y >> 16; y |= y >> 8;
        cy += (uint)pv_popcount64(y & 0xffUL);      /* x positions any y row of this plane holds */
        zor |= w;                              /* (x, y) columns along z */
    }
    uint cz = (uint)pv_popcount64(zor);
    covocc[i] = cx | (cy << 7) | (cz << 14) | (occ << 21);
    uint bin = vox_bin[i];
    uint fb = brick_list[bin / PV_BV], v = bin % PV_BV;
    uint lb = fb / PV_NBB, br = fb % PV_NBB;
    uint bx = br % PV_NBS, by = (br / PV_NBS) % PV_NBS, bz = br / (PV_NBS * PV_NBS);
    uint vx = v % PV_BS, vy = (v / PV_BS) % PV_BS, vz = v / (PV_BS * PV_BS);
    int x = block_org[3 * lb] + (int)(bx * PV_BS + vx);
    int y = block_org[3 * lb + 1] + (int)(by * PV_BS + vy);
    int z = block_org[3 * lb + 2] + (int)(bz * PV_BS + vz);
    lin[i] = (ulong)x + (ulong)DX * ((ulong)y + (ulong)DY * (ulong)z);  /* the volume's sort key */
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
#define PV_PERM(s, w, d, o) if (w) for (uint k = 0u; k < w; ++k) d[(size_t)o + (size_t)w * i + k] = s[(size_t)w * j + k];
    PV_PERM(s0, w0, d0, o0) PV_PERM(s1, w1, d1, o1) PV_PERM(s2, w2, d2, o2) PV_PERM(s3, w3, d3, o3)
    PV_PERM(s4, w4, d4, o4) PV_PERM(s5, w5, d5, o5) PV_PERM(s6, w6, d6, o6)
#undef PV_PERM
}
