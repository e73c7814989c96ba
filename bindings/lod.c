/* lod.c: Python entries of the LoD builder: lod_level (one level, threaded) and
 * lod_distance (the lobe distances, for tests), lod_sample (the NDF samplers, for tests
 * and benchmarks).
 *
 * pyvox/lod.py validates the user's input, groups children by parent and allocates the
 * outputs; this file checks what memory safety needs, releases the GIL and runs
 * pv_lod_voxel over parents [p0, p1) on pthreads. Every voxel depends only on its own
 * children and counter-based streams, so any thread count or chunking gives the same bits.
 */
#include "ext.h" /* Python.h first: it defines _POSIX_C_SOURCE, which pthread.h needs */
#include <pthread.h>
#include <stdlib.h>
#include "lod_voxel.h"

#define PV_LOD_MAX_LOBES 64 /* pv_lod_voxel's stack arrays: 8 K_in and K must fit */
#define PV_LOD_CHUNK 16     /* parents a thread takes at a time */

typedef struct {
    const pv_lod_params *P;
    const pv_lod_input *in;
    const pv_lod_output *out;
    int64_t next, end;
    pthread_mutex_t lock;
    int failed;
} pv_lod_job;

static void *worker(void *arg)
{
    pv_lod_job *job = (pv_lod_job *)arg;
    pv_lod_scratch *s = pv_lod_scratch_new(job->P);
    if (!s) {
        pthread_mutex_lock(&job->lock);
        job->failed = 1;
        pthread_mutex_unlock(&job->lock);
        return NULL;
    }
    for (;;) {
        pthread_mutex_lock(&job->lock);
        int64_t b = job->next, e = b + PV_LOD_CHUNK;
        if (e > job->end) e = job->end;
        job->next = e;
        int stop = job->failed;
        pthread_mutex_unlock(&job->lock);
        if (b >= e || stop) break;
        for (int64_t p = b; p < e; ++p) pv_lod_voxel(job->P, job->in, job->out, p, s);
    }
    pv_lod_scratch_free(s);
    return NULL;
}

/* Run the job on `threads` threads (the caller's thread is one of them). */
static int run_job(pv_lod_job *job, int threads)
{
    int64_t work = (job->end - job->next + PV_LOD_CHUNK - 1) / PV_LOD_CHUNK;
    if (threads > work) threads = (int)(work > 0 ? work : 1);
    pthread_t *tid = (pthread_t *)malloc(sizeof(pthread_t) * (threads > 1 ? threads - 1 : 1));
    if (!tid) return -1;
    int started = 0;
    for (int t = 1; t < threads; ++t) {
        if (pthread_create(&tid[started], NULL, worker, job) != 0) break;
        ++started;
    }
    worker(job);
    for (int t = 0; t < started; ++t) pthread_join(tid[t], NULL);
    free(tid);
    return job->failed ? -1 : 0;
}

/* An output array: exactly `type`, C-contiguous, writeable, `size` elements. */
static int out_ok(PyObject *o, int type, npy_intp size, const char *name)
{
    if (!PyArray_Check(o) || PyArray_TYPE((PyArrayObject *)o) != type ||
        !PyArray_IS_C_CONTIGUOUS((PyArrayObject *)o) || !PyArray_ISWRITEABLE((PyArrayObject *)o) ||
        PyArray_SIZE((PyArrayObject *)o) != size) {
        PyErr_Format(PyExc_ValueError, "lod_level: output %s must be a writeable contiguous array "
                     "of %zd elements of the right dtype", name, (Py_ssize_t)size);
        return 0;
    }
    return 1;
}

