/* emit.cl: stage 2c (paper §3.2, Table 1): sample emission, merged into records.
 *
 * One work-group a chunk of PV_TRI_CHUNK consecutive samples of the batch's selected triangles
 * (small triangles share a chunk; a large one's samples are cut into chunks band by band,
 * pv_sample_j). Sample j of triangle t is a rotated low-discrepancy point (pv/tri.h
 * pv_lattice_point)
 * through Heitz's square-to-triangle map. Its block is the triangle's own when the triangle
 * touches one block (emit_tri), else it comes from the vertex map's hash set per sample
 * (emit_tri_multi); a sample whose block belongs to another batch is skipped here and kept
 * by that batch, so every sample lands exactly once.
 *
 * A chunk's samples fall in few voxels and, on a flat-shaded triangle, share weight,
 * orientation and material, so work-item 0 merges them in a small cache of PV_AGG_SLOTS
 * (voxel, orientation, triangle) entries, each with its sample count and its 512-bit L3
 * mask (found by a voxel's offset in the chunk's box, pv_merge_direct, where entries are
 * (voxel, triangle): flat shading and orientation lists; else by a hashed index,
 * pv_agg_add), and writes one record an entry (pv/grid.h, PV_REC_*): the later stages read records,
 * not samples (bunny at 256: 19.8 M samples, 0.8 M records). Every per-voxel reduction
 * downstream sums integers or ORs bits, so a record of c samples gives the same bits as its
 * c samples would. Records go to consecutive slots from counters[0] (one atomic a flush, in
 * whole cache lines, the padding marked PV_INVALID; the record order is left to the atomics,
 * which no later stage depends on); a record of more
 * than one sample stores its mask at masks[16 * mref] (slots from counters[16], a line apart;
 * one that finds the mask_cap slots taken is written as inline records instead, one a cell
 * with its share of the count: the same sums and cells; the host counts them).
 * Positions are float32, from each triangle's origin cell (pv/tri.h); the voxel is
 * origin + floor(p), clamped to the grid.
 *
 * Options: PV_MATERIALS (per-triangle material ids), PV_NORMAL_MAP (tangent-space map
 * through UVs; needs the per-triangle TBN frame); PV_MAP_NO_LOOKUP, for the benchmark that
 * prices the map's lookup alone (benchmarks/bench_map_cost.py): a mapped mesh's samples
 * keep their triangle's orientation but go through the same orientation lists. */
/* No fused multiply-adds: sample positions must be the same bits on every device and in
 * the numpy reference (pyvox/reference/voxelize.py). */
#pragma OPENCL FP_CONTRACT OFF
#include <pv/tri.h>
#include <pv/grid.h>
#include <pv/texel.h>

#ifndef PV_TRI_CHUNK
#define PV_TRI_CHUNK 64
#endif
/* 32 entries (and a 128-slot hashed index, PV_AGG_HASH_BITS below): fewer evictions than 16
 * and 64, so fewer records (helmet 256: 3.55 M -> 2.88 M, emission -6%, gather -20%; bunny
 * 512: 4.17 M -> 3.88 M) */
#ifndef PV_AGG_SLOTS
#define PV_AGG_SLOTS 32
#endif
/* The merge visits a chunk's samples with stride PV_MERGE_S (PV_MERGE_ORDER, a transpose of
 * the chunk as (PV_TRI_CHUNK / S) x S): see pv_emit_group. */
#ifndef PV_MERGE_S
#define PV_MERGE_S 8u  /* 8 with chunks of 512 (4 with 256): helmet 256 records 2.14 M -> 1.93 M, wall -5% */
#endif
#define PV_MERGE_ORDER(v) (((v) % (PV_TRI_CHUNK / PV_MERGE_S)) * PV_MERGE_S + (v) / (PV_TRI_CHUNK / PV_MERGE_S))
/* the direct merge (pv_merge_direct) where entries are (voxel, triangle): flat-shaded chunks and
 * orientation lists; -DPV_MERGE_HASHED (and the old orientation key): the hashed one alone */
#if (!defined(PV_NORMAL_MAP) || defined(PV_LIST_RECORDS)) && !defined(PV_MERGE_HASHED) && !defined(PV_MERGE_KEYS_ORIENT)
#define PV_DIRECT
#endif
#define PV_REC_PAD 16u
#define PV_REC_INLINE_MAX 64u
#if PV_TRI_CHUNK > 16383
#error "PV_TRI_CHUNK > 16383: a mask record's count has 14 bits"
#endif
#if PV_AGG_SLOTS % PV_REC_PAD != 0 || PV_AGG_SLOTS > 255
/* a full cache's flush fills whole lines (the host's slot bound pads one flush a chunk);
 * entries are uchar */
#error "PV_AGG_SLOTS must be a multiple of PV_REC_PAD and at most 255"
#endif

#define PV_EMIT_ARGS \
    const uint r0, const uint r1, __global const uint *table, __global const uint *slot_rank, \
    const uint cap_mask, const uint NBX, const uint NBY, __global const int *block_org, \
    const int DX, const int DY, const int DZ, __global const float *tri, __global const uint *tri_n, \
    __global const uint *tri_wq, __global const uint *tri_orient, __global const float *tri_rot, \
    __global const uint *tri_mat, __global const float *tri_uv, __global const float *tri_tbn, \
    __global const PV_TEXEL *nmap, const int map_w, const int map_h, __global const int *tri_map, \
    __global uint *skey, __global uint *aux, __global uint *orient, __global uint *mat, __global uint *mref, \
    __global uint *masks, const uint mask_cap, __global uint *counters, __global uint *brick_flag, __global uint *olist, \
    const uint list_end
#define PV_EMIT_PASS r0, r1, table, slot_rank, cap_mask, NBX, NBY, block_org, DX, DY, DZ, tri, tri_n, tri_wq, \
    tri_orient, tri_rot, tri_mat, tri_uv, tri_tbn, nmap, map_w, map_h, tri_map, skey, aux, orient, mat, mref, masks, \
    mask_cap, counters, brick_flag, olist, list_end

#ifdef PV_MAP_U8
#define PV_TEXEL uint  /* r | g << 8 | b << 16 (pv/texel.h) */
#else
#define PV_TEXEL float
#endif

#ifdef PV_NORMAL_MAP
/* Several maps (PV_MULTI_MAP: a mesh's parts, or several meshes, each with its own texture):
 * their texels one after another in nmap, and each triangle's map as tri_map[3 t ..] =
 * (width, height, first texel); one map: the kernel's map_w, map_h from texel 0. */
#ifdef PV_MULTI_MAP
#define PV_MAP_W(t) tri_map[3 * (size_t)(t)]
#define PV_MAP_H(t) tri_map[3 * (size_t)(t) + 1]
#define PV_MAP_O(t) tri_map[3 * (size_t)(t) + 2]
#else
#define PV_MAP_W(t) map_w
#define PV_MAP_H(t) map_h
#define PV_MAP_O(t) 0
#endif

/* The normal map's direction at barycentrics (b0, b1) of triangle t (bilinear, repeat); where
 * the map's vector is zero (a (0.5, 0.5, 0.5) texel), the word fb: the face's own orientation. */
PV_FN uint pv_map_orient(uint t, float b0, float b1, __global const float *tri_uv, __global const float *tri_tbn,
                         __global const PV_TEXEL *nmap, const int map_w, const int map_h, __global const int *tri_map,
                         const uint fb)
{
    const int mw = PV_MAP_W(t), mh = PV_MAP_H(t);
    const size_t mo = (size_t)PV_MAP_O(t);
    float b2 = 1.0f - b0 - b1;
    float u = tri_uv[6 * t] * b0 + tri_uv[6 * t + 2] * b1 + tri_uv[6 * t + 4] * b2;
    float v = tri_uv[6 * t + 1] * b0 + tri_uv[6 * t + 3] * b1 + tri_uv[6 * t + 5] * b2;
    /* repeat wrapping; image row 0 is the top (v = 1) */
    float fx = pv_fracf(u) * (float)mw - 0.5f, fy = (1.0f - pv_fracf(v)) * (float)mh - 0.5f;
    int x0 = pv_ifloor(fx), y0 = pv_ifloor(fy);
    float ax = fx - (float)x0, ay = fy - (float)y0;
    float m[3] = {0.0f, 0.0f, 0.0f};
    for (int dy = 0; dy < 2; ++dy)
        for (int dx = 0; dx < 2; ++dx) {
#ifdef PV_MAP_MODULO
            int xx = (x0 + dx) % mw, yy = (y0 + dy) % mh;
            xx += (xx < 0) ? mw : 0; yy += (yy < 0) ? mh : 0;
#else
            /* x0 lies in [-1, mw - 1] (fx in [-0.5, mw - 0.5]), so x0 + dx is at most
             * one texel outside: a compare wraps it, where % is an integer division
             * (eight a sample) */
            int xx = x0 + dx, yy = y0 + dy;
            xx += (xx < 0) ? mw : ((xx >= mw) ? -mw : 0);
            yy += (yy < 0) ? mh : ((yy >= mh) ? -mh : 0);
#endif
            float wgt = (dx ? ax : 1.0f - ax) * (dy ? ay : 1.0f - ay);
#ifdef PV_MAP_U8
            uint tx = nmap[mo + (size_t)yy * (size_t)mw + (size_t)xx];
            m[0] += wgt * pv_u8_unit(tx & 255u); m[1] += wgt * pv_u8_unit((tx >> 8) & 255u);
            m[2] += wgt * pv_u8_unit(tx >> 16);
#else
            __global const float *px = nmap + 3 * (mo + (size_t)yy * (size_t)mw + (size_t)xx);
            m[0] += wgt * px[0]; m[1] += wgt * px[1]; m[2] += wgt * px[2];
#endif
        }
    pv_vec3 T = pv_load3(tri_tbn, 3 * t), Bt = pv_load3(tri_tbn, 3 * t + 1), N = pv_load3(tri_tbn, 3 * t + 2);
    const float ta = 2.0f * m[0] - 1.0f, tb = 2.0f * m[1] - 1.0f, tc = 2.0f * m[2] - 1.0f;
    pv_vec3 d = pv_add3(pv_add3(pv_scale3(T, ta), pv_scale3(Bt, tb)), pv_scale3(N, tc));
    /* the map's vector zero (|v| < 1e-6 in tangent space: rounding of a (0.5, 0.5, 0.5) texel's
     * weights leaves ~1e-7 of an arbitrary direction; 8-bit maps have none below 1 / 255), or
     * pv_normalize3's zero: the face's own orientation */
    if (!(ta * ta + tb * tb + tc * tc > 1e-12f) || !(pv_dot3(d, d) > 1e-30f)) return fb;
    return pv_oct_encode(pv_normalize3(d));
}

