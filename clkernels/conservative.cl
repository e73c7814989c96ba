/* conservative.cl: the exact triangle/voxel overlap set (separating axes), for
 * `conservative=True`: point sampling misses voxels a triangle only grazes; this pass
 * finds every voxel a triangle's closed box test accepts, and the L3 cells it touches in
 * the voxels sampling missed, so those voxels get coverage and orientation too.
 * Coordinates are taken relative to each tested box (small numbers) before the test.
 *
 * The float32 triangles (corners from their origin cell, pv/tri.h) stand for the host's
 * float64 ones: each coordinate is within 2^-24 of its magnitude of the float64 value, and the test rounds as well. So a
 * box is tested grown and shrunk by pv_grow's bound g: a triangle that misses the grown
 * box misses the float64 test's box, one that meets the shrunk box meets it; the pairs in
 * between (within g of the box, ~1e-4 voxel at 256) are written flagged *borderline*, and
 * the host decides them in float64 (voxelize.py _exact_overlap): the overlap set is the
 * float64 triangles' exactly, as the reference's (pyvox/reference/voxelize.py). */
#pragma OPENCL FP_CONTRACT OFF
#include <pv/tri.h>
#include <pv/grid.h>
#include <pv/sggx.h>
#include <pv/cover.h>

/* The bound g (in the coordinates' units) by which a float32 triangle (a, b, c) may stand
 * off its float64 one in a box test: the coordinates' rounding (2^-24 of the largest, taken
 * twice) and the test's own (2^-19 of the triangle's extent and the box). */
PV_FN float pv_grow(pv_vec3 a, pv_vec3 b, pv_vec3 c)
{
    float m = pv_fmaxf(pv_fmaxf(pv_fmaxf(pv_fabsf(a.x), pv_fabsf(a.y)), pv_fmaxf(pv_fabsf(a.z), pv_fabsf(b.x))),
                       pv_fmaxf(pv_fmaxf(pv_fabsf(b.y), pv_fabsf(b.z)), pv_fmaxf(pv_fabsf(c.x), pv_fmaxf(pv_fabsf(c.y), pv_fabsf(c.z)))));
    float e = pv_fmaxf(pv_fmaxf(pv_fmaxf(a.x, b.x), c.x) - pv_fminf(pv_fminf(a.x, b.x), c.x),
                       pv_fmaxf(pv_fmaxf(pv_fmaxf(a.y, b.y), c.y) - pv_fminf(pv_fminf(a.y, b.y), c.y),
                                pv_fmaxf(pv_fmaxf(a.z, b.z), c.z) - pv_fminf(pv_fminf(a.z, b.z), c.z)));
    return m * 0x1p-23f + (e + 1.0f) * 0x1p-19f;
}

/* Triangle t's corners from its origin cell org (pv/tri.h), its bound g (pv_grow) and the
 * voxels [lo, hi] its box grown by g meets, clamped to the grid, as indices from org (the
 * tests below work from org; the voxels written add it back) */
PV_FN void pv_tri_range(const __global float *tri, uint t, int DX, int DY, int DZ,
                        pv_vec3 *a, pv_vec3 *b, pv_vec3 *c, float *g, int lo[3], int hi[3], int org[3])
{
    *a = pv_tri_corner(tri, t, 0); *b = pv_tri_corner(tri, t, 1); *c = pv_tri_corner(tri, t, 2);
    pv_tri_org(tri, t, &org[0], &org[1], &org[2]);
    *g = pv_grow(*a, *b, *c);
    int d[3] = {DX, DY, DZ};
    float mn[3] = {pv_fminf(a->x, pv_fminf(b->x, c->x)), pv_fminf(a->y, pv_fminf(b->y, c->y)), pv_fminf(a->z, pv_fminf(b->z, c->z))};
    float mx[3] = {pv_fmaxf(a->x, pv_fmaxf(b->x, c->x)), pv_fmaxf(a->y, pv_fmaxf(b->y, c->y)), pv_fmaxf(a->z, pv_fmaxf(b->z, c->z))};
    for (int k = 0; k < 3; ++k) {
        int l = pv_clampi(org[k] + pv_ifloor(mn[k] - *g), 0, d[k] - 1);
        hi[k] = pv_clampi(org[k] + pv_ifloor(mx[k] + *g), 0, d[k] - 1) - org[k];
        lo[k] = l - org[k];
        /* a corner exactly on a voxel face also touches the voxel below it */
        if ((float)lo[k] == mn[k] && l > 0) lo[k] -= 1;
    }
}