#define NIN 10
PyObject *pv_lod_level(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *ins, *outs;
    long long p0, p1;
    pv_lod_params P;
    int threads;
    if (!PyArg_ParseTuple(args, "O!O!LLiiiiiifIIi", &PyTuple_Type, &ins, &PyTuple_Type, &outs, &p0, &p1,
                          &P.method, &P.distance, &P.density, &P.K, &P.N, &P.B, &P.tolerance,
                          &P.seed, &P.level, &threads))
        return NULL;
    if (PyTuple_GET_SIZE(ins) != NIN || PyTuple_GET_SIZE(outs) != 6) {
        PyErr_SetString(PyExc_TypeError, "lod_level: 10 input and 6 output arrays");
        return NULL;
    }
    static const int types[NIN] = {NPY_FLOAT32, NPY_FLOAT32, NPY_FLOAT64, NPY_FLOAT32, NPY_FLOAT32,
                                   NPY_UINT32, NPY_UINT8, NPY_INT64, NPY_INT64, NPY_UINT64};
    PyArrayObject *a[NIN] = {NULL};
    PyObject *result = NULL;
    for (int i = 0; i < NIN; ++i) {
        a[i] = pv_array(PyTuple_GET_ITEM(ins, i), types[i]);
        if (!a[i]) goto done;
    }
    if (PyArray_NDIM(a[0]) != 3 || PyArray_DIM(a[0], 2) != 6) {
        PyErr_SetString(PyExc_ValueError, "lod_level: lobes must be (n, K_in, 6)");
        goto done;
    }
    npy_intp n = PyArray_DIM(a[0], 0), m = PyArray_SIZE(a[8]) - 1;
    P.K_in = (int)PyArray_DIM(a[0], 1);
    const npy_intp want[NIN] = {n * P.K_in * 6, n * P.K_in, n, 3 * n, n, n, n, n, m + 1, m};
    for (int i = 0; i < NIN; ++i)
        if (PyArray_SIZE(a[i]) != want[i] || m < 0) {
            PyErr_Format(PyExc_ValueError, "lod_level: input %d has %zd elements, expected %zd", i,
                         (Py_ssize_t)PyArray_SIZE(a[i]), (Py_ssize_t)want[i]);
            goto done;
        }
    if (P.K_in < 1 || 8 * P.K_in > PV_LOD_MAX_LOBES || P.K < 1 || P.K > PV_LOD_MAX_LOBES ||
        P.N < 1 || P.N > (1 << 20) || P.B < 1 || P.B > 4096 || P.method < 0 || P.method > 2 ||
        P.distance < 0 || P.distance > 2 || P.density < 0 || P.density > 1 || threads < 1 ||
        p0 < 0 || p1 < p0 || p1 > m) {
        PyErr_SetString(PyExc_ValueError, "lod_level: parameter out of range");
        goto done;
    }
    const npy_intp wout[6] = {m * P.K * 6, m * P.K, 3 * m, m, m, m};
    static const int tout[6] = {NPY_FLOAT32, NPY_FLOAT32, NPY_FLOAT32, NPY_FLOAT32, NPY_UINT32, NPY_FLOAT64};
    static const char *nout[6] = {"lobes", "weights", "coverage", "occupancy", "material", "mass"};
    for (int i = 0; i < 6; ++i)
        if (!out_ok(PyTuple_GET_ITEM(outs, i), tout[i], wout[i], nout[i])) goto done;
    pv_lod_input in = {
        (const float *)PyArray_DATA(a[0]), (const float *)PyArray_DATA(a[1]),
        (const double *)PyArray_DATA(a[2]), (const float *)PyArray_DATA(a[3]),
        (const float *)PyArray_DATA(a[4]), (const pv_u32 *)PyArray_DATA(a[5]),
        (const uint8_t *)PyArray_DATA(a[6]), (const int64_t *)PyArray_DATA(a[7]),
        (const int64_t *)PyArray_DATA(a[8]), (const uint64_t *)PyArray_DATA(a[9])};
    /* The grouping indexes memory: check it once (O(n), small next to the work). */
    if (in.offsets[0] < 0 || in.offsets[m] > n) goto bad_group;
    for (npy_intp p = 0; p < m; ++p)
        if (in.offsets[p + 1] < in.offsets[p]) goto bad_group;
    for (npy_intp i = 0; i < n; ++i)
        if (in.order[i] < 0 || in.order[i] >= n || in.octant[i] > 7) goto bad_group;
    pv_lod_output out = {
        (float *)PyArray_DATA((PyArrayObject *)PyTuple_GET_ITEM(outs, 0)),
        (float *)PyArray_DATA((PyArrayObject *)PyTuple_GET_ITEM(outs, 1)),
        (float *)PyArray_DATA((PyArrayObject *)PyTuple_GET_ITEM(outs, 2)),
        (float *)PyArray_DATA((PyArrayObject *)PyTuple_GET_ITEM(outs, 3)),
        (pv_u32 *)PyArray_DATA((PyArrayObject *)PyTuple_GET_ITEM(outs, 4)),
        (double *)PyArray_DATA((PyArrayObject *)PyTuple_GET_ITEM(outs, 5))};
    pv_lod_job job;
    job.P = &P; job.in = &in; job.out = &out; job.next = p0; job.end = p1; job.failed = 0;
    pthread_mutex_init(&job.lock, NULL);
    int rc;
    Py_BEGIN_ALLOW_THREADS
    rc = run_job(&job, threads);
    Py_END_ALLOW_THREADS
    pthread_mutex_destroy(&job.lock);
    if (rc != 0) {
        PyErr_NoMemory();
        goto done;
    }
    Py_INCREF(Py_None);
    result = Py_None;
    goto done;
bad_group:
    PyErr_SetString(PyExc_ValueError, "lod_level: order/offsets/octant do not describe a grouping");
done:
    for (int i = 0; i < NIN; ++i) Py_XDECREF(a[i]);
    return result;
}

