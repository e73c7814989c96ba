/* merge.c: the k-way merge of sorted voxel runs (one run a batch) into one volume.
 *
 * pyvox/voxelize.py validates the arguments; this file checks only what would write out of
 * bounds. Runs interleave in blocks (a batch's voxels of one grid row are consecutive in
 * linear order), so each step copies the longest prefix of the run with the smallest head
 * that stays below every other run's head (found by a galloping search) with one memcpy a
 * field. */
#include "ext.h"
#include <string.h>

#define PV_MAX_RUNS 1048576
#define PV_MAX_FIELDS 16

/* The first index i in [0, n) with a[i] >= x (n when none), galloping from the start. */
static npy_intp pv_lower_bound_gallop(const npy_int64 *a, npy_intp n, npy_int64 x)
{
    npy_intp lo = 0, hi = 1;
    while (hi < n && a[hi - 1] < x) { lo = hi; hi = 2 * hi + 1; }
    if (hi > n) hi = n;
    while (lo < hi) {
        npy_intp mid = lo + (hi - lo) / 2;
        if (a[mid] < x) lo = mid + 1; else hi = mid;
    }
    return lo;
}

/* merge_runs(lins, fields, out_lin, outs): lins a list of k sorted int64 arrays with
 * distinct keys across runs; fields a list of k lists of F arrays (run r's field f has
 * len(lins[r]) rows); out_lin (N,) int64 or None (the merged keys are not kept) and outs F
 * arrays of N rows, N the total. */
