/* pv/lod.h: the per-lobe math of the SGGX-H level-of-detail builder (DESIGN §5, paper §4.4).
 *
 * Shared by the C builder (bindings/lod*.c) and any kernel that wants it; restated in
 * numpy by pyvox/reference/lod.py. Four pieces:
 *   - the Philox key of one lobe's sample stream, a pure function of (seed, level, voxel,
 *     lobe), so samples never depend on threads or batching;
 *   - sign-invariant histograms: samples are projected on fixed axial directions u and
 *     binned by |d . u| in [0, 1] (d and -d land in the same bin exactly, and there is no
 *     hemisphere seam: folding d to z >= 0 would flip x and y signs of fibers lying in the
 *     xy plane, the common case in fabrics);
 *   - distances: mean 1D Wasserstein-1 over the directions, or a closed form on matrices;
 *   - a fast exact sampler of the whole-sphere NDF (pv_lod_sample_ndf), written so that a
 *     loop over samples vectorizes: the builder draws up to 8 K x N samples a coarse voxel,
 *     and pv_sggx_sample_ndf (a rejection step, then the VNDF) costs ~100 ns a sample.
 */
#ifndef PV_LOD_H
#define PV_LOD_H
#include "common.h"
#include "vec3.h"
#include "rng.h"
#include "sggx.h"

/* Separates the LoD sample streams from every other use of the same seed ("LoD1"). */
#define PV_LOD_KEY_TAG 0x4C6F4431u

/* Key (k0, k1) of lobe `lobe` of voxel `voxel` (linear index at `level`) for
 * pv_sggx_sample_ndf: one Philox block of the 128-bit identity. Philox is a bijection of
 * the counter for a fixed key, so distinct identities give unrelated keys. */
PV_FN pv_u4 pv_lod_key(pv_u32 seed, pv_u32 level, pv_u64 voxel, pv_u32 lobe)
{
    pv_u4 c;
    c.x = (pv_u32)voxel; c.y = (pv_u32)(voxel >> 32); c.z = lobe; c.w = level;
    return pv_philox4x32(c, seed, PV_LOD_KEY_TAG);
}

/* Projection directions u_p. The paper's per-axis histograms use the first 3 (x, y, z);
 * they cannot tell a direction from its mirror image across a coordinate plane ((1,1,0)
 * and (1,-1,0) have equal |d_a|), which the "sliced" set fixes with the 13 axial
 * directions of the cube (symmetric under its rotations, so no grid direction is
 * favoured), in this order:
 *   3 axes            x, y, z
 *   6 face diagonals  (x+y, x-y, x+z, x-z, y+z, y-z) / sqrt 2
 *   4 body diagonals  (x+y+z, -x+y+z, x-y+z, x+y-z) / sqrt 3
 * pv_lod_project writes the dot products out, so zero components cost nothing
 * (pyvox/reference/lod.py holds the same list as a table, DIRS). */
#define PV_LOD_AXES 3
#define PV_LOD_SLICES 13
#define PV_LOD_R2 0.70710678f
#define PV_LOD_R3 0.57735027f

/* |d . u_p| for the first np (3 or 13) directions. */
PV_FN void pv_lod_project(pv_vec3 d, int np, float *t)
{
    t[0] = pv_fabsf(d.x); t[1] = pv_fabsf(d.y); t[2] = pv_fabsf(d.z);
    if (np <= PV_LOD_AXES) return;
    t[3] = pv_fabsf(d.x + d.y) * PV_LOD_R2; t[4] = pv_fabsf(d.x - d.y) * PV_LOD_R2;
    t[5] = pv_fabsf(d.x + d.z) * PV_LOD_R2; t[6] = pv_fabsf(d.x - d.z) * PV_LOD_R2;
    t[7] = pv_fabsf(d.y + d.z) * PV_LOD_R2; t[8] = pv_fabsf(d.y - d.z) * PV_LOD_R2;
    t[9] = pv_fabsf(d.x + d.y + d.z) * PV_LOD_R3; t[10] = pv_fabsf(d.y + d.z - d.x) * PV_LOD_R3;
    t[11] = pv_fabsf(d.x + d.z - d.y) * PV_LOD_R3; t[12] = pv_fabsf(d.x + d.y - d.z) * PV_LOD_R3;
}

