"""Triangle meshes: validated arrays, face frames, loading through trimesh.

A :class:`Mesh` holds what the voxelizer reads: vertices, triangles, optional vertex
normals and UVs, a material id per face, and optional textured orientation data (a
tangent-space normal map, or a tangent map) sampled through the UVs.
"""
import errno
import os
import re
import warnings

import numpy as np


def _check(cond, msg):
    if not cond:
        raise ValueError(msg)


#: float32 k / 255, correctly rounded, for k in [0, 255]: the values of an 8-bit map
UNIT_BYTES = np.arange(256, dtype=np.float32) / np.float32(255)


def _pack_unit_bytes(a):
    """(H, W, 3) float32 in [0, 1] -> (H, W) uint32 ``r | g << 8 | b << 16`` when every
    value is UNIT_BYTES[k] for some k, else None."""
    k = np.rint(np.clip(a, 0.0, 1.0) * np.float32(255)).astype(np.uint8)
    if not np.array_equal(UNIT_BYTES[k], a):
        return None
    k = k.astype(np.uint32)
    return np.ascontiguousarray(k[:, :, 0] | (k[:, :, 1] << 8) | (k[:, :, 2] << 16))


def _gltf_normal_textures(path):
    """{material name: (scale, texCoord, mime type)} of a glTF/GLB file's materials that
    name a normal texture (trimesh keeps the image alone); {} for other files. Unnamed
    materials (trimesh's name None) share the key None: one entry where they agree."""
    import json
    import struct
    ext = os.path.splitext(path)[1].lower()
    try:
        if ext == ".glb":
            with open(path, "rb") as fh:
                head = fh.read(20)
                if len(head) < 20 or head[:4] != b"glTF" or head[16:20] != b"JSON":
                    return {}
                doc = json.loads(fh.read(struct.unpack_from("<I", head, 12)[0]))
        elif ext == ".gltf":
            with open(path, "rb") as fh:
                doc = json.loads(fh.read())
        else:
            return {}
    except (OSError, ValueError, UnicodeDecodeError):
        return {}  # trimesh has read it; what it did not keep stays at its defaults
    out = {}
    textures, images = doc.get("textures", []), doc.get("images", [])
    for mat in doc.get("materials", []):
        nt = mat.get("normalTexture")
        if not isinstance(nt, dict):
            continue  # a part finds its material by name (trimesh keeps no index), unnamed by None
        what = None  # the image: its type, or the file it names
        try:
            tex = textures[int(nt.get("index", -1))]
            src = tex.get("source")
            for e in tex.get("extensions", {}).values():  # KHR_texture_basisu, EXT_texture_webp
                src = e.get("source", src) if src is None else src
            img = images[int(src)] if src is not None else {}
            what = img.get("mimeType")
            if what is None and isinstance(img.get("uri"), str) and not img["uri"].startswith("data:"):
                f = os.path.join(os.path.dirname(path), img["uri"])
                what = ("file %s" if os.path.exists(f) else "missing file %s") % img["uri"]
        except (IndexError, TypeError, ValueError, AttributeError):
            pass
        entry = (float(nt.get("scale", 1.0)), int(nt.get("texCoord", 0)), what)
        name = mat.get("name") or None
        # materials sharing a name (or none) that differ in what pyvox reads: no telling which is whose
        old = out.get(name, entry)
        out[name] = old if old is not AMBIGUOUS and old[:2] == entry[:2] else AMBIGUOUS
    return out


#: ``_gltf_normal_textures``'s entry for a name two materials with different settings share
AMBIGUOUS = ("ambiguous",)


def _ply_header(path):
    """``(format, [(element, count), ...], header bytes)`` of a PLY file, or None when its
    header cannot be read."""
    with open(path, "rb") as f:
        head = f.read(1 << 16)
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        return None
    nl = head.find(b"\n", end)
    fmt, elements = None, []
    for line in head[:end].decode("ascii", "replace").splitlines():
        w = line.split()
        if len(w) >= 2 and w[0] == "format":
            fmt = w[1]
        elif len(w) == 3 and w[0] == "element" and w[2].isdigit():
            elements.append((w[1], int(w[2])))
    return fmt, elements, (nl + 1 if nl >= 0 else len(head))


def _declared(elements):
    return ", ".join("%d %s" % (n, {"vertex": "vertices", "face": "faces", "edge": "edges"}.get(e, e))
                     for e, n in elements)


