/* batch.c: thin batch wrappers of the shared pv/*.h functions, so tests can compare the
 * C build of a header with its OpenCL build and with numpy on identical inputs.
 * Python validates shapes (pyvox/native.py); this file only loops. */
#include "ext.h"
#include <string.h>
#include "pv/sggx.h"
#include "carlson.h"

PyObject *pv_batch_philox(PyObject *self, PyObject *args)
{
    PyObject *co, *ko;
    (void)self;
    if (!PyArg_ParseTuple(args, "OO", &co, &ko)) return NULL;
    PyArrayObject *c = pv_array(co, NPY_UINT32), *k = NULL, *out = NULL;
    if (!c) return NULL;
    k = pv_array(ko, NPY_UINT32);
    if (!k) goto fail;
    npy_intp n = PyArray_SIZE(c) / 4;
    if (PyArray_SIZE(k) != 2 * n) {
        PyErr_SetString(PyExc_ValueError, "philox4x32: counter (n,4) and key (n,2) disagree");
        goto fail;
    }
    npy_intp dims[2] = {n, 4};
    out = (PyArrayObject *)PyArray_SimpleNew(2, dims, NPY_UINT32);
    if (!out) goto fail;
    const pv_u32 *cp = (const pv_u32 *)PyArray_DATA(c), *kp = (const pv_u32 *)PyArray_DATA(k);
    pv_u32 *op = (pv_u32 *)PyArray_DATA(out);
    Py_BEGIN_ALLOW_THREADS
    for (npy_intp i = 0; i < n; ++i) {
        pv_u4 ctr = {cp[4 * i], cp[4 * i + 1], cp[4 * i + 2], cp[4 * i + 3]};
        pv_u4 r = pv_philox4x32(ctr, kp[2 * i], kp[2 * i + 1]);
        op[4 * i] = r.x; op[4 * i + 1] = r.y; op[4 * i + 2] = r.z; op[4 * i + 3] = r.w;
    }
    Py_END_ALLOW_THREADS
    Py_DECREF(c); Py_DECREF(k);
    return (PyObject *)out;
fail:
    Py_XDECREF(c); Py_XDECREF(k); Py_XDECREF(out);
    return NULL;
}

#define MAXARG 4
/* sggx(op, a0, a1, ...): every input is converted to a contiguous float32 (uint32 for
 * keys, counters, offsets and bytes) array whose first dimension is the batch size. */
