/* pv/grid.h: the block / brick / voxel / L3 index arithmetic of the sparse grid.
 *
 * Compile-time: PV_LOG2V (voxels per block = 2^PV_LOG2V). A batch holds up to
 * 2^32 / V^3 blocks; a sample's batch key is lb * V^3 + lv with lb the batch-local block
 * and lv = x + V*(y + V*z) the voxel inside it. Bricks of PV_BS^3 voxels (PV_BS = min(8, V))
 * are the unit of the counting sort, so its histogram grows with occupied bricks only:
 * 2 KiB a brick, about what a fiber crossing it leaves in samples (8^3 rather than 16^3,
 * which would cost 16 KiB of histogram per brick for the same few samples).
 */
#ifndef PV_GRID_H
#define PV_GRID_H
#include "common.h"

#ifndef PV_LOG2V
#error "PV_LOG2V must be defined"
#endif
#define PV_V (1u << PV_LOG2V)
#define PV_V3 (PV_V * PV_V * PV_V)
#if PV_LOG2V >= 3
#define PV_LOG2BS 3u
#else
#define PV_LOG2BS PV_LOG2V
#endif
#define PV_BS (1u << PV_LOG2BS)
#define PV_BV (PV_BS * PV_BS * PV_BS)          /* voxels per brick */
#define PV_NBS (PV_V >> PV_LOG2BS)             /* bricks per block edge */
#define PV_NBB (PV_NBS * PV_NBS * PV_NBS)      /* bricks per block */
#define PV_INVALID 0xffffffffu

/* A record (the unit the gather sorts) is one sample or several samples of one voxel with
 * the same weight and orientation word: aux = wq << 16 | low. Without PV_REC_MASK, low is
 * an L3 cell (bits 0-8) and the count - 1 (bits 9-14: 1 to 64 samples, all in that cell's
 * record; a plain sample has 0 there); with it, low is the sample count (14 bits) and the
 * cells are a 512-bit mask stored apart (16 words, bit l3 of word l3 / 32). A mask record
 * with PV_REC_LIST too is an orientation list (emit.cl, PV_LIST_RECORDS): samples of one
 * voxel and triangle with orientations of their own, one a sample at olist[orient ..
 * orient + count) (its orientation word holds the list's offset). */
#define PV_REC_MASK 0x8000u
#define PV_REC_LIST 0x4000u
PV_FN pv_u32 pv_rec_count(pv_u32 aux) { return (aux & PV_REC_MASK) ? (aux & 0x3fffu) : ((aux >> 9) & 63u) + 1u; }
PV_FN int pv_is_list(pv_u32 aux) { return (aux & (PV_REC_MASK | PV_REC_LIST)) == (PV_REC_MASK | PV_REC_LIST); }

/* brick of a block-local voxel index lv, and the voxel inside that brick */
PV_FN pv_u32 pv_brick_of(pv_u32 lv)
{
    pv_u32 x = lv & (PV_V - 1u), y = (lv >> PV_LOG2V) & (PV_V - 1u), z = lv >> (2u * PV_LOG2V);
    return (x >> PV_LOG2BS) + PV_NBS * ((y >> PV_LOG2BS) + PV_NBS * (z >> PV_LOG2BS));
}
PV_FN pv_u32 pv_in_brick(pv_u32 lv)
{
    pv_u32 m = PV_BS - 1u;
    pv_u32 x = lv & (PV_V - 1u), y = (lv >> PV_LOG2V) & (PV_V - 1u), z = lv >> (2u * PV_LOG2V);
    return (x & m) + PV_BS * ((y & m) + PV_BS * (z & m));
}

/* Upper-bound binary search: the index i with off[i] <= x < off[i+1], off of size n+1. */
PV_FN pv_u32 pv_find_segment(const PV_GLOBAL pv_u32 *off, pv_u32 n, pv_u32 x)
{
    pv_u32 lo = 0u, hi = n;
    while (hi - lo > 1u) {
        pv_u32 mid = (lo + hi) >> 1;
        if (off[mid] <= x) lo = mid; else hi = mid;
    }
    return lo;
}

/* hash lookup of a block key in the vertex map's table: its valid-block rank, or
 * PV_INVALID when the key is not a valid block */
PV_FN pv_u32 pv_block_rank(pv_u32 key, const PV_GLOBAL pv_u32 *table, const PV_GLOBAL pv_u32 *slot_rank, pv_u32 cap_mask)
{
    pv_u32 x = key;
    x ^= x >> 16; x *= 0x7feb352du; x ^= x >> 15; x *= 0x846ca68bu; x ^= x >> 16;
    pv_u32 s = x & cap_mask;
    for (pv_u32 probe = 0u; probe <= cap_mask; ++probe) {
        pv_u32 k = table[s];
        if (k == key) return slot_rank[s];
        if (k == PV_INVALID) return PV_INVALID;
        s = (s + 1u) & cap_mask;
    }
    return PV_INVALID;
}



/* The block-local voxel *lv and L3 cell *l3 of a sample at q (relative to the cell (ox, oy,
 * oz): a triangle's origin, pv/tri.h, or 0 for grid coordinates) in voxel (ix, iy, iz) of
 * the batch-local block lb; returns lb. */