/* Whether the map covers triangle t: MeshNodes._assemble writes a zero frame for the faces
 * it does not (another mesh's, a glTF part without the texture), which keep tri_orient. */
PV_FN int pv_tri_mapped(uint t, __global const float *tri_tbn)
{
    const __global float *n = tri_tbn + 9 * (size_t)t + 6;
    return n[0] != 0.0f || n[1] != 0.0f || n[2] != 0.0f;
}
#endif

/* The cache of one work-item: PV_AGG_SLOTS (key, orientation) entries.
 *
 * With PV_LIST_RECORDS (a normal map: nearly every sample has an orientation of its own, so
 * (voxel, orientation, triangle) entries stay single), an entry is a (voxel, triangle) and
 * keeps no orientation: the cache lists the samples since its last flush (orientation, cell,
 * entry), and a flush writes an entry of c >= 2 samples as one orientation-list record
 * (pv/grid.h PV_REC_LIST: count, mask, weight) whose c orientations go to olist in the
 * order they came. The gather then sorts one record where it sorted up to c, and the fit
 * sums the list's runs of equal orientations: the same integer terms as records of one
 * orientation each, the same bits. */
#ifndef PV_AGG_HASH_BITS
#define PV_AGG_HASH_BITS 7
#endif
#define PV_AGG_HASH (1u << PV_AGG_HASH_BITS)
typedef struct {
    uint key[PV_AGG_SLOTS], o[PV_AGG_SLOTS], cnt[PV_AGG_SLOTS], l3[PV_AGG_SLOTS], sel[PV_AGG_SLOTS];
    uint mask[PV_AGG_SLOTS][16];
    uint used;
    uchar idx[PV_AGG_HASH]; /* entry + 1 by a hash of (key, orientation, triangle); 0: none */
#ifdef PV_LIST_RECORDS
    uint diff[PV_AGG_SLOTS];     /* an entry's samples' orientations xor its first's, or-ed: 0, all one */
    uint bo[PV_TRI_CHUNK];       /* the samples since the last flush: orientation, */
    ushort bl[PV_TRI_CHUNK];     /* L3 cell */
    uchar be[PV_TRI_CHUNK];      /* and entry */
    uint nb;
#endif
} pv_agg;

PV_FN void pv_agg_init(pv_agg *a)
{
    a->used = 0u;
    for (uint h = 0u; h < PV_AGG_HASH; ++h) a->idx[h] = (uchar)0;
#ifdef PV_LIST_RECORDS
    a->nb = 0u;
#endif
}

PV_FN uint pv_mask_cells(const uint *m)
{
    uint k = 0u;
    for (int w = 0; w < 16; ++w) k += pv_popcount(m[w]);
    return k;
}

/* The records of an entry of c samples over k cells that found no mask slot: one inline
 * record a cell, the first cell's carrying the surplus c - k + 1 (PV_REC_INLINE_MAX a record). */
PV_FN uint pv_split_records(uint c, uint k)
{
    return (k - 1u) + (c - k + PV_REC_INLINE_MAX) / PV_REC_INLINE_MAX;
}

#define PV_MERGE_ARGS __global const uint *sel_tri, __global const uint *tri_wq, __global const uint *tri_mat, \
    __global uint *skey, __global uint *aux, __global uint *orient, __global uint *mat, __global uint *mref, \
    __global uint *masks, const uint mask_cap, __global uint *counters, __global uint *brick_flag, __global uint *olist, \
    const uint list_end
#define PV_MERGE_PASS sel_tri, tri_wq, tri_mat, skey, aux, orient, mat, mref, masks, mask_cap, counters, brick_flag, olist, \
    list_end

/* Record slot g: voxel key k, orientation word o, aux word a, triangle t's material. */
#ifdef PV_MATERIALS
#define PV_PUT_REC(g, k, o, a, t) do { skey[g] = (k); orient[g] = (o); aux[g] = (a); mat[g] = tri_mat[t]; } while (0)
#else
#define PV_PUT_REC(g, k, o, a, t) do { skey[g] = (k); orient[g] = (o); aux[g] = (a); } while (0)
#endif

/* nrec record slots for a flush of n entries, from counters[0]: in whole 64-byte lines
 * (PV_REC_PAD records, the padding marked PV_INVALID) when no entry was split, so that no
 * two work-groups write one line (sharing lines between cores costs more than the emission
 * itself); a flush that split records is not padded (the host's slot bound counts one
 * padding a chunk). Returns the first slot. */
PV_FN uint pv_rec_slots(uint nrec, uint n, __global uint *counters, __global uint *skey)
{
    uint n_pad = (nrec == n) ? ((n + PV_REC_PAD - 1u) & ~(PV_REC_PAD - 1u)) : nrec;
    uint g = pv_atomic_add(&counters[0], n_pad);
    for (uint i = nrec; i < n_pad; ++i) skey[g + i] = PV_INVALID;
    return g;
}

#ifdef PV_LIST_RECORDS
/* Write the cache's entries as records and empty it (orientation lists). An entry of c >= 2
 * samples takes a mask slot and the c olist words from its record's orientation word: its
 * samples' orientations in the order they came (runs of equal ones, a normal map's flat
 * texels, stay together: the fit adds a run as one term). An entry that finds no mask slot
 * or no list room (olist past list_end) becomes one inline record a sample instead: the
 * same terms and cells, exact (the host counts them). */
PV_FN void pv_agg_flush(pv_agg *a, PV_MERGE_ARGS)
{
    uint n = a->used, nm = 0u;
    if (n == 0u) return;
    uint lpos[PV_AGG_SLOTS], mslot[PV_AGG_SLOTS];
    uchar uni[PV_AGG_SLOTS];  /* every sample of the entry has its first one's orientation */
    for (uint i = 0u; i < n; ++i) {
        nm += (a->cnt[i] > 1u); lpos[i] = mslot[i] = PV_INVALID;
#ifndef PV_LIST_UNIFORM_AS_LISTS
        uni[i] = (uchar)(a->diff[i] == 0u);
#else
        uni[i] = (uchar)0;  /* every entry a list, as before */
#endif
    }
    uint ms = nm ? pv_atomic_add(&counters[16], nm) : 0u;
    uint avail = (ms >= mask_cap) ? 0u : min(nm, mask_cap - ms);
    uint words = 0u, seen = 0u;
    for (uint i = 0u; i < n; ++i)
        if (a->cnt[i] > 1u && seen++ < avail) {
            mslot[i] = ms + seen - 1u;
            if (!uni[i]) { lpos[i] = words; words += a->cnt[i]; }
        }
    if (words) {  /* the lists' words: one atomic a flush (counters[32], a line of its own) */
        uint lo = pv_atomic_add(&counters[32], words);
        int room = lo <= list_end && words <= list_end - lo;
        for (uint i = 0u; i < n; ++i)
            if (lpos[i] != PV_INVALID) lpos[i] = room ? lpos[i] + lo : PV_INVALID;
    }
    /* an entry of c >= 2 samples with a mask slot: one orientation (a normal map's texels of
     * one value; a third of the helmet's lists at 512) a mask record of count c, the terms
     * c x its term of a list of c equal words, the same bits; else a list with room; else
     * one inline record a sample */
    uint nrec = 0u;
    for (uint i = 0u; i < n; ++i)
        nrec += (a->cnt[i] > 1u && !(mslot[i] != PV_INVALID && uni[i]) && lpos[i] == PV_INVALID) ? a->cnt[i] : 1u;
    uint g = pv_rec_slots(nrec, n, counters, skey);
    for (uint i = 0u; i < n; ++i) {
        uint k = a->key[i], t = sel_tri[a->sel[i]], wq = tri_wq[t];
        uint c = a->cnt[i];
        brick_flag[(k >> (3u * PV_LOG2V)) * PV_NBB + pv_brick_of(k & (PV_V3 - 1u))] = 1u;
        if (c > 1u && mslot[i] != PV_INVALID && (uni[i] || lpos[i] != PV_INVALID)) {
            uint m = mslot[i];
            if (uni[i]) PV_PUT_REC(g, k, a->o[i], c | PV_REC_MASK | (wq << 16), t);
            else PV_PUT_REC(g, k, lpos[i], c | PV_REC_MASK | PV_REC_LIST | (wq << 16), t);
            mref[g] = m;
            for (int w = 0; w < 16; ++w) masks[16 * (size_t)m + w] = a->mask[i][w];
            ++g;
        } else if (c > 1u) {  /* no slot or room: one record a sample (its orientation and cell) */
            for (uint j = 0u; j < a->nb; ++j) {
                if (a->be[j] != (uchar)i) continue;
                PV_PUT_REC(g, k, a->bo[j], (uint)a->bl[j] | (wq << 16), t);
                ++g;
            }
        } else {
            PV_PUT_REC(g, k, a->o[i], a->l3[i] | (wq << 16), t);
            ++g;
        }
    }
    for (uint j = 0u; j < a->nb; ++j) {  /* each list's orientations, in the order they came */
        uint e = a->be[j];
        if (lpos[e] != PV_INVALID) olist[lpos[e]++] = a->bo[j];
    }
    pv_agg_init(a);
}
#else
/* Write the cache's entries as records and empty it. */
PV_FN void pv_agg_flush(pv_agg *a, PV_MERGE_ARGS)
{
    uint n = a->used, nm = 0u;
    if (n == 0u) return;
    for (uint i = 0u; i < n; ++i) nm += (a->cnt[i] > 1u);
    uint ms = nm ? pv_atomic_add(&counters[16], nm) : 0u;
    /* entries past the mask slots are written as inline records instead (same sums, same
     * cells: exact; the host sizes the next batch's slots from the count) */
    uint avail = (ms >= mask_cap) ? 0u : min(nm, mask_cap - ms);
    uint nrec = 0u, seen = 0u;
    for (uint i = 0u; i < n; ++i) {
        if (a->cnt[i] > 1u && seen++ >= avail) nrec += pv_split_records(a->cnt[i], pv_mask_cells(a->mask[i]));
        else nrec += 1u;
    }
    uint g = pv_rec_slots(nrec, n, counters, skey);
    seen = 0u;
    for (uint i = 0u; i < n; ++i) {
        uint k = a->key[i], t = sel_tri[a->sel[i]], wq = tri_wq[t];
        uint c = a->cnt[i];
        brick_flag[(k >> (3u * PV_LOG2V)) * PV_NBB + pv_brick_of(k & (PV_V3 - 1u))] = 1u;
        if (c > 1u && seen++ < avail) {
            PV_PUT_REC(g, k, a->o[i], c | PV_REC_MASK | (wq << 16), t);
            mref[g] = ms;
            for (int w = 0; w < 16; ++w) masks[16 * (size_t)ms + w] = a->mask[i][w];
            ++ms; ++g;
            continue;
        }
        /* inline records: one a cell; the first cell also takes the surplus */
        if (c == 1u) {
            PV_PUT_REC(g, k, a->o[i], a->l3[i] | (wq << 16), t);
            ++g;
            continue;
        }
        uint take = c - (pv_mask_cells(a->mask[i]) - 1u);
        for (int w = 0; w < 16; ++w) {
            uint bits = a->mask[i][w];
            while (bits) {
                uint l3 = 32u * (uint)w + (uint)(31 - pv_clz(bits & (0u - bits)));  /* lowest set bit */
                bits &= bits - 1u;
                while (take) {
                    uint q = min(take, PV_REC_INLINE_MAX);
                    PV_PUT_REC(g, k, a->o[i], l3 | ((q - 1u) << 9) | (wq << 16), t);
                    ++g; take -= q;
                }
                take = 1u;
            }
        }
    }
    pv_agg_init(a);
}
#endif

