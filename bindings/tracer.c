/* tracer.c: walking the sparse medium (DESIGN §6).
 *
 * A ray crosses the LoD levels in distance intervals (the footprint rule picks one level
 * per interval), each level's sparse tree (tracer.h) with a DDA per tier: over the top
 * grid's cells (512^3, 64^3 voxels or the L1 blocks themselves), inside an occupied one over
 * its 8^3 children, down to the L1 blocks (empty cells at any tier cost one mask test), and
 * each occupied block with
 *   - delta (Woodcock) tracking against the block's directional majorant
 *     sigma_maj(d) = density_scale * sum_a d_a^2 max_block(sigma_a) >= sigma_t(d), and ratio
 *     tracking for shadow rays, while the majorant's optical depth per voxel is small;
 *   - regular tracking voxel by voxel (exact: the medium is constant inside a voxel) once
 *     sigma_maj * h exceeds regular_depth, where delta tracking would spend ~sigma_maj * h
 *     null collisions per voxel crossed (a density of 1e6 would never finish).
 * Both are unbiased; every random number comes from the caller's counter-based stream.
 * Positions and distances are double so precision does not fall with the grid size, and
 * every cell boundary at every tier is the distance (origin + i h - o) / d of the plane of an
 * integer voxel index i, computed afresh (not accumulated) with the walk's one reciprocal of
 * d, so the tiers' boundaries agree bit for bit and the blocks a ray visits, with their
 * entry and exit distances, do not depend on how the tree is cut.
 */
#include "tracer.h"
#include <math.h>
#include <stddef.h>

/* sigma_t(d) = density_scale * sum_a d_a^2 sigma_a (DESIGN §6), of the voxel at block-ordered
 * position pos; the isotropic density mode stores the mean in all three sigma_a, which this
 * formula then returns. */
float pv_sigma_t(const pv_scene *sc, const pv_level *L, int32_t pos, pv_vec3 d)
{
    const float *s = L->sigma + 3 * (int64_t)pos;
    return sc->density_scale * (d.x * d.x * s[0] + d.y * d.y * s[1] + d.z * d.z * s[2]);
}

/* What a walk computes: a free flight (stop at the first real collision) or a
 * transmittance (ratio tracking, never stops early except when T reaches 0). */
typedef struct {
    int shadow;
    int level;     /* level being walked (the collision's, when the walk stops) */
    double t;      /* flight: collision distance */
    int32_t voxel; /* flight: voxel id hit */
    float T;       /* shadow: transmittance so far */
} pv_walk;

/* min and max of non-NaN doubles, as a compare (minsd): fmin and fmax are libm calls, their
 * NaN rules keep the compiler from inlining them, and they were ~4% of a render. */
static inline double dmin(double a, double b) { return b < a ? b : a; }
static inline double dmax(double a, double b) { return b > a ? b : a; }

static inline int loc3(int x, int y, int z) { return (x & 7) + PV_BLOCK * ((y & 7) + PV_BLOCK * (z & 7)); }

/* Position of the voxel at distance t inside L1 block bid at block coords b, or -1. */
static inline int32_t lookup(const pv_level *L, int32_t bid, const int b[3], const double o[3], pv_vec3 d, double t)
{
    double p[3] = {o[0] + d.x * t, o[1] + d.y * t, o[2] + d.z * t};
    int loc[3];
    for (int a = 0; a < 3; ++a) {
        int g = (int)floor((p[a] - L->origin[a]) / L->h) - b[a] * PV_BLOCK;
        loc[a] = g < 0 ? 0 : g > PV_BLOCK - 1 ? PV_BLOCK - 1 : g;
    }
    return pv_child(&L->node[0][bid], loc3(loc[0], loc[1], loc[2]));
}

/* Amanatides-Woo DDA over cells of S voxels in [lo, hi) per axis (cell units). */
typedef struct {
    int c[3], step[3], lo[3], hi[3];
    int64_t S;
    double tmax[3], inv[3];
} pv_dda;

