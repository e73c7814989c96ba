/* lod_voxel.c: one coarse voxel of the LoD pyramid (DESIGN §5, paper §4.2-4.4).
 *
 * Density: per-axis coverage by the projection rule (mean over the 4 columns along the
 * axis of 1 - prod(1 - c)) or the naive mean; occupancy is the mean of the 8 children.
 * Orientation: the child lobes are gathered (exact duplicates pooled), then `average`,
 * `fit` or `sggxh` reduce them. pyvox/reference/lod.py is the same algorithm in numpy;
 * keep the two in step (order of lobes, tie-breaking, stopping rule).
 */
#include "lod_voxel.h"
#include <stdlib.h>
#include <string.h>

struct pv_lod_scratch {
    int cap;              /* 8 K_in: the most lobes a voxel can gather */
    pv_sggx *S;           /* gathered lobes */
    double *wabs, *wfall; /* their masses, and child weights for the massless fallback */
    double *w;            /* normalised weights (sum 1) */
    pv_u32 *id;           /* lobe ids for the sample keys: octant * K_in + slot */
    float *samples, *sw;  /* N samples per lobe (lobe-major) and their weights w / N */
    float *pool, *poolw;  /* one cluster's pooled samples, for its refit */
    float *hist;          /* [cap][P][B] histograms, merged in place */
    double *W;            /* cluster weights */
    float *A;             /* [cap][6] weighted matrix sums (closed distance) */
    float *dist;          /* [cap][cap], upper triangle */
    int *cl, *active;     /* cluster of each lobe (its smallest member); active clusters */
};

pv_lod_scratch *pv_lod_scratch_new(const pv_lod_params *P)
{
    pv_lod_scratch *s = (pv_lod_scratch *)calloc(1, sizeof(pv_lod_scratch));
    if (!s) return NULL;
    int cap = 8 * P->K_in;
    size_t ns = (size_t)cap * (size_t)P->N;
    s->cap = cap;
    s->S = (pv_sggx *)malloc(sizeof(pv_sggx) * cap);
    s->wabs = (double *)malloc(sizeof(double) * cap);
    s->wfall = (double *)malloc(sizeof(double) * cap);
    s->w = (double *)malloc(sizeof(double) * cap);
    s->id = (pv_u32 *)malloc(sizeof(pv_u32) * cap);
    s->samples = (float *)malloc(sizeof(float) * 3 * ns);
    s->sw = (float *)malloc(sizeof(float) * ns);
    s->pool = (float *)malloc(sizeof(float) * 3 * ns);
    s->poolw = (float *)malloc(sizeof(float) * ns);
    s->hist = (float *)malloc(sizeof(float) * cap * PV_LOD_SLICES * P->B);
    s->W = (double *)malloc(sizeof(double) * cap);
    s->A = (float *)malloc(sizeof(float) * 6 * cap);
    s->dist = (float *)malloc(sizeof(float) * cap * cap);
    s->cl = (int *)malloc(sizeof(int) * cap);
    s->active = (int *)malloc(sizeof(int) * cap);
    if (!s->S || !s->wabs || !s->wfall || !s->w || !s->id || !s->samples || !s->sw || !s->pool ||
        !s->poolw || !s->hist || !s->W || !s->A || !s->dist || !s->cl || !s->active) {
        pv_lod_scratch_free(s);
        return NULL;
    }
    return s;
}

void pv_lod_scratch_free(pv_lod_scratch *s)
{
    if (!s) return;
    free(s->S); free(s->wabs); free(s->wfall); free(s->w); free(s->id); free(s->samples);
    free(s->sw); free(s->pool); free(s->poolw); free(s->hist); free(s->W); free(s->A);
    free(s->dist); free(s->cl); free(s->active);
    free(s);
}

static int sggx_equal(pv_sggx a, pv_sggx b)
{
    return a.xx == b.xx && a.yy == b.yy && a.zz == b.zz && a.xy == b.xy && a.xz == b.xz && a.yz == b.yz;
}

static pv_sggx sggx_get(const float *p)
{
    return pv_sggx_make(p[0], p[1], p[2], p[3], p[4], p[5]);
}

/* S / lambda_max(S): the SGGX normalisation after a sum of matrices. */
static pv_sggx sggx_normalise(pv_sggx S)
{
    float lam[3];
    pv_vec3 e[3];
    pv_eigen_sym3(S, lam, e);
    float inv = lam[0] > 0.0f ? 1.0f / lam[0] : 1.0f;
    return pv_sggx_make(S.xx * inv, S.yy * inv, S.zz * inv, S.xy * inv, S.xz * inv, S.yz * inv);
}

