/* merge.c: the k-way merge of sorted voxel runs (one run a batch) into one volume.
 *
 * pyvox/voxelize.py validates the arguments; this file checks only what would write out of
 * bounds. Runs interleave in blocks (a batch's voxels of one grid row are consecutive in
 * linear order), so each step copies the longest prefix of the run with the smallest head
 * that stays below every other run's head (found by a galloping search) with one memcpy a
 * field. The key range is cut into parts at keys of the longest run, and parts merge on
 * threads of their own (the output is fresh memory: the merge is mostly page faults, which
 * threads take in parallel); every part writes its own rows, so the result does not depend
 * on the thread count. */
#include "ext.h" /* Python.h first: it defines _POSIX_C_SOURCE, which pthread.h needs */
#include <pthread.h>
#include <stdlib.h>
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

/* fn(parts + t * size) for t = 0 .. T - 1: parts 1 .. T - 1 on threads of their own (run
 * here where a thread does not start), part 0 on the calling thread (ext.h). */
void pv_run_parts(void *(*fn)(void *), void *parts, size_t size, int T)
{
    pthread_t tid[64];
    int started = 0;
    for (int t = 1; t < T && t <= 64; ++t) {
        if (pthread_create(&tid[started], NULL, fn, (char *)parts + (size_t)t * size) != 0) break;
        ++started;
    }
    fn(parts);
    for (int t = 1 + started; t < T; ++t) fn((char *)parts + (size_t)t * size);
    for (int t = 0; t < started; ++t) pthread_join(tid[t], NULL);
}

/* One part of a merge: runs r from pos[r] up to end[r], written from output row o0. */
typedef struct {
    Py_ssize_t k, F;
    const npy_int64 **lin;
    const char *(*src)[PV_MAX_FIELDS];
    char **dst;
    const npy_intp *row;
    npy_int64 *ol;
    npy_int32 *oc;
    npy_int64 X, Y;
    npy_intp *pos, *end, o0, o1;
    int dup;
} pv_merge_part;

static void pv_merge_part_run(pv_merge_part *p)
{
    const Py_ssize_t k = p->k;
    const double iX = p->oc ? 1.0 / (double)p->X : 0.0, iY = p->oc ? 1.0 / (double)p->Y : 0.0;
    npy_intp o = p->o0;
    while (o < p->o1) {
        /* the run with the smallest head, and the smallest head of the others */
        Py_ssize_t best = -1;
        npy_int64 h1 = 0, h2 = 0;
        int have2 = 0;
        for (Py_ssize_t r = 0; r < k; ++r) {
            if (p->pos[r] == p->end[r]) continue;
            npy_int64 h = p->lin[r][p->pos[r]];
            if (best < 0 || h < h1) {
                if (best >= 0) { h2 = h1; have2 = 1; }
                best = r; h1 = h;
            } else if (!have2 || h < h2) { h2 = h; have2 = 1; }
        }
        if (best < 0) break;
        if (have2 && h1 == h2) { p->dup = 1; break; }
        npy_intp at = p->pos[best], n = p->end[best] - at;
        if (have2) n = pv_lower_bound_gallop(p->lin[best] + at, n, h2);
        if (p->ol) memcpy(p->ol + o, p->lin[best] + at, (size_t)n * sizeof(npy_int64));
        if (p->oc)
            for (npy_intp i = 0; i < n; ++i) {
                /* quotients by reciprocal and one correction (keys < 2^53; no 64-bit divide) */
                npy_int64 v = p->lin[best][at + i], t = (npy_int64)((double)v * iX), x = v - t * p->X;
                if (x < 0) { --t; x += p->X; } else if (x >= p->X) { ++t; x -= p->X; }
                npy_int64 z = (npy_int64)((double)t * iY), y = t - z * p->Y;
                if (y < 0) { --z; y += p->Y; } else if (y >= p->Y) { ++z; y -= p->Y; }
                npy_int32 *c = p->oc + 3 * (o + i);
                c[0] = (npy_int32)x;
                c[1] = (npy_int32)y;
                c[2] = (npy_int32)z;
            }
        for (Py_ssize_t f = 0; f < p->F; ++f)
            memcpy(p->dst[f] + o * p->row[f], p->src[best][f] + at * p->row[f], (size_t)(n * p->row[f]));
        p->pos[best] += n;
        o += n;
    }
}

