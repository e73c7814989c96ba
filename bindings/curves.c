/* curves.c: the box of every Catmull-Rom span's Bezier controls grown by its radius
 * (pyvox/voxelize_curves.py _hull_bounds), one pass in C over the span table: the same
 * float32 operations as the numpy expression it replaces, without its gathers and
 * temporaries (8.4 M spans: 2.2 s -> 0.03 s). */
#include "ext.h"

#if defined(__clang__)
#pragma clang fp contract(off)
#define PV_NO_CONTRACT
#elif defined(__GNUC__)
#define PV_NO_CONTRACT __attribute__((optimize("fp-contract=off")))
#else
#define PV_NO_CONTRACT
#endif

static inline float pv_mn(float a, float b) { return b < a ? b : a; }  /* np.minimum without NaN */
static inline float pv_mx(float a, float b) { return b > a ? b : a; }

PV_NO_CONTRACT static void pv_bounds(const float *p, const float *rad, const npy_int32 *idx, npy_intp S, float lo[3], float hi[3])
{
    const float sixth = (float)(1.0 / 6.0);
    for (npy_intp s = 0; s < S; ++s) {
        const npy_int32 *ix = idx + 4 * s;
        float r = pv_mx(rad[ix[1]], rad[ix[2]]);
        for (int k = 0; k < 3; ++k) {
            float p0 = p[3 * ix[0] + k], p1 = p[3 * ix[1] + k], p2 = p[3 * ix[2] + k], p3 = p[3 * ix[3] + k];
            float d1 = p2 - p0, d2 = p3 - p1;
            d1 = d1 * sixth;
            d2 = d2 * sixth;
            float b1 = p1 + d1, b2 = p2 - d2;
            float a = pv_mn(pv_mn(p1, p2), pv_mn(b1, b2)) - r, b = pv_mx(pv_mx(p1, p2), pv_mx(b1, b2)) + r;
            lo[k] = pv_mn(lo[k], a);
            hi[k] = pv_mx(hi[k], b);
        }
    }
}

/* curve_bounds(points (P, 3) float32, radius (P,) float32, index (S, 4) int32, lo (3,) float32,
 * hi (3,) float32): lo/hi updated in place with every span's grown control box. */
PyObject *pv_curve_bounds(PyObject *self, PyObject *args)
{
    PyArrayObject *pts, *rad, *idx, *lo, *hi;
    (void)self;
    if (!PyArg_ParseTuple(args, "O!O!O!O!O!", &PyArray_Type, &pts, &PyArray_Type, &rad, &PyArray_Type, &idx,
                          &PyArray_Type, &lo, &PyArray_Type, &hi))
        return NULL;
    if (PyArray_TYPE(pts) != NPY_FLOAT32 || PyArray_NDIM(pts) != 2 || PyArray_DIM(pts, 1) != 3 || !PyArray_IS_C_CONTIGUOUS(pts)
        || PyArray_TYPE(rad) != NPY_FLOAT32 || PyArray_NDIM(rad) != 1 || PyArray_DIM(rad, 0) != PyArray_DIM(pts, 0)
        || !PyArray_IS_C_CONTIGUOUS(rad) || PyArray_TYPE(idx) != NPY_INT32 || PyArray_NDIM(idx) != 2
        || PyArray_DIM(idx, 1) != 4 || !PyArray_IS_C_CONTIGUOUS(idx) || PyArray_TYPE(lo) != NPY_FLOAT32
        || PyArray_SIZE(lo) != 3 || PyArray_TYPE(hi) != NPY_FLOAT32 || PyArray_SIZE(hi) != 3
        || !PyArray_IS_C_CONTIGUOUS(lo) || !PyArray_IS_C_CONTIGUOUS(hi)) {
        PyErr_SetString(PyExc_ValueError, "curve_bounds: (P,3) float32 points, (P,) float32 radius, (S,4) int32 index, "
                                          "(3,) float32 lo and hi, contiguous");
        return NULL;
    }
    npy_intp P = PyArray_DIM(pts, 0), S = PyArray_DIM(idx, 0);
    const npy_int32 *ix = (const npy_int32 *)PyArray_DATA(idx);
    for (npy_intp i = 0; i < 4 * S; ++i)
        if (ix[i] < 0 || ix[i] >= P) {
            PyErr_SetString(PyExc_ValueError, "curve_bounds: span index out of range");
            return NULL;
        }
    float l[3], h[3];
    for (int k = 0; k < 3; ++k) { l[k] = ((float *)PyArray_DATA(lo))[k]; h[k] = ((float *)PyArray_DATA(hi))[k]; }
    Py_BEGIN_ALLOW_THREADS
    pv_bounds((const float *)PyArray_DATA(pts), (const float *)PyArray_DATA(rad), ix, S, l, h);
    Py_END_ALLOW_THREADS
    for (int k = 0; k < 3; ++k) { ((float *)PyArray_DATA(lo))[k] = l[k]; ((float *)PyArray_DATA(hi))[k] = h[k]; }
    Py_RETURN_NONE;
}
