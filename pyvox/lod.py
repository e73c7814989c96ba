"""Level-of-detail pyramids (DESIGN §5, paper §4.2-4.4): :func:`build_lod` and the lobe distances.

A level-``k+1`` voxel is the ``2x2x2`` block of level-``k`` voxels below it (``coords // 2``).
Its coverage follows the projection rule (or the naive ``mean``), its occupancy is the mean
of its 8 children (missing ones count 0), its material is the heaviest child's, and its
orientation is reduced from the children's lobes by one of three methods:

``average``
    the weighted mean of the child matrices, scaled to a largest eigenvalue of 1 (SGGX
    interpolation); one lobe.
``fit``
    ``samples`` exact NDF samples per child lobe, weighted ``lobe weight / samples``, and one
    SGGX refit (paper §4.1) to their union; one lobe.
``sggxh``
    the paper's SGGX-H: the child lobes (at most ``8 K``) are clustered agglomeratively. Each
    lobe gets ``samples`` NDF samples, binned into sign-invariant histograms; the closest pair
    of clusters (a Wasserstein distance on the upper triangle) is merged (weights add,
    histograms mix by weight) until at most ``max_lobes`` remain. A merged cluster's lobe is
    one SGGX refit to its members' pooled samples; a lobe that is never merged is kept
    exactly. With ``tolerance``, merging goes on below ``max_lobes`` while the closest pair
    is within it (adaptive K: a voxel stores only the lobes it needs).

Lobe weights are masses: a leaf voxel weighs ``count x mean(coverage)`` (its samples times
the fraction of its area they cover; ``mass="count_coverage"``, the default) or its samples
alone (``mass="count"``: the amount of surface or fiber, what the tracer's lobe mixture
assumes; README, "LoD quality"), a coarse voxel the sum of its children, a lobe its
voxel's mass times its normalised weight. Stored weights are normalised per voxel and
sorted heaviest first; unused slots hold the identity with weight 0. Bit-identical matrices
gathered from several children are pooled first (weights add), so that repeated lobes cost
one sample set and, when at most ``max_lobes`` distinct lobes remain, are kept exactly.

NDF samples come from ``pv_lod_sample_ndf`` (``pv/lod.h``; :func:`sample_ndf` here), an exact
sampler of ``D / integral D`` by rejection from the angular central Gaussian ``L v / |L v|``
(``L L^T = S``, ``v`` uniform): one Philox block per attempt, vectorized across a lobe's
samples, about 8x cheaper than ``pv_sggx_sample_ndf`` (which draws ``wi`` then the VNDF).
Randomness is Philox keyed by ``(seed, level, voxel linear index at that level, lobe id)``
with lobe id ``octant * K_children + slot`` (``pv_lod_key``), sample ``j`` and attempt ``a``
as the counter: pyramids are bit-identical across runs, thread counts, batchings and the
SIMD width the CPU picks. ``pyvox.reference.lod`` is the same algorithm in numpy.
"""
import os

import numpy as np

from .native import ext
from .volume import LodLevel, LodPyramid, SparseVolume, check_sggx_rows, handed, linear_index

METHODS = ("average", "fit", "sggxh")
DISTANCES = ("histogram", "sliced", "closed")
DENSITIES = ("projection", "mean")
#: Leaf lobe masses (:func:`leaf_mass`): samples x mean coverage (the default), or samples.
MASSES = ("count_coverage", "count")
#: Upper bound on ``max_lobes`` (the C builder gathers at most 8 x 8 lobes a voxel).
MAX_LOBES = 8
#: Parents per C call at N = 256 samples a lobe, fewer for larger N (:func:`_chunk`): the
#: progress bar advances, and Ctrl-C is taken, between calls (results never depend on it).
CHUNK = 1 << 14


