/* gather.cl: stage 3 (paper §3.3): order a batch's samples by leaf voxel with a counting
 * sort and find each voxel's segment.
 *
 * The histogram is dense over the occupied bricks only (PV_BV bins each, ranks from the
 * host's scan of the brick flags), so it grows with the geometry, not the resolution.
 * Counting uses integer atomics only; the order of samples inside a segment is left to
 * the atomics, because every per-voxel reduction downstream is order-independent.
 * Bins are brick_rank * PV_BV + voxel-in-brick; segments come out in bin order. The unit
 * sorted is the record (pv/grid.h: one sample, or several of one voxel with their L3 mask
 * apart), so a segment's length counts records; the fit sums their samples. */
#include <pv/grid.h>

PV_FN uint pv_bin_of(uint key, const __global uint *brick_rank)
{
    uint lb = key >> (3u * PV_LOG2V), lv = key & (PV_V3 - 1u);
    return brick_rank[lb * PV_NBB + pv_brick_of(lv)] * PV_BV + pv_in_brick(lv);
}

/* One work-item per occupied brick: its voxel and sample totals. */
__kernel void brick_totals(const uint n_bricks,
                           __global const uint *hist,
                           __global uint *n_vox,           /* (n_bricks,) */
                           __global uint *n_samp)          /* (n_bricks,) */
{
    uint b = get_global_id(0);
    if (b >= n_bricks) return;
    const __global uint *h = hist + (size_t)b * PV_BV;
    uint nv = 0u, ns = 0u;
    for (uint v = 0u; v < PV_BV; ++v) { uint c = h[v]; nv += (c != 0u); ns += c; }
    n_vox[b] = nv;
    n_samp[b] = ns;
}

/* One work-item per occupied brick: list its voxels in bin order, with segment starts,
 * and turn the histogram into scatter cursors. */
__kernel void brick_compact(const uint n_bricks,
                            __global uint *hist,           /* in: counts; out: cursors */
                            __global const uint *vox_off,  /* (n_bricks,) exclusive prefix */
                            __global const uint *samp_off, /* (n_bricks,) exclusive prefix */
                            __global uint *vox_bin,        /* (n_vox,) */
                            __global uint *vox_start,      /* (n_vox,) */
                            __global uint *vox_count)      /* (n_vox,) */
{
    uint b = get_global_id(0);
    if (b >= n_bricks) return;
    __global uint *h = hist + (size_t)b * PV_BV;
    uint vo = vox_off[b], so = samp_off[b];
    for (uint v = 0u; v < PV_BV; ++v) {
        uint c = h[v];
        if (c == 0u) continue;
        vox_bin[vo] = b * PV_BV + v;
        vox_start[vo] = so;
        vox_count[vo] = c;
        h[v] = so;
        ++vo;
        so += c;
    }
}

/* ---- span variants: one work-item per PV_GSPAN consecutive candidates ----------------
 * Consecutive candidates are one triangle's (or curve span's) samples, which fall in few
 * voxels: a small cache of (bin, count) pairs turns a run of one bin's atomics into one
 * atomic_add. Counts are the same; the order of samples inside a voxel's
 * segment changes, which no later stage depends on (integer sums, ORs, counted modes). */
#ifndef PV_GSPAN
#define PV_GSPAN 64u
#endif
/* 1 (was 8): the units are records now, and a flush's records are distinct voxels, so a
 * larger cache mostly scans without a hit; one entry keeps a run's single atomic (gather:
 * bunny 512 0.070 -> 0.062 s, potted plant 512 0.059 -> 0.049 s, 32 x 32 flat fabric at 256
 * 0.173 -> 0.157 s) */
#ifndef PV_GCACHE
#define PV_GCACHE 1
#endif

/* The candidates [g0, g1) of one span: each one's bin into bins[] (PV_INVALID: not this
 * batch's), the first PV_GCACHE distinct bins with their counts into bin[]/cnt[], and each
 * candidate's cache index into ci[] (PV_GCACHE: its bin was not cached). Returns the bins
 * cached. */
PV_FN uint pv_span_bins(uint g0, uint g1, const __global uint *skey, const __global uint *brick_rank,
                        uint *bins, uchar *ci, uint *bin, uint *cnt)
{
    uint used = 0u;
    for (uint g = g0; g < g1; ++g) {
        uint k = skey[g];
        uint b = (k == PV_INVALID) ? PV_INVALID : pv_bin_of(k, brick_rank);
        uint i = 0u;
        if (b != PV_INVALID) {
            while (i < used && bin[i] != b) ++i;
            if (i < used) ++cnt[i];
            else if (used < PV_GCACHE) { bin[used] = b; cnt[used] = 1u; ++used; }
            else i = PV_GCACHE;
        }
        bins[g - g0] = b;
        ci[g - g0] = (uchar)i;
    }
    return used;
}

/* Both span kernels cover the records [g_base, g_end) of one emitter. */
__kernel void histogram_span(const uint g_base, const uint g_end,
                             __global const uint *skey,
                             __global const uint *brick_rank,
                             __global uint *hist)
{
    uint g0 = g_base + get_global_id(0) * PV_GSPAN;
    if (g0 >= g_end) return;
    uint g1 = min(g0 + PV_GSPAN, g_end);
    uint bins[PV_GSPAN], bin[PV_GCACHE], cnt[PV_GCACHE];
    uchar ci[PV_GSPAN];
    uint used = pv_span_bins(g0, g1, skey, brick_rank, bins, ci, bin, cnt);
    for (uint i = 0u; i < used; ++i) pv_atomic_add(&hist[bin[i]], cnt[i]);
    for (uint j = 0u; j < g1 - g0; ++j)  /* bins past the cache: one atomic a sample */
        if (bins[j] != PV_INVALID && ci[j] == PV_GCACHE) pv_atomic_inc(&hist[bins[j]]);
}

__kernel void scatter_span(const uint g_base, const uint g_end,
                           __global const uint *skey,
                           __global const uint *brick_rank,
                           __global uint *cursor,
                           __global const uint *aux,
                           __global const uint *orient,
                           __global const uint *mat,
                           __global const uint *mref,
                           __global uint *s_aux,
                           __global uint *s_orient,
                           __global uint *s_mat,
                           __global uint *s_mref)
{
    uint g0 = g_base + get_global_id(0) * PV_GSPAN;
    if (g0 >= g_end) return;
    uint g1 = min(g0 + PV_GSPAN, g_end);
    uint bins[PV_GSPAN], bin[PV_GCACHE], cnt[PV_GCACHE];
    uchar ci[PV_GSPAN];
    uint used = pv_span_bins(g0, g1, skey, brick_rank, bins, ci, bin, cnt);
    for (uint i = 0u; i < used; ++i) cnt[i] = pv_atomic_add(&cursor[bin[i]], cnt[i]);  /* now: next slot */
    for (uint g = g0; g < g1; ++g) {
        uint b = bins[g - g0], i = ci[g - g0];
        if (b == PV_INVALID) continue;
        uint slot = (i < PV_GCACHE) ? cnt[i]++ : pv_atomic_inc(&cursor[b]);
        uint a = aux[g];
        s_aux[slot] = a;
        s_orient[slot] = orient[g];
        if (a & PV_REC_MASK) s_mref[slot] = mref[g];
#ifdef PV_MATERIALS
        s_mat[slot] = mat[g];
#endif
    }
}