/* A new entry for (voxel kk, orientation ko, triangle ks), first cell kl, at index slot h
 * (flushing a full cache first); its mask is cleared here, not tested for on every later
 * sample (emission -5 to -10% on flat-shaded meshes). Returns the entry. */
PV_FN uint pv_agg_new(pv_agg *a, uint h, uint kk, uint ko, uint kl, uint ks, PV_MERGE_ARGS)
{
    if (a->used == PV_AGG_SLOTS)
        pv_agg_flush(a, PV_MERGE_PASS);
    uint e = a->used;
    a->key[e] = kk; a->o[e] = ko; a->cnt[e] = 0u; a->l3[e] = kl; a->sel[e] = ks;
#ifdef PV_LIST_RECORDS
    a->diff[e] = 0u;
#endif
    for (int w = 0; w < 16; ++w) a->mask[e][w] = 0u;
    a->used = e + 1u;
    a->idx[h] = (uchar)(e + 1u);
    return e;
}

/* Sample (voxel key kk, orientation ko, L3 cell kl, selected triangle ks) into the cache:
 * one entry a (voxel, orientation, triangle), since a triangle's weight and material are its
 * own (with orientation lists, a (voxel, triangle): every sample is listed). The entry is
 * found by one probe of a direct-mapped index, with no test of the previous sample's entry
 * first: consecutive samples alternate between a chunk's few voxels, so that test
 * mispredicted more than the probe costs (emission -11% bunny 512, -10% potted plant 512,
 * interleaved A/B; the same records). A colliding key takes the slot; the entry it displaced
 * stays and may get a twin: two records of one (voxel, orientation, triangle) sum to the
 * bits of one. A one-sample entry's record keeps its cell in l3 (its mask is not read). */
PV_FN void pv_agg_add(pv_agg *a, uint kk, uint ko, uint kl, uint ks, PV_MERGE_ARGS)
{
#if defined(PV_AGG_LINEAR) && !defined(PV_LIST_RECORDS)
    /* the scan of the entries the hashed index replaced (tests build it) */
    uint e = 0u;
    while (e < a->used && (a->key[e] != kk || a->o[e] != ko || a->sel[e] != ks)) ++e;
    if (e == a->used)
        e = pv_agg_new(a, 0u, kk, ko, kl, ks, PV_MERGE_PASS);
#else
#if defined(PV_LIST_RECORDS) || (!defined(PV_NORMAL_MAP) && !defined(PV_MERGE_KEYS_ORIENT))
    /* lists: the orientation is not part of the key; flat shading: it is the triangle's
     * (tri_orient[t]), so (voxel, triangle) decides it and one compare less a sample */
    uint h = ((kk * 0x9E3779B1u) ^ (ks * 0xC2B2AE3Du)) >> (32 - PV_AGG_HASH_BITS);
    uint e = (uint)a->idx[h] - 1u;
    if (e >= a->used || a->key[e] != kk || a->sel[e] != ks)
#else
    uint h = ((kk * 0x9E3779B1u) ^ (ko * 0x85EBCA77u) ^ (ks * 0xC2B2AE3Du)) >> (32 - PV_AGG_HASH_BITS);
    uint e = (uint)a->idx[h] - 1u;
    if (e >= a->used || a->key[e] != kk || a->o[e] != ko || a->sel[e] != ks)
#endif
        e = pv_agg_new(a, h, kk, ko, kl, ks, PV_MERGE_PASS);
#endif
#ifdef PV_LIST_RECORDS
    a->bo[a->nb] = ko; a->bl[a->nb] = (ushort)kl; a->be[a->nb] = (uchar)e; ++a->nb;
    a->diff[e] |= ko ^ a->o[e];
#endif
    a->cnt[e] += 1u;
    a->mask[e][kl >> 5] |= 1u << (kl & 31u);
}

/* The order a triangle's n samples are cut into chunks: position p -> point index j, a
 * bijection of [0, n). Point j's u1 is the radical inverse of j, whose top kb bits are the
 * bit reversal of j's low kb bits, and its u0 is (j + 0.5) / n: the points j = r + K m
 * (K = 2^kb, r fixed) lie in one band of u1, 1/K high, in the order of u0. Positions run
 * through band 0's points, then band 1's, ..., so a chunk of PV_TRI_CHUNK consecutive
 * positions is a tile of the square about 1/K wide and 1/K high for K^2 ~ n / PV_TRI_CHUNK
 * (in plain order, a strip 1/K^2 wide across the whole square): a compact patch of the
 * triangle, fewer voxels a chunk, so fewer records. The set of points is the same, so
 * every sum and the volume are the same bits. The largest K with K^2 PV_TRI_CHUNK <= n
 * keeps a band's Q = n / K points at least PV_TRI_CHUNK (a chunk spans at most two bands);
 * band r holds Q + 1 points for r < R = n mod K, else Q. */
PV_FN uint pv_band_bits(uint n)
{
#ifdef PV_PLAIN_ORDER
    return 0u;
#else
    uint q = n / PV_TRI_CHUNK;
    return q ? (31u - clz(q)) >> 1 : 0u;
#endif
}

/* Position p's band r and its index m in the band (p = first position of band r + m), and
 * the band's size *cnt. */
PV_FN void pv_band_of(uint p, uint n, uint kb, uint *r, uint *m, uint *cnt)
{
    uint Q = n >> kb, R = n & ((1u << kb) - 1u), big = R * (Q + 1u);
    if (p < big) {
        *r = p / (Q + 1u); *m = p - *r * (Q + 1u); *cnt = Q + 1u;
    } else {
        uint q2 = p - big, rr = q2 / Q;
        *r = R + rr; *m = q2 - rr * Q; *cnt = Q;
    }
}

PV_FN uint pv_sample_j(uint p, uint n)
{
    if (n < 4u * PV_TRI_CHUNK) return p;  /* pv_band_bits' K = 1 in one compare (chunks of small triangles ask per lane) */
    uint kb = pv_band_bits(n), r, m, cnt;
    if (!kb) return p;
    pv_band_of(p, n, kb, &r, &m, &cnt);
    return r + (m << kb);
}

/* pv_sample_j of the eight positions p0 .. p0 + 7 of one triangle (all below n). */
/* The point indices of positions d on from one at index m of band r (cnt points, K = 2^kb):
 * past the band's end, band r + 1's first points. */
PV_FN uint8 pv_band_j8(uint r, uint m, uint cnt, uint kb, uint8 d)
{
    uint8 mm = (uint8)(m) + d;
    return (mm >= (uint8)(cnt)) ? (uint8)(r + 1u) + ((mm - (uint8)(cnt)) << kb) : (uint8)(r) + (mm << kb);
}

PV_FN uint8 pv_sample_j8(uint p0, uint n)
{
    const uint8 d = (uint8)(0u, 1u, 2u, 3u, 4u, 5u, 6u, 7u);
    uint kb = (n < 4u * PV_TRI_CHUNK) ? 0u : pv_band_bits(n), r, m, cnt;
    if (!kb) return (uint8)(p0) + d;
    pv_band_of(p0, n, kb, &r, &m, &cnt);
    return pv_band_j8(r, m, cnt, kb, d);
}

/* The order work-item 0 visits a chunk's samples in: a chunk over several (small) triangles
 * keeps the plain order (transposing it would alternate between its triangles); a chunk of
 * one triangle is visited transposed, samples PV_MERGE_S apart first. Their point indices
 * share their low bits, so their radical inverses share their top bits (one band of u1)
 * while u0 steps by S / n: neighbours on the triangle, mostly in one voxel, so a voxel's
 * samples come together and its entry is seldom evicted before its last sample, where
 * consecutive samples alternate across the square (u1 jumps by 1/2 each step). The order is
 * the merge's only: the records hold the same samples, so the sums and the volume are the
 * same bits (fewer records: potted plant 01 at 512, 11.4 M -> 4.75 M with 16 entries and
 * stride 4). */
#define PV_VISIT(v, transpose) ((transpose) ? PV_MERGE_ORDER(v) : (v))

