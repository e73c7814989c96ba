/* tracer_path.c: path integration and the threaded image loop (DESIGN §6, paper §5.2).
 *
 * One pixel sample follows a path: free flight (tracer.c), albedo, lobe choice, light
 * sampling with ratio-tracked shadow rays, phase sampling, Russian roulette. MIS (power
 * heuristic) combines light and phase sampling per scattering vertex:
 *   - isotropic and specular phases have pdf == value, so both weights are exact;
 *   - the diffuse SGGX phase has no closed form; its value and its pdf (the same
 *     function) are each replaced by an independent one-sample unbiased estimate
 *     (pv_sggx_diffuse_eval). The two MIS weights sum to 1 for any value of the estimate
 *     and the estimate has the same law in both branches, so the sum stays unbiased;
 *   - the rough fiber phase (pv/medium.h, fiber_beta > 0) is evaluated for one tangent
 *     drawn per vertex (below); the smooth fiber (fiber_beta 0) is a delta in the
 *     longitudinal angle: phase sampling only, no light sampling.
 * With several lobes the lobe is chosen once per vertex (probability ~ weight x projected
 * area, the weights divided by each lobe's flake area on the host) and both strategies use
 * that lobe, i.e. MIS per lobe, which is unbiased for the mixture. `mis = 0` turns light sampling off: pure phase sampling for every phase.
 * Random numbers: key (seed, pixel), counter (sample, event, purpose), see tracer.h; a
 * pixel's value does not depend on the tile order or the thread that renders it.
 */
#define _POSIX_C_SOURCE 200809L
#include "tracer.h"
#include <math.h>
#include <pthread.h>
#include <string.h>

#define PV_FIBER_ATTEMPTS 64

static void env_radiance(const pv_scene *sc, pv_vec3 d, float L[3])
{
    if (sc->env_map) {
        float u, v;
        pv_latlong_uv(d, &u, &v);
        int col = (int)fminf(u * sc->env_w, sc->env_w - 1), row = (int)fminf(v * sc->env_h, sc->env_h - 1);
        const float *p = sc->env_map + 3 * ((int64_t)row * sc->env_w + col);
        L[0] = p[0]; L[1] = p[1]; L[2] = p[2];
    } else {
        L[0] = sc->env_const[0]; L[1] = sc->env_const[1]; L[2] = sc->env_const[2];
    }
    if (sc->has_sun && pv_in_cone(d, sc->sun_dir, sc->sun_omc)) {
        L[0] += sc->sun_radiance[0]; L[1] += sc->sun_radiance[1]; L[2] += sc->sun_radiance[2];
    }
}

/* Solid-angle pdf of light sampling: the environment and the sun as one mixture. */
static float light_pdf(const pv_scene *sc, pv_vec3 d)
{
    float p_env = sc->env_map ? pv_envmap_pdf(sc->env_marg, sc->env_cond, sc->env_w, sc->env_h, d)
                              : 0.25f * PV_INV_PI;
    float p = (1.0f - sc->p_sun) * p_env;
    if (sc->has_sun && pv_in_cone(d, sc->sun_dir, sc->sun_omc))
        p += sc->p_sun / (2.0f * PV_PI * sc->sun_omc);
    return p;
}

static pv_vec3 light_sample(const pv_scene *sc, pv_stream *rng, float *pdf)
{
    float us = pv_next(rng), u1 = pv_next(rng), u2 = pv_next(rng);
    pv_vec3 d;
    if (sc->has_sun && us < sc->p_sun) d = pv_sample_cone(sc->sun_dir, sc->sun_omc, u1, u2);
    else if (sc->env_map) {
        float p;
        d = pv_envmap_sample(sc->env_marg, sc->env_cond, sc->env_w, sc->env_h, u1, u2, &p);
    } else d = pv_sphere_uniform(u1, u2);
    *pdf = light_pdf(sc, d);
    return d;
}

