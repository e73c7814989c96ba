/* pv/sggx.h: the SGGX microflake distribution (Heitz, Dupuy, Crassin, Dachsbacher 2015).
 *
 * One implementation for the OpenCL kernels and the C extension; pyvox/sggx.py restates
 * it in numpy. S is symmetric positive definite, stored as [Sxx, Syy, Szz, Sxy, Sxz, Syz]
 * (Mitsuba's order) and scaled so its largest eigenvalue is 1.
 *
 *   sigma(w) = sqrt(w^T S w)                            projected area
 *   D(m)     = 1 / (pi sqrt(det S) (m^T S^-1 m)^2)       not a unit pdf: the identity is
 *   integral <w,m>_+ D(m) dm = sigma(w)
 *   D_wi(m)  = <wi,m>_+ D(m) / sigma(wi)                 the visible NDF, a unit pdf
 *
 * Directions are axial: D(m) = D(-m). Phase-function convention: wi and wo both point
 * away from the scattering point (wi = -ray direction).
 */
#ifndef PV_SGGX_H
#define PV_SGGX_H
#include "common.h"
#include "vec3.h"
#include "rng.h"

typedef struct { float xx, yy, zz, xy, xz, yz; } pv_sggx;

PV_FN pv_sggx pv_sggx_make(float xx, float yy, float zz, float xy, float xz, float yz)
{
    pv_sggx s; s.xx = xx; s.yy = yy; s.zz = zz; s.xy = xy; s.xz = xz; s.yz = yz; return s;
}
PV_FN pv_sggx pv_sggx_load(const PV_GLOBAL float *p, pv_u32 i)
{
    const PV_GLOBAL float *q = p + 6 * (pv_u64)i;
    return pv_sggx_make(q[0], q[1], q[2], q[3], q[4], q[5]);
}
PV_FN void pv_sggx_store(PV_GLOBAL float *p, pv_u32 i, pv_sggx s)
{
    PV_GLOBAL float *q = p + 6 * (pv_u64)i;
    q[0] = s.xx; q[1] = s.yy; q[2] = s.zz; q[3] = s.xy; q[4] = s.xz; q[5] = s.yz;
}

/* w^T S w */
PV_FN float pv_sggx_quad(pv_sggx S, pv_vec3 w)
{
    return w.x * w.x * S.xx + w.y * w.y * S.yy + w.z * w.z * S.zz
         + 2.0f * (w.x * w.y * S.xy + w.x * w.z * S.xz + w.y * w.z * S.yz);
}
PV_FN float pv_sggx_sigma(pv_sggx S, pv_vec3 w) { return pv_sqrtf(pv_fmaxf(pv_sggx_quad(S, w), 0.0f)); }

/* S v */
PV_FN pv_vec3 pv_sggx_mul(pv_sggx S, pv_vec3 v)
{
    return pv_v3(S.xx * v.x + S.xy * v.y + S.xz * v.z, S.xy * v.x + S.yy * v.y + S.yz * v.z,
                 S.xz * v.x + S.yz * v.y + S.zz * v.z);
}

/* Floor of a squared Cholesky pivot: keeps a singular or slightly indefinite S finite. */
#define PV_SGGX_PIVOT_MIN 1e-18f

/* Lower Cholesky factor L of S (S = L L^T), rows x, y, z.
 * Why not the cofactor determinant and adjugate: in float32 their rounding error is
 * eps |S|^3, while det S = a^4 for a surface of roughness a; at a = 0.01 in a generic
 * orientation D came out wrong by up to 2.3x (measured against float64). Cholesky is
 * backward stable: the result is exact for S + E with |E| ~ eps |S|, so D keeps a
 * relative error ~ eps cond(S), the best float32 storage of S allows. */
typedef struct { float l00, l10, l11, l20, l21, l22; } pv_chol3;

PV_FN pv_chol3 pv_sggx_chol(pv_sggx S)
{
    pv_chol3 L;
    L.l00 = pv_sqrtf(pv_fmaxf(S.xx, PV_SGGX_PIVOT_MIN));
    L.l10 = S.xy / L.l00;
    L.l20 = S.xz / L.l00;
    L.l11 = pv_sqrtf(pv_fmaxf(S.yy - L.l10 * L.l10, PV_SGGX_PIVOT_MIN));
    L.l21 = (S.yz - L.l20 * L.l10) / L.l11;
    L.l22 = pv_sqrtf(pv_fmaxf(S.zz - L.l20 * L.l20 - L.l21 * L.l21, PV_SGGX_PIVOT_MIN));
    return L;
}

/* D(m) for unit m: with S = L L^T, sqrt(det S) = l00 l11 l22 and m^T S^-1 m = |L^-1 m|^2
 * (one forward substitution). A zero or overflowing denominator is the limit D = 0. */