/* Does the triangle meet voxel (x, y, z) grown by g on every side (g < 0: shrunk)? */
PV_FN int pv_voxel_hit(pv_vec3 a, pv_vec3 b, pv_vec3 c, int x, int y, int z, float g)
{
    pv_vec3 o = pv_v3((float)x + 0.5f, (float)y + 0.5f, (float)z + 0.5f);
    return pv_tri_box_overlap(a, b, c, o, pv_v3(0.5f + g, 0.5f + g, 0.5f + g));
}

/* 0: the float64 triangle misses voxel (x, y, z); 1: it meets it; 2: borderline (within g) */
PV_FN int pv_voxel_class(pv_vec3 a, pv_vec3 b, pv_vec3 c, int x, int y, int z, float g)
{
    if (!pv_voxel_hit(a, b, c, x, y, z, g)) return 0;
    return pv_voxel_hit(a, b, c, x, y, z, -g) ? 1 : 2;
}
#define PV_BORDERLINE 0x40000000  /* a pair's flag: the host decides it in float64 */

/* The cells of a box [lo, hi] that can pass pv_tri_box_overlap, for the two overlap kernels
 * (cells are voxels, or a voxel's L3 cells; cell (x, y, z) is [x, x + 1] x [y, y + 1] x
 * [z, z + 1] in the triangle's units): columns along the axis ax of the normal's largest
 * component, a strip of them (fixed w) at a time cut to the columns whose square meets the
 * triangle's projection on (u, w) -- the projection's u extent over the strip: its
 * vertices inside, its edges' crossings of the strip's two lines -- and each column cut to
 * the cells that can meet the triangle's plane (|n . centre - d| <= r). Both cuts are the
 * exact bounds widened by eps, more than the rounding of the cut and of the test and than
 * the boxes' growth (grow: pv_grow's), so the test rejects every cell left out (the projection's and the plane's separating axes are
 * among its 13). Coordinates from the box's low corner keep the numbers small. */
typedef struct {
    float U[3], W[3], iwe[3], nv[3], dp, rr, eps, span_u, span_a;
    int ax, au, aw, cut;
} pv_cut;

PV_FN void pv_cut_init(pv_cut *C, pv_vec3 a, pv_vec3 b, pv_vec3 c, const int lo[3], const int hi[3], int every, float grow)
{
    pv_vec3 n = pv_cross3(pv_sub3(b, a), pv_sub3(c, a));
    float nv[3] = {n.x, n.y, n.z}, l[3] = {(float)lo[0], (float)lo[1], (float)lo[2]};
    float p0[3] = {a.x - l[0], a.y - l[1], a.z - l[2]}, p1[3] = {b.x - l[0], b.y - l[1], b.z - l[2]},
          p2[3] = {c.x - l[0], c.y - l[1], c.z - l[2]};
    int ax = (pv_fabsf(nv[0]) >= pv_fabsf(nv[1]) && pv_fabsf(nv[0]) >= pv_fabsf(nv[2])) ? 0 : (pv_fabsf(nv[1]) >= pv_fabsf(nv[2]) ? 1 : 2);
    int au = ax == 0 ? 1 : 0, aw = ax == 2 ? 1 : 2;
    C->ax = ax; C->au = au; C->aw = aw;
    C->cut = !every && pv_fabsf(nv[ax]) > 0.0f;
    float big = 0.0f;
    for (int k = 0; k < 3; ++k) {
        C->nv[k] = nv[k];
        big = pv_fmaxf(big, pv_fmaxf(pv_fabsf(p0[k]), pv_fmaxf(pv_fabsf(p1[k]), pv_fabsf(p2[k]))));
    }
    C->eps = 1.0f / 64.0f + grow + 1e-5f * pv_fmaxf(big, (float)pv_maxi(hi[0] - lo[0], pv_maxi(hi[1] - lo[1], hi[2] - lo[2])));
    C->dp = nv[0] * p0[0] + nv[1] * p0[1] + nv[2] * p0[2];
    C->rr = 0.5f * (pv_fabsf(nv[0]) + pv_fabsf(nv[1]) + pv_fabsf(nv[2]));
    C->U[0] = p0[au]; C->U[1] = p1[au]; C->U[2] = p2[au];
    C->W[0] = p0[aw]; C->W[1] = p1[aw]; C->W[2] = p2[aw];
    for (int k = 0; k < 3; ++k) {  /* 1 / an edge's w extent (0: an edge along u) */
        float dw = C->W[k == 2 ? 0 : k + 1] - C->W[k];
        C->iwe[k] = dw != 0.0f ? 1.0f / dw : 0.0f;
    }
    C->span_u = (float)(hi[au] - lo[au]);
    C->span_a = (float)(hi[ax] - lo[ax]);
}