/* R_G(mu_1, mu_2, 0) from sum = mu_1 + mu_2 and prod = mu_1 mu_2 (mu >= 0): an eighth of the
 * perimeter of the ellipse of semi-axes sqrt(mu_1), sqrt(mu_2) (DLMF 19.9.9 with 19.25.1),
 * by Ramanujan's second formula with Cantrell's (2001) term, exact at both ends (a circle,
 * a segment) and within 1.5e-5 between (measured against scipy.special.elliprg; the
 * arithmetic-geometric mean is exact and made the fiber renders 4-10% slower). In terms of
 * sum and prod, a + b = sqrt(sum + 2 sqrt(prod)) and h = ((a - b) / (a + b))^2 =
 * (sum - 2 sqrt(prod)) / (sum + 2 sqrt(prod)): no eigenvalues needed. */
static double rg_pair(double sum, double prod)
{
    const double pi = 3.14159265358979323846, cantrell = 4.0 / 3.14159265358979323846 - 14.0 / 11.0;
    if (!(sum > 0.0)) return 0.0;
    double q = prod > 0.0 ? 2.0 * sqrt(prod) : 0.0;
    if (q > sum) q = sum;  /* rounding: 2 sqrt(mu_1 mu_2) <= mu_1 + mu_2 */
    double h = (sum - q) / (sum + q), h2 = h * h, h4 = h2 * h2;
    return 0.125 * pi * sqrt(sum + q) * (1.0 + 3.0 * h / (10.0 + sqrt(4.0 - 3.0 * h)) + cantrell * h4 * h4 * h4);
}

double pv_fiber_cross(pv_sggx S, pv_vec3 wi)
{
    /* in double: the products of float entries are exact there, so the cofactors (which
     * cancel to O(a^2) for a sharp lobe of roughness a) keep their digits */
    double xx = S.xx, yy = S.yy, zz = S.zz, xy = S.xy, xz = S.xz, yz = S.yz;
    double x = wi.x, y = wi.y, z = wi.z, r = sqrt(x * x + y * y + z * z);
    /* a float32 unit vector is unit to ~6e-8, which end-on (sum ~ 1e-3) moves sum by 1e-4 */
    if (r > 0.0) { x /= r; y /= r; z /= r; }
    double quad = xx * x * x + yy * y * y + zz * z * z + 2.0 * (xy * x * y + xz * x * z + yz * y * z);
    double sum = xx + yy + zz - quad;  /* tr(P S P), P = I - wi wi^T */
    double cxx = yy * zz - yz * yz, cyy = xx * zz - xz * xz, czz = xx * yy - xy * xy;
    double cxy = xz * yz - xy * zz, cxz = xy * yz - xz * yy, cyz = xy * xz - xx * yz;
    /* det of S restricted to the plane across wi: wi^T adj(S) wi */
    double prod = cxx * x * x + cyy * y * y + czz * z * z + 2.0 * (cxy * x * y + cxz * x * z + cyz * y * z);
    return 4.0 * rg_pair(sum, prod);
}

/* Lobe k of voxel v with probability ~ weight_k x the area it shows wi: the projected area
 * sigma_k(wi) of its flakes, or for the fiber phase its fibers' cross-section
 * (pv_fiber_cross: flake area x E|sin(wi, t)|, exact). The weights arrive divided by each
 * lobe's flake area (pyvox.render.mixture_weights), so the choice is per unit of mass and
 * does not depend on how a lobe is scaled. One used lobe: no areas to compute. */
int pv_choose_lobe(const float *lob, const float *wt, int K, pv_vec3 wi, int phase, float u)
{
    float a[PV_MAX_LOBES], total = 0.0f;
    int last = 0, used = 0;
    if (K > PV_MAX_LOBES) K = PV_MAX_LOBES;
    for (int k = 0; k < K; ++k)
        if (wt[k] > 0.0f) { last = k; ++used; }
    if (used <= 1) return last;
    for (int k = 0; k < K; ++k) {
        a[k] = 0.0f;
        if (!(wt[k] > 0.0f)) continue;
        pv_sggx S = pv_sggx_load(lob, (pv_u32)k);
        float area = (phase == PV_PHASE_FIBER) ? (float)pv_fiber_cross(S, wi) : pv_sggx_sigma(S, wi);
        a[k] = wt[k] * area;
        total += a[k];
    }
    float x = u * total;
    for (int k = 0; k < K; ++k) {
        if (a[k] > 0.0f && x < a[k]) return k;
        x -= a[k];
    }
    return last;
}