def _chunk(samples, max_lobes):
    """Parents per C call: CHUNK at N = 256 and K = 3, scaled down with N K (a call's work),
    so each call stays short (a level of the helmet at 64 with N = 8192 took ~5 s in one call,
    and Ctrl-C waited for it)."""
    return max(1, min(CHUNK, CHUNK * 768 // max(1, int(samples) * int(max_lobes))))

__all__ = ["build_lod", "lobe_distance", "sample_ndf", "max_levels", "leaf_mass", "METHODS", "DISTANCES", "MASSES",
           "DENSITIES", "SAMPLERS"]
#: ``sample_ndf`` samplers: the builder's vectorized rounds, the same one sample at a time
#: (``pv_lod_sample_ndf``), and ``pv_sggx_sample_ndf`` (sigma-weighted wi, then the VNDF).
SAMPLERS = ("builder", "scalar", "vndf")


def max_levels(dims):
    """Coarse levels a grid of ``dims`` allows: halvings until one voxel covers it."""
    return int(int(np.max(dims)) - 1).bit_length()


def leaf_mass(volume, mass="count_coverage"):
    """(N,) float64 lobe mass of each leaf voxel: ``count * mean(coverage)``
    (``mass="count_coverage"``) or ``count`` (``mass="count"``)."""
    if mass == "count":
        return volume.count.astype(np.float64)
    c = volume.coverage.astype(np.float64)
    return volume.count.astype(np.float64) * ((c[:, 0] + c[:, 1] + c[:, 2]) / 3.0)


def _int(x, name, lo, hi=None):
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, np.integer)):
        raise TypeError("%s must be an integer, got %r" % (name, x))
    x = int(x)
    if x < lo or (hi is not None and x > hi):
        raise ValueError("%s must be in [%d, %s], got %d" % (name, lo, "inf" if hi is None else hi, x))
    return x


def check_params(volume, levels, method, max_lobes, samples, bins, distance, tolerance, density, seed,
                 mass="count_coverage"):
    """Validate :func:`build_lod`'s arguments (shared with the numpy reference).

    Returns
    -------
    dict of the normalised parameters, as recorded in ``LodPyramid.params``.
    """
    if not isinstance(volume, SparseVolume):
        raise TypeError("build_lod takes a SparseVolume (LoD 0 with one SGGX lobe per voxel), got %s"
                        % type(volume).__name__)
    if len(volume) == 0:
        raise ValueError("volume has no voxels")
    check_sggx_rows(volume.sggx)  # a volume made with SparseVolume.trusted, or changed after it was made
    return check_options(levels, method, max_lobes, samples, bins, distance, tolerance, density, seed, mass,
                         dims=volume.dims)


def check_options(levels=3, method="sggxh", max_lobes=3, samples=32, bins=16, distance="histogram", tolerance=None,
                  density="projection", seed=0, mass="count_coverage", dims=None):
    """:func:`check_params` without a volume: what can be told before one is made (``pyvox
    compare`` and ``demo`` check their LoD options before they voxelize). ``dims`` (3,) int,
    or the longest axis alone (a resolution), bounds ``levels``."""
    levels = _int(levels, "levels", 1)
    if dims is not None:
        top = max_levels(dims)
        if levels > top:
            raise ValueError("levels=%d is beyond what the resolution allows: dims %s halve to one voxel "
                             "after %d levels" % (levels, tuple(int(d) for d in np.atleast_1d(dims)), top))
    if method not in METHODS:
        raise ValueError("method must be one of %s, got %r" % (METHODS, method))
    if distance not in DISTANCES:
        raise ValueError("distance must be one of %s, got %r" % (DISTANCES, distance))
    if density not in DENSITIES:
        raise ValueError("density must be one of %s, got %r" % (DENSITIES, density))
    if mass not in MASSES:
        raise ValueError("mass must be one of %s, got %r" % (MASSES, mass))
    max_lobes = _int(max_lobes, "max_lobes (K)", 1, MAX_LOBES)
    samples = _int(samples, "samples", 1, 1 << 16)
    bins = _int(bins, "bins", 1, 4096)
    seed = _int(seed, "seed", 0, 2**32 - 1)
    if tolerance is not None:
        if isinstance(tolerance, (bool, np.bool_)) or not isinstance(tolerance, (int, float, np.floating, np.integer)):
            raise TypeError("tolerance must be a number or None, got %r" % (tolerance,))
        tolerance = float(tolerance)
        if not (np.isfinite(tolerance) and tolerance >= 0):
            raise ValueError("tolerance must be finite and >= 0, got %r" % tolerance)
    return {"levels": levels, "method": method, "max_lobes": max_lobes, "samples": samples, "bins": bins,
            "distance": distance, "tolerance": tolerance, "density": density, "seed": seed, "mass": mass,
            "lobe_weight": "count x mean coverage" if mass == "count_coverage" else "count"}