def _dump_with_normals(scene):
    """``scene.dump()``'s triangle meshes (every one moved to its instances, in the same
    order), each one's vertex normals from the file, moved alike, or None where the file had
    none, and each one's node name.
    trimesh keeps a file's normals in the geometry's cache, which copies drop, and computes
    them from the winding when asked; so they are read from the cache before the copy."""
    import trimesh
    geoms, normals, names = [], [], []
    for node in scene.graph.nodes_geometry:
        transform, name = scene.graph[node]
        g = scene.geometry[name]
        if not isinstance(g, trimesh.Trimesh):  # points and paths: no triangles to keep
            continue
        try:  # the cache's lookup, which first checks the geometry has not changed since
            vn = g._cache["vertex_normals"]
        except (AttributeError, KeyError, TypeError):
            vn = None
        if vn is not None:
            vn = np.asarray(vn, np.float64)
            if vn.shape != (len(g.vertices), 3) or not np.all(np.isfinite(vn)):
                vn = None
        cur = g.copy()
        cur.apply_transform(transform)
        if vn is not None:  # normals move by the inverse transpose: the adjugate, as trimesh's
            L = np.asarray(transform, np.float64)[:3, :3]  # (valid for a singular L too)
            adj = np.cross(L.T[[1, 2, 0]], L.T[[2, 0, 1]])  # rows c1 x c2, c2 x c0, c0 x c1 of L's columns
            vn = vn @ (-adj if np.linalg.det(L) < 0 else adj)  # det(L) inv(L), its sign dropped
            ln = np.linalg.norm(vn, axis=1, keepdims=True)
            vn = np.where(ln > 0, vn / np.where(ln > 0, ln, 1.0), 0.0)
        geoms.append(cur)
        normals.append(vn)
        names.append(str(node) if node is not None else str(name))
    return geoms, normals, names


def _check_stl_size(path):
    """A truncated STL named as such before trimesh reads it (trimesh calls one a file with
    no triangles).

    Raises
    ------
    ValueError naming what the file's header declares and what the file holds
    """
    size = os.path.getsize(path)
    if path.lower().endswith(".stl") and size >= 84:
        with open(path, "rb") as f:
            head = f.read(84)
        n = int(np.frombuffer(head[80:84], "<u4")[0])
        if 84 + 50 * n == size:
            return  # binary, whole
        if head.lstrip().startswith(b"solid"):  # ASCII
            with open(path, "rb") as f:
                f.seek(max(0, size - 1024))
                tail = f.read()
            if b"endsolid" not in tail:
                raise ValueError("%s is an ASCII STL without its closing 'endsolid' line: truncated?" % path)
            return
        raise ValueError("%s: a binary STL whose header declares %d triangles (%d bytes) but the file has %d bytes: "
                         "truncated or corrupt" % (path, n, 84 + 50 * n, size))


#: OBJ records and the fields a whole one has at least (after its keyword)
_OBJ_MIN_FIELDS = {b"v": 3, b"vt": 1, b"vn": 3, b"f": 3, b"l": 2, b"p": 1}


def _check_obj_tail(path):
    """A cut OBJ named as such before trimesh reads it, which it does silently (a cut Spot
    loaded with 1495 of its 5856 faces): an OBJ has no counts, but a file cut mid-record ends
    without a newline in a record with too few fields or an index cut after its '/'. A file
    cut exactly at a line's end cannot be told from a whole one."""
    if not path.lower().endswith(".obj"):
        return
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        f.seek(max(0, size - 4096))
        tail = f.read()
    if not tail or tail.endswith(b"\n") or tail.endswith(b"\r"):
        return
    last = tail.rsplit(b"\n", 1)[-1].strip()
    fields = last.split()
    need = _OBJ_MIN_FIELDS.get(fields[0]) if fields else None
    if need is not None and (len(fields) - 1 < need or fields[-1].endswith(b"/")):
        raise ValueError("%s ends inside a record (%r, without its newline): truncated?"
                         % (path, last[:60].decode("ascii", "replace")))


