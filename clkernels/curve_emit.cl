/* curve_emit.cl: stage 2c (paper §3.2, Table 1): sample emission along Catmull-Rom curves.
 *
 * One work-item a chunk of PV_CHUNK consecutive samples of one node (a piece j of k of one
 * span; the host lists the chunks): it reads the node's span once, places its samples
 * eight at a time in float8 (PoCL does not vectorize the loop over work-items of this
 * kernel; OpenCL vector types vectorize on every device), then walks them in order and
 * merges each run of samples in one voxel into records (below). The node's block
 * is fixed per chunk when its grown box meets one block (the common case), else looked up
 * in the hash set per sample (the _multi kernels). Sample s of a node with n_d cross-section points is point
 * p = s mod n_d of step it = s / n_d, at the span parameter
 *     t = (j + (it + 1/2) / n_t) / k               (adaptive), or
 *     t = (first + it + 1/2) / subdivisions        (fixed: the span's samples, pv_piece_first),
 * where the tangent is T = c'(t)/|c'(t)| and the normal N is the linear blend of the end
 * points' frame normals (crimp directions or parallel transport, from the host), made
 * perpendicular to T. With n_d > 1 (a curve wider than the spacing) the point lies on the
 * cross-section disc of radius r(t) at
 *     c(t) + r sqrt((p + 1/2) / n_d) (cos_q N + sin_q B),   B = T x N,
 * (cos_q, sin_q) = disc[p + it]: a sunflower (Vogel) set whose angles are multiples of
 * the golden angle, so the offset `it` turns each step's disc by one more golden angle;
 * the host tabulates the angles, keeping trigonometry out of the bit-exact path.
 * Weight per sample, in (0, 1]: the arc length it stands for over the spacing,
 * |c'(t)| dt * 8 rate (dt the parameter step), clamped to 1, times, for disc points, the
 * disc area per point over spacing^2, clamped to 1; quantised as floor(65535 w + 1/2). A
 * voxel's moments are thus length-weighted for thin curves and volume-weighted for filled
 * ones, as triangles are area-weighted. Keys, L3 index, aux, orientation, material and
 * brick flags follow emit.cl; a sample in another batch's block is that batch's. */
/* No fused multiply-adds: sample positions must be the same bits on every device and in
 * the numpy reference (pyvox/reference/voxelize_curves.py). */
#pragma OPENCL FP_CONTRACT OFF
#include <pv/curve.h>
#include <pv/grid.h>

#ifndef PV_CHUNK
#define PV_CHUNK 64
#endif
#if PV_CHUNK > 256
#error "PV_CHUNK > 256: a group's kept sample indices are uchar"
#endif


/* Builtin-free helpers (PoCL does not inline fabs/fmin/floor/copysign, and a call stops
 * the work-item loop from vectorizing; see pv_ifloor in pv/common.h). */
PV_FN float pv_absf(float x) { return x < 0.0f ? -x : x; }
PV_FN float pv_minf(float a, float b) { return a < b ? a : b; }
/* pv_oct_encode (pv/tri.h) without builtins: the same code for every unit vector but those
 * with a signed zero on the fold (where both codes decode to one direction). */
PV_FN uint pv_oct_encode_v(pv_vec3 n)
{
    float s = pv_absf(n.x) + pv_absf(n.y) + pv_absf(n.z);
    float x = n.x / s, y = n.y / s;
    if (n.z < 0.0f) {
        float ox = (1.0f - pv_absf(y)) * (x < 0.0f ? -1.0f : 1.0f);
        float oy = (1.0f - pv_absf(x)) * (y < 0.0f ? -1.0f : 1.0f);
        x = ox; y = oy;
    }
    float fx = x * 0.5f + 0.5f, fy = y * 0.5f + 0.5f;
    fx = fx < 0.0f ? 0.0f : (fx > 1.0f ? 1.0f : fx);
    fy = fy < 0.0f ? 0.0f : (fy > 1.0f ? 1.0f : fy);
    uint qx = (uint)(fx * PV_OCT_SCALE + 0.5f), qy = (uint)(fy * PV_OCT_SCALE + 0.5f);
    return (s > 0.0f) ? (qx | (qy << 16)) : 0x7fff7fffu;
}