/* Unit-mass histograms [P][B] of directions d (n, 3), normalised here into rows u (3, n). */
static void direction_histogram(const float *d, npy_intp n, int np, int B, float *u, float *h)
{
    for (npy_intp j = 0; j < n; ++j) {
        pv_vec3 m = pv_normalize3(pv_v3(d[3 * j], d[3 * j + 1], d[3 * j + 2]));
        u[j] = m.x; u[n + j] = m.y; u[2 * n + j] = m.z;
    }
    pv_lod_histogram((int)n, np, B, u, u + n, u + 2 * n, h);
}

/* lod_distance(kind, a, b, bins): kind 0 per-axis, 1 sliced (a, b: (n, 3) directions),
 * 2 closed form (a, b: (6,) matrices). */
PyObject *pv_lod_distance(PyObject *self, PyObject *args)
{
    (void)self;
    int kind, B;
    PyObject *ao, *bo;
    if (!PyArg_ParseTuple(args, "iOOi", &kind, &ao, &bo, &B)) return NULL;
    if (kind < 0 || kind > 2 || B < 1 || B > 4096) {
        PyErr_SetString(PyExc_ValueError, "lod_distance: kind in 0..2, bins in 1..4096");
        return NULL;
    }
    PyArrayObject *a = pv_array(ao, NPY_FLOAT32), *b = a ? pv_array(bo, NPY_FLOAT32) : NULL;
    PyObject *result = NULL;
    if (!b) goto done;
    const float *fa = (const float *)PyArray_DATA(a), *fb = (const float *)PyArray_DATA(b);
    if (kind == PV_LOD_CLOSED) {
        if (PyArray_SIZE(a) != 6 || PyArray_SIZE(b) != 6) {
            PyErr_SetString(PyExc_ValueError, "lod_distance: closed form takes two (6,) matrices");
            goto done;
        }
        result = PyFloat_FromDouble(pv_lod_closed_distance(pv_sggx_make(fa[0], fa[1], fa[2], fa[3], fa[4], fa[5]),
                                                           pv_sggx_make(fb[0], fb[1], fb[2], fb[3], fb[4], fb[5])));
        goto done;
    }
    npy_intp na = PyArray_SIZE(a) / 3, nb = PyArray_SIZE(b) / 3;
    if (na < 1 || nb < 1 || PyArray_SIZE(a) != 3 * na || PyArray_SIZE(b) != 3 * nb) {
        PyErr_SetString(PyExc_ValueError, "lod_distance: directions must be (n, 3) with n >= 1");
        goto done;
    }
    int np = kind == PV_LOD_HISTOGRAM ? PV_LOD_AXES : PV_LOD_SLICES;
    float *h = (float *)malloc(sizeof(float) * 2 * np * B);
    float *u = (float *)malloc(sizeof(float) * 3 * (na > nb ? na : nb));
    if (!h || !u) { free(h); free(u); PyErr_NoMemory(); goto done; }
    float dist;
    Py_BEGIN_ALLOW_THREADS
    direction_histogram(fa, na, np, B, u, h);
    direction_histogram(fb, nb, np, B, u, h + np * B);
    dist = pv_lod_hist_distance(h, h + np * B, (pv_u32)np, (pv_u32)B);
    Py_END_ALLOW_THREADS
    free(h); free(u);
    result = PyFloat_FromDouble(dist);
done:
    Py_XDECREF(a); Py_XDECREF(b);
    return result;
}