/* The columns [*u0, *u1] of strip iw (0: none) */
PV_FN int pv_cut_strip(const pv_cut *C, const int lo[3], const int hi[3], int iw, int *u0, int *u1)
{
    *u0 = lo[C->au]; *u1 = hi[C->au];
    if (!C->cut) return 1;
    float wl = (float)(iw - lo[C->aw]) - C->eps, wh = (float)(iw - lo[C->aw]) + 1.0f + C->eps;
    float umn = INFINITY, umx = -INFINITY;
    for (int k = 0; k < 3; ++k) {
        int k2 = k == 2 ? 0 : k + 1;
        float Uk = C->U[k], Wk = C->W[k];
        if (Wk >= wl && Wk <= wh) { umn = pv_fminf(umn, Uk); umx = pv_fmaxf(umx, Uk); }
        if (C->iwe[k] != 0.0f) {
            float ta = (wl - Wk) * C->iwe[k], tb = (wh - Wk) * C->iwe[k];
            if (ta >= 0.0f && ta <= 1.0f) { float uu = Uk + ta * (C->U[k2] - Uk); umn = pv_fminf(umn, uu); umx = pv_fmaxf(umx, uu); }
            if (tb >= 0.0f && tb <= 1.0f) { float uu = Uk + tb * (C->U[k2] - Uk); umn = pv_fminf(umn, uu); umx = pv_fmaxf(umx, uu); }
        }
    }
    if (!(umn <= umx)) return 0;
    /* columns iu with [iu, iu + 1] meeting [umn - eps, umx + eps] */
    *u0 = pv_maxi(*u0, lo[C->au] + pv_iceil(pv_fmaxf(umn - C->eps, -1.0f)) - 1);
    *u1 = pv_mini(*u1, lo[C->au] + pv_ifloor(pv_fminf(umx + C->eps, C->span_u + 1.0f)));
    return *u0 <= *u1;
}

/* The cells [*i0, *i1] along ax of column (iu, iw) (0: none) */
PV_FN int pv_cut_row(const pv_cut *C, const int lo[3], const int hi[3], int iu, int iw, int *i0, int *i1)
{
    *i0 = lo[C->ax]; *i1 = hi[C->ax];
    if (!C->cut) return 1;
    float rest = C->dp - C->nv[C->au] * ((float)(iu - lo[C->au]) + 0.5f) - C->nv[C->aw] * ((float)(iw - lo[C->aw]) + 0.5f);
    float u = (rest - C->rr) / C->nv[C->ax] - 0.5f, v = (rest + C->rr) / C->nv[C->ax] - 0.5f;
    float ulo = pv_fminf(u, v) - C->eps, uhi = pv_fmaxf(u, v) + C->eps;
    if (ulo > C->span_a + 1.0f || uhi < -1.0f) return 0;
    *i0 = pv_maxi(*i0, lo[C->ax] + pv_iceil(pv_fmaxf(ulo, -1.0f)));
    *i1 = pv_mini(*i1, lo[C->ax] + pv_ifloor(pv_fminf(uhi, C->span_a + 1.0f)));
    return *i0 <= *i1;
}

/* for every cell (p[0], p[1], p[2]) of the box [lo, hi] that pv_cut C leaves: BODY (a
 * `continue` in it moves to the next cell) */
