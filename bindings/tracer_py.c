/* tracer_py.c: Python entry points of the path tracer (pyvox/render.py validates and
 * packs every argument; this file checks only what would otherwise crash: array sizes
 * and the ids stored in the block tables).
 *
 * Scene arguments, shared by render() and tracer_probe():
 *   levels  tuple of ((X,Y,Z), (TX,TY,TZ), tiers, h, (ox,oy,oz), top, node0, node1, node2, maj,
 *           voxel, sigma, lobes, weights, material), arrays as in tracer.h (nodes as uint32
 *           (n, 24); the tiers above `tiers` empty)
 *   cam     float64 (14,): eye, forward, right, up (right and up scaled to unit), tan(fov/2), aspect
 *   ints    int64 (11,): width, height, spp, seed, max_depth, rr_depth, mis, phase,
 *           lod_fixed, threads, tile
 *   flts    float64 (16,): density_scale, fp_scale, regular_depth, p_sun, has_sun,
 *           sun_dir (3), sun_omc (1 - cos of the radius), sun_radiance (3), env_const (3), fiber_beta
 *   env_map, env_marg, env_cond: float32 arrays or None; albedo (M, 3) float32
 */
#include "ext.h"
#include <string.h>
#include "tracer.h"

/* 10 arrays a level, 7 for the scene (cam, ints, flts, env map, its two cdfs, albedo), 2 for
 * tracer_probe's rays */
#define MAX_REFS (PV_MAX_LEVELS * 10 + 9)
typedef struct { PyArrayObject *a[MAX_REFS]; int n; } refs_t;

static void refs_free(refs_t *r)
{
    for (int i = 0; i < r->n; ++i) Py_XDECREF(r->a[i]);
    r->n = 0;
}

/* A contiguous array of `type` with exactly `size` elements (size < 0: any). */
static const void *take(refs_t *r, PyObject *o, int type, npy_intp size, const char *name)
{
    PyArrayObject *a = pv_array(o, type);
    if (!a) return NULL;
    r->a[r->n++] = a;
    if (size >= 0 && PyArray_SIZE(a) != size) {
        PyErr_Format(PyExc_ValueError, "tracer: %s has %zd elements, expected %zd", name,
                     (Py_ssize_t)PyArray_SIZE(a), (Py_ssize_t)size);
        return NULL;
    }
    return PyArray_DATA(a);
}

/* A node tier: uint32 (n, 24) rows, 8-byte aligned; every child index it can give lies in
 * [0, n_children). */
static const pv_node *take_nodes(refs_t *r, PyObject *o, npy_intp n_children, npy_intp *n, const char *name)
{
    const uint32_t *w = take(r, o, NPY_UINT32, -1, name);
    if (!w) return NULL;
    npy_intp size = PyArray_SIZE(r->a[r->n - 1]);
    if (size % 24 || (size && ((uintptr_t)w & 7u))) {
        PyErr_Format(PyExc_ValueError, "tracer: %s must be (n, 24) uint32 rows, 8-byte aligned", name);
        return NULL;
    }
    const pv_node *nodes = (const pv_node *)w;
    *n = size / 24;
    for (npy_intp i = 0; i < *n; ++i)
        for (int k = 0; k < 8; ++k)
            if ((npy_intp)nodes[i].pre[k] + pv_popcount64(nodes[i].mask[k]) > n_children) {
                PyErr_Format(PyExc_ValueError, "tracer: %s child index out of range", name);
                return NULL;
            }
    return nodes;
}