/* One work-group a chunk of PV_TRI_CHUNK consecutive samples of the selected triangles (the
 * host packs small triangles together: sample s is sample s - sel_start[i] of triangle
 * sel_tri[i]). Each work-item places its sample -- straight-line code the work-group loop
 * runs well -- into local memory; work-item 0 then merges the chunk into records.
 * lookup = 0 (a compile-time constant after inlining): every selected triangle touches one
 * block, sel_lb[i]; lookup = 1: the block comes from the hash set per sample, except for
 * the block of the triangle's centroid (key sel_home[i], batch-local sel_lb[i] or PV_INVALID). */
PV_FN void pv_emit_group(const uint n_sel, const uint n_total, __global const uint *sel_tri,
                         __global const uint *sel_start, __global const uint *sel_lb, __global const uint *sel_home,
                         __global const uint *chunk_first, const int lookup,
                         __local uint *lkey, __local uint *lo, __local uint *ll3, __local uint *lsel, PV_EMIT_ARGS)
{
    uint c = get_group_id(0), lid = get_local_id(0);
    uint s = c * PV_TRI_CHUNK + lid;
    uint key = PV_INVALID, o = 0u, l3 = 0u, i = chunk_first[c];
    if (s < n_total) {
        while (i + 1u < n_sel && sel_start[i + 1u] <= s) ++i;
        uint t = sel_tri[i], n = tri_n[t], j = pv_sample_j(s - sel_start[i], n);
        float rx = tri_rot[2 * t], ry = tri_rot[2 * t + 1];
        pv_vec3 A = pv_tri_corner(tri, t, 0), B = pv_tri_corner(tri, t, 1), C = pv_tri_corner(tri, t, 2);
        pv_vec3 CA = pv_sub3(A, C), CB = pv_sub3(B, C);
        int ox, oy, oz;
        pv_tri_org(tri, t, &ox, &oy, &oz);
        float u0, u1, b0, b1;
        pv_lattice_point(j, n, rx, ry, &u0, &u1);
        pv_square_to_triangle(u0, u1, &b0, &b1);
        /* relative to vertex C keeps the small terms exact before the one large add */
        pv_vec3 q = pv_add3(C, pv_add3(pv_scale3(CA, b0), pv_scale3(CB, b1)));
        uint lv;
        uint lb = pv_place_sample(q.x, q.y, q.z, ox, oy, oz, DX, DY, DZ, sel_lb[i], lookup ? sel_home[i] : PV_INVALID, lookup, table, slot_rank,
                                  cap_mask, NBX, NBY, r0, r1, block_org, &lv, &l3);
        if (lb != PV_INVALID) {
            key = lb * PV_V3 + lv;
            o = tri_orient[t];
#if defined(PV_NORMAL_MAP) && !defined(PV_MAP_NO_LOOKUP)
            if (pv_tri_mapped(t, tri_tbn)) o = pv_map_orient(t, b0, b1, tri_uv, tri_tbn, nmap, map_w, map_h, tri_map, o);
#endif
        }
    }
    lkey[lid] = key; lo[lid] = o; ll3[lid] = l3; lsel[lid] = i;
    barrier(CLK_LOCAL_MEM_FENCE);
    if (lid != 0u) return;
    pv_agg a;
    pv_agg_init(&a);
    const int transpose = lsel[0] == lsel[PV_TRI_CHUNK - 1];
    for (uint v = 0u; v < PV_TRI_CHUNK; ++v) {
        uint k = PV_VISIT(v, transpose);
        if (lkey[k] != PV_INVALID) pv_agg_add(&a, lkey[k], lo[k], ll3[k], lsel[k], PV_MERGE_PASS);
    }
    pv_agg_flush(&a, PV_MERGE_PASS);
}

/* ---- One work-item a chunk, eight samples a step (CPU devices) ------------------------
 * The same samples, cells, orientations and merge as pv_emit_group, for devices where a
 * work-group runs as a loop over its work-items (PoCL's CPU device, which does not vectorize
 * that loop): a chunk of one triangle is placed eight samples at a time in float8 / int8
 * (OpenCL vector types vectorize on every device), lane for lane the same float32 operations
 * as pv_lattice_point, pv_square_to_triangle and pv_place_sample; a chunk of several small
 * triangles is placed one sample at a time. The samples then go through the same merge. */
#define PV_A8 __attribute__((aligned(32)))  /* whole uint8 stores (PoCL's vstore8 is a call) */

PV_FN int8 pv_ifloor8(float8 x) { int8 i = convert_int8(x); return i + (x < convert_float8(i)); }  /* pv_ifloor */
PV_FN float8 pv_frac8(float8 x) { return x - convert_float8(pv_ifloor8(x)); }                       /* pv_fracf */
PV_FN int8 pv_clamp8(int8 x, int lo, int hi)
{
    x = x < (int8)(lo) ? (int8)(lo) : x;
    return x > (int8)(hi) ? (int8)(hi) : x;
}
PV_FN float8 pv_lattice_u1_8(uint8 j, uint8 kb)  /* pv_lattice_u1 */
{
    uint8 i = j & (((uint8)(1u) << kb) - 1u);
    i = (i << 16) | (i >> 16);
    i = ((i & 0x00ff00ffu) << 8) | ((i & 0xff00ff00u) >> 8);
    i = ((i & 0x0f0f0f0fu) << 4) | ((i & 0xf0f0f0f0u) >> 4);
    i = ((i & 0x33333333u) << 2) | ((i & 0xccccccccu) >> 2);
    i = ((i & 0x55555555u) << 1) | ((i & 0xaaaaaaaau) >> 1);
    i |= ((j >> kb) * 2654435769u) >> kb;
    return convert_float8(i >> 8) * (1.0f / 16777216.0f);  /* pv_u01 */
}

#if defined(PV_NORMAL_MAP) && !defined(PV_MAP_MODULO)
PV_FN float8 pv_fabs8(float8 x) { return as_float8(as_uint8(x) & 0x7fffffffu); }
PV_FN float8 pv_sign8(float8 x) { return as_float8((as_uint8(x) & 0x80000000u) | 0x3f800000u); }  /* copysign(1, x) */

/* pv_map_orient for eight samples, lane for lane the same operations: lane l of triangle
 * uv UV[k] (tri_uv[6 t + k]) and frame F[k] (tri_tbn[9 t + k]), its map's size (MW, MH) and
 * first texel MO; the texels are read one lane at a time */
#ifdef PV_MULTI_MAP
typedef int8 pv_msize;  /* a lane's map */
#define PV_MSIZE_F(x) convert_float8(x)
#else
typedef int pv_msize;  /* the one map: scalars, as before there were several */
#define PV_MSIZE_F(x) ((float)(x))
#endif
PV_FN uint8 pv_map_orient8x(float8 b0, float8 b1, const float8 *UV, const float8 *F, __global const PV_TEXEL *nmap,
                            const pv_msize MW, const pv_msize MH, const pv_msize MO, const uint8 fb)
{
    float8 b2 = 1.0f - b0 - b1;
    float8 u = UV[0] * b0 + UV[2] * b1 + UV[4] * b2;
    float8 v = UV[1] * b0 + UV[3] * b1 + UV[5] * b2;
    float8 fx = pv_frac8(u) * PV_MSIZE_F(MW) - 0.5f, fy = (1.0f - pv_frac8(v)) * PV_MSIZE_F(MH) - 0.5f;
    int8 x0 = pv_ifloor8(fx), y0 = pv_ifloor8(fy);
    float8 ax = fx - convert_float8(x0), ay = fy - convert_float8(y0);
    /* the four taps written out (a loop over them kept the sums on the stack and issued
     * the loads one tap at a time); the sums in the loop's order: (0,0), (1,0), (0,1), (1,1) */
    int8 x1 = x0 + 1, y1 = y0 + 1;
    x0 = x0 < 0 ? x0 + MW : (x0 >= MW ? x0 - MW : x0);
    y0 = y0 < 0 ? y0 + MH : (y0 >= MH ? y0 - MH : y0);
    x1 = x1 < 0 ? x1 + MW : (x1 >= MW ? x1 - MW : x1);
    y1 = y1 < 0 ? y1 + MH : (y1 >= MH ? y1 - MH : y1);
    int8 r0 = y0 * MW + MO, r1 = y1 * MW + MO;  /* the host keeps every texel index below 2^31 */
    int i00[8] PV_A8, i10[8] PV_A8, i01[8] PV_A8, i11[8] PV_A8;
    *(int8 *)i00 = r0 + x0; *(int8 *)i10 = r0 + x1; *(int8 *)i01 = r1 + x0; *(int8 *)i11 = r1 + x1;
    float8 w00 = (1.0f - ax) * (1.0f - ay), w10 = ax * (1.0f - ay), w01 = (1.0f - ax) * ay, w11 = ax * ay;
#ifdef PV_MAP_U8
    uint t00[8] PV_A8, t10[8] PV_A8, t01[8] PV_A8, t11[8] PV_A8;
    for (int l = 0; l < 8; ++l) {
        t00[l] = nmap[(size_t)i00[l]]; t10[l] = nmap[(size_t)i10[l]];
        t01[l] = nmap[(size_t)i01[l]]; t11[l] = nmap[(size_t)i11[l]];
    }
#define PV_TAP8(T, sh) pv_u8_unit8((*(uint8 *)(T) >> (sh)) & 255u)
    float8 m0 = (((float8)(0.0f) + w00 * PV_TAP8(t00, 0)) + w10 * PV_TAP8(t10, 0)) + w01 * PV_TAP8(t01, 0);
    m0 = m0 + w11 * PV_TAP8(t11, 0);
    float8 m1 = (((float8)(0.0f) + w00 * PV_TAP8(t00, 8)) + w10 * PV_TAP8(t10, 8)) + w01 * PV_TAP8(t01, 8);
    m1 = m1 + w11 * PV_TAP8(t11, 8);
    float8 m2 = (((float8)(0.0f) + w00 * PV_TAP8(t00, 16)) + w10 * PV_TAP8(t10, 16)) + w01 * PV_TAP8(t01, 16);
    m2 = m2 + w11 * PV_TAP8(t11, 16);
#undef PV_TAP8
#else
    float p[4][3][8] PV_A8;
    for (int l = 0; l < 8; ++l) {
        __global const float *q00 = nmap + 3 * (size_t)i00[l], *q10 = nmap + 3 * (size_t)i10[l];
        __global const float *q01 = nmap + 3 * (size_t)i01[l], *q11 = nmap + 3 * (size_t)i11[l];
        for (int c = 0; c < 3; ++c) { p[0][c][l] = q00[c]; p[1][c][l] = q10[c]; p[2][c][l] = q01[c]; p[3][c][l] = q11[c]; }
    }
#define PV_TAP8(k, c) (*(float8 *)p[k][c])
    float8 m0 = ((((float8)(0.0f) + w00 * PV_TAP8(0, 0)) + w10 * PV_TAP8(1, 0)) + w01 * PV_TAP8(2, 0)) + w11 * PV_TAP8(3, 0);
    float8 m1 = ((((float8)(0.0f) + w00 * PV_TAP8(0, 1)) + w10 * PV_TAP8(1, 1)) + w01 * PV_TAP8(2, 1)) + w11 * PV_TAP8(3, 1);
    float8 m2 = ((((float8)(0.0f) + w00 * PV_TAP8(0, 2)) + w10 * PV_TAP8(1, 2)) + w01 * PV_TAP8(2, 2)) + w11 * PV_TAP8(3, 2);
#undef PV_TAP8
#endif
    float8 a = 2.0f * m0 - 1.0f, b = 2.0f * m1 - 1.0f, c = 2.0f * m2 - 1.0f;
    float8 dx = (F[0] * a + F[3] * b) + F[6] * c, dy = (F[1] * a + F[4] * b) + F[7] * c, dz = (F[2] * a + F[5] * b) + F[8] * c;
    /* pv_normalize3 */
    float8 l2 = dx * dx + dy * dy + dz * dz;
    int8 ok = (l2 > 1e-30f) & (a * a + b * b + c * c > 1e-12f);  /* pv_map_orient's zero tests */
    float8 inv = 1.0f / pv_sqrt8(l2);
    float8 nx = ok ? dx * inv : (float8)(0.0f), ny = ok ? dy * inv : (float8)(0.0f), nz = ok ? dz * inv : (float8)(1.0f);
    /* pv_oct_encode */
    float8 sa = pv_fabs8(nx) + pv_fabs8(ny) + pv_fabs8(nz);
    float8 x = nx / sa, y = ny / sa;
    float8 ox = (1.0f - pv_fabs8(y)) * pv_sign8(x), oy = (1.0f - pv_fabs8(x)) * pv_sign8(y);
    int8 low = nz < 0.0f;
    x = low ? ox : x;
    y = low ? oy : y;
    float8 hx = x * 0.5f + 0.5f, hy = y * 0.5f + 0.5f;
    hx = hx > 0.0f ? hx : (float8)(0.0f); hx = hx < 1.0f ? hx : (float8)(1.0f);
    hy = hy > 0.0f ? hy : (float8)(0.0f); hy = hy < 1.0f ? hy : (float8)(1.0f);
    uint8 q = convert_uint8(hx * PV_OCT_SCALE + 0.5f) | (convert_uint8(hy * PV_OCT_SCALE + 0.5f) << 16);  /* floor of a positive */
    return ok ? q : fb;  /* a zero vector: the face's own orientation (pv_map_orient) */
}

