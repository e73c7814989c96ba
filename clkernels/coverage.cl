/* coverage.cl: stage 5 (paper §3.5, eq. 12): one work-item per leaf voxel, its 512-bit L3
 * occupancy, occupancy = occupied cells / 512, per-axis coverage = fraction of the 64 L3
 * columns along each axis that hold an occupied cell (the projections onto the yz, xz
 * and xy planes), and its global voxel coordinates.
 *
 * The mask is 64 bytes, byte y + 8z holding the 8 cells along x: a column along x is a
 * non-zero byte; along y, the OR of the 8 bytes of a z-plane; along z, the OR over z. */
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
                             __global int *coords,             /* (n_vox, 3) */
                             __global float *coverage,         /* (n_vox, 3) */
                             __global float *occupancy)        /* (n_vox,) */
{
    uint i = get_global_id(0);
    if (i >= n_vox) return;
    uint mw[16];
    for (int k = 0; k < 16; ++k) mw[k] = 0u;
    uint s0 = vox_start[i], s1 = s0 + vox_count[i];
    for (uint s = s0; s < s1; ++s) {
        uint a = aux[s];
        if (a & PV_REC_MASK) {
            const __global uint *mk = masks + 16 * (size_t)mref[s];
            for (int k = 0; k < 16; ++k) mw[k] |= mk[k];
        } else {
            uint l3 = a & 511u;
            mw[l3 >> 5] |= 1u << (l3 & 31u);
        }
    }
    uchar m[64];  /* byte b holds cells 8b .. 8b + 7 */
    for (int k = 0; k < 64; ++k) m[k] = (uchar)(mw[k >> 2] >> (8 * (k & 3)));
    uint occ = 0u, cx = 0u, cy = 0u, cz = 0u;
    uchar zor[8] = {0, 0, 0, 0, 0, 0, 0, 0};
    for (int z = 0; z < 8; ++z) {
        uchar yor = 0;
        for (int y = 0; y < 8; ++y) {
            uchar b = m[y + 8 * z];
            occ += popcount((uint)b);
            cx += (b != 0);
            yor |= b;
            zor[y] |= b;
        }
        cy += popcount((uint)yor);
    }
    for (int y = 0; y < 8; ++y) cz += popcount((uint)zor[y]);
    coverage[3 * i] = (float)cx / 64.0f;
    coverage[3 * i + 1] = (float)cy / 64.0f;
    coverage[3 * i + 2] = (float)cz / 64.0f;
    occupancy[i] = (float)occ / 512.0f;
    uint bin = vox_bin[i];
    uint fb = brick_list[bin / PV_BV], v = bin % PV_BV;
    uint lb = fb / PV_NBB, br = fb % PV_NBB;
    uint bx = br % PV_NBS, by = (br / PV_NBS) % PV_NBS, bz = br / (PV_NBS * PV_NBS);
    uint vx = v % PV_BS, vy = (v / PV_BS) % PV_BS, vz = v / (PV_BS * PV_BS);
    coords[3 * i] = block_org[3 * lb] + (int)(bx * PV_BS + vx);
    coords[3 * i + 1] = block_org[3 * lb + 1] + (int)(by * PV_BS + vy);
    coords[3 * i + 2] = block_org[3 * lb + 2] + (int)(bz * PV_BS + vz);
}
