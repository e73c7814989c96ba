/* pv/lod.h: the per-lobe math of the SGGX-H level-of-detail builder (DESIGN §5, paper §4.4).
 *
 * Shared by the C builder (bindings/lod*.c) and any kernel that wants it; restated in
 * numpy by pyvox/reference/lod.py. Three pieces:
 *   - the Philox key of one lobe's sample stream, a pure function of (seed, level, voxel,
 *     lobe), so samples never depend on threads or batching;
 *   - sign-invariant histograms: samples are projected on fixed axial directions u and
 *     binned by |d . u| in [0, 1] (d and -d land in the same bin exactly, and there is no
 *     hemisphere seam: folding d to z >= 0 would flip x and y signs of fibers lying in the
 *     xy plane, the common case in fabrics);
 *   - distances: mean 1D Wasserstein-1 over the directions, or a closed form on matrices.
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

/* Projection directions. The paper's per-axis histograms use the first 3 (x, y, z); they
 * cannot tell a direction from its mirror image across a coordinate plane ((1,1,0) and
 * (1,-1,0) have equal |d_a|), which the "sliced" set fixes with the 13 axial directions of
 * the cube: 3 axes, 6 face diagonals, 4 body diagonals (symmetric under the cube's
 * rotations, so no direction of the grid is favoured). */
#define PV_LOD_AXES 3
#define PV_LOD_SLICES 13
#define PV_LOD_R2 0.70710678f
#define PV_LOD_R3 0.57735027f
PV_CONSTANT float pv_lod_dirs[PV_LOD_SLICES][3] = {
    {1.0f, 0.0f, 0.0f}, {0.0f, 1.0f, 0.0f}, {0.0f, 0.0f, 1.0f},
    {PV_LOD_R2, PV_LOD_R2, 0.0f}, {PV_LOD_R2, -PV_LOD_R2, 0.0f},
    {PV_LOD_R2, 0.0f, PV_LOD_R2}, {PV_LOD_R2, 0.0f, -PV_LOD_R2},
    {0.0f, PV_LOD_R2, PV_LOD_R2}, {0.0f, PV_LOD_R2, -PV_LOD_R2},
    {PV_LOD_R3, PV_LOD_R3, PV_LOD_R3}, {-PV_LOD_R3, PV_LOD_R3, PV_LOD_R3},
    {PV_LOD_R3, -PV_LOD_R3, PV_LOD_R3}, {PV_LOD_R3, PV_LOD_R3, -PV_LOD_R3}};

/* Bin of |d . u| for a unit d: [0, 1] in B bins, 1 itself in the last. */
PV_FN pv_u32 pv_lod_bin(pv_vec3 d, pv_u32 p, pv_u32 B)
{
    float t = pv_fabsf(d.x * pv_lod_dirs[p][0] + d.y * pv_lod_dirs[p][1] + d.z * pv_lod_dirs[p][2]);
    pv_u32 b = (pv_u32)(t * (float)B);
    return b < B ? b : B - 1u;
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

#endif /* PV_LOD_H */