/* Gather the children's used lobes; bit-identical matrices are pooled (their weights
 * add) so that repeated lobes cost one sample set and, when at most K distinct lobes
 * remain, are kept exactly. Returns the number of lobes, weights normalised to sum 1. */
static int gather(const pv_lod_params *P, const pv_lod_input *in, int64_t b, int64_t e, pv_lod_scratch *s)
{
    int n = 0;
    for (int64_t r = b; r < e; ++r) {
        int64_t c = in->order[r];
        for (int l = 0; l < P->K_in; ++l) {
            int64_t q = c * P->K_in + l;
            float wl = in->weights[q];
            if (!(wl > 0.0f)) continue;
            pv_sggx S = sggx_get(in->lobes + 6 * q);
            double wa = in->mass[c] * (double)wl;
            int m = 0;
            while (m < n && !sggx_equal(s->S[m], S)) ++m;
            if (m < n) { s->wabs[m] += wa; s->wfall[m] += (double)wl; continue; }
            s->S[n] = S; s->wabs[n] = wa; s->wfall[n] = (double)wl;
            s->id[n] = (pv_u32)in->octant[c] * (pv_u32)P->K_in + (pv_u32)l;
            ++n;
        }
    }
    /* Children without mass (count or coverage 0) still carry their orientation: when
     * the whole voxel is massless, weigh the lobes by their child weights instead. */
    double tot = 0.0, totf = 0.0;
    for (int i = 0; i < n; ++i) { tot += s->wabs[i]; totf += s->wfall[i]; }
    const double *use = tot > 0.0 ? s->wabs : s->wfall;
    if (!(tot > 0.0)) tot = totf;
    int j = 0;
    for (int i = 0; i < n; ++i) {
        double wi = use[i] / tot;
        if (!(wi > 0.0)) continue;
        s->S[j] = s->S[i]; s->id[j] = s->id[i]; s->w[j] = wi;
        ++j;
    }
    return j;
}

/* N exact NDF samples of every lobe, keyed by (seed, level, voxel, lobe id). */
static void sample_lobes(const pv_lod_params *P, uint64_t voxel, int n, pv_lod_scratch *s)
{
    for (int i = 0; i < n; ++i) {
        pv_u4 k = pv_lod_key(P->seed, P->level, voxel, s->id[i]);
        float wsample = (float)s->w[i] / (float)P->N;
        float *d = s->samples + (size_t)3 * (size_t)P->N * i;
        float *w = s->sw + (size_t)P->N * i;
        for (int j = 0; j < P->N; ++j) {
            pv_vec3 m = pv_sggx_sample_ndf(s->S[i], k.x, k.y, (pv_u32)j);
            d[3 * j] = m.x; d[3 * j + 1] = m.y; d[3 * j + 2] = m.z;
            w[j] = wsample;
        }
    }
}

static void histogram(const pv_lod_params *P, int np, int i, pv_lod_scratch *s)
{
    float *h = s->hist + (size_t)i * PV_LOD_SLICES * P->B;
    const float *d = s->samples + (size_t)3 * (size_t)P->N * i;
    float inv = 1.0f / (float)P->N;
    memset(h, 0, sizeof(float) * np * P->B);
    for (int j = 0; j < P->N; ++j) {
        pv_vec3 m = pv_v3(d[3 * j], d[3 * j + 1], d[3 * j + 2]);
        for (int p = 0; p < np; ++p) h[p * P->B + pv_lod_bin(m, (pv_u32)p, (pv_u32)P->B)] += 1.0f;
    }
    for (int q = 0; q < np * P->B; ++q) h[q] *= inv;
}

static float cluster_distance(const pv_lod_params *P, int np, int a, int b, const pv_lod_scratch *s)
{
    if (P->distance == PV_LOD_CLOSED)
        return pv_lod_closed_distance(sggx_get(s->A + 6 * a), sggx_get(s->A + 6 * b));
    size_t hs = (size_t)PV_LOD_SLICES * P->B;
    return pv_lod_hist_distance(s->hist + hs * a, s->hist + hs * b, (pv_u32)np, (pv_u32)P->B);
}

/* Refit one SGGX to the pooled samples of cluster c's members, in lobe order (so that a
 * single cluster of every lobe reproduces `fit` exactly). */