PV_FN float pv_sggx_ndf(pv_sggx S, pv_vec3 m)
{
    pv_chol3 L = pv_sggx_chol(S);
    float y0 = m.x / L.l00;
    float y1 = (m.y - L.l10 * y0) / L.l11;
    float y2 = (m.z - L.l20 * y0 - L.l21 * y1) / L.l22;
    float q = y0 * y0 + y1 * y1 + y2 * y2;
    float den = PV_PI * (L.l00 * L.l11 * L.l22) * q * q;
    return (den > 0.0f && den < 3.0e38f) ? 1.0f / den : 0.0f;
}

/* Heitz et al. 2015, Appendix: a sample of D_wi from a uniform square point (u1, u2).
 * Heitz's Mk, Mj, Mi are the columns of the upper-triangular factor L of S in the basis
 * (wk, wj, wi), S = L L^T: Mi = (l_ki, l_ji, l_ii), Mj = (l_kj, l_jj, 0), Mk = (l_kk, 0, 0),
 * and m = normalize(L (u, v, w)). Computing L by the Cholesky recurrence rather than
 * through det S (Mk = sqrt(det S) / tmp) is the same map, but backward stable in float32
 * (see pv_sggx_chol). wi must be unit length. */
PV_FN pv_vec3 pv_sggx_sample_vndf(pv_sggx S, pv_vec3 wi, float u1, float u2)
{
    float r = pv_sqrtf(u1), phi = 2.0f * PV_PI * u2;
    float u = r * pv_cosf(phi), v = r * pv_sinf(phi);
    /* 1 - u1, not 1 - u^2 - v^2: the latter cancels at the disk's rim (measured 0.03 deg
     * float32 error there, 100x the rest). */
    float w = pv_sqrtf(pv_fmaxf(1.0f - u1, 0.0f));
    pv_vec3 wk, wj;
    pv_basis3(wi, &wk, &wj);
    pv_vec3 Sk = pv_sggx_mul(S, wk), Sj = pv_sggx_mul(S, wj), Si = pv_sggx_mul(S, wi);
    float l_ii = pv_sqrtf(pv_fmaxf(pv_dot3(wi, Si), PV_SGGX_PIVOT_MIN));
    float l_ji = pv_dot3(wj, Si) / l_ii, l_ki = pv_dot3(wk, Si) / l_ii;
    float l_jj = pv_sqrtf(pv_fmaxf(pv_dot3(wj, Sj) - l_ji * l_ji, PV_SGGX_PIVOT_MIN));
    float l_kj = (pv_dot3(wk, Sj) - l_ki * l_ji) / l_jj;
    float l_kk = pv_sqrtf(pv_fmaxf(pv_dot3(wk, Sk) - l_ki * l_ki - l_kj * l_kj, 0.0f));
    pv_vec3 m = pv_normalize3(pv_v3(u * l_kk + v * l_kj + w * l_ki, v * l_jj + w * l_ji, w * l_ii));
    return pv_add3(pv_add3(pv_scale3(wk, m.x), pv_scale3(wj, m.y)), pv_scale3(wi, m.z));
}

PV_FN pv_vec3 pv_sphere_uniform(float u0, float u1)
{
    float z = 1.0f - 2.0f * u0, r = pv_sqrtf(pv_fmaxf(1.0f - z * z, 0.0f)), phi = 2.0f * PV_PI * u1;
    return pv_v3(r * pv_cosf(phi), r * pv_sinf(phi), z);
}

/* An upper bound of the largest eigenvalue: the smaller of Gershgorin's (tight for
 * axis-aligned and isotropic S) and the Frobenius norm (tight for sharp surface lobes).
 * Measured over random lobes of roughness 0.01..1 it costs 1.76 (normals) and 1.35
 * (fibers) NDF attempts a sample, against 1.75 and 1.22 for the exact eigenvalue and
 * 1.92 and 1.35 for Gershgorin alone. */
PV_FN float pv_sggx_lambda_bound(pv_sggx S)
{
    float r0 = S.xx + pv_fabsf(S.xy) + pv_fabsf(S.xz);
    float r1 = S.yy + pv_fabsf(S.xy) + pv_fabsf(S.yz);
    float r2 = S.zz + pv_fabsf(S.xz) + pv_fabsf(S.yz);
    float f2 = S.xx * S.xx + S.yy * S.yy + S.zz * S.zz
             + 2.0f * (S.xy * S.xy + S.xz * S.xz + S.yz * S.yz);
    return pv_fminf(pv_fmaxf(r0, pv_fmaxf(r1, r2)), pv_sqrtf(f2));
}