def builder_volume(volume):
    """The leaf volume the builder clusters, and the orientation of the coarse levels it makes.

    A "mixed" volume (meshes and curves) holds flake lobes in some voxels and tangent lobes in
    others (:meth:`SparseVolume.tangent_voxels`); clustered as they are, a coarse voxel would
    pool the two. Its tangent lobes are converted to their flake lobes first
    (:func:`pyvox.render.convert_lobes`, what the specular phase reads), so its coarse levels
    hold flake lobes alone (orientation "normals"); level 0 stays as it is. Any other volume
    is clustered as it is, and its coarse levels say its orientation (so that a level used on
    its own, rendered or exported, still reads its lobes right).

    Returns
    -------
    (SparseVolume, "normals" or "tangents")
    """
    if volume.orientation != "mixed":
        return volume, volume.orientation
    from .render import mapped_lobes
    S = mapped_lobes(volume, "mixed-flakes")[:, 0]  # what render reads under the specular phase
    return SparseVolume.trusted(volume.coords, handed(S), volume.coverage, volume.count, volume.occupancy,
                                volume.material, volume.voxel_size, volume.origin, volume.dims, "normals",
                                volume.voxels_per_block, volume.block_mask, volume.stats), "normals"


def _threads(threads):
    if threads is None:
        try:
            return len(os.sched_getaffinity(0))
        except AttributeError:  # pragma: no cover - not Linux
            return os.cpu_count() or 1
    return _int(threads, "threads", 1, 4096)


def group(coords, dims):
    """Group voxels by parent (``coords // 2``).

    Returns
    -------
    parent_coords : (m, 3) int32, sorted by the parent linear index
    parent_key : (m,) uint64, that index in ``dims_parent = ceil(dims / 2)``
    order : (n,) int64, child rows grouped by parent (in child order within a parent)
    offsets : (m + 1,) int64, parent ``p`` owns ``order[offsets[p]:offsets[p+1]]``
    octant : (n,) uint8, ``(x&1) + 2 (y&1) + 4 (z&1)`` of each child
    dims_parent : (3,) int64
    """
    coords = np.asarray(coords, dtype=np.int32)
    pdims = (np.asarray(dims, dtype=np.int64) + 1) // 2
    pc = coords >> 1   # coords >= 0
    key = linear_index(pc, pdims)
    order = np.argsort(key, kind="stable")
    sk = key[order]
    starts = np.flatnonzero(np.concatenate([[True], sk[1:] != sk[:-1]]))
    offsets = np.concatenate([starts, [sk.size]]).astype(np.int64)
    octant = ((coords[:, 0] & 1) + 2 * (coords[:, 1] & 1) + 4 * (coords[:, 2] & 1)).astype(np.uint8)
    return (np.ascontiguousarray(pc[order[starts]]), sk[starts].astype(np.uint64), order.astype(np.int64),
            offsets, octant, pdims)