static pv_sggx refit(const pv_lod_params *P, int n, int c, pv_lod_scratch *s)
{
    size_t m = 0, N = (size_t)P->N;
    for (int i = 0; i < n; ++i) {
        if (s->cl[i] != c) continue;
        memcpy(s->pool + 3 * m, s->samples + 3 * N * i, sizeof(float) * 3 * N);
        memcpy(s->poolw + m, s->sw + N * i, sizeof(float) * N);
        m += N;
    }
    return pv_sggx_fit(s->pool, s->poolw, 0u, (pv_u32)m);
}

/* SGGX-H: agglomerative clustering of the n lobes down to at most K (paper eq. 18).
 * Writes cluster ids to s->active[0..return) with weights s->W and their matrices to S. */
static int sggxh(const pv_lod_params *P, uint64_t voxel, int n, pv_lod_scratch *s, pv_sggx *Sout)
{
    int np = P->distance == PV_LOD_HISTOGRAM ? PV_LOD_AXES : PV_LOD_SLICES;
    int cap = s->cap;
    for (int i = 0; i < n; ++i) { s->cl[i] = i; s->active[i] = i; s->W[i] = s->w[i]; }
    if (P->distance == PV_LOD_CLOSED) {
        for (int i = 0; i < n; ++i) {
            float wi = (float)s->w[i];
            pv_sggx S = s->S[i];
            float *A = s->A + 6 * i;
            A[0] = wi * S.xx; A[1] = wi * S.yy; A[2] = wi * S.zz;
            A[3] = wi * S.xy; A[4] = wi * S.xz; A[5] = wi * S.yz;
        }
    } else {
        sample_lobes(P, voxel, n, s);
        for (int i = 0; i < n; ++i) histogram(P, np, i, s);
    }
    for (int i = 0; i < n; ++i)
        for (int j = i + 1; j < n; ++j) s->dist[i * cap + j] = cluster_distance(P, np, i, j, s);
    int na = n;
    while (na > 1) {
        /* Closest pair on the upper triangle; the first in scan order wins ties. */
        int ba = 0, bb = 1;
        float best = s->dist[s->active[0] * cap + s->active[1]];
        for (int x = 0; x < na; ++x)
            for (int y = x + 1; y < na; ++y) {
                float d = s->dist[s->active[x] * cap + s->active[y]];
                if (d < best) { best = d; ba = x; bb = y; }
            }
        if (na <= P->K && !(P->tolerance >= 0.0f && best <= P->tolerance)) break;
        int a = s->active[ba], b = s->active[bb];
        double wa = s->W[a], wb = s->W[b], wt = wa + wb;
        if (P->distance == PV_LOD_CLOSED) {
            for (int q = 0; q < 6; ++q) s->A[6 * a + q] += s->A[6 * b + q];
        } else {
            size_t hs = (size_t)PV_LOD_SLICES * P->B;
            float *ha = s->hist + hs * a, *hb = s->hist + hs * b;
            for (int q = 0; q < np * P->B; ++q) ha[q] = (float)((wa * ha[q] + wb * hb[q]) / wt);
        }
        s->W[a] = wt;
        for (int i = 0; i < n; ++i)
            if (s->cl[i] == b) s->cl[i] = a;
        for (int y = bb; y + 1 < na; ++y) s->active[y] = s->active[y + 1];
        --na;
        for (int x = 0; x < na; ++x) {
            int c = s->active[x];
            if (c == a) continue;
            float d = cluster_distance(P, np, a < c ? a : c, a < c ? c : a, s);
            s->dist[(a < c ? a : c) * cap + (a < c ? c : a)] = d;
        }
    }
    for (int x = 0; x < na; ++x) {
        int c = s->active[x], members = 0;
        for (int i = 0; i < n; ++i) members += s->cl[i] == c;
        if (members == 1) Sout[x] = s->S[c];
        else if (P->distance == PV_LOD_CLOSED) Sout[x] = sggx_normalise(sggx_get(s->A + 6 * c));
        else Sout[x] = refit(P, n, c, s);
    }
    return na;
}

