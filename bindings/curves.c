/* curves.c: the box of every Catmull-Rom span's Bezier controls grown by its radius
 * (pyvox/voxelize_curves.py _hull_bounds), one pass in C over the span table: the same
 * float32 operations as the numpy expression it replaces, without its gathers and
 * temporaries (8.4 M spans: 2.2 s -> 0.03 s). */
#include "ext.h"

#include <math.h>
#include <stdlib.h>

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

/* A bound on a span's speed |c'(t)| (world units a unit of t), in double: the largest of its
 * derivative's three Bezier controls, 3 (b_{i+1} - b_i) = (p2 - p0) / 2,
 * 3 (p2 - p1) - (p3 - p1) / 2 - (p2 - p0) / 2 and (p3 - p1) / 2 (the derivative lies in
 * their hull). */
static double pv_speed_bound(const float *p, const npy_int32 *ix)
{
    double n[3] = {0.0, 0.0, 0.0};
    for (int k = 0; k < 3; ++k) {
        double p0 = p[3 * ix[0] + k], p1 = p[3 * ix[1] + k], p2 = p[3 * ix[2] + k], p3 = p[3 * ix[3] + k];
        double c0 = 0.5 * (p2 - p0), c2 = 0.5 * (p3 - p1), c1 = 3.0 * (p2 - p1) - c0 - c2;
        n[0] += c0 * c0; n[1] += c1 * c1; n[2] += c2 * c2;
    }
    return sqrt(fmax(fmax(n[0], n[1]), n[2]));
}

