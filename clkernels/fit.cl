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
#include <pv/sggx.h>
#include <pv/tri.h>
#include <pv/grid.h>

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
PV_FN void pv_fit_pass(const __global uint *aux, const __global uint *orient, const __global uint *mref,
                       const __global float *moms, uint s0, uint s1, const int pass, const pv_vec3 *e, long *acc,
                       float *cw, pv_vec3 *cd, long *cr, uint *n_runs, uint *cm, uint *n_mom)
{
    uint run_w = 0u, run_o = 0u, nr = 0u, nm = 0u;
    long run = 0;
    for (uint s = s0; s <= s1; ++s) {
        uint wq = 0u, o = 0u, c = 0u;
        if (s < s1) {
            uint a = aux[s];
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
        if (run > 0) {
            float w = (float)run_w * (1.0f / 65535.0f);
            pv_vec3 d = pv_oct_decode(run_o);
            if (pass == 0) {
                acc[0] += run * pv_fix(w * d.x * d.x); acc[1] += run * pv_fix(w * d.y * d.y);
                acc[2] += run * pv_fix(w * d.z * d.z); acc[3] += run * pv_fix(w * d.x * d.y);
                acc[4] += run * pv_fix(w * d.x * d.z); acc[5] += run * pv_fix(w * d.y * d.z);
                if (nr < PV_FIT_RUNS) { cw[nr] = w; cd[nr] = d; cr[nr] = run; }
                nr += (nr <= PV_FIT_RUNS);
            } else {
                acc[0] += run * pv_fix(w * pv_fabsf(pv_dot3(e[0], d)));
                acc[1] += run * pv_fix(w * pv_fabsf(pv_dot3(e[1], d)));
                acc[2] += run * pv_fix(w * pv_fabsf(pv_dot3(e[2], d)));
            }
        }
        run_w = wq; run_o = o; run = c;
    }
    if (pass == 0) { *n_runs = nr; *n_mom = nm; }
}

__kernel void voxel_fit(const uint n_vox,
                        __global const uint *vox_start,
                        __global const uint *vox_count, /* (n_vox,) records a voxel */
                        __global const uint *aux,       /* (n_records,) sorted by voxel */
                        __global const uint *orient,
                        __global const uint *mref,      /* (n_records,) payload slot of PV_REC_MASK records */
                        __global const float *moms,     /* (n_payloads, 6) moment records' sums, or NULL */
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
    pv_fit_pass(aux, orient, mref, moms, s0, s1, 0, e, M, cw, cd, cr, &nr, cm, &nm);
    pv_sggx Mf = pv_sggx_make((float)M[0], (float)M[1], (float)M[2], (float)M[3], (float)M[4], (float)M[5]);
#ifdef PV_FIT_JACOBI
    float lam[3];
    pv_eigen_sym3(Mf, lam, e);
#else
    pv_eigen_axes3(Mf, e);
#endif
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
        pv_fit_pass(aux, orient, mref, moms, s0, s1, 1, e, P, cw, cd, cr, &nr, cm, &nm);
    }
    float sk[3] = {(float)P[0], (float)P[1], (float)P[2]};
    pv_sggx_store(sggx, i, pv_sggx_from_axes(e, sk));
#ifdef PV_MATERIALS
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
#endif
}
