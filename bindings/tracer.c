/* tracer.c: walking the sparse medium (DESIGN §6).
 *
 * A ray crosses the LoD levels in distance intervals (the footprint rule picks one level
 * per interval), each level's grid with a DDA over L1 blocks (empty blocks cost one table
 * read), and each occupied block with
 *   - delta (Woodcock) tracking against the block's directional majorant
 *     sigma_maj(d) = density_scale * sum_a d_a^2 max_block(sigma_a) >= sigma_t(d), and ratio
 *     tracking for shadow rays, while the majorant's optical depth per voxel is small;
 *   - regular tracking voxel by voxel (exact: the medium is constant inside a voxel) once
 *     sigma_maj * h exceeds regular_depth, where delta tracking would spend ~sigma_maj * h
 *     null collisions per voxel crossed (a density of 1e6 would never finish).
 * Both are unbiased; every random number comes from the caller's counter-based stream.
 * Positions and distances are double so precision does not fall with the grid size.
 */
#include "tracer.h"
#include <math.h>

/* sigma_t(d) = density_scale * sum_a d_a^2 sigma_a (DESIGN §6); the isotropic density
 * mode stores the mean in all three sigma_a, which this formula then returns. */
float pv_sigma_t(const pv_scene *sc, const pv_level *L, int32_t v, pv_vec3 d)
{
    const float *s = L->sigma + 3 * (int64_t)v;
    return sc->density_scale * (d.x * d.x * s[0] + d.y * d.y * s[1] + d.z * d.z * s[2]);
}

/* What a walk computes: a free flight (stop at the first real collision) or a
 * transmittance (ratio tracking, never stops early except when T reaches 0). */
typedef struct {
    int shadow;
    int level;     /* level being walked (the collision's, when the walk stops) */
    double t;      /* flight: collision distance */
    int32_t voxel; /* flight: voxel hit */
    float T;       /* shadow: transmittance so far */
} pv_walk;

/* Voxel id at distance t inside block (bx, by, bz), or -1 for an empty voxel. */
static inline int32_t lookup(const pv_level *L, int32_t bid, const int b[3], const double o[3], pv_vec3 d, double t)
{
    double p[3] = {o[0] + d.x * t, o[1] + d.y * t, o[2] + d.z * t};
    int loc[3];
    for (int a = 0; a < 3; ++a) {
        int g = (int)floor((p[a] - L->origin[a]) / L->h) - b[a] * PV_BLOCK;
        loc[a] = g < 0 ? 0 : g > PV_BLOCK - 1 ? PV_BLOCK - 1 : g;
    }
    return L->vox[(int64_t)bid * PV_BLOCK3 + loc[0] + PV_BLOCK * (loc[1] + PV_BLOCK * loc[2])];
}

/* Amanatides-Woo DDA over cells of size `cell` in [lo, hi) per axis. */
typedef struct {
    int c[3], step[3], lo[3], hi[3];
    double tmax[3], tdelta[3];
} pv_dda;

static void dda_init(pv_dda *g, const double o[3], pv_vec3 d, double t, double cell, const double org[3],
                     const int lo[3], const int hi[3])
{
    const float dv[3] = {d.x, d.y, d.z};
    for (int a = 0; a < 3; ++a) {
        double p = o[a] + dv[a] * t;
        int c = (int)floor((p - org[a]) / cell);
        c = c < lo[a] ? lo[a] : c > hi[a] - 1 ? hi[a] - 1 : c;
        g->c[a] = c; g->lo[a] = lo[a]; g->hi[a] = hi[a];
        if (dv[a] > 0.0f) {
            g->step[a] = 1;
            g->tmax[a] = (org[a] + (c + 1) * cell - o[a]) / dv[a];
            g->tdelta[a] = cell / dv[a];
        } else if (dv[a] < 0.0f) {
            g->step[a] = -1;
            g->tmax[a] = (org[a] + c * cell - o[a]) / dv[a];
            g->tdelta[a] = -cell / dv[a];
        } else {
            g->step[a] = 0;
            g->tmax[a] = INFINITY;
            g->tdelta[a] = INFINITY;
        }
    }
}

