/* pv/medium.h: the path tracer's light and phase math that is not SGGX itself.
 *
 * Written in the C99/OpenCL common subset like the other pv/ headers, so a GPU tracer can
 * reuse it; pyvox/reference/render.py restates it in numpy for the tests.
 *
 * Lat-long convention (Mitsuba 3's `envmap`, so exported scenes match): y is up,
 *   u = atan2(d.x, -d.z) / (2 pi) (wrapped to [0, 1)),  v = acos(d.y) / pi,
 * row 0 of the image is v = 0 (the zenith), column 0 is u = 0.
 */
#ifndef PV_MEDIUM_H
#define PV_MEDIUM_H
#include "common.h"
#include "vec3.h"

/* Direction of lat-long coordinates (u, v) in [0,1]^2. */
PV_FN pv_vec3 pv_latlong_dir(float u, float v)
{
    float theta = PV_PI * v, phi = 2.0f * PV_PI * u, st = pv_sinf(theta);
    return pv_v3(st * pv_sinf(phi), pv_cosf(theta), -st * pv_cosf(phi));
}

/* Inverse of pv_latlong_dir for a unit direction. */
PV_FN void pv_latlong_uv(pv_vec3 d, float *u, float *v)
{
    float uu = pv_atan2f(d.x, -d.z) * (0.5f * PV_INV_PI);
    if (uu < 0.0f) uu += 1.0f;
    *u = pv_clampf(uu, 0.0f, 1.0f);
    /* atan2 rather than acos(d.y): acos loses half its digits near the poles, where the
     * env-map pdf's 1/sin(theta) would then amplify the error */
    *v = pv_clampf(pv_atan2f(pv_sqrtf(d.x * d.x + d.z * d.z), d.y) * PV_INV_PI, 0.0f, 1.0f);
}

/* Uniform direction in the cone of half-angle r about unit axis a, given omc = 1 - cos r
 * (computed in double by the host: in float32, cos r rounds to 1 below r ~ 0.014 degrees);
 * pdf = 1 / (2 pi omc). 1 - cos theta = u1 omc keeps its relative precision, and so does
 * sin theta = sqrt(t (2 - t)). */
PV_FN pv_vec3 pv_sample_cone(pv_vec3 a, float omc, float u1, float u2)
{
    float t = u1 * omc, c = 1.0f - t, s = pv_sqrtf(pv_fmaxf(t * (2.0f - t), 0.0f));
    float phi = 2.0f * PV_PI * u2;
    pv_vec3 b1, b2;
    pv_basis3(a, &b1, &b2);
    return pv_add3(pv_add3(pv_scale3(b1, s * pv_cosf(phi)), pv_scale3(b2, s * pv_sinf(phi))), pv_scale3(a, c));
}

/* Whether direction d (any length) lies in the cone of half-angle r < 90 degrees about unit
 * axis a, given omc = 1 - cos r: sin^2 theta <= sin^2 r = omc (2 - omc), from |d x a|^2,
 * which keeps its relative precision at small angles where d . a >= cos r does not. */
PV_FN int pv_in_cone(pv_vec3 d, pv_vec3 a, float omc)
{
    pv_vec3 x = pv_cross3(d, a);
    return pv_dot3(d, a) > 0.0f && pv_dot3(x, x) <= omc * (2.0f - omc) * pv_dot3(d, d);
}

/* Power heuristic (beta = 2) weight of the strategy with pdf pa against pb. */
PV_FN float pv_power_heuristic(float pa, float pb)
{
    float a2 = pa * pa, b2 = pb * pb;
    return (a2 + b2 > 0.0f) ? a2 / (a2 + b2) : 0.0f;
}

/* Fiber scattering off one straight fiber of unit tangent t: the specular reflection off
 * a cylinder keeps the component of the ray direction along the fiber and spreads the
 * rest over the azimuth. Here the azimuth is uniform (a Marschner-free model: the R lobe
 * of a fiber with no azimuthal structure). A smooth fiber puts wo on the cone
 * wo . t = -wi . t (wi points away from the scattering point): a delta in the
 * longitudinal angle, sampled but never evaluated. */
PV_FN pv_vec3 pv_fiber_dir(pv_vec3 t, float ct, float u)
{
    float st = pv_sqrtf(pv_fmaxf(1.0f - ct * ct, 0.0f));
    float phi = 2.0f * PV_PI * u;
    pv_vec3 b1, b2;
    pv_basis3(t, &b1, &b2);
    return pv_normalize3(pv_add3(pv_scale3(t, ct),
                                 pv_add3(pv_scale3(b1, st * pv_cosf(phi)), pv_scale3(b2, st * pv_sinf(phi)))));
}

PV_FN pv_vec3 pv_fiber_scatter(pv_vec3 t, pv_vec3 wi, float u)
{
    return pv_fiber_dir(t, -pv_dot3(wi, t), u);
}

