/* pv/common.h: the portability layer shared by OpenCL C kernels and the C99 extension.
 *
 * A header under pv/ is written in the common subset of C99 and OpenCL C. Functions are
 * marked PV_FN (like pbrt-v4's PBRT_CPU_GPU), pointers into device memory PV_GLOBAL, and
 * math goes through the pv_* wrappers below, so one implementation of the SGGX math
 * serves the kernels, the C extension and (restated in numpy) the reference.
 */
#ifndef PV_COMMON_H
#define PV_COMMON_H

#ifdef __OPENCL_VERSION__
/* ---- OpenCL C ---------------------------------------------------------------- */
#define PV_FN static inline
#define PV_GLOBAL __global
#define PV_CONSTANT __constant
typedef uint pv_u32;
typedef ulong pv_u64;
typedef int pv_i32;
#if defined(__clang__)
/* PoCL does not inline its builtins (each sqrt/fabs/floor is a call, and a call stops
 * vectorization); clang's builtins lower to single instructions with the same IEEE
 * results (correctly rounded sqrt, exact fabs/copysign/floor, IEEE fmin/fmax). */
#define pv_sqrtf(x) __builtin_sqrtf(x)
#define pv_fabsf(x) __builtin_fabsf(x)
#define pv_fminf(a, b) __builtin_fminf(a, b)
#define pv_fmaxf(a, b) __builtin_fmaxf(a, b)
#define pv_floorf(x) __builtin_floorf(x)
#define pv_copysignf(a, b) __builtin_copysignf(a, b)
#define pv_rintf(x) __builtin_rintf(x)
/* ... and the same for the integer builtins and 32-bit atomics (a call each on PoCL;
 * relaxed order, as OpenCL 1.2's atomic_add; pv_clz needs x != 0) */
#define pv_popcount(x) __builtin_popcount(x)
#define pv_popcount64(x) __builtin_popcountl(x)
#define pv_clz(x) __builtin_clz(x)
#define pv_atomic_add(p, v) __atomic_fetch_add((p), (v), __ATOMIC_RELAXED)
#define pv_atomic_inc(p) __atomic_fetch_add((p), 1u, __ATOMIC_RELAXED)
/* PV_PREFETCH(p): a software prefetch of the line at p, where the host asks for them
 * (-DPV_PREFETCH: CPU devices, where PoCL's prefetch() builtin does nothing and a random
 * gather otherwise waits on each miss in turn; see pyvox/voxelize.py PREFETCH) */
#if defined(PV_PREFETCH) && __has_builtin(__builtin_prefetch)
#define PV_PREFETCH_LINE(p) __builtin_prefetch(p)
#endif
#else
#define pv_sqrtf(x) sqrt(x)
#define pv_fabsf(x) fabs(x)
#define pv_fminf(a, b) fmin(a, b)
#define pv_fmaxf(a, b) fmax(a, b)
#define pv_floorf(x) floor(x)
#define pv_copysignf(a, b) copysign(a, b)
#define pv_rintf(x) rint(x)
#define pv_popcount(x) popcount(x)
#define pv_popcount64(x) popcount(x)
#define pv_clz(x) clz(x)
#define pv_atomic_add(p, v) atomic_add((p), (v))
#define pv_atomic_inc(p) atomic_inc(p)
#endif
#ifndef PV_PREFETCH_LINE
#define PV_PREFETCH_LINE(p) ((void)0)
#endif
/* float8 fma and sqrt for the CPU devices' float8 layouts: PoCL (clang 14, which has no
 * elementwise builtins) calls its library out of line, a call an operation that spills the
 * live vector registers (the normal map's texel decode: 3% of the helmet's run); clang's
 * scalar builtins lane by lane become one vfmadd / vsqrtps (SLP-vectorized), the same
 * correctly rounded operations. -DPV_LIBRARY_CALLS builds the calls (a test compares). */