/* Distance at which the current cell is left. */
static inline double dda_exit(const pv_dda *g)
{
    return fmin(g->tmax[0], fmin(g->tmax[1], g->tmax[2]));
}

/* Step to the next cell; 0 when it leaves [lo, hi). */
static inline int dda_step(pv_dda *g)
{
    int a = (g->tmax[0] <= g->tmax[1]) ? (g->tmax[0] <= g->tmax[2] ? 0 : 2) : (g->tmax[1] <= g->tmax[2] ? 1 : 2);
    g->c[a] += g->step[a];
    g->tmax[a] += g->tdelta[a];
    return g->c[a] >= g->lo[a] && g->c[a] < g->hi[a];
}

/* Regular tracking through the voxels of one block over [t0, t1]: exact optical depth. */
static int block_regular(const pv_scene *sc, const pv_level *L, int32_t bid, const int b[3], const double o[3],
                         pv_vec3 d, double t0, double t1, pv_stream *rng, pv_walk *w)
{
    int lo[3], hi[3];
    for (int a = 0; a < 3; ++a) {
        lo[a] = b[a] * PV_BLOCK;
        hi[a] = lo[a] + PV_BLOCK < L->dims[a] ? lo[a] + PV_BLOCK : L->dims[a];
    }
    pv_dda g;
    /* start inside the segment so the first cell is the one the segment enters */
    dda_init(&g, o, d, t0, L->h, L->origin, lo, hi);
    double tau = w->shadow ? 0.0 : -log(1.0 - (double)pv_next(rng)), od = 0.0, t = t0;
    for (;;) {
        double te = fmin(dda_exit(&g), t1);
        int32_t v = L->vox[(int64_t)bid * PV_BLOCK3 + (g.c[0] - lo[0]) + PV_BLOCK * ((g.c[1] - lo[1]) + PV_BLOCK * (g.c[2] - lo[2]))];
        if (v >= 0 && te > t) {
            double s = pv_sigma_t(sc, L, v, d), dtau = s * (te - t);
            if (!w->shadow && dtau >= tau) {
                w->t = t + tau / s;
                w->voxel = v;
                return 1;
            }
            tau -= dtau;
            od += dtau;
        }
        t = te;
        if (t >= t1 || !dda_step(&g)) break;
    }
    if (!w->shadow) return 0;
    w->T *= (float)exp(-od);
    return !(w->T > 0.0f); /* an opaque block ends the shadow ray, as in block_delta */
}

/* Delta / ratio tracking through one block over [t0, t1] with majorant m. */
static int block_delta(const pv_scene *sc, const pv_level *L, int32_t bid, const int b[3], const double o[3],
                       pv_vec3 d, double t0, double t1, double m, pv_stream *rng, pv_walk *w)
{
    double t = t0;
    for (;;) {
        t -= log(1.0 - (double)pv_next(rng)) / m;
        if (t >= t1) return 0;
        int32_t v = lookup(L, bid, b, o, d, t);
        if (v < 0) continue;
        float s = pv_sigma_t(sc, L, v, d);
        if (w->shadow) {
            w->T *= (float)(1.0 - s / m);
            if (!(w->T > 0.0f)) return 1;
        } else if ((double)pv_next(rng) * m < s) {
            w->t = t;
            w->voxel = v;
            return 1;
        }
    }
}

