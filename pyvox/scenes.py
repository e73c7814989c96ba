"""Evaluation scenes (DESIGN §7, paper §5): what ``pyvox compare`` and ``pyvox demo`` voxelize.

Each :class:`Scene` names its primitives (a procedural builder or files of the shared test
data, ``../shared/data``), the attributions its data manifest asks for, and how it is shown
(camera direction, phase function, light, default resolution). The lighting is a dim
constant environment plus a small sun: orientation shows in the sun's highlight and
shading, which a constant environment alone flattens (a white furnace shows no orientation
at all). Meshes are rendered with the specular microflake phase on their normal lobes;
fibers and hair with the fiber phase on their tangent lobes (the paper renders its scarf
with a fiber-like material, Khungurn et al. 2016).

The curve scenes (``fabric``, ``scarf``, ``hair``) need :class:`pyvox.Curves`; without it
they raise a clear error, and ``fabric-mesh`` (a woven patch of thin twisted tubes, as
triangles) stands in for the procedural fabric.
"""
import os
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Scene", "SCENES", "get_scene", "data_root", "woven_mesh", "has_curves", "from_file"]

#: Where the shared test data is looked for when neither ``data`` nor ``PYVOX_DATA`` is given
#: (relative to the working directory, then to this source tree: ``<repo>/../shared/data``).
_DATA_CANDIDATES = (os.path.join("..", "shared", "data"),
                    os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "shared", "data"))

#: Dim environment (0.3) plus a sun of irradiance 3, 3 degrees in radius, from the upper front left.
STUDIO = {"env": 0.3, "sun": {"direction": (-0.5, 0.8, 0.6), "angular_radius": 3.0, "color": 3.0}}


def has_curves():
    """Whether this pyvox has curve primitives (``pyvox.Curves`` and ``pyvox.procedural``)."""
    try:
        from . import curves, procedural  # noqa: F401
    except ImportError:
        return False
    return True


def _need_curves(name):
    if not has_curves():
        raise ValueError("scene %r is made of curves, but this pyvox has no curve support (pyvox.Curves); "
                         "use 'fabric-mesh' or a mesh scene" % name)
    from . import curves as _c, procedural as _p
    try:  # registers Curves with voxelize()
        from . import voxelize_curves  # noqa: F401
    except ImportError:
        pass
    return _c, _p


def data_root(data=None):
    """The shared data folder: ``data``, else ``$PYVOX_DATA``, else ``../shared/data`` (cwd or
    beside this source tree). Returns the path, or None when none exists."""
    if data is not None:
        if not os.path.isdir(data):
            raise ValueError("data folder %r does not exist" % (data,))
        return os.path.normpath(data)
    env = [os.environ["PYVOX_DATA"]] if os.environ.get("PYVOX_DATA") else []
    for cand in env + list(_DATA_CANDIDATES):
        if os.path.isdir(cand):
            return os.path.normpath(cand)
    return None