static pv_sggx choose_lobe(const pv_level *L, int32_t v, pv_vec3 wi, int phase, float u)
{
    const float *lob = L->lobes + (int64_t)v * L->K * 6, *wt = L->weights + (int64_t)v * L->K;
    return pv_sggx_load(lob, (pv_u32)pv_choose_lobe(lob, wt, L->K, wi, phase, u));
}

/* A tangent t drawn with density ~ D(t) |sin(wi, t)| (the fibers a ray meets, weighted by
 * their cross-section): t ~ D exactly (pv_sggx_sample_ndf, keyed by two words of the
 * path's stream), accepted with probability |sin(wi, t)|. After PV_FIBER_ATTEMPTS
 * rejections (wi along every tangent) the last t is used. */
pv_vec3 pv_fiber_tangent(pv_sggx S, pv_vec3 wi, pv_stream *rng)
{
    uint32_t k0 = pv_next_u32(rng), k1 = pv_next_u32(rng);
    pv_vec3 t = pv_v3(0.0f, 0.0f, 1.0f);
    for (uint32_t j = 0; j < PV_FIBER_ATTEMPTS; ++j) {
        t = pv_sggx_sample_ndf(S, k0, k1, j);
        float c = pv_dot3(t, wi);
        if (pv_next(rng) < sqrtf(fmaxf(1.0f - c * c, 0.0f))) break;
    }
    return t;
}

/* Scatter off tangent t: the smooth cone (beta 0) or the rough fiber (pv/medium.h). */
static pv_vec3 fiber_scatter(pv_vec3 t, pv_vec3 wi, float beta, pv_stream *rng)
{
    if (beta > 0.0f) {
        float u1 = pv_next(rng), u2 = pv_next(rng);
        return pv_fiber_rough_sample(t, wi, beta, u1, u2);
    }
    return pv_fiber_scatter(t, wi, pv_next(rng));
}

/* The fiber phase of lobe S: a tangent, then its scatter. */
pv_vec3 pv_fiber_sample(pv_sggx S, pv_vec3 wi, float beta, pv_stream *rng)
{
    return fiber_scatter(pv_fiber_tangent(S, wi, rng), wi, beta, rng);
}

/* Phase value (pdf == value for every phase that is evaluated); diffuse: an estimate;
 * fiber: the rough fiber of the vertex's tangent t (the tangent is chosen once per vertex,
 * like the lobe, so light and phase sampling share it: MIS per tangent, unbiased for the
 * mixture). */
static float phase_eval(const pv_scene *sc, pv_sggx S, pv_vec3 t, pv_vec3 wi, pv_vec3 wo, pv_stream *rng)
{
    if (sc->phase == PV_PHASE_ISOTROPIC) return 0.25f * PV_INV_PI;
    if (sc->phase == PV_PHASE_SPECULAR) return pv_sggx_specular_eval(S, wi, wo);
    if (sc->phase == PV_PHASE_FIBER) return pv_fiber_rough_eval(t, wi, wo, sc->fiber_beta);
    float u1 = pv_next(rng), u2 = pv_next(rng);
    return pv_sggx_diffuse_eval(S, wi, wo, u1, u2);
}

static pv_vec3 phase_sample(const pv_scene *sc, pv_sggx S, pv_vec3 t, pv_vec3 wi, pv_stream *rng)
{
    if (sc->phase == PV_PHASE_FIBER) return fiber_scatter(t, wi, sc->fiber_beta, rng);
    float u1 = pv_next(rng), u2 = pv_next(rng);
    if (sc->phase == PV_PHASE_ISOTROPIC) return pv_sphere_uniform(u1, u2);
    if (sc->phase == PV_PHASE_SPECULAR) return pv_sggx_specular_sample(S, wi, u1, u2);
    float u3 = pv_next(rng), u4 = pv_next(rng);
    return pv_sggx_diffuse_sample(S, wi, u1, u2, u3, u4);
}

