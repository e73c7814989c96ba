/* pv/rng.h: counter-based random numbers (Philox-4x32-10, Salmon et al. 2011).
 *
 * A stream is a pure function of a 2x32-bit key and a 4x32-bit counter, so OpenCL, C and
 * numpy (pyvox/rng.py) draw identical numbers with no state to carry, whatever the
 * batching or thread count. Convention used across pyvox: key = (seed, object id), counter
 * = (sample, dimension or attempt, purpose tag, 0).
 */
#ifndef PV_RNG_H
#define PV_RNG_H
#include "common.h"

typedef struct { pv_u32 x, y, z, w; } pv_u4;

#define PV_PHILOX_M0 0xD2511F53u
#define PV_PHILOX_M1 0xCD9E8D57u
#define PV_PHILOX_W0 0x9E3779B9u
#define PV_PHILOX_W1 0xBB67AE85u

PV_FN pv_u4 pv_philox4x32(pv_u4 c, pv_u32 k0, pv_u32 k1)
{
    for (int round = 0; round < 10; ++round) {
        pv_u64 p0 = (pv_u64)PV_PHILOX_M0 * (pv_u64)c.x;
        pv_u64 p1 = (pv_u64)PV_PHILOX_M1 * (pv_u64)c.z;
        pv_u4 n;
        n.x = (pv_u32)(p1 >> 32) ^ c.y ^ k0;
        n.y = (pv_u32)p1;
        n.z = (pv_u32)(p0 >> 32) ^ c.w ^ k1;
        n.w = (pv_u32)p0;
        c = n;
        k0 += PV_PHILOX_W0;
        k1 += PV_PHILOX_W1;
    }
    return c;
}

/* 24 high bits to a float in [0, 1): exact in float32, identical everywhere. */
PV_FN float pv_u01(pv_u32 x) { return (float)(x >> 8) * (1.0f / 16777216.0f); }

typedef struct { float x, y, z, w; } pv_f4;

PV_FN pv_f4 pv_rand4(pv_u32 k0, pv_u32 k1, pv_u32 c0, pv_u32 c1, pv_u32 c2)
{
    pv_u4 c; c.x = c0; c.y = c1; c.z = c2; c.w = 0u;
    pv_u4 r = pv_philox4x32(c, k0, k1);
    pv_f4 f; f.x = pv_u01(r.x); f.y = pv_u01(r.y); f.z = pv_u01(r.z); f.w = pv_u01(r.w);
    return f;
}

#endif /* PV_RNG_H */