PyObject *pv_batch_sggx(PyObject *self, PyObject *args)
{
    (void)self;
    Py_ssize_t nargs = PyTuple_Size(args);
    if (nargs < 2 || nargs > MAXARG + 1) {
        PyErr_SetString(PyExc_TypeError, "sggx(op, *arrays): 1 to 4 arrays");
        return NULL;
    }
    const char *op = PyUnicode_AsUTF8(PyTuple_GET_ITEM(args, 0));
    if (!op) return NULL;
    int is_u32[MAXARG] = {0, 0, 0, 0};
    if (!strcmp(op, "ndf_sample")) { is_u32[1] = 1; is_u32[2] = 1; }
    if (!strcmp(op, "fit")) is_u32[2] = 1;
    if (!strcmp(op, "decode8")) is_u32[0] = 1;
    PyArrayObject *a[MAXARG] = {NULL, NULL, NULL, NULL};
    PyObject *result = NULL;
    int na = (int)nargs - 1;
    for (int i = 0; i < na; ++i) {
        PyObject *o = PyTuple_GET_ITEM(args, i + 1);
        if (o == Py_None) continue;
        a[i] = pv_array(o, is_u32[i] ? NPY_UINT32 : NPY_FLOAT32);
        if (!a[i]) goto done;
    }
    if (!a[0]) { PyErr_SetString(PyExc_TypeError, "sggx: first array is required"); goto done; }
    const float *f0 = (const float *)PyArray_DATA(a[0]);
    const float *f1 = (na > 1 && a[1]) ? (const float *)PyArray_DATA(a[1]) : NULL;
    const float *f2 = (na > 2 && a[2]) ? (const float *)PyArray_DATA(a[2]) : NULL;
    const float *f3 = (na > 3 && a[3]) ? (const float *)PyArray_DATA(a[3]) : NULL;
    npy_intp n = PyArray_DIM(a[0], 0);

#define NEW_OUT(nd, d1, d2, type)                                                         \
    do {                                                                                  \
        npy_intp dims_[3] = {n, d1, d2};                                                  \
        result = PyArray_SimpleNew(nd, dims_, type);                                      \
        if (!result) goto done;                                                           \
    } while (0)
#define OUTF ((float *)PyArray_DATA((PyArrayObject *)result))

    if (!strcmp(op, "sigma") || !strcmp(op, "ndf") || !strcmp(op, "spec_eval") || !strcmp(op, "diff_eval")) {
        int which = !strcmp(op, "sigma") ? 0 : !strcmp(op, "ndf") ? 1 : !strcmp(op, "spec_eval") ? 2 : 3;
        NEW_OUT(1, 0, 0, NPY_FLOAT32);
        float *o = OUTF;
        Py_BEGIN_ALLOW_THREADS
        for (npy_intp i = 0; i < n; ++i) {
            pv_sggx S = pv_sggx_load(f0, (pv_u32)i);
            pv_vec3 w = pv_load3(f1, (pv_u32)i);
            if (which == 0) o[i] = pv_sggx_sigma(S, w);
            else if (which == 1) o[i] = pv_sggx_ndf(S, w);
            else if (which == 2) o[i] = pv_sggx_specular_eval(S, w, pv_load3(f2, (pv_u32)i));
            else o[i] = pv_sggx_diffuse_eval(S, w, pv_load3(f2, (pv_u32)i), f3[2 * i], f3[2 * i + 1]);
        }
        Py_END_ALLOW_THREADS
    } else if (!strcmp(op, "vndf") || !strcmp(op, "spec_sample") || !strcmp(op, "diff_sample")) {
        int which = !strcmp(op, "vndf") ? 0 : !strcmp(op, "spec_sample") ? 1 : 2;
        NEW_OUT(2, 3, 0, NPY_FLOAT32);
        float *o = OUTF;
        Py_BEGIN_ALLOW_THREADS
        for (npy_intp i = 0; i < n; ++i) {
            pv_sggx S = pv_sggx_load(f0, (pv_u32)i);
            pv_vec3 wi = pv_load3(f1, (pv_u32)i), r;
            if (which == 0) r = pv_sggx_sample_vndf(S, wi, f2[2 * i], f2[2 * i + 1]);
            else if (which == 1) r = pv_sggx_specular_sample(S, wi, f2[2 * i], f2[2 * i + 1]);
            else r = pv_sggx_diffuse_sample(S, wi, f2[4 * i], f2[4 * i + 1], f2[4 * i + 2], f2[4 * i + 3]);
            pv_store3(o, (pv_u32)i, r);
        }
        Py_END_ALLOW_THREADS
    } else if (!strcmp(op, "ndf_sample")) {
        const pv_u32 *key = (const pv_u32 *)PyArray_DATA(a[1]), *j = (const pv_u32 *)PyArray_DATA(a[2]);
        NEW_OUT(2, 3, 0, NPY_FLOAT32);
        float *o = OUTF;
        Py_BEGIN_ALLOW_THREADS
        for (npy_intp i = 0; i < n; ++i)
            pv_store3(o, (pv_u32)i, pv_sggx_sample_ndf(pv_sggx_load(f0, (pv_u32)i), key[2 * i], key[2 * i + 1], j[i]));
        Py_END_ALLOW_THREADS
    } else if (!strcmp(op, "from_normal") || !strcmp(op, "from_tangent")) {
        int tangent = !strcmp(op, "from_tangent");
        NEW_OUT(2, 6, 0, NPY_FLOAT32);
        float *o = OUTF;
        for (npy_intp i = 0; i < n; ++i) {
            pv_vec3 v = pv_load3(f0, (pv_u32)i);
            pv_sggx_store(o, (pv_u32)i, tangent ? pv_sggx_from_tangent(v, f1[i]) : pv_sggx_from_normal(v, f1[i]));
        }
    } else if (!strcmp(op, "eigen")) {
        npy_intp d1[2] = {n, 3}, d2[3] = {n, 3, 3};
        PyObject *lam = PyArray_SimpleNew(2, d1, NPY_FLOAT32), *vec = PyArray_SimpleNew(3, d2, NPY_FLOAT32);
        if (!lam || !vec) { Py_XDECREF(lam); Py_XDECREF(vec); goto done; }
        float *lp = (float *)PyArray_DATA((PyArrayObject *)lam), *vp = (float *)PyArray_DATA((PyArrayObject *)vec);
        for (npy_intp i = 0; i < n; ++i) {
            pv_vec3 e[3];
            pv_eigen_sym3(pv_sggx_load(f0, (pv_u32)i), lp + 3 * i, e);
            for (int k = 0; k < 3; ++k) pv_store3(vp, (pv_u32)(3 * i + k), e[k]);
        }
        result = Py_BuildValue("NN", lam, vec);
    } else if (!strcmp(op, "fit")) {
        /* fit(d (m,3), w (m,) or None, offsets (n+1,)) -> (n,6) */
        const pv_u32 *off = (const pv_u32 *)PyArray_DATA(a[2]);
        n = PyArray_DIM(a[2], 0) - 1;
        if (n < 0) { PyErr_SetString(PyExc_ValueError, "fit: offsets must be (n+1,)"); goto done; }
        NEW_OUT(2, 6, 0, NPY_FLOAT32);
        float *o = OUTF;
        Py_BEGIN_ALLOW_THREADS
        for (npy_intp i = 0; i < n; ++i) pv_sggx_store(o, (pv_u32)i, pv_sggx_fit(f0, f1, off[i], off[i + 1]));
        Py_END_ALLOW_THREADS
    } else if (!strcmp(op, "encode8")) {
        NEW_OUT(2, 6, 0, NPY_UINT8);
        npy_uint8 *o = (npy_uint8 *)PyArray_DATA((PyArrayObject *)result);
        for (npy_intp i = 0; i < n; ++i) {
            pv_u32 b[6];
            pv_sggx_encode8(pv_sggx_load(f0, (pv_u32)i), b);
            for (int k = 0; k < 6; ++k) o[6 * i + k] = (npy_uint8)b[k];
        }
    } else if (!strcmp(op, "decode8")) {
        const pv_u32 *b = (const pv_u32 *)PyArray_DATA(a[0]);
        NEW_OUT(2, 6, 0, NPY_FLOAT32);
        float *o = OUTF;
        for (npy_intp i = 0; i < n; ++i) pv_sggx_store(o, (pv_u32)i, pv_sggx_decode8(b + 6 * i));
    } else {
        PyErr_Format(PyExc_ValueError, "sggx: unknown op %s", op);
    }
done:
    for (int i = 0; i < MAXARG; ++i) Py_XDECREF(a[i]);
    return result;
}