#define PV_SGGX_NDF_ATTEMPTS 64
/* Sample m with density D(m) / integral(D) over the whole sphere, exactly: wi is drawn
 * with density proportional to sigma(wi) (uniform directions accepted with probability
 * p = sigma(wi) / sqrt(bound)), then m ~ D_wi. Marginally p(m) = D(m) integral <wi,m>_+ dwi
 * / const, i.e. proportional to D. (Uniform wi, as the paper describes, is biased.)
 * Stream: key (k0, k1); attempt a of sample j uses the four uniforms of counter (j, a, 0):
 * x, y give wi, z decides. The VNDF takes (z / p, w): given acceptance (z < p), z / p is
 * uniform on [0, 1) and independent of wi, so one Philox block serves a whole attempt.
 * The acceptance rate is E[sigma] / sqrt(bound) >= (1/2) / 3^(1/4) = 0.38 (bound <=
 * sqrt 3 lambda_max, E[sigma] >= sqrt(lambda_max) / 2), so 64 attempts all fail with odds
 * below 1e-13; the last attempt's wi is then used as is. */
PV_FN pv_vec3 pv_sggx_sample_ndf(pv_sggx S, pv_u32 k0, pv_u32 k1, pv_u32 j)
{
    float bound = pv_fmaxf(pv_sggx_lambda_bound(S), 1e-30f);
    pv_vec3 wi = pv_v3(0.0f, 0.0f, 1.0f);
    float u1 = 0.0f, u2 = 0.0f;
    for (pv_u32 a = 0; a < PV_SGGX_NDF_ATTEMPTS; ++a) {
        pv_f4 r = pv_rand4(k0, k1, j, a, 0u);
        wi = pv_sphere_uniform(r.x, r.y);
        float s2 = pv_sggx_quad(S, wi);
        u1 = r.z;
        u2 = r.w;
        /* z < sigma / sqrt(bound), squared: no square root for rejected attempts */
        if (r.z * r.z * bound < s2) {
            u1 = r.z * pv_sqrtf(bound / s2);
            break;
        }
    }
    return pv_sggx_sample_vndf(S, wi, u1, u2);
}

/* ---- Phase functions ----------------------------------------------------------- */

/* Specular microflake: f(wi, wo) = D(h) / (4 sigma(wi)), h = normalize(wi + wo);
 * sampling reflects wi about m ~ D_wi, so pdf == f. */
PV_FN float pv_sggx_specular_eval(pv_sggx S, pv_vec3 wi, pv_vec3 wo)
{
    pv_vec3 h = pv_add3(wi, wo);
    float l2 = pv_dot3(h, h);
    float sig = pv_sggx_sigma(S, wi);
    if (!(l2 > 1e-12f) || !(sig > 0.0f)) return 0.0f;
    return pv_sggx_ndf(S, pv_scale3(h, 1.0f / pv_sqrtf(l2))) / (4.0f * sig);
}
PV_FN pv_vec3 pv_sggx_specular_sample(pv_sggx S, pv_vec3 wi, float u1, float u2)
{
    pv_vec3 m = pv_sggx_sample_vndf(S, wi, u1, u2);
    return pv_normalize3(pv_sub3(pv_scale3(m, 2.0f * pv_dot3(wi, m)), wi));
}
/* The sampler is exact (m ~ D_wi, and the reflection's Jacobian 1 / (4 <wo,h>) turns
 * D_wi(h) into f), so the pdf of wo is the phase itself. */
PV_FN float pv_sggx_specular_pdf(pv_sggx S, pv_vec3 wi, pv_vec3 wo) { return pv_sggx_specular_eval(S, wi, wo); }

PV_FN pv_vec3 pv_cosine_about(pv_vec3 n, float u1, float u2)
{
    float r = pv_sqrtf(u1), phi = 2.0f * PV_PI * u2;
    float x = r * pv_cosf(phi), y = r * pv_sinf(phi), z = pv_sqrtf(pv_fmaxf(1.0f - u1, 0.0f));
    pv_vec3 b1, b2;
    pv_basis3(n, &b1, &b2);
    return pv_add3(pv_add3(pv_scale3(b1, x), pv_scale3(b2, y)), pv_scale3(n, z));
}
/* Diffuse microflake: f(wi, wo) = (1/pi) integral <wo,m>_+ D_wi(m) dm has no closed form;
 * this is Heitz's one-sample unbiased estimate (m ~ D_wi from (u1, u2)). */
PV_FN float pv_sggx_diffuse_eval(pv_sggx S, pv_vec3 wi, pv_vec3 wo, float u1, float u2)
{
    pv_vec3 m = pv_sggx_sample_vndf(S, wi, u1, u2);
    return PV_INV_PI * pv_fmaxf(pv_dot3(wo, m), 0.0f);
}
PV_FN pv_vec3 pv_sggx_diffuse_sample(pv_sggx S, pv_vec3 wi, float u1, float u2, float u3, float u4)
{
    pv_vec3 m = pv_sggx_sample_vndf(S, wi, u1, u2);
    return pv_cosine_about(m, u3, u4);
}
/* The sampler draws wo exactly from f, so its pdf is f, known only through the same
 * unbiased one-sample estimate (pyvox.sggx.phase_diffuse_quadrature gives the value). */