/* The curve records (pv/grid.h): a chunk's samples in one voxel are one group (a run of a
 * fiber through the voxel; for a curve that fills its disc, the disc points of the chunk's
 * steps that fall in it). A group of fewer than PV_RUN_MIN samples is written as that many
 * one-sample records (the weight and octahedral orientation of each); a larger one as one
 * moment record: its sample count, its 512-bit L3 mask and the six sums m = sum w T T^T of
 * its samples (float32, in sample order) at masks[16 mref] and moms[6 mref], with aux's
 * weight field 0 (a sample's quantised weight is at least 1, so the field tells the kinds
 * apart). The fit (fit.cl) adds the record's m to the voxel's second moment and
 * sqrt(tr(m) e^T m e) to its projected area along e, where a sample adds w |e . T|: equal
 * when the group's |e . T| are equal (a straight run), an upper bound (Cauchy-Schwarz)
 * otherwise, and one term a group instead of one a sample. A group is the chunk's samples
 * in one voxel whatever else the chunk holds, so a batch (which skips another batch's
 * samples) forms the same groups as a single pass: the volume does not depend on batching.
 * -DPV_RUN_MIN=65u (over a chunk) writes every sample as its own record. */
#ifndef PV_RUN_MIN
#define PV_RUN_MIN 3u
#endif
#define PV_RUN_KEEP (PV_RUN_MIN - 1u)           /* the samples a group keeps for one-sample records */

/* Chunks a work-item takes (the host's -DPV_CURVE_ITEMS: 8 on a CPU device, whose atomic
 * slot reservations contend between threads, 1 elsewhere). Their groups collect in one
 * table of PV_CURVE_GCAP and go out together (pv_curve_flush): one pair of atomics for
 * several chunks. A group never spans chunks (each chunk's search starts past the groups
 * before it), so the records are those of a work-item a chunk. */
#ifndef PV_CURVE_ITEMS
#define PV_CURVE_ITEMS 1
#endif
#define PV_CURVE_GCAP (PV_CURVE_ITEMS > 1 ? 2 * PV_CHUNK : PV_CHUNK)

typedef struct {
    uint ng;                                   /* groups held */
    uint gk[PV_CURVE_GCAP], gc[PV_CURVE_GCAP], gbf[PV_CURVE_GCAP], gmat[PV_CURVE_GCAP];
    uint gl3[PV_CURVE_GCAP][PV_RUN_KEEP], gwq[PV_CURVE_GCAP][PV_RUN_KEEP], go[PV_CURVE_GCAP][PV_RUN_KEEP];
    uchar gsi[PV_CURVE_GCAP][PV_RUN_KEEP];  /* the kept samples' index in their chunk (go is encoded at its end) */
    uint gmask[PV_CURVE_GCAP][16];
    float gm[PV_CURVE_GCAP][6];
} pv_cgroups;

#define PV_CEMIT_ARGS \
    const uint r0, const uint r1, __global const uint *table, __global const uint *slot_rank, \
    const uint cap_mask, const uint NBX, const uint NBY, __global const int *block_org, \
    const int DX, const int DY, const int DZ, \
    __global const float *cp, __global const int *corg, __global const uint *seg, __global const uint *node_seg, \
    __global const uint *node_part, __global const uint *pack, __global const float *radius, \
    __global const float *normals, __global const float *disc, const float rate8, \
    const uint subdivisions, const int use_normals, __global const uint *seg_mat, \
    __global uint *skey, __global uint *aux, __global uint *orient, __global uint *mat, __global uint *mref, \
    __global uint *masks, __global float *moms, const uint mask_cap, __global uint *counters, __global uint *brick_flag

