/* pv/cover.h: a leaf voxel's L3 occupancy from its records, its packed coverage counts and
 * its linear index (coverage.cl voxel_coverage; fit.cl voxel_fit8_cov, which does the same
 * while it reads the records for the fit). OpenCL only.
 *
 * The mask is 64 bytes, byte y + 8z holding the 8 cells along x, kept as 8 words (one a z
 * plane): a column along x is a non-zero byte; along y, the OR of the 8 bytes of a z plane;
 * along z, the OR of the 8 words. */
#ifndef PV_COVER_H
#define PV_COVER_H
#include <pv/grid.h>

/* Record (aux word a, payload slot ref) into the mask mw: a multi-sample record's 512-bit
 * mask from masks[16 ref], else the one cell of its L3 index. */
PV_FN void pv_cover_add(ulong *mw, uint a, uint ref, __global const uint *masks)
{
    if (a & PV_REC_MASK) {
        const __global uint *mk = masks + 16 * (size_t)ref;
        for (int k = 0; k < 8; ++k) mw[k] |= (ulong)mk[2 * k] | ((ulong)mk[2 * k + 1] << 32);
    } else {
        uint l3 = a & 511u;
        mw[l3 >> 6] |= (ulong)1 << (l3 & 63u);
    }
}

/* cx | cy << 7 | cz << 14 | occ << 21: columns of 64 along x, y, z that hold an occupied
 * cell, and occupied cells of 512 */
PV_FN uint pv_cover_pack(const ulong *mw)
{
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
        zor |= w;                                   /* (x, y) columns along z */
    }
    uint cz = (uint)pv_popcount64(zor);
    return cx | (cy << 7) | (cz << 14) | (occ << 21);
}

/* x + DX (y + DY z) of the voxel at compacted bin `bin` (brick rank * PV_BV + voxel in brick) */
PV_FN ulong pv_voxel_lin(uint bin, __global const uint *brick_list, __global const int *block_org, uint DX, uint DY)
{
    uint fb = brick_list[bin / PV_BV], v = bin % PV_BV;
    uint lb = fb / PV_NBB, br = fb % PV_NBB;
    uint bx = br % PV_NBS, by = (br / PV_NBS) % PV_NBS, bz = br / (PV_NBS * PV_NBS);
    uint vx = v % PV_BS, vy = (v / PV_BS) % PV_BS, vz = v / (PV_BS * PV_BS);
    int x = block_org[3 * lb] + (int)(bx * PV_BS + vx);
    int y = block_org[3 * lb + 1] + (int)(by * PV_BS + vy);
    int z = block_org[3 * lb + 2] + (int)(bz * PV_BS + vz);
    return (ulong)x + (ulong)DX * ((ulong)y + (ulong)DY * (ulong)z);
}

#endif /* PV_COVER_H */