static void *pv_merge_part_thread(void *arg)
{
    pv_merge_part_run((pv_merge_part *)arg);
    return NULL;
}

/* merge_runs(lins, fields, out_lin, outs[, out_coords, X, Y[, threads]]): lins a list of k sorted int64
 * arrays with distinct keys across runs; fields a list of k lists of F arrays (run r's
 * field f has len(lins[r]) rows); out_lin (N,) int64 or None (the merged keys are not
 * kept) and outs F arrays of N rows, N the total; out_coords (N, 3) int32 or None: the
 * merged voxels' coordinates, from their keys lin = x + X (y + Y z); threads: parts merged at
 * once (default 1). */
PyObject *pv_merge_runs(PyObject *self, PyObject *args)
{
    PyObject *lins_o, *fields_o, *out_lin_o, *outs_o, *oc_o = Py_None;
    long long X = 0, Y = 0;
    int threads = 1;
    (void)self;
    if (!PyArg_ParseTuple(args, "O!O!O!O!|OLLi", &PyList_Type, &lins_o, &PyList_Type, &fields_o,
                          &PyBaseObject_Type, &out_lin_o, &PyList_Type, &outs_o, &oc_o, &X, &Y, &threads))
        return NULL;
    if (threads < 1) threads = 1;
    if (threads > 64) threads = 64;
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
    npy_int32 *oc = NULL;
    if (oc_o != Py_None) {
        PyArrayObject *c = (PyArrayObject *)oc_o;
        if (!PyArray_Check(oc_o) || PyArray_TYPE(c) != NPY_INT32 || !PyArray_IS_C_CONTIGUOUS(c) || PyArray_NDIM(c) != 2
            || PyArray_DIM(c, 0) != total || PyArray_DIM(c, 1) != 3 || X < 1 || Y < 1) {
            PyErr_SetString(PyExc_ValueError, "merge_runs: out_coords must be a contiguous (N, 3) int32 array, X, Y >= 1");
            goto fail;
        }
        oc = (npy_int32 *)PyArray_DATA(c);
    }
    int dup = 0;
    /* parts: cut at keys of the longest run, each run's rows below a cut found by bisection */
    Py_ssize_t longest = 0;
    for (Py_ssize_t r = 1; r < k; ++r)
        if (len[r] > len[longest]) longest = r;
    int T = (total < 65536) ? 1 : threads;
    if ((npy_intp)T > len[longest]) T = 1;
    pv_merge_part *parts = PyMem_Calloc((size_t)T, sizeof(*parts));
    npy_intp *cuts = PyMem_Calloc((size_t)(T + 1) * (size_t)k, sizeof(npy_intp));  /* cuts[t * k + r] */
    if (!parts || !cuts) {
        PyMem_Free(parts); PyMem_Free(cuts);
        PyErr_NoMemory();
        goto fail;
    }
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t r = 0; r < k; ++r) {
        cuts[r] = 0;
        cuts[(npy_intp)T * k + r] = len[r];
    }
    for (int t = 1; t < T; ++t) {
        npy_int64 key = lin[longest][len[longest] * t / T];
        for (Py_ssize_t r = 0; r < k; ++r) {
            npy_intp lo = 0, hi = len[r];
            while (lo < hi) {
                npy_intp mid = lo + (hi - lo) / 2;
                if (lin[r][mid] < key) lo = mid + 1; else hi = mid;
            }
            cuts[(npy_intp)t * k + r] = lo;
        }
    }
    /* part t merges rows cuts[t] .. cuts[t + 1] of every run, from its own copy of the starts */
    npy_intp *starts = malloc(sizeof(npy_intp) * (size_t)T * (size_t)k);
    if (starts) {
        memcpy(starts, cuts, sizeof(npy_intp) * (size_t)T * (size_t)k);
        npy_intp o = 0;
        for (int t = 0; t < T; ++t) {
            pv_merge_part *p = &parts[t];
            p->k = k; p->F = F; p->lin = lin; p->src = src; p->dst = dst; p->row = row; p->ol = ol; p->oc = oc;
            p->X = X; p->Y = Y;
            p->pos = starts + (npy_intp)t * k;
            p->end = cuts + (npy_intp)(t + 1) * k;
            p->o0 = o;
            for (Py_ssize_t r = 0; r < k; ++r) o += p->end[r] - p->pos[r];
            p->o1 = o;
        }
        pv_run_parts(pv_merge_part_thread, parts, sizeof(*parts), T);
        for (int t = 0; t < T; ++t) dup |= parts[t].dup;
        free(starts);
    } else {
        dup = -1;
    }
    Py_END_ALLOW_THREADS
    PyMem_Free(lin); PyMem_Free(len); PyMem_Free(pos); PyMem_Free(src); PyMem_Free(parts); PyMem_Free(cuts);
    if (dup < 0) return PyErr_NoMemory();
    if (dup) {
        PyErr_SetString(PyExc_ValueError, "merge_runs: two runs hold the same voxel");
        return NULL;
    }
    Py_RETURN_NONE;