#define PV_CEMIT_PASS r0, r1, table, slot_rank, cap_mask, NBX, NBY, block_org, DX, DY, DZ, cp, corg, seg, node_seg, \
    node_part, pack, radius, normals, disc, rate8, subdivisions, use_normals, seg_mat, skey, aux, orient, mat, mref, \
    masks, moms, mask_cap, counters, brick_flag

/* The chunk [j0, j0 + PV_CHUNK) of node `node`, merged into records. Three flags, constants
 * after inlining, pick the code a kernel needs: lookup (0: the block is lb_fixed; 1: from
 * the hash set per sample), frame (1: N, B, radius and disc are read: orientation "normals"
 * or n_d > 1; 0: n_d = 1) and split (1: node_seg / node_part are read; 0: node i is span i,
 * whole). The node's span, end normals and radii are read once a chunk. */
PV_FN void pv_emit_curve_chunk(uint node, uint j0, uint lb_fixed, const int lookup, const int frame, const int split,
                               pv_cgroups *G, PV_CEMIT_ARGS)
{
    uint sg = node, part = 0x10000u;
    if (split) { sg = node_seg[node]; part = node_part[node]; }
    uint pj = part & 0xffffu, pk = part >> 16;
    uint nt = pack[node] & 0xffffu, nd = pack[node] >> 16;
    uint n = nt * nd, j1 = min(j0 + PV_CHUNK, n);
    uint i1 = seg[4 * sg + 1], i2 = seg[4 * sg + 2];
    int o[3];  /* the span's origin cell (pv/curve.h): positions below are from it */
    pv_span sp = pv_load_span_at(cp, corg, seg, sg, o);
    const int cox = o[0], coy = o[1], coz = o[2];
    uint first = split ? pv_piece_first(pj, pk, subdivisions ? subdivisions : 1u) : 0u;
    float len_scale = subdivisions ? rate8 / (float)subdivisions : rate8 / (float)(nt * pk);
    pv_vec3 na = pv_v3(0.0f, 0.0f, 1.0f), nb = na;
    float ra = 0.0f, rb = 0.0f;
    if (frame) { na = pv_load3(normals, i1); nb = pv_load3(normals, i2); ra = radius[i1]; rb = radius[i2]; }
    /* pass 1: each sample's position, orientation, weight and moment products and, in a
     * chunk of one block without a frame, its voxel and L3 cell: eight samples a step in
     * float8, or one at a time where N, B and the disc are read (frame kernels) */
#define PV_A8 __attribute__((aligned(32)))  /* whole float8 / uint8 stores (PoCL's vstore8 is a call) */
    float sqx[PV_CHUNK] PV_A8, sqy[PV_CHUNK] PV_A8, sqz[PV_CHUNK] PV_A8;
    float sox[PV_CHUNK] PV_A8, soy[PV_CHUNK] PV_A8, soz[PV_CHUNK] PV_A8;
    uint swq[PV_CHUNK] PV_A8, slv[PV_CHUNK] PV_A8, sl3[PV_CHUNK] PV_A8;
    /* each sample's w T T^T with its quantised weight (as a one-sample record carries it) */
    float sm[6][PV_CHUNK] PV_A8;
    int bx = 0, by = 0, bz = 0;
    if (!lookup && !frame) { bx = block_org[3 * lb_fixed]; by = block_org[3 * lb_fixed + 1]; bz = block_org[3 * lb_fixed + 2]; }
    uint cnt = j1 > j0 ? j1 - j0 : 0u;
    if (!frame) {  /* the scalar loop below (with frame = 0), lane for lane */
        const uint8 lane = (uint8)(0u, 1u, 2u, 3u, 4u, 5u, 6u, 7u);
        const float8 one = (float8)(1.0f);
        for (uint i0 = 0u; i0 < cnt; i0 += 8u) {
            uint8 it = (uint8)(j0 + i0) + lane;
            float8 num_f = convert_float8(it + (uint8)(first)) + 0.5f;
            float8 num_a = (float)pj + (convert_float8(it) + 0.5f) / (float)nt;
            float8 t = subdivisions ? num_f / (float)subdivisions : num_a / (float)pk;
            float8 cx = sp.p1.x + (sp.a1.x + (sp.a2.x + sp.a3.x * t) * t) * t;
            float8 cy = sp.p1.y + (sp.a1.y + (sp.a2.y + sp.a3.y * t) * t) * t;
            float8 cz = sp.p1.z + (sp.a1.z + (sp.a2.z + sp.a3.z * t) * t) * t;
            float8 dx = sp.a1.x + (sp.a2.x * 2.0f + sp.a3.x * 3.0f * t) * t;
            float8 dy = sp.a1.y + (sp.a2.y * 2.0f + sp.a3.y * 3.0f * t) * t;
            float8 dz = sp.a1.z + (sp.a2.z * 2.0f + sp.a3.z * 3.0f * t) * t;
            float8 l2 = dx * dx + dy * dy + dz * dz;
            float8 speed = sqrt(l2);
            float8 w = speed * len_scale;
            w = w < one ? w : one;
            float8 inv = one / speed;
            int8 ok = l2 > 1e-30f;
            float8 ox = ok ? dx * inv : (float8)(0.0f), oy = ok ? dy * inv : (float8)(0.0f);
            float8 oz = ok ? dz * inv : one;
            *(float8 *)(sox + i0) = ox; *(float8 *)(soy + i0) = oy; *(float8 *)(soz + i0) = oz;
            uint8 wq = convert_uint8(w * 65535.0f + 0.5f);
            wq = wq < (uint8)(1u) ? (uint8)(1u) : wq;
            wq = wq > (uint8)(65535u) ? (uint8)(65535u) : wq;
            *(uint8 *)(swq + i0) = wq;
            float8 wf = convert_float8(wq) * (1.0f / 65535.0f);
            *(float8 *)(sm[0] + i0) = wf * ox * ox; *(float8 *)(sm[1] + i0) = wf * oy * oy; *(float8 *)(sm[2] + i0) = wf * oz * oz;
            *(float8 *)(sm[3] + i0) = wf * ox * oy; *(float8 *)(sm[4] + i0) = wf * ox * oz; *(float8 *)(sm[5] + i0) = wf * oy * oz;
            *(float8 *)(sqx + i0) = cx; *(float8 *)(sqy + i0) = cy; *(float8 *)(sqz + i0) = cz;
            if (!lookup) {  /* pv_place_sample with the block fixed, lane for lane */
                int8 ix = convert_int8(cx), iy = convert_int8(cy), iz = convert_int8(cz);
                ix += cx < convert_float8(ix); iy += cy < convert_float8(iy); iz += cz < convert_float8(iz);  /* floor */
                ix += cox; iy += coy; iz += coz;  /* the voxel, from the span's cell */
                ix = ix < 0 ? (int8)(0) : ix; ix = ix > DX - 1 ? (int8)(DX - 1) : ix;
                iy = iy < 0 ? (int8)(0) : iy; iy = iy > DY - 1 ? (int8)(DY - 1) : iy;
                iz = iz < 0 ? (int8)(0) : iz; iz = iz > DZ - 1 ? (int8)(DZ - 1) : iz;
                *(uint8 *)(slv + i0) = as_uint8(ix - bx) + PV_V * (as_uint8(iy - by) + PV_V * as_uint8(iz - bz));
                float8 fx = (cx - convert_float8(ix - cox)) * 8.0f, fy = (cy - convert_float8(iy - coy)) * 8.0f;
                float8 fz = (cz - convert_float8(iz - coz)) * 8.0f;
                int8 gx = convert_int8(fx), gy = convert_int8(fy), gz = convert_int8(fz);
                gx += fx < convert_float8(gx); gy += fy < convert_float8(gy); gz += fz < convert_float8(gz);
                gx = gx < 0 ? (int8)(0) : gx; gx = gx > 7 ? (int8)(7) : gx;
                gy = gy < 0 ? (int8)(0) : gy; gy = gy > 7 ? (int8)(7) : gy;
                gz = gz < 0 ? (int8)(0) : gz; gz = gz > 7 ? (int8)(7) : gz;
                *(uint8 *)(sl3 + i0) = as_uint8(gx) + 8u * (as_uint8(gy) + 8u * as_uint8(gz));
            }
        }
    }
    if (frame) for (uint i = 0u; i < cnt; ++i) {
        uint s = j0 + i, it = s / nd, p = s - it * nd;
        float num_f = (float)(first + it) + 0.5f;
        float num_a = (float)pj + ((float)it + 0.5f) / (float)nt;
        float t = subdivisions ? num_f / (float)subdivisions : num_a / (float)pk;
        pv_vec3 c = pv_span_at(sp, t);
        pv_vec3 d = pv_span_deriv(sp, t);
        /* |d| and pv_normalize3(d) from one square root (the same bits) */
        float l2 = pv_dot3(d, d), speed = pv_sqrtf(l2);
        float w = pv_minf(speed * len_scale, 1.0f);
        pv_vec3 T = (l2 > 1e-30f) ? pv_scale3(d, 1.0f / speed) : pv_v3(0.0f, 0.0f, 1.0f);
        pv_vec3 N = pv_add3(na, pv_scale3(pv_sub3(nb, na), t));
        N = pv_normalize3(pv_sub3(N, pv_scale3(T, pv_dot3(N, T))));
        pv_vec3 o = use_normals ? N : T;
        pv_vec3 B = pv_cross3(T, N);
        float r = ra + t * (rb - ra);
        float wd = w * pv_minf(PV_PI * r * r * ((rate8 * rate8) / (float)nd), 1.0f);
        float rho = r * pv_sqrtf(((float)p + 0.5f) / (float)nd);
        float cq = disc[2 * (p + it)], sq = disc[2 * (p + it) + 1];
        pv_vec3 qd = pv_add3(c, pv_add3(pv_scale3(N, rho * cq), pv_scale3(B, rho * sq)));
        int filled = nd > 1u;
        pv_vec3 q = filled ? qd : c;
        w = filled ? wd : w;
        uint wq = (uint)(w * 65535.0f + 0.5f);
        swq[i] = wq < 1u ? 1u : (wq > 65535u ? 65535u : wq);
        sqx[i] = q.x; sqy[i] = q.y; sqz[i] = q.z;
        sox[i] = o.x; soy[i] = o.y; soz[i] = o.z;
        float wf = (float)swq[i] * (1.0f / 65535.0f);
        sm[0][i] = wf * o.x * o.x; sm[1][i] = wf * o.y * o.y; sm[2][i] = wf * o.z * o.z;
        sm[3][i] = wf * o.x * o.y; sm[4][i] = wf * o.x * o.z; sm[5][i] = wf * o.y * o.z;
    }
    /* pass 2: each sample's block (looked up where it varies) and voxel; the chunk's samples
     * grouped by voxel, one group a voxel in order of first appearance (a chunk of 64
     * samples touches few voxels: the last group hits, else a short scan) */
    uint g0 = G->ng, ng = g0, last = g0, cur = PV_INVALID;  /* this chunk's groups: g0.. */
    uint chunk_mat = 0u;
#ifdef PV_MATERIALS
    chunk_mat = seg_mat[sg];
#endif
    float m0 = 0.0f, m1 = 0.0f, m2 = 0.0f, m3 = 0.0f, m4 = 0.0f, m5 = 0.0f;  /* group cur's sums */
    uint mkey = PV_INVALID, mlb = PV_INVALID;  /* the last block looked up (lookup kernels) */
    for (uint i = 0u; i < cnt; ++i) {
        uint l3 = 0u, lv = 0u, lb;
        if (lookup) {
            lb = pv_place_sample_memo(sqx[i], sqy[i], sqz[i], cox, coy, coz, DX, DY, DZ, &mkey, &mlb, table, slot_rank, cap_mask,
                                      NBX, NBY, r0, r1, block_org, &lv, &l3);
        } else if (frame) {
            lb = pv_place_sample(sqx[i], sqy[i], sqz[i], cox, coy, coz, DX, DY, DZ, lb_fixed, PV_INVALID, 0, table, slot_rank,
                                 cap_mask, NBX, NBY, r0, r1, block_org, &lv, &l3);
        } else {  /* placed in pass 1 */
            lb = lb_fixed;
            lv = slv[i];
            l3 = sl3[i];
        }
        if (lb == PV_INVALID) continue;  /* another batch's sample */
        uint key = lb * PV_V3 + lv, e = last;
        if (e >= ng || G->gk[e] != key) {
            e = g0;
            while (e < ng && G->gk[e] != key) ++e;
            if (e == ng) {
                G->gk[e] = key; G->gc[e] = 0u; G->gbf[e] = lb * PV_NBB + pv_brick_of(lv); G->gmat[e] = chunk_mat;
                for (int k = 0; k < 16; ++k) G->gmask[e][k] = 0u;
                for (int k = 0; k < 6; ++k) G->gm[e][k] = 0.0f;
                ++ng;
            }
            last = e;
        }
        uint c = G->gc[e];
        if (c < PV_RUN_KEEP) {
            G->gl3[e][c] = l3; G->gwq[e][c] = swq[i]; G->gsi[e][c] = (uchar)i;
        }
        G->gc[e] = c + 1u;
        G->gmask[e][l3 >> 5] |= 1u << (l3 & 31u);
        if (e != cur) {  /* the sums of the group in hand live in registers */
            if (cur != PV_INVALID) { G->gm[cur][0] = m0; G->gm[cur][1] = m1; G->gm[cur][2] = m2; G->gm[cur][3] = m3; G->gm[cur][4] = m4; G->gm[cur][5] = m5; }
            m0 = G->gm[e][0]; m1 = G->gm[e][1]; m2 = G->gm[e][2]; m3 = G->gm[e][3]; m4 = G->gm[e][4]; m5 = G->gm[e][5];
            cur = e;
        }
        m0 += sm[0][i]; m1 += sm[1][i]; m2 += sm[2][i]; m3 += sm[3][i]; m4 += sm[4][i]; m5 += sm[5][i];
    }
    if (cur != PV_INVALID) { G->gm[cur][0] = m0; G->gm[cur][1] = m1; G->gm[cur][2] = m2; G->gm[cur][3] = m3; G->gm[cur][4] = m4; G->gm[cur][5] = m5; }
    /* the orientations of the groups that stay one-sample records (fewer than PV_RUN_MIN
     * samples; the others become moment records, which carry none): encoded once the chunk's
     * groups are known, not for every group's first samples */
    for (uint e = g0; e < ng; ++e) {
        uint c = G->gc[e];
        if (c >= PV_RUN_MIN) continue;
        for (uint k = 0u; k < c; ++k) {
            uint i = G->gsi[e][k];
            G->go[e][k] = pv_oct_encode_v(pv_v3(sox[i], soy[i], soz[i]));
        }
    }
    G->ng = ng;
}

