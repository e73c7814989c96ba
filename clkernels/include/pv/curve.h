/* pv/curve.h: uniform Catmull-Rom spans (paper §3.2; Catmull and Rom 1974, tension 1/2).
 *
 * A span with control points p0..p3 runs from p1 (t = 0) to p2 (t = 1):
 *     c(t) = p1 + t (a1 + t (a2 + t a3)),
 *     a1 = (p2 - p0)/2, a2 = (2 p0 - 5 p1 + 4 p2 - p3)/2, a3 = (3 p1 - p0 - 3 p2 + p3)/2,
 * with the coefficients formed from the differences to p1, so the small terms stay exact
 * before the one large add (positions are grid coordinates up to 65536).
 * Its derivative c'(t) = a1 + 2 a2 t + 3 a3 t^2 is a quadratic Bezier with controls
 * D0 = a1, D1 = a1 + a2, D2 = a1 + 2 a2 + 3 a3, so |c'(t)| <= max |Dk| (convex hull): that
 * bound sets the sample spacing and the host's split of long spans. A piece [t0, t0 + dt]
 * of a span is again a cubic in u in [0, 1]; its Bezier controls bound its positions.
 * Every function here is plain float arithmetic in a fixed order (kernels are built with
 * FP_CONTRACT OFF), restated op for op by pyvox/reference/voxelize_curves.py.
 */
#ifndef PV_CURVE_H
#define PV_CURVE_H
#include "vec3.h"

typedef struct { pv_vec3 p1, a1, a2, a3; } pv_span;

PV_FN pv_span pv_span_make(pv_vec3 p0, pv_vec3 p1, pv_vec3 p2, pv_vec3 p3)
{
    pv_vec3 d0 = pv_sub3(p0, p1), d2 = pv_sub3(p2, p1), d3 = pv_sub3(p3, p1);
    pv_span s;
    s.p1 = p1;
    s.a1 = pv_scale3(pv_sub3(d2, d0), 0.5f);
    s.a2 = pv_scale3(pv_sub3(pv_add3(pv_scale3(d0, 2.0f), pv_scale3(d2, 4.0f)), d3), 0.5f);
    s.a3 = pv_scale3(pv_sub3(d3, pv_add3(d0, pv_scale3(d2, 3.0f))), 0.5f);
    return s;
}

/* c(t) - p1: the small part of the position */
PV_FN pv_vec3 pv_span_offset(pv_span s, float t)
{
    return pv_scale3(pv_add3(s.a1, pv_scale3(pv_add3(s.a2, pv_scale3(s.a3, t)), t)), t);
}

PV_FN pv_vec3 pv_span_at(pv_span s, float t) { return pv_add3(s.p1, pv_span_offset(s, t)); }

/* c'(t) per unit of t */
PV_FN pv_vec3 pv_span_deriv(pv_span s, float t)
{
    pv_vec3 b = pv_scale3(s.a2, 2.0f), c = pv_scale3(s.a3, 3.0f);
    return pv_add3(s.a1, pv_scale3(pv_add3(b, pv_scale3(c, t)), t));
}

/* Largest speed of the piece [t0, t0 + dt], per unit of its own parameter u (so it bounds
 * the piece's arc length), and the box of its Bezier controls (it bounds the piece). */