fail:
    PyMem_Free(lin); PyMem_Free(len); PyMem_Free(pos); PyMem_Free(src);
    return NULL;
}

/* order_by_lin(lin (n,) int64 distinct, X, order (n,) uint32) -> bool: the permutation that
 * sorts lin, by a counting sort on the grid row lin // X (stable) and an insertion sort of
 * each row (a batch lists a row's voxels in x order, so that pass only checks). False,
 * with order untouched, when the rows span more than 4 n + 4096 (sort another way). */
PyObject *pv_order_by_lin(PyObject *self, PyObject *args)
{
    PyArrayObject *la, *oa;
    long long X;
    (void)self;
    if (!PyArg_ParseTuple(args, "O!LO!", &PyArray_Type, &la, &X, &PyArray_Type, &oa))
        return NULL;
    if (PyArray_TYPE(la) != NPY_INT64 || PyArray_NDIM(la) != 1 || !PyArray_IS_C_CONTIGUOUS(la)
        || PyArray_TYPE(oa) != NPY_UINT32 || PyArray_NDIM(oa) != 1 || !PyArray_IS_C_CONTIGUOUS(oa)
        || PyArray_SIZE(oa) != PyArray_SIZE(la) || X < 1 || PyArray_SIZE(la) >= ((npy_intp)1 << 32)) {
        PyErr_SetString(PyExc_ValueError, "order_by_lin: (n,) int64 lin (n < 2^32), X >= 1, (n,) uint32 order");
        return NULL;
    }
    npy_intp n = PyArray_SIZE(la);
    const npy_int64 *lin = (const npy_int64 *)PyArray_DATA(la);
    npy_uint32 *ord = (npy_uint32 *)PyArray_DATA(oa);
    if (n == 0) Py_RETURN_TRUE;
    npy_int64 rmin = lin[0] / X, rmax = rmin;
    for (npy_intp i = 1; i < n; ++i) {
        npy_int64 r = lin[i] / X;
        if (r < rmin) rmin = r;
        if (r > rmax) rmax = r;
    }
    if (lin[0] < 0 || rmax - rmin > 4 * (npy_int64)n + 4096) Py_RETURN_FALSE;
    npy_intp R = (npy_intp)(rmax - rmin + 1);
    npy_intp *start = (npy_intp *)calloc((size_t)R + 1, sizeof(npy_intp));
    if (!start) return PyErr_NoMemory();
    int dup = 0;
    Py_BEGIN_ALLOW_THREADS
    for (npy_intp i = 0; i < n; ++i) start[lin[i] / X - rmin + 1] += 1;
    for (npy_intp r = 0; r < R; ++r) start[r + 1] += start[r];
    for (npy_intp i = 0; i < n; ++i) ord[start[lin[i] / X - rmin]++] = (npy_uint32)i;  /* start[r] -> end of row r */
    npy_intp a = 0;
    for (npy_intp r = 0; r < R && !dup; ++r) {
        npy_intp b = start[r];
        for (npy_intp i = a + 1; i < b; ++i) {  /* insertion sort of the row by lin */
            npy_uint32 v = ord[i];
            npy_int64 key = lin[v];
            npy_intp j = i;
            while (j > a && lin[ord[j - 1]] > key) { ord[j] = ord[j - 1]; --j; }
            if (j > a && lin[ord[j - 1]] == key) { dup = 1; break; }
            ord[j] = v;
        }
        a = b;
    }
    Py_END_ALLOW_THREADS
    free(start);
    if (dup) {
        PyErr_SetString(PyExc_ValueError, "order_by_lin: a linear index appears twice");
        return NULL;
    }
    Py_RETURN_TRUE;
}