/* Bin of t = |d . u| in [0, 1] with B bins; 1 itself (and rounding above it) in the last.
 * (int conversion: it vectorizes, the unsigned one needs AVX-512.) */
PV_FN pv_u32 pv_lod_bin(float t, pv_u32 B)
{
    int b = (int)(t * (float)B), top = (int)B - 1;
    return (pv_u32)(b < top ? b : top);
}

/* Wasserstein-1 between two B-bin histograms of unit mass on [0, 1]: the L1 distance of
 * their CDFs times the bin width (the last CDF value is 1 for both and drops out). */
PV_FN float pv_lod_w1(const float *h1, const float *h2, pv_u32 B)
{
    float c1 = 0.0f, c2 = 0.0f, s = 0.0f;
    for (pv_u32 b = 0; b + 1u < B; ++b) {
        c1 += h1[b];
        c2 += h2[b];
        s += pv_fabsf(c1 - c2);
    }
    return s / (float)B;
}

/* Mean W1 over P directions of two histograms laid out [P][B]. */
PV_FN float pv_lod_hist_distance(const float *h1, const float *h2, pv_u32 P, pv_u32 B)
{
    float s = 0.0f;
    for (pv_u32 p = 0; p < P; ++p) s += pv_lod_w1(h1 + p * B, h2 + p * B, B);
    return s / (float)P;
}

/* Closed form, no sampling: Frobenius distance of the trace-normalised matrices,
 * || A / tr A - B / tr B ||_F (off-diagonals counted twice, as in the full matrix).
 * Why this one: it is a metric (symmetric, zero only for proportional matrices), it is
 * axial by construction (S sums d d^T, the same for d and -d), it ignores the scale of S
 * as the NDF's shape does, and for two sharp lobes it is proportional to the sine of the
 * angle between their axes (sqrt(2) sin for a a^T vs b b^T): the chordal metric on axial
 * directions. A Bures-Wasserstein distance would need a 3x3 matrix square root per pair
 * (a Jacobi solve) for the same ordering on sharp lobes, at ~50x the cost. */
PV_FN float pv_lod_closed_distance(pv_sggx A, pv_sggx B)
{
    float ta = A.xx + A.yy + A.zz, tb = B.xx + B.yy + B.zz;
    float ia = ta > 0.0f ? 1.0f / ta : 0.0f, ib = tb > 0.0f ? 1.0f / tb : 0.0f;
    float dxx = A.xx * ia - B.xx * ib, dyy = A.yy * ia - B.yy * ib, dzz = A.zz * ia - B.zz * ib;
    float dxy = A.xy * ia - B.xy * ib, dxz = A.xz * ia - B.xz * ib, dyz = A.yz * ia - B.yz * ib;
    return pv_sqrtf(dxx * dxx + dyy * dyy + dzz * dzz + 2.0f * (dxy * dxy + dxz * dxz + dyz * dyz));
}

/* ---- Fast exact NDF sampler ----------------------------------------------------------
 *
 * Target: p(m) = D(m) / integral(D), with D(m) proportional to (m^T S^-1 m)^-2.
 * Proposal: the angular central Gaussian. If v is uniform on the sphere and L L^T = S
 * (Cholesky), m = L v / |L v| has density (m^T S^-1 m)^(-3/2) / (4 pi sqrt(det S)).
 * The ratio target / proposal is proportional to (m^T S^-1 m)^(-1/2) = |L v| (because
 * m^T S^-1 m = |L^-1 m|^2 = 1 / |L v|^2), largest sqrt(lambda_max) at the top
 * eigenvector, so accepting with probability |L v| / sqrt(lambda_max) is exact rejection
 * sampling. The acceptance rate is E|L v| / sqrt(lambda_max) = mean sigma / sqrt(lambda_max),
 * the same as the sigma-proportional wi step of pv_sggx_sample_ndf (>= 1/2 for a surface
 * lobe, ~pi/4 for a fiber), but an attempt is one Philox block, a polynomial sincos and
 * a 3x3 triangular product, and nothing follows acceptance but a normalisation.
 *
 * Stream: key (k0, k1); attempt a of sample j uses the counter (j, a, 0, 0): uniforms
 * u0, u1 place v (z = 1 - 2 u0, phi = 2 pi u1), u2 decides (u2^2 lambda < |L v|^2).
 * pyvox/reference/lod.py restates it in numpy; tests/test06_lod_sampler.py checks it
 * with a chi-square test against D and checks C against numpy. */