/* A rough fiber (longitudinal roughness beta in (0, 1]): s = wo . t spreads about the
 * smooth cone's s0 = -wi . t with the tent density (1 - |s - s0| / beta) / beta, folded
 * back into [-1, 1] at the ends (s -> 2 - s, s -> -2 - s), azimuth uniform. The solid
 * angle element is ds dphi, so the phase is K(s | s0) / (2 pi): it integrates to 1 for
 * every wi, and the folded tent is symmetric in (s, s0), so the phase is reciprocal
 * (K(wo . t | -wi . t) = K(wi . t | -wo . t)). Evaluable, so the tracer light-samples it.
 * beta 0.25 spreads the longitudinal angle by about 6 degrees (standard deviation) near
 * normal incidence, the R lobe width of measured hair and fibers. */
PV_FN float pv_tent_inv(float u)
{
    return (u < 0.5f) ? pv_sqrtf(2.0f * u) - 1.0f : 1.0f - pv_sqrtf(pv_fmaxf(2.0f - 2.0f * u, 0.0f));
}

PV_FN float pv_tent(float x)
{
    return pv_fmaxf(1.0f - pv_fabsf(x), 0.0f);
}

PV_FN pv_vec3 pv_fiber_rough_sample(pv_vec3 t, pv_vec3 wi, float beta, float u1, float u2)
{
    float s = -pv_dot3(wi, t) + beta * pv_tent_inv(u1);
    if (s > 1.0f) s = 2.0f - s;
    else if (s < -1.0f) s = -2.0f - s;
    return pv_fiber_dir(t, pv_clampf(s, -1.0f, 1.0f), u2);
}

PV_FN float pv_fiber_rough_eval(pv_vec3 t, pv_vec3 wi, pv_vec3 wo, float beta)
{
    float s0 = -pv_dot3(wi, t), s = pv_dot3(wo, t), ib = 1.0f / beta;
    float k = pv_tent((s - s0) * ib) + pv_tent((2.0f - s - s0) * ib) + pv_tent((-2.0f - s - s0) * ib);
    return k * ib * (0.5f * PV_INV_PI);
}

/* Index i with cdf[i] <= u < cdf[i+1] in a non-decreasing cdf[0..n] (cdf[0] = 0,
 * cdf[n] = 1); rows of zero probability are never returned for u in [0, 1). */
PV_FN int pv_cdf_find(const PV_GLOBAL float *cdf, int n, float u)
{
    int lo = 0, hi = n;
    while (hi - lo > 1) {
        int mid = (lo + hi) >> 1;
        if (cdf[mid] <= u) lo = mid; else hi = mid;
    }
    return lo;
}

/* Importance sampling of a W x H lat-long map by a 2D piecewise-constant density whose
 * texel weights are max(r, g, b) * sin(theta_row) (built in pyvox/render.py):
 * marg[0..H] is the row cdf, cond[row * (W + 1) + 0..W] the column cdf of each row.
 * Returns the direction; *pdf is its solid-angle density p_texel W H / (2 pi^2 sin theta). */
PV_FN pv_vec3 pv_envmap_sample(const PV_GLOBAL float *marg, const PV_GLOBAL float *cond, int W, int H,
                               float u1, float u2, float *pdf)
{
    int row = pv_cdf_find(marg, H, u1);
    float pr = marg[row + 1] - marg[row];
    float fv = (pr > 0.0f) ? (u1 - marg[row]) / pr : 0.5f;
    const PV_GLOBAL float *c = cond + (pv_u64)row * (W + 1);
    int col = pv_cdf_find(c, W, u2);
    float pc = c[col + 1] - c[col];
    float fu = (pc > 0.0f) ? (u2 - c[col]) / pc : 0.5f;
    float v = ((float)row + pv_clampf(fv, 0.0f, 1.0f)) / (float)H;
    float u = ((float)col + pv_clampf(fu, 0.0f, 1.0f)) / (float)W;
    float st = pv_sinf(PV_PI * v);
    *pdf = (st > 0.0f) ? pr * pc * (float)(W * H) / (2.0f * PV_PI * PV_PI * st) : 0.0f;
    return pv_latlong_dir(u, v);
}

/* Solid-angle density of pv_envmap_sample at unit direction d. */
PV_FN float pv_envmap_pdf(const PV_GLOBAL float *marg, const PV_GLOBAL float *cond, int W, int H, pv_vec3 d)
{
    float u, v;
    pv_latlong_uv(d, &u, &v);
    int row = (int)pv_fminf(v * (float)H, (float)(H - 1)), col = (int)pv_fminf(u * (float)W, (float)(W - 1));
    const PV_GLOBAL float *c = cond + (pv_u64)row * (W + 1);
    float p = (marg[row + 1] - marg[row]) * (c[col + 1] - c[col]);
    float st = pv_sinf(PV_PI * v);
    return (st > 0.0f) ? p * (float)(W * H) / (2.0f * PV_PI * PV_PI * st) : 0.0f;
}

#endif /* PV_MEDIUM_H */
