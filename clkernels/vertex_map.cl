/* vertex_map.cl: stage 1 (paper §3.1): which L1 blocks each node can touch, the valid
 * block set (a hash set of block keys, no dense grid, so memory follows the nodes and not
 * the resolution), and the node list of every valid block.
 *
 * Block key = bx + NBX*(by + NBY*bz) (< 2^32 - 1, checked by the host).
 * Nodes here are triangles in grid units (voxel = 1), 12 floats each (pv/tri.h); a node touches a block
 * when the triangle overlaps the block's box grown by `grow` (voxels): the grown-box
 * distance test, which absorbs float rounding of the sample positions. */
#include <pv/tri.h>
#include <pv/grid.h>

PV_FN void pv_tri_blocks(const __global float *tri, uint t, uint NBX, uint NBY, uint NBZ, float grow,
                         int *lo, int *hi, pv_vec3 *a, pv_vec3 *b, pv_vec3 *c, int *org)
{
    /* corners from the triangle's origin cell org (pv/tri.h); blocks: floor((org + x) / V),
     * computed as (org + floor(x)) >> log2 V, exact */
    *a = pv_tri_corner(tri, t, 0); *b = pv_tri_corner(tri, t, 1); *c = pv_tri_corner(tri, t, 2);
    pv_tri_org(tri, t, &org[0], &org[1], &org[2]);
    int nb[3] = {(int)NBX, (int)NBY, (int)NBZ};
    float mn[3] = {pv_fminf(a->x, pv_fminf(b->x, c->x)), pv_fminf(a->y, pv_fminf(b->y, c->y)), pv_fminf(a->z, pv_fminf(b->z, c->z))};
    float mx[3] = {pv_fmaxf(a->x, pv_fmaxf(b->x, c->x)), pv_fmaxf(a->y, pv_fmaxf(b->y, c->y)), pv_fmaxf(a->z, pv_fmaxf(b->z, c->z))};
    for (int k = 0; k < 3; ++k) {
        int l = org[k] + (int)pv_floorf(mn[k] - grow), h = org[k] + (int)pv_floorf(mx[k] + grow);
        lo[k] = l < 0 ? 0 : pv_mini(l >> PV_LOG2V, nb[k] - 1);
        hi[k] = h < 0 ? 0 : pv_mini(h >> PV_LOG2V, nb[k] - 1);
    }
}

/* The centre of block (x, y, z) from the origin cell org */
PV_FN pv_vec3 pv_block_centre(int x, int y, int z, const int *org)
{
    const int V = (int)PV_V;
    return pv_v3((float)(x * V - org[0]) + 0.5f * (float)V, (float)(y * V - org[1]) + 0.5f * (float)V,
                 (float)(z * V - org[2]) + 0.5f * (float)V);
}

/* One work-item per triangle: number of blocks it touches (0 for skipped triangles). */
__kernel void tri_block_count(const uint n_tri,
                              __global const float *tri,     /* (m, 12) corners from their origin cell (pv/tri.h) */
                              __global const uint *tri_n,    /* (m,) samples; 0 = skipped */
                              const uint NBX, const uint NBY, const uint NBZ,
                              const float grow,
                              __global uint *count,          /* (m,) blocks touched */
                              __global uint *single)         /* (m,) the block key where one, else PV_INVALID */
{
    uint t = get_global_id(0);
    if (t >= n_tri) return;
    if (tri_n[t] == 0u) { count[t] = 0u; single[t] = PV_INVALID; return; }
    int lo[3], hi[3], org[3];
    pv_vec3 a, b, c;
    pv_tri_blocks(tri, t, NBX, NBY, NBZ, grow, lo, hi, &a, &b, &c, org);
    float hV = 0.5f * (float)PV_V;
    pv_vec3 h = pv_v3(hV + grow, hV + grow, hV + grow);
    uint k = 0u, key = PV_INVALID;
    for (int z = lo[2]; z <= hi[2]; ++z)
        for (int y = lo[1]; y <= hi[1]; ++y)
            for (int x = lo[0]; x <= hi[0]; ++x) {
                pv_vec3 ctr = pv_block_centre(x, y, z, org);
                if (pv_tri_box_overlap(a, b, c, ctr, h)) {
                    ++k;
                    key = (uint)x + NBX * ((uint)y + NBY * (uint)z);
                }
            }
    count[t] = k;
    single[t] = k == 1u ? key : PV_INVALID;
}