#define PV_CUT_CELLS(C, lo, hi, p, ...) \
    for (int iw_ = (lo)[(C).aw]; iw_ <= (hi)[(C).aw]; ++iw_) { \
        int u0_, u1_; \
        if (!pv_cut_strip(&(C), lo, hi, iw_, &u0_, &u1_)) continue; \
        for (int iu_ = u0_; iu_ <= u1_; ++iu_) { \
            int i0_, i1_; \
            if (!pv_cut_row(&(C), lo, hi, iu_, iw_, &i0_, &i1_)) continue; \
            (p)[(C).au] = iu_; (p)[(C).aw] = iw_; \
            for (int i_ = i0_; i_ <= i1_; ++i_) { \
                (p)[(C).ax] = i_; \
                __VA_ARGS__ \
            } \
        } \
    }

/* the every-cell loops the cuts replaced (tests build them) */
#ifdef PV_VOXELS_EVERY_CELL
#define PV_VOXELS_UNCUT 1
#else
#define PV_VOXELS_UNCUT 0
#endif
#ifdef PV_L3_EVERY_CELL
#define PV_L3_UNCUT 1
#else
#define PV_L3_UNCUT 0
#endif

/* The sampled voxels' bitmap over the valid blocks: bit lv of block rank r is bit lv % 32 of
 * word r PV_V3 / 32 + lv / 32. pv_voxel_block: voxel (x, y, z)'s block key; pv_voxel_word:
 * its word given its block's rank (PV_INVALID: the block is not valid, and no sample lies
 * there), and *bit. */
PV_FN uint pv_voxel_block(uint x, uint y, uint z, uint NBX, uint NBY)
{
    return (x >> PV_LOG2V) + NBX * ((y >> PV_LOG2V) + NBY * (z >> PV_LOG2V));
}

PV_FN uint pv_voxel_word(uint x, uint y, uint z, uint r, uint *bit)
{
    uint lv = (x & (PV_V - 1u)) + PV_V * ((y & (PV_V - 1u)) + PV_V * (z & (PV_V - 1u)));
    *bit = 1u << (lv & 31u);
    return r == PV_INVALID ? PV_INVALID : r * (PV_V3 / 32u) + lv / 32u;
}

/* voxel (x, y, z)'s bit set in the sampled voxels' bitmap (a valid block's voxels only) */
PV_FN void pv_mark_voxel(uint x, uint y, uint z, __global const uint *table, __global const uint *slot_rank,
                         const uint cap_mask, const uint NBX, const uint NBY, __global uint *bits)
{
    uint bit, w = pv_voxel_word(x, y, z, pv_block_rank(pv_voxel_block(x, y, z, NBX, NBY), table, slot_rank, cap_mask),
                                &bit);
    if (w != PV_INVALID) atomic_or(&bits[w], bit);
}

__kernel void mark_voxels(const uint n, __global const int *coords,  /* (n, 3) */
                          __global const uint *table, __global const uint *slot_rank, const uint cap_mask,
                          const uint NBX, const uint NBY, __global uint *bits)
{
    uint i = get_global_id(0);
    if (i >= n) return;
    pv_mark_voxel((uint)coords[3 * i], (uint)coords[3 * i + 1], (uint)coords[3 * i + 2], table, slot_rank, cap_mask,
                  NBX, NBY, bits);
}

/* mark_voxels for one batch's voxels by their linear indices lin = x + DX (y + DY z)
 * (fit.cl's, pv/cover.h pv_voxel_lin), marked as each batch's fit ends: the host need not
 * merge the batches and upload the coordinates before overlap_missed can start. */
__kernel void mark_voxels_lin(const uint n, __global const ulong *lin, const uint DX, const uint DY,
                              __global const uint *table, __global const uint *slot_rank, const uint cap_mask,
                              const uint NBX, const uint NBY, __global uint *bits)
{
    uint i = get_global_id(0);
    if (i >= n) return;
    ulong l = lin[i], row = l / DX;
    pv_mark_voxel((uint)(l - row * DX), (uint)(row % DY), (uint)(row / DY), table, slot_rank, cap_mask, NBX, NBY, bits);
}

/* One work-item per triangle: how many voxels it overlaps (mode 0) or write them (mode 1),
 * the cells pv_cut leaves; a borderline voxel's x carries PV_BORDERLINE. */
