/* fit.cl: stage 4 (paper §3.4, §4.1): one work-item per leaf voxel fits its SGGX lobe.
 *
 * Two passes over the voxel's segment: the weighted second moment M = sum w d d^T, its
 * eigenvectors e_k (pv_eigen_axes3: power steps, else Jacobi), then s_k = sum w |e_k . d|
 * (a curve's moment record adds one term for its group, below), and S from pv_sggx_from_axes
 * (degenerate clamp, largest eigenvalue 1). Sums are 64-bit fixed point (2^-28 per unit
 * weight): integer addition is associative, so the result does not depend on the order
 * the counting sort left the samples in, and is bit-identical across runs and batchings.
 * With PV_MATERIALS the voxel's material is its most frequent id (ties: the smallest),
 * counted exactly for up to PV_MAT_SLOTS distinct ids per voxel. */
/* No contraction: voxel_fit and voxel_fit8 give the same bits (and every device the same
 * operations). */
#pragma OPENCL FP_CONTRACT OFF
#include <pv/sggx.h>
#include <pv/tri.h>
#include <pv/grid.h>
#include <pv/cover.h>

#define PV_FIX 268435456.0f
#define PV_MAT_SLOTS 16

PV_FN long pv_fix(float x) { return (long)pv_rintf(x * PV_FIX); }

/* One pass over a voxel's records. Runs of equal (weight, orientation) words -- a flat
 * triangle's records, which the counting sort leaves mostly together -- add one term times
 * the run's sample count: integer products, so the sums are the same bits as term-by-term
 * addition of the samples in any order. pass 0: the second moment (6 sums); pass 1:
 * sum w |e_k . d| (3 sums). */
#define PV_FIT_RUNS 16

/* A moment record (a curve chunk's samples in one voxel, clkernels/curve_emit.cl): aux's
 * weight field is 0 and moms[6 mref] holds m = sum w T T^T of its samples. It adds fix(m)
 * to the second moment and fix(sqrt(tr(m) e^T m e)) to the projected area along e, which is
 * sum w |e . T| when the group's |e . T| are equal (a straight run) and bounds it from above
 * otherwise (Cauchy-Schwarz): one term a group. */
PV_FN int pv_is_moments(uint a) { return (a & PV_REC_MASK) && (a >> 16) == 0u; }

PV_FN long pv_fix_proj(const __global float *m, pv_vec3 e)
{
    float tr = m[0] + m[1] + m[2];
    float q = e.x * e.x * m[0] + e.y * e.y * m[1] + e.z * e.z * m[2]
            + 2.0f * (e.x * e.y * m[3] + e.x * e.z * m[4] + e.y * e.z * m[5]);
    return pv_fix(pv_sqrtf(pv_fmaxf(tr * q, 0.0f)));
}

/* pass 0 keeps up to PV_FIT_RUNS runs (weight, direction, count) and moment records so
 * that pass 1 of a voxel with few (a fiber's, a few triangles') reads and decodes nothing
 * again; *n_runs / *n_mom is PV_FIT_RUNS + 1 when the voxel has more. */
/* The run (run_w, run_o) x run samples into acc (pass 0: M, kept as a run for pass 1; pass 1:
 * the projected areas). */
PV_FN void pv_fit_run(uint run_w, uint run_o, long run, const int pass, const pv_vec3 *e, long *acc, float *cw,
                      pv_vec3 *cd, long *cr, uint *nr)
{
    float w = (float)run_w * (1.0f / 65535.0f);
    pv_vec3 d = pv_oct_decode(run_o);
    if (pass == 0) {
        acc[0] += run * pv_fix(w * d.x * d.x); acc[1] += run * pv_fix(w * d.y * d.y);
        acc[2] += run * pv_fix(w * d.z * d.z); acc[3] += run * pv_fix(w * d.x * d.y);
        acc[4] += run * pv_fix(w * d.x * d.z); acc[5] += run * pv_fix(w * d.y * d.z);
        if (*nr < PV_FIT_RUNS) { cw[*nr] = w; cd[*nr] = d; cr[*nr] = run; }
        *nr += (*nr <= PV_FIT_RUNS);
    } else {
        acc[0] += run * pv_fix(w * pv_fabsf(pv_dot3(e[0], d)));
        acc[1] += run * pv_fix(w * pv_fabsf(pv_dot3(e[1], d)));
        acc[2] += run * pv_fix(w * pv_fabsf(pv_dot3(e[2], d)));
    }
}

PV_FN void pv_fit_pass(const __global uint *aux, const __global uint *orient, const __global uint *mref,
                       const __global float *moms, const __global uint *olist, uint s0, uint s1, const int pass,
                       const pv_vec3 *e, long *acc, float *cw, pv_vec3 *cd, long *cr, uint *n_runs, uint *cm,
                       uint *n_mom)
{
    uint run_w = 0u, run_o = 0u, nr = 0u, nm = 0u;
    long run = 0;
    for (uint s = s0; s <= s1; ++s) {
        uint wq = 0u, o = 0u, c = 0u;
        if (s < s1) {
            uint a = aux[s];
#ifdef PV_LIST_RECORDS
            if (pv_is_list(a)) {  /* an orientation list: its samples as one-sample records */
                uint p = orient[s], pe = p + pv_rec_count(a);
                wq = a >> 16;
                for (; p < pe; ++p) {
                    o = olist[p];
                    if (run > 0 && wq == run_w && o == run_o) { ++run; continue; }
                    if (run > 0) pv_fit_run(run_w, run_o, run, pass, e, acc, cw, cd, cr, &nr);
                    run_w = wq; run_o = o; run = 1;
                }
                continue;
            }
#endif
            if (pv_is_moments(a)) {  /* a term of its own: the run of equal records around it goes on */
                uint r = mref[s];
                const __global float *m = moms + 6 * (size_t)r;
                if (pass == 0) {
                    for (int k = 0; k < 6; ++k) acc[k] += pv_fix(m[k]);
                    if (nm < PV_FIT_RUNS) cm[nm] = r;
                    nm += (nm <= PV_FIT_RUNS);
                } else {
                    for (int k = 0; k < 3; ++k) acc[k] += pv_fix_proj(m, e[k]);
                }
                continue;
            }
            wq = a >> 16; o = orient[s]; c = pv_rec_count(a);
            if (run > 0 && wq == run_w && o == run_o) { run += c; continue; }
        }
        if (run > 0) pv_fit_run(run_w, run_o, run, pass, e, acc, cw, cd, cr, &nr);
        run_w = wq; run_o = o; run = c;
    }
    if (pass == 0) { *n_runs = nr; *n_mom = nm; }
}

/* The eigenvectors of the second moment M (fixed-point sums): power steps, else Jacobi (only
 * Jacobi with -DPV_FIT_JACOBI). */
