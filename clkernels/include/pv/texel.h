/* pv/texel.h: a normal map's texels packed as bytes.
 *
 * The host packs a map whose every value is the float32 k / 255 of an integer k (an 8-bit
 * image) as r | g << 8 | b << 16 in one uint a texel (pyvox/mesh.py _pack_unit_bytes; emit.cl
 * PV_MAP_U8): one load a bilinear tap instead of three floats, a third of the memory.
 * pv_u8_unit gives back the very float the host's map holds, the correctly rounded k / 255:
 * a product by the rounded reciprocal and one correction step (Markstein), of operations
 * OpenCL rounds correctly on every device; exact for every k in [0, 255] (checked in
 * tests/test04_records.py against numpy's division).
 */
#ifndef PV_TEXEL_H
#define PV_TEXEL_H
#include "common.h"

#define PV_INV255 0x1.010102p-8f  /* float32 1 / 255 */

/* k / 255, correctly rounded, for k in [0, 255] */
PV_FN float pv_u8_unit(uint k)
{
    float x = (float)k, q = x * PV_INV255;
    return pv_fmaf(pv_fmaf(-q, 255.0f, x), PV_INV255, q);
}

PV_FN float8 pv_u8_unit8(uint8 k)
{
    float8 x = convert_float8(k), q = x * PV_INV255;
    return pv_fma8(pv_fma8(-q, (float8)(255.0f), x), (float8)(PV_INV255), q);
}

#endif
