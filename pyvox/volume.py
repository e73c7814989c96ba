"""Sparse voxel volumes and LoD pyramids: the data model of DESIGN §2 and §5, and files.

A :class:`SparseVolume` is LoD 0: one SGGX lobe, per-axis coverage, occupancy, sample
count and material per occupied leaf voxel, sorted by linear index ``x + X*(y + Y*z)``.
A :class:`LodPyramid` holds level 0 (the volume) and coarser :class:`LodLevel` s with up
to ``K`` weighted lobes per voxel. Both save to ``.npz`` atomically with a format version;
:func:`load` reads either and names what is wrong with a bad file.
"""
import json
import os
import zipfile
import zlib

import numpy as np

from .fileio import atomic_path

FORMAT_VERSION = 1
_IDENTITY = np.array([1, 1, 1, 0, 0, 0], dtype=np.float32)


def _check(cond, msg):
    if not cond:
        raise ValueError(msg)


def _finite(a, name):
    if not np.all(np.isfinite(a)):
        bad = int(np.argwhere(~np.isfinite(a.reshape(a.shape[0], -1)).all(axis=1))[0, 0])
        raise ValueError("%s holds NaN or Inf at voxel %d" % (name, bad))


def _ints(a, name, shape, lo, hi, dtype):
    """``a`` as ``dtype`` after checking it holds whole numbers in [lo, hi] (no silent wrap)."""
    a = np.asarray(a)
    _check(a.shape == shape, "%s must be %s, got %s" % (name, shape, a.shape))
    if a.size == 0:
        return np.zeros(shape, dtype)
    _check(np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating) or a.dtype == bool,
           "%s must be integers, got dtype %s" % (name, a.dtype))
    per_voxel = int(np.prod(shape[1:], dtype=np.int64))
    if not np.issubdtype(a.dtype, np.integer):
        a = a.astype(np.float64)
        bad = ~np.isfinite(a) | (a != np.round(a))
        if np.any(bad):
            i = int(np.flatnonzero(bad)[0])
            raise ValueError("%s must hold whole numbers: %r at voxel %d" % (name, a.flat[i], i // per_voxel))
    bad = (a < lo) | (a > hi)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise ValueError("%s must lie in [%d, %d]: %r at voxel %d" % (name, lo, hi, a.flat[i].item(), i // per_voxel))
    return np.ascontiguousarray(a, dtype=dtype)


def _seal(obj, inputs):
    """Fix ``obj``'s data once it is made: its arrays read-only (a copy first where one is a
    writeable array the caller passed, or a view of one, so the caller's later writes cannot
    reach it past the checks), its fields refused by ``__setattr__``. Renders and pyramids
    derive tables from a level once (``render._TABLES``), so a level must not change."""
    mine = [a for a in inputs if isinstance(a, np.ndarray) and any(x.flags.writeable for x in _chain(a))]
    for name in obj._FIXED:
        a = obj.__dict__.get(name)
        if isinstance(a, np.ndarray):
            if any(np.may_share_memory(a, b) for b in mine):
                a = a.copy()
            a.flags.writeable = False
            obj.__dict__[name] = a
    obj.__dict__["_sealed"] = True


def _material_ranges(ranges, orientation):
    """``tangent_materials`` checked: a tuple of (lo, hi) int pairs, 0 <= lo < hi <= 2^32, for
    a "mixed" volume (required there), None for the others."""
    if orientation != "mixed":
        _check(ranges is None, "tangent_materials is for a 'mixed' volume only (this one holds %s)" % orientation)
        return None
    _check(ranges is not None, "a 'mixed' volume needs tangent_materials: the [lo, hi) material id ranges "
           "whose voxels hold tangent lobes (voxelize gives them)")
    try:
        out = tuple((int(lo), int(hi)) for lo, hi in ranges)
    except (TypeError, ValueError) as exc:
        raise ValueError("tangent_materials must be [lo, hi) pairs of material ids, got %r" % (ranges,)) from exc
    _check(len(out) > 0 and all(0 <= lo < hi <= 2**32 for lo, hi in out), "tangent_materials must be one or "
           "more [lo, hi) pairs with 0 <= lo < hi <= 2^32, got %r" % (ranges,))
    return out


def _chain(a):
    """``a`` and the arrays it is a view of (its ``base`` chain)."""
    while isinstance(a, np.ndarray):
        yield a
        a = a.base


def handed(a):
    """``a`` (an array nobody else writes) made read-only, with the arrays it is a view of, so
    that a volume made from it keeps it without a copy (:func:`_seal` copies an array it is
    given where that array, or what it views, can still be written)."""
    for x in _chain(a):
        try:
            x.flags.writeable = False
        except ValueError:  # a base that cannot take the flag (not an array's own memory)
            pass
    return a


def linear_index(coords, dims):
    """``x + X*(y + Y*z)`` as int64 for (N,3) coords and grid dims (X, Y, Z)."""
    c = np.asarray(coords, dtype=np.int64)
    X, Y = int(dims[0]), int(dims[1])
    return c[:, 0] + X * (c[:, 1] + Y * c[:, 2])


class LodLevel:
    """One level of a pyramid: up to K weighted SGGX lobes per voxel.

    Attributes
    ----------
    coords : (N, 3) int32, voxel coordinates at this level
    lobes : (N, K, 6) float32, normalised SGGX matrices (unused lobes: identity)
    weights : (N, K) float32, lobe weights (0 for unused lobes), summing to 1 per voxel
    coverage : (N, 3) float32, per-axis coverage in [0, 1]
    occupancy : (N,) float32
    material : (N,) uint32
    voxel_size : float, edge of one voxel at this level (world units)
    origin : (3,) float64, world position of voxel (0, 0, 0)'s corner
    dims : (3,) int64, grid size at this level
    orientation : None, "normals" or "tangents": what the lobes describe where it is not level
        0's (None): the coarse levels of a "mixed" volume hold flake lobes only (``build_lod``)

    A level is fixed once made, as a :class:`pyvox.Mesh` is: its arrays are read-only (copies
    of the writeable arrays passed in, so a caller's later writes do not reach it) and
    assigning a field raises ``AttributeError``; make a new level to change one. Renders
    cache the tables they derive from a level, which this keeps true.
    """

    #: the fields fixed once a level is made (make a new level to change one)
    _FIXED = ("coords", "lobes", "weights", "coverage", "occupancy", "material", "voxel_size", "origin", "dims",
              "orientation")

    def __setstate__(self, state):  # pickle and deepcopy: the copy's arrays fixed again
        self.__dict__.update(state)
        for name in self._FIXED:
            a = self.__dict__.get(name)
            if isinstance(a, np.ndarray):
                handed(a)
        self.__dict__["_sealed"] = True

    def __setattr__(self, name, value):
        if name in self._FIXED and self.__dict__.get("_sealed"):
            raise AttributeError("%s.%s is fixed once it is made (renders cache what they derive from it): make a "
                                 "new %s" % (type(self).__name__, name, type(self).__name__))
        object.__setattr__(self, name, value)

    def __init__(self, coords, lobes, weights, coverage, occupancy=None, material=None,
                 voxel_size=1.0, origin=(0.0, 0.0, 0.0), dims=None, orientation=None):
        inputs = (coords, lobes, weights, coverage, occupancy, material, origin, dims)
        self._init(coords, lobes, weights, coverage, occupancy, material, voxel_size, origin, dims)
        _check(orientation in (None, "normals", "tangents"),
               "a level's orientation must be None (level 0's), 'normals' or 'tangents', got %r" % (orientation,))
        self.orientation = orientation
        _seal(self, inputs)

    def _init(self, coords, lobes, weights, coverage, occupancy, material, voxel_size, origin, dims):
        coords = np.asarray(coords)
        _check(coords.ndim == 2 and coords.shape[1] == 3, "coords must be (N, 3), got %s" % (coords.shape,))
        n = coords.shape[0]
        coords = _ints(coords, "coords", (n, 3), 0, 2**31 - 2, np.int32)
        lobes = np.ascontiguousarray(lobes, dtype=np.float32)
        _check(lobes.ndim == 3 and lobes.shape[0] == n and lobes.shape[2] == 6,
               "lobes must be (N, K, 6) with N=%d, got %s" % (n, lobes.shape))
        weights = np.ascontiguousarray(weights, dtype=np.float32)
        _check(weights.shape == lobes.shape[:2], "weights must be %s, got %s" % (lobes.shape[:2], weights.shape))
        coverage = np.ascontiguousarray(coverage, dtype=np.float32)
        _check(coverage.shape == (n, 3), "coverage must be (%d, 3), got %s" % (n, coverage.shape))
        for a, name in ((lobes, "lobes"), (weights, "weights"), (coverage, "coverage")):
            if n:
                _finite(a, name)
        _check(n == 0 or (coverage.min() >= 0 and coverage.max() <= 1), "coverage must lie in [0, 1]")
        _check(n == 0 or weights.min() >= 0, "weights must be >= 0")
        if n:  # every lobe that carries weight is an SGGX matrix (the tracer would drop its NaNs)
            K, rows, w = lobes.shape[1], lobes.reshape(-1, 6), weights.ravel() > 0
            used = None if w.all() else np.flatnonzero(w)
            if used is not None:
                rows = rows[used]
            check_sggx_rows(rows, None if K == 1 and used is None else
                            (lambda i: "voxel %d, lobe %d" % divmod(int(i if used is None else used[i]), K)))
        self.coords, self.lobes, self.weights, self.coverage = coords, lobes, weights, coverage
        self.occupancy = (np.ascontiguousarray(occupancy, dtype=np.float32) if occupancy is not None
                          else coverage.min(axis=1) if n else np.zeros(0, np.float32))
        _check(self.occupancy.shape == (n,), "occupancy must be (%d,)" % n)
        if n:
            _finite(self.occupancy[:, None], "occupancy")
            _check(self.occupancy.min() >= 0 and self.occupancy.max() <= 1, "occupancy must lie in [0, 1]")
        self.material = (_ints(material, "material", (n,), 0, 2**32 - 1, np.uint32) if material is not None
                         else np.zeros(n, np.uint32))
        self.voxel_size = float(voxel_size)
        _check(np.isfinite(self.voxel_size) and self.voxel_size > 0, "voxel_size must be > 0")
        self.origin = np.asarray(origin, dtype=np.float64).reshape(3)
        _check(np.all(np.isfinite(self.origin)), "origin must be finite")
        if dims is None:
            dims = coords.max(axis=0).astype(np.int64) + 1 if n else np.ones(3, np.int64)
        self.dims = _ints(np.asarray(dims).reshape(-1), "dims", (3,), 1, 2**31 - 1, np.int64)
        cells = int(self.dims[0]) * int(self.dims[1]) * int(self.dims[2])
        _check(cells < 2**63, "dims %s hold %d cells, past the int64 linear index x + X (y + Y z) that orders "
               "voxels (at most 2^63 - 1; voxelize's grids reach 2^48)" % (self.dims.tolist(), cells))
        _check(n == 0 or (coords.min() >= 0 and np.all(coords.max(axis=0) < self.dims)),
               "coords must lie in [0, dims)")

    @classmethod
    def trusted(cls, coords, lobes, weights, coverage, occupancy, material, voxel_size, origin, dims, orientation=None):
        """A level from arrays the builder made (right dtypes, shapes and ranges), unchecked:
        validating a level costs more than building it with the closed-form distance."""
        lev = cls.__new__(cls)
        lev.orientation = orientation
        lev.coords, lev.lobes, lev.weights, lev.coverage = coords, lobes, weights, coverage
        lev.occupancy, lev.material, lev.voxel_size = occupancy, material, float(voxel_size)
        lev.origin = np.asarray(origin, dtype=np.float64).reshape(3)
        lev.dims = np.asarray(dims, dtype=np.int64).reshape(3)
        _seal(lev, (origin, dims))
        return lev

    @property
    def max_lobes(self):
        return self.lobes.shape[1]

    def __len__(self):
        return self.coords.shape[0]

    def nbytes(self, encoded=False):
        """Storage bytes: coords 12, per lobe 24 (6 with 8-bit encoding) + weight 4, coverage 12."""
        per_lobe = (6 if encoded else 24) + 4
        return len(self) * (12 + 12 + self.max_lobes * per_lobe)

    def _arrays(self, prefix):
        return {prefix + k: getattr(self, k) for k in ("coords", "lobes", "weights", "coverage", "occupancy", "material")}


def check_sggx_rows(S, where=None, subject="volume has no valid orientation data"):
    """A ValueError naming the first row of ``S`` (N, 6) (xx, yy, zz, xy, xz, yz) that is not
    an SGGX matrix: zero, a negative diagonal, a 2x2 minor below zero, or a determinant below
    zero (float32 slack: ``-1e-5 tr^3``; with the minors and the diagonal this is Sylvester's
    test for a positive semi-definite matrix, which the minors alone are not: [1, 1, 1, 0.9,
    0.9, -0.9] has an eigenvalue -0.8). ``where(i)`` names row i in the message (default
    ``"voxel i"``), after ``subject``. Rows go in chunks of 2^20 (float64 temporaries of
    about 100 MiB whatever the volume's size)."""
    S = np.asarray(S)
    for c0 in range(0, len(S), 1 << 20):
        xx, yy, zz, xy, xz, yz = np.ascontiguousarray(S[c0:c0 + (1 << 20)].T, dtype=np.float64)   # rows: contiguous
        tr = xx + yy + zz
        det = xx * (yy * zz - yz * yz) - xy * (xy * zz - yz * xz) + xz * (xy * yz - yy * xz)
        bad = ~(tr > 0) | (xx < 0) | (yy < 0) | (zz < 0) | (xy * xy > xx * yy * (1 + 1e-5) + 1e-12) \
            | (xz * xz > xx * zz * (1 + 1e-5) + 1e-12) | (yz * yz > yy * zz * (1 + 1e-5) + 1e-12) \
            | (det < -1e-5 * tr * tr * tr)
        if not np.any(bad):
            continue
        i = c0 + int(np.flatnonzero(bad)[0])
        at = where(i) if where is not None else "voxel %d" % i
        raise ValueError("%s at %s (sggx %s is not a positive semi-definite SGGX matrix)"
                         % (subject, at, np.asarray(S)[i].tolist()))


class SparseVolume(LodLevel):
    """LoD 0: one SGGX lobe per occupied leaf voxel (DESIGN §2).

    Parameters
    ----------
    coords : (N, 3) int, leaf voxel coordinates (>= 0)
    sggx : (N, 6) float, ``[Sxx, Syy, Szz, Sxy, Sxz, Syz]``
    coverage : (N, 3) float in [0, 1], per-axis coverage
    count : (N,) int, samples per voxel (default 1)
    occupancy : (N,) float in [0, 1] (default: the smallest coverage)
    material : (N,) int (default 0)
    voxel_size : float > 0
    origin : (3,) float, world position of the grid's corner
    dims : (3,) int, grid size in voxels (default: ``coords.max(0) + 1``)
    orientation : {"normals", "tangents", "mixed"}, what the lobes describe ("mixed": a scene of
        meshes (normals) and curves (tangents); the material id tells which)
    tangent_materials : for "mixed" only (and needed there): the material ids whose voxels hold
        tangent lobes, as ``[lo, hi)`` ranges (``voxelize`` gives each primitive kind its range;
        a voxel that both kinds reach holds one lobe of their pooled samples, and its material
        is its most frequent one)
    voxels_per_block : int or None, the L1 block edge the volume was made with (voxelize's)
    block_mask : (B, 3) int32 or None, the block coordinates of its valid L1 blocks (what the
        vertex map kept; a list, despite its name), as voxelize found them
    stats : dict, how the volume was made

    Voxels are re-sorted by linear index when not already sorted; duplicates raise. The
    arrays and the fields above are fixed once made (:class:`LodLevel`); ``stats``,
    ``block_mask`` and ``voxels_per_block`` are not.
    """

    _FIXED = LodLevel._FIXED + ("count", "tangent_materials")

    def __init__(self, coords, sggx, coverage, count=None, occupancy=None, material=None,
                 voxel_size=1.0, origin=(0.0, 0.0, 0.0), dims=None, orientation="normals",
                 voxels_per_block=None, block_mask=None, stats=None, tangent_materials=None):
        inputs = (coords, sggx, coverage, count, occupancy, material, origin, dims)
        coords = np.asarray(coords)
        _check(coords.ndim == 2 and coords.shape[1] == 3, "coords must be (N, 3), got %s" % (coords.shape,))
        _check(np.issubdtype(coords.dtype, np.integer) or coords.size == 0, "coords must be integers")
        sggx = np.asarray(sggx, dtype=np.float32)
        n = coords.shape[0]
        _check(sggx.shape == (n, 6), "sggx must be (%d, 6), got %s" % (n, sggx.shape))
        if n:
            _finite(sggx, "sggx")  # LodLevel checks the rows
        _check(orientation in ("normals", "tangents", "mixed"), "orientation must be 'normals', 'tangents' or 'mixed', got %r" % (orientation,))
        self._init(coords, sggx[:, None, :], np.ones((n, 1), np.float32), coverage, occupancy,
                   material, voxel_size, origin, dims)
        self.count = (_ints(count, "count", (n,), 0, 2**32 - 1, np.uint32) if count is not None
                      else np.ones(n, np.uint32))
        key = linear_index(self.coords, self.dims)
        if n > 1 and np.any(np.diff(key) <= 0):
            order = np.argsort(key, kind="stable")
            key = key[order]
            _check(np.all(np.diff(key) > 0), "coords hold duplicate voxels")
            for name in ("coords", "lobes", "weights", "coverage", "occupancy", "material", "count"):
                setattr(self, name, np.ascontiguousarray(getattr(self, name)[order]))
        self.orientation = orientation
        self.tangent_materials = _material_ranges(tangent_materials, orientation)
        self.voxels_per_block = voxels_per_block
        self.block_mask = block_mask
        self.stats = dict(stats or {})
        _seal(self, inputs)

    @classmethod
    def trusted(cls, coords, sggx, coverage, count, occupancy, material, voxel_size, origin, dims,
                orientation="normals", voxels_per_block=None, block_mask=None, stats=None, tangent_materials=None):
        """A volume from arrays the voxelizer made, unchecked: (N, 3) int32 coords sorted by
        linear index without duplicates, (N, 6) float32 sggx, (N, 3) float32 coverage in
        [0, 1], (N,) uint32 count, float32 occupancy, uint32 material. Validating 30 M
        voxels costs seconds the pipeline has already guaranteed."""
        vol = cls.__new__(cls)
        n = len(coords)
        vol.coords, vol.lobes, vol.weights, vol.coverage = coords, sggx[:, None, :], np.ones((n, 1), np.float32), coverage
        vol.occupancy, vol.material, vol.count, vol.voxel_size = occupancy, material, count, float(voxel_size)
        vol.origin = np.asarray(origin, dtype=np.float64).reshape(3)
        vol.dims = np.asarray(dims, dtype=np.int64).reshape(3)
        vol.orientation, vol.voxels_per_block, vol.block_mask = orientation, voxels_per_block, block_mask
        vol.tangent_materials = _material_ranges(tangent_materials, orientation)
        vol.stats = dict(stats or {})
        _seal(vol, (origin, dims))
        return vol

    def tangent_voxels(self):
        """(N,) bool: the voxels whose lobe describes fiber tangents (all of a "tangents"
        volume, none of a "normals" one, those of ``tangent_materials`` in a "mixed" one)."""
        if self.orientation != "mixed":
            return np.full(len(self), self.orientation == "tangents")
        m = self.material.astype(np.int64)
        return np.any([(m >= lo) & (m < hi) for lo, hi in self.tangent_materials], axis=0)

    @property
    def sggx(self):
        """(N, 6) float32 lobe per voxel."""
        return self.lobes[:, 0, :]

    @property
    def resolution(self):
        """Leaf voxels along the longest axis."""
        return int(self.dims.max())

    @property
    def bbox(self):
        """(2, 3) world box of the grid."""
        return np.stack([self.origin, self.origin + self.dims * self.voxel_size])

    def save(self, path):
        """Write the volume to ``path``, an ``.npz`` with a format version, atomically: a
        temporary file beside it, then renamed over it, so a failed or interrupted save
        leaves any old file as it was. Missing folders are created.

        Raises
        ------
        ValueError
            When ``path`` does not end in ``.npz``.
        OSError
            When the file cannot be written (no permission, a full disk); the message
            names ``path``.
        """
        arrays = self._arrays("")
        arrays["count"] = self.count
        meta = {"kind": "volume", "version": FORMAT_VERSION, "voxel_size": self.voxel_size,
                "origin": self.origin.tolist(), "dims": self.dims.tolist(),
                "orientation": self.orientation, "voxels_per_block": self.voxels_per_block,
                "stats": _jsonable(self.stats), "tangent_materials": _jsonable(self.tangent_materials)}
        if self.block_mask is not None:
            arrays["block_mask"] = np.asarray(self.block_mask)
        _save_npz(path, meta, arrays)

    def __repr__(self):
        return "SparseVolume(%d voxels, dims=%s, voxel_size=%g, %s)" % (
            len(self), tuple(int(x) for x in self.dims), self.voxel_size, self.orientation)


class LodPyramid:
    """Level 0 (a :class:`SparseVolume`) and coarser :class:`LodLevel` s.

    ``levels[k]`` has voxels ``2**k`` times the leaf size; ``params`` records how it was built.
    """

    def __init__(self, levels, params=None):
        _check(len(levels) >= 1 and isinstance(levels[0], SparseVolume), "levels[0] must be a SparseVolume")
        for k, lev in enumerate(levels[1:], start=1):  # only level 0 tells voxels apart by material
            _check(levels[0].orientation != "mixed" or getattr(lev, "orientation", None) is not None,
                   "level %d of a pyramid over a 'mixed' volume must say what its lobes describe "
                   "(orientation='normals', as build_lod makes them)" % k)
        self.levels = list(levels)
        self.params = dict(params or {})

    def __len__(self):
        return len(self.levels)

    def save(self, path):
        """Write the pyramid to ``path`` (``.npz``), as :meth:`SparseVolume.save` does."""
        v = self.levels[0]
        arrays = {}
        arrays.update(v._arrays("l0_"))
        arrays["l0_count"] = v.count
        if v.block_mask is not None:
            arrays["l0_block_mask"] = np.asarray(v.block_mask)
        meta = {"kind": "pyramid", "version": FORMAT_VERSION, "n_levels": len(self.levels),
                "params": _jsonable(self.params), "orientation": v.orientation,
                "stats": _jsonable(v.stats), "voxels_per_block": v.voxels_per_block,
                "tangent_materials": _jsonable(v.tangent_materials),
                "levels": [{"voxel_size": l.voxel_size, "origin": l.origin.tolist(), "dims": l.dims.tolist(),
                            "orientation": l.orientation if k else None} for k, l in enumerate(self.levels)]}
        for k, lev in enumerate(self.levels[1:], start=1):
            arrays.update(lev._arrays("l%d_" % k))
        _save_npz(path, meta, arrays)

    def __repr__(self):
        return "LodPyramid(%d levels: %s voxels)" % (len(self.levels), [len(l) for l in self.levels])


def _jsonable(x):
    return json.loads(json.dumps(x, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))


def _save_npz(path, meta, arrays):
    path = str(path)
    if not path.lower().endswith(".npz"):
        raise ValueError("volume and pyramid files end in .npz, got %r" % path)
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, __meta__=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)


def load(path):
    """Read a volume or pyramid saved by pyvox.

    Raises
    ------
    ValueError
        When the file is not a pyvox file, is truncated or corrupt, or has an unknown
        format version; the message names the file and the problem.
    FileNotFoundError, IsADirectoryError
        When ``path`` does not exist, or is a folder.
    """
    path = str(path)
    if os.path.isdir(path):
        raise IsADirectoryError("%s is a folder, not a pyvox file" % path)
    try:
        z = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise
    except ValueError as exc:  # numpy reads a file that is neither .npy nor .npz as a pickle
        raise ValueError("%s is not a pyvox file (not an .npz archive)" % path) from exc
    except (zipfile.BadZipFile, EOFError, OSError) as exc:
        raise ValueError("%s is truncated or corrupt: %s" % (path, exc)) from exc
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise ValueError("%s is not a pyvox file (a single array, not an .npz archive)" % path)
    with z:
        if "__meta__" not in z.files:  # the archive's directory: nothing decompressed yet
            raise ValueError("%s is not a pyvox file (no __meta__ record)" % path)
        try:  # a bad CRC, a cut stream, a broken array header or JSON: all ValueError or below
            meta = json.loads(bytes(z["__meta__"]).decode())
            data = {k: z[k] for k in z.files if k != "__meta__"}
        except (ValueError, zipfile.BadZipFile, EOFError, OSError, KeyError, zlib.error) as exc:
            raise ValueError("%s is truncated or corrupt: %s" % (path, exc)) from exc
    for a in data.values():  # the file's own arrays: the volume keeps them without a copy
        handed(a)
    if not isinstance(meta, dict):
        raise ValueError("%s is not a pyvox file (its __meta__ is not a record)" % path)
    if meta.get("version") != FORMAT_VERSION:
        raise ValueError("%s has format version %r; this pyvox reads version %d" % (path, meta.get("version"), FORMAT_VERSION))
    try:
        if meta["kind"] == "volume":
            return SparseVolume(data["coords"], data["lobes"][:, 0, :], data["coverage"], data["count"],
                                data["occupancy"], data["material"], meta["voxel_size"], meta["origin"],
                                meta["dims"], meta["orientation"], meta.get("voxels_per_block"),
                                data.get("block_mask"), meta.get("stats"), meta.get("tangent_materials"))
        if meta["kind"] == "pyramid":
            L = meta["levels"]
            l0 = SparseVolume(data["l0_coords"], data["l0_lobes"][:, 0, :], data["l0_coverage"], data["l0_count"],
                              data["l0_occupancy"], data["l0_material"], L[0]["voxel_size"], L[0]["origin"],
                              L[0]["dims"], meta["orientation"], meta.get("voxels_per_block"),
                              data.get("l0_block_mask"), meta.get("stats"), meta.get("tangent_materials"))
            levels = [l0]
            for k in range(1, meta["n_levels"]):
                p = "l%d_" % k
                levels.append(LodLevel(data[p + "coords"], data[p + "lobes"], data[p + "weights"], data[p + "coverage"],
                                       data[p + "occupancy"], data[p + "material"], L[k]["voxel_size"],
                                       L[k]["origin"], L[k]["dims"], L[k].get("orientation")))
            return LodPyramid(levels, meta.get("params"))
    except KeyError as exc:
        raise ValueError("%s lacks the record %s" % (path, exc)) from exc
    except (IndexError, TypeError) as exc:
        raise ValueError("%s holds malformed records: %s" % (path, exc)) from exc
    except ValueError as exc:  # the volume's own checks: name the file they read
        raise ValueError("%s: %s" % (path, exc)) from exc
    if meta.get("kind") == "curves":
        raise ValueError("%s holds curves (Curves.save), not a volume: pyvox.load reads volumes and pyramids; "
                         "voxelize it first (pyvox.Curves.load, then pyvox.voxelize, or pyvox voxelize)" % path)
    raise ValueError("%s holds an unknown kind %r" % (path, meta.get("kind")))