void pv_trace_sample(const pv_scene *sc, uint32_t px, uint32_t py, uint32_t sample, float out[4])
{
    const uint32_t k0 = sc->seed, k1 = py * (uint32_t)sc->width + px;
    pv_stream rng;
    pv_stream_init(&rng, k0, k1, sample, 0xFFFFFFFFu, PV_RNG_CAMERA);
    double sx = (2.0 * (px + (double)pv_next(&rng)) / sc->width - 1.0) * sc->tan_half * sc->aspect;
    double sy = (1.0 - 2.0 * (py + (double)pv_next(&rng)) / sc->height) * sc->tan_half;
    double o[3], dd[3], n = 0.0;
    for (int a = 0; a < 3; ++a) {
        o[a] = sc->eye[a];
        dd[a] = sc->fwd[a] + sx * sc->right[a] + sy * sc->up[a];
        n += dd[a] * dd[a];
    }
    n = 1.0 / sqrt(n);
    pv_vec3 d = pv_v3((float)(dd[0] * n), (float)(dd[1] * n), (float)(dd[2] * n));
    const int lights = sc->has_sun || sc->env_map || sc->env_const[0] > 0.0f || sc->env_const[1] > 0.0f
                       || sc->env_const[2] > 0.0f;
    const int nee = sc->mis && lights && (sc->phase != PV_PHASE_FIBER || sc->fiber_beta > 0.0f);
    float thr[3] = {1.0f, 1.0f, 1.0f}, L[3] = {0.0f, 0.0f, 0.0f}, alpha = 0.0f;
    float pdf_phase = 0.0f; /* pdf of the last phase sample, for the MIS weight of an escape */
    int mis_escape = 0;     /* whether the last direction was also reachable by light sampling */
    double s = 0.0;         /* path length from the camera: the footprint grows with it */
    for (uint32_t depth = 0;; ++depth) {
        double t;
        int level;
        int32_t v;
        pv_stream_init(&rng, k0, k1, sample, depth, PV_RNG_FLIGHT);
        if (!pv_free_flight(sc, o, d, s, &rng, &t, &level, &v)) {
            float Le[3];
            env_radiance(sc, d, Le);
            float w = mis_escape ? pv_power_heuristic(pdf_phase, light_pdf(sc, d)) : 1.0f;
            for (int c = 0; c < 3; ++c) L[c] += thr[c] * Le[c] * w;
            break;
        }
        if (depth == 0) alpha = 1.0f;
        if ((int)depth >= sc->max_depth) break;
        o[0] += d.x * t; o[1] += d.y * t; o[2] += d.z * t;
        s += t;
        const pv_level *lev = &sc->levels[level];
        uint32_t mat = lev->material[v];
        const float *alb = sc->albedo + 3 * (sc->n_albedo == 1 ? 0 : (mat < (uint32_t)sc->n_albedo ? mat : 0));
        for (int c = 0; c < 3; ++c) thr[c] *= alb[c];
        pv_vec3 wi = pv_scale3(d, -1.0f);
        pv_stream_init(&rng, k0, k1, sample, depth, PV_RNG_PHASE);
        pv_sggx S = pv_sggx_make(1.0f, 1.0f, 1.0f, 0.0f, 0.0f, 0.0f);
        if (sc->phase != PV_PHASE_ISOTROPIC) S = choose_lobe(lev, v, wi, sc->phase, pv_next(&rng));
        pv_vec3 tan = pv_v3(0.0f, 0.0f, 1.0f);
        if (sc->phase == PV_PHASE_FIBER) tan = pv_fiber_tangent(S, wi, &rng);
        if (nee) {
            pv_stream lr;
            pv_stream_init(&lr, k0, k1, sample, depth, PV_RNG_LIGHT);
            float pdf_l;
            pv_vec3 wl = light_sample(sc, &lr, &pdf_l);
            float f = pdf_l > 0.0f ? phase_eval(sc, S, tan, wi, wl, &lr) : 0.0f;
            if (f > 0.0f) {
                float Le[3];
                env_radiance(sc, wl, Le);
                if (Le[0] > 0.0f || Le[1] > 0.0f || Le[2] > 0.0f) {
                    float q = (sc->phase == PV_PHASE_DIFFUSE) ? phase_eval(sc, S, tan, wi, wl, &lr) : f;
                    float Tr = pv_transmittance(sc, o, wl, s, &lr);
                    float wgt = f * Tr * pv_power_heuristic(pdf_l, q) / pdf_l;
                    for (int c = 0; c < 3; ++c) L[c] += thr[c] * Le[c] * wgt;
                }
            }
        }
        pv_vec3 wo = phase_sample(sc, S, tan, wi, &rng);
        mis_escape = nee;
        if (nee) pdf_phase = phase_eval(sc, S, tan, wi, wo, &rng);
        /* Russian roulette as pbrt-v4: survive with probability max(throughput) when it
         * is below 1, so the throughput never grows past 1 (no heavy tail). */
        float q = fmaxf(thr[0], fmaxf(thr[1], thr[2]));
        if ((int)depth + 1 >= sc->rr_depth && q < 1.0f) {
            pv_stream rr;
            pv_stream_init(&rr, k0, k1, sample, depth, PV_RNG_RR);
            if (!(pv_next(&rr) < q)) break;
            for (int c = 0; c < 3; ++c) thr[c] /= q;
        }
        d = wo;
    }
    for (int c = 0; c < 3; ++c) out[c] = L[c];
    out[3] = alpha;
}