/* Cholesky factor of S and the acceptance bound (lambda_max of S, rounded up). */
typedef struct { float l00, l10, l11, l20, l21, l22, bound; } pv_lod_acg;

/* Pivot floor, relative to tr S: keeps L finite for a singular (semi-definite) S, which
 * then samples as S + eps I; a normalised lobe's pivots are >= PV_SGGX_EPS^2 = 1e-6 of tr S. */
#define PV_LOD_PIVOT_EPS 1e-9
/* lambda_max from float Jacobi is good to ~1e-7; the bound must not fall below the true
 * largest |L v|^2 (that would clip the acceptance ratio), so it is raised by 1e-4. */
#define PV_LOD_BOUND_SLACK 1.0001f

/* The pivots of a sharp lobe are differences of O(1) entries that leave O(1e-6): float32
 * would lose ~5% of them (and of the lobe's width), so the factor is computed in double
 * where the C compiler has it (OpenCL devices without fp64 fall back to float). */
#if defined(__OPENCL_VERSION__) && !defined(cl_khr_fp64)
typedef float pv_lod_real;
#else
typedef double pv_lod_real;
#endif

PV_FN pv_lod_acg pv_lod_acg_setup(pv_sggx S)
{
    pv_lod_real xx = S.xx, yy = S.yy, zz = S.zz, xy = S.xy, xz = S.xz, yz = S.yz;
    pv_lod_real tr = xx + yy + zz, eps = PV_LOD_PIVOT_EPS * (tr > 1e-30 ? tr : 1e-30);
    pv_lod_real l00 = sqrt(xx > eps ? xx : eps);
    pv_lod_real l10 = xy / l00, l20 = xz / l00;
    pv_lod_real p1 = yy - l10 * l10;
    pv_lod_real l11 = sqrt(p1 > eps ? p1 : eps);
    pv_lod_real l21 = (yz - l20 * l10) / l11;
    pv_lod_real p2 = zz - l20 * l20 - l21 * l21;
    pv_lod_real l22 = sqrt(p2 > eps ? p2 : eps);
    pv_lod_acg A;
    A.l00 = (float)l00; A.l10 = (float)l10; A.l11 = (float)l11;
    A.l20 = (float)l20; A.l21 = (float)l21; A.l22 = (float)l22;
    float lam[3];
    pv_vec3 e[3];
    pv_eigen_sym3(S, lam, e);
    A.bound = pv_fmaxf(lam[0], 0.0f) * PV_LOD_BOUND_SLACK + 3.0f * (float)eps;
    return A;
}

/* pv_philox4x32 with its 10 rounds written out: the same bits (tests check it), but a
 * loop over counters with no inner loop, which compilers vectorize. */
#define PV_LOD_PHILOX_ROUND(r)                                                              \
    {                                                                                       \
        pv_u64 p0_ = (pv_u64)PV_PHILOX_M0 * (pv_u64)c0, p1_ = (pv_u64)PV_PHILOX_M1 * (pv_u64)c2; \
        pv_u32 n0_ = (pv_u32)(p1_ >> 32) ^ c1 ^ (k0 + (r) * PV_PHILOX_W0);                  \
        pv_u32 n2_ = (pv_u32)(p0_ >> 32) ^ c3 ^ (k1 + (r) * PV_PHILOX_W1);                  \
        c1 = (pv_u32)p1_; c3 = (pv_u32)p0_; c0 = n0_; c2 = n2_;                             \
    }