PyObject *pv_merge_runs(PyObject *self, PyObject *args)
{
    PyObject *lins_o, *fields_o, *out_lin_o, *outs_o;
    (void)self;
    if (!PyArg_ParseTuple(args, "O!O!O!O!", &PyList_Type, &lins_o, &PyList_Type, &fields_o,
                          &PyBaseObject_Type, &out_lin_o, &PyList_Type, &outs_o))
        return NULL;
    Py_ssize_t k = PyList_GET_SIZE(lins_o), F = PyList_GET_SIZE(outs_o);
    if (k < 1 || k > PV_MAX_RUNS || F > PV_MAX_FIELDS || PyList_GET_SIZE(fields_o) != k) {
        PyErr_SetString(PyExc_ValueError, "merge_runs: 1..2^20 runs, up to 16 fields, one field list a run");
        return NULL;
    }
    /* per-call state (the GIL is released while merging: no statics) */
    const npy_int64 **lin = PyMem_Calloc((size_t)k, sizeof(*lin));
    npy_intp *len = PyMem_Calloc((size_t)k, sizeof(*len)), *pos = PyMem_Calloc((size_t)k, sizeof(*pos));
    const char *(*src)[PV_MAX_FIELDS] = PyMem_Calloc((size_t)k, sizeof(*src));
    char *dst[PV_MAX_FIELDS];
    if (!lin || !len || !pos || !src) {
        PyMem_Free(lin); PyMem_Free(len); PyMem_Free(pos); PyMem_Free(src);
        return PyErr_NoMemory();
    }
    npy_intp row[PV_MAX_FIELDS];
    PyArrayObject *out_lin = (out_lin_o == Py_None) ? NULL : (PyArrayObject *)out_lin_o;
    if (out_lin && !PyArray_Check(out_lin_o)) {
        PyErr_SetString(PyExc_TypeError, "merge_runs: out_lin must be an array or None");
        PyMem_Free(lin); PyMem_Free(len); PyMem_Free(pos); PyMem_Free(src);
        return NULL;
    }
    npy_intp total = 0;
    for (Py_ssize_t r = 0; r < k; ++r) {
        PyArrayObject *a = (PyArrayObject *)PyList_GET_ITEM(lins_o, r);
        PyObject *fl = PyList_GET_ITEM(fields_o, r);
        if (!PyArray_Check(a) || PyArray_TYPE(a) != NPY_INT64 || !PyArray_IS_C_CONTIGUOUS(a) || !PyList_Check(fl)
            || PyList_GET_SIZE(fl) != F) {
            PyErr_SetString(PyExc_ValueError, "merge_runs: each run needs a contiguous int64 key array and F fields");
            goto fail;
        }
        lin[r] = (const npy_int64 *)PyArray_DATA(a);
        len[r] = PyArray_SIZE(a);
        pos[r] = 0;
        total += len[r];
    }
    if (out_lin && (PyArray_TYPE(out_lin) != NPY_INT64 || !PyArray_IS_C_CONTIGUOUS(out_lin) || PyArray_SIZE(out_lin) != total)) {
        PyErr_SetString(PyExc_ValueError, "merge_runs: out_lin must be a contiguous int64 array of the total length");
        goto fail;
    }
    for (Py_ssize_t f = 0; f < F; ++f) {
        PyArrayObject *o = (PyArrayObject *)PyList_GET_ITEM(outs_o, f);
        if (!PyArray_Check(o) || !PyArray_IS_C_CONTIGUOUS(o) || PyArray_NDIM(o) < 1 || PyArray_DIM(o, 0) != total) {
            PyErr_SetString(PyExc_ValueError, "merge_runs: each output must be contiguous with one row a voxel");
            goto fail;
        }
        row[f] = total ? PyArray_NBYTES(o) / total : 0;
        dst[f] = (char *)PyArray_DATA(o);
        for (Py_ssize_t r = 0; r < k; ++r) {
            PyArrayObject *a = (PyArrayObject *)PyList_GET_ITEM(PyList_GET_ITEM(fields_o, r), f);
            if (!PyArray_Check(a) || !PyArray_IS_C_CONTIGUOUS(a) || PyArray_NBYTES(a) != row[f] * len[r]) {
                PyErr_SetString(PyExc_ValueError, "merge_runs: a run's field has the wrong size or is not contiguous");
                goto fail;
            }
            src[r][f] = (const char *)PyArray_DATA(a);
        }
    }
    npy_int64 *ol = out_lin ? (npy_int64 *)PyArray_DATA(out_lin) : NULL;
    int dup = 0;
    Py_BEGIN_ALLOW_THREADS
    npy_intp o = 0;
    while (o < total) {
        /* the run with the smallest head, and the smallest head of the others */
        Py_ssize_t best = -1;
        npy_int64 h1 = 0, h2 = 0;
        int have2 = 0;
        for (Py_ssize_t r = 0; r < k; ++r) {
            if (pos[r] == len[r]) continue;
            npy_int64 h = lin[r][pos[r]];
            if (best < 0 || h < h1) {
                if (best >= 0) { h2 = h1; have2 = 1; }
                best = r; h1 = h;
            } else if (!have2 || h < h2) { h2 = h; have2 = 1; }
        }
        if (have2 && h1 == h2) { dup = 1; break; }
        npy_intp n = len[best] - pos[best];
        if (have2) n = pv_lower_bound_gallop(lin[best] + pos[best], n, h2);
        if (ol) memcpy(ol + o, lin[best] + pos[best], (size_t)n * sizeof(npy_int64));
        for (Py_ssize_t f = 0; f < F; ++f)
            memcpy(dst[f] + o * row[f], src[best][f] + pos[best] * row[f], (size_t)(n * row[f]));
        pos[best] += n;
        o += n;
    }
    Py_END_ALLOW_THREADS
    PyMem_Free(lin); PyMem_Free(len); PyMem_Free(pos); PyMem_Free(src);
    if (dup) {
        PyErr_SetString(PyExc_ValueError, "merge_runs: two runs hold the same voxel");
        return NULL;
    }
    Py_RETURN_NONE;
fail:
    PyMem_Free(lin); PyMem_Free(len); PyMem_Free(pos); PyMem_Free(src);
    return NULL;
}
