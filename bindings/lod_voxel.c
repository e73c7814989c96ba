/* lod_voxel.c: one coarse voxel of the LoD pyramid (DESIGN §5, paper §4.2-4.4).
 *
 * Density: per-axis coverage by the projection rule (mean over the 4 columns along the
 * axis of 1 - prod(1 - c)) or the naive mean; occupancy is the mean of the 8 children.
 * Orientation: the child lobes are gathered (exact duplicates pooled), then `average`,
 * `fit` or `sggxh` reduce them. pyvox/reference/lod.py is the same algorithm in numpy;
 * keep the two in step (order of lobes, tie-breaking, stopping rule).
 */
#include "lod_voxel.h"
#include "carlson.h"
#include <stdlib.h>
#include <string.h>

struct pv_lod_scratch {
    int cap;              /* 8 K_in: the most lobes a voxel can gather */
    pv_sggx *S;           /* gathered lobes */
    double *wabs, *wfall; /* their masses, and child weights for the massless fallback */
    double *w;            /* normalised weights (sum 1) */
    pv_u32 *id;           /* lobe ids for the sample keys: octant * K_in + slot */
    float *samples;       /* N unit samples per lobe as rows x, y, z: (cap, 3, N) */
    double *mom;          /* [cap][6] sum over each lobe's samples of d d^T */
    float *cx, *cy, *cz;  /* one attempt round's candidates L v (N each) */
    pv_u32 *acc, *iota, *pend; /* their acceptance, 0..N-1, samples still pending */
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
    size_t N = (size_t)P->N, ns = (size_t)cap * N;
    s->cap = cap;
    s->S = (pv_sggx *)malloc(sizeof(pv_sggx) * cap);
    s->wabs = (double *)malloc(sizeof(double) * cap);
    s->wfall = (double *)malloc(sizeof(double) * cap);
    s->w = (double *)malloc(sizeof(double) * cap);
    s->id = (pv_u32 *)malloc(sizeof(pv_u32) * cap);
    s->samples = (float *)malloc(sizeof(float) * 3 * ns);
    s->mom = (double *)malloc(sizeof(double) * 6 * cap);
    s->cx = (float *)malloc(sizeof(float) * N);
    s->cy = (float *)malloc(sizeof(float) * N);
    s->cz = (float *)malloc(sizeof(float) * N);
    s->acc = (pv_u32 *)malloc(sizeof(pv_u32) * N);
    s->iota = (pv_u32 *)malloc(sizeof(pv_u32) * N);
    s->pend = (pv_u32 *)malloc(sizeof(pv_u32) * N);
    s->hist = (float *)malloc(sizeof(float) * cap * PV_LOD_SLICES * P->B);
    s->W = (double *)malloc(sizeof(double) * cap);
    s->A = (float *)malloc(sizeof(float) * 6 * cap);
    s->dist = (float *)malloc(sizeof(float) * cap * cap);
    s->cl = (int *)malloc(sizeof(int) * cap);
    s->active = (int *)malloc(sizeof(int) * cap);
    if (!s->S || !s->wabs || !s->wfall || !s->w || !s->id || !s->samples || !s->mom || !s->cx || !s->cy ||
        !s->cz || !s->acc || !s->iota || !s->pend || !s->hist || !s->W || !s->A || !s->dist || !s->cl ||
        !s->active) {
        pv_lod_scratch_free(s);
        return NULL;
    }
    for (size_t j = 0; j < N; ++j) s->iota[j] = (pv_u32)j;
    return s;
}

