/* lod_voxel.h: one coarse voxel of the LoD pyramid (lod_voxel.c), called by lod.c's threads.
 *
 * The child level is grouped by parent in Python (pyvox/lod.py): `order[offsets[p] ..
 * offsets[p+1])` are the rows of parent p's children, in child linear-index order, and
 * `octant` is each child's position (x&1) + 2 (y&1) + 4 (z&1) inside its parent.
 */
#ifndef PYVOX_LOD_VOXEL_H
#define PYVOX_LOD_VOXEL_H
#include <stdint.h>
#include "pv/lod.h"

enum { PV_LOD_AVERAGE = 0, PV_LOD_FIT = 1, PV_LOD_SGGXH = 2 };
enum { PV_LOD_HISTOGRAM = 0, PV_LOD_SLICED = 1, PV_LOD_CLOSED = 2 };
enum { PV_LOD_PROJECTION = 0, PV_LOD_MEAN = 1 };

typedef struct {
    int method, distance, density;
    int K;            /* lobes per output voxel (1 for average and fit) */
    int K_in;         /* lobes per child voxel */
    int N, B;         /* samples per lobe, histogram bins */
    float tolerance;  /* adaptive K: merge while the closest pair is within it; < 0: off */
    pv_u32 seed, level;
} pv_lod_params;

/* The child level (read only). */
typedef struct {
    const float *lobes;       /* (n, K_in, 6) */
    const float *weights;     /* (n, K_in), 0 marks an unused lobe */
    const double *mass;       /* (n,) samples x coverage, summed over the leaves below */
    const float *coverage;    /* (n, 3) */
    const float *occupancy;   /* (n,) */
    const pv_u32 *material;   /* (n,) */
    const uint8_t *octant;    /* (n,) */
    const int64_t *order;     /* (n,) rows grouped by parent */
    const int64_t *offsets;   /* (m + 1,) */
    const uint64_t *parent_key; /* (m,) parent linear index at this level */
} pv_lod_input;

/* The level being built (written). */
typedef struct {
    float *lobes, *weights, *coverage, *occupancy;   /* (m,K,6) (m,K) (m,3) (m,) */
    pv_u32 *material;
    double *mass;
} pv_lod_output;

typedef struct pv_lod_scratch pv_lod_scratch;

/* Per-thread buffers sized for 8 K_in lobes of N samples; NULL when out of memory. */
pv_lod_scratch *pv_lod_scratch_new(const pv_lod_params *P);
void pv_lod_scratch_free(pv_lod_scratch *s);

/* N samples of lobe S into rows x, y, z (N each), key (key.x, key.y): the bits of
 * pv_lod_sample_ndf, drawn attempt round by attempt round (vectorized). s: scratch for N
 * samples or more. */
void pv_lod_sample_lobe(int N, pv_sggx S, pv_u4 key, float *x, float *y, float *z, pv_lod_scratch *s);

/* Unit-mass histograms h [np][B] of the unit directions in rows x, y, z (N each), binned
 * as pv_lod_project / pv_lod_bin. */
void pv_lod_histogram(int N, int np, int B, const float *x, const float *y, const float *z, float *h);

/* Build coarse voxel p (coverage, occupancy, material, mass and lobes). */
void pv_lod_voxel(const pv_lod_params *P, const pv_lod_input *in, const pv_lod_output *out,
                  int64_t p, pv_lod_scratch *s);

#endif
