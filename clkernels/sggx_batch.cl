/* sggx_batch.cl: one work-item applies one pv/sggx.h (or pv/rng.h) function to element
 * gid of packed arrays. These kernels exist so the tests can run the OpenCL build of the
 * shared headers against their C build and numpy; the pipeline kernels include the same
 * headers. Global size: the batch size n (padding items return early). */
#include <pv/sggx.h>

__kernel void philox4x32(const uint n,
                         __global const uint *counter, /* (n,4) */
                         __global const uint *key,     /* (n,2) */
                         __global uint *out)           /* (n,4) */
{
    uint i = get_global_id(0);
    if (i >= n) return;
    pv_u4 c; c.x = counter[4 * i]; c.y = counter[4 * i + 1]; c.z = counter[4 * i + 2]; c.w = counter[4 * i + 3];
    pv_u4 r = pv_philox4x32(c, key[2 * i], key[2 * i + 1]);
    out[4 * i] = r.x; out[4 * i + 1] = r.y; out[4 * i + 2] = r.z; out[4 * i + 3] = r.w;
}

/* op: 0 sigma(S, w), 1 ndf(S, m), 2 specular_eval(S, wi, wo), 3 diffuse_eval(S, wi, wo, u) */
__kernel void sggx_scalar(const uint n, const int op,
                          __global const float *S,  /* (n,6) */
                          __global const float *a,  /* (n,3) */
                          __global const float *b,  /* (n,3), ops 2-3 */
                          __global const float *u,  /* (n,2), op 3 */
                          __global float *out)      /* (n,) */
{
    uint i = get_global_id(0);
    if (i >= n) return;
    pv_sggx s = pv_sggx_load(S, i);
    pv_vec3 w = pv_load3(a, i);
    float r;
    if (op == 0) r = pv_sggx_sigma(s, w);
    else if (op == 1) r = pv_sggx_ndf(s, w);
    else if (op == 2) r = pv_sggx_specular_eval(s, w, pv_load3(b, i));
    else r = pv_sggx_diffuse_eval(s, w, pv_load3(b, i), u[2 * i], u[2 * i + 1]);
    out[i] = r;
}

/* op: 0 vndf(S, wi, u2), 1 specular_sample(S, wi, u2), 2 diffuse_sample(S, wi, u4) */
__kernel void sggx_sample(const uint n, const int op,
                          __global const float *S,  /* (n,6) */
                          __global const float *wi, /* (n,3) */
                          __global const float *u,  /* (n,2) or (n,4) for op 2 */
                          __global float *out)      /* (n,3) */
{
    uint i = get_global_id(0);
    if (i >= n) return;
    pv_sggx s = pv_sggx_load(S, i);
    pv_vec3 w = pv_load3(wi, i), r;
    if (op == 0) r = pv_sggx_sample_vndf(s, w, u[2 * i], u[2 * i + 1]);
    else if (op == 1) r = pv_sggx_specular_sample(s, w, u[2 * i], u[2 * i + 1]);
    else r = pv_sggx_diffuse_sample(s, w, u[4 * i], u[4 * i + 1], u[4 * i + 2], u[4 * i + 3]);
    pv_store3(out, i, r);
}

__kernel void sggx_sample_ndf(const uint n,
                              __global const float *S,  /* (n,6) */
                              __global const uint *key, /* (n,2) */
                              __global const uint *j,   /* (n,) sample counter */
                              __global float *out)      /* (n,3) */
{
    uint i = get_global_id(0);
    if (i >= n) return;
    pv_store3(out, i, pv_sggx_sample_ndf(pv_sggx_load(S, i), key[2 * i], key[2 * i + 1], j[i]));
}

/* One work-item fits one segment d[offsets[i]..offsets[i+1]). */
__kernel void sggx_fit(const uint n,
                       __global const float *d,       /* (m,3) directions */
                       __global const float *w,       /* (m,) weights, or NULL for 1 */
                       __global const uint *offsets,  /* (n+1,) */
                       __global float *out)           /* (n,6) */
{
    uint i = get_global_id(0);
    if (i >= n) return;
    pv_sggx_store(out, i, pv_sggx_fit(d, w, offsets[i], offsets[i + 1]));
}

__kernel void sggx_eigen(const uint n,
                         __global const float *S,   /* (n,6) */
                         __global float *lam,       /* (n,3) descending */
                         __global float *vec)       /* (n,3,3), row k = e_k */
{
    uint i = get_global_id(0);
    if (i >= n) return;
    float l[3];
    pv_vec3 e[3];
    pv_eigen_sym3(pv_sggx_load(S, i), l, e);
    for (int k = 0; k < 3; ++k) { lam[3 * i + k] = l[k]; pv_store3(vec, 3 * i + k, e[k]); }
}

/* op: 0 from_normal, 1 from_tangent */
__kernel void sggx_construct(const uint n, const int op,
                             __global const float *v,  /* (n,3) */
                             __global const float *a,  /* (n,) roughness */
                             __global float *out)      /* (n,6) */
{
    uint i = get_global_id(0);
    if (i >= n) return;
    pv_vec3 x = pv_load3(v, i);
    pv_sggx_store(out, i, op == 0 ? pv_sggx_from_normal(x, a[i]) : pv_sggx_from_tangent(x, a[i]));
}

__kernel void sggx_codec8(const uint n,
                          __global const float *S,  /* (n,6) */
                          __global uchar *bytes,    /* (n,6) encode8(S) */
                          __global float *back)     /* (n,6) decode8(bytes) */
{
    uint i = get_global_id(0);
    if (i >= n) return;
    uint b[6];
    pv_sggx_encode8(pv_sggx_load(S, i), b);
    for (int k = 0; k < 6; ++k) bytes[6 * i + k] = (uchar)b[k];
    pv_sggx_store(back, i, pv_sggx_decode8(b));
}