/* pv_map_orient8x for eight samples of triangle t */
PV_FN uint8 pv_map_orient8(uint t, float8 b0, float8 b1, __global const float *tri_uv, __global const float *tri_tbn,
                           __global const PV_TEXEL *nmap, const int map_w, const int map_h, __global const int *tri_map,
                           const uint fb)
{
    float8 UV[6], F[9];
    for (int k = 0; k < 6; ++k) UV[k] = (float8)(tri_uv[6 * t + k]);
    for (int k = 0; k < 9; ++k) F[k] = (float8)(tri_tbn[9 * t + k]);
    return pv_map_orient8x(b0, b1, UV, F, nmap, (pv_msize)(PV_MAP_W(t)), (pv_msize)(PV_MAP_H(t)), (pv_msize)(PV_MAP_O(t)),
                           (uint8)(fb));
}

/* pv_map_orient8x for lane l's triangle tv[l] */
PV_FN uint8 pv_map_orient8v(const uint *tv, float8 b0, float8 b1, __global const float *tri_uv,
                            __global const float *tri_tbn, __global const PV_TEXEL *nmap, const int map_w, const int map_h,
                            __global const int *tri_map, const uint8 fb)
{
    float uv[6][8] PV_A8, f[9][8] PV_A8;
    for (int l = 0; l < 8; ++l) {
        for (int k = 0; k < 6; ++k) uv[k][l] = tri_uv[6 * tv[l] + k];
        for (int k = 0; k < 9; ++k) f[k][l] = tri_tbn[9 * tv[l] + k];
    }
    float8 UV[6], F[9];
    for (int k = 0; k < 6; ++k) UV[k] = *(float8 *)uv[k];
    for (int k = 0; k < 9; ++k) F[k] = *(float8 *)f[k];
#ifdef PV_MULTI_MAP
    int mw[8] PV_A8, mh[8] PV_A8, mo[8] PV_A8;
    for (int l = 0; l < 8; ++l) { mw[l] = PV_MAP_W(tv[l]); mh[l] = PV_MAP_H(tv[l]); mo[l] = PV_MAP_O(tv[l]); }
    return pv_map_orient8x(b0, b1, UV, F, nmap, *(int8 *)mw, *(int8 *)mh, *(int8 *)mo, fb);
#else
    return pv_map_orient8x(b0, b1, UV, F, nmap, map_w, map_h, 0, fb);
#endif
}
#endif

/* Eight samples placed (pv_lattice_point, pv_square_to_triangle, pv_place_sample's voxel and
 * cell): point indices j of fn with kb = pv_lattice_bits, rotations (rx, ry), vertex C and
 * edges CA = A - C, CB = B - C per lane, from the origin cell (Ox, Oy, Oz) (pv/tri.h). */
PV_FN void pv_place8(uint8 j, float8 fn, uint8 kb, float8 rx, float8 ry, float8 Cx, float8 Cy, float8 Cz, float8 Ax, float8 Ay,
                     float8 Az, float8 Bx, float8 By, float8 Bz, int8 Ox, int8 Oy, int8 Oz, int DX, int DY, int DZ,
                     float8 *b0, float8 *b1, int8 *ix, int8 *iy, int8 *iz, uint8 *l3)
{
    float8 u0 = pv_frac8((convert_float8(j) + 0.5f) / fn + rx);
    float8 u1 = pv_frac8(pv_lattice_u1_8(j, kb) + ry);
    float8 hx = 0.5f * u0, hy = 0.5f * u1;
    int8 up = u1 > u0;
    *b0 = up ? hx : u0 - hy;
    *b1 = up ? u1 - hx : hy;
    /* relative to vertex C keeps the small terms exact before the one large add */
    float8 qx = Cx + (Ax * *b0 + Bx * *b1), qy = Cy + (Ay * *b0 + By * *b1), qz = Cz + (Az * *b0 + Bz * *b1);
    *ix = pv_clamp8(Ox + pv_ifloor8(qx), 0, DX - 1);
    *iy = pv_clamp8(Oy + pv_ifloor8(qy), 0, DY - 1);
    *iz = pv_clamp8(Oz + pv_ifloor8(qz), 0, DZ - 1);
    int8 cx = pv_clamp8(pv_ifloor8((qx - convert_float8(*ix - Ox)) * 8.0f), 0, 7);
    int8 cy = pv_clamp8(pv_ifloor8((qy - convert_float8(*iy - Oy)) * 8.0f), 0, 7);
    int8 cz = pv_clamp8(pv_ifloor8((qz - convert_float8(*iz - Oz)) * 8.0f), 0, 7);
    *l3 = as_uint8(cx) + 8u * (as_uint8(cy) + 8u * as_uint8(cz));
}

/* pv_place_sample's block and the key of eight placed samples, a lane at a time: lane l's
 * batch-local block lb[l] or, with lookup, the hash set's unless its block is home[l] (the
 * triangle centroid's); lanes from n_live on get PV_INVALID. */
PV_FN uint8 pv_keys8(int8 ix, int8 iy, int8 iz, const uint *lb, const uint *home, const int lookup, uint n_live,
                     __global const uint *table, __global const uint *slot_rank, const uint cap_mask, const uint NBX,
                     const uint NBY, const uint r0, const uint r1, __global const int *block_org)
{
    uint bx[8] PV_A8, by[8] PV_A8, bz[8] PV_A8, kv[8] PV_A8;
    *(uint8 *)bx = as_uint8(ix); *(uint8 *)by = as_uint8(iy); *(uint8 *)bz = as_uint8(iz);
    for (int l = 0; l < 8; ++l) {
        uint kx = bx[l], ky = by[l], kz = bz[l], b = lb[l];
        if (lookup) {
            uint bk = (kx >> PV_LOG2V) + NBX * ((ky >> PV_LOG2V) + NBY * (kz >> PV_LOG2V));
            if (bk != home[l]) {
                uint rank = pv_block_rank(bk, table, slot_rank, cap_mask);
                b = (rank != PV_INVALID && rank >= r0 && rank < r1) ? rank - r0 : PV_INVALID;
            }
        }
        uint k = PV_INVALID;
        if (b != PV_INVALID && (uint)l < n_live)
            k = b * PV_V3 + (kx - (uint)block_org[3 * b]) +
                PV_V * ((ky - (uint)block_org[3 * b + 1]) + PV_V * (kz - (uint)block_org[3 * b + 2]));
        kv[l] = k;
    }
    return *(uint8 *)kv;
}

/* pv_keys8 for eight samples of one triangle (block lb, home key home): when every lane lies
 * in the home block (most steps) the keys in vector form, else lane by lane (pv_keys8,
 * whose scalar key stores the returned vector load waits on). */
