/* pv/tri.h: triangle sampling and the triangle/box overlap test.
 *
 * Samples: deterministic low-discrepancy points (pv_lattice_point: Hammersley's bands with
 * a golden-ratio Kronecker sequence in each; Cranley-Patterson rotated per triangle by a
 * Philox draw) mapped through Heitz's 2019 low-distortion square-to-triangle map, written
 * branch-free as in DESIGN §3. Overlap: the separating-axis test of Akenine-Moller 2001
 * (13 axes), used for block validity and for conservative voxelization.
 */
#ifndef PV_TRI_H
#define PV_TRI_H
#include "vec3.h"
#include "rng.h"

/* A triangle in the kernels' buffer `tri` (MeshNodes.prepare): 12 floats, its corners A, B,
 * C relative to its origin cell, then the cell's int bits. The origin is floor(C) in float64
 * on the host, so every coordinate a kernel computes with is small (|x| < the triangle's
 * extent + 1) and keeps float32's precision wherever the triangle lies in the grid (the
 * absolute grid coordinates they replaced resolved 1/256 voxel at x ~ 65536: the sample
 * counts, cells, voxels and lobes of a mesh moved with its place in the grid). A triangle
 * moved by whole voxels is the same floats. OpenCL only (as_int). */
#define PV_TRI_FLOATS 12
PV_FN pv_vec3 pv_tri_corner(const PV_GLOBAL float *tri, pv_u32 t, int k)
{
    return pv_load3(tri, 4u * t + (pv_u32)k);
}
PV_FN void pv_tri_org(const PV_GLOBAL float *tri, pv_u32 t, int *ox, int *oy, int *oz)
{
    *ox = as_int(tri[PV_TRI_FLOATS * (size_t)t + 9]);
    *oy = as_int(tri[PV_TRI_FLOATS * (size_t)t + 10]);
    *oz = as_int(tri[PV_TRI_FLOATS * (size_t)t + 11]);
}

PV_FN pv_u32 pv_bitrev32(pv_u32 i)
{
    i = (i << 16) | (i >> 16);
    i = ((i & 0x00ff00ffu) << 8) | ((i & 0xff00ff00u) >> 8);
    i = ((i & 0x0f0f0f0fu) << 4) | ((i & 0xf0f0f0f0u) >> 4);
    i = ((i & 0x33333333u) << 2) | ((i & 0xccccccccu) >> 2);
    i = ((i & 0x55555555u) << 1) | ((i & 0xaaaaaaaau) >> 1);
    return i;
}

PV_FN float pv_frac(float x) { return pv_fracf(x); }

/* The sample set's bands for n points: 2^kb of them, kb = floor(log2(n / 512)) / 2, so a
 * band's runs of 512 points are compact tiles (emit.cl's order, pv_band_bits, on CPU
 * devices); a constant here, so the set is the same on every device. */
PV_FN pv_u32 pv_lattice_bits(pv_u32 n)
{
    pv_u32 q = n >> 9, k = 0u;
    while (q >= 4u) { q >>= 2; ++k; }
    return k;
}

/* u1 of point j with 2^kb bands: band (j mod 2^kb) at the radical inverse of those kb
 * bits, as Hammersley's, and within it the golden-ratio Kronecker sequence of j >> kb
 * (frac(i / phi) in 32-bit fixed point: 2654435769 = round(2^32 / phi)). The Kronecker
 * points leave no holes the size of a cell at two points a cell (a rank-1 lattice's
 * covering radius), where the radical inverse's do: a plane on a voxel face at rate 1 had
 * 5.5% of its L3 columns empty with Hammersley points, 0.5-0.7% with these. */
PV_FN float pv_lattice_u1(pv_u32 j, pv_u32 kb)
{
    pv_u32 lo = j & ((1u << kb) - 1u);
    return pv_u01(pv_bitrev32(lo) | (((j >> kb) * 2654435769u) >> kb));
}

/* Point j of n on the unit square, rotated by (r0, r1): u0 = (j + 1/2) / n, u1 as above. */
PV_FN void pv_lattice_point(pv_u32 j, pv_u32 n, float r0, float r1, float *u0, float *u1)
{
    *u0 = pv_frac(((float)j + 0.5f) / (float)n + r0);
    *u1 = pv_frac(pv_lattice_u1(j, pv_lattice_bits(n)) + r1);
}

/* Heitz 2019, "A Low-Distortion Map Between Triangle and Square": barycentrics (b0, b1)
 * of vertices 0 and 1; vertex 2 gets 1 - b0 - b1. */
PV_FN void pv_square_to_triangle(float u0, float u1, float *b0, float *b1)
{
    float hx = 0.5f * u0, hy = 0.5f * u1;
    int up = u1 > u0;
    *b0 = up ? hx : u0 - hy;
    *b1 = up ? u1 - hx : hy;
}

/* ---- Triangle / axis-aligned box overlap (separating axes) ------------------------ */