@dataclass
class Scene:
    """One evaluation scene.

    Attributes
    ----------
    name, description : str
    files : tuple of str, data files relative to the data root (empty: procedural)
    attribution : tuple of str, credits of those files (from ``shared/data/MANIFEST.md``)
    kind : {"mesh", "curves"}
    resolution : int, default leaf resolution of ``compare``
    voxels_per_block : int
    direction : (3,) float, camera direction from the scene's centre
    phase : str, renderer phase function
    albedo : float
    light : dict with ``env`` and ``sun`` (see :func:`pyvox.render`)
    fov : float, degrees
    margin : float, camera distance relative to fitting the grid's bounding sphere
    paper : dict or None, the paper's Table 2 FLIP per level ``{k: (naive, sggx fit, ours)}``
    """
    name: str
    description: str
    build: object = None
    files: tuple = ()
    attribution: tuple = ()
    kind: str = "mesh"
    resolution: int = 256
    voxels_per_block: int = 32
    direction: tuple = (0.3, 0.25, 1.0)
    phase: str = "specular"
    albedo: float = 0.8
    light: dict = field(default_factory=lambda: dict(STUDIO))
    fov: float = 30.0
    margin: float = 0.9
    paper: dict = None

    def paths(self, data=None):
        """Absolute paths of the scene's files; ValueError naming the missing one."""
        if not self.files:
            return []
        root = data_root(data)
        if root is None:
            raise ValueError("scene %r needs the shared data folder (../shared/data); pass data= / --data "
                             "or set PYVOX_DATA" % self.name)
        out = [os.path.join(root, f) for f in self.files]
        for p in out:
            if not os.path.exists(p):
                raise ValueError("scene %r needs %s, which is missing" % (self.name, p))
        return out

    def primitives(self, data=None):
        """The primitives to voxelize (a list of Mesh / Curves)."""
        prims = self.build(self, self.paths(data))
        return prims if isinstance(prims, list) else [prims]

    def info(self):
        """A JSON-ready description (no builder)."""
        return {"name": self.name, "description": self.description, "files": list(self.files),
                "attribution": list(self.attribution), "kind": self.kind, "phase": self.phase,
                "albedo": self.albedo, "light": self.light, "direction": list(self.direction), "fov": self.fov,
                "margin": self.margin}


# ---------------------------------------------------------------------------------------
# Procedural woven mesh (the fabric stand-in while curves are not merged)
# ---------------------------------------------------------------------------------------