PV_FN void pv_fit_axes(const long *M, pv_vec3 e[3])
{
    pv_sggx Mf = pv_sggx_make((float)M[0], (float)M[1], (float)M[2], (float)M[3], (float)M[4], (float)M[5]);
    float lam[3];
#ifdef PV_FIT_JACOBI
    pv_eigen_sym3(Mf, lam, e);
#else
    pv_eigen_axes3(Mf, e, lam);
#endif
    pv_fit_canon(Mf, lam, e);  /* one basis where eigenvalues are tied (pv/sggx.h) */
}

#ifdef PV_MATERIALS
/* The most frequent material id of voxel i's records [s0, s1) (ties: the smallest), counted
 * exactly for up to PV_MAT_SLOTS distinct ids. */
PV_FN void pv_fit_material(uint i, uint s0, uint s1, __global const uint *aux, __global const uint *mat,
                           __global uint *vmat)
{
    uint ids[PV_MAT_SLOTS], cnt[PV_MAT_SLOTS];
    uint used = 0u, best = 0xffffffffu, bestc = 0u;
    for (uint s = s0; s < s1; ++s) {
        uint m = mat[s], c = pv_rec_count(aux[s]);
        uint k = 0u;
        while (k < used && ids[k] != m) ++k;
        if (k == used) {
            if (used == PV_MAT_SLOTS) continue;  /* beyond 16 ids: rarer ids are not counted */
            ids[k] = m; cnt[k] = 0u; ++used;
        }
        cnt[k] += c;
    }
    for (uint k = 0u; k < used; ++k)
        if (cnt[k] > bestc || (cnt[k] == bestc && ids[k] < best)) { best = ids[k]; bestc = cnt[k]; }
    vmat[i] = best;
}
#endif

__kernel void voxel_fit(const uint n_vox,
                        __global const uint *vox_start,
                        __global const uint *vox_count, /* (n_vox,) records a voxel */
                        __global const uint *aux,       /* (n_records,) sorted by voxel */
                        __global const uint *orient,
                        __global const uint *mref,      /* (n_records,) payload slot of PV_REC_MASK records */
                        __global const float *moms,     /* (n_payloads, 6) moment records' sums, or NULL */
                        __global const uint *olist,     /* orientation lists' words (PV_LIST_RECORDS), or NULL */
                        __global const uint *mat,       /* or NULL */
                        __global float *sggx,           /* (n_vox, 6) */
                        __global uint *vmat,            /* (n_vox,) or NULL */
                        __global uint *vox_samples)     /* (n_vox,) samples a voxel */
{
    uint i = get_global_id(0);
    if (i >= n_vox) return;
    uint s0 = vox_start[i], s1 = s0 + vox_count[i];
    uint ns = 0u;
    for (uint s = s0; s < s1; ++s) ns += pv_rec_count(aux[s]);
    vox_samples[i] = ns;
    long M[6] = {0, 0, 0, 0, 0, 0}, P[6] = {0, 0, 0, 0, 0, 0};
    pv_vec3 e[3];
    float cw[PV_FIT_RUNS];
    pv_vec3 cd[PV_FIT_RUNS];
    long cr[PV_FIT_RUNS];
    uint cm[PV_FIT_RUNS];
    uint nr = 0u, nm = 0u;
    pv_fit_pass(aux, orient, mref, moms, olist, s0, s1, 0, e, M, cw, cd, cr, &nr, cm, &nm);
    pv_fit_axes(M, e);
    if (nr <= PV_FIT_RUNS && nm <= PV_FIT_RUNS) {
        for (uint r = 0u; r < nr; ++r) {  /* the same terms as pv_fit_pass */
            float w = cw[r];
            pv_vec3 d = cd[r];
            P[0] += cr[r] * pv_fix(w * pv_fabsf(pv_dot3(e[0], d)));
            P[1] += cr[r] * pv_fix(w * pv_fabsf(pv_dot3(e[1], d)));
            P[2] += cr[r] * pv_fix(w * pv_fabsf(pv_dot3(e[2], d)));
        }
        for (uint r = 0u; r < nm; ++r) {
            const __global float *m = moms + 6 * (size_t)cm[r];
            for (int k = 0; k < 3; ++k) P[k] += pv_fix_proj(m, e[k]);
        }
    } else {
        pv_fit_pass(aux, orient, mref, moms, olist, s0, s1, 1, e, P, cw, cd, cr, &nr, cm, &nm);
    }
    float sk[3] = {(float)P[0], (float)P[1], (float)P[2]};
    pv_sggx_store(sggx, i, pv_sggx_from_axes(e, sk));
#ifdef PV_MATERIALS
    pv_fit_material(i, s0, s1, aux, mat, vmat);
#endif
}

/* ---- Eight voxels a work-item (CPU devices) ----------------------------------------------
 * voxel_fit8 gives voxel_fit's results bit for bit (tests/test04_records.py) for devices that
 * run a work-group as a loop over its work-items (PoCL's CPU device does not vectorize that
 * loop): work-item g fits voxels 8g .. 8g + 7, one lane each, in float8 / long8, lane for lane
 * the operations of voxel_fit with contraction off in both. A record step reads each lane's
 * next record (a lane with fewer is masked), adds it term by term (the runs of voxel_fit add
 * run x term: the same integer sums), and keeps its decoded term for the second pass. A lane
 * whose power steps do not converge takes the scalar Jacobi solver. */
typedef struct { float8 x, y, z; } pv_v8;