static int parse_level(refs_t *r, PyObject *t, pv_level *L)
{
    PyObject *otop, *on[PV_TIERS], *om, *ovx, *os, *ol, *ow, *omat;
    if (!PyArg_ParseTuple(t, "(iii)(iii)id(ddd)OOOOOOOOOO", &L->dims[0], &L->dims[1], &L->dims[2], &L->tdims[0],
                          &L->tdims[1], &L->tdims[2], &L->tiers, &L->h, &L->origin[0], &L->origin[1],
                          &L->origin[2], &otop, &on[0], &on[1], &on[2], &om, &ovx, &os, &ol, &ow, &omat))
        return -1;
    if (L->tiers < 0 || L->tiers >= PV_TIERS) { PyErr_SetString(PyExc_ValueError, "tracer: bad level grid"); return -1; }
    const int64_t top_cell = (int64_t)PV_BLOCK << (3 * L->tiers);
    for (int a = 0; a < 3; ++a)
        if (L->dims[a] < 1 || L->tdims[a] != (int)(((int64_t)L->dims[a] + top_cell - 1) / top_cell)) {
            PyErr_SetString(PyExc_ValueError, "tracer: bad level grid");
            return -1;
        }
    /* the product in double: in npy_intp it wraps for huge grids (helper-25 F2) */
    if ((double)L->tdims[0] * L->tdims[1] * L->tdims[2] > (double)(1 << 24)) {
        PyErr_SetString(PyExc_ValueError, "tracer: top grid past 2^24 cells");
        return -1;
    }
    npy_intp ntop = (npy_intp)L->tdims[0] * L->tdims[1] * L->tdims[2];
    if (!(L->h > 0.0)) { PyErr_SetString(PyExc_ValueError, "tracer: bad level grid"); return -1; }
    if (!(L->voxel = take(r, ovx, NPY_INT32, -1, "voxel"))) return -1;
    npy_intp n = PyArray_SIZE(r->a[r->n - 1]), cnt[PV_TIERS];
    const char *names[PV_TIERS] = {"node0", "node1", "node2"};
    npy_intp below = n;
    for (int k = 0; k < PV_TIERS; ++k) {
        if (!(L->node[k] = take_nodes(r, on[k], below, &cnt[k], names[k]))) return -1;
        below = cnt[k];
        if (k > L->tiers && cnt[k]) { PyErr_SetString(PyExc_ValueError, "tracer: node tier above the top"); return -1; }
    }
    if (!(L->top = take(r, otop, NPY_INT32, ntop, "top"))) return -1;
    for (npy_intp i = 0; i < ntop; ++i)
        if (L->top[i] >= cnt[L->tiers]) { PyErr_SetString(PyExc_ValueError, "tracer: top id out of range"); return -1; }
    if (!(L->maj = take(r, om, NPY_FLOAT32, 3 * cnt[0], "maj"))) return -1;
    if (!(L->sigma = take(r, os, NPY_FLOAT32, 3 * n, "sigma"))) return -1;
    if (!(L->lobes = take(r, ol, NPY_FLOAT32, -1, "lobes"))) return -1;
    npy_intp nl = PyArray_SIZE(r->a[r->n - 1]);
    L->K = n > 0 ? (int)(nl / (6 * n)) : 1;
    if (L->K < 1 || L->K > PV_MAX_LOBES || (n > 0 && nl != 6 * n * L->K)) {
        PyErr_SetString(PyExc_ValueError, "tracer: lobes must be (N, K, 6) with 1 <= K <= 32");
        return -1;
    }
    if (!(L->weights = take(r, ow, NPY_FLOAT32, n * L->K, "weights"))) return -1;
    if (!(L->material = take(r, omat, NPY_UINT32, n, "material"))) return -1;
    for (npy_intp i = 0; i < n; ++i)
        if (L->voxel[i] < 0 || L->voxel[i] >= n) { PyErr_SetString(PyExc_ValueError, "tracer: voxel id out of range"); return -1; }
    return 0;
}