/* Distance along axis a to the plane of voxel index i. */
static inline double plane_t(const pv_level *L, const double o[3], const double inv[3], int a, int64_t i)
{
    return (L->origin[a] + (double)i * L->h - o[a]) * inv[a];
}

static inline void dda_next_plane(pv_dda *g, const pv_level *L, const double o[3], int a)
{
    g->tmax[a] = g->step[a] > 0 ? plane_t(L, o, g->inv, a, (int64_t)(g->c[a] + 1) * g->S)
               : g->step[a] < 0 ? plane_t(L, o, g->inv, a, (int64_t)g->c[a] * g->S) : INFINITY;
}

static void dda_init(pv_dda *g, const pv_level *L, const double o[3], pv_vec3 d, double t, int64_t S,
                     const int lo[3], const int hi[3])
{
    const float dv[3] = {d.x, d.y, d.z};
    const double cell = (double)S * L->h;
    g->S = S;
    for (int a = 0; a < 3; ++a) {
        double p = o[a] + dv[a] * t;
        int c = (int)floor((p - L->origin[a]) / cell);
        c = c < lo[a] ? lo[a] : c > hi[a] - 1 ? hi[a] - 1 : c;
        g->c[a] = c; g->lo[a] = lo[a]; g->hi[a] = hi[a];
        g->step[a] = dv[a] > 0.0f ? 1 : dv[a] < 0.0f ? -1 : 0;
        g->inv[a] = dv[a] != 0.0f ? 1.0 / (double)dv[a] : 0.0;
        /* the first cell as the planes say, not the rounded position: a ray within rounding
         * of a plane reads as past it for up to ulp(p) / (2 |d_a|) of distance, and a child
         * DDA would keep that wrong cell to its parent's exit (helper-25 F1) */
        if (g->step[a] > 0) while (g->c[a] > lo[a] && plane_t(L, o, g->inv, a, (int64_t)g->c[a] * S) > t) --g->c[a];
        if (g->step[a] < 0) while (g->c[a] < hi[a] - 1 && plane_t(L, o, g->inv, a, (int64_t)(g->c[a] + 1) * S) > t) ++g->c[a];
        dda_next_plane(g, L, o, a);
    }
}

/* Distance at which the current cell is left. */
static inline double dda_exit(const pv_dda *g)
{
    return dmin(g->tmax[0], dmin(g->tmax[1], g->tmax[2]));
}

/* Step to the next cell; 0 when it leaves [lo, hi). */
static inline int dda_step(pv_dda *g, const pv_level *L, const double o[3])
{
    int a = (g->tmax[0] <= g->tmax[1]) ? (g->tmax[0] <= g->tmax[2] ? 0 : 2) : (g->tmax[1] <= g->tmax[2] ? 1 : 2);
    g->c[a] += g->step[a];
    dda_next_plane(g, L, o, a);
    return g->c[a] >= g->lo[a] && g->c[a] < g->hi[a];
}

/* Regular tracking through the voxels of one block over [t0, t1]: exact optical depth. */
static int block_regular(const pv_scene *sc, const pv_level *L, int32_t bid, const int b[3], const double o[3],
                         pv_vec3 d, double t0, double t1, pv_stream *rng, pv_walk *w)
{
    int lo[3], hi[3];
    for (int a = 0; a < 3; ++a) {
        lo[a] = b[a] * PV_BLOCK;
        hi[a] = (int64_t)lo[a] + PV_BLOCK < L->dims[a] ? lo[a] + PV_BLOCK : L->dims[a];
    }
    const pv_node *blk = &L->node[0][bid];
    pv_dda g;
    /* start inside the segment so the first cell is the one the segment enters */
    dda_init(&g, L, o, d, t0, 1, lo, hi);
    double tau = w->shadow ? 0.0 : -log(1.0 - (double)pv_next(rng)), od = 0.0, t = t0;
    for (;;) {
        double te = dmin(dda_exit(&g), t1);
        int32_t v = pv_child(blk, loc3(g.c[0], g.c[1], g.c[2]));
        if (v >= 0 && te > t) {
            double s = pv_sigma_t(sc, L, v, d), dtau = s * (te - t);
            if (!w->shadow && dtau >= tau) {
                w->t = t + tau / s;
                w->voxel = L->voxel[v];
                return 1;
            }
            tau -= dtau;
            od += dtau;
        }
        t = dmax(t, te);
        if (t >= t1 || !dda_step(&g, L, o)) break;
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
            w->voxel = L->voxel[v];
            return 1;
        }
    }
}

