/* plan.c: the batch plan's host loops over the (node, block) pairs (pyvox/voxelize.py):
 * each block's samples and each batch's nodes, one pass each in C where numpy took a
 * gather, a cast and a reduction (flat fabric: 10 M pairs, 8.4 M nodes, 6 batches:
 * 0.25 s of numpy). The node lists come back in id order, whatever order the pair lists
 * hold (the device's atomics leave it open), so the batches' records do not depend on it. */
#include "ext.h"
#include <stdlib.h>
#include <string.h>

/* block_samples(node_list (P,) uint32, block_off (B+1,) int64, node_n (m,) uint32, out (B,)
 * int64): out[b] = sum of node_n over the pairs of block b. */
PyObject *pv_block_samples(PyObject *self, PyObject *args)
{
    PyArrayObject *nl, *bo, *nn, *out;
    (void)self;
    if (!PyArg_ParseTuple(args, "O!O!O!O!", &PyArray_Type, &nl, &PyArray_Type, &bo, &PyArray_Type, &nn,
                          &PyArray_Type, &out))
        return NULL;
    npy_intp B = PyArray_SIZE(out), P = PyArray_SIZE(nl), m = PyArray_SIZE(nn);
    if (PyArray_TYPE(nl) != NPY_UINT32 || !PyArray_IS_C_CONTIGUOUS(nl) || PyArray_TYPE(bo) != NPY_INT64
        || PyArray_SIZE(bo) != B + 1 || !PyArray_IS_C_CONTIGUOUS(bo) || PyArray_TYPE(nn) != NPY_UINT32
        || !PyArray_IS_C_CONTIGUOUS(nn) || PyArray_TYPE(out) != NPY_INT64 || !PyArray_IS_C_CONTIGUOUS(out)) {
        PyErr_SetString(PyExc_ValueError, "block_samples: (P,) uint32 node_list, (B+1,) int64 block_off, (m,) uint32 "
                                          "node_n, (B,) int64 out");
        return NULL;
    }
    const npy_uint32 *list = (const npy_uint32 *)PyArray_DATA(nl), *n = (const npy_uint32 *)PyArray_DATA(nn);
    const npy_int64 *off = (const npy_int64 *)PyArray_DATA(bo);
    npy_int64 *o = (npy_int64 *)PyArray_DATA(out);
    for (npy_intp b = 0; b < B; ++b)
        if (off[b] < 0 || off[b] > off[b + 1] || off[b + 1] > P) {
            PyErr_SetString(PyExc_ValueError, "block_samples: block_off is not a prefix within the pairs");
            return NULL;
        }
    int bad = 0;
    Py_BEGIN_ALLOW_THREADS
    for (npy_intp b = 0; b < B && !bad; ++b) {
        npy_int64 acc = 0;
        for (npy_int64 p = off[b]; p < off[b + 1]; ++p) {
            npy_uint32 v = list[p];
            if ((npy_intp)v >= m) { bad = 1; break; }
            acc += n[v];
        }
        o[b] = acc;
    }
    Py_END_ALLOW_THREADS
    if (bad) {
        PyErr_SetString(PyExc_ValueError, "block_samples: a node id is out of range");
        return NULL;
    }
    Py_RETURN_NONE;
}

/* batch_nodes(node_list (P,) uint32, block_off (B+1,) int64, ranges (K, 2) int64 block ranks,
 * m) -> (offsets (K+1,) int64, nodes (n,) uint32): nodes[offsets[k]:offsets[k+1]] are the
 * distinct nodes, ascending, with a pair in the blocks ranges[k][0] .. ranges[k][1] - 1. */