#if defined(__clang__) && !defined(PV_LIBRARY_CALLS)
#define pv_fmaf(a, b, c) __builtin_fmaf(a, b, c)
PV_FN float8 pv_fma8(float8 a, float8 b, float8 c)
{
    float x[8] __attribute__((aligned(32))), y[8] __attribute__((aligned(32)));
    float z[8] __attribute__((aligned(32))), r[8] __attribute__((aligned(32)));
    *(float8 *)x = a; *(float8 *)y = b; *(float8 *)z = c;
    for (int l = 0; l < 8; ++l) r[l] = __builtin_fmaf(x[l], y[l], z[l]);
    return *(float8 *)r;
}
PV_FN float8 pv_sqrt8(float8 a)
{
    float x[8] __attribute__((aligned(32))), r[8] __attribute__((aligned(32)));
    *(float8 *)x = a;
    for (int l = 0; l < 8; ++l) r[l] = __builtin_sqrtf(x[l]);
    return *(float8 *)r;
}
#else
#define pv_fmaf(a, b, c) fma(a, b, c)
#define pv_fma8(a, b, c) fma(a, b, c)
#define pv_sqrt8(a) sqrt(a)
#endif
#define pv_cosf(x) cos(x)
#define pv_sinf(x) sin(x)
#define pv_expf(x) exp(x)
#define pv_logf(x) log(x)
#define pv_atan2f(y, x) atan2(y, x)
#define pv_acosf(x) acos(x)
#else
/* ---- C99 --------------------------------------------------------------------- */
#include <math.h>
#include <stdint.h>
#define PV_FN static inline
#define PV_GLOBAL
#define PV_CONSTANT static const
typedef uint32_t pv_u32;
typedef uint64_t pv_u64;
typedef int32_t pv_i32;
#define pv_sqrtf(x) sqrtf(x)
#define pv_fabsf(x) fabsf(x)
#define pv_cosf(x) cosf(x)
#define pv_sinf(x) sinf(x)
#define pv_expf(x) expf(x)
#define pv_logf(x) logf(x)
#define pv_atan2f(y, x) atan2f(y, x)
#define pv_acosf(x) acosf(x)
#define pv_fminf(a, b) fminf(a, b)
#define pv_fmaxf(a, b) fmaxf(a, b)
#define pv_floorf(x) floorf(x)
#define pv_rintf(x) rintf(x)
#define pv_copysignf(a, b) copysignf(a, b)
#endif

#define PV_PI 3.14159265358979323846f
#define PV_INV_PI 0.31830988618379067154f

PV_FN float pv_clampf(float x, float lo, float hi) { return pv_fminf(pv_fmaxf(x, lo), hi); }

/* floor to int for finite |x| < 2^31, and integer clamp, in plain arithmetic: PoCL does not
 * inline its floor/clamp builtins, and a call in a kernel body stops the work-item loop
 * from vectorizing. Same results as (int)floor(x) and clamp(). */
PV_FN int pv_ifloor(float x) { int i = (int)x; return i - (int)(x < (float)i); }
PV_FN int pv_clampi(int x, int lo, int hi) { return x < lo ? lo : (x > hi ? hi : x); }
PV_FN int pv_iceil(float x) { return -pv_ifloor(-x); }
PV_FN int pv_mini(int a, int b) { return a < b ? a : b; }
PV_FN int pv_maxi(int a, int b) { return a > b ? a : b; }
/* x - floor(x) for finite |x| < 2^31 (the same bits as with floorf) */
PV_FN float pv_fracf(float x) { return x - (float)pv_ifloor(x); }

/* Largest-eigenvalue-normalised SGGX lobes stay well conditioned only above this
 * projected-area ratio; see pv/sggx.h (pv_sggx_fit) for why 1e-3 was chosen. */
#define PV_SGGX_EPS 1e-3f
/* Smallest roughness accepted by the surface- and fiber-like constructors: the same
 * eigenvalue ratio (a^2 = 1e-6) as the fit's clamp. At 1e-4 (ratio 1e-8, below float32
 * rounding of the entries) 33% of surface and 69% of fiber lobes in random orientations
 * came out indefinite in float32 (measured). */
#define PV_SGGX_MIN_ROUGHNESS PV_SGGX_EPS

/* Codes a component of the 32-bit octahedral orientation word (pv/tri.h pv_oct_encode):
 * 0 .. 65534, so that 0 is a code (32767) and the axes decode exactly. */
#define PV_OCT_SCALE 65534.0f

#endif /* PV_COMMON_H */
