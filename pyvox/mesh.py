"""Triangle meshes: validated arrays, face frames, loading through trimesh.

A :class:`Mesh` holds what the voxelizer reads: vertices, triangles, optional vertex
normals and UVs, a material id per face, and optional textured orientation data (a
tangent-space normal map, or a tangent map) sampled through the UVs.
"""
import os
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


class Mesh:
    """A triangle mesh.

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
        channel is ignored
    tangent_map : (H, W, 3), the same encoding, optional tangent-space tangent map:
        with ``orientation="tangents"`` each sample's tangent is the map's direction in the
        face's frame (brushed metal)
    map_faces : (m,) bool, optional: the faces the maps apply to (default: all); the
        others keep their face orientation (a glTF part without the texture)
    name : str, optional

    Raises
    ------
    ValueError
        Naming the first bad vertex or face, an empty mesh, a map without UVs or with
        values outside [0, 1].
    """

    def __init__(self, vertices, faces, normals=None, uvs=None, material_ids=None,
                 normal_map=None, tangent_map=None, name=None, map_faces=None):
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
        self.vertices = v
        self.faces = np.ascontiguousarray(f, dtype=np.int64)
        m = self.faces.shape[0]
        self.normals = None
        if normals is not None:
            nv = np.asarray(normals, dtype=np.float64)
            _check(nv.shape == v.shape, "normals must be %s, got %s" % (v.shape, nv.shape))
            _check(np.isfinite(nv).all(), "normals hold NaN or Inf")
            self.normals = nv
        self.uvs = None
        if uvs is not None:
            uv = np.asarray(uvs, dtype=np.float64)
            _check(uv.shape == (v.shape[0], 2), "uvs must be (%d, 2), got %s" % (v.shape[0], uv.shape))
            _check(np.isfinite(uv).all(), "uvs hold NaN or Inf")
            self.uvs = uv
        if material_ids is None:
            self.material_ids = np.zeros(m, dtype=np.uint32)
        else:
            mid = np.asarray(material_ids)
            _check(mid.shape == (m,), "material_ids must be (%d,), got %s" % (m, mid.shape))
            _check(np.issubdtype(mid.dtype, np.integer) and (mid >= 0).all() and (mid < 2**23).all(),
                   "material_ids must be integers in [0, 2^23)")
            self.material_ids = mid.astype(np.uint32)
        self.normal_map = self._map(normal_map, "normal_map")
        self.tangent_map = self._map(tangent_map, "tangent_map")
        self.map_faces = None
        if map_faces is not None:
            mf = np.asarray(map_faces)
            _check(mf.shape == (m,) and mf.dtype == bool, "map_faces must be (%d,) bool, got %s %s"
                   % (m, mf.shape, mf.dtype))
            _check(self.normal_map is not None or self.tangent_map is not None,
                   "map_faces needs a normal_map or a tangent_map")
            self.map_faces = None if mf.all() else mf.copy()
        self.name = name

    def _map(self, img, name):
        if img is None:
            return None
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

    def packed_map(self, which="normal_map"):
        """The map ``which`` ("normal_map" or "tangent_map") as (H, W) uint32 texels
        ``r | g << 8 | b << 16`` when every value is the float32 ``k / 255`` of an integer k
        (an 8-bit image; clkernels/emit.cl ``PV_MAP_U8`` decodes them to the same floats),
        else None. Computed once."""
        img = getattr(self, which)
        if img is None:
            return None
        cache = self.__dict__.setdefault("_packed_maps", {})
        if which not in cache:
            cache[which] = _pack_unit_bytes(img)
        return cache[which]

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
        own material id (in scene order). With ``normal_map=True``, a glTF normal texture
        is the mesh's normal map on every part that carries it (``map_faces``); parts
        without it, or without UVs, keep their face orientation. Parts with several
        different normal textures give no map, with a warning (one map a mesh: the potted
        plant's two). The texture's ``scale`` and ``texCoord`` fields are not read
        (TEXCOORD_0, scale 1). The map costs a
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
        try:
            scene = trimesh.load(path, force="scene", process=False)
        except Exception as exc:  # trimesh raises many kinds for bad files
            raise ValueError("could not read mesh %s: %s" % (path, exc)) from exc
        parts = [g for g in scene.dump() if isinstance(g, trimesh.Trimesh) and len(g.faces)]
        if not parts:
            raise ValueError("%s holds no triangles" % path)
        verts, faces, mids, uvs, texs = [], [], [], [], []
        base = 0
        part_uv = [getattr(p.visual, "uv", None) is not None and len(p.visual.uv) == len(p.vertices) for p in parts]
        for i, p in enumerate(parts):
            verts.append(np.asarray(p.vertices, dtype=np.float64))
            faces.append(np.asarray(p.faces, dtype=np.int64) + base)
            mids.append(np.full(len(p.faces), i, dtype=np.uint32))
            uvs.append(np.asarray(p.visual.uv, dtype=np.float64) if part_uv[i] else np.zeros((len(p.vertices), 2)))
            mat = getattr(p.visual, "material", None)
            tex = getattr(mat, "normalTexture", None) if mat is not None else None
            texs.append(np.asarray(tex.convert("RGB")) if tex is not None else None)  # uint8: compared as bytes
            base += len(p.vertices)
        nm, mapped = None, None
        if normal_map:
            # one texture (on every part that has it, with UVs to read it by); several
            # different ones: none (one map a mesh), said
            def _same(a, b):
                return a is not None and b is not None and a.shape == b.shape and np.array_equal(a, b)
            cand = [i for i, t in enumerate(texs) if t is not None and part_uv[i]]
            kinds = [i for i in cand if not any(_same(texs[i], texs[j]) for j in cand if j < i)]
            if len(kinds) > 1:
                warnings.warn("%s: parts %s carry %d different normal textures; pyvox reads one map a mesh, so none "
                              "is used (flat shading)" % (path, cand, len(kinds)), stacklevel=2)
            elif kinds:
                mapped = np.concatenate([np.full(len(p.faces), bool(part_uv[i] and _same(texs[i], texs[kinds[0]])))
                                         for i, p in enumerate(parts)])
                nm = texs[kinds[0]].astype(np.float32) / np.float32(255)
                bare = [i for i, t in enumerate(texs) if t is not None and not part_uv[i]]
                if bare:
                    warnings.warn("%s: parts %s carry the normal texture but no UVs; they keep their face "
                                  "orientation" % (path, bare), stacklevel=2)
        keep_uv = all(part_uv) or nm is not None
        return cls(np.concatenate(verts), np.concatenate(faces),
                   uvs=np.concatenate(uvs) if keep_uv else None,
                   material_ids=np.concatenate(mids), normal_map=nm, map_faces=mapped,
                   name=os.path.basename(path))

    def __repr__(self):
        return "Mesh(%s%d vertices, %d faces, %d materials%s)" % (
            (self.name + ": ") if self.name else "", len(self.vertices), self.n_faces, self.n_materials,
            ", normal map %dx%d" % self.normal_map.shape[1::-1] if self.normal_map is not None else "")