def build_lod(volume, levels=3, method="sggxh", max_lobes=3, samples=32, bins=16, distance="histogram",
              tolerance=None, density="projection", threads=None, progress=True, seed=0, client=None,
              mass="count_coverage"):
    """Build a LoD pyramid from a leaf volume with the C builder (see the module docstring).

    Parameters
    ----------
    volume : SparseVolume, LoD 0
    levels : int >= 1, coarse levels to build (at most ``ceil(log2(max(dims)))``)
    method : {"sggxh", "fit", "average"}
    max_lobes : int in [1, 8], K: lobes per voxel for ``sggxh`` (``average`` and ``fit`` store 1)
    samples : int, N: NDF samples per lobe (``fit`` and ``sggxh`` with a histogram distance);
        the default 32 builds in a quarter of N = 256's time with the same FLIP on Table 2
        (README, "Choosing settings")
    bins : int, B: histogram bins per projection direction
    distance : {"histogram", "sliced", "closed"}
        ``histogram``: the paper's per-axis histograms of ``|d_a|``, mean W1 over x, y, z;
        ``sliced``: the same over the 13 axial directions of the cube (tells mirror images
        apart, which ``|d_a|`` cannot); ``closed``: Frobenius distance of the
        trace-normalised matrices, no sampling (merged clusters are refit in closed form,
        :func:`pyvox.sggx.refit_exact`: what the sampled refit tends to as N grows).
    tolerance : float >= 0 or None, adaptive K (``sggxh``): merge while the closest pair is
        at most this far apart (units of the distance: W1 in ``|cos|``, or Frobenius)
    density : {"projection", "mean"}, coverage rule
    threads : int or None (all cores)
    progress : bool, a tqdm bar per level
    seed : int in [0, 2**32)
    client : dask.distributed.Client, a scheduler address, or None; given, each shard's pyramid
        is built on a worker (:func:`pyvox.cluster.build_lod`, same pyramid)
    mass : {"count_coverage", "count"}, a leaf lobe's mass (:func:`leaf_mass`): its samples
        times its mean coverage, or its samples (the amount of surface or fiber the tracer's
        mixture assumes; on Table 2's meshes over two seeds no measurable gain for ``sggxh``,
        worse for ``average`` and ``fit``: README, "Lobe masses")

    Returns
    -------
    LodPyramid
        ``levels[0]`` is ``volume``; ``levels[k]`` a :class:`LodLevel` with ``lobes (N, K, 6)
        float32``, ``weights (N, K) float32``, ``coverage (N, 3)``, ``occupancy (N,)``,
        ``material (N,)``, voxel size ``2**k`` times the leaf's. A "mixed" volume's coarse
        levels hold flake lobes only (:func:`builder_volume`).
    """
    if client is not None:  # scale-out on Dask: shards of whole coarsest cells, merged per level
        from . import cluster
        return cluster.build_lod(volume, client, levels, method, max_lobes, samples, bins, distance, tolerance,
                                 density, threads, progress, seed, mass=mass)
    p = check_params(volume, levels, method, max_lobes, samples, bins, distance, tolerance, density, seed, mass)
    threads = _threads(threads)
    from tqdm import tqdm

    K = p["max_lobes"] if method == "sggxh" else 1
    tol = -1.0 if p["tolerance"] is None else p["tolerance"]
    codes = (METHODS.index(method), DISTANCES.index(distance), DENSITIES.index(density))
    out_levels = [volume]
    source, coarse = builder_volume(volume)
    cur, mass = source, leaf_mass(source, p["mass"])
    for k in range(1, p["levels"] + 1):
        pcoords, pkey, order, offsets, octant, pdims = group(cur.coords, cur.dims)
        m = pkey.size
        outs = (np.empty((m, K, 6), np.float32), np.empty((m, K), np.float32), np.empty((m, 3), np.float32),
                np.empty(m, np.float32), np.empty(m, np.uint32), np.empty(m, np.float64))
        ins = (cur.lobes, cur.weights, mass, cur.coverage, cur.occupancy, cur.material, octant, order,
               offsets, pkey)
        with tqdm(total=m, desc="LoD %d/%d %s" % (k, p["levels"], method), unit="voxel",
                  disable=not progress, leave=False) as bar:
            step = _chunk(p["samples"], K)
            for p0 in range(0, m, step):
                p1 = min(p0 + step, m)
                ext().lod_level(ins, outs, p0, p1, *codes, K, p["samples"], p["bins"], tol, p["seed"], k, threads)
                bar.update(p1 - p0)
        cur = LodLevel.trusted(pcoords, outs[0], outs[1], outs[2], outs[3], outs[4], cur.voxel_size * 2.0,
                               cur.origin, pdims, coarse)
        mass = outs[5]
        out_levels.append(cur)
    return LodPyramid(out_levels, p)