PV_FN pv_v8 pv_v8_make(float8 x, float8 y, float8 z) { pv_v8 r; r.x = x; r.y = y; r.z = z; return r; }
PV_FN float8 pv_dot8(pv_v8 a, pv_v8 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
PV_FN pv_v8 pv_scale8(pv_v8 a, float8 s) { return pv_v8_make(a.x * s, a.y * s, a.z * s); }
PV_FN pv_v8 pv_sel8(int8 c, pv_v8 a, pv_v8 b) { return pv_v8_make(c ? a.x : b.x, c ? a.y : b.y, c ? a.z : b.z); }
PV_FN float8 pv_abs8(float8 x) { return as_float8(as_uint8(x) & 0x7fffffffu); }
PV_FN float8 pv_sign1_8(float8 x) { return as_float8((as_uint8(x) & 0x80000000u) | 0x3f800000u); }
PV_FN pv_v8 pv_normalize8(pv_v8 a)  /* pv_normalize3 */
{
    float8 l2 = pv_dot8(a, a);
    int8 ok = l2 > 1e-30f;
    pv_v8 n = pv_scale8(a, 1.0f / pv_sqrt8(l2));
    return pv_v8_make(ok ? n.x : (float8)(0.0f), ok ? n.y : (float8)(0.0f), ok ? n.z : (float8)(1.0f));
}
PV_FN pv_v8 pv_cross8(pv_v8 a, pv_v8 b)
{
    return pv_v8_make(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}
typedef struct { float8 xx, yy, zz, xy, xz, yz; } pv_s8;
PV_FN pv_v8 pv_smul8(pv_s8 S, pv_v8 v)  /* pv_sggx_mul */
{
    return pv_v8_make(S.xx * v.x + S.xy * v.y + S.xz * v.z, S.xy * v.x + S.yy * v.y + S.yz * v.z,
                      S.xz * v.x + S.yz * v.y + S.zz * v.z);
}
/* (long)rint(x * PV_FIX) of pv_fix without a library call: below 2^23, |v| + 2^23 rounds
 * to the nearest integer, ties to even (as rint), and the sign goes back on; from 2^23 on a
 * float32 is an integer already */
PV_FN long8 pv_fix8(float8 x)
{
    float8 v = x * PV_FIX, av = pv_abs8(v);
    float8 r = (av + 8388608.0f) - 8388608.0f;
    r = as_float8(as_uint8(r) | (as_uint8(v) & 0x80000000u));
    return convert_long8(av < 8388608.0f ? r : v);
}

PV_FN pv_v8 pv_oct_decode8(uint8 q)  /* pv_oct_decode */
{
    float8 x = convert_float8(q & 0xffffu) / PV_OCT_SCALE * 2.0f - 1.0f;
    float8 y = convert_float8(q >> 16) / PV_OCT_SCALE * 2.0f - 1.0f;
    float8 z = 1.0f - pv_abs8(x) - pv_abs8(y);
    int8 fold = z < 0.0f;
    float8 ox = (1.0f - pv_abs8(y)) * pv_sign1_8(x), oy = (1.0f - pv_abs8(x)) * pv_sign1_8(y);
    return pv_normalize8(pv_v8_make(fold ? ox : x, fold ? oy : y, z));
}

PV_FN pv_s8 pv_sq8(pv_s8 S)  /* pv_sggx_sq */
{
    pv_s8 R;
    R.xx = S.xx * S.xx + S.xy * S.xy + S.xz * S.xz; R.yy = S.xy * S.xy + S.yy * S.yy + S.yz * S.yz;
    R.zz = S.xz * S.xz + S.yz * S.yz + S.zz * S.zz; R.xy = S.xx * S.xy + S.xy * S.yy + S.xz * S.yz;
    R.xz = S.xx * S.xz + S.xy * S.yz + S.xz * S.zz; R.yz = S.xy * S.xz + S.yy * S.yz + S.yz * S.zz;
    return R;
}

/* The lanes whose axes pv_fit_canon (pv/sggx.h) may change, from above: its tests in float8
 * with doubled tie thresholds, and its kept case (the small pair tied and clamped) at half
 * its bound. A lane left out has no tie, or only that kept one, by pv_fit_canon's own tests. */
PV_FN int8 pv_fit_canon_lanes8(pv_s8 S, const float8 lam[3])
{
    float8 l0 = lam[0], l1 = lam[1], l2 = lam[2];
    float8 tr = S.xx + S.yy + S.zz, ta = (2.0f * PV_FIT_TIE_ABS) * tr;
    float8 m01 = l0 > l1 ? l0 : l1, m02 = l0 > l2 ? l0 : l2, m12 = l1 > l2 ? l1 : l2;
    int8 tie = (pv_abs8(l0 - l1) <= (2.0f * PV_FIT_TIE) * m01 + ta) | (pv_abs8(l0 - l2) <= (2.0f * PV_FIT_TIE) * m02 + ta)
             | (pv_abs8(l1 - l2) <= (2.0f * PV_FIT_TIE) * m12 + ta);
    float8 lp = m01 > l2 ? m01 : l2;
    /* the middle one, exactly (selects): max(min(l0, l1), min(max(l0, l1), l2)) */
    float8 n01 = l0 < l1 ? l0 : l1, c2 = m01 < l2 ? m01 : l2;
    float8 lmid = n01 > c2 ? n01 : c2;
    int8 kept = (lmid * tr <= (0.5f * PV_FIT_CLAMPED) * lp * lp) & (tr > 0.0f);
    return tie & ~kept;
}

/* pv_eigen_axes3 for eight matrices; *ok: the lanes whose power steps converged (the others
 * need pv_eigen_sym3) */
PV_FN void pv_eigen_axes8(pv_s8 S, pv_v8 e[3], float8 lam3[3], int8 *okp)
{
    float8 tr = S.xx + S.yy + S.zz;
    int8 cx = S.xx >= S.yy && S.xx >= S.zz, cy = S.yy >= S.zz;
    pv_v8 x = pv_sel8(cx, pv_v8_make(S.xx, S.xy, S.xz), pv_sel8(cy, pv_v8_make(S.xy, S.yy, S.yz), pv_v8_make(S.xz, S.yz, S.zz)));
    int8 ok = tr > 0.0f;
    float8 it = 1.0f / tr;
    x = pv_scale8(x, it);
#ifdef PV_POWER_PLAIN
    for (int k = 0; k < 3; ++k) {
        x = pv_smul8(S, x);
        float8 l2 = pv_dot8(x, x);
        ok = ok && l2 > 1e-30f * tr * tr;
        x = pv_scale8(x, 1.0f / pv_sqrt8(ok ? l2 : (float8)(1.0f)));
    }
#else
    pv_s8 N;  /* pv_eigen_axes3's P = (S / tr)^4 */
    N.xx = S.xx * it; N.yy = S.yy * it; N.zz = S.zz * it; N.xy = S.xy * it; N.xz = S.xz * it; N.yz = S.yz * it;
    pv_s8 P = pv_sq8(pv_sq8(N));
    for (int k = 0; k < 3; ++k) {
        x = pv_smul8(P, x);
        float8 l2 = pv_dot8(x, x);
        ok = ok && l2 > 1e-30f;
        x = pv_scale8(x, 1.0f / pv_sqrt8(ok ? l2 : (float8)(1.0f)));
    }
#endif
    pv_v8 y = pv_smul8(S, x);
    float8 lam = pv_dot8(x, y);
    pv_v8 r = pv_v8_make(y.x - x.x * lam, y.y - x.y * lam, y.z - x.z * lam);
    float8 tol = 1e-5f * lam;
    ok = ok && lam > 0.0f && pv_dot8(r, r) <= tol * tol;
    *okp = ok;
    float8 ax = pv_abs8(x.x), ay = pv_abs8(x.y), az = pv_abs8(x.z);
    int8 px = ax <= ay && ax <= az, py = ay <= az;
    const float8 o = (float8)(1.0f), z0 = (float8)(0.0f);
    pv_v8 a = pv_sel8(px, pv_v8_make(o, z0, z0), pv_sel8(py, pv_v8_make(z0, o, z0), pv_v8_make(z0, z0, o)));
    pv_v8 u = pv_normalize8(pv_cross8(x, a));
    pv_v8 v = pv_cross8(x, u);
    pv_v8 su = pv_smul8(S, u);
    float8 p = pv_dot8(u, su), q = pv_dot8(v, su), w = pv_dot8(v, pv_smul8(S, v));
    e[0] = x;
    float8 theta = (w - p) / (2.0f * q);
    float8 t = pv_abs8(theta) > 1e15f ? 0.5f / theta : pv_sign1_8(theta) / (pv_abs8(theta) + pv_sqrt8(theta * theta + 1.0f));
    float8 c = 1.0f / pv_sqrt8(t * t + 1.0f), sn = t * c;
    pv_v8 e1 = pv_normalize8(pv_v8_make(u.x * c - v.x * sn, u.y * c - v.y * sn, u.z * c - v.z * sn));
    pv_v8 e2 = pv_normalize8(pv_v8_make(u.x * sn + v.x * c, u.y * sn + v.y * c, u.z * sn + v.z * c));
    int8 flat = pv_abs8(q) <= 1e-30f;
    e[1] = pv_sel8(flat, u, e1);
    e[2] = pv_sel8(flat, v, e2);
    lam3[0] = lam;
    lam3[1] = flat ? p : p - t * q;
    lam3[2] = flat ? w : w + t * q;
}

/* fix(sqrt(tr(m) e^T m e)) of pv_fix_proj for eight records (m: their six sums) */
PV_FN long8 pv_fix_proj8(const float8 *m, pv_v8 e)
{
    float8 tr = m[0] + m[1] + m[2];
    float8 q = e.x * e.x * m[0] + e.y * e.y * m[1] + e.z * e.z * m[2]
             + 2.0f * (e.x * e.y * m[3] + e.x * e.z * m[4] + e.y * e.z * m[5]);
    float8 a = tr * q;
    return pv_fix8(pv_sqrt8(a > 0.0f ? a : (float8)(0.0f)));
}

/* Record step r of the eight voxels (records s0[l] + r of those with more than r): each
 * lane's count, weight, decoded direction (sample records) or six sums (moment records),
 * and which lanes hold a record / a moment record. */
typedef struct { float8 w, m[6]; pv_v8 d; uint8 c; int8 live, mom; } pv_step8;

/* Each lane's place in its voxel's records: the next record s; with PV_LIST_RECORDS, the
 * orientation list it is in (its next word p, its end pe) and a one-sample record's aux
 * word wa with that list's weight. A lane's steps are its terms: a record, or a listed
 * sample. */
typedef struct { uint s[8], p[8], pe[8], wa[8]; } pv_cur8;

PV_FN pv_step8 pv_fit8_step(uint r, const uint *cnt, pv_cur8 *cu, __global const uint *aux,
                            __global const uint *orient, __global const uint *mref, __global const float *moms,
                            __global const uint *olist, const int cov, ulong *mw, __global const uint *masks)
{
    uint av[8] __attribute__((aligned(32))), ov[8] __attribute__((aligned(32)));
    int lvv[8] __attribute__((aligned(32)));
#ifndef PV_NO_MOMENTS
    float mv[6][8] __attribute__((aligned(32)));
#endif
    for (int l = 0; l < 8; ++l) {
        uint a = 0u, o = 0u;
#ifndef PV_NO_MOMENTS
        float m6[6] = {0.0f, 0.0f, 0.0f, 0.0f, 0.0f, 0.0f};
#endif
        if (r < cnt[l]) {
#ifdef PV_LIST_RECORDS
            if (cu->p[l] < cu->pe[l]) {  /* the list's next sample */
                a = cu->wa[l]; o = olist[cu->p[l]++];
                goto lane_done;
            }
#endif
            uint s = cu->s[l]++;
            a = aux[s];
            uint ref = (a & PV_REC_MASK) ? mref[s] : 0u;
            if (cov) pv_cover_add(mw + 8 * l, a, ref, masks);  /* coverage.cl's mask, the record read once */
#ifdef PV_LIST_RECORDS
            if (pv_is_list(a)) {  /* its first sample; the others in the next steps */
                uint p = orient[s];
                cu->pe[l] = p + pv_rec_count(a);
                cu->wa[l] = a & 0xffff0000u;  /* one sample, no mask */
                o = olist[p]; a = cu->wa[l];
                cu->p[l] = p + 1u;
                goto lane_done;
            }
#endif
#ifndef PV_NO_MOMENTS
            if (pv_is_moments(a)) {
                const __global float *m = moms + 6 * (size_t)ref;
                for (int k = 0; k < 6; ++k) m6[k] = m[k];
            } else
#endif
            {
                o = orient[s];
            }
        }
#ifdef PV_LIST_RECORDS
    lane_done:
#endif
        lvv[l] = r < cnt[l] ? -1 : 0;
        av[l] = a; ov[l] = o;
#ifndef PV_NO_MOMENTS
        for (int k = 0; k < 6; ++k) mv[k][l] = m6[k];
#endif
    }
    pv_step8 t;
    uint8 a = *(uint8 *)av;
    t.live = *(int8 *)lvv;
    t.c = (a & PV_REC_MASK) != (uint8)(0u) ? (a & 0x3fffu) : ((a >> 9) & 63u) + 1u;  /* pv_rec_count */
    t.w = convert_float8(a >> 16) * (1.0f / 65535.0f);
    t.d = pv_oct_decode8(*(uint8 *)ov);
#ifdef PV_NO_MOMENTS  /* the scene makes no moment records (no curves) */
    t.mom = (int8)(0);
#else
    t.mom = t.live && (a & PV_REC_MASK) != (uint8)(0u) && (a >> 16) == (uint8)(0u);
    for (int k = 0; k < 6; ++k) t.m[k] = *(float8 *)mv[k];
#endif
    return t;
}

/* a moment record's term where the scene has them, else the sample record's: the same
 * value as the select, without computing the moment side */
#ifdef PV_NO_MOMENTS
#define PV_MOM_OR(ml, mom_term, rec_term) (rec_term)
#else
#define PV_MOM_OR(ml, mom_term, rec_term) ((ml) ? (mom_term) : (rec_term))
#endif

#define PV_FIT8_KEEP 8  /* record steps whose decoded terms pass 1 reuses */

/* voxel_fit8, and with cov = 1 voxel_coverage's results too (pv/cover.h: the records'
 * masks ORed while pass 0 reads them) */
PV_FN void pv_fit8_lanes(const uint *vid, const uint *steps, const uint *nxt, __global const uint *vox_start,
                         __global const uint *vox_count,
                         __global const uint *aux, __global const uint *orient, __global const uint *mref,
                         __global const float *moms, __global const uint *olist, __global const uint *mat,
                         __global float *sggx, __global uint *vmat, __global uint *vox_samples, const int cov,
                         __global const uint *vox_bin, __global const uint *masks, __global const uint *brick_list,
                         __global const int *block_org, __global uint *covocc, const uint DX, const uint DY,
                         __global ulong *lin)
{
    ulong mw[64];  /* lane l's mask: mw[8 l .. 8 l + 8) */
    if (cov) for (int k = 0; k < 64; ++k) mw[k] = 0;
    uint s0[8], cnt[8], nrec[8];  /* cnt: steps (terms) a lane */
    uint maxc = 0u;
    pv_cur8 cur;
    for (int l = 0; l < 8; ++l) {
        uint i = vid[l];
        s0[l] = i != PV_INVALID ? vox_start[i] : 0u;
        nrec[l] = i != PV_INVALID ? vox_count[i] : 0u;
        cnt[l] = i != PV_INVALID ? steps[l] : 0u;
        cur.s[l] = s0[l]; cur.p[l] = cur.pe[l] = 0u; cur.wa[l] = 0u;
        maxc = max(maxc, cnt[l]);
    }
    /* the payloads of the next lanes' first two records a voxel (the next eight voxels this
     * thread fits), random reads (PV_PREFETCH) */
    for (int l = 0; l < 16; ++l) {
        uint v = nxt[l >> 1], k = (uint)(l & 1);
        if (v == PV_INVALID) continue;
        if (k >= vox_count[v]) continue;
        uint s = vox_start[v] + k, a = aux[s];
        if (a & PV_REC_MASK) {
            uint r = mref[s];
            if (pv_is_moments(a)) PV_PREFETCH_LINE(moms + 6 * (size_t)r);
            if (cov) PV_PREFETCH_LINE(masks + 16 * (size_t)r);
        }
    }
    long8 M0 = (long8)(0), M1 = M0, M2 = M0, M3 = M0, M4 = M0, M5 = M0;
    uint8 ns = (uint8)(0u);
    /* pass 0, and the decoded terms of the first steps */
    pv_step8 keep[PV_FIT8_KEEP];
    pv_cur8 mid = cur;  /* the lanes' places after the kept steps: pass 1 goes on from there */
    for (uint r = 0u; r < maxc; ++r) {
        pv_step8 st = pv_fit8_step(r, cnt, &cur, aux, orient, mref, moms, olist, cov, mw, masks);
        if (r < PV_FIT8_KEEP) keep[r] = st;
        if (r + 1u == PV_FIT8_KEEP) mid = cur;
        int8 live = st.live, mom = st.mom;
        ns += live ? st.c : (uint8)(0u);
        float8 w = st.w;
        pv_v8 d = st.d;
        long8 cl = convert_long8(st.c);
        const float8 *m = st.m;
        /* a sample record: count x fix(w d_a d_b); a moment record: fix(m_ab) */
        long8 ml = convert_long8(mom);  /* long lanes select long results */
        long8 t0 = PV_MOM_OR(ml, pv_fix8(m[0]), cl * pv_fix8(w * d.x * d.x));
        long8 t1 = PV_MOM_OR(ml, pv_fix8(m[1]), cl * pv_fix8(w * d.y * d.y));
        long8 t2 = PV_MOM_OR(ml, pv_fix8(m[2]), cl * pv_fix8(w * d.z * d.z));
        long8 t3 = PV_MOM_OR(ml, pv_fix8(m[3]), cl * pv_fix8(w * d.x * d.y));
        long8 t4 = PV_MOM_OR(ml, pv_fix8(m[4]), cl * pv_fix8(w * d.x * d.z));
        long8 t5 = PV_MOM_OR(ml, pv_fix8(m[5]), cl * pv_fix8(w * d.y * d.z));
        const long8 zl = (long8)(0);
        long8 lv = convert_long8(live);  /* -1 where live */
        M0 += lv ? t0 : zl; M1 += lv ? t1 : zl; M2 += lv ? t2 : zl;
        M3 += lv ? t3 : zl; M4 += lv ? t4 : zl; M5 += lv ? t5 : zl;
    }
    pv_s8 S;
    S.xx = convert_float8(M0); S.yy = convert_float8(M1); S.zz = convert_float8(M2);
    S.xy = convert_float8(M3); S.xz = convert_float8(M4); S.yz = convert_float8(M5);
    pv_v8 e[3];
    float8 lam8[3];
    int8 ok;
    pv_eigen_axes8(S, e, lam8, &ok);
#ifdef PV_FIT_JACOBI
    ok = (int8)(0);  /* every lane by Jacobi, as voxel_fit with this option */
#endif
    {   /* the lanes the power steps left to Jacobi, and those whose axes pv_fit_canon may set */
        int okv[8] __attribute__((aligned(32))), cav[8] __attribute__((aligned(32)));
        *(int8 *)okv = ok;
        *(int8 *)cav = pv_fit_canon_lanes8(S, lam8);
        int any = 0;
        for (int l = 0; l < 8; ++l) any |= !okv[l] | cav[l];
        if (any) {
            float ex[3][8] __attribute__((aligned(32))), ey[3][8] __attribute__((aligned(32))), ez[3][8] __attribute__((aligned(32)));
            float sv[6][8] __attribute__((aligned(32)));
            *(float8 *)sv[0] = S.xx; *(float8 *)sv[1] = S.yy; *(float8 *)sv[2] = S.zz;
            *(float8 *)sv[3] = S.xy; *(float8 *)sv[4] = S.xz; *(float8 *)sv[5] = S.yz;
            float lv[3][8] __attribute__((aligned(32)));
            for (int k = 0; k < 3; ++k) {
                *(float8 *)ex[k] = e[k].x; *(float8 *)ey[k] = e[k].y; *(float8 *)ez[k] = e[k].z; *(float8 *)lv[k] = lam8[k];
            }
            for (int l = 0; l < 8; ++l) {
                if (okv[l] && !cav[l]) continue;
                pv_sggx Sl = pv_sggx_make(sv[0][l], sv[1][l], sv[2][l], sv[3][l], sv[4][l], sv[5][l]);
                pv_vec3 el[3];
                float lam3[3];
                if (okv[l]) {
                    for (int k = 0; k < 3; ++k) { el[k] = pv_v3(ex[k][l], ey[k][l], ez[k][l]); lam3[k] = lv[k][l]; }
                } else {
                    pv_eigen_sym3(Sl, lam3, el);
                }
                pv_fit_canon(Sl, lam3, el);
                for (int k = 0; k < 3; ++k) { ex[k][l] = el[k].x; ey[k][l] = el[k].y; ez[k][l] = el[k].z; }
            }
            for (int k = 0; k < 3; ++k) e[k] = pv_v8_make(*(float8 *)ex[k], *(float8 *)ey[k], *(float8 *)ez[k]);
        }
    }
    /* pass 1: sum w |e_k . d| a sample, fix(sqrt(tr(m) e_k^T m e_k)) a moment record */
    long8 P[3] = {(long8)(0), (long8)(0), (long8)(0)};
    for (uint r = 0u; r < maxc; ++r) {  /* the kept steps, or read and decoded again */
        pv_step8 st = r < PV_FIT8_KEEP ? keep[r] : pv_fit8_step(r, cnt, &mid, aux, orient, mref, moms, olist, 0, mw, masks);
        int8 live = st.live, mom = st.mom;
        float8 w = st.w;
        pv_v8 d = st.d;
        long8 cl = convert_long8(st.c);
        const float8 *m = st.m;
        long8 lv = convert_long8(live), ml = convert_long8(mom);
        for (int k = 0; k < 3; ++k) {
            long8 t = PV_MOM_OR(ml, pv_fix_proj8(m, e[k]), cl * pv_fix8(w * pv_abs8(pv_dot8(e[k], d))));
            P[k] += lv ? t : (long8)(0);
        }
    }
    /* pv_sggx_from_axes */
    float8 sk[3] = {convert_float8(P[0]), convert_float8(P[1]), convert_float8(P[2])};
    float8 smax = sk[0] > sk[1] ? sk[0] : sk[1];
    smax = smax > sk[2] ? smax : sk[2];
    pv_s8 R;
    R.xx = R.yy = R.zz = R.xy = R.xz = R.yz = (float8)(0.0f);
    for (int k = 0; k < 3; ++k) {
        float8 lo = PV_SGGX_EPS * smax;
        float8 s = (sk[k] > lo ? sk[k] : lo) / smax;
        float8 l = s * s;
        pv_v8 v = e[k];
        R.xx += l * v.x * v.x; R.yy += l * v.y * v.y; R.zz += l * v.z * v.z;
        R.xy += l * v.x * v.y; R.xz += l * v.x * v.z; R.yz += l * v.y * v.z;
    }
    int8 none = !(smax > 0.0f);
    R.xx = none ? (float8)(1.0f) : R.xx; R.yy = none ? (float8)(1.0f) : R.yy; R.zz = none ? (float8)(1.0f) : R.zz;
    R.xy = none ? (float8)(0.0f) : R.xy; R.xz = none ? (float8)(0.0f) : R.xz; R.yz = none ? (float8)(0.0f) : R.yz;
    float rv[6][8] __attribute__((aligned(32)));
    uint nsv[8] __attribute__((aligned(32)));
    *(float8 *)rv[0] = R.xx; *(float8 *)rv[1] = R.yy; *(float8 *)rv[2] = R.zz;
    *(float8 *)rv[3] = R.xy; *(float8 *)rv[4] = R.xz; *(float8 *)rv[5] = R.yz;
    *(uint8 *)nsv = ns;
    for (int l = 0; l < 8; ++l) {
        uint i = vid[l];
        if (i == PV_INVALID) continue;
        for (int k = 0; k < 6; ++k) sggx[6 * (size_t)i + k] = rv[k][l];
        vox_samples[i] = nsv[l];
#ifdef PV_MATERIALS
        pv_fit_material(i, s0[l], s0[l] + nrec[l], aux, mat, vmat);
#endif
        if (cov) {
            covocc[i] = pv_cover_pack(mw + 8 * l);
            lin[i] = pv_voxel_lin(vox_bin[i], brick_list, block_org, DX, DY);
        }
    }
}

/* Voxels a work-item (the host's -DPV_FIT8_WINDOW, a multiple of 8): it fits them eight at
 * a time, the eight lanes stepping together through as many record steps as the lane with
 * most records has; so the window's voxels go to the lanes in order of their record count
 * (a stable counting sort), and lanes of one step have like counts. A lane's results
 * depend on its own voxel only: any window gives the same bits. */
#ifndef PV_FIT8_WINDOW
#define PV_FIT8_WINDOW 8
#endif
#define PV_FIT8_BUCKETS 17  /* steps 0 .. 15, and 16 or more (with lists: steps / 4) */

/* The steps of voxel i: its records, or with PV_LIST_RECORDS its terms (a list's runs) */
PV_FN uint pv_fit8_steps(uint i, __global const uint *vox_start, __global const uint *vox_count,
                         __global const uint *aux, __global const uint *orient, __global const uint *olist)
{
#ifdef PV_LIST_RECORDS
    uint t = 0u, s0 = vox_start[i], s1 = s0 + vox_count[i];
    for (uint s = s0; s < s1; ++s) { uint a = aux[s]; t += pv_is_list(a) ? pv_rec_count(a) : 1u; }
    return t;
#else
    return vox_count[i];
#endif
}
#ifdef PV_LIST_RECORDS
#define PV_FIT8_BUCKET(t) min((t) >> 2, (uint)(PV_FIT8_BUCKETS - 1))
#else
#define PV_FIT8_BUCKET(t) min((t), (uint)(PV_FIT8_BUCKETS - 1))
#endif

PV_FN void pv_fit8(const uint n_vox, __global const uint *vox_start, __global const uint *vox_count,
                   __global const uint *aux, __global const uint *orient, __global const uint *mref,
                   __global const float *moms, __global const uint *olist, __global const uint *mat, __global float *sggx,
                   __global uint *vmat, __global uint *vox_samples, const int cov, __global const uint *vox_bin,
                   __global const uint *masks, __global const uint *brick_list, __global const int *block_org,
                   __global uint *covocc, const uint DX, const uint DY, __global ulong *lin)
{
    const uint w0 = PV_FIT8_WINDOW * get_global_id(0);
    if (w0 >= n_vox) return;
    const uint n = min((uint)PV_FIT8_WINDOW, n_vox - w0);
    uint ord[PV_FIT8_WINDOW + 8];  /* the window's voxels by steps; then the next window's first eight */
    uint stp[PV_FIT8_WINDOW], ost[PV_FIT8_WINDOW];  /* steps a voxel, in window and in ord order */
    for (uint j = 0u; j < n; ++j) stp[j] = pv_fit8_steps(w0 + j, vox_start, vox_count, aux, orient, olist);
    if (PV_FIT8_WINDOW == 8) {
        for (uint j = 0u; j < n; ++j) { ord[j] = w0 + j; ost[j] = stp[j]; }
    } else {
        uint start[PV_FIT8_BUCKETS];
        for (int b = 0; b < PV_FIT8_BUCKETS; ++b) start[b] = 0u;
        for (uint j = 0u; j < n; ++j) ++start[PV_FIT8_BUCKET(stp[j])];
        uint acc = 0u;
        for (int b = 0; b < PV_FIT8_BUCKETS; ++b) { uint c = start[b]; start[b] = acc; acc += c; }
        for (uint j = 0u; j < n; ++j) { uint q = start[PV_FIT8_BUCKET(stp[j])]++; ord[q] = w0 + j; ost[q] = stp[j]; }
    }
    for (uint j = n; j < (uint)PV_FIT8_WINDOW; ++j) { ord[j] = PV_INVALID; ost[j] = 0u; }
    for (uint j = 0u; j < 8u; ++j) {  /* the next work-item's first voxels (prefetched by the last step) */
        uint v = w0 + PV_FIT8_WINDOW + j;
        ord[PV_FIT8_WINDOW + j] = v < n_vox ? v : PV_INVALID;
    }
    for (uint j = 0u; j < n; j += 8u)
        pv_fit8_lanes(ord + j, ost + j, ord + j + 8u, vox_start, vox_count, aux, orient, mref, moms, olist, mat, sggx, vmat,
                      vox_samples, cov, vox_bin, masks, brick_list, block_org, covocc, DX, DY, lin);
}

__kernel void voxel_fit8(const uint n_vox, __global const uint *vox_start, __global const uint *vox_count,
                         __global const uint *aux, __global const uint *orient, __global const uint *mref,
                         __global const float *moms, __global const uint *olist, __global const uint *mat,
                         __global float *sggx, __global uint *vmat, __global uint *vox_samples)
{
    pv_fit8(n_vox, vox_start, vox_count, aux, orient, mref, moms, olist, mat, sggx, vmat, vox_samples, 0, 0, 0, 0, 0, 0,
            0u, 0u, 0);
}

/* voxel_fit8 and voxel_coverage in one pass over the records (the arguments of both) */
__kernel void voxel_fit8_cov(const uint n_vox, __global const uint *vox_start, __global const uint *vox_count,
                             __global const uint *aux, __global const uint *orient, __global const uint *mref,
                             __global const float *moms, __global const uint *olist, __global const uint *mat,
                             __global float *sggx, __global uint *vmat, __global uint *vox_samples, __global const uint *vox_bin,
                             __global const uint *masks, __global const uint *brick_list,
                             __global const int *block_org, __global uint *covocc, const uint DX, const uint DY,
                             __global ulong *lin)
{
    pv_fit8(n_vox, vox_start, vox_count, aux, orient, mref, moms, olist, mat, sggx, vmat, vox_samples, 1, vox_bin, masks,
            brick_list, block_org, covocc, DX, DY, lin);
}

/* ---- One voxel a work-item, eight terms a step (CPU devices, scenes without moments) ----
 * voxel_fit's sums for voxels of many terms (a normal map's orientation lists: helmet at
 * 512, ~60 runs a voxel): the work-item walks its voxel's records and lists, queues each
 * term (orientation, count, weight) and adds eight at a time in float8 / long8 lanes, the
 * terms pv_fit_run adds (integer sums: the order and grouping do not change the bits); the
 * eigenvectors, pass 1 and the lobe as voxel_fit. Where voxel_fit8's lanes each follow a
 * voxel and gather one term a lane a step, these lanes read one voxel's consecutive runs. */
#ifdef PV_NO_MOMENTS
#ifndef PV_TERMS_AHEAD
#define PV_TERMS_AHEAD 12u
#endif
#ifndef PV_TERMS_KEEP
#define PV_TERMS_KEEP 32  /* groups of eight terms pass 0 keeps decoded for pass 1 */
#endif
typedef struct { pv_v8 d; float8 w; long8 c; } pv_tg8;
typedef struct { uint o[8] __attribute__((aligned(32))), c[8] __attribute__((aligned(32))),
                 w[8] __attribute__((aligned(32))); uint n, groups; pv_tg8 *keep; } pv_tq8;

/* Eight terms (directions o, weights w, counts cl; a count-0 lane adds nothing) into acc
 * (pass 0: the six second-moment sums; pass 1: the three projected areas along E); pass 0
 * keeps the group's decoded terms for pass 1 while there is room. */
PV_FN __attribute__((always_inline)) void pv_tg8_add(pv_tq8 *q, uint8 o, float8 w, long8 cl, const int pass,
                                                     const pv_v8 *E, long8 *acc)
{
    pv_v8 d = pv_oct_decode8(o);
    if (pass == 0 && q->groups < PV_TERMS_KEEP) { q->keep[q->groups].d = d; q->keep[q->groups].w = w; q->keep[q->groups].c = cl; }
    q->groups += 1u;
    if (pass == 0) {
        acc[0] += cl * pv_fix8(w * d.x * d.x); acc[1] += cl * pv_fix8(w * d.y * d.y);
        acc[2] += cl * pv_fix8(w * d.z * d.z); acc[3] += cl * pv_fix8(w * d.x * d.y);
        acc[4] += cl * pv_fix8(w * d.x * d.z); acc[5] += cl * pv_fix8(w * d.y * d.z);
    } else {
        for (int k = 0; k < 3; ++k) acc[k] += cl * pv_fix8(w * pv_abs8(pv_dot8(E[k], d)));
    }
}

/* The queued terms into acc, and the queue emptied; lanes from q->n on count 0. */
PV_FN void pv_tq8_add(pv_tq8 *q, const int pass, const pv_v8 *E, long8 *acc)
{
    for (uint l = q->n; l < 8u; ++l) { q->o[l] = 0u; q->c[l] = 0u; q->w[l] = 0u; }
    q->n = 0u;
    pv_tg8_add(q, *(const uint8 *)q->o, convert_float8(*(const uint8 *)q->w) * (1.0f / 65535.0f),
               convert_long8(*(const uint8 *)q->c), pass, E, acc);
}

PV_FN void pv_tq8_push(pv_tq8 *q, uint o, uint c, uint wq, const int pass, const pv_v8 *E, long8 *acc)
{
    uint n = q->n;
    if (n && q->o[n - 1u] == o && q->w[n - 1u] == wq) {  /* a run: one term, its count x the term */
        q->c[n - 1u] += c;
        return;
    }
    if (n == 8u) { pv_tq8_add(q, pass, E, acc); n = 0u; }
    q->o[n] = o; q->c[n] = c; q->w[n] = wq;
    q->n = n + 1u;
}

PV_FN long pv_hsum8(long8 v)
{
    long4 h = v.lo + v.hi;
    long2 g = h.lo + h.hi;
    return g.lo + g.hi;
}

/* One pass over voxel [s0, s1)'s records: every term into acc (and with cov, pass 0, the
 * records' cells into mw) */
PV_FN uint pv_terms_pass(uint s0, uint s1, __global const uint *aux, __global const uint *orient,
                         __global const uint *mref, __global const uint *olist, const int pass, const pv_v8 *E,
                         long8 *acc, const int cov, ulong *mw, __global const uint *masks, pv_tg8 *keep)
{
    pv_tq8 q;
    q.n = 0u; q.groups = 0u; q.keep = keep;
    for (uint s = s0; s < s1; ++s) {
        uint a = aux[s], o = orient[s];
        if (cov && pass == 0) pv_cover_add(mw, a, (a & PV_REC_MASK) ? mref[s] : 0u, masks);
#ifdef PV_LIST_RECORDS
        if (pv_is_list(a)) {
            uint p = o, pe = o + pv_rec_count(a), wq = a >> 16;
#ifndef PV_LIST_QUEUED
            /* the queue filled from the list, then the list's whole groups of eight words
             * straight from olist, one sample a lane (no queue, no run test: a run's count x
             * its term is the same integer sum), and the rest queued */
            while (p < pe && q.n > 0u && q.n < 8u) { pv_tq8_push(&q, olist[p], 1u, wq, pass, E, acc); ++p; }
            if (pe - p >= 8u) {
                if (q.n) pv_tq8_add(&q, pass, E, acc);
                float8 w = (float8)((float)wq * (1.0f / 65535.0f));
                for (; pe - p >= 8u; p += 8u) pv_tg8_add(&q, vload8(0, olist + p), w, (long8)(1), pass, E, acc);
            }
#endif
            for (; p < pe; ++p) pv_tq8_push(&q, olist[p], 1u, wq, pass, E, acc);
            continue;
        }
#endif
        pv_tq8_push(&q, o, pv_rec_count(a), a >> 16, pass, E, acc);
    }
    if (q.n) pv_tq8_add(&q, pass, E, acc);
    return q.groups;
}

PV_FN void pv_fit_terms(const uint n_vox, __global const uint *vox_start, __global const uint *vox_count,
                        __global const uint *aux, __global const uint *orient, __global const uint *mref,
                        __global const uint *olist, __global const uint *mat, __global float *sggx,
                        __global uint *vmat, __global uint *vox_samples, const int cov, __global const uint *vox_bin,
                        __global const uint *masks, __global const uint *brick_list, __global const int *block_org,
                        __global uint *covocc, const uint DX, const uint DY, __global ulong *lin)
{
    uint i = get_global_id(0);
    if (i >= n_vox) return;
    uint s0 = vox_start[i], s1 = s0 + vox_count[i];
#ifdef PV_PREFETCH
    /* the lists and masks of the voxel PV_TERMS_AHEAD on (a work-group's work-items run in
     * turn on a CPU device): random reads, each a miss the walk would wait on */
    if (i + PV_TERMS_AHEAD < n_vox) {
        uint v = i + PV_TERMS_AHEAD, t0 = vox_start[v], t1 = t0 + min(vox_count[v], 16u);
        for (uint s = t0; s < t1; ++s) {
            uint a = aux[s];
            if (!(a & PV_REC_MASK)) continue;
#ifdef PV_LIST_RECORDS
            if (pv_is_list(a)) {  /* its first and last words (a list may straddle two lines) */
                PV_PREFETCH_LINE(olist + orient[s]);
                PV_PREFETCH_LINE(olist + orient[s] + pv_rec_count(a) - 1u);
            }
#endif
            if (cov) PV_PREFETCH_LINE(masks + 16 * (size_t)mref[s]);
        }
    }
#endif
    uint ns = 0u;
    for (uint s = s0; s < s1; ++s) ns += pv_rec_count(aux[s]);
    vox_samples[i] = ns;
    ulong mw[8] = {0, 0, 0, 0, 0, 0, 0, 0};
    long8 acc[6] = {(long8)(0), (long8)(0), (long8)(0), (long8)(0), (long8)(0), (long8)(0)};
    pv_v8 E[3];
    pv_tg8 keep[PV_TERMS_KEEP];  /* pass 0's decoded groups, which pass 1 adds again along e */
    uint groups = pv_terms_pass(s0, s1, aux, orient, mref, olist, 0, E, acc, cov, mw, masks, keep);
    long M[6];
    for (int k = 0; k < 6; ++k) M[k] = pv_hsum8(acc[k]);
    pv_vec3 e[3];
    pv_fit_axes(M, e);
    for (int k = 0; k < 3; ++k) { E[k] = pv_v8_make((float8)(e[k].x), (float8)(e[k].y), (float8)(e[k].z)); acc[k] = (long8)(0); }
    if (groups <= PV_TERMS_KEEP) {  /* the same groups, the same terms */
        for (uint g = 0u; g < groups; ++g)
            for (int k = 0; k < 3; ++k)
                acc[k] += keep[g].c * pv_fix8(keep[g].w * pv_abs8(pv_dot8(E[k], keep[g].d)));
    } else {
        pv_terms_pass(s0, s1, aux, orient, mref, olist, 1, E, acc, 0, mw, masks, keep);
    }
    float sk[3] = {(float)pv_hsum8(acc[0]), (float)pv_hsum8(acc[1]), (float)pv_hsum8(acc[2])};
    pv_sggx_store(sggx, i, pv_sggx_from_axes(e, sk));
#ifdef PV_MATERIALS
    pv_fit_material(i, s0, s1, aux, mat, vmat);
#endif
    if (cov) {
        covocc[i] = pv_cover_pack(mw);
        lin[i] = pv_voxel_lin(vox_bin[i], brick_list, block_org, DX, DY);
    }
}

__kernel void voxel_fit_terms(const uint n_vox, __global const uint *vox_start, __global const uint *vox_count,
                              __global const uint *aux, __global const uint *orient, __global const uint *mref,
                              __global const float *moms, __global const uint *olist, __global const uint *mat,
                              __global float *sggx, __global uint *vmat, __global uint *vox_samples)
{
    pv_fit_terms(n_vox, vox_start, vox_count, aux, orient, mref, olist, mat, sggx, vmat, vox_samples, 0, 0, 0, 0, 0,
                 0, 0u, 0u, 0);
}

/* voxel_fit_terms and voxel_coverage in one pass over the records (voxel_fit8_cov's arguments) */
__kernel void voxel_fit_terms_cov(const uint n_vox, __global const uint *vox_start, __global const uint *vox_count,
                                  __global const uint *aux, __global const uint *orient, __global const uint *mref,
                                  __global const float *moms, __global const uint *olist, __global const uint *mat,
                                  __global float *sggx, __global uint *vmat, __global uint *vox_samples,
                                  __global const uint *vox_bin, __global const uint *masks,
                                  __global const uint *brick_list, __global const int *block_org,
                                  __global uint *covocc, const uint DX, const uint DY, __global ulong *lin)
{
    pv_fit_terms(n_vox, vox_start, vox_count, aux, orient, mref, olist, mat, sggx, vmat, vox_samples, 1, vox_bin,
                 masks, brick_list, block_org, covocc, DX, DY, lin);
}
#endif