PV_NO_CONTRACT static void pv_bounds(const float *p, const float *rad, const npy_int32 *idx, npy_intp S, float lo[3],
                                     float hi[3], double *vmax)
{
    const float sixth = (float)(1.0 / 6.0);
    for (npy_intp s = 0; s < S; ++s) {
        const npy_int32 *ix = idx + 4 * s;
        float r = pv_mx(rad[ix[1]], rad[ix[2]]);
        if (vmax) {
            double v = pv_speed_bound(p, ix);
            if (v > *vmax) *vmax = v;
        }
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

typedef struct {
    const float *p, *rad;
    const npy_int32 *idx;
    npy_intp S;
    float lo[3], hi[3];
    double vmax;
    int speed;
} pv_bounds_part;

static void *pv_bounds_run(void *arg)
{
    pv_bounds_part *q = (pv_bounds_part *)arg;
    pv_bounds(q->p, q->rad, q->idx, q->S, q->lo, q->hi, q->speed ? &q->vmax : NULL);
    return NULL;
}

/* curve_bounds(points (P, 3) float32, radius (P,) float32, index (S, 4) int32, lo (3,) float32,
 * hi (3,) float32[, threads[, speed (1,) float64]]): lo/hi updated in place with every span's
 * grown control box; speed, where given, raised to the largest span's speed bound. */
PyObject *pv_curve_bounds(PyObject *self, PyObject *args)
{
    PyArrayObject *pts, *rad, *idx, *lo, *hi, *spd = NULL;
    int threads = 1;
    (void)self;
    if (!PyArg_ParseTuple(args, "O!O!O!O!O!|iO!", &PyArray_Type, &pts, &PyArray_Type, &rad, &PyArray_Type, &idx,
                          &PyArray_Type, &lo, &PyArray_Type, &hi, &threads, &PyArray_Type, &spd))
        return NULL;
    if (spd && (PyArray_TYPE(spd) != NPY_FLOAT64 || PyArray_SIZE(spd) != 1 || !PyArray_ISWRITEABLE(spd))) {
        PyErr_SetString(PyExc_ValueError, "curve_bounds: speed must be a writable (1,) float64 array");
        return NULL;
    }
    if (PyArray_TYPE(pts) != NPY_FLOAT32 || PyArray_NDIM(pts) != 2 || PyArray_DIM(pts, 1) != 3 || !PyArray_IS_C_CONTIGUOUS(pts)
        || PyArray_TYPE(rad) != NPY_FLOAT32 || PyArray_NDIM(rad) != 1 || PyArray_DIM(rad, 0) != PyArray_DIM(pts, 0)
        || !PyArray_IS_C_CONTIGUOUS(rad) || PyArray_TYPE(idx) != NPY_INT32 || PyArray_NDIM(idx) != 2
        || PyArray_DIM(idx, 1) != 4 || !PyArray_IS_C_CONTIGUOUS(idx) || PyArray_TYPE(lo) != NPY_FLOAT32
        || PyArray_SIZE(lo) != 3 || PyArray_TYPE(hi) != NPY_FLOAT32 || PyArray_SIZE(hi) != 3
        || !PyArray_IS_C_CONTIGUOUS(lo) || !PyArray_IS_C_CONTIGUOUS(hi) || !PyArray_ISWRITEABLE(lo)
        || !PyArray_ISWRITEABLE(hi)) {
        PyErr_SetString(PyExc_ValueError, "curve_bounds: (P,3) float32 points, (P,) float32 radius, (S,4) int32 index, "
                                          "(3,) float32 writable lo and hi, contiguous");
        return NULL;
    }
    npy_intp P = PyArray_DIM(pts, 0), S = PyArray_DIM(idx, 0);
    const npy_int32 *ix = (const npy_int32 *)PyArray_DATA(idx);
    for (npy_intp i = 0; i < 4 * S; ++i)
        if (ix[i] < 0 || ix[i] >= P) {
            PyErr_SetString(PyExc_ValueError, "curve_bounds: span index out of range");
            return NULL;
        }
    int T = (S < 65536 || threads < 1) ? 1 : (threads > 64 ? 64 : threads);
    pv_bounds_part parts[64];
    for (int t = 0; t < T; ++t) {  /* each part's box from the caller's; min / max are exact in any order */
        parts[t].p = (const float *)PyArray_DATA(pts);
        parts[t].rad = (const float *)PyArray_DATA(rad);
        parts[t].idx = ix + 4 * (S * t / T);
        parts[t].S = S * (t + 1) / T - S * t / T;
        for (int k = 0; k < 3; ++k) { parts[t].lo[k] = ((float *)PyArray_DATA(lo))[k]; parts[t].hi[k] = ((float *)PyArray_DATA(hi))[k]; }
        parts[t].vmax = spd ? *(double *)PyArray_DATA(spd) : 0.0;  /* max is exact in any order */
        parts[t].speed = spd != NULL;
    }
    Py_BEGIN_ALLOW_THREADS
    pv_run_parts(pv_bounds_run, parts, sizeof(parts[0]), T);
    Py_END_ALLOW_THREADS
    for (int t = 0; t < T; ++t)
        for (int k = 0; k < 3; ++k) {
            float *l = (float *)PyArray_DATA(lo) + k, *h = (float *)PyArray_DATA(hi) + k;
            *l = pv_mn(*l, parts[t].lo[k]);
            *h = pv_mx(*h, parts[t].hi[k]);
        }
    for (int t = 0; spd && t < T; ++t)
        if (parts[t].vmax > *(double *)PyArray_DATA(spd)) *(double *)PyArray_DATA(spd) = parts[t].vmax;
    Py_RETURN_NONE;
}

/* ---- sharded voxelization (pyvox/voxelize_curves.py voxelize_shards) ------------------- */

/* The block rows (by0, by1, bz0, bz1) a span's Bezier-control box, grown by its radius and
 * one voxel, can meet, in float64 grid units (conservative: the kernels' block test grows
 * the float32 box by 1/8 voxel). */
static void pv_span_rows(const float *p, const float *rad, const npy_int32 *idx, npy_intp S, const double *org,
                         double h, double V, const npy_int64 *nb, npy_int16 *out)
{
    /* products by reciprocals, not quotients: the one-voxel margin dwarfs their rounding */
    const double ih = 1.0 / h, iV = 1.0 / V, sixth = 1.0 / 6.0;
    for (npy_intp s = 0; s < S; ++s) {
        const npy_int32 *ix = idx + 4 * s;
        double g = (double)pv_mx(rad[ix[1]], rad[ix[2]]) * ih + 1.0;
        for (int k = 0; k < 2; ++k) {
            int axis = k + 1;
            double q[4];
            for (int j = 0; j < 4; ++j) q[j] = ((double)p[3 * ix[j] + axis] - org[axis]) * ih;
            double b1 = q[1] + (q[2] - q[0]) * sixth, b2 = q[2] - (q[3] - q[1]) * sixth;
            double lo = fmin(fmin(q[1], q[2]), fmin(b1, b2)) - g, hi = fmax(fmax(q[1], q[2]), fmax(b1, b2)) + g;
            double top = (double)(nb[axis] - 1);
            double a = floor(lo * iV), b = floor(hi * iV);
            a = a < 0 ? 0 : (a > top ? top : a);
            b = b < 0 ? 0 : (b > top ? top : b);
            out[(2 * k) * S + s] = (npy_int16)a;
            out[(2 * k + 1) * S + s] = (npy_int16)b;
        }
    }
}

/* curve_span_rows(points (P,3) float32, radius (P,) float32, index (S,4) int32, origin (3,)
 * float64, h, V, nb (3,) int64, out (4, S) int16) */
PyObject *pv_curve_span_rows(PyObject *self, PyObject *args)
{
    PyArrayObject *pts, *rad, *idx, *org, *nb, *out;
    double h, V;
    (void)self;
    if (!PyArg_ParseTuple(args, "O!O!O!O!ddO!O!", &PyArray_Type, &pts, &PyArray_Type, &rad, &PyArray_Type, &idx,
                          &PyArray_Type, &org, &h, &V, &PyArray_Type, &nb, &PyArray_Type, &out))
        return NULL;
    if (PyArray_TYPE(pts) != NPY_FLOAT32 || PyArray_NDIM(pts) != 2 || PyArray_DIM(pts, 1) != 3 || !PyArray_IS_C_CONTIGUOUS(pts)
        || PyArray_TYPE(rad) != NPY_FLOAT32 || PyArray_SIZE(rad) != PyArray_DIM(pts, 0) || !PyArray_IS_C_CONTIGUOUS(rad)
        || PyArray_TYPE(idx) != NPY_INT32 || PyArray_NDIM(idx) != 2 || PyArray_DIM(idx, 1) != 4 || !PyArray_IS_C_CONTIGUOUS(idx)
        || PyArray_TYPE(org) != NPY_FLOAT64 || PyArray_SIZE(org) != 3 || !PyArray_IS_C_CONTIGUOUS(org)
        || PyArray_TYPE(nb) != NPY_INT64 || PyArray_SIZE(nb) != 3 || !PyArray_IS_C_CONTIGUOUS(nb)
        || PyArray_TYPE(out) != NPY_INT16 || PyArray_NDIM(out) != 2 || PyArray_DIM(out, 0) != 4
        || PyArray_DIM(out, 1) != PyArray_DIM(idx, 0) || !PyArray_IS_C_CONTIGUOUS(out) || !(h > 0) || !(V > 0)) {
        PyErr_SetString(PyExc_ValueError, "curve_span_rows: (P,3) float32 points, (P,) float32 radius, (S,4) int32 "
                                          "index, (3,) float64 origin, h > 0, V > 0, (3,) int64 nb, (4,S) int16 out");
        return NULL;
    }
    npy_intp P = PyArray_DIM(pts, 0), S = PyArray_DIM(idx, 0);
    const npy_int32 *ix = (const npy_int32 *)PyArray_DATA(idx);
    for (npy_intp i = 0; i < 4 * S; ++i)
        if (ix[i] < 0 || ix[i] >= P) {
            PyErr_SetString(PyExc_ValueError, "curve_span_rows: span index out of range");
            return NULL;
        }
    Py_BEGIN_ALLOW_THREADS
    pv_span_rows((const float *)PyArray_DATA(pts), (const float *)PyArray_DATA(rad), ix, S,
                 (const double *)PyArray_DATA(org), h, V, (const npy_int64 *)PyArray_DATA(nb), (npy_int16 *)PyArray_DATA(out));
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

/* The row intervals of span s (rows = by + NBY * bz): one per z row of blocks it meets
 * (two at most; a span over three or more z rows gets its whole interval). */
static int pv_row_intervals(const npy_int16 *rows, npy_intp S, npy_intp s, npy_int64 NBY, npy_int64 iv[4])
{
    npy_int64 by0 = rows[s], by1 = rows[S + s], bz0 = rows[2 * S + s], bz1 = rows[3 * S + s];
    if (bz1 - bz0 >= 2) { iv[0] = by0 + NBY * bz0; iv[1] = by1 + NBY * bz1; return 1; }
    iv[0] = by0 + NBY * bz0; iv[1] = by1 + NBY * bz0;
    if (bz1 == bz0) return 1;
    iv[2] = by0 + NBY * bz1; iv[3] = by1 + NBY * bz1;
    return 2;
}

/* curve_row_counts(rows (4,S) int16, NBY, counts (n_rows,) int64): counts[w] += spans that
 * meet row w. */
PyObject *pv_curve_row_counts(PyObject *self, PyObject *args)
{
    PyArrayObject *rows, *cnt;
    long long NBY;
    (void)self;
    if (!PyArg_ParseTuple(args, "O!LO!", &PyArray_Type, &rows, &NBY, &PyArray_Type, &cnt))
        return NULL;
    if (PyArray_TYPE(rows) != NPY_INT16 || PyArray_NDIM(rows) != 2 || PyArray_DIM(rows, 0) != 4 || !PyArray_IS_C_CONTIGUOUS(rows)
        || PyArray_TYPE(cnt) != NPY_INT64 || PyArray_NDIM(cnt) != 1 || !PyArray_IS_C_CONTIGUOUS(cnt) || NBY < 1
        || !PyArray_ISWRITEABLE(cnt)) {
        PyErr_SetString(PyExc_ValueError, "curve_row_counts: (4,S) int16 rows, NBY >= 1, (n_rows,) int64 counts");
        return NULL;
    }
    npy_intp S = PyArray_DIM(rows, 1), n = PyArray_DIM(cnt, 0);
    const npy_int16 *r = (const npy_int16 *)PyArray_DATA(rows);
    npy_int64 *c = (npy_int64 *)PyArray_DATA(cnt);
    npy_int64 *diff = (npy_int64 *)calloc((size_t)n + 1, sizeof(npy_int64));
    if (!diff) return PyErr_NoMemory();
    int bad = 0;
    Py_BEGIN_ALLOW_THREADS
    for (npy_intp s = 0; s < S && !bad; ++s) {
        npy_int64 iv[4];
        int k = pv_row_intervals(r, S, s, NBY, iv);
        for (int j = 0; j < k; ++j) {
            if (iv[2 * j] < 0 || iv[2 * j + 1] >= n || iv[2 * j] > iv[2 * j + 1]) { bad = 1; break; }
            diff[iv[2 * j]] += 1;
            diff[iv[2 * j + 1] + 1] -= 1;
        }
    }
    npy_int64 acc = 0;
    for (npy_intp w = 0; w < n; ++w) { acc += diff[w]; c[w] += acc; }
    Py_END_ALLOW_THREADS
    free(diff);
    if (bad) {
        PyErr_SetString(PyExc_ValueError, "curve_row_counts: a span's rows lie outside 0..n_rows-1");
        return NULL;
    }
    Py_RETURN_NONE;
}

static npy_intp pv_shard_of(const npy_int64 *starts, npy_intp K, npy_int64 w)
{   /* the shard k with starts[k] <= w < starts[k + 1] */
    npy_intp lo = 0, hi = K - 1;
    while (lo < hi) {
        npy_intp mid = (lo + hi + 1) / 2;
        if (starts[mid] <= w) lo = mid; else hi = mid - 1;
    }
    return lo;
}

/* curve_shard_lists(rows (4,S) int16, NBY, starts (K+1,) int64) -> (offsets (K+1,) int64,
 * spans (n,) int32): the spans of shard k, ascending, are spans[offsets[k]:offsets[k+1]]; a
 * span is in every shard whose rows [starts[k], starts[k+1]) meet one of its intervals. */
PyObject *pv_curve_shard_lists(PyObject *self, PyObject *args)
{
    PyArrayObject *rows, *st;
    long long NBY;
    (void)self;
    if (!PyArg_ParseTuple(args, "O!LO!", &PyArray_Type, &rows, &NBY, &PyArray_Type, &st))
        return NULL;
    if (PyArray_TYPE(rows) != NPY_INT16 || PyArray_NDIM(rows) != 2 || PyArray_DIM(rows, 0) != 4 || !PyArray_IS_C_CONTIGUOUS(rows)
        || PyArray_TYPE(st) != NPY_INT64 || PyArray_NDIM(st) != 1 || PyArray_DIM(st, 0) < 2 || !PyArray_IS_C_CONTIGUOUS(st)
        || NBY < 1 || PyArray_DIM(rows, 1) >= ((npy_intp)1 << 31)) {
        PyErr_SetString(PyExc_ValueError, "curve_shard_lists: (4,S) int16 rows (S < 2^31), NBY >= 1, (K+1,) int64 starts");
        return NULL;
    }
    npy_intp S = PyArray_DIM(rows, 1), K = PyArray_DIM(st, 0) - 1;
    const npy_int16 *r = (const npy_int16 *)PyArray_DATA(rows);
    const npy_int64 *starts = (const npy_int64 *)PyArray_DATA(st);
    npy_intp dk = K + 1;
    PyArrayObject *off = (PyArrayObject *)PyArray_ZEROS(1, &dk, NPY_INT64, 0);
    if (!off) return NULL;
    npy_int64 *o = (npy_int64 *)PyArray_DATA(off);
    /* pass 1: spans a shard; pass 2: fill */
    for (int pass = 0; pass < 2; ++pass) {
        npy_int32 *out = NULL;
        npy_int64 *cur = NULL;
        PyArrayObject *lst = NULL;
        if (pass == 1) {
            for (npy_intp k = 0; k < K; ++k) o[k + 1] += o[k];
            npy_intp n = (npy_intp)o[K];
            lst = (PyArrayObject *)PyArray_SimpleNew(1, &n, NPY_INT32);
            cur = (npy_int64 *)malloc(sizeof(npy_int64) * (size_t)K);
            if (!lst || !cur) {
                int no_mem = lst != NULL;  /* else PyArray_SimpleNew has set the error */
                Py_XDECREF(lst);
                free(cur);
                Py_DECREF(off);
                return no_mem ? PyErr_NoMemory() : NULL;
            }
            out = (npy_int32 *)PyArray_DATA(lst);
            for (npy_intp k = 0; k < K; ++k) cur[k] = o[k];
        }
        Py_BEGIN_ALLOW_THREADS
        for (npy_intp s = 0; s < S; ++s) {
            npy_int64 iv[4];
            int n_iv = pv_row_intervals(r, S, s, NBY, iv);
            npy_intp done = -1;  /* shards up to here already hold s */
            for (int j = 0; j < n_iv; ++j) {
                npy_int64 a = iv[2 * j], b = iv[2 * j + 1];
                if (b < starts[0] || a >= starts[K]) continue;
                npy_intp k0 = pv_shard_of(starts, K, a < starts[0] ? starts[0] : a);
                npy_intp k1 = pv_shard_of(starts, K, b >= starts[K] ? starts[K] - 1 : b);
                if (k0 <= done) k0 = done + 1;
                for (npy_intp k = k0; k <= k1; ++k) {
                    if (pass == 0) o[k + 1] += 1; else out[cur[k]++] = (npy_int32)s;
                }
                if (k1 > done) done = k1;
            }
        }
        Py_END_ALLOW_THREADS
        if (pass == 1) {
            free(cur);
            PyObject *res = Py_BuildValue("(NN)", off, lst);
            return res;
        }
    }
    return NULL;
}

/* curve_subset_points(index (S,4) int32, spans (n,) int32, remap (P,) int32 all -1, local
 * (n,4) int32, pid (>= min(P, 4n),) int32[, chunk]) -> count: pid[:count] are the points the
 * spans use (first-use order), local their rows renumbered; remap is left all -1 again. With
 * chunk > 1 the unit is a chunk of that many points (remap and pid over chunks p / chunk):
 * the spans' chunks whole, each point keeping its place p % chunk in its chunk (a shard's
 * points then form the chunks of the whole scene, and the kernels' origin cells with them). */
PyObject *pv_curve_subset_points(PyObject *self, PyObject *args)
{
    PyArrayObject *idx, *sp, *rm, *loc, *pid;
    int chunk = 1;
    (void)self;
    if (!PyArg_ParseTuple(args, "O!O!O!O!O!|i", &PyArray_Type, &idx, &PyArray_Type, &sp, &PyArray_Type, &rm,
                          &PyArray_Type, &loc, &PyArray_Type, &pid, &chunk))
        return NULL;
    if (chunk < 1) { PyErr_SetString(PyExc_ValueError, "curve_subset_points: chunk >= 1"); return NULL; }
    if (PyArray_TYPE(idx) != NPY_INT32 || PyArray_NDIM(idx) != 2 || PyArray_DIM(idx, 1) != 4 || !PyArray_IS_C_CONTIGUOUS(idx)
        || PyArray_TYPE(sp) != NPY_INT32 || PyArray_NDIM(sp) != 1 || !PyArray_IS_C_CONTIGUOUS(sp)
        || PyArray_TYPE(rm) != NPY_INT32 || PyArray_NDIM(rm) != 1 || !PyArray_IS_C_CONTIGUOUS(rm)
        || PyArray_TYPE(loc) != NPY_INT32 || PyArray_NDIM(loc) != 2 || PyArray_DIM(loc, 1) != 4
        || PyArray_DIM(loc, 0) != PyArray_DIM(sp, 0) || !PyArray_IS_C_CONTIGUOUS(loc)
        || PyArray_TYPE(pid) != NPY_INT32 || PyArray_NDIM(pid) != 1 || !PyArray_IS_C_CONTIGUOUS(pid)
        || !PyArray_ISWRITEABLE(rm) || !PyArray_ISWRITEABLE(loc) || !PyArray_ISWRITEABLE(pid)) {
        PyErr_SetString(PyExc_ValueError, "curve_subset_points: (S,4) int32 index, (n,) int32 spans, (P,) int32 remap, "
                                          "(n,4) int32 local, int32 pid (remap, local and pid writable)");
        return NULL;
    }
    npy_intp S = PyArray_DIM(idx, 0), n = PyArray_DIM(sp, 0), P = PyArray_DIM(rm, 0), cap = PyArray_DIM(pid, 0);
    const npy_int32 *ix = (const npy_int32 *)PyArray_DATA(idx), *s = (const npy_int32 *)PyArray_DATA(sp);
    npy_int32 *remap = (npy_int32 *)PyArray_DATA(rm), *l = (npy_int32 *)PyArray_DATA(loc), *pd = (npy_int32 *)PyArray_DATA(pid);
    for (npy_intp i = 0; i < n; ++i)
        if (s[i] < 0 || s[i] >= S) { PyErr_SetString(PyExc_ValueError, "curve_subset_points: span out of range"); return NULL; }
    npy_intp count = 0;
    int bad = 0;
    Py_BEGIN_ALLOW_THREADS
    for (npy_intp i = 0; i < n && !bad; ++i)
        for (int j = 0; j < 4; ++j) {
            npy_int32 q = ix[4 * (npy_intp)s[i] + j];
            if (q < 0) { bad = 1; break; }
            npy_int32 p = q / chunk;
            if (p >= P) { bad = 1; break; }
            if (remap[p] < 0) {
                if (count >= cap) { bad = 2; break; }
                remap[p] = (npy_int32)count;
                pd[count++] = p;
            }
            l[4 * i + j] = remap[p] * chunk + q % chunk;
        }
    for (npy_intp i = 0; i < count; ++i) remap[pd[i]] = -1;
    Py_END_ALLOW_THREADS
    if (bad) {
        PyErr_SetString(PyExc_ValueError, bad == 1 ? "curve_subset_points: point index out of range" : "curve_subset_points: pid too short");
        return NULL;
    }
    return PyLong_FromSsize_t(count);
}

/* ---- the span table and the grid coordinates (pyvox/curves.py _segment_table,
 * pyvox/voxelize_curves.py CurveNodes.prepare): the numpy forms' results, in one pass a
 * part on threads of their own (flat fabric, 8.4 M spans: 0.22 + 0.42 s in numpy) ---------- */

typedef struct {
    const npy_int64 *counts, *offsets;
    const npy_bool *closed;
    int phantom;
    npy_intp c0, c1;   /* curves of this part */
    npy_int64 row0;    /* its first span */
    npy_int32 *index, *curve;
} pv_segtab_part;

static npy_int64 pv_seg_count(npy_int64 n, npy_bool closed, int phantom)
{
    return closed ? n : n - (phantom ? 3 : 1);
}

static void *pv_segtab_run(void *arg)
{
    pv_segtab_part *p = (pv_segtab_part *)arg;
    npy_int64 r = p->row0;
    for (npy_intp c = p->c0; c < p->c1; ++c) {
        npy_int64 n = p->counts[c], f = p->offsets[c], ns = pv_seg_count(n, p->closed[c], p->phantom);
        for (npy_int64 k = 0; k < ns; ++k, ++r) {
            npy_int32 *ix = p->index + 4 * r;
            if (p->closed[c]) {        /* indices wrap */
                for (int j = 0; j < 4; ++j) ix[j] = (npy_int32)(f + (k + n - 1 + j) % n);
            } else if (p->phantom) {   /* the end points are control points only */
                for (int j = 0; j < 4; ++j) ix[j] = (npy_int32)(f + k + j);
            } else {                   /* duplicated end points */
                npy_int64 i = f + k;
                ix[0] = (npy_int32)(k == 0 ? i : i - 1);
                ix[1] = (npy_int32)i;
                ix[2] = (npy_int32)(i + 1);
                ix[3] = (npy_int32)(k + 2 == n ? i + 1 : i + 2);
            }
            if (p->curve) p->curve[r] = (npy_int32)c;
        }
    }
    return NULL;
}

/* curve_segment_table(counts (C,) int64, offsets (C+1,) int64, closed (C,) bool, phantom,
 * index (S,4) int32, curve (S,) int32 or None[, threads]): every span's four control
 * indices and its curve; S must be the curves' span count (pyvox/curves.py validates the
 * counts: >= 2 points, >= 3 closed, >= 4 open with phantom ends). */
PyObject *pv_curve_segment_table(PyObject *self, PyObject *args)
{
    PyArrayObject *ca, *oa, *cl, *ia;
    PyObject *cur_o;
    int phantom, threads = 1;
    (void)self;
    if (!PyArg_ParseTuple(args, "O!O!O!pO!O|i", &PyArray_Type, &ca, &PyArray_Type, &oa, &PyArray_Type, &cl, &phantom,
                          &PyArray_Type, &ia, &cur_o, &threads))
        return NULL;
    PyArrayObject *cu = cur_o == Py_None ? NULL : (PyArrayObject *)cur_o;
    npy_intp C = PyArray_SIZE(ca);
    if (PyArray_TYPE(ca) != NPY_INT64 || PyArray_NDIM(ca) != 1 || !PyArray_IS_C_CONTIGUOUS(ca)
        || PyArray_TYPE(oa) != NPY_INT64 || PyArray_NDIM(oa) != 1 || PyArray_DIM(oa, 0) != C + 1 || !PyArray_IS_C_CONTIGUOUS(oa)
        || PyArray_TYPE(cl) != NPY_BOOL || PyArray_NDIM(cl) != 1 || PyArray_DIM(cl, 0) != C || !PyArray_IS_C_CONTIGUOUS(cl)
        || PyArray_TYPE(ia) != NPY_INT32 || PyArray_NDIM(ia) != 2 || PyArray_DIM(ia, 1) != 4 || !PyArray_IS_C_CONTIGUOUS(ia)
        || (cu && (!PyArray_Check(cur_o) || PyArray_TYPE(cu) != NPY_INT32 || PyArray_NDIM(cu) != 1
                   || PyArray_DIM(cu, 0) != PyArray_DIM(ia, 0) || !PyArray_IS_C_CONTIGUOUS(cu) || !PyArray_ISWRITEABLE(cu)))
        || !PyArray_ISWRITEABLE(ia)) {
        PyErr_SetString(PyExc_ValueError, "curve_segment_table: (C,) int64 counts, (C+1,) int64 offsets, (C,) bool closed, "
                                          "phantom, (S,4) int32 index, (S,) int32 curve or None");
        return NULL;
    }
    const npy_int64 *counts = (const npy_int64 *)PyArray_DATA(ca), *offsets = (const npy_int64 *)PyArray_DATA(oa);
    const npy_bool *closed = (const npy_bool *)PyArray_DATA(cl);
    npy_int64 S = 0;
    for (npy_intp c = 0; c < C; ++c) {
        npy_int64 need = closed[c] ? 3 : (phantom ? 4 : 2);
        if (counts[c] < need || offsets[c + 1] - offsets[c] != counts[c] || offsets[c] < 0 || offsets[c + 1] > 0x7fffffff) {
            PyErr_Format(PyExc_ValueError, "curve_segment_table: curve %zd has %lld points at offset %lld (needs >= %lld)",
                         (Py_ssize_t)c, (long long)counts[c], (long long)offsets[c], (long long)need);
            return NULL;
        }
        S += pv_seg_count(counts[c], closed[c], phantom);
    }
    if (S != PyArray_DIM(ia, 0)) {
        PyErr_Format(PyExc_ValueError, "curve_segment_table: the curves have %lld spans, index has %zd rows",
                     (long long)S, (Py_ssize_t)PyArray_DIM(ia, 0));
        return NULL;
    }
    int T = (S < 65536 || threads < 1) ? 1 : (threads > 64 ? 64 : threads);
    pv_segtab_part parts[64];
    npy_int64 row = 0;
    npy_intp c = 0;
    for (int t = 0; t < T; ++t) {  /* parts of about S / T spans */
        parts[t].counts = counts; parts[t].offsets = offsets; parts[t].closed = closed; parts[t].phantom = phantom;
        parts[t].index = (npy_int32 *)PyArray_DATA(ia);
        parts[t].curve = cu ? (npy_int32 *)PyArray_DATA(cu) : NULL;
        parts[t].c0 = c;
        parts[t].row0 = row;
        npy_int64 goal = S * (t + 1) / T;
        while (c < C && (row < goal || t == T - 1)) { row += pv_seg_count(counts[c], closed[c], phantom); ++c; }
        parts[t].c1 = c;
    }
    Py_BEGIN_ALLOW_THREADS
    pv_run_parts(pv_segtab_run, parts, sizeof(parts[0]), T);
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

typedef struct {
    const float *p, *r;
    double o[3], h;
    float *cp, *rad;
    npy_int32 *corg;  /* NULL: absolute grid coordinates */
    int V;
    npy_intp i0, i1;
} pv_grid_part;

/* Control points in chunks of PV_CP_CHUNK (clkernels/include/pv/curve.h), each stored from
 * its chunk's origin cell: V floor(min g / V) over the chunk's points g = (p - origin) / h. */
#define PV_CP_CHUNK 8

static void *pv_grid_run(void *arg)
{
    pv_grid_part *q = (pv_grid_part *)arg;
    const double h = q->h;
    for (npy_intp a = q->i0; a < q->i1; a += PV_CP_CHUNK) {
        npy_intp b = a + PV_CP_CHUNK < q->i1 ? a + PV_CP_CHUNK : q->i1;
        double O[3] = {0.0, 0.0, 0.0};
        if (q->corg) {
            double mn[3] = {INFINITY, INFINITY, INFINITY};
            for (npy_intp i = a; i < b; ++i)
                for (int k = 0; k < 3; ++k) {
                    double g = ((double)q->p[3 * i + k] - q->o[k]) / h;
                    mn[k] = g < mn[k] ? g : mn[k];
                }
            for (int k = 0; k < 3; ++k) {
                O[k] = (double)q->V * floor(mn[k] / (double)q->V);
                q->corg[3 * (a / PV_CP_CHUNK) + k] = (npy_int32)O[k];
            }
        }
        for (npy_intp i = a; i < b; ++i) {
            for (int k = 0; k < 3; ++k) q->cp[3 * i + k] = (float)(((double)q->p[3 * i + k] - q->o[k]) / h - O[k]);
            q->rad[i] = (float)((double)q->r[i] / h);
        }
    }
    return NULL;
}

/* curve_to_grid(points (P,3) float32, radius (P,) float32, origin (3,) float64, h, cp (P,3)
 * float32, rad (P,) float32[, threads[, V, corg (ceil(P / 8), 3) int32]]):
 * cp = float32((p - origin) / h), rad = float32(r / h), in float64 (the numpy forms in
 * pyvox/voxelize_curves.py to_grid32); with V, each chunk of 8 points from its origin cell
 * (to_grid_cells): cp = float32((p - origin) / h - O), O = corg[chunk] = V floor(min / V). */
PyObject *pv_curve_to_grid(PyObject *self, PyObject *args)
{
    PyArrayObject *pa, *ra, *oa, *cpa, *rda, *ca = NULL;
    double h;
    int threads = 1, V = 0;
    (void)self;
    if (!PyArg_ParseTuple(args, "O!O!O!dO!O!|iiO!", &PyArray_Type, &pa, &PyArray_Type, &ra, &PyArray_Type, &oa, &h,
                          &PyArray_Type, &cpa, &PyArray_Type, &rda, &threads, &V, &PyArray_Type, &ca))
        return NULL;
    npy_intp P = PyArray_NDIM(pa) == 2 ? PyArray_DIM(pa, 0) : -1;
    if (P < 0 || PyArray_TYPE(pa) != NPY_FLOAT32 || PyArray_DIM(pa, 1) != 3 || !PyArray_IS_C_CONTIGUOUS(pa)
        || PyArray_TYPE(ra) != NPY_FLOAT32 || PyArray_SIZE(ra) != P || !PyArray_IS_C_CONTIGUOUS(ra)
        || PyArray_TYPE(oa) != NPY_FLOAT64 || PyArray_SIZE(oa) != 3 || !PyArray_IS_C_CONTIGUOUS(oa)
        || PyArray_TYPE(cpa) != NPY_FLOAT32 || PyArray_NDIM(cpa) != 2 || PyArray_DIM(cpa, 0) != P
        || PyArray_DIM(cpa, 1) != 3 || !PyArray_IS_C_CONTIGUOUS(cpa)
        || PyArray_TYPE(rda) != NPY_FLOAT32 || PyArray_SIZE(rda) != P || !PyArray_IS_C_CONTIGUOUS(rda) || !(h > 0)
        || !PyArray_ISWRITEABLE(cpa) || !PyArray_ISWRITEABLE(rda)
        || (ca && (V < 1 || PyArray_TYPE(ca) != NPY_INT32 || PyArray_SIZE(ca) != 3 * ((P + PV_CP_CHUNK - 1) / PV_CP_CHUNK)
                   || !PyArray_IS_C_CONTIGUOUS(ca) || !PyArray_ISWRITEABLE(ca)))) {
        PyErr_SetString(PyExc_ValueError, "curve_to_grid: (P,3) float32 points, (P,) float32 radius, (3,) float64 origin, "
                                          "h > 0, (P,3) float32 cp, (P,) float32 rad, contiguous; with corg, V >= 1 "
                                          "and (ceil(P / 8), 3) int32");
        return NULL;
    }
    int T = (P < 65536 || threads < 1) ? 1 : (threads > 64 ? 64 : threads);
    pv_grid_part parts[64];
    const double *o = (const double *)PyArray_DATA(oa);
    npy_intp nch = (P + PV_CP_CHUNK - 1) / PV_CP_CHUNK;
    for (int t = 0; t < T; ++t) {
        parts[t].p = (const float *)PyArray_DATA(pa);
        parts[t].r = (const float *)PyArray_DATA(ra);
        for (int k = 0; k < 3; ++k) parts[t].o[k] = o[k];
        parts[t].h = h;
        parts[t].cp = (float *)PyArray_DATA(cpa);
        parts[t].rad = (float *)PyArray_DATA(rda);
        parts[t].corg = ca ? (npy_int32 *)PyArray_DATA(ca) : NULL;
        parts[t].V = V;
        parts[t].i0 = PV_CP_CHUNK * (nch * t / T);  /* whole chunks a thread */
        parts[t].i1 = t == T - 1 ? P : PV_CP_CHUNK * (nch * (t + 1) / T);
    }
    Py_BEGIN_ALLOW_THREADS
    pv_run_parts(pv_grid_run, parts, sizeof(parts[0]), T);
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

/* ---- rotation-minimising frames (pyvox/curves.py parallel_transport) ------------------- */

/* a unit vector perpendicular to unit t: the axis least aligned with t (the first of equals,
 * np.argmin), projected and normalised */
PV_NO_CONTRACT static void pv_perp(const double *t, double *n)
{
    int k = 0;
    for (int j = 1; j < 3; ++j)
        if (fabs(t[j]) < fabs(t[k])) k = j;
    double a[3] = {0.0, 0.0, 0.0};
    a[k] = 1.0;
    double d = a[0] * t[0] + a[1] * t[1] + a[2] * t[2];
    for (int j = 0; j < 3; ++j) n[j] = a[j] - d * t[j];
    double l = sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
    if (l < 1e-12) { n[0] = 1.0; n[1] = 0.0; n[2] = 0.0; return; }
    for (int j = 0; j < 3; ++j) n[j] /= l;
}

PV_NO_CONTRACT static inline double pv_dot(const double *a, const double *b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

/* carry normal n0 from (x0, t0) to (x1, t1) by two reflections (Wang et al. 2008), then
 * re-orthonormalise: curves.py _transport, step for step */
PV_NO_CONTRACT static void pv_transport(const double *x0, const double *x1, const double *t0, const double *t1, const double *n0,
                         double *n1)
{
    double v1[3], nl[3], tl[3], v2[3];
    for (int j = 0; j < 3; ++j) v1[j] = x1[j] - x0[j];
    double c1 = pv_dot(v1, v1), s1 = c1 > 0 ? 2.0 / c1 : 0.0;
    double a = s1 * pv_dot(v1, n0), b = s1 * pv_dot(v1, t0);
    for (int j = 0; j < 3; ++j) { nl[j] = n0[j] - a * v1[j]; tl[j] = t0[j] - b * v1[j]; }
    for (int j = 0; j < 3; ++j) v2[j] = t1[j] - tl[j];
    double c2 = pv_dot(v2, v2), s2 = c2 > 0 ? 2.0 / c2 : 0.0;
    double e = s2 * pv_dot(v2, nl);
    for (int j = 0; j < 3; ++j) n1[j] = nl[j] - e * v2[j];
    double f = pv_dot(n1, t1);
    for (int j = 0; j < 3; ++j) n1[j] -= f * t1[j];
    double l = sqrt(pv_dot(n1, n1));
    if (l < 1e-12) { pv_perp(t1, n1); return; }
    for (int j = 0; j < 3; ++j) n1[j] /= l;
}

typedef struct {
    const double *p, *t;
    const npy_int64 *counts, *offsets;
    double *n;
    npy_intp c0, c1;
} pv_transport_part;

static void *pv_transport_run(void *arg)
{
    pv_transport_part *q = (pv_transport_part *)arg;
    for (npy_intp c = q->c0; c < q->c1; ++c) {
        npy_int64 s = q->offsets[c], n = q->counts[c];
        if (n < 1) continue;
        pv_perp(q->t + 3 * s, q->n + 3 * s);
        for (npy_int64 i = s + 1; i < s + n; ++i)
            pv_transport(q->p + 3 * (i - 1), q->p + 3 * i, q->t + 3 * (i - 1), q->t + 3 * i, q->n + 3 * (i - 1),
                         q->n + 3 * i);
    }
    return NULL;
}

/* curve_transport(points (P,3) float64, tangents (P,3) float64, counts (C,) int64, offsets
 * (C+1,) int64, normals (P,3) float64 out[, threads]): each curve's first normal
 * perpendicular to its tangent, then carried along it point by point (sequential within a
 * curve, curves on threads). */
PyObject *pv_curve_transport(PyObject *self, PyObject *args)
{
    PyArrayObject *pts, *tan, *cnt, *off, *nrm;
    int threads = 1;
    (void)self;
    if (!PyArg_ParseTuple(args, "O!O!O!O!O!|i", &PyArray_Type, &pts, &PyArray_Type, &tan, &PyArray_Type, &cnt,
                          &PyArray_Type, &off, &PyArray_Type, &nrm, &threads))
        return NULL;
    npy_intp P = PyArray_NDIM(pts) == 2 ? PyArray_DIM(pts, 0) : -1, C = PyArray_SIZE(cnt);
    int ok = P >= 0 && PyArray_DIM(pts, 1) == 3;
    PyArrayObject *f64[3] = {pts, tan, nrm};
    for (int k = 0; k < 3 && ok; ++k)
        ok = PyArray_TYPE(f64[k]) == NPY_FLOAT64 && PyArray_IS_C_CONTIGUOUS(f64[k]) && PyArray_SIZE(f64[k]) == 3 * P;
    ok = ok && PyArray_ISWRITEABLE(nrm) && PyArray_TYPE(cnt) == NPY_INT64 && PyArray_TYPE(off) == NPY_INT64
         && PyArray_IS_C_CONTIGUOUS(cnt) && PyArray_IS_C_CONTIGUOUS(off) && PyArray_SIZE(off) == C + 1;
    if (!ok) {
        PyErr_SetString(PyExc_ValueError, "curve_transport: (P,3) float64 points, tangents and writable normals, "
                                          "(C,) int64 counts and (C+1,) int64 offsets, contiguous");
        return NULL;
    }
    const npy_int64 *c = PyArray_DATA(cnt), *o = PyArray_DATA(off);
    for (npy_intp i = 0; i < C; ++i)  /* back to back, so that threads write disjoint ranges */
        if (c[i] < 0 || o[i] < 0 || o[i] + c[i] > P || o[i + 1] != o[i] + c[i]) {
            PyErr_SetString(PyExc_ValueError, "curve_transport: the curves' points must lie back to back in the point "
                                              "array (offsets[i + 1] = offsets[i] + counts[i])");
            return NULL;
        }
    int T = (P < 65536 || threads < 1) ? 1 : (threads > 64 ? 64 : threads);
    if (T > C) T = C > 0 ? (int)C : 1;
    pv_transport_part parts[64];
    for (int t = 0; t < T; ++t) {
        parts[t].p = PyArray_DATA(pts); parts[t].t = PyArray_DATA(tan);
        parts[t].counts = c; parts[t].offsets = o; parts[t].n = PyArray_DATA(nrm);
        parts[t].c0 = C * t / T; parts[t].c1 = C * (t + 1) / T;
    }
    Py_BEGIN_ALLOW_THREADS
    pv_run_parts(pv_transport_run, parts, sizeof(parts[0]), T);
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

/* ---- zero-length spans (pyvox/voxelize_curves.py _span_table) --------------------------- */

typedef struct {
    const float *p;
    const npy_int32 *idx;
    npy_int32 *out;
    npy_intp s0, s1, n;
} pv_zero_part;

/* a span is of zero length where its four control points are the same stored floats (the
 * Catmull-Rom cubic is then that point); written as four times p1, its kernels' floats are
 * equal too, whatever origin cells the points' chunks have (across two chunks, the cells'
 * difference added in float32 had left a speed bound of rounding noise, and samples) */
static void *pv_zero_run(void *arg)
{
    pv_zero_part *q = (pv_zero_part *)arg;
    for (npy_intp s = q->s0; s < q->s1; ++s) {
        const npy_int32 *ix = q->idx + 4 * s;
        const float *a = q->p + 3 * (npy_intp)ix[1];
        int same = 1;
        for (int k = 0; k < 4 && same; ++k) {
            const float *b = q->p + 3 * (npy_intp)ix[k];
            same = a[0] == b[0] && a[1] == b[1] && a[2] == b[2];
        }
        if (!same || (ix[0] == ix[1] && ix[2] == ix[1] && ix[3] == ix[1])) continue;
        q->n++;
        if (q->out)
            for (int k = 0; k < 4; ++k) q->out[4 * s + k] = ix[1];
    }
    return NULL;
}

/* curve_zero_spans(points (P,3) float32, index (S,4) int32, out (S,4) int32 or None[, threads])
 * -> the number of zero-length spans not yet written as four times p1; with out (a copy of
 * index), those rows rewritten so. */
PyObject *pv_curve_zero_spans(PyObject *self, PyObject *args)
{
    PyArrayObject *pts, *idx;
    PyObject *out_o;
    int threads = 1;
    (void)self;
    if (!PyArg_ParseTuple(args, "O!O!O|i", &PyArray_Type, &pts, &PyArray_Type, &idx, &out_o, &threads))
        return NULL;
    PyArrayObject *out = out_o == Py_None ? NULL : (PyArrayObject *)out_o;
    if (PyArray_TYPE(pts) != NPY_FLOAT32 || PyArray_NDIM(pts) != 2 || PyArray_DIM(pts, 1) != 3
        || !PyArray_IS_C_CONTIGUOUS(pts) || PyArray_TYPE(idx) != NPY_INT32 || PyArray_NDIM(idx) != 2
        || PyArray_DIM(idx, 1) != 4 || !PyArray_IS_C_CONTIGUOUS(idx)
        || (out && (!PyArray_Check(out_o) || PyArray_TYPE(out) != NPY_INT32 || PyArray_SIZE(out) != PyArray_SIZE(idx)
                    || !PyArray_IS_C_CONTIGUOUS(out) || !PyArray_ISWRITEABLE(out)))) {
        PyErr_SetString(PyExc_ValueError, "curve_zero_spans: (P,3) float32 points, (S,4) int32 index, "
                                          "(S,4) writable int32 out or None, contiguous");
        return NULL;
    }
    npy_intp P = PyArray_DIM(pts, 0), S = PyArray_DIM(idx, 0);
    const npy_int32 *ix = PyArray_DATA(idx);
    for (npy_intp i = 0; i < 4 * S; ++i)
        if (ix[i] < 0 || ix[i] >= P) {
            PyErr_SetString(PyExc_ValueError, "curve_zero_spans: span index out of range");
            return NULL;
        }
    int T = (S < 65536 || threads < 1) ? 1 : (threads > 64 ? 64 : threads);
    pv_zero_part parts[64];
    for (int t = 0; t < T; ++t) {
        parts[t].p = PyArray_DATA(pts); parts[t].idx = ix; parts[t].out = out ? PyArray_DATA(out) : NULL;
        parts[t].s0 = S * t / T; parts[t].s1 = S * (t + 1) / T; parts[t].n = 0;
    }
    Py_BEGIN_ALLOW_THREADS
    pv_run_parts(pv_zero_run, parts, sizeof(parts[0]), T);
    Py_END_ALLOW_THREADS
    npy_intp n = 0;
    for (int t = 0; t < T; ++t) n += parts[t].n;
    return PyLong_FromSsize_t(n);
}