/* unpack_coverage(covocc (n,) uint32, coverage (n, 3) float32, occupancy (n,) float32[, threads]):
 * coverage.cl's packed counts (x, y, z columns of 64 in 7 bits each, occupied cells of 512
 * in 10 from bit 21) as k / 64 and k / 512 (exact in float32); rows split among threads (the
 * outputs are fresh memory). */
typedef struct {
    const npy_uint32 *w;
    float *cov, *occ;
    npy_intp i0, i1;
    int bad;
} pv_unpack_part;

static void *pv_unpack_run(void *arg)
{
    pv_unpack_part *p = (pv_unpack_part *)arg;
    int bad = 0;
    for (npy_intp i = p->i0; i < p->i1; ++i) {
        npy_uint32 x = p->w[i];
        npy_uint32 cx = x & 127u, cy = (x >> 7) & 127u, cz = (x >> 14) & 127u, k = x >> 21;
        bad |= (cx > 64u) | (cy > 64u) | (cz > 64u) | (k > 512u);
        p->cov[3 * i] = (float)cx / 64.0f;
        p->cov[3 * i + 1] = (float)cy / 64.0f;
        p->cov[3 * i + 2] = (float)cz / 64.0f;
        p->occ[i] = (float)k / 512.0f;
    }
    p->bad = bad;
    return NULL;
}

PyObject *pv_unpack_coverage(PyObject *self, PyObject *args)
{
    PyArrayObject *wa, *ca, *oa;
    int threads = 1;
    (void)self;
    if (!PyArg_ParseTuple(args, "O!O!O!|i", &PyArray_Type, &wa, &PyArray_Type, &ca, &PyArray_Type, &oa, &threads))
        return NULL;
    npy_intp n = PyArray_SIZE(wa);
    if (PyArray_TYPE(wa) != NPY_UINT32 || PyArray_NDIM(wa) != 1 || !PyArray_IS_C_CONTIGUOUS(wa)
        || PyArray_TYPE(ca) != NPY_FLOAT32 || PyArray_NDIM(ca) != 2 || PyArray_DIM(ca, 0) != n || PyArray_DIM(ca, 1) != 3
        || !PyArray_IS_C_CONTIGUOUS(ca) || PyArray_TYPE(oa) != NPY_FLOAT32 || PyArray_NDIM(oa) != 1
        || PyArray_SIZE(oa) != n || !PyArray_IS_C_CONTIGUOUS(oa)) {
        PyErr_SetString(PyExc_ValueError, "unpack_coverage: (n,) uint32 words, (n, 3) and (n,) float32 outputs");
        return NULL;
    }
    int T = (n < 65536 || threads < 1) ? 1 : (threads > 64 ? 64 : threads);
    pv_unpack_part parts[64];
    for (int t = 0; t < T; ++t) {
        parts[t].w = (const npy_uint32 *)PyArray_DATA(wa);
        parts[t].cov = (float *)PyArray_DATA(ca);
        parts[t].occ = (float *)PyArray_DATA(oa);
        parts[t].i0 = n * t / T;
        parts[t].i1 = n * (t + 1) / T;
        parts[t].bad = 0;
    }
    int bad = 0;
    Py_BEGIN_ALLOW_THREADS
    pv_run_parts(pv_unpack_run, parts, sizeof(parts[0]), T);
    for (int t = 0; t < T; ++t) bad |= parts[t].bad;
    Py_END_ALLOW_THREADS
    if (bad) {
        PyErr_SetString(PyExc_ValueError, "unpack_coverage: a count over its range (64 columns, 512 cells)");
        return NULL;
    }
    Py_RETURN_NONE;
}