PV_FN float pv_sggx_diffuse_pdf(pv_sggx S, pv_vec3 wi, pv_vec3 wo, float u1, float u2)
{
    return pv_sggx_diffuse_eval(S, wi, wo, u1, u2);
}

/* ---- Construction --------------------------------------------------------------- */

/* Surface-like: S = a^2 I + (1 - a^2) n n^T (n unit). */
PV_FN pv_sggx pv_sggx_from_normal(pv_vec3 n, float a)
{
    n = pv_normalize3(n);
    a = pv_clampf(a, PV_SGGX_MIN_ROUGHNESS, 1.0f);
    float a2 = a * a, k = 1.0f - a2;
    return pv_sggx_make(a2 + k * n.x * n.x, a2 + k * n.y * n.y, a2 + k * n.z * n.z,
                        k * n.x * n.y, k * n.x * n.z, k * n.y * n.z);
}
/* Fiber-like: S = I - (1 - a^2) t t^T (t unit). */
PV_FN pv_sggx pv_sggx_from_tangent(pv_vec3 t, float a)
{
    t = pv_normalize3(t);
    a = pv_clampf(a, PV_SGGX_MIN_ROUGHNESS, 1.0f);
    float k = 1.0f - a * a;
    return pv_sggx_make(1.0f - k * t.x * t.x, 1.0f - k * t.y * t.y, 1.0f - k * t.z * t.z,
                        -k * t.x * t.y, -k * t.x * t.z, -k * t.y * t.z);
}

/* ---- Symmetric 3x3 eigen-solver (cyclic Jacobi) ----------------------------------- */

/* Eigenvalues lam[0] >= lam[1] >= lam[2] and unit eigenvectors e[0..2] of S.
 * Cyclic Jacobi converges quadratically; 3x3 needs <= 6 sweeps in float32. */
PV_FN void pv_eigen_sym3(pv_sggx S, float lam[3], pv_vec3 e[3])
{
    float a[3][3], v[3][3];
    a[0][0] = S.xx; a[1][1] = S.yy; a[2][2] = S.zz;
    a[0][1] = a[1][0] = S.xy; a[0][2] = a[2][0] = S.xz; a[1][2] = a[2][1] = S.yz;
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) v[i][j] = (i == j) ? 1.0f : 0.0f;
    float scale = pv_fabsf(a[0][0]) + pv_fabsf(a[1][1]) + pv_fabsf(a[2][2])
                + pv_fabsf(a[0][1]) + pv_fabsf(a[0][2]) + pv_fabsf(a[1][2]);
    for (int sweep = 0; sweep < 12; ++sweep) {
        float off = pv_fabsf(a[0][1]) + pv_fabsf(a[0][2]) + pv_fabsf(a[1][2]);
        if (!(off > 1e-9f * scale)) break;
        for (int pq = 0; pq < 3; ++pq) {
            int p = (pq == 2) ? 1 : 0;
            int q = (pq == 0) ? 1 : 2;
            int r = 3 - p - q;
            float apq = a[p][q];
            if (pv_fabsf(apq) <= 1e-30f * scale) continue;  /* relative: a lobe at 1e-30 still rotates */
            float theta = (a[q][q] - a[p][p]) / (2.0f * apq);
            float t = (pv_fabsf(theta) > 1e15f) ? 0.5f / theta
                    : pv_copysignf(1.0f, theta) / (pv_fabsf(theta) + pv_sqrtf(theta * theta + 1.0f));
            float c = 1.0f / pv_sqrtf(t * t + 1.0f), s = t * c, tau = s / (1.0f + c);
            a[p][p] -= t * apq;
            a[q][q] += t * apq;
            a[p][q] = a[q][p] = 0.0f;
            float g = a[r][p], h = a[r][q];
            a[r][p] = a[p][r] = g - s * (h + g * tau);
            a[r][q] = a[q][r] = h + s * (g - h * tau);
            for (int k = 0; k < 3; ++k) {
                g = v[k][p]; h = v[k][q];
                v[k][p] = g - s * (h + g * tau);
                v[k][q] = h + s * (g - h * tau);
            }
        }
    }
    int o0 = 0, o1 = 1, o2 = 2, tmp;
    if (a[o1][o1] > a[o0][o0]) { tmp = o0; o0 = o1; o1 = tmp; }
    if (a[o2][o2] > a[o1][o1]) { tmp = o1; o1 = o2; o2 = tmp; }
    if (a[o1][o1] > a[o0][o0]) { tmp = o0; o0 = o1; o1 = tmp; }
    lam[0] = a[o0][o0]; lam[1] = a[o1][o1]; lam[2] = a[o2][o2];
    e[0] = pv_normalize3(pv_v3(v[0][o0], v[1][o0], v[2][o0]));
    e[1] = pv_normalize3(pv_v3(v[0][o1], v[1][o1], v[2][o1]));
    e[2] = pv_normalize3(pv_v3(v[0][o2], v[1][o2], v[2][o2]));
}