PyObject *pv_batch_nodes(PyObject *self, PyObject *args)
{
    PyArrayObject *nl, *bo, *bd;
    Py_ssize_t m;
    (void)self;
    if (!PyArg_ParseTuple(args, "O!O!O!n", &PyArray_Type, &nl, &PyArray_Type, &bo, &PyArray_Type, &bd, &m))
        return NULL;
    npy_intp P = PyArray_SIZE(nl), B = PyArray_SIZE(bo) - 1, K = PyArray_SIZE(bd) / 2;
    if (PyArray_TYPE(nl) != NPY_UINT32 || !PyArray_IS_C_CONTIGUOUS(nl) || PyArray_TYPE(bo) != NPY_INT64 || B < 0
        || !PyArray_IS_C_CONTIGUOUS(bo) || PyArray_TYPE(bd) != NPY_INT64 || PyArray_NDIM(bd) != 2 || PyArray_DIM(bd, 1) != 2
        || !PyArray_IS_C_CONTIGUOUS(bd)
        || m < 0 || m >= ((Py_ssize_t)1 << 32)) {
        PyErr_SetString(PyExc_ValueError, "batch_nodes: (P,) uint32 node_list, (B+1,) int64 block_off, (K, 2) int64 "
                                          "ranges, 0 <= m < 2^32");
        return NULL;
    }
    const npy_uint32 *list = (const npy_uint32 *)PyArray_DATA(nl);
    const npy_int64 *off = (const npy_int64 *)PyArray_DATA(bo), *bnd = (const npy_int64 *)PyArray_DATA(bd);
    for (npy_intp b = 0; b < B; ++b)
        if (off[b] < 0 || off[b] > off[b + 1] || off[b + 1] > P) {
            PyErr_SetString(PyExc_ValueError, "batch_nodes: block_off is not a prefix within the pairs");
            return NULL;
        }
    for (npy_intp k = 0; k < K; ++k)
        if (bnd[2 * k] < 0 || bnd[2 * k] > bnd[2 * k + 1] || bnd[2 * k + 1] > B) {
            PyErr_SetString(PyExc_ValueError, "batch_nodes: a range is not within the block ranks");
            return NULL;
        }
    for (npy_intp p = 0; p < P; ++p)
        if ((Py_ssize_t)list[p] >= m) {
            PyErr_SetString(PyExc_ValueError, "batch_nodes: a node id is out of range");
            return NULL;
        }
    /* a bit a node, set by a batch's pairs and cleared before the next batch */
    size_t words = ((size_t)m + 63) / 64;
    npy_uint64 *bits = (npy_uint64 *)calloc(words ? words : 1, sizeof(npy_uint64));
    npy_intp dk = K + 1;
    PyArrayObject *offs = (PyArrayObject *)PyArray_ZEROS(1, &dk, NPY_INT64, 0);
    if (!bits || !offs) {
        free(bits);
        Py_XDECREF(offs);
        return offs ? PyErr_NoMemory() : NULL;
    }
    npy_int64 *o = (npy_int64 *)PyArray_DATA(offs);
    /* pass 1: each batch's distinct nodes, counted; pass 2: listed */
    npy_int64 total = 0;
    Py_BEGIN_ALLOW_THREADS
    for (npy_intp k = 0; k < K; ++k) {
        npy_int64 p0 = off[bnd[2 * k]], p1 = off[bnd[2 * k + 1]], c = 0;
        for (npy_int64 p = p0; p < p1; ++p) {
            npy_uint32 v = list[p];
            npy_uint64 bit = (npy_uint64)1 << (v & 63u);
            c += !(bits[v >> 6] & bit);
            bits[v >> 6] |= bit;
        }
        for (npy_int64 p = p0; p < p1; ++p) bits[list[p] >> 6] = 0;
        o[k] = total;
        total += c;
    }
    o[K] = total;
    Py_END_ALLOW_THREADS
    npy_intp dn = (npy_intp)total;
    PyArrayObject *nodes = (PyArrayObject *)PyArray_SimpleNew(1, &dn, NPY_UINT32);
    if (!nodes) {
        free(bits);
        Py_DECREF(offs);
        return NULL;
    }
    npy_uint32 *out = (npy_uint32 *)PyArray_DATA(nodes);
    Py_BEGIN_ALLOW_THREADS
    for (npy_intp k = 0; k < K; ++k) {  /* pass 2: set the batch's bits, read them out in id order */
        npy_int64 p0 = off[bnd[2 * k]], p1 = off[bnd[2 * k + 1]];
        npy_uint32 lo = 0xffffffffu, hi = 0;
        for (npy_int64 p = p0; p < p1; ++p) {
            npy_uint32 v = list[p];
            bits[v >> 6] |= (npy_uint64)1 << (v & 63u);
            if (v < lo) lo = v;
            if (v > hi) hi = v;
        }
        npy_int64 w = o[k];
        if (p1 > p0)
            for (size_t i = lo >> 6; i <= (size_t)(hi >> 6); ++i) {
                npy_uint64 x = bits[i];
                bits[i] = 0;
                while (x) {
                    out[w++] = (npy_uint32)(i * 64 + (size_t)__builtin_ctzll(x));
                    x &= x - 1;
                }
            }
    }
    Py_END_ALLOW_THREADS
    free(bits);
    return Py_BuildValue("(NN)", offs, nodes);
}