PV_FN pv_u32 pv_place_in_block(float qx, float qy, float qz, int ox, int oy, int oz, int ix, int iy, int iz, pv_u32 lb,
                               const PV_GLOBAL int *block_org, pv_u32 *lv, pv_u32 *l3)
{
    int bx = block_org[3 * lb], by = block_org[3 * lb + 1], bz = block_org[3 * lb + 2];
    *lv = (pv_u32)(ix - bx) + PV_V * ((pv_u32)(iy - by) + PV_V * (pv_u32)(iz - bz));
    int cx = pv_clampi(pv_ifloor((qx - (float)(ix - ox)) * 8.0f), 0, 7);
    int cy = pv_clampi(pv_ifloor((qy - (float)(iy - oy)) * 8.0f), 0, 7);
    int cz = pv_clampi(pv_ifloor((qz - (float)(iz - oz)) * 8.0f), 0, 7);
    *l3 = (pv_u32)cx + 8u * ((pv_u32)cy + 8u * (pv_u32)cz);
    return lb;
}

/* A sample at grid position q in a block found by hash lookup, with a one-entry memo of the
 * last block key looked up and its batch-local block (*mkey, *mlb; start with PV_INVALID,
 * PV_INVALID, or a known key and block): consecutive samples mostly share a block, so most
 * skip the lookup. The same results as without: the lookup is a function of the key.
 * Returns the batch-local block, or PV_INVALID when the sample belongs to another batch. */
PV_FN pv_u32 pv_place_sample_memo(float qx, float qy, float qz, int ox, int oy, int oz, int DX, int DY, int DZ,
                                  pv_u32 *mkey, pv_u32 *mlb,
                                  const PV_GLOBAL pv_u32 *table, const PV_GLOBAL pv_u32 *slot_rank, pv_u32 cap_mask,
                                  pv_u32 NBX, pv_u32 NBY, pv_u32 r0, pv_u32 r1, const PV_GLOBAL int *block_org,
                                  pv_u32 *lv, pv_u32 *l3)
{
    int ix = pv_clampi(ox + pv_ifloor(qx), 0, DX - 1), iy = pv_clampi(oy + pv_ifloor(qy), 0, DY - 1),
        iz = pv_clampi(oz + pv_ifloor(qz), 0, DZ - 1);
    pv_u32 bk = ((pv_u32)ix >> PV_LOG2V) + NBX * (((pv_u32)iy >> PV_LOG2V) + NBY * ((pv_u32)iz >> PV_LOG2V));
    if (bk != *mkey) {
        pv_u32 rank = pv_block_rank(bk, table, slot_rank, cap_mask);
        *mlb = (rank != PV_INVALID && rank >= r0 && rank < r1) ? rank - r0 : PV_INVALID;
        *mkey = bk;
    }
    if (*mlb == PV_INVALID) return PV_INVALID;
    return pv_place_in_block(qx, qy, qz, ox, oy, oz, ix, iy, iz, *mlb, block_org, lv, l3);
}

/* Where a sample at q goes in its batch (both emitters; q relative to the cell (ox, oy, oz),
 * 0 for grid coordinates): its voxel (o + floor(q), clamped to the grid), the voxel's block -- lb_fixed, or with lookup = 1 from the hash set
 * unless its key is home_key (whose batch-local block, or PV_INVALID, is lb_fixed) -- and, when that block is one of the batch's ranks [r0, r1), the block-local voxel *lv
 * and the L3 cell *l3 (clamped voxels use the edge cell). Returns the batch-local block, or
 * PV_INVALID when the sample belongs to another batch. */
PV_FN pv_u32 pv_place_sample(float qx, float qy, float qz, int ox, int oy, int oz, int DX, int DY, int DZ,
                             pv_u32 lb_fixed, pv_u32 home_key, const int lookup,
                             const PV_GLOBAL pv_u32 *table, const PV_GLOBAL pv_u32 *slot_rank, pv_u32 cap_mask,
                             pv_u32 NBX, pv_u32 NBY, pv_u32 r0, pv_u32 r1, const PV_GLOBAL int *block_org,
                             pv_u32 *lv, pv_u32 *l3)
{
    if (lookup) {  /* home_key's block is lb_fixed: the memo, kept for this sample only */
        pv_u32 mkey = home_key, mlb = lb_fixed;
        return pv_place_sample_memo(qx, qy, qz, ox, oy, oz, DX, DY, DZ, &mkey, &mlb, table, slot_rank, cap_mask, NBX,
                                    NBY, r0, r1, block_org, lv, l3);
    }
    int ix = pv_clampi(ox + pv_ifloor(qx), 0, DX - 1), iy = pv_clampi(oy + pv_ifloor(qy), 0, DY - 1),
        iz = pv_clampi(oz + pv_ifloor(qz), 0, DZ - 1);
    return pv_place_in_block(qx, qy, qz, ox, oy, oz, ix, iy, iz, lb_fixed, block_org, lv, l3);
}

#endif /* PV_GRID_H */