/* S S of a symmetric S (the same operations as pv_sq8 in fit.cl) */
PV_FN pv_sggx pv_sggx_sq(pv_sggx S)
{
    return pv_sggx_make(S.xx * S.xx + S.xy * S.xy + S.xz * S.xz, S.xy * S.xy + S.yy * S.yy + S.yz * S.yz,
                        S.xz * S.xz + S.yz * S.yz + S.zz * S.zz, S.xx * S.xy + S.xy * S.yy + S.xz * S.yz,
                        S.xx * S.xz + S.xy * S.yz + S.xz * S.zz, S.xy * S.xz + S.yy * S.yz + S.yz * S.zz);
}

/* Unit eigenvectors e[0..2] of a positive semi-definite S, in no particular order, for
 * the leaf fit (whose S = sum s_k^2 e_k e_k^T does not depend on the order). A voxel's
 * second moment is mostly one dominant direction (one fiber, one flat triangle): power
 * steps from the column of the largest diagonal converge on it, and the other two axes are
 * one exact 2x2 Jacobi rotation in the plane perpendicular to it. The steps are three of
 * P = (S / tr S)^4 (two squarings), twelve steps of S: the error shrinks by (lam1 / lam0)^4
 * a step, so gaps down to lam1 / lam0 ~ 0.4 converge, where three plain steps converged
 * for ~0.02 and left a curved surface's voxels to Jacobi (potted plant at 512: voxel_fit8
 * -15%; -DPV_POWER_PLAIN builds the three steps of S). The result is accepted when the
 * residual |S x - lam x| is at most 1e-5 lam; otherwise (crossing fibers, a fold: lam1 near
 * lam0) the cyclic Jacobi solver above. An accepted x whose residual is that small is an
 * eigenvector of a matrix within 1e-5 |S| of S, whatever the gap. Deterministic: the same
 * S takes the same path on every device. */
PV_FN void pv_eigen_axes3(pv_sggx S, pv_vec3 e[3], float lam3[3])
{
    float tr = S.xx + S.yy + S.zz;
    pv_vec3 x = (S.xx >= S.yy && S.xx >= S.zz) ? pv_v3(S.xx, S.xy, S.xz)
              : ((S.yy >= S.zz) ? pv_v3(S.xy, S.yy, S.yz) : pv_v3(S.xz, S.yz, S.zz));
    int ok = tr > 0.0f;
    float lam = 0.0f;
    if (ok) {
        float it = 1.0f / tr;
        x = pv_scale3(x, it);  /* keeps the power steps far from overflow and underflow */
#ifdef PV_POWER_PLAIN
        for (int k = 0; k < 3; ++k) {
            x = pv_sggx_mul(S, x);
            float l2 = pv_dot3(x, x);
            ok = ok && l2 > 1e-30f * tr * tr;
            x = pv_scale3(x, 1.0f / pv_sqrtf(ok ? l2 : 1.0f));
        }
#else
        pv_sggx P = pv_sggx_sq(pv_sggx_sq(pv_sggx_make(S.xx * it, S.yy * it, S.zz * it, S.xy * it, S.xz * it, S.yz * it)));
        for (int k = 0; k < 3; ++k) {
            x = pv_sggx_mul(P, x);
            float l2 = pv_dot3(x, x);
            ok = ok && l2 > 1e-30f;
            x = pv_scale3(x, 1.0f / pv_sqrtf(ok ? l2 : 1.0f));
        }
#endif
        pv_vec3 y = pv_sggx_mul(S, x);
        lam = pv_dot3(x, y);
        pv_vec3 r = pv_sub3(y, pv_scale3(x, lam));
        float tol = 1e-5f * lam;
        ok = ok && lam > 0.0f && pv_dot3(r, r) <= tol * tol;
    }
    if (!ok) {
        pv_eigen_sym3(S, lam3, e);
        return;
    }
    /* u, v: the plane perpendicular to x, from the axis x leans on least */
    float ax = pv_fabsf(x.x), ay = pv_fabsf(x.y), az = pv_fabsf(x.z);
    pv_vec3 a = (ax <= ay && ax <= az) ? pv_v3(1.0f, 0.0f, 0.0f) : ((ay <= az) ? pv_v3(0.0f, 1.0f, 0.0f) : pv_v3(0.0f, 0.0f, 1.0f));
    pv_vec3 u = pv_normalize3(pv_cross3(x, a));
    pv_vec3 v = pv_cross3(x, u);
    pv_vec3 su = pv_sggx_mul(S, u);
    float p = pv_dot3(u, su), q = pv_dot3(v, su), w = pv_dot3(v, pv_sggx_mul(S, v));
    e[0] = x;
    lam3[0] = lam;
    if (pv_fabsf(q) <= 1e-30f) { e[1] = u; e[2] = v; lam3[1] = p; lam3[2] = w; return; }
    float theta = (w - p) / (2.0f * q);
    float t = (pv_fabsf(theta) > 1e15f) ? 0.5f / theta
            : pv_copysignf(1.0f, theta) / (pv_fabsf(theta) + pv_sqrtf(theta * theta + 1.0f));
    float c = 1.0f / pv_sqrtf(t * t + 1.0f), sn = t * c;
    e[1] = pv_normalize3(pv_sub3(pv_scale3(u, c), pv_scale3(v, sn)));
    e[2] = pv_normalize3(pv_add3(pv_scale3(u, sn), pv_scale3(v, c)));
    lam3[1] = p - t * q;  /* the rotation's diagonal (as pv_eigen_sym3's) */
    lam3[2] = w + t * q;
}

