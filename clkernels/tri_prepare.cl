/* tri_prepare.cl: stage 2a/2b (paper §3.2) for triangles: sample counts proportional to
 * area, and the per-triangle orientation record.
 *
 * The host passes density = 2 (8 rate)^2 samples per voxel^2 (spacing an L3 cell / (rate
 * sqrt 2): see MeshNodes.density), so a triangle of area A (voxels^2) gets
 * n = ceil(A * density) samples (at least 1); each sample then carries the weight
 * A density / n in (0, 1], so tiny triangles, which get one sample each, do not outweigh
 * large ones in a voxel's moments. Zero-area (degenerate) triangles
 * get n = 0 and are counted by the host as skipped. One work-item per triangle. */
/* No fused multiply-adds: sample positions must be the same bits on every device and in
 * the numpy reference (pyvox/reference/voxelize.py). */
#pragma OPENCL FP_CONTRACT OFF
#include <pv/tri.h>
#include <pv/rng.h>

__kernel void tri_prepare(const uint n_tri,
                          __global const float *tri,        /* (m, 12) corners from their origin cell (pv/tri.h) */
                          __global const float *tangent,    /* (m, 3) or NULL: orientation = normal */
                          const float density,              /* samples per voxel^2 */
                          const uint max_samples,           /* cap per triangle (host subdivides above) */
                          __global uint *tri_n,             /* (m,) samples */
                          __global float *tri_w,            /* (m,) weight of each sample */
                          __global uint *tri_orient,        /* (m,) octahedral orientation */
                          const uint seed,
                          __global float *tri_rot,          /* (m, 2) point-set rotation */
                          __global uint *tri_wq)            /* (m,) weight, 16-bit fixed point */
{
    uint t = get_global_id(0);
    if (t >= n_tri) return;
    pv_vec3 a = pv_tri_corner(tri, t, 0), b = pv_tri_corner(tri, t, 1), c = pv_tri_corner(tri, t, 2);
    pv_vec3 cr = pv_cross3(pv_sub3(b, a), pv_sub3(c, a));
    float area = 0.5f * pv_length3(cr);
    float want = area * density;
    uint n = 0u;
    if (area > 0.0f && isfinite(want)) n = (uint)clamp(ceil(want), 1.0f, (float)max_samples);
    tri_n[t] = n;
    tri_w[t] = n ? fmin(want / (float)n, 1.0f) : 0.0f;
    tri_wq[t] = (uint)clamp(rint(tri_w[t] * 65535.0f), 1.0f, 65535.0f);
    pv_vec3 o = (tangent != 0) ? pv_load3(tangent, t) : pv_normalize3(cr);
    tri_orient[t] = pv_oct_encode(o);
    pv_f4 r = pv_rand4(seed, t, 0u, 0u, 0x7472u);
    tri_rot[2 * t] = r.x;
    tri_rot[2 * t + 1] = r.y;
}