PV_FN uint8 pv_keys8u(int8 ix, int8 iy, int8 iz, uint lb, uint home, uint n_live, __global const uint *table,
                      __global const uint *slot_rank, const uint cap_mask, const uint NBX, const uint NBY,
                      const uint r0, const uint r1, __global const int *block_org)
{
    uint8 ux = as_uint8(ix), uy = as_uint8(iy), uz = as_uint8(iz);
#ifndef PV_KEYS_PER_LANE
    uint8 bk = (ux >> PV_LOG2V) + NBX * ((uy >> PV_LOG2V) + NBY * (uz >> PV_LOG2V));
    if (all(bk == (uint8)(home))) {
        int8 live = (uint8)(0u, 1u, 2u, 3u, 4u, 5u, 6u, 7u) < (uint8)(n_live);
        if (lb == PV_INVALID) return (uint8)(PV_INVALID);
        uint ox = (uint)block_org[3 * lb], oy = (uint)block_org[3 * lb + 1], oz = (uint)block_org[3 * lb + 2];
        uint8 k = (uint8)(lb * PV_V3) + (ux - ox) + PV_V * ((uy - oy) + PV_V * (uz - oz));
        return live ? k : (uint8)(PV_INVALID);
    }
#endif
    uint lbv[8], hv[8];
    for (int l = 0; l < 8; ++l) { lbv[l] = lb; hv[l] = home; }
    return pv_keys8(ix, iy, iz, lbv, hv, 1, n_live, table, slot_rank, cap_mask, NBX, NBY, r0, r1, block_org);
}

/* The blocks a triangle's samples have fallen in so far (pv_keys8c): key, batch-local
 * block (PV_INVALID: another batch's) and origin, the home block first. */
#ifndef PV_BCACHE
#define PV_BCACHE 8
#endif
typedef struct {
    uint n, next, key[PV_BCACHE], lb[PV_BCACHE];
    int ox[PV_BCACHE], oy[PV_BCACHE], oz[PV_BCACHE];
} pv_bcache;

PV_FN void pv_bcache_init(pv_bcache *bc, uint home, uint lb, __global const int *block_org)
{
    bc->n = 1u; bc->next = 1u; bc->key[0] = home; bc->lb[0] = lb;
    bc->ox[0] = lb != PV_INVALID ? block_org[3 * lb] : 0;
    bc->oy[0] = lb != PV_INVALID ? block_org[3 * lb + 1] : 0;
    bc->oz[0] = lb != PV_INVALID ? block_org[3 * lb + 2] : 0;
}

/* pv_keys8u's keys with the triangle's blocks cached: a lane whose block is in the cache
 * takes its batch-local block and origin by vector compares and selects, where pv_keys8
 * probed the hash set and read the origin lane by lane; a lane whose block is not is
 * probed as before and its block cached (when full, in place of the oldest entry after
 * the home block's). The same keys (-DPV_KEYS_UNCACHED builds pv_keys8u, -DPV_KEYS_PER_LANE
 * pv_keys8: tests compare the three); emission -6% on the potted plant and the bunny at 512,
 * -8% on the dragon, interleaved A/B, where 37% of the plant's chunks are of triangles
 * that cross blocks. */
PV_FN uint8 pv_keys8c(int8 ix, int8 iy, int8 iz, pv_bcache *bc, uint n_live, __global const uint *table,
                      __global const uint *slot_rank, const uint cap_mask, const uint NBX, const uint NBY,
                      const uint r0, const uint r1, __global const int *block_org)
{
    uint8 ux = as_uint8(ix), uy = as_uint8(iy), uz = as_uint8(iz);
    uint8 bk = (ux >> PV_LOG2V) + NBX * ((uy >> PV_LOG2V) + NBY * (uz >> PV_LOG2V));
    int8 live = (uint8)(0u, 1u, 2u, 3u, 4u, 5u, 6u, 7u) < (uint8)(n_live);
    uint8 b = (uint8)(PV_INVALID);
    int8 ox = (int8)(0), oy = (int8)(0), oz = (int8)(0), found = (int8)(0);
    for (uint c = 0u; c < bc->n; ++c) {
        int8 m = bk == (uint8)(bc->key[c]);
        found |= m;
        b = m ? (uint8)(bc->lb[c]) : b;
        ox = m ? (int8)(bc->ox[c]) : ox; oy = m ? (int8)(bc->oy[c]) : oy; oz = m ? (int8)(bc->oz[c]) : oz;
    }
    if (any(live && !found)) {
        uint bkv[8] PV_A8, bv[8] PV_A8;
        int fv[8] PV_A8, oxv[8] PV_A8, oyv[8] PV_A8, ozv[8] PV_A8;
        *(uint8 *)bkv = bk; *(uint8 *)bv = b; *(int8 *)fv = found;
        *(int8 *)oxv = ox; *(int8 *)oyv = oy; *(int8 *)ozv = oz;
        for (uint l = 0u; l < min(n_live, 8u); ++l) {
            if (fv[l]) continue;
            uint key = bkv[l], c = 0u;
            while (c < bc->n && bc->key[c] != key) ++c;  /* an earlier lane of this step cached it */
            if (c == bc->n) {
                uint rank = pv_block_rank(key, table, slot_rank, cap_mask);
                uint lbk = (rank != PV_INVALID && rank >= r0 && rank < r1) ? rank - r0 : PV_INVALID;
                if (bc->n < PV_BCACHE) {
                    bc->n += 1u;
                } else {
                    c = bc->next;
                    bc->next = (bc->next + 1u == PV_BCACHE) ? 1u : bc->next + 1u;
                }
                bc->key[c] = key; bc->lb[c] = lbk;
                bc->ox[c] = lbk != PV_INVALID ? block_org[3 * lbk] : 0;
                bc->oy[c] = lbk != PV_INVALID ? block_org[3 * lbk + 1] : 0;
                bc->oz[c] = lbk != PV_INVALID ? block_org[3 * lbk + 2] : 0;
            }
            bv[l] = bc->lb[c]; oxv[l] = bc->ox[c]; oyv[l] = bc->oy[c]; ozv[l] = bc->oz[c];
        }
        b = *(uint8 *)bv; ox = *(int8 *)oxv; oy = *(int8 *)oyv; oz = *(int8 *)ozv;
    }
    uint8 k = b * (uint8)(PV_V3) + (ux - as_uint8(ox)) + PV_V * ((uy - as_uint8(oy)) + PV_V * (uz - as_uint8(oz)));
    return (live && b != (uint8)(PV_INVALID)) ? k : (uint8)(PV_INVALID);
}

/* One step of pv_emit_chunk: eight samples, point indices j, of triangle t (n samples,
 * rotation (rx, ry), vertex C, edges CA and CB, block lb and home key home, orientation ot)
 * placed into K, O and L3 at g; lanes from n_live on get PV_INVALID keys. */
PV_FN __attribute__((always_inline)) void pv_emit_step1(uint g, uint8 j, uint t, float fn, uint ks, float rx, float ry,
        pv_vec3 C, pv_vec3 CA, pv_vec3 CB, int ox, int oy, int oz, uint lb, uint home, uint ot, uint n_live,
        const int lookup, const int reuse,
        uint *K, uint *O, uint *L3, int *X, int *Y, int *Z, pv_bcache *bc, PV_EMIT_ARGS)
{
    float8 b0, b1;
    int8 ix, iy, iz;
    uint8 l3;
    pv_place8(j, (float8)(fn), (uint8)(ks), (float8)(rx), (float8)(ry), (float8)(C.x), (float8)(C.y), (float8)(C.z),
              (float8)(CA.x), (float8)(CA.y), (float8)(CA.z), (float8)(CB.x), (float8)(CB.y), (float8)(CB.z),
              (int8)(ox), (int8)(oy), (int8)(oz), DX, DY, DZ, &b0, &b1, &ix, &iy, &iz, &l3);
    *(uint8 *)(L3 + g) = l3;
#ifdef PV_DIRECT
    *(int8 *)(X + g) = ix; *(int8 *)(Y + g) = iy; *(int8 *)(Z + g) = iz;
#endif
    if (!lookup) {  /* the triangle's one block: the keys in vector form */
        int ox = block_org[3 * lb], oy = block_org[3 * lb + 1], oz = block_org[3 * lb + 2];
        uint8 lv = as_uint8(ix - ox) + PV_V * (as_uint8(iy - oy) + PV_V * as_uint8(iz - oz));
        int8 live = (uint8)(0u, 1u, 2u, 3u, 4u, 5u, 6u, 7u) < (uint8)(n_live);
        *(uint8 *)(K + g) = live ? (uint8)(lb * PV_V3) + lv : (uint8)(PV_INVALID);
    } else {
#if defined(PV_KEYS_UNCACHED) || defined(PV_KEYS_PER_LANE)
        *(uint8 *)(K + g) = pv_keys8u(ix, iy, iz, lb, home, n_live, table, slot_rank, cap_mask, NBX, NBY, r0, r1,
                                      block_org);
#else
        *(uint8 *)(K + g) = pv_keys8c(ix, iy, iz, bc, n_live, table, slot_rank, cap_mask, NBX, NBY, r0, r1, block_org);
#endif
    }
#if defined(PV_NORMAL_MAP) && defined(PV_MAP_NO_LOOKUP)
    *(uint8 *)(O + g) = (uint8)(ot);
#elif defined(PV_NORMAL_MAP) && !defined(PV_MAP_MODULO)
#ifdef PV_MAP_REUSE
    /* Not a setting (pyvox.voxelize.MAP_REUSE, benchmarks/bench_map_rate.py --reuse): where
     * the caller says the previous step was this triangle's eight samples and fewer than
     * PV_MAP_REUSE - 1 steps have reused its lookup (reuse), this step's lanes take those
     * words, lane for lane, so a triangle makes about 1 / PV_MAP_REUSE of its lookups and
     * still lists a word a sample. Chunk positions 8 apart are near on the triangle, not
     * neighbours: within a band u1 moves ~0.056 a step (the Kronecker sequence), a chain of
     * k - 1 copies k - 1 times that, and ~6% of steps cross the rotation's wrap or a band
     * edge and take a word from farther off; this first form prices the lookups' share of
     * the time, and its lobes are worse than a nearest-sample reuse's would be. New bits. */
    if (reuse) *(uint8 *)(O + g) = *(const uint8 *)(O + g - 8u); else
#elif !defined(PV_LOOKUP_EVERY_STEP)
    /* no lookups for a step whose every sample another batch keeps (a triangle across
     * batches is placed in each; the merges skip PV_INVALID keys, so their words are never
     * read; -DPV_LOOKUP_EVERY_STEP looks them up, tests compare the two) */
    if (all(*(const uint8 *)(K + g) == (uint8)(PV_INVALID))) *(uint8 *)(O + g) = (uint8)(ot); else
#endif
    *(uint8 *)(O + g) = pv_tri_mapped(t, tri_tbn) ? pv_map_orient8(t, b0, b1, tri_uv, tri_tbn, nmap, map_w, map_h, tri_map, ot)
                                                  : (uint8)(ot);
#elif defined(PV_NORMAL_MAP)
    {
        float fb0[8] PV_A8, fb1[8] PV_A8;
        *(float8 *)fb0 = b0; *(float8 *)fb1 = b1;
        const int mp = pv_tri_mapped(t, tri_tbn);
        for (int l = 0; l < 8; ++l)
            O[g + l] = mp ? pv_map_orient(t, fb0[l], fb1[l], tri_uv, tri_tbn, nmap, map_w, map_h, tri_map, ot) : ot;
    }
#else
    *(uint8 *)(O + g) = (uint8)(ot);
#endif
}