/* ---- The fit's axes where M does not fix them (repeated eigenvalues) -------------------
 * The paper's s_k = sum w |e_k . d| depends on which eigenbasis of M = sum w d d^T is taken
 * where M has a repeated eigenvalue: a box's corner voxel (three equal faces, M = I / 3)
 * gives the identity in the axes' basis and diag(0.5, 1, 1) in one turned 45 degrees about
 * x, and float32 rounding picks one (the kernels gave the second, numpy's float64 the first).
 * So the fit takes, wherever two eigenvalues of M are tied, one basis of the tied space that
 * depends on the space alone, and every device and the numpy reference
 * (pyvox.sggx.canonical_axes) the same one:
 *   - lam_i, lam_j tied when |lam_i - lam_j| <= PV_FIT_TIE max(lam_i, lam_j) + PV_FIT_TIE_ABS tr M
 *     (lam: the solver's eigenvalues of e; the absolute part is above float32's eigenvalue noise, ~1e-7 tr,
 *     and below what the clamp resolves: an eigenvalue 1e-6 tr is a spread of 1e-3 rad);
 *   - all three tied: the coordinate axes;
 *   - one pair tied (the closer pair, where two are): the third eigenvector x, then
 *     u = x x a / |x x a| and v = x x u, with a the x axis, or the y axis where |x.x| > 0.9
 *     (a threshold no symmetric arrangement sits at: axes, face and body diagonals have |x.x|
 *     in {0, 0.577, 0.707, 1}), so an axis-aligned box's voxels get the axes themselves.
 * A flat triangle's or a straight fiber's voxel (lam = 1, 0, 0) keeps e: both its small s_k
 * clamp, so its lobe is the same in any basis of their plane (below). Elsewhere e is kept. */
#define PV_FIT_TIE 1e-3f
#define PV_FIT_TIE_ABS 1e-6f
#define PV_FIT_CLAMPED (0.25f * PV_SGGX_EPS * PV_SGGX_EPS)

PV_FN int pv_fit_tied(float a, float b, float ta)
{
    return pv_fabsf(a - b) <= PV_FIT_TIE * pv_fmaxf(a, b) + ta;
}

PV_FN void pv_fit_canon(pv_sggx M, const float lam[3], pv_vec3 e[3])
{
    float l0 = lam[0], l1 = lam[1], l2 = lam[2];
    float tr = M.xx + M.yy + M.zz, ta = PV_FIT_TIE_ABS * tr;
    int t01 = pv_fit_tied(l0, l1, ta), t02 = pv_fit_tied(l0, l2, ta), t12 = pv_fit_tied(l1, l2, ta);
    if (t01 && t02 && t12) {
        e[0] = pv_v3(1.0f, 0.0f, 0.0f); e[1] = pv_v3(0.0f, 1.0f, 0.0f); e[2] = pv_v3(0.0f, 0.0f, 1.0f);
        return;
    }
    if (!(t01 || t02 || t12)) return;
    float g01 = t01 ? pv_fabsf(l0 - l1) : 3e38f, g02 = t02 ? pv_fabsf(l0 - l2) : 3e38f;
    float g12 = t12 ? pv_fabsf(l1 - l2) : 3e38f;
    /* the untied axis: 2 when (0, 1) is the closest tied pair, 1 for (0, 2), 0 for (1, 2) */
    int k = (g01 <= g02 && g01 <= g12) ? 2 : ((g02 <= g12) ? 1 : 0);
    /* Where the tied pair is the small one and both its s clamp, S does not depend on the
     * pair's basis (beyond rounding) and e is kept: sum w |e . d| <= sqrt(tr M lam) and the
     * clamp is eps max s >= eps lam_max, so lam <= eps^2 lam_max^2 / (4 tr M) clamps with room
     * (a flat triangle's or a straight fiber's voxel, most of a mesh's). */
    float lk = k == 0 ? l0 : (k == 1 ? l1 : l2), lp = pv_fmaxf(pv_fmaxf(l0, l1), l2);
    float lo = k == 0 ? pv_fmaxf(l1, l2) : (k == 1 ? pv_fmaxf(l0, l2) : pv_fmaxf(l0, l1));
    if (lk >= lp && lo * tr <= PV_FIT_CLAMPED * lp * lp) return;
    pv_vec3 x = e[k];
    pv_vec3 a = (pv_fabsf(x.x) <= 0.9f) ? pv_v3(1.0f, 0.0f, 0.0f) : pv_v3(0.0f, 1.0f, 0.0f);
    pv_vec3 u = pv_normalize3(pv_cross3(x, a));
    e[0] = x;
    e[1] = u;
    e[2] = pv_cross3(x, u);
}