/* One occupied L1 block over [t0, t1]. */
static int walk_block(const pv_scene *sc, const pv_level *L, int32_t bid, const int b[3], const double o[3],
                      pv_vec3 d, double t0, double t1, double regular_depth, pv_stream *rng, pv_walk *w)
{
    const float *mj = L->maj + 3 * (int64_t)bid;
    double m = sc->density_scale * (d.x * d.x * mj[0] + d.y * d.y * mj[1] + d.z * d.z * mj[2]);
    if (!(m > 0.0)) return 0;
    return (m * L->h > regular_depth) ? block_regular(sc, L, bid, b, o, d, t0, t1, rng, w)
                                      : block_delta(sc, L, bid, b, o, d, t0, t1, m, rng, w);
}

/* The cells of tier `tier` (8^(tier+1) voxels an edge) in [lo, hi) over [t0, t1]: the top
 * grid's cells (parent < 0, tier L->tiers) or the children of node `parent` of tier
 * tier + 1. Returns 1 when the walk stops. */
static int walk_tier(const pv_scene *sc, const pv_level *L, int tier, int32_t parent, const int lo[3],
                     const int hi[3], const double o[3], pv_vec3 d, double t0, double t1, double regular_depth,
                     pv_stream *rng, pv_walk *w)
{
    pv_dda g;
    dda_init(&g, L, o, d, t0, (int64_t)PV_BLOCK << (3 * tier), lo, hi);
    const pv_node *up = parent >= 0 ? &L->node[tier + 1][parent] : NULL;
    double t = t0;
    for (;;) {
        double te = dmin(dda_exit(&g), t1);
        if (te > t) {
            int32_t id = up ? pv_child(up, loc3(g.c[0], g.c[1], g.c[2]))
                            : L->top[g.c[0] + (int64_t)L->tdims[0] * (g.c[1] + (int64_t)L->tdims[1] * g.c[2])];
            if (id >= 0) {
                int stop;
                if (tier == 0) stop = walk_block(sc, L, id, g.c, o, d, t, te, regular_depth, rng, w);
                else {
                    int clo[3], chi[3];
                    const int shift = 3 * tier;  /* child cells: 8^tier voxels an edge */
                    for (int a = 0; a < 3; ++a) {
                        int n = (int)(((int64_t)L->dims[a] + ((int64_t)1 << shift) - 1) >> shift);
                        clo[a] = g.c[a] * PV_BLOCK;
                        chi[a] = clo[a] + PV_BLOCK < n ? clo[a] + PV_BLOCK : n;
                    }
                    stop = walk_tier(sc, L, tier - 1, id, clo, chi, o, d, t, te, regular_depth, rng, w);
                }
                if (stop) return 1;
            }
        }
        t = dmax(t, te);
        if (t >= t1 || !dda_step(&g, L, o)) return 0;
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
        t0 = dmax(t0, n);
        t1 = dmin(t1, f);
    }
    if (!(t0 < t1)) return 0;
    const int zero[3] = {0, 0, 0};
    return walk_tier(sc, L, L->tiers, -1, zero, L->tdims, o, d, t0, t1, regular_depth, rng, w);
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
        double ta = dmax(sa - s0, 0.0), tb = sb - s0;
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