static int parse_scene(refs_t *r, PyObject *levels, PyObject *ocam, PyObject *oints, PyObject *oflts,
                       PyObject *omap, PyObject *omarg, PyObject *ocond, PyObject *oalb, pv_scene *sc)
{
    memset(sc, 0, sizeof(*sc));
    if (!PyTuple_Check(levels) || PyTuple_Size(levels) < 1 || PyTuple_Size(levels) > PV_MAX_LEVELS) {
        PyErr_SetString(PyExc_ValueError, "tracer: levels must be a tuple of 1 to 16 levels");
        return -1;
    }
    sc->n_levels = (int)PyTuple_Size(levels);
    for (int k = 0; k < sc->n_levels; ++k)
        if (parse_level(r, PyTuple_GET_ITEM(levels, k), &sc->levels[k])) return -1;
    const double *cam = take(r, ocam, NPY_FLOAT64, 14, "cam");
    const int64_t *in = cam ? take(r, oints, NPY_INT64, 11, "ints") : NULL;
    const double *fl = in ? take(r, oflts, NPY_FLOAT64, 16, "flts") : NULL;
    if (!fl) return -1;
    for (int a = 0; a < 3; ++a) {
        sc->eye[a] = cam[a]; sc->fwd[a] = cam[3 + a]; sc->right[a] = cam[6 + a]; sc->up[a] = cam[9 + a];
    }
    sc->tan_half = cam[12]; sc->aspect = cam[13];
    sc->width = (int)in[0]; sc->height = (int)in[1]; sc->spp = (int)in[2]; sc->seed = (uint32_t)in[3];
    sc->max_depth = (int)in[4]; sc->rr_depth = (int)in[5]; sc->mis = (int)in[6]; sc->phase = (int)in[7];
    sc->lod_fixed = (int)in[8]; sc->threads = (int)in[9]; sc->tile = (int)in[10];
    if (sc->lod_fixed >= sc->n_levels || sc->tile < 1 || sc->phase < 0 || sc->phase > 3) {
        PyErr_SetString(PyExc_ValueError, "tracer: bad lod, tile or phase");
        return -1;
    }
    sc->density_scale = (float)fl[0]; sc->fp_scale = fl[1]; sc->regular_depth = fl[2];
    sc->p_sun = (float)fl[3]; sc->has_sun = fl[4] != 0.0;
    sc->sun_dir = pv_v3((float)fl[5], (float)fl[6], (float)fl[7]);
    sc->sun_omc = (float)fl[8];
    for (int c = 0; c < 3; ++c) { sc->sun_radiance[c] = (float)fl[9 + c]; sc->env_const[c] = (float)fl[12 + c]; }
    sc->fiber_beta = (float)fl[15];
    if (omap != Py_None) {
        PyArrayObject *a = pv_array(omap, NPY_FLOAT32);
        if (!a) return -1;
        r->a[r->n++] = a;
        if (PyArray_NDIM(a) != 3 || PyArray_DIM(a, 2) != 3) {
            PyErr_SetString(PyExc_ValueError, "tracer: env_map must be (H, W, 3)");
            return -1;
        }
        sc->env_map = PyArray_DATA(a);
        sc->env_h = (int)PyArray_DIM(a, 0); sc->env_w = (int)PyArray_DIM(a, 1);
        if (!(sc->env_marg = take(r, omarg, NPY_FLOAT32, sc->env_h + 1, "env_marg"))) return -1;
        if (!(sc->env_cond = take(r, ocond, NPY_FLOAT32, (npy_intp)sc->env_h * (sc->env_w + 1), "env_cond"))) return -1;
    }
    if (!(sc->albedo = take(r, oalb, NPY_FLOAT32, -1, "albedo"))) return -1;
    sc->n_albedo = (int)(PyArray_SIZE(r->a[r->n - 1]) / 3);
    if (sc->n_albedo < 1) { PyErr_SetString(PyExc_ValueError, "tracer: empty albedo table"); return -1; }
    return 0;
}

/* render(levels, cam, ints, flts, env_map, env_marg, env_cond, albedo, out, progress) */
PyObject *pv_tracer_render(PyObject *self, PyObject *args)
{
    PyObject *lv, *cam, *in, *fl, *map, *marg, *cond, *alb, *oout, *oprog;
    (void)self;
    if (!PyArg_ParseTuple(args, "OOOOOOOOOO", &lv, &cam, &in, &fl, &map, &marg, &cond, &alb, &oout, &oprog)) return NULL;
    refs_t r = {{NULL}, 0};
    pv_scene sc;
    if (parse_scene(&r, lv, cam, in, fl, map, marg, cond, alb, &sc)) { refs_free(&r); return NULL; }
    if (!PyArray_Check(oout) || PyArray_TYPE((PyArrayObject *)oout) != NPY_FLOAT32
        || !PyArray_IS_C_CONTIGUOUS((PyArrayObject *)oout) || !PyArray_ISWRITEABLE((PyArrayObject *)oout)
        || PyArray_SIZE((PyArrayObject *)oout) != (npy_intp)sc.width * sc.height * 4
        || !PyArray_Check(oprog) || PyArray_TYPE((PyArrayObject *)oprog) != NPY_INT64
        || PyArray_SIZE((PyArrayObject *)oprog) != 3 || !PyArray_IS_C_CONTIGUOUS((PyArrayObject *)oprog)) {
        PyErr_SetString(PyExc_ValueError, "render: out must be a writable (H, W, 4) float32 array, progress (3,) int64");
        refs_free(&r);
        return NULL;
    }
    sc.out = PyArray_DATA((PyArrayObject *)oout);
    sc.progress = PyArray_DATA((PyArrayObject *)oprog);
    Py_BEGIN_ALLOW_THREADS
    pv_render_image(&sc);
    Py_END_ALLOW_THREADS
    refs_free(&r);
    Py_RETURN_NONE;
}