/* S = sum_k s_k^2 e_k e_k^T with the degenerate clamp s_k >= PV_SGGX_EPS * max s, scaled
 * so the largest eigenvalue is 1. With eps = 1e-3 the eigenvalue ratio is >= 1e-6, so
 * det S >= 1e-12 and D, the VNDF and S^-1 stay finite in float32, while a lobe is still
 * far sharper than a voxel can resolve (an eigenvalue ratio of 1e-6 is a roughness of
 * 1e-3). */
PV_FN pv_sggx pv_sggx_from_axes(const pv_vec3 e[3], const float s_in[3])
{
    float smax = pv_fmaxf(s_in[0], pv_fmaxf(s_in[1], s_in[2]));
    if (!(smax > 0.0f)) return pv_sggx_make(1.0f, 1.0f, 1.0f, 0.0f, 0.0f, 0.0f);
    pv_sggx S = pv_sggx_make(0.0f, 0.0f, 0.0f, 0.0f, 0.0f, 0.0f);
    for (int k = 0; k < 3; ++k) {
        float s = pv_fmaxf(s_in[k], PV_SGGX_EPS * smax) / smax;
        float l = s * s;
        pv_vec3 v = e[k];
        S.xx += l * v.x * v.x; S.yy += l * v.y * v.y; S.zz += l * v.z * v.z;
        S.xy += l * v.x * v.y; S.xz += l * v.x * v.z; S.yz += l * v.y * v.z;
    }
    return S;
}

/* Compensated (Kahan) summation: a voxel or a merged lobe can pool 1e5+ samples, where a
 * plain float32 sum drifts by ~0.3% (measured at 1M samples); Kahan keeps it at 1e-6. */
PV_FN void pv_kahan_add(float *sum, float *c, float x)
{
    float y = x - *c;
    float t = *sum + y;
    *c = (t - *sum) - y;
    *sum = t;
}

/* Second-moment accumulator of axial directions (d and -d add the same d d^T). */
PV_FN void pv_moment_add(float M[6], float C[6], pv_vec3 d, float w)
{
    pv_kahan_add(&M[0], &C[0], w * d.x * d.x); pv_kahan_add(&M[1], &C[1], w * d.y * d.y);
    pv_kahan_add(&M[2], &C[2], w * d.z * d.z); pv_kahan_add(&M[3], &C[3], w * d.x * d.y);
    pv_kahan_add(&M[4], &C[4], w * d.x * d.z); pv_kahan_add(&M[5], &C[5], w * d.y * d.z);
}

/* Fit one SGGX lobe to the directions d[begin..end) (weights w, or unit weights when
 * w == 0): eigenvectors e_k of M = mean(d d^T), projected areas s_k = mean |e_k . d|,
 * then pv_sggx_from_axes. Directions are normalised; zero vectors are skipped.
 * The same rule serves normals and tangents: the lobe is the axial distribution of the
 * directions themselves, which sampling must return (the fiber phase draws tangents
 * from it, SGGX-H draws samples to cluster). E|e_k . d| = 2 sigma(e_k) / |D| for d ~ D,
 * so s_k is proportional to the projected area along each principal axis. */