PV_FN int pv_axis_separates(pv_vec3 a, pv_vec3 v0, pv_vec3 v1, pv_vec3 v2, pv_vec3 h)
{
    float p0 = pv_dot3(a, v0), p1 = pv_dot3(a, v1), p2 = pv_dot3(a, v2);
    float r = h.x * pv_fabsf(a.x) + h.y * pv_fabsf(a.y) + h.z * pv_fabsf(a.z);
    float mn = pv_fminf(p0, pv_fminf(p1, p2)), mx = pv_fmaxf(p0, pv_fmaxf(p1, p2));
    return mn > r || mx < -r;
}

/* Does triangle (v0, v1, v2) touch the box of centre c and half-size h (closed box)? */
PV_FN int pv_tri_box_overlap(pv_vec3 v0, pv_vec3 v1, pv_vec3 v2, pv_vec3 c, pv_vec3 h)
{
    v0 = pv_sub3(v0, c); v1 = pv_sub3(v1, c); v2 = pv_sub3(v2, c);
    /* box face normals */
    if (pv_fminf(v0.x, pv_fminf(v1.x, v2.x)) > h.x || pv_fmaxf(v0.x, pv_fmaxf(v1.x, v2.x)) < -h.x) return 0;
    if (pv_fminf(v0.y, pv_fminf(v1.y, v2.y)) > h.y || pv_fmaxf(v0.y, pv_fmaxf(v1.y, v2.y)) < -h.y) return 0;
    if (pv_fminf(v0.z, pv_fminf(v1.z, v2.z)) > h.z || pv_fmaxf(v0.z, pv_fmaxf(v1.z, v2.z)) < -h.z) return 0;
    pv_vec3 e0 = pv_sub3(v1, v0), e1 = pv_sub3(v2, v1), e2 = pv_sub3(v0, v2);
    /* triangle normal */
    pv_vec3 n = pv_cross3(e0, e1);
    if (pv_axis_separates(n, v0, v1, v2, h)) return 0;
    /* 9 edge cross products */
    pv_vec3 ax[3];
    ax[0] = pv_v3(1.0f, 0.0f, 0.0f); ax[1] = pv_v3(0.0f, 1.0f, 0.0f); ax[2] = pv_v3(0.0f, 0.0f, 1.0f);
    for (int i = 0; i < 3; ++i) {
        if (pv_axis_separates(pv_cross3(ax[i], e0), v0, v1, v2, h)) return 0;
        if (pv_axis_separates(pv_cross3(ax[i], e1), v0, v1, v2, h)) return 0;
        if (pv_axis_separates(pv_cross3(ax[i], e2), v0, v1, v2, h)) return 0;
    }
    return 1;
}

/* ---- Octahedral unit-vector encoding, 16 bits a component -------------------------- */
/* Max angular error about 0.003 degrees: far finer than Table 1's 3 x uint8. Axial data
 * would allow a hemisphere map, but keeping signs lets tangents feed parallel frames.
 * Codes 0 .. PV_OCT_SCALE = 65534 a component, so that the centre 0 is a code (32767): the
 * axes and the diagonals of the octahedron decode to themselves, and an axis-aligned face's
 * normal is exact (with 65535 steps the centre fell between two codes and every axis came
 * back 1.5e-5 off, which tilted a box voxel's fit by up to 0.4% where its eigenvalues were
 * close). The zero vector's word 0x7fff7fff decodes to (0, 0, 1). PV_OCT_SCALE: pv/common.h. */
PV_FN pv_u32 pv_oct_encode(pv_vec3 n)
{
    float s = pv_fabsf(n.x) + pv_fabsf(n.y) + pv_fabsf(n.z);
    if (!(s > 0.0f)) return 0x7fff7fffu;
    float x = n.x / s, y = n.y / s;
    if (n.z < 0.0f) {
        float ox = (1.0f - pv_fabsf(y)) * pv_copysignf(1.0f, x);
        float oy = (1.0f - pv_fabsf(x)) * pv_copysignf(1.0f, y);
        x = ox; y = oy;
    }
    pv_u32 qx = (pv_u32)pv_floorf(pv_clampf(x * 0.5f + 0.5f, 0.0f, 1.0f) * PV_OCT_SCALE + 0.5f);
    pv_u32 qy = (pv_u32)pv_floorf(pv_clampf(y * 0.5f + 0.5f, 0.0f, 1.0f) * PV_OCT_SCALE + 0.5f);
    return qx | (qy << 16);
}

PV_FN pv_vec3 pv_oct_decode(pv_u32 q)
{
    float x = (float)(q & 0xffffu) / PV_OCT_SCALE * 2.0f - 1.0f;
    float y = (float)(q >> 16) / PV_OCT_SCALE * 2.0f - 1.0f;
    float z = 1.0f - pv_fabsf(x) - pv_fabsf(y);
    if (z < 0.0f) {
        float ox = (1.0f - pv_fabsf(y)) * pv_copysignf(1.0f, x);
        float oy = (1.0f - pv_fabsf(x)) * pv_copysignf(1.0f, y);
        x = ox; y = oy;
    }
    return pv_normalize3(pv_v3(x, y, z));
}

#endif /* PV_TRI_H */