/* lod_sample(S (L, 6) float32, keys (L, 2) uint32, n, mode) -> (L, n, 3) float32 samples of
 * each lobe's NDF: mode 0 the builder's vectorized rounds, 1 pv_lod_sample_ndf one sample at
 * a time (the same bits), 2 pv_sggx_sample_ndf (the VNDF-based exact sampler). */
PyObject *pv_lod_sample(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *so, *ko;
    int n, mode;
    if (!PyArg_ParseTuple(args, "OOii", &so, &ko, &n, &mode)) return NULL;
    if (n < 1 || n > (1 << 24) || mode < 0 || mode > 2) {
        PyErr_SetString(PyExc_ValueError, "lod_sample: n in 1..2**24, mode in 0..2");
        return NULL;
    }
    PyArrayObject *S = pv_array(so, NPY_FLOAT32), *K = S ? pv_array(ko, NPY_UINT32) : NULL;
    PyObject *result = NULL;
    if (!K) goto done;
    npy_intp L = PyArray_SIZE(S) / 6;
    if (PyArray_SIZE(S) != 6 * L || PyArray_SIZE(K) != 2 * L) {
        PyErr_SetString(PyExc_ValueError, "lod_sample: S must be (L, 6) and keys (L, 2)");
        goto done;
    }
    npy_intp dims[3] = {L, n, 3};
    PyArrayObject *out = (PyArrayObject *)PyArray_SimpleNew(3, dims, NPY_FLOAT32);
    if (!out) goto done;
    pv_lod_params P = {0};
    P.K_in = 1; P.N = n; P.B = 1;
    pv_lod_scratch *scr = pv_lod_scratch_new(&P);
    float *rows = (float *)malloc(sizeof(float) * 3 * (size_t)n);
    if (!scr || !rows) { pv_lod_scratch_free(scr); free(rows); Py_DECREF(out); PyErr_NoMemory(); goto done; }
    const float *fs = (const float *)PyArray_DATA(S);
    const pv_u32 *fk = (const pv_u32 *)PyArray_DATA(K);
    float *d = (float *)PyArray_DATA(out);
    Py_BEGIN_ALLOW_THREADS
    for (npy_intp l = 0; l < L; ++l) {
        pv_sggx Sl = pv_sggx_make(fs[6 * l], fs[6 * l + 1], fs[6 * l + 2], fs[6 * l + 3], fs[6 * l + 4], fs[6 * l + 5]);
        pv_u4 key = {fk[2 * l], fk[2 * l + 1], 0u, 0u};
        float *dl = d + (size_t)3 * (size_t)n * (size_t)l;
        if (mode == 0) {
            pv_lod_sample_lobe(n, Sl, key, rows, rows + n, rows + 2 * n, scr);
            for (int j = 0; j < n; ++j) {
                dl[3 * j] = rows[j]; dl[3 * j + 1] = rows[n + j]; dl[3 * j + 2] = rows[2 * n + j];
            }
            continue;
        }
        pv_lod_acg A = pv_lod_acg_setup(Sl);
        for (int j = 0; j < n; ++j) {
            pv_vec3 m = mode == 1 ? pv_lod_sample_ndf(&A, key.x, key.y, (pv_u32)j)
                                  : pv_sggx_sample_ndf(Sl, key.x, key.y, (pv_u32)j);
            dl[3 * j] = m.x; dl[3 * j + 1] = m.y; dl[3 * j + 2] = m.z;
        }
    }
    Py_END_ALLOW_THREADS
    pv_lod_scratch_free(scr);
    free(rows);
    result = (PyObject *)out;
done:
    Py_XDECREF(S); Py_XDECREF(K);
    return result;
}