/* tracer_probe(op, <scene>, origins (n,3) f64, dirs (n,3) f32, n_samples) -> (n,) float64:
 * "ratio": mean ratio-tracking transmittance; "delta": fraction of delta-tracking flights
 * with no collision. Sample j of ray i uses key (seed, i), counter (j, 0, LIGHT). */
PyObject *pv_tracer_probe(PyObject *self, PyObject *args)
{
    const char *op;
    PyObject *lv, *cam, *in, *fl, *map, *marg, *cond, *alb, *oo, *od;
    int ns;
    (void)self;
    if (!PyArg_ParseTuple(args, "sOOOOOOOOOOi", &op, &lv, &cam, &in, &fl, &map, &marg, &cond, &alb, &oo, &od, &ns))
        return NULL;
    int ratio = !strcmp(op, "ratio");
    if (!ratio && strcmp(op, "delta")) { PyErr_Format(PyExc_ValueError, "tracer_probe: unknown op %s", op); return NULL; }
    refs_t r = {{NULL}, 0};
    pv_scene sc;
    PyObject *res = NULL;
    if (parse_scene(&r, lv, cam, in, fl, map, marg, cond, alb, &sc)) goto done;
    const double *o = take(&r, oo, NPY_FLOAT64, -1, "origins");
    if (!o) goto done;
    npy_intp n = PyArray_SIZE(r.a[r.n - 1]) / 3;
    const float *d = take(&r, od, NPY_FLOAT32, 3 * n, "dirs");
    if (!d) goto done;
    res = PyArray_SimpleNew(1, &n, NPY_FLOAT64);
    if (!res) goto done;
    double *out = PyArray_DATA((PyArrayObject *)res);
    Py_BEGIN_ALLOW_THREADS
    for (npy_intp i = 0; i < n; ++i) {
        double acc = 0.0;
        pv_vec3 di = pv_v3(d[3 * i], d[3 * i + 1], d[3 * i + 2]);
        for (int j = 0; j < ns; ++j) {
            pv_stream rng;
            pv_stream_init(&rng, sc.seed, (uint32_t)i, (uint32_t)j, 0u, PV_RNG_LIGHT);
            if (ratio) acc += pv_transmittance(&sc, o + 3 * i, di, 0.0, &rng);
            else {
                double t;
                int level;
                int32_t v;
                acc += pv_free_flight(&sc, o + 3 * i, di, 0.0, &rng, &t, &level, &v) ? 0.0 : 1.0;
            }
        }
        out[i] = ns > 0 ? acc / ns : 0.0;
    }
    Py_END_ALLOW_THREADS
done:
    refs_free(&r);
    return res;
}

/* tracer_sample(op, ...): batch calls of the tracer's samplers, for chi-square tests.
 *   "fiber", S (n,6) f32, wi (n,3) f32, key (n,2) u32 [, beta] -> wo (n,3) f32
 *   "fiber_eval", t (n,3) f32, wi (n,3) f32, wo (n,3) f32, beta -> (n,) f32 (rough fiber phase)
 *   "fiber_cross", S (n,6) f32, wi (n,3) f32, None -> (n,) f64 (pv_fiber_cross: the fiber
 *       phase's lobe-choice area, flake area x E|sin(wi, t)|)
 *   "choose_lobe", lobes (n,K,6) f32, (weights (n,K) f32, wi (n,3) f32, u (n,) f32), phase
 *       (as beta) -> (n,) int32 (pv_choose_lobe)
 *   "envmap", marg (H+1,) f32, cond (H,W+1) f32, u (n,2) f32 -> (dirs (n,3), pdf (n,), pdf_eval (n,))
 *   "cone", axis (3,) f32, omc (1,) f32 (1 - cos of the half-angle), u (n,2) f32 -> dirs (n,3) */