/* ---- threads over tiles -------------------------------------------------------------- */

typedef struct {
    pv_scene *sc;
    int64_t next_tile; /* shared work counter (atomic) */
    int tiles_x, n_tiles;
} pv_job;

static void render_tile(pv_scene *sc, int tx, int ty)
{
    int x0 = tx * sc->tile, y0 = ty * sc->tile;
    int x1 = x0 + sc->tile < sc->width ? x0 + sc->tile : sc->width;
    int y1 = y0 + sc->tile < sc->height ? y0 + sc->tile : sc->height;
    for (int y = y0; y < y1; ++y)
        for (int x = x0; x < x1; ++x) {
            double acc[4] = {0.0, 0.0, 0.0, 0.0};
            for (int k = 0; k < sc->spp; ++k) {
                float r[4];
                pv_trace_sample(sc, (uint32_t)x, (uint32_t)y, (uint32_t)k, r);
                /* a NaN or Inf sample (none is expected) must not poison the pixel; it is
                 * counted (progress[2]) so that render() reports it instead of a silent bias */
                int bad = 0;
                for (int c = 0; c < 4; ++c) bad |= !isfinite(r[c]);
                if (bad) __atomic_fetch_add(&sc->progress[2], 1, __ATOMIC_RELAXED);
                for (int c = 0; c < 4; ++c) acc[c] += isfinite(r[c]) ? r[c] : 0.0f;
            }
            float *o = sc->out + 4 * ((int64_t)y * sc->width + x);
            for (int c = 0; c < 4; ++c) o[c] = (float)(acc[c] / sc->spp);
        }
    __atomic_fetch_add(&sc->progress[0], (int64_t)(x1 - x0) * (y1 - y0), __ATOMIC_RELAXED);
}

static void *worker(void *arg)
{
    pv_job *job = (pv_job *)arg;
    for (;;) {
        if (__atomic_load_n(&job->sc->progress[1], __ATOMIC_RELAXED)) break;
        int64_t i = __atomic_fetch_add(&job->next_tile, 1, __ATOMIC_RELAXED);
        if (i >= job->n_tiles) break;
        render_tile(job->sc, (int)(i % job->tiles_x), (int)(i / job->tiles_x));
    }
    return NULL;
}

void pv_render_image(pv_scene *sc)
{
    pv_job job;
    job.sc = sc;
    job.next_tile = 0;
    job.tiles_x = (sc->width + sc->tile - 1) / sc->tile;
    job.n_tiles = job.tiles_x * ((sc->height + sc->tile - 1) / sc->tile);
    int n = sc->threads < 1 ? 1 : sc->threads > 256 ? 256 : sc->threads;
    pthread_t tid[256];
    int started = 0;
    for (int i = 1; i < n; ++i) {
        if (pthread_create(&tid[started], NULL, worker, &job) != 0) break; /* fewer threads, same image */
        ++started;
    }
    worker(&job);
    for (int i = 0; i < started; ++i) pthread_join(tid[i], NULL);
}