void pv_lod_scratch_free(pv_lod_scratch *s)
{
    if (!s) return;
    free(s->S); free(s->wabs); free(s->wfall); free(s->w); free(s->id); free(s->samples); free(s->mom);
    free(s->cx); free(s->cy); free(s->cz); free(s->acc); free(s->iota); free(s->pend); free(s->hist);
    free(s->W); free(s->A); free(s->dist); free(s->cl); free(s->active);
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

/* One attempt round of pv_lod_sample_ndf over the samples js[0..n) of one lobe. The loop
 * has no branches or inner loops, so compilers vectorize it; restrict tells them the
 * outputs do not alias. On x86-64 glibc the round is also compiled for AVX2 and AVX-512
 * and picked at load time (ifunc): 8 or 16 lanes instead of SSE2's 4, 1.3x faster in all
 * (measured 19 -> 14.5 ns a sample). Same bits: these targets add no FMA and -std=c99 keeps
 * contraction off, so every lane does the scalar float ops in order (checked by building
 * with -mavx2 and -march=x86-64-v4 and comparing the samples). */
#ifndef PV_LOD_CLONES
#if defined(__GNUC__) && defined(__x86_64__) && defined(__GLIBC__) && defined(__has_attribute)
#if __has_attribute(target_clones)
#define PV_LOD_CLONES __attribute__((target_clones("default", "avx2", "avx512f")))
#endif
#endif
#endif
#ifndef PV_LOD_CLONES
#define PV_LOD_CLONES
#endif

PV_LOD_CLONES static void attempt_round(const pv_lod_acg *A_in, pv_u32 k0, pv_u32 k1, const pv_u32 *restrict js, int n,
                          pv_u32 a, float *restrict x, float *restrict y, float *restrict z,
                          pv_u32 *restrict acc)
{
    const pv_lod_acg A = *A_in;
    for (int i = 0; i < n; ++i) acc[i] = (pv_u32)pv_lod_attempt(&A, k0, k1, js[i], a, x + i, y + i, z + i);
}

/* N samples of lobe S into (x, y, z) rows of N, the same bits as pv_lod_sample_ndf sample
 * by sample: round a runs attempt a of every sample still pending. Round 0 writes straight
 * into the rows; later rounds write candidates to scratch and the accepted ones are copied. */
void pv_lod_sample_lobe(int N, pv_sggx S, pv_u4 key, float *x, float *y, float *z, pv_lod_scratch *s)
{
    pv_lod_acg A = pv_lod_acg_setup(S);
    attempt_round(&A, key.x, key.y, s->iota, N, 0u, x, y, z, s->acc);
    int np = 0;
    for (int i = 0; i < N; ++i) {
        s->pend[np] = (pv_u32)i;
        np += !s->acc[i];
    }
    for (pv_u32 a = 1; a < PV_LOD_ATTEMPTS && np > 0; ++a) {
        attempt_round(&A, key.x, key.y, s->pend, np, a, s->cx, s->cy, s->cz, s->acc);
        pv_u32 keep_all = a + 1u == PV_LOD_ATTEMPTS;
        int q = 0;
        for (int i = 0; i < np; ++i) {
            pv_u32 j = s->pend[i];
            x[j] = s->cx[i]; y[j] = s->cy[i]; z[j] = s->cz[i];
            s->pend[q] = j;   /* q <= i: compacting in place is safe */
            q += !(s->acc[i] | keep_all);
        }
        np = q;
    }
}

/* Sums over j in PV_LOD_LANES interleaved partial sums, added in lane order at the end: a
 * fixed order (results never depend on threads), and independent lanes the compiler can
 * keep in vector registers instead of one serial chain of double adds. */
#define PV_LOD_LANES 8

/* Sum over samples of d d^T, [xx, yy, zz, xy, xz, yz]. */
static void moments(int N, const float *restrict x, const float *restrict y, const float *restrict z, double m[6])
{
    double a[6][PV_LOD_LANES];
    memset(a, 0, sizeof(a));
    int j0 = 0;
#define PV_MOM_LANE(l)                                                      \
    {                                                                       \
        double X = x[j0 + (l)], Y = y[j0 + (l)], Z = z[j0 + (l)];          \
        a[0][l] += X * X; a[1][l] += Y * Y; a[2][l] += Z * Z;              \
        a[3][l] += X * Y; a[4][l] += X * Z; a[5][l] += Y * Z;              \
    }
    for (; j0 + PV_LOD_LANES <= N; j0 += PV_LOD_LANES)
        for (int l = 0; l < PV_LOD_LANES; ++l) PV_MOM_LANE(l)
    for (int l = 0; j0 + l < N; ++l) PV_MOM_LANE(l)
#undef PV_MOM_LANE
    for (int q = 0; q < 6; ++q) {
        double t = 0.0;
        for (int l = 0; l < PV_LOD_LANES; ++l) t += a[q][l];
        m[q] = t;
    }
}

/* Sum over samples of |e_k . d| for the three axes e. */
static void abs_projections(int N, const float *restrict x, const float *restrict y, const float *restrict z,
                            const pv_vec3 e[3], double out[3])
{
    double a[3][PV_LOD_LANES];
    memset(a, 0, sizeof(a));
    const float e0x = e[0].x, e0y = e[0].y, e0z = e[0].z, e1x = e[1].x, e1y = e[1].y, e1z = e[1].z;
    const float e2x = e[2].x, e2y = e[2].y, e2z = e[2].z;
#define PV_ABS_LANE(l)                                                      \
    {                                                                       \
        float X = x[j0 + (l)], Y = y[j0 + (l)], Z = z[j0 + (l)];           \
        a[0][l] += pv_fabsf(e0x * X + e0y * Y + e0z * Z);                  \
        a[1][l] += pv_fabsf(e1x * X + e1y * Y + e1z * Z);                  \
        a[2][l] += pv_fabsf(e2x * X + e2y * Y + e2z * Z);                  \
    }
    int j0 = 0;
    for (; j0 + PV_LOD_LANES <= N; j0 += PV_LOD_LANES)
        for (int l = 0; l < PV_LOD_LANES; ++l) PV_ABS_LANE(l)
    for (int l = 0; j0 + l < N; ++l) PV_ABS_LANE(l)
#undef PV_ABS_LANE
    for (int k = 0; k < 3; ++k) {
        double t = 0.0;
        for (int l = 0; l < PV_LOD_LANES; ++l) t += a[k][l];
        out[k] = t;
    }
}

/* Unit-mass histograms of unit directions in rows x, y, z: bins are computed a block of
 * samples at a time per direction (vectorized), then counted. */
#define PV_LOD_HBLOCK 128
void pv_lod_histogram(int N, int np, int B, const float *x, const float *y, const float *z, float *h)
{
    int bins[PV_LOD_SLICES][PV_LOD_HBLOCK];
    memset(h, 0, sizeof(float) * np * B);
    for (int j0 = 0; j0 < N; j0 += PV_LOD_HBLOCK) {
        int n = N - j0 < PV_LOD_HBLOCK ? N - j0 : PV_LOD_HBLOCK;
        const float *X = x + j0, *Y = y + j0, *Z = z + j0;
        /* np is 3 or 13: one loop each, so the projection unrolls and the loop vectorizes. */
#define PV_BINS(NP)                                                                 \
        for (int i = 0; i < n; ++i) {                                               \
            float t[PV_LOD_SLICES];                                                 \
            pv_lod_project(pv_v3(X[i], Y[i], Z[i]), NP, t);                         \
            for (int p = 0; p < NP; ++p) bins[p][i] = (int)pv_lod_bin(t[p], (pv_u32)B); \
        }
        if (np == PV_LOD_AXES) PV_BINS(PV_LOD_AXES)
        else PV_BINS(PV_LOD_SLICES)
#undef PV_BINS
        for (int p = 0; p < np; ++p) {
            float *hp = h + p * B;
            for (int i = 0; i < n; ++i) hp[bins[p][i]] += 1.0f;
        }
    }
    float inv = 1.0f / (float)N;
    for (int q = 0; q < np * B; ++q) h[q] *= inv;
}

/* Sample every gathered lobe (keyed by seed, level, voxel, lobe id) and keep, per lobe, the
 * sum of d d^T (double) for the refits and, when np > 0, its histograms. */
static void sample_lobes(const pv_lod_params *P, uint64_t voxel, int n, int np, pv_lod_scratch *s)
{
    size_t N = (size_t)P->N;
    for (int i = 0; i < n; ++i) {
        float *x = s->samples + 3 * N * i, *y = x + N, *z = y + N;
        pv_lod_sample_lobe(P->N, s->S[i], pv_lod_key(P->seed, P->level, voxel, s->id[i]), x, y, z, s);
        moments(P->N, x, y, z, s->mom + 6 * i);
        if (np > 0) pv_lod_histogram(P->N, np, P->B, x, y, z, s->hist + (size_t)i * PV_LOD_SLICES * P->B);
    }
}

static float cluster_distance(const pv_lod_params *P, int np, int a, int b, const pv_lod_scratch *s)
{
    if (P->distance == PV_LOD_CLOSED)
        return pv_lod_closed_distance(sggx_get(s->A + 6 * a), sggx_get(s->A + 6 * b));
    size_t hs = (size_t)PV_LOD_SLICES * P->B;
    return pv_lod_hist_distance(s->hist + hs * a, s->hist + hs * b, (pv_u32)np, (pv_u32)P->B);
}

/* The principal axes e of a (pooled) second moment M, largest first; tied eigenvalues take
 * one basis, as the leaf fit (pv_fit_canon). */
static void moment_axes(const double M[6], pv_vec3 e[3])
{
    float lam[3];
    pv_sggx Ms = pv_sggx_make((float)M[0], (float)M[1], (float)M[2], (float)M[3], (float)M[4], (float)M[5]);
    pv_eigen_sym3(Ms, lam, e);
    pv_fit_canon(Ms, lam, e);
}

/* Refit one SGGX (paper §4.1, as pv_sggx_fit) to the pooled samples of the lobes i with
 * cl[i] == c (every lobe when c < 0), a sample of lobe i weighing w_i / N: the second
 * moment from the per-lobe sums, its eigenvectors e_k, projected areas s_k = sum w |e_k . d|.
 * Sums run in double and in lobe order, so the cluster of all lobes (sggxh with K = 1)
 * reproduces `fit` bit for bit. */
static pv_sggx refit(const pv_lod_params *P, int n, int c, const pv_lod_scratch *s)
{
    size_t N = (size_t)P->N;
    double M[6] = {0, 0, 0, 0, 0, 0};
    for (int i = 0; i < n; ++i) {
        if (c >= 0 && s->cl[i] != c) continue;
        double wi = s->w[i] / (double)N;
        for (int q = 0; q < 6; ++q) M[q] += wi * s->mom[6 * i + q];
    }
    pv_vec3 e[3];
    moment_axes(M, e);
    double sk[3] = {0, 0, 0};
    for (int i = 0; i < n; ++i) {
        if (c >= 0 && s->cl[i] != c) continue;
        const float *x = s->samples + 3 * N * i;
        double a[3];
        abs_projections(P->N, x, x + N, x + 2 * N, e, a);
        double wi = s->w[i] / (double)N;
        sk[0] += wi * a[0]; sk[1] += wi * a[1]; sk[2] += wi * a[2];
    }
    float s3[3] = {(float)sk[0], (float)sk[1], (float)sk[2]};
    return pv_sggx_from_axes(e, s3);
}

/* The exact second moment E[m m^T] of lobe S's normalised NDF, M (6 doubles, trace 1), and
 * R_G of its eigenvalues (a quarter of its flake area). With m = L u / |L u| (S = L L^T, u
 * uniform) E[f(m)] = E_u[|L u| f] / E_u|L u|, so in S's eigenbasis M is diagonal with
 * c_i = lambda_i E_u[u_i^2 / |L u|] / R_G = 2 lambda_i dR_G/dlambda_i / R_G, and
 * dR_G/dz = (R_F(x, y, z) - z R_D(x, y, z) / 3) / 4 (pyvox.sggx.ndf_moment); by Euler's
 * rule for R_G (degree 1/2) the c_i before normalising sum to 2 R_G, which gives R_G free. */
static void lobe_moment(pv_sggx S, double M[6], double *rg)
{
    float lf[3];
    pv_vec3 e[3];
    pv_eigen_sym3(S, lf, e);
    double l[3] = {lf[0] > 0.0f ? lf[0] : 0.0, lf[1] > 0.0f ? lf[1] : 0.0, lf[2] > 0.0f ? lf[2] : 0.0};
    double c[3] = {1.0, 0.0, 0.0};
    if (l[1] > 0.0) {  /* else rank 1 (or 0): every m is e_0 */
        double tot = 0.0;
        for (int i = 0; i < 3; ++i) {
            c[i] = 0.0;
            if (!(l[i] > 0.0)) continue;
            double rfi, rdi;
            carlson_rf_rd(l[(i + 1) % 3], l[(i + 2) % 3], l[i], 6, &rfi, &rdi);
            c[i] = l[i] * (rfi - l[i] * rdi / 3.0);
            tot += c[i];
        }
        for (int i = 0; i < 3; ++i) c[i] = tot > 0.0 ? c[i] / tot : (i == 0);
        *rg = 0.5 * tot;
    } else {
        *rg = 0.5 * sqrt(l[0]);
    }
    for (int q = 0; q < 6; ++q) M[q] = 0.0;
    for (int i = 0; i < 3; ++i) {
        double x = e[i].x, y = e[i].y, z = e[i].z;
        M[0] += c[i] * x * x; M[1] += c[i] * y * y; M[2] += c[i] * z * z;
        M[3] += c[i] * x * y; M[4] += c[i] * x * z; M[5] += c[i] * y * z;
    }
}

/* The refit of cluster c in closed form: what `refit` tends to as N grows. The moment
 * M = sum w_i M_i (lobe_moment), its eigenvectors e_k, and the mean |e_k . m| of each
 * lobe, 2 sigma_i(e_k) / A_i with A_i = 4 R_G: s_k = sum w_i sigma_i(e_k) / R_G,i (the
 * common factor drops out of the normalised lobe). No samples: the closed distance's
 * merges. */
static pv_sggx refit_exact(int n, int c, const pv_lod_scratch *s)
{
    double M[6] = {0, 0, 0, 0, 0, 0}, rg[64];  /* n <= 8 K_in <= 64 (lod.c) */
    for (int i = 0; i < n; ++i) {
        if (c >= 0 && s->cl[i] != c) continue;
        double Mi[6];
        lobe_moment(s->S[i], Mi, &rg[i]);
        for (int q = 0; q < 6; ++q) M[q] += s->w[i] * Mi[q];
    }
    pv_vec3 e[3];
    moment_axes(M, e);
    double sk[3] = {0, 0, 0};
    for (int i = 0; i < n; ++i) {
        if (c >= 0 && s->cl[i] != c) continue;
        if (!(rg[i] > 0.0)) continue;
        for (int k = 0; k < 3; ++k) sk[k] += s->w[i] * (double)pv_sggx_sigma(s->S[i], e[k]) / rg[i];
    }
    float s3[3] = {(float)sk[0], (float)sk[1], (float)sk[2]};
    return pv_sggx_from_axes(e, s3);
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
        sample_lobes(P, voxel, n, np, s);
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
        else if (P->distance == PV_LOD_CLOSED) Sout[x] = refit_exact(n, c, s);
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
        sample_lobes(P, in->parent_key[p], n, 0, s);
        Sout[0] = refit(P, n, -1, s);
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