/* longest_edges(tri, out): (m,) longest edge of (m, 3, 3) float64 triangles, the operations
 * of pyvox.voxelize._longest_edges in numpy (edges b - a, c - b, a - c; sqrt of x^2 + y^2,
 * then + z^2; no contraction, -ffp-contract=off): the same bits, without numpy's strided
 * column copies (the potted plant's 153,761 triangles: 8 ms in numpy). */
PyObject *pv_longest_edges(PyObject *self, PyObject *args)
{
    PyArrayObject *ta, *ea;
    (void)self;
    if (!PyArg_ParseTuple(args, "O!O!", &PyArray_Type, &ta, &PyArray_Type, &ea))
        return NULL;
    if (PyArray_TYPE(ta) != NPY_FLOAT64 || PyArray_NDIM(ta) != 3 || PyArray_DIM(ta, 1) != 3 || PyArray_DIM(ta, 2) != 3
        || !PyArray_IS_C_CONTIGUOUS(ta) || PyArray_TYPE(ea) != NPY_FLOAT64 || PyArray_NDIM(ea) != 1
        || PyArray_DIM(ea, 0) != PyArray_DIM(ta, 0) || !PyArray_IS_C_CONTIGUOUS(ea)) {
        PyErr_SetString(PyExc_ValueError, "longest_edges: (m, 3, 3) float64 triangles and an (m,) float64 output");
        return NULL;
    }
    const npy_intp m = PyArray_DIM(ta, 0);
    const double *t = (const double *)PyArray_DATA(ta);
    double *e = (double *)PyArray_DATA(ea);
    static const int A[3] = {1, 2, 0}, B[3] = {0, 1, 2};
    Py_BEGIN_ALLOW_THREADS
    for (npy_intp i = 0; i < m; ++i) {
        const double *p = t + 9 * i;
        double best = 0.0;
        for (int k = 0; k < 3; ++k) {
            const double *a = p + 3 * A[k], *b = p + 3 * B[k];
            double dx = a[0] - b[0], dy = a[1] - b[1], dz = a[2] - b[2];
            double n = sqrt(dx * dx + dy * dy + dz * dz);
            best = (k == 0 || n > best) ? n : best;  /* np.maximum of finite values */
        }
        e[i] = best;
    }
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

/* mesh_to_grid(vertices (n, 3) float64, faces (m, 3) int64, origin (3,) float64, h, tri (m, 3, 3)
 * float64 out): each face's corners in grid coordinates, (v - origin) / h a vertex (a subtraction
 * and a division in float64, as voxelize.Grid.to_grid), then taken by the faces (np.take): the
 * same bits in one pass, without the (n, 3) temporary (the potted plant: 6 ms -> ~1). Face
 * indices out of [0, n) are refused. */
PyObject *pv_mesh_to_grid(PyObject *self, PyObject *args)
{
    PyArrayObject *va, *fa, *oa, *ta;
    double h;
    (void)self;
    if (!PyArg_ParseTuple(args, "O!O!O!dO!", &PyArray_Type, &va, &PyArray_Type, &fa, &PyArray_Type, &oa, &h,
                          &PyArray_Type, &ta))
        return NULL;
    if (PyArray_TYPE(va) != NPY_FLOAT64 || PyArray_NDIM(va) != 2 || PyArray_DIM(va, 1) != 3 || !PyArray_IS_C_CONTIGUOUS(va)
        || PyArray_TYPE(fa) != NPY_INT64 || PyArray_NDIM(fa) != 2 || PyArray_DIM(fa, 1) != 3 || !PyArray_IS_C_CONTIGUOUS(fa)
        || PyArray_TYPE(oa) != NPY_FLOAT64 || PyArray_SIZE(oa) != 3 || !PyArray_IS_C_CONTIGUOUS(oa)
        || PyArray_TYPE(ta) != NPY_FLOAT64 || PyArray_NDIM(ta) != 3 || PyArray_DIM(ta, 0) != PyArray_DIM(fa, 0)
        || PyArray_DIM(ta, 1) != 3 || PyArray_DIM(ta, 2) != 3 || !PyArray_IS_C_CONTIGUOUS(ta) || !PyArray_ISWRITEABLE(ta)) {
        PyErr_SetString(PyExc_ValueError, "mesh_to_grid: (n, 3) float64 vertices, (m, 3) int64 faces, (3,) float64 "
                                          "origin, h, (m, 3, 3) float64 writeable output, contiguous");
        return NULL;
    }
    const npy_intp n = PyArray_DIM(va, 0), m = PyArray_DIM(fa, 0);
    const double *v = (const double *)PyArray_DATA(va), *o = (const double *)PyArray_DATA(oa);
    const npy_int64 *f = (const npy_int64 *)PyArray_DATA(fa);
    double *t = (double *)PyArray_DATA(ta);
    npy_intp bad = -1;
    Py_BEGIN_ALLOW_THREADS
    for (npy_intp i = 0; i < 3 * m; ++i) {
        npy_int64 k = f[i];
        if (k < 0 || k >= n) { bad = i; break; }
        for (int c = 0; c < 3; ++c) t[3 * i + c] = (v[3 * k + c] - o[c]) / h;
    }
    Py_END_ALLOW_THREADS
    if (bad >= 0) {
        PyErr_Format(PyExc_ValueError, "mesh_to_grid: face %ld indexes vertex %lld of %ld", (long)(bad / 3),
                     (long long)f[bad], (long)n);
        return NULL;
    }
    Py_RETURN_NONE;
}

/* pack_triangles(tri (m, 3, 3) float64, out (m, 12) float32): voxelize._pack_triangles, the
 * kernels' triangles: the corners less the origin cell floor(C) (C the third corner), the
 * difference in float64 rounded to float32, then the cell as int32 bits; numpy's operations,
 * the same bits (the potted plant: 13 ms in numpy). */
PyObject *pv_pack_triangles(PyObject *self, PyObject *args)
{
    PyArrayObject *ta, *oa;
    (void)self;
    if (!PyArg_ParseTuple(args, "O!O!", &PyArray_Type, &ta, &PyArray_Type, &oa))
        return NULL;
    if (PyArray_TYPE(ta) != NPY_FLOAT64 || PyArray_NDIM(ta) != 3 || PyArray_DIM(ta, 1) != 3 || PyArray_DIM(ta, 2) != 3
        || !PyArray_IS_C_CONTIGUOUS(ta) || PyArray_TYPE(oa) != NPY_FLOAT32 || PyArray_NDIM(oa) != 2
        || PyArray_DIM(oa, 0) != PyArray_DIM(ta, 0) || PyArray_DIM(oa, 1) != 12 || !PyArray_IS_C_CONTIGUOUS(oa)
        || !PyArray_ISWRITEABLE(oa)) {
        PyErr_SetString(PyExc_ValueError, "pack_triangles: (m, 3, 3) float64 triangles and an (m, 12) float32 output");
        return NULL;
    }
    const npy_intp m = PyArray_DIM(ta, 0);
    const double *t = (const double *)PyArray_DATA(ta);
    float *out = (float *)PyArray_DATA(oa);
    Py_BEGIN_ALLOW_THREADS
    for (npy_intp i = 0; i < m; ++i) {
        const double *p = t + 9 * i;
        float *q = out + 12 * i;
        double org[3] = {floor(p[6]), floor(p[7]), floor(p[8])};
        for (int k = 0; k < 9; ++k) q[k] = (float)(p[k] - org[k % 3]);
        for (int c = 0; c < 3; ++c) {
            npy_int32 cell = (npy_int32)org[c];
            memcpy(q + 9 + c, &cell, 4);
        }
    }
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

/* plan_cells(tri (m, 3, 3) float64, n (m,) uint32, sizes (k,) float64, grow, out (k, m) uint32):
 * out[j][i] = min(ceil(cells), n[i], out[j-1][i]) (with 2^32 - 1 as the cap), cells the
 * volume in cubes of side sizes[j] of triangle i grown by a cube of side 2 + 2 grow / size
 * (voxelize.MeshNodes.plan_bounds: sd^3 + 0.5 sd^2 sum |e|_1 / s + 0.5 sd |e0 x -e2|_1 / s^2),
 * numpy's operations in numpy's order: the same bits. */
PyObject *pv_plan_cells(PyObject *self, PyObject *args)
{
    PyArrayObject *ta, *na, *sa, *oa;
    double grow;
    (void)self;
    if (!PyArg_ParseTuple(args, "O!O!O!dO!", &PyArray_Type, &ta, &PyArray_Type, &na, &PyArray_Type, &sa, &grow,
                          &PyArray_Type, &oa))
        return NULL;
    if (PyArray_TYPE(ta) != NPY_FLOAT64 || PyArray_NDIM(ta) != 3 || PyArray_DIM(ta, 1) != 3 || PyArray_DIM(ta, 2) != 3
        || !PyArray_IS_C_CONTIGUOUS(ta) || PyArray_TYPE(na) != NPY_UINT32 || PyArray_NDIM(na) != 1
        || PyArray_DIM(na, 0) != PyArray_DIM(ta, 0) || !PyArray_IS_C_CONTIGUOUS(na) || PyArray_TYPE(sa) != NPY_FLOAT64
        || PyArray_NDIM(sa) != 1 || !PyArray_IS_C_CONTIGUOUS(sa) || PyArray_TYPE(oa) != NPY_UINT32
        || PyArray_NDIM(oa) != 2 || PyArray_DIM(oa, 0) != PyArray_DIM(sa, 0) || PyArray_DIM(oa, 1) != PyArray_DIM(ta, 0)
        || !PyArray_IS_C_CONTIGUOUS(oa) || !PyArray_ISNOTSWAPPED(ta) || !PyArray_ISNOTSWAPPED(na)
        || !PyArray_ISNOTSWAPPED(sa) || !PyArray_ISNOTSWAPPED(oa) || !PyArray_ISWRITEABLE(oa)) {
        PyErr_SetString(PyExc_ValueError, "plan_cells: (m, 3, 3) float64 triangles, (m,) uint32 counts, (k,) float64 "
                                          "sizes (native byte order), a float grow and a writeable (k, m) uint32 output");
        return NULL;
    }
    const npy_intp m = PyArray_DIM(ta, 0), k = PyArray_DIM(sa, 0);
    const double *t = (const double *)PyArray_DATA(ta), *sz = (const double *)PyArray_DATA(sa);
    const npy_uint32 *n = (const npy_uint32 *)PyArray_DATA(na);
    npy_uint32 *o = (npy_uint32 *)PyArray_DATA(oa);
    if (k > 8) {
        PyErr_SetString(PyExc_ValueError, "plan_cells: at most 8 sizes");
        return NULL;
    }
    double cf[32];  /* each size's sd^3 (Python's float pow), 0.5 sd sd, 0.5 sd and s^2 */
    for (npy_intp j = 0; j < k; ++j) {
        double s = sz[j], sd = 2.0 + 2.0 * grow / s;
        cf[4 * j] = pow(sd, 3.0);
        cf[4 * j + 1] = 0.5 * sd * sd;
        cf[4 * j + 2] = 0.5 * sd;
        cf[4 * j + 3] = s * s;
    }
    Py_BEGIN_ALLOW_THREADS
    for (npy_intp i = 0; i < m; ++i) {
        const double *p = t + 9 * i;
        double e[3][3];
        for (int c = 0; c < 3; ++c) {
            e[0][c] = p[3 + c] - p[c];
            e[1][c] = p[6 + c] - p[3 + c];
            e[2][c] = p[c] - p[6 + c];
        }
        /* sum(np.abs(x).sum(axis=1) for x in e): 0 + each edge's (|x| + |y|) + |z| */
        double l1 = 0.0;
        for (int j = 0; j < 3; ++j)
            l1 = l1 + ((fabs(e[j][0]) + fabs(e[j][1])) + fabs(e[j][2]));
        /* np.cross(e0, -e2) */
        double b0 = -e[2][0], b1 = -e[2][1], b2 = -e[2][2];
        double cx = e[0][1] * b2 - e[0][2] * b1, cy = e[0][2] * b0 - e[0][0] * b2, cz = e[0][0] * b1 - e[0][1] * b0;
        double a1 = (fabs(cx) + fabs(cy)) + fabs(cz);
        double prev = (double)n[i];
        for (npy_intp j = 0; j < k; ++j) {
            const double *q = cf + 4 * j;
            double cells = q[0] + q[1] * l1 / sz[j] + q[2] * a1 / q[3];
            double v = ceil(cells);
            v = v < prev ? v : prev;  /* np.minimum of finite values */
            prev = v;
            o[j * m + i] = v < 4294967295.0 ? (npy_uint32)v : 4294967295u;
        }
    }
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

/* mixture_weights(lobes (N, K, 6) float32, weights (N, K) float32, out (N, K) float32):
 * out = weights / flake area of each used lobe, 0 where the
 * weight is 0, the weight itself where the area is not finite and positive
 * (pyvox.render.mixture_weights; eigenvalues by pv_eigen_sym3, float32). */
PyObject *pv_mixture_weights(PyObject *self, PyObject *args)
{
    PyArrayObject *la, *wa, *oa;
    (void)self;
    if (!PyArg_ParseTuple(args, "O!O!O!", &PyArray_Type, &la, &PyArray_Type, &wa, &PyArray_Type, &oa))
        return NULL;
    if (PyArray_TYPE(la) != NPY_FLOAT32 || PyArray_NDIM(la) != 3 || PyArray_DIM(la, 2) != 6
        || !PyArray_IS_C_CONTIGUOUS(la) || PyArray_TYPE(wa) != NPY_FLOAT32 || PyArray_NDIM(wa) != 2
        || PyArray_DIM(wa, 0) != PyArray_DIM(la, 0) || PyArray_DIM(wa, 1) != PyArray_DIM(la, 1)
        || !PyArray_IS_C_CONTIGUOUS(wa) || PyArray_TYPE(oa) != NPY_FLOAT32 || PyArray_NDIM(oa) != 2
        || PyArray_DIM(oa, 0) != PyArray_DIM(wa, 0) || PyArray_DIM(oa, 1) != PyArray_DIM(wa, 1)
        || !PyArray_IS_C_CONTIGUOUS(oa) || !PyArray_ISWRITEABLE(oa)) {
        PyErr_SetString(PyExc_ValueError, "mixture_weights: (N, K, 6) float32 lobes, (N, K) float32 weights "
                                          "and a writable (N, K) float32 output");
        return NULL;
    }
    const npy_intp n = PyArray_SIZE(wa);
    const float *lob = (const float *)PyArray_DATA(la), *w = (const float *)PyArray_DATA(wa);
    float *out = (float *)PyArray_DATA(oa);
    Py_BEGIN_ALLOW_THREADS
    for (npy_intp i = 0; i < n; ++i) {
        if (!(w[i] > 0.0f)) { out[i] = 0.0f; continue; }
        const float *p = lob + 6 * i;
        float lam[3];
        pv_vec3 e[3];
        pv_eigen_sym3(pv_sggx_make(p[0], p[1], p[2], p[3], p[4], p[5]), lam, e);
        double l0 = lam[0] > 0.0f ? lam[0] : 0.0, l1 = lam[1] > 0.0f ? lam[1] : 0.0, l2 = lam[2] > 0.0f ? lam[2] : 0.0;
        double A = flake_area_eig(l0, l1, l2);
        /* a lobe with no area (zero, or NaN from a trusted level) keeps its weight: the
         * tracer's projected area of it is 0 or NaN anyway */
        out[i] = (A > 0.0 && A < HUGE_VAL) ? (float)((double)w[i] / A) : w[i];
    }
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}