/* One work-item per triangle: write its (block key, node) pairs from offset[t]. */
__kernel void tri_block_write(const uint n_tri,
                              __global const float *tri,
                              __global const uint *tri_n,
                              const uint NBX, const uint NBY, const uint NBZ,
                              const float grow,
                              __global const uint *offset,   /* (m,) exclusive prefix of count */
                              __global uint *pair_key,       /* (P,) block key */
                              const uint node_base,          /* global id of triangle 0 */
                              __global uint *pair_node)      /* (P,) node id (node_base + t) */
{
    uint t = get_global_id(0);
    if (t >= n_tri || tri_n[t] == 0u) return;
    int lo[3], hi[3], org[3];
    pv_vec3 a, b, c;
    pv_tri_blocks(tri, t, NBX, NBY, NBZ, grow, lo, hi, &a, &b, &c, org);
    float hV = 0.5f * (float)PV_V;
    pv_vec3 h = pv_v3(hV + grow, hV + grow, hV + grow);
    uint o = offset[t];
    for (int z = lo[2]; z <= hi[2]; ++z)
        for (int y = lo[1]; y <= hi[1]; ++y)
            for (int x = lo[0]; x <= hi[0]; ++x) {
                pv_vec3 ctr = pv_block_centre(x, y, z, org);
                if (pv_tri_box_overlap(a, b, c, ctr, h)) {
                    pair_key[o] = (uint)x + NBX * ((uint)y + NBY * (uint)z);
                    pair_node[o] = node_base + t;
                    ++o;
                }
            }
}

/* ---- hash set of block keys (open addressing, linear probing, 32-bit CAS) ---------- */

PV_FN uint pv_hash32(uint x)
{
    x ^= x >> 16; x *= 0x7feb352du; x ^= x >> 15; x *= 0x846ca68bu; x ^= x >> 16;
    return x;
}

/* One work-item per pair: insert its key; count pairs per slot. */
__kernel void hash_insert(const uint n_pairs,
                          __global const uint *pair_key,
                          const uint cap_mask,               /* capacity - 1 (power of two) */
                          __global uint *table,              /* (cap,) keys, PV_INVALID = empty */
                          __global uint *slot_count,         /* (cap,) pairs per slot */
                          __global uint *pair_slot)          /* (P,) */
{
    uint p = get_global_id(0);
    if (p >= n_pairs) return;
    uint key = pair_key[p];
    uint s = pv_hash32(key) & cap_mask;
    for (;;) {
        uint prev = atomic_cmpxchg(&table[s], PV_INVALID, key);
        if (prev == PV_INVALID || prev == key) break;
        s = (s + 1u) & cap_mask;
    }
    pair_slot[p] = s;
    pv_atomic_inc(&slot_count[s]);
}

/* One work-item per slot: append occupied keys to a list (any order; the host sorts). */
__kernel void hash_compact(const uint cap,
                           __global const uint *table,
                           __global uint *n_out,
                           __global uint *out)
{
    uint s = get_global_id(0);
    if (s >= cap || table[s] == PV_INVALID) return;
    out[pv_atomic_inc(n_out)] = table[s];
}

/* One work-item per slot: rank of its key in the sorted valid-block list. */
__kernel void hash_rank(const uint cap,
                        __global const uint *table,
                        __global const uint *slot_count,
                        __global const uint *sorted_keys,    /* (B,) ascending */
                        const uint n_blocks,
                        __global uint *slot_rank,            /* (cap,) */
                        __global uint *block_count)          /* (B,) pairs per block */
{
    uint s = get_global_id(0);
    if (s >= cap) return;
    uint key = table[s];
    if (key == PV_INVALID) return;
    uint lo = 0u, hi = n_blocks;
    while (hi - lo > 1u) {
        uint mid = (lo + hi) >> 1;
        if (sorted_keys[mid] <= key) lo = mid; else hi = mid;
    }
    slot_rank[s] = lo;
    block_count[lo] = slot_count[s];
}

/* One work-item per pair: place its node in its block's node list. The order inside a
 * block depends on atomics; every later reduction is order-independent (integer sums,
 * bit ORs, counted modes), so results stay bit-identical. */
__kernel void pair_scatter(const uint n_pairs,
                           __global const uint *pair_slot,
                           __global const uint *pair_node,
                           __global const uint *slot_rank,
                           __global const uint *block_offset,  /* (B+1,) */
                           __global uint *cursor,              /* (B,) zeroed */
                           __global uint *node_list)           /* (P,) */
{
    uint p = get_global_id(0);
    if (p >= n_pairs) return;
    uint r = slot_rank[pair_slot[p]];
    node_list[block_offset[r] + pv_atomic_inc(&cursor[r])] = pair_node[p];
}