/* The groups held, written out as records (and the table emptied): one slot reservation
 * for all of them, one for their moment records' payloads. */
PV_FN void pv_curve_flush(pv_cgroups *G, PV_CEMIT_ARGS)
{
    uint ng = G->ng, nh = 0u, np = 0u;
    G->ng = 0u;
    for (uint e = 0u; e < ng; ++e) {
        uint big = G->gc[e] >= PV_RUN_MIN;
        nh += big ? 1u : G->gc[e];
        np += big;
    }
    if (nh == 0u) return;
    uint g = pv_atomic_add(&counters[0], nh);
    uint ms = np ? pv_atomic_add(&counters[16], np) : 0u;
    /* past mask_cap the payloads are not written; the host sees counters[16] over mask_cap
     * and emits the batch again with room for them */
    int room = ms + np <= mask_cap;
    for (uint e = 0u; e < ng; ++e) {
        brick_flag[G->gbf[e]] = 1u;
        if (G->gc[e] >= PV_RUN_MIN) {  /* one moment record */
            skey[g] = G->gk[e]; aux[g] = G->gc[e] | PV_REC_MASK; orient[g] = 0u; mref[g] = ms;
#ifdef PV_MATERIALS
            mat[g] = G->gmat[e];
#endif
            if (room) {
                size_t b = (size_t)ms;
                for (int k = 0; k < 16; ++k) masks[16 * b + k] = G->gmask[e][k];
                for (int k = 0; k < 6; ++k) moms[6 * b + k] = G->gm[e][k];
            }
            ++g; ++ms;
            continue;
        }
        for (uint k = 0u; k < G->gc[e]; ++k) {  /* or its samples one a record */
            skey[g] = G->gk[e]; aux[g] = G->gl3[e][k] | (G->gwq[e][k] << 16); orient[g] = G->go[e][k];
#ifdef PV_MATERIALS
            mat[g] = G->gmat[e];
#endif
            ++g;
        }
    }
}