static void coverage_rules(const pv_lod_params *P, const pv_lod_input *in, int64_t b, int64_t e,
                           const pv_lod_output *out, int64_t p)
{
    /* T[a][col]: transmittance of column col along axis a, columns indexed by the child's
     * two other octant bits; a missing child has coverage 0 and leaves T unchanged. */
    float T[3][4] = {{1, 1, 1, 1}, {1, 1, 1, 1}, {1, 1, 1, 1}};
    float csum[3] = {0.0f, 0.0f, 0.0f}, occ = 0.0f;
    double mass = 0.0, best = -1.0;
    pv_u32 mat = 0;
    for (int64_t r = b; r < e; ++r) {
        int64_t c = in->order[r];
        int o = in->octant[c], ox = o & 1, oy = (o >> 1) & 1, oz = (o >> 2) & 1;
        const float *cv = in->coverage + 3 * c;
        T[0][oy + 2 * oz] *= 1.0f - cv[0];
        T[1][ox + 2 * oz] *= 1.0f - cv[1];
        T[2][ox + 2 * oy] *= 1.0f - cv[2];
        for (int a = 0; a < 3; ++a) csum[a] += cv[a];
        occ += in->occupancy[c];
        mass += in->mass[c];
        /* The heaviest child's material; the first of equals wins. */
        if (in->mass[c] > best) { best = in->mass[c]; mat = in->material[c]; }
    }
    for (int a = 0; a < 3; ++a)
        out->coverage[3 * p + a] = P->density == PV_LOD_PROJECTION
            ? ((1.0f - T[a][0]) + (1.0f - T[a][1]) + (1.0f - T[a][2]) + (1.0f - T[a][3])) * 0.25f
            : csum[a] * 0.125f;
    out->occupancy[p] = occ * 0.125f;
    out->material[p] = mat;
    out->mass[p] = mass;
}

void pv_lod_voxel(const pv_lod_params *P, const pv_lod_input *in, const pv_lod_output *out,
                  int64_t p, pv_lod_scratch *s)
{
    int64_t b = in->offsets[p], e = in->offsets[p + 1];
    coverage_rules(P, in, b, e, out, p);
    int n = gather(P, in, b, e, s);
    pv_sggx Sout[64];
    double Wout[64];
    int nout;
    if (n == 1) {
        Sout[0] = s->S[0]; Wout[0] = 1.0; nout = 1;
    } else if (P->method == PV_LOD_AVERAGE) {
        double A[6] = {0, 0, 0, 0, 0, 0};
        for (int i = 0; i < n; ++i) {
            pv_sggx S = s->S[i];
            double w = s->w[i];
            A[0] += w * S.xx; A[1] += w * S.yy; A[2] += w * S.zz;
            A[3] += w * S.xy; A[4] += w * S.xz; A[5] += w * S.yz;
        }
        Sout[0] = sggx_normalise(pv_sggx_make((float)A[0], (float)A[1], (float)A[2], (float)A[3],
                                              (float)A[4], (float)A[5]));
        Wout[0] = 1.0; nout = 1;
    } else if (P->method == PV_LOD_FIT) {
        sample_lobes(P, in->parent_key[p], n, s);
        Sout[0] = pv_sggx_fit(s->samples, s->sw, 0u, (pv_u32)(n * P->N));
        Wout[0] = 1.0; nout = 1;
    } else if (n <= P->K && P->tolerance < 0.0f) {
        /* Nothing to merge: the lobes are kept exactly. */
        for (int i = 0; i < n; ++i) { Sout[i] = s->S[i]; Wout[i] = s->w[i]; }
        nout = n;
    } else {
        nout = sggxh(P, in->parent_key[p], n, s, Sout);
        for (int x = 0; x < nout; ++x) Wout[x] = s->W[s->active[x]];
    }
    /* Heaviest lobe first (stable), unused slots: identity with weight 0. */
    int rank[64];
    double tot = 0.0;
    for (int x = 0; x < nout; ++x) { rank[x] = x; tot += Wout[x]; }
    for (int x = 1; x < nout; ++x) {
        int r = rank[x], y = x;
        while (y > 0 && Wout[rank[y - 1]] < Wout[r]) { rank[y] = rank[y - 1]; --y; }
        rank[y] = r;
    }
    float *lo = out->lobes + (size_t)6 * P->K * p, *wo = out->weights + (size_t)P->K * p;
    for (int k = 0; k < P->K; ++k) {
        pv_sggx S = k < nout ? Sout[rank[k]] : pv_sggx_make(1.0f, 1.0f, 1.0f, 0.0f, 0.0f, 0.0f);
        lo[6 * k] = S.xx; lo[6 * k + 1] = S.yy; lo[6 * k + 2] = S.zz;
        lo[6 * k + 3] = S.xy; lo[6 * k + 4] = S.xz; lo[6 * k + 5] = S.yz;
        wo[k] = k < nout ? (float)(Wout[rank[k]] / tot) : 0.0f;
    }
}