def _check_ply_counts(path, parts):
    """A truncated ASCII PLY named by what its header declares: trimesh reads its first lines
    as the whole mesh (987 of 1280 faces of a cut one, silently). With ``process=False`` a
    whole file gives every declared vertex and at least the declared faces (polygons split)."""
    h = _ply_header(path) if path.lower().endswith(".ply") else None
    if h is None or h[0] != "ascii":
        return
    want = dict(h[1])
    nv, nf = sum(len(p.vertices) for p in parts), sum(len(p.faces) for p in parts)
    if nv < want.get("vertex", 0) or nf < want.get("face", 0):
        raise ValueError("%s: an ASCII PLY whose header declares %s but the file holds %d vertices and %d faces: "
                         "truncated" % (path, _declared(h[1]), nv, nf))


def _frozen(a, dtype=None):
    """A read-only C-contiguous copy of a (the mesh's own: a caller's later writes to the
    array it passed do not reach it, and its derived arrays are computed once)."""
    a = np.array(a, dtype=dtype, order="C")
    a.flags.writeable = False
    return a


def _cached(fn):
    """A Mesh method computed once (the mesh's arrays are read-only): its read-only result,
    kept by :meth:`Mesh.derived`."""
    name = "_" + fn.__name__

    def get(self):
        return self.derived(name, lambda: fn(self))
    get.__name__, get.__doc__ = fn.__name__, fn.__doc__
    return get