__kernel void overlap_voxels(const uint n_tri, const int mode,
                             __global const float *tri,       /* (m, 12): pv/tri.h */
                             __global const uint *tri_n,      /* (m,) 0 = skipped */
                             const int DX, const int DY, const int DZ,
                             __global uint *count,            /* (m,) mode 0 */
                             __global const uint *offset,     /* (m,) mode 1 */
                             __global int *voxels)            /* (P, 3) mode 1 */
{
    uint t = get_global_id(0);
    if (t >= n_tri) return;
    if (tri_n[t] == 0u) { if (mode == 0) count[t] = 0u; return; }
    pv_vec3 a, b, c;
    float g;
    int lo[3], hi[3], org[3];
    pv_tri_range(tri, t, DX, DY, DZ, &a, &b, &c, &g, lo, hi, org);
    uint k = 0u, o = (mode == 1) ? offset[t] : 0u;
    pv_cut C;
    pv_cut_init(&C, a, b, c, lo, hi, PV_VOXELS_UNCUT, g);
    int p[3];
    PV_CUT_CELLS(C, lo, hi, p,
        int cls = pv_voxel_class(a, b, c, p[0], p[1], p[2], g);
        if (cls) {
            if (mode == 1) {
                voxels[3 * (o + k)] = (p[0] + org[0]) | (cls == 2 ? PV_BORDERLINE : 0);
                voxels[3 * (o + k) + 1] = p[1] + org[1]; voxels[3 * (o + k) + 2] = p[2] + org[2];
            }
            ++k;
        })
    if (mode == 0) count[t] = k;
}

/* One work-item per triangle, one pass: the (triangle, voxel) pairs whose voxel sampling
 * missed (mark_voxels' bits), appended at an atomic counter, (t, x, y, z) each (t with
 * PV_BORDERLINE for a pair the host decides); past cap
 * they are counted, not written (the host runs it again with room for all). The order is
 * the atomics': the host sorts the pairs. */
__kernel void overlap_missed(const uint n_tri,
                             __global const float *tri, __global const uint *tri_n,
                             const int DX, const int DY, const int DZ,
                             __global const uint *table, __global const uint *slot_rank, const uint cap_mask,
                             const uint NBX, const uint NBY, __global const uint *bits,
                             const uint cap, __global uint *counter, __global int *pairs)  /* (cap, 4) */
{
    uint t = get_global_id(0);
    if (t >= n_tri || tri_n[t] == 0u) return;
    pv_vec3 a, b, c;
    float g;
    int lo[3], hi[3], org[3];
    pv_tri_range(tri, t, DX, DY, DZ, &a, &b, &c, &g, lo, hi, org);
    /* the bitmap first: a sampled voxel (most of those the triangle touches) needs no
     * separating-axis test; the box's voxels share a block or a few, so the last block's
     * rank is kept rather than probed again a voxel */
    uint last_key = PV_INVALID, rank = PV_INVALID;
    pv_cut C;
    pv_cut_init(&C, a, b, c, lo, hi, PV_VOXELS_UNCUT, g);
    int p[3];
    PV_CUT_CELLS(C, lo, hi, p,
        int x = p[0] + org[0], y = p[1] + org[1], z = p[2] + org[2];
        uint key = pv_voxel_block((uint)x, (uint)y, (uint)z, NBX, NBY), bit;
        if (key != last_key) { rank = pv_block_rank(key, table, slot_rank, cap_mask); last_key = key; }
        uint w = pv_voxel_word((uint)x, (uint)y, (uint)z, rank, &bit);
        if (w != PV_INVALID && (bits[w] & bit) != 0u) continue;
        int cls = pv_voxel_class(a, b, c, p[0], p[1], p[2], g);
        if (cls) {
            uint o = atomic_inc(counter);
            if (o < cap) {
                pairs[4 * o] = (int)t | (cls == 2 ? PV_BORDERLINE : 0);
                pairs[4 * o + 1] = x; pairs[4 * o + 2] = y; pairs[4 * o + 3] = z;
            }
        })
}

/* One work-item per (triangle, voxel) pair: the 512-bit mask of the voxel's L3 cells the
 * triangle overlaps, bit x + 8(y + 8z). */
