/* tracer.h: the CPU volumetric path tracer's scene description (DESIGN §6).
 *
 * pyvox/render.py builds every table below in numpy (block tables, majorants, extinction
 * per axis, env-map cdfs); tracer_py.c only wraps the arrays; tracer.c walks the medium
 * (DDA over L1 blocks, delta and ratio tracking); tracer_path.c integrates paths.
 */
#ifndef PYVOX_TRACER_H
#define PYVOX_TRACER_H
#include <stdint.h>
#include "pv/sggx.h"
#include "pv/medium.h"

#define PV_BLOCK 8   /* leaf voxels per L1 block edge */
#define PV_BLOCK3 512
#define PV_MAX_LEVELS 16
#define PV_MAX_LOBES 32  /* per voxel (SGGX-H gathers at most 8K before merging) */

enum { PV_PHASE_ISOTROPIC = 0, PV_PHASE_SPECULAR = 1, PV_PHASE_DIFFUSE = 2, PV_PHASE_FIBER = 3 };

/* One node of the sparse tree: 8^3 children, x fastest. Child `loc` exists when bit loc of
 * `mask` is set; its index among the next tier's entries is pre[loc >> 6] + the set bits of
 * mask[loc >> 6] below it (pre[w] = the node's first child + the bits of words before w). */
typedef struct {
    uint64_t mask[8];
    uint32_t pre[8];
} pv_node;                   /* 96 bytes, pyvox/render.py NODE_WORDS = 24 uint32 */

#define PV_TIERS 3           /* node tiers: L1 blocks (8^3 voxels), 64^3, 512^3 */

/* One LoD level as a sparse tree (a VDB-like 3-3-3 layout over a dense top grid):
 *   top      dense grid of cells of 8^(tiers+1) voxels, each a node id of tier `tiers` or -1
 *            (empty); tiers is 0 (the top cells are the L1 blocks), 1 or 2, the fewest that
 *            keep the top grid small (pyvox/render.py FLAT_CELLS);
 *   node[2]  children: tier-1 nodes (64^3 voxels); node[1] children: L1 blocks; node[0]
 *            (the L1 blocks, 8^3 voxels) children: positions 0..N-1 of the block-ordered
 *            voxels. Memory follows the occupied blocks, not the grid: 96 bytes a node
 *            (a dense 512-entry block table took 2 KiB a block and 4 bytes a grid block).
 * The walk skips empty space at each tier (DDA over the cells of each node). */
typedef struct {
    int dims[3], tdims[3];   /* voxels per axis; top cells per axis = ceil(dims / 8^(tiers+1)) */
    int tiers;               /* node tiers above the L1 blocks: 0, 1 or 2 */
    double h, origin[3];     /* voxel edge, world corner of voxel (0,0,0) */
    int K;                   /* lobes per voxel */
    const int32_t *top;      /* (tdims product,) node id of tier `tiers` or -1 */
    const pv_node *node[PV_TIERS]; /* tiers above `tiers`: empty */
    const float *maj;        /* (n_blocks, 3) max over the L1 block's voxels of sigma_a, per axis */
    const int32_t *voxel;    /* (N,) voxel id at each block-ordered position */
    const float *sigma;      /* (N, 3) by position: sigma_a = -ln(1 - c_a) / h, density_scale not applied */
    const float *lobes;      /* (N, K, 6) SGGX matrices, by voxel id */
    const float *weights;    /* (N, K) lobe weights, 0 = unused, by voxel id */
    const uint32_t *material;/* (N,) material id, by voxel id */
} pv_level;

/* Set bits of x: the popcnt instruction where the build targets it, else the SWAR count
 * inline (a generic x86-64 build turns __builtin_popcountll into a libgcc call, which cost
 * the walk ~5% on small dense scenes). */
static inline int pv_popcount64(uint64_t x)
{
#if defined(__POPCNT__) || defined(__ARM_NEON) || defined(__aarch64__)
    return __builtin_popcountll(x);
#else
    x = x - ((x >> 1) & 0x5555555555555555ull);
    x = (x & 0x3333333333333333ull) + ((x >> 2) & 0x3333333333333333ull);
    x = (x + (x >> 4)) & 0x0f0f0f0f0f0f0f0full;
    return (int)((x * 0x0101010101010101ull) >> 56);
#endif
}

/* Index of child loc (0..511) of node n, or -1 when it is empty. */
static inline int32_t pv_child(const pv_node *n, int loc)
{
    int w = loc >> 6, b = loc & 63;
    uint64_t m = n->mask[w];
    if (m == ~(uint64_t)0) return (int32_t)(n->pre[w] + (uint32_t)b); /* a full word: no count */
    if (!((m >> b) & 1u)) return -1;
    return (int32_t)(n->pre[w] + (uint32_t)pv_popcount64(m & ((((uint64_t)1) << b) - 1u)));
}