/* Chunks [PV_CURVE_ITEMS c, PV_CURVE_ITEMS (c + 1)) of the list, their groups flushed
 * whenever the table might not hold one more chunk's. */
PV_FN void pv_emit_curve_items(uint c, uint n_chunks, __global const uint *chunk_node, __global const uint *chunk_j0,
                               __global const uint *chunk_lb, const int lookup, const int frame, const int split,
                               PV_CEMIT_ARGS)
{
    uint c0 = PV_CURVE_ITEMS * c;
    if (c0 >= n_chunks) return;
    uint c1 = min(c0 + PV_CURVE_ITEMS, n_chunks);
    pv_cgroups G;
    G.ng = 0u;
    for (uint k = c0; k < c1; ++k) {
        if (G.ng + PV_CHUNK > PV_CURVE_GCAP) pv_curve_flush(&G, PV_CEMIT_PASS);
        pv_emit_curve_chunk(chunk_node[k], chunk_j0[k], lookup ? PV_INVALID : chunk_lb[k], lookup, frame, split, &G,
                            PV_CEMIT_PASS);
    }
    pv_curve_flush(&G, PV_CEMIT_PASS);
}

/* emit_curve[_multi][_frame][_split]: one work-item a chunk, the kernels the host picks per
 * chunk. Single-block chunks take chunk_lb (the block's batch-local index); _multi ones look
 * blocks up. */