PV_FN pv_sggx pv_sggx_fit(const PV_GLOBAL float *d, const PV_GLOBAL float *w, pv_u32 begin, pv_u32 end)
{
    float M[6] = {0.0f, 0.0f, 0.0f, 0.0f, 0.0f, 0.0f}, C[6] = {0.0f, 0.0f, 0.0f, 0.0f, 0.0f, 0.0f};
    float wsum = 0.0f, wc = 0.0f;
    for (pv_u32 i = begin; i < end; ++i) {
        pv_vec3 v = pv_load3(d, i);
        float l2 = pv_dot3(v, v);
        if (!(l2 > 1e-30f)) continue;
        float wi = (w != 0) ? w[i] : 1.0f;
        pv_moment_add(M, C, pv_scale3(v, 1.0f / pv_sqrtf(l2)), wi);
        pv_kahan_add(&wsum, &wc, wi);
    }
    if (!(wsum > 0.0f)) return pv_sggx_make(1.0f, 1.0f, 1.0f, 0.0f, 0.0f, 0.0f);
    float lam[3];
    pv_vec3 e[3];
    pv_sggx Ms = pv_sggx_make(M[0], M[1], M[2], M[3], M[4], M[5]);
    pv_eigen_sym3(Ms, lam, e);
    pv_fit_canon(Ms, lam, e);
    float s[3] = {0.0f, 0.0f, 0.0f}, sc[3] = {0.0f, 0.0f, 0.0f};
    for (pv_u32 i = begin; i < end; ++i) {
        pv_vec3 v = pv_load3(d, i);
        float l2 = pv_dot3(v, v);
        if (!(l2 > 1e-30f)) continue;
        float wi = (w != 0) ? w[i] : 1.0f;
        v = pv_scale3(v, 1.0f / pv_sqrtf(l2));
        for (int k = 0; k < 3; ++k) pv_kahan_add(&s[k], &sc[k], wi * pv_fabsf(pv_dot3(e[k], v)));
    }
    return pv_sggx_from_axes(e, s);
}

/* ---- 8-bit storage (paper eq. 17): 6 bytes a lobe ------------------------------------
 * sigma_a = sqrt(S_aa) in [0,1] and r_ab = S_ab / sqrt(S_aa S_bb) in [-1,1], one byte each,
 * for a normalised S. With delta = 1/510 (half a step of sigma), rounding bounds the raw
 * decoded entries' errors by 2 delta + delta^2 = 0.00393 (diagonal) and 0.00787
 * (off-diagonal), so ||E||_2 <= 0.0205. The raw matrix may then be slightly indefinite:
 * decode clamps its eigenvalues at PV_SGGX_EPS^2 of the largest and rescales the largest
 * to 1, which adds at most 2 ||E||_2 (pyvox.sggx.encode8 derives the 0.062 bound). */
PV_FN pv_u32 pv_quant8(float x) { return (pv_u32)pv_clampf(pv_floorf(x * 255.0f + 0.5f), 0.0f, 255.0f); }

PV_FN void pv_sggx_encode8(pv_sggx S, pv_u32 b[6])
{
    float sx = pv_sqrtf(pv_clampf(S.xx, 0.0f, 1.0f)), sy = pv_sqrtf(pv_clampf(S.yy, 0.0f, 1.0f));
    float sz = pv_sqrtf(pv_clampf(S.zz, 0.0f, 1.0f));
    float rxy = (sx * sy > 0.0f) ? S.xy / (sx * sy) : 0.0f;
    float rxz = (sx * sz > 0.0f) ? S.xz / (sx * sz) : 0.0f;
    float ryz = (sy * sz > 0.0f) ? S.yz / (sy * sz) : 0.0f;
    b[0] = pv_quant8(sx); b[1] = pv_quant8(sy); b[2] = pv_quant8(sz);
    b[3] = pv_quant8(0.5f * (pv_clampf(rxy, -1.0f, 1.0f) + 1.0f));
    b[4] = pv_quant8(0.5f * (pv_clampf(rxz, -1.0f, 1.0f) + 1.0f));
    b[5] = pv_quant8(0.5f * (pv_clampf(ryz, -1.0f, 1.0f) + 1.0f));
}

PV_FN pv_sggx pv_sggx_repair(pv_sggx S)
{
    float lam[3];
    pv_vec3 e[3];
    pv_eigen_sym3(S, lam, e);
    float top = pv_fmaxf(lam[0], 1e-30f);
    float s[3];
    for (int k = 0; k < 3; ++k) s[k] = pv_sqrtf(pv_fmaxf(lam[k], 0.0f) / top);
    return pv_sggx_from_axes(e, s);
}

PV_FN pv_sggx pv_sggx_decode8(const pv_u32 b[6])
{
    float sx = (float)b[0] / 255.0f, sy = (float)b[1] / 255.0f, sz = (float)b[2] / 255.0f;
    float rxy = (float)b[3] / 127.5f - 1.0f, rxz = (float)b[4] / 127.5f - 1.0f, ryz = (float)b[5] / 127.5f - 1.0f;
    return pv_sggx_repair(pv_sggx_make(sx * sx, sy * sy, sz * sz, rxy * sx * sy, rxz * sx * sz, ryz * sy * sz));
}

#endif /* PV_SGGX_H */