__kernel void overlap_l3(const uint n_pairs,
                         __global const float *tri,
                         __global const uint *pair_tri,     /* (P,) */
                         __global const int *pair_vox,      /* (P, 3) */
                         __global uint *mask)               /* (P, 16) */
{
    uint p = get_global_id(0);
    if (p >= n_pairs) return;
    uint t = pair_tri[p];
    int ox, oy, oz;
    pv_tri_org(tri, t, &ox, &oy, &oz);
    float vx = (float)(pair_vox[3 * p] - ox), vy = (float)(pair_vox[3 * p + 1] - oy), vz = (float)(pair_vox[3 * p + 2] - oz);
    /* the cells the triangle meets grown by its bound (in L3 units): a voxel the float64
     * triangle meets by less than the float32 one can show keeps the cells it grazes */
    pv_vec3 a = pv_tri_corner(tri, t, 0), b = pv_tri_corner(tri, t, 1), c = pv_tri_corner(tri, t, 2);
    float g = 8.0f * pv_grow(a, b, c);
    /* voxel-local, in L3 units */
    pv_vec3 o = pv_v3(vx, vy, vz);
    a = pv_scale3(pv_sub3(a, o), 8.0f); b = pv_scale3(pv_sub3(b, o), 8.0f); c = pv_scale3(pv_sub3(c, o), 8.0f);
    uint m[16];
    for (int w = 0; w < 16; ++w) m[w] = 0u;
    int lo[3], hi[3];
    float mn[3] = {pv_fminf(a.x, pv_fminf(b.x, c.x)), pv_fminf(a.y, pv_fminf(b.y, c.y)), pv_fminf(a.z, pv_fminf(b.z, c.z))};
    float mx[3] = {pv_fmaxf(a.x, pv_fmaxf(b.x, c.x)), pv_fmaxf(a.y, pv_fmaxf(b.y, c.y)), pv_fmaxf(a.z, pv_fmaxf(b.z, c.z))};
    for (int k = 0; k < 3; ++k) {
        lo[k] = pv_clampi(pv_ifloor(mn[k]) - 1, 0, 7);
        hi[k] = pv_clampi(pv_ifloor(mx[k] + g), 0, 7);
    }
    /* the cells pv_cut leaves (a triangle that grazes the voxel -- the pairs here are the
     * voxels sampling missed -- crosses few of its 512 cells) */
    pv_cut C;
    pv_cut_init(&C, a, b, c, lo, hi, PV_L3_UNCUT, g);
    int q[3];
    PV_CUT_CELLS(C, lo, hi, q,
        if (pv_voxel_hit(a, b, c, q[0], q[1], q[2], g)) {
            uint bit = (uint)(q[0] + 8 * (q[1] + 8 * q[2]));
            m[bit >> 5] |= 1u << (bit & 31u);
        })
    for (int w = 0; w < 16; ++w) mask[16 * p + w] = m[w];
}

/* One work-item per voxel sampling missed (its pairs [start[i], start[i + 1]), sorted by
 * voxel): its L3 mask, the OR of its pairs' masks (overlap_l3), as packed coverage counts
 * (pv_cover_pack, the sampled voxels' format), and its lobe fitted to the pairs' triangles'
 * unit normals (pv_sggx_fit, as pyvox.native.fit did on the host: the same function). */
__kernel void overlap_finish(const uint n_vox, __global const uint *start,  /* (n_vox + 1,) */
                             __global const uint *mask,                     /* (P, 16) */
                             __global const float *nrm,                     /* (P, 3) */
                             __global float *sggx,                          /* (n_vox, 6) */
                             __global uint *covocc)                         /* (n_vox,) */
{
    uint i = get_global_id(0);
    if (i >= n_vox) return;
    uint s0 = start[i], s1 = start[i + 1];
    ulong mw[8] = {0, 0, 0, 0, 0, 0, 0, 0};
    for (uint p = s0; p < s1; ++p)
        for (int k = 0; k < 8; ++k) mw[k] |= (ulong)mask[16 * (size_t)p + 2 * k] | ((ulong)mask[16 * (size_t)p + 2 * k + 1] << 32);
    covocc[i] = pv_cover_pack(mw);
    pv_sggx_store(sggx, i, pv_sggx_fit(nrm, 0, s0, s1));
}