#ifdef PV_DIRECT
/* The direct merge, where entries are (voxel, triangle) (flat shading, orientation lists):
 * when a chunk's voxels fit a box of at most PV_DIRECT_SLOTS (a chunk is a compact tile of
 * a triangle, pv_sample_j, or a few small neighbouring triangles), a sample's entry is found
 * by its voxel's offset in the box, an index of the current triangle's entries (a chunk's
 * triangles come in order; the index is cleared at each), with no hashing or key compare:
 * a vector pass finds the box from the voxels pv_emit_step1 kept, a second the offsets,
 * and the scalar loop counts, sets the cell bit (and lists the orientation). One entry a
 * (voxel, triangle) -- the hashed merge may leave twins, so fewer records -- written as
 * the hashed merge's are: the same samples, counts, cells and lists, so the same sums and
 * bits downstream. Returns 0 (nothing done) when the box is larger; -DPV_MERGE_HASHED
 * builds the hashed merge alone (tests compare the two). */
#ifndef PV_DIRECT_SLOTS
#define PV_DIRECT_SLOTS 256
#endif
PV_FN int pv_min8i(int8 v)
{
    int4 h = v.lo < v.hi ? v.lo : v.hi;
    int2 q = h.lo < h.hi ? h.lo : h.hi;
    return q.x < q.y ? q.x : q.y;
}
PV_FN int pv_max8i(int8 v)
{
    int4 h = v.lo > v.hi ? v.lo : v.hi;
    int2 q = h.lo > h.hi ? h.lo : h.hi;
    return q.x > q.y ? q.x : q.y;
}

PV_FN __attribute__((always_inline)) int pv_merge_direct(const uint *K, const uint *L3, const uint *O, const uint *SEL,
        const int *X, const int *Y, const int *Z, const uint n_here, const int multi, pv_agg *a, PV_MERGE_ARGS)
{
    const uint8 inv = (uint8)(PV_INVALID);
    const int big = 1 << 30;
    int8 mnx = (int8)(big), mny = (int8)(big), mnz = (int8)(big), mxx = (int8)(-big), mxy = (int8)(-big), mxz = (int8)(-big);
    for (uint g = 0u; g < n_here; g += 8u) {
        int8 ok = *(const uint8 *)(K + g) != inv;
        int8 x = *(const int8 *)(X + g), y = *(const int8 *)(Y + g), z = *(const int8 *)(Z + g);
        mnx = ok && x < mnx ? x : mnx; mxx = ok && x > mxx ? x : mxx;
        mny = ok && y < mny ? y : mny; mxy = ok && y > mxy ? y : mxy;
        mnz = ok && z < mnz ? z : mnz; mxz = ok && z > mxz ? z : mxz;
    }
    const int x0 = pv_min8i(mnx), y0 = pv_min8i(mny), z0 = pv_min8i(mnz);
    if (x0 == big) return 1;  /* no sample of the chunk lands in this batch */
    const int bx = pv_max8i(mxx) - x0 + 1, by = pv_max8i(mxy) - y0 + 1, bz = pv_max8i(mxz) - z0 + 1;
    if (bx > PV_DIRECT_SLOTS || by > PV_DIRECT_SLOTS || bz > PV_DIRECT_SLOTS || bx * by * bz > PV_DIRECT_SLOTS) return 0;
    const int vol = bx * by * bz;
    uint S[PV_TRI_CHUNK] PV_A8;
    uchar idx[PV_DIRECT_SLOTS];  /* entry + 1 a box voxel, for the current triangle; 0: none yet */
    for (uint g = 0u; g < n_here; g += 8u) {  /* the box offsets */
        int8 x = *(const int8 *)(X + g) - x0, y = *(const int8 *)(Y + g) - y0, z = *(const int8 *)(Z + g) - z0;
        *(uint8 *)(S + g) = as_uint8(x + bx * (y + by * z));
    }
    for (int e = 0; e < vol; ++e) idx[e] = (uchar)0;
    uint cur = SEL[0];
    for (uint v = 0u; v < n_here; ++v) {
        uint k = K[v], l = L3[v];
        if (k == PV_INVALID) continue;
        if (multi && SEL[v] != cur) {  /* the next triangle (a chunk's come in order): new entries */
            cur = SEL[v];
            for (int f = 0; f < vol; ++f) idx[f] = (uchar)0;
        }
        uint o = S[v], e = idx[o];
        if (e == 0u) {
            if (a->used == PV_AGG_SLOTS) {  /* a full cache: written, and the index with it */
                pv_agg_flush(a, PV_MERGE_PASS);
                for (int f = 0; f < vol; ++f) idx[f] = (uchar)0;
            }
            e = pv_agg_new(a, 0u, k, O[v], l, cur, PV_MERGE_PASS) + 1u;  /* the first sample's, as pv_agg_add */
            idx[o] = (uchar)e;
        }
#ifdef PV_LIST_RECORDS  /* the sample's orientation for its entry's list, as pv_agg_add */
        a->bo[a->nb] = O[v]; a->bl[a->nb] = (ushort)l; a->be[a->nb] = (uchar)(e - 1u); ++a->nb;
        a->diff[e - 1u] |= O[v] ^ a->o[e - 1u];
#endif
        a->cnt[e - 1u] += 1u;
        a->mask[e - 1u][l >> 5] |= 1u << (l & 31u);
    }
    return 1;
}
#endif

/* MAP_REUSE: whether this step takes the previous step's words (same: the previous step was
 * this step's triangle's); rs counts the steps since the last lookup */
#ifdef PV_MAP_REUSE
#define PV_REUSE_STEP(same) (rs = ((same) && rs + 1u < PV_MAP_REUSE) ? rs + 1u : 0u)
#else
#define PV_REUSE_STEP(same) 0
#endif