PV_FN float pv_piece_hull(pv_span s, float t0, float dt, pv_vec3 *lo, pv_vec3 *hi)
{
    /* the piece in power form: q(u) = c0 + u (A1 + u (A2 + u A3)) */
    pv_vec3 c0 = pv_span_offset(s, t0);
    pv_vec3 A1 = pv_scale3(pv_span_deriv(s, t0), dt);
    pv_vec3 A2 = pv_scale3(pv_add3(s.a2, pv_scale3(s.a3, 3.0f * t0)), dt * dt);
    pv_vec3 A3 = pv_scale3(s.a3, dt * dt * dt);
    pv_vec3 D1 = pv_add3(A1, A2);
    pv_vec3 D2 = pv_add3(D1, pv_add3(A2, pv_scale3(A3, 3.0f)));
    float v = pv_fmaxf(pv_length3(A1), pv_fmaxf(pv_length3(D1), pv_length3(D2)));
    pv_vec3 b1 = pv_add3(c0, pv_scale3(A1, 1.0f / 3.0f));
    pv_vec3 b3 = pv_add3(c0, pv_add3(A1, pv_add3(A2, A3)));
    pv_vec3 b2 = pv_sub3(b3, pv_scale3(D2, 1.0f / 3.0f));
    *lo = pv_add3(s.p1, pv_v3(pv_fminf(pv_fminf(c0.x, b1.x), pv_fminf(b2.x, b3.x)),
                              pv_fminf(pv_fminf(c0.y, b1.y), pv_fminf(b2.y, b3.y)),
                              pv_fminf(pv_fminf(c0.z, b1.z), pv_fminf(b2.z, b3.z))));
    *hi = pv_add3(s.p1, pv_v3(pv_fmaxf(pv_fmaxf(c0.x, b1.x), pv_fmaxf(b2.x, b3.x)),
                              pv_fmaxf(pv_fmaxf(c0.y, b1.y), pv_fmaxf(b2.y, b3.y)),
                              pv_fmaxf(pv_fmaxf(c0.z, b1.z), pv_fmaxf(b2.z, b3.z))));
    return v;
}

/* ---- Control points from their chunk's origin cell ------------------------------------
 * The host stores control points in chunks of PV_CP_CHUNK, each from its origin cell O_c =
 * V floor(min g / V), a multiple of the block size (pyvox/voxelize_curves.py to_grid_cells):
 * float32 then keeps 2^-24 of the chunk's own extent, wherever it lies in the grid (absolute
 * grid coordinates lay 1/256 voxel apart near 65536). A span is taken from the origin cell of
 * its p1's chunk: a point of another chunk adds the difference of the two cells, an exact
 * integer, to its stored coordinates, and the sum is rounded at the span's own size; a point
 * of the same chunk is taken as stored. Every
 * position below is then relative to that cell *o; voxels are o + floor(q), blocks
 * o / V + floor(q / V). */
#define PV_CP_CHUNK 8u

/* Point i from the cell o of chunk c1 (a point of chunk c1 itself: as stored) */
PV_FN pv_vec3 pv_cp_from(const PV_GLOBAL float *cp, const PV_GLOBAL int *corg, pv_u32 i, pv_u32 c1, const int o[3])
{
    pv_u32 c = i / PV_CP_CHUNK;
    pv_vec3 p = pv_load3(cp, i);
    if (c == c1) return p;
    return pv_v3(p.x + (float)(corg[3 * c] - o[0]), p.y + (float)(corg[3 * c + 1] - o[1]),
                 p.z + (float)(corg[3 * c + 2] - o[2]));
}

/* Span s (control point indices seg[4 s .. 4 s + 3]) from the origin cell o of its p1. */
PV_FN pv_span pv_load_span_at(const PV_GLOBAL float *cp, const PV_GLOBAL int *corg, const PV_GLOBAL pv_u32 *seg,
                              pv_u32 s, int o[3])
{
    pv_u32 i1 = seg[4 * s + 1], c = i1 / PV_CP_CHUNK;
    o[0] = corg[3 * c]; o[1] = corg[3 * c + 1]; o[2] = corg[3 * c + 2];
    return pv_span_make(pv_cp_from(cp, corg, seg[4 * s], c, o), pv_load3(cp, i1),
                        pv_cp_from(cp, corg, seg[4 * s + 2], c, o), pv_cp_from(cp, corg, seg[4 * s + 3], c, o));
}

/* Start parameter and length of piece j of k (k = 1: the whole span). */
PV_FN void pv_piece_range(pv_u32 part, float *t0, float *dt)
{
    pv_u32 j = part & 0xffffu, k = part >> 16;
    *t0 = (float)j / (float)k;
    *dt = 1.0f / (float)k;
}

/* Fixed subdivisions: a span's n samples sit at t_i = (i + 1/2) / n whatever its pieces;
 * piece j of k holds the i with j/k <= t_i < (j+1)/k, from this first index. */
PV_FN pv_u32 pv_piece_first(pv_u32 j, pv_u32 k, pv_u32 n)
{
    pv_u64 two = 2;
    return (pv_u32)((two * j * n + k - 1u) / (two * k));
}

#endif /* PV_CURVE_H */