def _tube(centre, radius, sides):
    """Vertices and faces of an open tube of ``sides`` facets about a polyline (n, 3)."""
    t = np.gradient(centre, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    ref = np.where(np.abs(t[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    u = np.cross(t, ref)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(t, u)
    a = 2 * np.pi * np.arange(sides) / sides
    ring = np.cos(a)[None, :, None] * u[:, None, :] + np.sin(a)[None, :, None] * v[:, None, :]
    verts = (centre[:, None, :] + radius * ring).reshape(-1, 3)
    n = centre.shape[0]
    i, j = np.meshgrid(np.arange(n - 1), np.arange(sides), indexing="ij")
    a0, a1 = i * sides + j, i * sides + (j + 1) % sides
    b0, b1 = a0 + sides, a1 + sides
    faces = np.concatenate([np.stack([a0, b0, a1], -1).reshape(-1, 3), np.stack([a1, b0, b1], -1).reshape(-1, 3)])
    return verts, faces


def woven_mesh(n_warp=6, n_weft=6, spacing=1.0, yarn_radius=0.3, plies=3, ply_twist=0.5, sides=6,
               points_per_spacing=16):
    """A plain weave of plied yarns as triangle tubes: warp along x, weft along y, crimped in z.

    Each yarn is ``plies`` tubes twisted about the yarn centre (``ply_twist`` turns per unit
    length), so a voxel sees several tube orientations; warp and weft alternate over and
    under at the crossings. Material 0 is warp, 1 weft.

    Returns
    -------
    Mesh, in the box ``[0, n_weft * spacing] x [0, n_warp * spacing] x [-r, r]``
    """
    from .mesh import Mesh
    if min(int(n_warp), int(n_weft), int(plies), int(sides) - 2, int(points_per_spacing) - 1) < 1:
        raise ValueError("woven_mesh needs n_warp, n_weft, plies >= 1, sides >= 3, points_per_spacing >= 2")
    crimp = 0.5 * yarn_radius
    ply_c = yarn_radius * 0.5
    ply_r = yarn_radius * 0.5
    verts, faces, mats = [], [], []
    base = 0
    for axis, n_yarns, length in ((0, n_warp, n_weft * spacing), (1, n_weft, n_warp * spacing)):
        s = np.linspace(0.0, length, int(round(length / spacing * points_per_spacing)) + 1)
        for j in range(n_yarns):
            off = (j + 0.5) * spacing
            sign = 1.0 if axis == 0 else -1.0
            z = sign * crimp * np.sin(np.pi * s / spacing + j * np.pi)
            c = np.zeros((s.size, 3))
            c[:, axis], c[:, 1 - axis], c[:, 2] = s, off, z
            for p in range(plies):
                phi = 2 * np.pi * (p / plies + ply_twist * s) + 0.7 * j
                ply = c.copy()
                ply[:, 1 - axis] += ply_c * np.cos(phi)
                ply[:, 2] += ply_c * np.sin(phi)
                v, f = _tube(ply, ply_r, int(sides))
                verts.append(v)
                faces.append(f + base)
                mats.append(np.full(len(f), axis, np.uint32))
                base += len(v)
    return Mesh(np.concatenate(verts), np.concatenate(faces), material_ids=np.concatenate(mats),
                name="woven_mesh")


# ---------------------------------------------------------------------------------------
# Builders
# ---------------------------------------------------------------------------------------

def _meshes(scene, paths):
    from .mesh import Mesh
    return [Mesh.load(p) for p in paths]


def _table(scene, paths):
    """The Poly Haven table with the tea set standing on its top (the files share one origin);
    the table carries its normal map, the tea set is flat-shaded (the tables' scene since
    the start)."""
    from .mesh import Mesh
    table, tea = Mesh.load(paths[0]), Mesh.load(paths[1], normal_map=False)
    top = table.bbox()[1, 1]
    lift = top - tea.bbox()[0, 1]
    tea = Mesh(tea.vertices + [0.0, lift, 0.0], tea.faces, uvs=tea.uvs, material_ids=tea.material_ids,
               normal_map=tea.normal_map, map_faces=tea.map_faces, name=tea.name)
    return [table, tea]


def _grass(scene, paths):
    """One clump of grass_medium_01: the file holds 17 variants of a clump (one material each,
    from 28 to 2,882 triangles) in a row 5.6 units long; the most detailed one frames well."""
    from .mesh import Mesh
    m = Mesh.load(paths[0])
    best = int(np.argmax(np.bincount(m.material_ids)))
    faces = m.faces[m.material_ids == best]
    used, inverse = np.unique(faces, return_inverse=True)
    return Mesh(m.vertices[used], inverse.reshape(-1, 3), uvs=None if m.uvs is None else m.uvs[used],
                name="%s (clump %d)" % (m.name, best))


def _fabric(scene, paths):
    _, procedural = _need_curves(scene.name)
    return procedural.fabric("flat", n_warp=4, n_weft=4, plies=3, fibers_per_ply=8, points_per_spacing=8)


def _scarf(scene, paths):
    curves, procedural = _need_curves(scene.name)
    yarns = curves.Curves.load(paths[0])
    # knittube.bcc carries no radius. Yarns touch where they interlock: the closest control
    # points of different yarns are 0.18 apart (5th percentile; the tube spans 19 units),
    # so the yarn radius is half that.
    return procedural.fibers_from_yarns(yarns, plies=2, fibers_per_ply=6, yarn_radius=0.09)


def _hair(scene, paths):
    curves, _ = _need_curves(scene.name)
    parts = [curves.Curves.load(p) for p in paths]
    return curves.Curves.concatenate(parts)


def _woven(scene, paths):
    return woven_mesh()


SCENES = {s.name: s for s in (
    Scene("fabric", "procedural plain-weave fabric of explicit fibers (pyvox.procedural.fabric, flat)",
          build=_fabric, kind="curves", resolution=256, phase="fiber", direction=(0.3, 0.6, 1.0), margin=0.75),
    Scene("fabric-mesh", "procedural plain-weave fabric of plied yarns as thin triangle tubes "
          "(pyvox.scenes.woven_mesh; the fabric stand-in without curve support)",
          build=_woven, resolution=256, direction=(0.3, 0.6, 1.0), margin=0.75),
    Scene("scarf", "knitted tube (yarn-level BCC) expanded to explicit fibers (the paper's scarf)",
          build=_scarf, files=("curves/knittube.bcc",), kind="curves", resolution=256, phase="fiber",
          attribution=("curves/knittube.bcc: knitted tube, antequ/fastlinkingnumbers : data/knittubeinit.bcc "
                       "(modified from Cem Yuksel's yarn-level cloth models), MIT",),
          paper={1: (0.0642, 0.091, 0.0641), 2: (0.103, 0.133, 0.101), 3: (0.281, 0.284, 0.202)}),
    Scene("helmet", "Damaged Helmet with its normal map (the paper's Helmet)", build=_meshes,
          files=("helmet/DamagedHelmet.glb",), resolution=256,
          attribution=("helmet/DamagedHelmet.glb: Khronos glTF sample models (copy in vilbeyli/VQModels), "
                       "CC-BY-NC 4.0, \"Battle Damaged Sci-fi Helmet\" by theblueturtle_; non-commercial use only",),
          paper={1: (0.100, 0.103, 0.098), 2: (0.163, 0.154, 0.151), 3: (0.201, 0.181, 0.179)}),
    Scene("table", "Poly Haven wooden table with the tea set (the paper's Table)", build=_table,
          files=("table/wooden_table_02_1k.gltf", "table/tea_set_01_1k.gltf"), resolution=256,
          direction=(0.4, 0.6, 1.0),
          attribution=("table/wooden_table_02_1k.gltf, tea_set_01_1k.gltf: Poly Haven table and tea set, "
                       "RobotLocomotion/models : tutorials/models/assets/, CC0 (Poly Haven)",),
          paper={1: (0.095, 0.094, 0.085), 2: (0.105, 0.103, 0.094), 3: (0.111, 0.118, 0.101)}),
    Scene("plant", "Poly Haven potted plant 02: thin leaves (vegetation)", build=_meshes,
          files=("plants/polyhaven_potted_plant_02.glb",), resolution=256, direction=(0.3, 0.3, 1.0),
          attribution=("plants/polyhaven_potted_plant_02.glb: Poly Haven plants (nguyenxuanhuy1/game3d, "
                       "lychees/threejs-water-1, Edward-H26/PersonalWebsite), CC0 (Poly Haven)",)),
    Scene("grass", "Poly Haven grass_medium_01, its most detailed clump of thin blades (vegetation)", build=_grass,
          files=("plants/polyhaven_grass_medium_01.glb",), resolution=256, direction=(0.2, 0.5, 1.0),
          attribution=("plants/polyhaven_grass_medium_01.glb: Poly Haven plants (nguyenxuanhuy1/game3d, "
                       "lychees/threejs-water-1, Edward-H26/PersonalWebsite), CC0 (Poly Haven)",)),
    Scene("hair", "AMD TressFX ponytail, 4 parts (hair)", build=_hair,
          files=tuple("hair/tfx3_%s.tfx" % p for p in ("back", "front_top", "side", "tail")), kind="curves",
          resolution=256, phase="fiber", direction=(1.0, 0.2, 0.3),
          attribution=("hair/tfx3_{back,front_top,side,tail}.tfx: AMD TressFX ponytail hairstyle, "
                       "GPUOpen-Effects/TressFX (3.1.1) : amd_tressfx_viewer/media/ponytail/, MIT "
                       "(LICENSE_TressFX_3.1.1.txt)",)),
)}


def from_file(path):
    """A scene of one mesh or curve file (any format ``pyvox voxelize`` reads), shown like a mesh scene."""
    from .cli import load_primitives
    path = os.fspath(path)
    if not os.path.exists(path):
        raise ValueError("no scene named %r and no such file; scenes: %s" % (path, ", ".join(SCENES)))
    is_curve = not path.lower().endswith((".obj", ".ply", ".stl", ".glb", ".gltf", ".off"))
    return Scene(os.path.basename(path), "file " + path, build=lambda s, p: [load_primitives(path)],
                 kind="curves" if is_curve else "mesh", phase="fiber" if is_curve else "specular")


def get_scene(name):
    """A registered :class:`Scene` by name, or a file path as a scene; ValueError otherwise."""
    if isinstance(name, Scene):
        return name
    if name in SCENES:
        return SCENES[name]
    return from_file(name)


def default_fabric():
    """The demo's fabric: the curve fabric when curves are available, else the mesh stand-in."""
    return SCENES["fabric"] if has_curves() else SCENES["fabric-mesh"]