#define PV_CURVE_KERNEL(NAME, FRAME, SPLIT)                                                              \
__kernel void NAME(const uint n_chunks,                                                                 \
          __global const uint *chunk_node,   /* (n_chunks,) node of each chunk */                       \
          __global const uint *chunk_j0,     /* (n_chunks,) its first sample index */                   \
          __global const uint *chunk_lb,     /* (n_chunks,) batch-local block */                        \
          PV_CEMIT_ARGS)                                                                                \
{                                                                                                       \
    pv_emit_curve_items(get_global_id(0), n_chunks, chunk_node, chunk_j0, chunk_lb, 0, FRAME, SPLIT, PV_CEMIT_PASS); \
}                                                                                                       \
__kernel void NAME##_multi(const uint n_chunks, __global const uint *chunk_node, __global const uint *chunk_j0, \
                           __global const uint *chunk_lb, PV_CEMIT_ARGS)                                \
{                                                                                                       \
    pv_emit_curve_items(get_global_id(0), n_chunks, chunk_node, chunk_j0, chunk_lb, 1, FRAME, SPLIT, PV_CEMIT_PASS); \
}

PV_CURVE_KERNEL(emit_curve, 0, 0)
PV_CURVE_KERNEL(emit_curve_frame, 1, 0)
PV_CURVE_KERNEL(emit_curve_split, 0, 1)
PV_CURVE_KERNEL(emit_curve_frame_split, 1, 1)