PV_FN pv_u4 pv_lod_philox(pv_u32 c0, pv_u32 c1, pv_u32 c2, pv_u32 c3, pv_u32 k0, pv_u32 k1)
{
    PV_LOD_PHILOX_ROUND(0u) PV_LOD_PHILOX_ROUND(1u) PV_LOD_PHILOX_ROUND(2u) PV_LOD_PHILOX_ROUND(3u)
    PV_LOD_PHILOX_ROUND(4u) PV_LOD_PHILOX_ROUND(5u) PV_LOD_PHILOX_ROUND(6u) PV_LOD_PHILOX_ROUND(7u)
    PV_LOD_PHILOX_ROUND(8u) PV_LOD_PHILOX_ROUND(9u)
    pv_u4 r;
    r.x = c0; r.y = c1; r.z = c2; r.w = c3;
    return r;
}

/* sin and cos of 2 pi u, u in [0, 1): quadrant q = round(4 u), f = 4 u - q in [-1/2, 1/2]
 * (exact in float), minimax polynomials of x = f pi/2 on [-pi/4, pi/4] (Cephes sinf/cosf
 * coefficients); |error| < 1.5e-7. Branch-free selects, so it vectorizes (libm does not). */
#define PV_LOD_HALF_PI 1.57079632679f
PV_FN void pv_lod_sincos_2pi(float u, float *s, float *c)
{
    float t = 4.0f * u;
    int q = (int)(t + 0.5f);
    float x = (t - (float)q) * PV_LOD_HALF_PI, x2 = x * x;
    float sp = x * (1.0f + x2 * (-1.6666654611e-1f + x2 * (8.3321608736e-3f + x2 * -1.9515295891e-4f)));
    float cp = 1.0f + x2 * (-0.5f + x2 * (4.166664568298827e-2f + x2 * (-1.388731625493765e-3f
                                                                         + x2 * 2.443315711809948e-5f)));
    int odd = (q & 1) != 0;
    float sa = odd ? cp : sp, cb = odd ? sp : cp;
    *s = (q & 2) ? -sa : sa;
    *c = ((q + 1) & 2) ? -cb : cb;
}

/* Attempt a of sample j: writes the candidate m = L v / |L v| and returns 1 when it is
 * accepted (L has a positive diagonal, so L v != 0). */
PV_FN int pv_lod_attempt(const pv_lod_acg *A, pv_u32 k0, pv_u32 k1, pv_u32 j, pv_u32 a,
                         float *x, float *y, float *z)
{
    pv_u4 r = pv_lod_philox(j, a, 0u, 0u, k0, k1);
    float u0 = pv_u01(r.x), u1 = pv_u01(r.y), u2 = pv_u01(r.z);
    float vz = 1.0f - 2.0f * u0, r2 = 1.0f - vz * vz;
    float rho = pv_sqrtf(r2 > 0.0f ? r2 : 0.0f), sn, cs;
    pv_lod_sincos_2pi(u1, &sn, &cs);
    float vx = rho * cs, vy = rho * sn;
    float X = A->l00 * vx, Y = A->l10 * vx + A->l11 * vy, Z = A->l20 * vx + A->l21 * vy + A->l22 * vz;
    float q = X * X + Y * Y + Z * Z, inv = 1.0f / pv_sqrtf(q);
    *x = X * inv; *y = Y * inv; *z = Z * inv;
    return u2 * u2 * A->bound < q;
}

/* Attempts per sample before the last candidate is taken as is: the acceptance rate is at
 * least 1/(2 sqrt 3) (as for pv_sggx_sample_ndf), so 64 attempts all fail with odds < 1e-16. */
#define PV_LOD_ATTEMPTS 64

/* One sample m ~ D / integral(D) (unit vector); the builder draws the same samples
 * attempt by attempt over a whole lobe (bindings/lod_voxel.c), which vectorizes. */
PV_FN pv_vec3 pv_lod_sample_ndf(const pv_lod_acg *A, pv_u32 k0, pv_u32 k1, pv_u32 j)
{
    float x = 0.0f, y = 0.0f, z = 1.0f;
    for (pv_u32 a = 0; a < PV_LOD_ATTEMPTS; ++a)
        if (pv_lod_attempt(A, k0, k1, j, a, &x, &y, &z)) break;
    return pv_v3(x, y, z);
}

#endif /* PV_LOD_H */