PyObject *pv_tracer_sample(PyObject *self, PyObject *args)
{
    const char *op;
    PyObject *a0, *a1, *a2;
    double beta = 0.0;
    (void)self;
    if (!PyArg_ParseTuple(args, "sOOO|d", &op, &a0, &a1, &a2, &beta)) return NULL;
    refs_t r = {{NULL}, 0};
    PyObject *res = NULL;
    if (!strcmp(op, "fiber")) {
        const float *S = take(&r, a0, NPY_FLOAT32, -1, "S");
        if (!S) goto done;
        npy_intp n = PyArray_SIZE(r.a[r.n - 1]) / 6, dims[2] = {n, 3};
        const float *wi = take(&r, a1, NPY_FLOAT32, 3 * n, "wi");
        const uint32_t *key = wi ? take(&r, a2, NPY_UINT32, 2 * n, "key") : NULL;
        if (!key || !(res = PyArray_SimpleNew(2, dims, NPY_FLOAT32))) goto done;
        float *o = PyArray_DATA((PyArrayObject *)res);
        for (npy_intp i = 0; i < n; ++i) {
            pv_stream rng;
            pv_stream_init(&rng, key[2 * i], key[2 * i + 1], 0u, 0u, PV_RNG_PHASE);
            pv_store3(o, (pv_u32)i, pv_fiber_sample(pv_sggx_load(S, (pv_u32)i), pv_load3(wi, (pv_u32)i),
                                                        (float)beta, &rng));
        }
    } else if (!strcmp(op, "fiber_cross")) {
        const float *S = take(&r, a0, NPY_FLOAT32, -1, "S");
        if (!S) goto done;
        npy_intp n = PyArray_SIZE(r.a[r.n - 1]) / 6;
        const float *wi = take(&r, a1, NPY_FLOAT32, 3 * n, "wi");
        if (!wi || !(res = PyArray_SimpleNew(1, &n, NPY_FLOAT64))) goto done;
        double *o = PyArray_DATA((PyArrayObject *)res);
        for (npy_intp i = 0; i < n; ++i) o[i] = pv_fiber_cross(pv_sggx_load(S, (pv_u32)i), pv_load3(wi, (pv_u32)i));
    } else if (!strcmp(op, "choose_lobe")) {
        PyArrayObject *la = pv_array(a0, NPY_FLOAT32);
        if (!la) goto done;
        r.a[r.n++] = la;
        if (PyArray_NDIM(la) != 3 || PyArray_DIM(la, 2) != 6 || PyArray_DIM(la, 1) < 1) {
            PyErr_SetString(PyExc_ValueError, "choose_lobe: lobes must be (n, K, 6)");
            goto done;
        }
        npy_intp n = PyArray_DIM(la, 0);
        int K = (int)PyArray_DIM(la, 1);
        if (!PyTuple_Check(a1) || PyTuple_GET_SIZE(a1) != 3) {
            PyErr_SetString(PyExc_ValueError, "choose_lobe: (weights, wi, u)");
            goto done;
        }
        const float *lob = PyArray_DATA(la);
        const float *wt = take(&r, PyTuple_GET_ITEM(a1, 0), NPY_FLOAT32, n * K, "weights");
        const float *wi = wt ? take(&r, PyTuple_GET_ITEM(a1, 1), NPY_FLOAT32, 3 * n, "wi") : NULL;
        const float *u = wi ? take(&r, PyTuple_GET_ITEM(a1, 2), NPY_FLOAT32, n, "u") : NULL;
        if (!u || !(res = PyArray_SimpleNew(1, &n, NPY_INT32))) goto done;
        int32_t *o = PyArray_DATA((PyArrayObject *)res);
        int phase = (int)beta;
        for (npy_intp i = 0; i < n; ++i)
            o[i] = pv_choose_lobe(lob + (size_t)6 * K * i, wt + (size_t)K * i, K, pv_load3(wi, (pv_u32)i), phase, u[i]);
    } else if (!strcmp(op, "fiber_eval")) {
        const float *t = take(&r, a0, NPY_FLOAT32, -1, "t");
        if (!t) goto done;
        npy_intp n = PyArray_SIZE(r.a[r.n - 1]) / 3;
        const float *wi = take(&r, a1, NPY_FLOAT32, 3 * n, "wi");
        const float *wo = wi ? take(&r, a2, NPY_FLOAT32, 3 * n, "wo") : NULL;
        if (!wo) goto done;
        if (!(beta > 0.0)) { PyErr_SetString(PyExc_ValueError, "fiber_eval: beta must be > 0"); goto done; }
        if (!(res = PyArray_SimpleNew(1, &n, NPY_FLOAT32))) goto done;
        float *o = PyArray_DATA((PyArrayObject *)res);
        for (npy_intp i = 0; i < n; ++i)
            o[i] = pv_fiber_rough_eval(pv_load3(t, (pv_u32)i), pv_load3(wi, (pv_u32)i), pv_load3(wo, (pv_u32)i),
                                       (float)beta);
    } else if (!strcmp(op, "envmap")) {
        const float *marg = take(&r, a0, NPY_FLOAT32, -1, "marg");
        if (!marg) goto done;
        int H = (int)PyArray_SIZE(r.a[r.n - 1]) - 1;
        const float *cond = take(&r, a1, NPY_FLOAT32, -1, "cond");
        if (!cond) goto done;
        int W = H > 0 ? (int)(PyArray_SIZE(r.a[r.n - 1]) / H) - 1 : 0;
        const float *u = take(&r, a2, NPY_FLOAT32, -1, "u");
        if (!u) goto done;
        if (H < 1 || W < 1) { PyErr_SetString(PyExc_ValueError, "envmap: empty cdf"); goto done; }
        npy_intp n = PyArray_SIZE(r.a[r.n - 1]) / 2, dims[2] = {n, 3};
        PyObject *dirs = PyArray_SimpleNew(2, dims, NPY_FLOAT32), *pdf = PyArray_SimpleNew(1, dims, NPY_FLOAT32),
                 *pdf2 = PyArray_SimpleNew(1, dims, NPY_FLOAT32);
        if (!dirs || !pdf || !pdf2) { Py_XDECREF(dirs); Py_XDECREF(pdf); Py_XDECREF(pdf2); goto done; }
        float *dp = PyArray_DATA((PyArrayObject *)dirs), *pp = PyArray_DATA((PyArrayObject *)pdf),
              *qp = PyArray_DATA((PyArrayObject *)pdf2);
        for (npy_intp i = 0; i < n; ++i) {
            pv_vec3 d = pv_envmap_sample(marg, cond, W, H, u[2 * i], u[2 * i + 1], &pp[i]);
            pv_store3(dp, (pv_u32)i, d);
            qp[i] = pv_envmap_pdf(marg, cond, W, H, d);
        }
        res = Py_BuildValue("NNN", dirs, pdf, pdf2);
    } else if (!strcmp(op, "cone")) {
        const float *ax = take(&r, a0, NPY_FLOAT32, 3, "axis");
        const float *cm = ax ? take(&r, a1, NPY_FLOAT32, 1, "omc") : NULL;
        const float *u = cm ? take(&r, a2, NPY_FLOAT32, -1, "u") : NULL;
        if (!u) goto done;
        npy_intp n = PyArray_SIZE(r.a[r.n - 1]) / 2, dims[2] = {n, 3};
        if (!(res = PyArray_SimpleNew(2, dims, NPY_FLOAT32))) goto done;
        float *o = PyArray_DATA((PyArrayObject *)res);
        for (npy_intp i = 0; i < n; ++i)
            pv_store3(o, (pv_u32)i, pv_sample_cone(pv_v3(ax[0], ax[1], ax[2]), cm[0], u[2 * i], u[2 * i + 1]));
    } else {
        PyErr_Format(PyExc_ValueError, "tracer_sample: unknown op %s", op);
    }
done:
    refs_free(&r);
    return res;
}