PV_FN void pv_emit_chunk(const uint c, const uint n_sel, const uint n_total, __global const uint *sel_tri,
                         __global const uint *sel_start, __global const uint *sel_lb, __global const uint *sel_home,
                         __global const uint *chunk_first, const int lookup, PV_EMIT_ARGS)
{
    uint K[PV_TRI_CHUNK] PV_A8, O[PV_TRI_CHUNK] PV_A8, L3[PV_TRI_CHUNK] PV_A8, SEL[PV_TRI_CHUNK];
    int X[PV_TRI_CHUNK] PV_A8, Y[PV_TRI_CHUNK] PV_A8, Z[PV_TRI_CHUNK] PV_A8;  /* the voxels (PV_DIRECT) */
    const uint s0 = c * PV_TRI_CHUNK, i0 = chunk_first[c];
    const uint n_here = min((uint)PV_TRI_CHUNK, n_total - s0);
#ifdef PV_MAP_REUSE
    uint rs = 0u;
#endif
    const int single = i0 + 1u >= n_sel || sel_start[i0 + 1u] >= s0 + n_here;
    if (single) {
        const uint t = sel_tri[i0], n = tri_n[t], jb = s0 - sel_start[i0];
        const float rx = tri_rot[2 * t], ry = tri_rot[2 * t + 1], fn = (float)n;
        const pv_vec3 A = pv_tri_corner(tri, t, 0), B = pv_tri_corner(tri, t, 1), C = pv_tri_corner(tri, t, 2);
        const pv_vec3 CA = pv_sub3(A, C), CB = pv_sub3(B, C);
        int ox, oy, oz;
        pv_tri_org(tri, t, &ox, &oy, &oz);
        const uint lb0 = sel_lb[i0], ot = tri_orient[t];
        /* pv_sample_j for the chunk's positions jb + d: band b_r from index b_m, the next band
         * (b_r + 1) past its b_c points */
        const uint kb = pv_band_bits(n), ks = pv_lattice_bits(n);
        uint b_r = 0u, b_m = jb, b_c = n;  /* not r0: the batch's first block rank */
        if (kb) pv_band_of(jb, n, kb, &b_r, &b_m, &b_c);
        const uint8 lane = (uint8)(0u, 1u, 2u, 3u, 4u, 5u, 6u, 7u);
        pv_bcache bc;
        if (lookup) pv_bcache_init(&bc, sel_home[i0], lb0, block_org);
        for (uint g = 0u; g < PV_TRI_CHUNK; g += 8u) {
            SEL[g] = SEL[g + 1] = SEL[g + 2] = SEL[g + 3] = SEL[g + 4] = SEL[g + 5] = SEL[g + 6] = SEL[g + 7] = i0;
            if (g >= n_here) {
                *(uint8 *)(K + g) = (uint8)(PV_INVALID);
                continue;
            }
            uint8 d = (uint8)(g) + lane;
            uint8 j = kb ? pv_band_j8(b_r, b_m, b_c, kb, d) : (uint8)(jb) + d;
            pv_emit_step1(g, j, t, fn, ks, rx, ry, C, CA, CB, ox, oy, oz, lb0, lookup ? sel_home[i0] : PV_INVALID, ot,
                          n_here - g, lookup,
                          PV_REUSE_STEP(g != 0u), K, O, L3, X, Y, Z, &bc, PV_EMIT_PASS);
        }
    } else {  /* several (small) triangles: each lane's triangle read, then eight samples a step as above */
        uint i = i0, bc_i = PV_INVALID, prev_i = PV_INVALID;  /* prev_i: the previous step's one triangle */
        pv_bcache bc;
        for (uint g = 0u; g < PV_TRI_CHUNK; g += 8u) {
#ifndef PV_MULTI_PER_LANE
            /* a step whose eight samples are all one triangle's (most: a triangle of n samples
             * has n / 8 steps and at most two shared with another): its data read once and
             * broadcast, as in the one-triangle chunk, instead of lane by lane through arrays
             * (eight scalar stores then a vector load, which store forwarding cannot serve) */
            if (g + 8u <= n_here) {
                while (i + 1u < n_sel && sel_start[i + 1u] <= s0 + g) ++i;
                if (i + 1u >= n_sel || sel_start[i + 1u] >= s0 + g + 8u) {
                    SEL[g] = SEL[g + 1] = SEL[g + 2] = SEL[g + 3] = SEL[g + 4] = SEL[g + 5] = SEL[g + 6] = SEL[g + 7] = i;
                    const uint t = sel_tri[i], n = tri_n[t];
                    const pv_vec3 A = pv_tri_corner(tri, t, 0), B = pv_tri_corner(tri, t, 1), C = pv_tri_corner(tri, t, 2);
                    int ox, oy, oz;
                    pv_tri_org(tri, t, &ox, &oy, &oz);
                    if (lookup && bc_i != i) { pv_bcache_init(&bc, sel_home[i], sel_lb[i], block_org); bc_i = i; }
                    pv_emit_step1(g, pv_sample_j8(s0 + g - sel_start[i], n), t, (float)n, pv_lattice_bits(n), tri_rot[2 * t],
                                  tri_rot[2 * t + 1],
                                  C, pv_sub3(A, C), pv_sub3(B, C), ox, oy, oz, sel_lb[i], lookup ? sel_home[i] : PV_INVALID,
                                  tri_orient[t], 8u, lookup, PV_REUSE_STEP(prev_i == i), K, O, L3, X, Y, Z, &bc,
                                  PV_EMIT_PASS);
                    prev_i = i;
                    continue;
                }
            }
#endif
            prev_i = PV_INVALID;  /* a step of several triangles looks every lane up */
            uint jv[8] PV_A8, tv[8] PV_A8, kv[8] PV_A8, lbv[8], hv[8], ov[8] PV_A8;
            float nv[8] PV_A8, rxv[8] PV_A8, ryv[8] PV_A8, cv[3][8] PV_A8, av[3][8] PV_A8, bv[3][8] PV_A8;
            int orv[3][8] PV_A8;
            for (int l = 0; l < 8; ++l) {
                uint s = s0 + g + (uint)l;
                if (g + (uint)l < n_here)
                    while (i + 1u < n_sel && sel_start[i + 1u] <= s) ++i;
                SEL[g + l] = i;
                uint t = sel_tri[i];
                jv[l] = pv_sample_j(s - sel_start[i], tri_n[t]); tv[l] = t; nv[l] = (float)tri_n[t];
                kv[l] = pv_lattice_bits(tri_n[t]);
                rxv[l] = tri_rot[2 * t]; ryv[l] = tri_rot[2 * t + 1];
                pv_vec3 A = pv_tri_corner(tri, t, 0), B = pv_tri_corner(tri, t, 1), C = pv_tri_corner(tri, t, 2);
                pv_vec3 CA = pv_sub3(A, C), CB = pv_sub3(B, C);
                pv_tri_org(tri, t, &orv[0][l], &orv[1][l], &orv[2][l]);
                cv[0][l] = C.x; cv[1][l] = C.y; cv[2][l] = C.z;
                av[0][l] = CA.x; av[1][l] = CA.y; av[2][l] = CA.z;
                bv[0][l] = CB.x; bv[1][l] = CB.y; bv[2][l] = CB.z;
                lbv[l] = sel_lb[i]; hv[l] = lookup ? sel_home[i] : PV_INVALID; ov[l] = tri_orient[t];
            }
            if (g >= n_here) {
                *(uint8 *)(K + g) = (uint8)(PV_INVALID);
                continue;
            }
            float8 b0, b1;
            int8 ix, iy, iz;
            uint8 l3;
            pv_place8(*(uint8 *)jv, *(float8 *)nv, *(uint8 *)kv, *(float8 *)rxv, *(float8 *)ryv, *(float8 *)cv[0], *(float8 *)cv[1],
                      *(float8 *)cv[2], *(float8 *)av[0], *(float8 *)av[1], *(float8 *)av[2], *(float8 *)bv[0],
                      *(float8 *)bv[1], *(float8 *)bv[2], *(int8 *)orv[0], *(int8 *)orv[1], *(int8 *)orv[2], DX, DY, DZ,
                      &b0, &b1, &ix, &iy, &iz, &l3);
            *(uint8 *)(L3 + g) = l3;
#ifdef PV_DIRECT
            *(int8 *)(X + g) = ix; *(int8 *)(Y + g) = iy; *(int8 *)(Z + g) = iz;
#endif
            *(uint8 *)(K + g) = pv_keys8(ix, iy, iz, lbv, hv, lookup, n_here - g, table, slot_rank, cap_mask, NBX, NBY,
                                         r0, r1, block_org);
#if defined(PV_NORMAL_MAP) && defined(PV_MAP_NO_LOOKUP)
            *(uint8 *)(O + g) = *(uint8 *)ov;
#elif defined(PV_NORMAL_MAP) && !defined(PV_MAP_MODULO)
#ifndef PV_LOOKUP_EVERY_STEP
            if (all(*(const uint8 *)(K + g) == (uint8)(PV_INVALID))) {  /* another batch's samples: pv_emit_step1 */
                *(uint8 *)(O + g) = *(uint8 *)ov;
            } else
#endif
            {
                int mk[8] PV_A8;
                for (int l = 0; l < 8; ++l) mk[l] = pv_tri_mapped(tv[l], tri_tbn) ? -1 : 0;
                uint8 mo = pv_map_orient8v(tv, b0, b1, tri_uv, tri_tbn, nmap, map_w, map_h, tri_map, *(uint8 *)ov);
                *(uint8 *)(O + g) = *(int8 *)mk ? mo : *(uint8 *)ov;
            }
#elif defined(PV_NORMAL_MAP)
            {
                float fb0[8] PV_A8, fb1[8] PV_A8;
                *(float8 *)fb0 = b0; *(float8 *)fb1 = b1;
                for (int l = 0; l < 8; ++l)
                    O[g + l] = pv_tri_mapped(tv[l], tri_tbn)
                               ? pv_map_orient(tv[l], fb0[l], fb1[l], tri_uv, tri_tbn, nmap, map_w, map_h, tri_map, ov[l]) : ov[l];
            }
#else
            *(uint8 *)(O + g) = *(uint8 *)ov;
#endif
        }
    }
    /* pv_emit_group's test: its partial last chunk's tail holds the chunk's first triangle */
    const int transpose = single || n_here < PV_TRI_CHUNK;
    pv_agg a;
    pv_agg_init(&a);
#ifdef PV_DIRECT
    if (single ? pv_merge_direct(K, L3, O, SEL, X, Y, Z, n_here, 0, &a, PV_MERGE_PASS)
               : pv_merge_direct(K, L3, O, SEL, X, Y, Z, n_here, 1, &a, PV_MERGE_PASS)) {
        pv_agg_flush(&a, PV_MERGE_PASS);
        return;
    }
#endif
    for (uint v = 0u; v < PV_TRI_CHUNK; ++v) {
        uint k = PV_VISIT(v, transpose);
        if (K[k] != PV_INVALID) pv_agg_add(&a, K[k], O[k], L3[k], SEL[k], PV_MERGE_PASS);
    }
    pv_agg_flush(&a, PV_MERGE_PASS);
}

#define PV_GROUP_ARGS const uint n_sel, const uint n_total, __global const uint *sel_tri, \
    __global const uint *sel_start, __global const uint *sel_lb, __global const uint *sel_home, \
    __global const uint *chunk_first
#define PV_GROUP_LOCALS __local uint lkey[PV_TRI_CHUNK], lo[PV_TRI_CHUNK], ll3[PV_TRI_CHUNK], lsel[PV_TRI_CHUNK]

/* Triangles that touch one block (sel_lb: its batch-local index). */
__kernel __attribute__((reqd_work_group_size(PV_TRI_CHUNK, 1, 1)))
void emit_tri(PV_GROUP_ARGS, PV_EMIT_ARGS)
{
    PV_GROUP_LOCALS;
    pv_emit_group(n_sel, n_total, sel_tri, sel_start, sel_lb, sel_home, chunk_first, 0, lkey, lo, ll3, lsel, PV_EMIT_PASS);
}

/* Triangles over several blocks: a hash lookup per sample. */
__kernel __attribute__((reqd_work_group_size(PV_TRI_CHUNK, 1, 1)))
void emit_tri_multi(PV_GROUP_ARGS, PV_EMIT_ARGS)
{
    PV_GROUP_LOCALS;
    pv_emit_group(n_sel, n_total, sel_tri, sel_start, sel_lb, sel_home, chunk_first, 1, lkey, lo, ll3, lsel, PV_EMIT_PASS);
}

/* The same, one work-item a chunk (pv_emit_chunk): n_chunks work-items. */
__kernel void emit_tri_chunk(const uint n_chunks, PV_GROUP_ARGS, PV_EMIT_ARGS)
{
    uint c = get_global_id(0);
    if (c < n_chunks) pv_emit_chunk(c, n_sel, n_total, sel_tri, sel_start, sel_lb, sel_home, chunk_first, 0, PV_EMIT_PASS);
}

__kernel void emit_tri_chunk_multi(const uint n_chunks, PV_GROUP_ARGS, PV_EMIT_ARGS)
{
    uint c = get_global_id(0);
    if (c < n_chunks) pv_emit_chunk(c, n_sel, n_total, sel_tri, sel_start, sel_lb, sel_home, chunk_first, 1, PV_EMIT_PASS);
}