def lobe_distance(a, b, distance="histogram", bins=16):
    """The SGGX-H distance of the C builder between two lobes.

    Parameters
    ----------
    a, b : for ``histogram`` / ``sliced``: (n, 3) and (m, 3) float sample directions (any
        length; histograms have unit mass); for ``closed``: (6,) SGGX matrices
    distance : {"histogram", "sliced", "closed"}
    bins : int

    Returns
    -------
    float
    """
    if distance not in DISTANCES:
        raise ValueError("distance must be one of %s, got %r" % (DISTANCES, distance))
    bins = _int(bins, "bins", 1, 4096)
    shape = (6,) if distance == "closed" else (None, 3)
    arrs = []
    for x, name in ((a, "a"), (b, "b")):
        x = np.ascontiguousarray(x, dtype=np.float32)
        ok = x.shape == shape if distance == "closed" else (x.ndim == 2 and x.shape[1] == 3 and x.shape[0] >= 1)
        if not ok:
            raise ValueError("%s must have shape %s for distance %r, got %s"
                             % (name, "(6,)" if distance == "closed" else "(n>=1, 3)", distance, x.shape))
        if not np.all(np.isfinite(x)):
            raise ValueError("%s holds NaN or Inf" % name)
        if distance == "closed":
            check_sggx_rows(x[None], lambda i, name=name: "lobe %s" % name, "lobe_distance takes SGGX matrices")
        else:
            zero = ~(np.einsum("ij,ij->i", x, x) > 0)
            if zero.any():
                raise ValueError("%s holds a zero direction (row %d)" % (name, int(np.flatnonzero(zero)[0])))
        arrs.append(x)
    return ext().lod_distance(DISTANCES.index(distance), arrs[0], arrs[1], bins)


def sample_ndf(S, n, key, sampler="builder"):
    """Exact samples of the whole-sphere NDF ``D(m) / integral D``, as the C builder draws them.

    Parameters
    ----------
    S : (6,) or (L, 6) float, SGGX matrices
    n : int >= 1, samples per lobe
    key : (2,) or (L, 2) uint32, the Philox key of each lobe's stream
    sampler : {"builder", "scalar", "vndf"}
        ``builder`` and ``scalar`` give the same bits (``pv_lod_sample_ndf``: angular central
        Gaussian proposal, one Philox block an attempt); ``vndf`` is ``pv_sggx_sample_ndf``
        (another exact sampler, another stream), for comparisons.

    Returns
    -------
    (n, 3) or (L, n, 3) float32 unit vectors
    """
    if sampler not in SAMPLERS:
        raise ValueError("sampler must be one of %s, got %r" % (SAMPLERS, sampler))
    S = np.asarray(S, dtype=np.float32)
    single = S.ndim == 1
    S = np.ascontiguousarray(S.reshape(-1, 6)) if S.shape[-1:] == (6,) else S
    if S.ndim != 2 or S.shape[1] != 6:
        raise ValueError("S must have shape (6,) or (L, 6), got %s" % (S.shape,))
    if not np.all(np.isfinite(S)):
        raise ValueError("S holds NaN or Inf")
    check_sggx_rows(S, lambda i: "lobe %d" % i, "sample_ndf takes SGGX matrices")
    k = np.asarray(key)
    if k.size and (not np.issubdtype(k.dtype, np.integer) or k.min() < 0 or k.max() > 2**32 - 1):
        raise ValueError("key must hold integers in [0, 2^32), got dtype %s in [%s, %s]" % (k.dtype, k.min(), k.max()))
    key = np.ascontiguousarray(np.broadcast_to(k.astype(np.uint32), (S.shape[0], 2)))
    n = _int(n, "n", 1, 1 << 24)
    out = ext().lod_sample(S, key, n, SAMPLERS.index(sampler))
    return out[0] if single else out