/* Walk one level over [ta, tb]; returns 1 when the walk stops (collision, or T = 0). */
static int walk_level(const pv_scene *sc, const pv_level *L, const double o[3], pv_vec3 d, double ta, double tb,
                      double regular_depth, pv_stream *rng, pv_walk *w)
{
    const float dv[3] = {d.x, d.y, d.z};
    double t0 = ta, t1 = tb;
    for (int a = 0; a < 3; ++a) {
        double lo = L->origin[a], hi = lo + L->dims[a] * L->h;
        if (dv[a] == 0.0f) {
            if (o[a] < lo || o[a] > hi) return 0;
            continue;
        }
        double n = (lo - o[a]) / dv[a], f = (hi - o[a]) / dv[a];
        if (n > f) { double tmp = n; n = f; f = tmp; }
        t0 = fmax(t0, n);
        t1 = fmin(t1, f);
    }
    if (!(t0 < t1)) return 0;
    const double H = L->h * PV_BLOCK;
    const int zero[3] = {0, 0, 0};
    pv_dda g;
    dda_init(&g, o, d, t0, H, L->origin, zero, L->bdims);
    double t = t0;
    for (;;) {
        double te = fmin(dda_exit(&g), t1);
        int32_t bid = L->block_of[g.c[0] + (int64_t)L->bdims[0] * (g.c[1] + (int64_t)L->bdims[1] * g.c[2])];
        if (bid >= 0 && te > t) {
            const float *mj = L->maj + 3 * (int64_t)bid;
            double m = sc->density_scale * (d.x * d.x * mj[0] + d.y * d.y * mj[1] + d.z * d.z * mj[2]);
            if (m > 0.0) {
                int stop = (m * L->h > regular_depth) ? block_regular(sc, L, bid, g.c, o, d, t, te, rng, w)
                                                       : block_delta(sc, L, bid, g.c, o, d, t, te, m, rng, w);
                if (stop) return 1;
            }
        }
        t = te;
        if (t >= t1 || !dda_step(&g)) return 0;
    }
}

/* The LoD level used over each distance interval of a ray that starts at path length s0:
 * the footprint s * fp_scale of a camera ray at path length s selects level
 * floor(log2(footprint / h0)) clamped to the pyramid (the coarsest level whose voxels are
 * no larger than the footprint), so level k covers s in [S_k, S_k+1), S_k = 2^k h0 / fp_scale. */
static int walk(const pv_scene *sc, const double o[3], pv_vec3 d, double s0, pv_stream *rng, pv_walk *w)
{
    double regular_depth = sc->regular_depth;
    if (sc->lod_fixed >= 0 || sc->n_levels == 1) {
        int k = sc->lod_fixed >= 0 ? sc->lod_fixed : 0;
        w->level = k;
        return walk_level(sc, &sc->levels[k], o, d, 0.0, INFINITY, regular_depth, rng, w);
    }
    double h0 = sc->levels[0].h;
    for (int k = 0; k < sc->n_levels; ++k) {
        double sa = (k == 0) ? -INFINITY : ldexp(h0, k) / sc->fp_scale;
        double sb = (k == sc->n_levels - 1) ? INFINITY : ldexp(h0, k + 1) / sc->fp_scale;
        double ta = fmax(sa - s0, 0.0), tb = sb - s0;
        if (!(tb > ta)) continue;
        w->level = k;
        if (walk_level(sc, &sc->levels[k], o, d, ta, tb, regular_depth, rng, w)) return 1;
    }
    return 0;
}

int pv_free_flight(const pv_scene *sc, const double o[3], pv_vec3 d, double s0, pv_stream *rng,
                   double *t, int *level, int32_t *voxel)
{
    pv_walk w = {0, 0, 0.0, -1, 1.0f};
    if (!walk(sc, o, d, s0, rng, &w)) return 0;
    *t = w.t;
    *voxel = w.voxel;
    *level = w.level;
    return 1;
}

float pv_transmittance(const pv_scene *sc, const double o[3], pv_vec3 d, double s0, pv_stream *rng)
{
    pv_walk w = {1, 0, 0.0, -1, 1.0f};
    walk(sc, o, d, s0, rng, &w);
    return w.T > 0.0f ? w.T : 0.0f;
}