typedef struct {
    /* medium */
    int n_levels;
    pv_level levels[PV_MAX_LEVELS];
    float density_scale;
    int lod_fixed;           /* fixed level, or -1 for the footprint rule */
    double fp_scale;         /* camera footprint per unit distance: 2 tan(fov/2) / height */
    double regular_depth;    /* majorant optical depth per voxel above which a block is
                                tracked voxel by voxel instead of by delta tracking */
    /* shading */
    int phase, mis, max_depth, rr_depth;
    float fiber_beta;        /* rough fiber's longitudinal roughness; 0: smooth cone */
    const float *albedo;     /* (n_albedo, 3) per material id */
    int n_albedo;
    /* lights: a constant or lat-long environment plus an optional sun */
    float env_const[3];
    const float *env_map, *env_marg, *env_cond; /* (H, W, 3), (H+1,), (H, W+1); NULL = constant */
    int env_w, env_h;
    int has_sun;
    pv_vec3 sun_dir;         /* towards the sun */
    float sun_omc, sun_radiance[3], p_sun; /* omc = 1 - cos(angular radius); p_sun: probability of sampling the sun */
    /* camera and image */
    double eye[3], fwd[3], right[3], up[3], tan_half, aspect;
    int width, height, spp, tile, threads;
    uint32_t seed;
    float *out;              /* (height, width, 4) linear RGB + alpha */
    volatile int64_t *progress; /* [pixels done, cancel flag, non-finite samples dropped] */
} pv_scene;

/* Counter-based stream: key (seed, pixel), counter (sample, event, purpose << 24 | n). */
typedef struct {
    uint32_t k0, k1, c0, c1, c2;
    uint32_t buf[4];
    int n;
} pv_stream;

enum { PV_RNG_CAMERA = 1, PV_RNG_FLIGHT = 2, PV_RNG_PHASE = 3, PV_RNG_LIGHT = 4, PV_RNG_RR = 5 };

static inline void pv_stream_init(pv_stream *s, uint32_t k0, uint32_t k1, uint32_t sample, uint32_t event, uint32_t purpose)
{
    s->k0 = k0; s->k1 = k1; s->c0 = sample; s->c1 = event; s->c2 = purpose << 24; s->n = 4;
}
static inline uint32_t pv_next_u32(pv_stream *s)
{
    if (s->n == 4) {
        pv_u4 c; c.x = s->c0; c.y = s->c1; c.z = s->c2++; c.w = 0u;
        pv_u4 r = pv_philox4x32(c, s->k0, s->k1);
        s->buf[0] = r.x; s->buf[1] = r.y; s->buf[2] = r.z; s->buf[3] = r.w;
        s->n = 0;
    }
    return s->buf[s->n++];
}
static inline float pv_next(pv_stream *s) { return pv_u01(pv_next_u32(s)); }

/* tracer.c: the medium */
float pv_sigma_t(const pv_scene *sc, const pv_level *L, int32_t pos, pv_vec3 d);
/* Delta tracking from o along unit d; s0 is the path length from the camera so far (for
 * the footprint). Returns 1 on a real collision with *t, *level and *voxel set. */
int pv_free_flight(const pv_scene *sc, const double o[3], pv_vec3 d, double s0, pv_stream *rng,
                   double *t, int *level, int32_t *voxel);
/* Ratio-tracking transmittance from o along d to infinity. */
float pv_transmittance(const pv_scene *sc, const double o[3], pv_vec3 d, double s0, pv_stream *rng);

/* tracer_path.c: one pixel sample -> rgb + alpha; the threaded image loop */
void pv_trace_sample(const pv_scene *sc, uint32_t px, uint32_t py, uint32_t sample, float out[4]);
void pv_render_image(pv_scene *sc);
pv_vec3 pv_fiber_tangent(pv_sggx S, pv_vec3 wi, pv_stream *rng);
/* 4 R_G(mu_1, mu_2, 0), mu the eigenvalues of S across the unit wi: the flake area of lobe S
 * times E|sin(wi, t)| over its tangents t ~ D (pyvox.sggx.fiber_cross_section) */
double pv_fiber_cross(pv_sggx S, pv_vec3 wi);
/* The tracer's lobe choice: index of the lobe among K (lob (K, 6), wt (K,) mixture weights,
 * 0 = unused) drawn with u in [0, 1) by inverting the cdf of wt_k x area_k(wi) (tracer_path.c) */
int pv_choose_lobe(const float *lob, const float *wt, int K, pv_vec3 wi, int phase, float u);
pv_vec3 pv_fiber_sample(pv_sggx S, pv_vec3 wi, float beta, pv_stream *rng);

#endif
