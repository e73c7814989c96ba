/* pv/vec3.h: 3-vectors as a plain struct, identical in OpenCL C and C99.
 *
 * OpenCL's float3 has no C99 counterpart (and is 16 bytes), so shared code uses this
 * struct; kernels load and store through pv_load3/pv_store3 on packed float arrays.
 */
#ifndef PV_VEC3_H
#define PV_VEC3_H
#include "common.h"

typedef struct { float x, y, z; } pv_vec3;

PV_FN pv_vec3 pv_v3(float x, float y, float z) { pv_vec3 r; r.x = x; r.y = y; r.z = z; return r; }
PV_FN pv_vec3 pv_add3(pv_vec3 a, pv_vec3 b) { return pv_v3(a.x + b.x, a.y + b.y, a.z + b.z); }
PV_FN pv_vec3 pv_sub3(pv_vec3 a, pv_vec3 b) { return pv_v3(a.x - b.x, a.y - b.y, a.z - b.z); }
PV_FN pv_vec3 pv_scale3(pv_vec3 a, float s) { return pv_v3(a.x * s, a.y * s, a.z * s); }
PV_FN float pv_dot3(pv_vec3 a, pv_vec3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
PV_FN pv_vec3 pv_cross3(pv_vec3 a, pv_vec3 b)
{
    return pv_v3(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}
PV_FN float pv_length3(pv_vec3 a) { return pv_sqrtf(pv_dot3(a, a)); }
/* Returns a unit vector; a zero vector maps to +z so callers never divide by zero. */
PV_FN pv_vec3 pv_normalize3(pv_vec3 a)
{
    float l2 = pv_dot3(a, a);
    if (!(l2 > 1e-30f)) return pv_v3(0.0f, 0.0f, 1.0f);
    return pv_scale3(a, 1.0f / pv_sqrtf(l2));
}
PV_FN pv_vec3 pv_load3(const PV_GLOBAL float *p, pv_u32 i) { return pv_v3(p[3 * i], p[3 * i + 1], p[3 * i + 2]); }
PV_FN void pv_store3(PV_GLOBAL float *p, pv_u32 i, pv_vec3 v) { p[3 * i] = v.x; p[3 * i + 1] = v.y; p[3 * i + 2] = v.z; }

/* Orthonormal basis (b1, b2) completing unit n (Duff et al. 2017, branchless). */
PV_FN void pv_basis3(pv_vec3 n, pv_vec3 *b1, pv_vec3 *b2)
{
    float sign = pv_copysignf(1.0f, n.z);
    float a = -1.0f / (sign + n.z);
    float b = n.x * n.y * a;
    *b1 = pv_v3(1.0f + sign * n.x * n.x * a, sign * b, -sign * n.x);
    *b2 = pv_v3(b, sign + n.y * n.y * a, -n.y);
}

#endif /* PV_VEC3_H */