class Mesh:
    """A triangle mesh. Its arrays are read-only copies of the ones given (make a new Mesh
    to change one), so its face normals and frames are computed once, on first use.

    Parameters
    ----------
    vertices : (n, 3) float, finite
    faces : (m, 3) int, indices into ``vertices``
    normals : (n, 3) float, optional vertex normals (used to orient face normals
        consistently with the shading normals; sample orientation is the face normal
        unless a normal map is given)
    uvs : (n, 2) float, optional texture coordinates (needed by ``normal_map``)
    material_ids : (m,) int in [0, 2^23), optional material id per face (default 0)
    normal_map : (H, W, 3) float in [0, 1] or unsigned integers (uint8: k / 255, uint16:
        k / 65535), optional tangent-space normal map, a direction d stored as (d + 1) / 2
        (OpenGL convention: +y up, as glTF), sampled bilinearly through ``uvs``; a fourth
        channel is ignored. A list of such maps (of any sizes) gives each face the map
        ``map_faces`` names (a glTF scene's parts, each with its own texture).
    tangent_map : (H, W, 3), the same encoding (or a list, as ``normal_map``), optional
        tangent-space tangent map: with ``orientation="tangents"`` each sample's tangent is
        the map's direction in the face's frame (brushed metal)
    map_faces : (m,) bool or int, optional: the map of each face. bool: the faces the (one)
        map applies to; int: an index into the list of maps, -1 for none. Faces without a
        map keep their face orientation (a glTF part without a texture). Default: every
        face reads map 0; needed with several maps.
    normal_scale : float or (m,) float, optional glTF ``normalTexture.scale`` per face: the
        map's tangent-space x and y are scaled by it before the direction is normalized
        (the face frame's T and B rows are; default 1)
    name : str, optional
    part_names : sequence of str, optional: the name of each material id, ``n_materials`` of
        them (``Mesh.load``: each part's node name, so ids can be told apart)

    Raises
    ------
    ValueError
        Naming the first bad vertex or face, an empty mesh, a map without UVs or with
        values outside [0, 1].
    """

    def __init__(self, vertices, faces, normals=None, uvs=None, material_ids=None,
                 normal_map=None, tangent_map=None, name=None, map_faces=None, normal_scale=None, part_names=None):
        v = np.asarray(vertices, dtype=np.float64)
        _check(v.ndim == 2 and v.shape[1] == 3, "vertices must be (n, 3), got %s" % (v.shape,))
        _check(v.shape[0] > 0, "the mesh is empty (no vertices)")
        bad = ~np.isfinite(v).all(axis=1)
        _check(not bad.any(), "vertex %d is NaN or Inf" % int(np.argmax(bad)) if bad.any() else "")
        f = np.asarray(faces)
        _check(f.ndim == 2 and f.shape[1] == 3, "faces must be (m, 3), got %s" % (f.shape,))
        _check(f.shape[0] > 0, "the mesh is empty (no faces)")
        _check(np.issubdtype(f.dtype, np.integer), "faces must be integers, got %s" % f.dtype)
        oob = (f < 0) | (f >= v.shape[0])
        if oob.any():
            i = int(np.argmax(oob.any(axis=1)))
            raise ValueError("face %d has a vertex index out of range [0, %d): %s" % (i, v.shape[0], f[i].tolist()))
        self.vertices = _frozen(v)
        self.faces = _frozen(f, np.int64)
        m = self.faces.shape[0]
        self.normals = None
        if normals is not None:
            nv = np.asarray(normals, dtype=np.float64)
            _check(nv.shape == v.shape, "normals must be %s, got %s" % (v.shape, nv.shape))
            _check(np.isfinite(nv).all(), "normals hold NaN or Inf")
            self.normals = _frozen(nv)
        self.uvs = None
        if uvs is not None:
            uv = np.asarray(uvs, dtype=np.float64)
            _check(uv.shape == (v.shape[0], 2), "uvs must be (%d, 2), got %s" % (v.shape[0], uv.shape))
            _check(np.isfinite(uv).all(), "uvs hold NaN or Inf")
            self.uvs = _frozen(uv)
        if material_ids is None:
            self.material_ids = _frozen(np.zeros(m, dtype=np.uint32))
        else:
            mid = np.asarray(material_ids)
            _check(mid.shape == (m,), "material_ids must be (%d,), got %s" % (m, mid.shape))
            _check(np.issubdtype(mid.dtype, np.integer) and (mid >= 0).all() and (mid < 2**23).all(),
                   "material_ids must be integers in [0, 2^23)")
            self.material_ids = _frozen(mid, np.uint32)
        self.normal_maps = self._maps(normal_map, "normal_map")
        self.tangent_maps = self._maps(tangent_map, "tangent_map")
        counts = [len(x) for x in (self.normal_maps, self.tangent_maps) if x is not None]
        self.map_faces = None
        if map_faces is not None:
            mf = np.asarray(map_faces)
            _check(mf.shape == (m,) and (mf.dtype == bool or np.issubdtype(mf.dtype, np.integer)),
                   "map_faces must be (%d,) bool or int, got %s %s" % (m, mf.shape, mf.dtype))
            _check(bool(counts), "map_faces needs a normal_map or a tangent_map")
            if mf.dtype == bool:
                _check(max(counts) == 1, "map_faces must name each face's map (int, -1 for none) with %d maps"
                       % max(counts))
                self.map_faces = None if mf.all() else _frozen(mf)
            else:
                bad = (mf < -1) | (mf >= min(counts))
                _check(not bad.any(), "map_faces[%d] = %d is not a map index in [-1, %d)"
                       % (int(np.argmax(bad)), int(mf[np.argmax(bad)]) if bad.any() else 0, min(counts)))
                if max(counts) == 1:
                    self.map_faces = None if (mf == 0).all() else _frozen(mf == 0)
                else:
                    self.map_faces = _frozen(mf.astype(np.int32))
        elif counts and max(counts) > 1:
            raise ValueError("%d maps need map_faces: the map of each face (int, -1 for none)" % max(counts))
        self.normal_scale = None
        if normal_scale is not None:
            ns = np.asarray(normal_scale, dtype=np.float64)
            _check(ns.shape in ((), (m,)), "normal_scale must be a number or (%d,), got %s" % (m, ns.shape))
            ns = np.broadcast_to(ns, (m,))
            _check(np.isfinite(ns).all(), "normal_scale holds NaN or Inf")
            _check(self.normal_maps is not None, "normal_scale needs a normal_map")
            self.normal_scale = None if (ns == 1.0).all() else _frozen(ns)
        self.name = name
        self.part_names = None
        if part_names is not None:
            names = tuple(part_names)
            _check(len(names) == self.n_materials and all(isinstance(x, str) for x in names),
                   "part_names must be %d strings, one a material id, got %r" % (self.n_materials, part_names))
            self.part_names = names
        self.__dict__["_sealed"] = True

    #: the arrays a Mesh fixes at construction (its derived arrays are computed from them once)
    _FIXED = frozenset({"vertices", "faces", "normals", "uvs", "material_ids", "normal_maps", "tangent_maps",
                        "map_faces", "normal_scale", "part_names"})

    def __setattr__(self, name, value):
        if name in self._FIXED and self.__dict__.get("_sealed"):
            raise AttributeError("Mesh.%s is fixed once the mesh is made (its normals and frames are computed "
                                 "from it once): make a new Mesh" % name)
        object.__setattr__(self, name, value)

    def __getstate__(self):  # pickle (Dask ships meshes so) and deepcopy: without the derived caches
        return {k: v for k, v in self.__dict__.items() if k not in ("_derived", "_packed_maps")}

    def __setstate__(self, state):  # the copy's arrays fixed again (unpickled arrays are writeable)
        from .volume import handed
        self.__dict__.update(state)
        for v in state.values():
            for a in (v if isinstance(v, tuple) else (v,)):  # a tuple: a list of maps
                if isinstance(a, np.ndarray):
                    handed(a)

    def derived(self, key, fn):
        """``fn()``, computed once for this mesh under ``key`` and kept (its arrays are fixed,
        so what is computed from them alone stays valid): for callers' own per-mesh data, e.g.
        the voxelizer's mapped-face frames and wrapped texture coordinates (keys apart from
        the mesh's own: a tuple naming the caller; the mesh's own cached methods keep theirs
        here too). Arrays in the result are made read-only in place (``fn`` should return
        fresh ones); a call that raises keeps nothing; pickles and copies leave the cache
        behind."""
        cache = self.__dict__.setdefault("_derived", {})
        if key not in cache:
            out = fn()
            for a in (out if isinstance(out, tuple) else (out,)):
                if isinstance(a, np.ndarray):
                    a.flags.writeable = False
            cache[key] = out
        return cache[key]

    def _maps(self, img, name):
        """A map or a list of maps -> a tuple of checked float32 maps, or None."""
        if img is None:
            return None
        if isinstance(img, (list, tuple)) and img and any(isinstance(x, np.ndarray) or x is None or np.ndim(x) == 3
                                                          for x in img):
            for k, x in enumerate(img):
                _check(x is not None, "%s[%d] is None (a list of maps holds images)" % (name, k))
            return tuple(self._map(x, "%s[%d]" % (name, k)) for k, x in enumerate(img))
        _check(not (isinstance(img, (list, tuple)) and not img), "%s is an empty list" % name)
        return (self._map(img, name),)

    @staticmethod
    def _one(maps):
        return None if maps is None else (maps[0] if len(maps) == 1 else maps)

    @property
    def normal_map(self):
        """The normal map, (H, W, 3) float32 (read-only); with several, the tuple of them
        (``normal_maps``); None without one."""
        return self._one(self.normal_maps)

    @property
    def tangent_map(self):
        """The tangent map, as :attr:`normal_map`."""
        return self._one(self.tangent_maps)

    @property
    def n_maps(self):
        """How many maps the faces index (normal or tangent maps; 0 without)."""
        return max(len(x) for x in (self.normal_maps, self.tangent_maps, ()) if x is not None)

    def face_map(self):
        """(m,) int32: each face's map index, -1 for none (every face 0 without
        ``map_faces``), or None without maps."""
        if not self.n_maps:
            return None
        if self.map_faces is None:
            return np.zeros(self.n_faces, np.int32)
        if self.map_faces.dtype == bool:
            return np.where(self.map_faces, 0, -1).astype(np.int32)
        return self.map_faces

    def _map(self, img, name):
        if self.uvs is None:
            raise ValueError("%s needs texture coordinates, but the mesh has no uvs" % name)
        raw = np.asarray(img)
        if raw.ndim != 3 or raw.shape[2] < 3:
            raise ValueError("%s must be an (H, W, 3) image, got %s" % (name, raw.shape))
        _check(raw.shape[0] > 0 and raw.shape[1] > 0, "%s is empty: %s" % (name, raw.shape))
        raw = raw[:, :, :3]
        if np.issubdtype(raw.dtype, np.unsignedinteger):  # 8- or 16-bit texels: k / (2^bits - 1)
            a = raw.astype(np.float32) / np.float32(np.iinfo(raw.dtype).max)  # as Mesh.load's k / 255
        else:
            _check(np.issubdtype(raw.dtype, np.floating), "%s must hold floats in [0, 1] or unsigned integers, got %s"
                   % (name, raw.dtype))
            a = raw.astype(np.float32)
            _check(np.isfinite(a).all(), "%s holds NaN or Inf" % name)
            lo, hi = float(a.min()), float(a.max())
            _check(lo >= 0.0 and hi <= 1.0,
                   "%s values must lie in [0, 1] (a direction d stored as (d + 1) / 2), got %.4g .. %.4g; pass an "
                   "8-bit image as uint8, or a map in [-1, 1] as (map + 1) / 2" % (name, lo, hi))
        a = np.array(a, dtype=np.float32, order="C")  # the mesh's own copy (voxelize reads it in place)
        a.flags.writeable = False  # and keeps its packed form (packed_normal_map): make a new Mesh to change it
        return a

    def packed_normal_map(self):
        """:meth:`packed_map` of the normal map."""
        return self.packed_map("normal_map")

    def packed_map(self, which="normal_map", k=0):
        """Map k of ``which`` ("normal_map" or "tangent_map") as (H, W) uint32 texels
        ``r | g << 8 | b << 16`` when every value is the float32 ``k / 255`` of an integer k
        (an 8-bit image; clkernels/emit.cl ``PV_MAP_U8`` decodes them to the same floats),
        else None. Computed once."""
        maps = getattr(self, which + "s")
        if maps is None:
            return None
        cache = self.__dict__.setdefault("_packed_maps", {})
        if (which, k) not in cache:
            cache[(which, k)] = _pack_unit_bytes(maps[k])
        return cache[(which, k)]

    @property
    def n_faces(self):
        return self.faces.shape[0]

    @property
    def n_materials(self):
        return int(self.material_ids.max()) + 1 if self.n_faces else 0

    def bbox(self):
        """(2, 3) float64 min and max corner."""
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])

    def triangles(self):
        """(m, 3, 3) float64 corner positions."""
        return np.take(self.vertices, self.faces, axis=0)  # 4x faster than a fancy index

    @_cached
    def face_normals(self):
        """(m, 3) float64 unit face normals, (m,) float64 areas.

        Zero-area faces get a zero normal and area 0. With vertex normals, a face normal
        that disagrees with its vertices' mean normal is flipped (axial data ignores the
        sign, but textured normals need a consistent side).
        """
        t = self.triangles()
        c = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        l = np.linalg.norm(c, axis=1)
        n = np.where(l[:, None] > 0, c / np.where(l > 0, l, 1.0)[:, None], 0.0)
        if self.normals is not None:
            vn = self.normals[self.faces].sum(axis=1)
            n = np.where((np.sum(vn * n, axis=1) < 0)[:, None], -n, n)
        return n, 0.5 * l

    @_cached
    def _uv_derivatives(self):
        """Per face, the edges' UV determinant and dP/du, dP/dv times it: (det (m,),
        dpdu (m, 3), dpdv (m, 3)), or None without UVs."""
        if self.uvs is None:
            return None
        t = self.triangles()
        e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
        uv = self.uvs[self.faces]
        d1, d2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
        det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
        return det, e1 * d2[:, 1:2] - e2 * d1[:, 1:2], e2 * d1[:, 0:1] - e1 * d2[:, 0:1]

    @_cached
    def face_tangents(self):
        """(m, 3) float64 unit tangents: from UV derivatives (dP/du) where UVs exist and
        are not degenerate, else the first edge; orthogonalised against the face normal."""
        t = self.triangles()
        tan = t[:, 1] - t[:, 0]
        uvd = self._uv_derivatives()
        if uvd is not None:
            det, dpdu, _ = uvd
            ok = np.abs(det) > 1e-20
            tan = np.where(ok[:, None], dpdu / np.where(ok, det, 1.0)[:, None], tan)
        n, _ = self.face_normals()
        tan = tan - np.sum(tan * n, axis=1, keepdims=True) * n
        l = np.linalg.norm(tan, axis=1, keepdims=True)
        return np.where(l > 0, tan / np.where(l > 0, l, 1.0), 0.0)

    @_cached
    def face_frames(self):
        """(m, 9) float64 tangent frames, rows T, B, N: T from :meth:`face_tangents`, N the
        face normal and B = s (N x T), where s = -1 on faces whose UVs are mirrored (dP/dv
        points against N x T; MikkTSpace's bitangent sign), so a map's +y (green) follows
        +v on both halves of a mirrored unwrap."""
        n, _ = self.face_normals()
        t = self.face_tangents()
        b = np.cross(n, t)
        uvd = self._uv_derivatives()
        if uvd is not None:
            det, _, dpdv = uvd  # dpdv * sign(det): dP/dv times |det|
            b = np.where((np.sum(dpdv * np.sign(det)[:, None] * b, axis=1) < 0.0)[:, None], -b, b)
        return np.stack([t, b, n], 1).reshape(-1, 9)

    @classmethod
    def load(cls, path, normal_map=True):
        """Load OBJ, PLY, STL, glTF/GLB, ... through trimesh.

        Multi-part scenes are flattened with their transforms applied; each part gets its
        own material id, in the order trimesh's ``Scene.graph.nodes_geometry`` lists the
        parts (for the glTF files of ``../shared/data``, the reverse of the file's node
        order: the potted plant's leaves are 0, its pot 1; an OBJ's materials in ``usemtl``
        order; ``part_names`` names them). The file's vertex normals, where every part has
        them, orient the face normals (``normals``); a part without UVs does not take the others' away. With
        ``normal_map=True``, each distinct glTF normal texture is one of the mesh's normal
        maps, on every part that carries it
        (``map_faces``: one map a face; a potted plant's pot and leaves, each its own),
        with the material's ``normalTexture.scale`` (``normal_scale``). Parts without a
        texture, or without UVs, keep their face orientation; so do, with a warning, parts
        whose texture reads ``texCoord`` 1 or more (trimesh loads TEXCOORD_0 alone) or
        could not be decoded (KTX2/Basis textures: the Poly Haven grass). A map costs a
        bilinear lookup and an orientation of its own for every sample: the helmet at 512
        voxelizes in 1.8-2.4x the time of the same mesh loaded with ``normal_map=False``
        (flat shading, the same voxel set; ``benchmarks/bench_map_cost.py``).

        Raises
        ------
        FileNotFoundError
            When ``path`` does not exist.
        ValueError
            When the file cannot be read or holds no triangles.
        """
        import trimesh
        path = os.fspath(path)
        if not os.path.exists(path):
            raise FileNotFoundError(path)
        if os.path.isdir(path):
            raise IsADirectoryError(errno.EISDIR, "is a folder, not a mesh file", path)
        _check_stl_size(path)
        _check_obj_tail(path)
        try:
            scene = trimesh.load(path, force="scene", process=False)
            geoms, file_normals, node_names = _dump_with_normals(scene)  # a damaged file can fail here too
        except Exception as exc:  # trimesh raises many kinds for bad files
            if isinstance(exc, FileNotFoundError) and len(exc.args) == 1:
                # trimesh's resolver names a missing buffer or image (a .gltf without its .bin)
                raise ValueError("could not read mesh %s: the file %s it refers to is missing"
                                 % (path, exc.args[0])) from exc
            h = _ply_header(path) if path.lower().endswith(".ply") else None
            said = "; its header declares %s" % _declared(h[1]) if h and h[1] else ""
            if re.search(r"file_type '[^']*' not supported", str(exc)):  # trimesh's word for an unknown type
                raise ValueError("could not read mesh %s: its format is not one trimesh reads (%s); OBJ, PLY, STL, "
                                 "OFF, glTF and GLB are" % (path, exc)) from exc
            raise ValueError("could not read mesh %s (truncated or corrupt?): %s%s" % (path, exc, said)) from exc
        keep = [i for i, g in enumerate(geoms) if isinstance(g, trimesh.Trimesh) and len(g.faces)]
        parts, part_normals = [geoms[i] for i in keep], [file_normals[i] for i in keep]
        part_names = [node_names[i] for i in keep]
        if not parts:
            raise ValueError("%s holds no triangles (an empty, truncated or point-only file?)" % path)
        _check_ply_counts(path, parts)
        verts, faces, mids, uvs, texs, info, other_uv, ambiguous = [], [], [], [], [], [], [], []
        declared = _gltf_normal_textures(path) if normal_map else {}
        base = 0
        part_uv = [getattr(p.visual, "uv", None) is not None and len(p.visual.uv) == len(p.vertices) for p in parts]
        for i, p in enumerate(parts):
            verts.append(np.asarray(p.vertices, dtype=np.float64))
            faces.append(np.asarray(p.faces, dtype=np.int64) + base)
            mids.append(np.full(len(p.faces), i, dtype=np.uint32))
            uvs.append(np.asarray(p.visual.uv, dtype=np.float64) if part_uv[i] else np.zeros((len(p.vertices), 2)))
            mat = getattr(p.visual, "material", None)
            tex = getattr(mat, "normalTexture", None) if mat is not None else None
            mname = (getattr(mat, "name", None) or None) if mat is not None else None
            # an unnamed material is told from the file's unnamed ones only by its texture
            info.append(declared.get(mname) if mat is not None and (mname is not None or tex is not None) else None)
            if info[-1] is AMBIGUOUS:
                ambiguous.append(i)
                info[-1] = None
            if tex is not None and info[-1] is not None and info[-1][1] != 0:
                other_uv.append(i)  # trimesh reads TEXCOORD_0 alone
                tex = None
            texs.append(np.asarray(tex.convert("RGB")) if tex is not None else None)  # uint8: compared as bytes
            base += len(p.vertices)
        nm, mapped, scale = None, None, None
        if normal_map:
            # each distinct texture (compared as bytes) a map, on every part that carries
            # it with UVs to read it by
            def _same(a, b):
                return a is not None and b is not None and a.shape == b.shape and np.array_equal(a, b)
            kinds, part_map = [], [-1] * len(parts)  # kinds: the first part of each distinct texture
            for i, t in enumerate(texs):
                if t is not None and part_uv[i]:
                    k = next((k for k, j in enumerate(kinds) if _same(t, texs[j])), len(kinds))
                    kinds += [i] if k == len(kinds) else []
                    part_map[i] = k
            if kinds:
                nm = [texs[j].astype(np.float32) / np.float32(255) for j in kinds]
                face_map = np.concatenate([np.full(len(p.faces), part_map[i], np.int32) for i, p in enumerate(parts)])
                mapped = face_map if len(kinds) > 1 else face_map == 0
                if len(kinds) == 1:
                    nm = nm[0]
                scales = [info[i][0] if info[i] is not None and part_map[i] >= 0 else 1.0 for i in range(len(parts))]
                if any(s != 1.0 for s in scales):
                    scale = np.concatenate([np.full(len(p.faces), scales[i]) for i, p in enumerate(parts)])
            bare = [i for i, t in enumerate(texs) if t is not None and not part_uv[i]]
            if bare:
                warnings.warn("%s: parts %s carry a normal texture but no UVs; they keep their face "
                              "orientation" % (path, bare), stacklevel=2)
            if ambiguous:
                warnings.warn("%s: parts %s use materials whose name (or lack of one) other materials with another "
                              "normalTexture scale or texCoord share (trimesh keeps no material index): scale 1 and "
                              "TEXCOORD_0 assumed" % (path, ambiguous), stacklevel=2)
            if other_uv:
                warnings.warn("%s: the normal textures of parts %s read texture coordinates other than TEXCOORD_0, "
                              "which trimesh does not load; they keep their face orientation" % (path, other_uv),
                              stacklevel=2)
            lost = [i for i in range(len(parts)) if texs[i] is None and info[i] is not None and i not in other_uv]
            if lost:
                mimes = sorted({str(info[i][2]) for i in lost})
                warnings.warn("%s: the normal textures of parts %s (%s) could not be decoded; they keep their face "
                              "orientation" % (path, lost, ", ".join(mimes)), stacklevel=2)
        # a part without UVs has zeros, which face_tangents reads as degenerate (its first
        # edge, as without UVs): the other parts keep theirs
        keep_uv = any(part_uv)
        # the file's vertex normals where every part has them: they orient the face normals
        # (a normal map's frame follows the shading side, not the winding)
        normals = np.concatenate(part_normals) if all(n is not None for n in part_normals) else None
        return cls(np.concatenate(verts), np.concatenate(faces), normals=normals,
                   uvs=np.concatenate(uvs) if keep_uv else None,
                   material_ids=np.concatenate(mids), normal_map=nm, map_faces=mapped, normal_scale=scale,
                   name=os.path.basename(path), part_names=part_names)

    def __repr__(self):
        return "Mesh(%s%d vertices, %d faces, %d materials%s)" % (
            (self.name + ": ") if self.name else "", len(self.vertices), self.n_faces, self.n_materials,
            "".join(", %s %s" % (w.replace("_", " ") + ("s" if len(x) > 1 else ""),
                                 ", ".join("%dx%d" % a.shape[1::-1] for a in x))
                    for w, x in (("normal_map", self.normal_maps), ("tangent_map", self.tangent_maps)) if x is not None))
