"""Export a volume to Mitsuba 3: dense ``.vol`` grids and a scene file (DESIGN §6).

Mitsuba's heterogeneous medium has a scalar extinction, so the exported density is the
isotropic one (the mean of the three axes' ``sigma_a``, pyvox's ``density_mode=
"isotropic"``); the scene renders it with the isotropic phase, the camera and the
environment given, and a ``volpath`` integrator whose ``max_depth`` is pyvox's plus one
(Mitsuba counts the emitter hit as a bounce). ``S.vol`` holds the six SGGX entries of each
voxel (for a voxel of several lobes, the closed-form fit of their mixture,
:func:`single_lobes`) for a correct SGGX phase plugin, as
the microflake phase reads them, a distribution of flake normals: a curve volume's tangent
lobes are converted to their fiber-like flake lobes first (:func:`pyvox.render.convert_lobes`,
what ``render`` does for its specular and diffuse phases);
Mitsuba 3.9.1's built-in ``sggx`` sampler is wrong (mitsuba3 #1728), so the scene does not
use it unless asked.

A lat-long environment map is written as ``env.exr`` for Mitsuba's ``envmap`` emitter,
whose convention pv/medium.h follows (y up, u = atan2(x, -z) / 2 pi); Mitsuba filters the
map bilinearly where pyvox takes the nearest texel, so maps with sharp texel edges differ
near those edges.
"""
import os
import struct

import numpy as np

from .fileio import atomic_path, write_text
from .sggx import refit_exact
from .render import COVERAGE_MAX, Camera, _albedo, _env, _levels, lobe_map_for, mapped_lobes

__all__ = ["mitsuba", "single_lobes", "write_vol", "dense"]


def dense(level, values, fill=0.0):
    """Scatter per-voxel ``values`` (N, C) into a dense (Z, Y, X, C) float32 grid."""
    values = np.asarray(values, dtype=np.float32)
    if values.ndim == 1:
        values = values[:, None]
    X, Y, Z = (int(v) for v in level.dims)
    out = np.full((Z, Y, X, values.shape[1]), fill, np.float32)
    if len(level):
        c = level.coords
        out[c[:, 2], c[:, 1], c[:, 0]] = values
    return out


def write_vol(path, grid, bbox):
    """Write Mitsuba's binary ``.vol`` (version 3, float32): grid (Z, Y, X, C), bbox (2, 3).

    Layout: "VOL", version 3, encoding 1 (float32), xres, yres, zres, channels (int32),
    bbox min and max (6 float32), then the data with x fastest and channels interleaved.
    Written atomically.
    """
    g = np.ascontiguousarray(grid, dtype="<f4")
    if g.ndim != 4:
        raise ValueError("grid must be (Z, Y, X, C), got shape %s" % (g.shape,))
    Z, Y, X, C = g.shape
    b = np.asarray(bbox, dtype=np.float64).reshape(2, 3)
    header = b"VOL" + struct.pack("<B", 3) + struct.pack("<iiiii", 1, X, Y, Z, C) + struct.pack("<6f", *b.ravel())
    with atomic_path(path, suffix=".vol") as tmp:
        with open(tmp, "wb") as f:
            f.write(header)
            f.write(g.tobytes())


def _lookat(v):
    return "%r, %r, %r" % tuple(float(x) for x in v)


def single_lobes(lobes, weights, chunk=1 << 16):
    """One lobe a voxel for a phase that reads one: the voxel's own where one weight is
    nonzero, else the closed-form fit of its mixture (:func:`pyvox.sggx.refit_exact`: the
    lobe that the fit of the mixture's pooled NDF samples tends to; the weights are masses).

    A weighted average of the matrices, what this wrote before, is not a fit of the mixture:
    lobes are stored at largest eigenvalue 1 whatever their flake area, so the average
    over-weights broad lobes (a flat lobe and an isotropic one of equal mass average to
    diag(1/2, 1/2, 1); their pooled flakes fit diag(1/9, 1/9, 1)). Rendered by pyvox in place
    of the SGGX-H mixture, the fit is closer to the mixture's image than the average on every
    level of the helmet and the table (FLIP 0.1379 against 0.1493 at the helmet's level 3)
    and the two are within 0.002 of each other, either way, on the hair and the scarf (their
    tangent lobes refitted, the fiber phase; ``benchmarks/bench_export_lobe.py``).

    Parameters
    ----------
    lobes : (N, K, 6) float
    weights : (N, K) float >= 0
    chunk : int, voxels refitted at a time (bounds the temporaries)

    Returns
    -------
    (N, 6) float64
    """
    lobes = np.asarray(lobes, np.float64)
    weights = np.asarray(weights, np.float64)
    if lobes.ndim != 3 or lobes.shape[2] != 6 or weights.shape != lobes.shape[:2]:
        raise ValueError("lobes must be (N, K, 6) and weights (N, K), got %s and %s"
                         % (lobes.shape, weights.shape))
    out = lobes[np.arange(len(lobes)), np.argmax(weights, axis=1)]
    multi = np.flatnonzero((weights > 0).sum(axis=1) > 1)
    for a in range(0, len(multi), chunk):
        ids = multi[a:a + chunk]
        out[ids] = refit_exact(lobes[ids], weights[ids])
    return out


def mitsuba(volume, folder, camera=None, env=1.0, albedo=0.9, density_scale=1.0, spp=64, max_depth=64,
            phase="isotropic"):
    """Write ``density.vol``, ``albedo.vol``, ``S.vol``, ``scene.xml`` (and ``env.exr``) into ``folder``.

    Parameters
    ----------
    volume : SparseVolume or LodLevel (a LodPyramid exports its level 0)
    folder : str, created when missing
    camera : Camera or None (``Camera.frame(volume)``)
    env : float, RGB triple, (H, W, 3) lat-long radiance array or an image path (as
        :func:`pyvox.render`)
    albedo : float, RGB triple, or a table per material id (as in :func:`pyvox.render`)
    density_scale : float, Mitsuba's medium ``scale``
    spp, max_depth : int, sampler count and pyvox's max_depth (scattering events)
    phase : {"isotropic", "sggx"}; "sggx" references ``S.vol`` with Mitsuba's plugin

    Returns
    -------
    str, the scene file's path
    """
    level = _levels(volume)[0]
    camera = camera if camera is not None else Camera.frame(volume)
    if not isinstance(camera, Camera):
        raise TypeError("camera must be a pyvox.Camera")
    if phase not in ("isotropic", "sggx"):
        raise ValueError("phase must be 'isotropic' or 'sggx', got %r" % (phase,))
    env_const, env_map = _env(env)[:2]
    os.makedirs(folder, exist_ok=True)
    if env_map is None:
        emitter = '<emitter type="constant"><rgb name="radiance" value="%s"/></emitter>' % _lookat(env_const)
    else:
        from .image import write_image
        write_image(os.path.join(folder, "env.exr"), env_map)
        emitter = '<emitter type="envmap"><string name="filename" value="env.exr"/></emitter>'
    h = level.voxel_size
    c = np.minimum(level.coverage.astype(np.float64), COVERAGE_MAX)
    sigma = (-np.log1p(-c) / h).mean(axis=1)
    table = _albedo(albedo, [level])
    alb = table[np.minimum(level.material, table.shape[0] - 1) if table.shape[0] > 1 else np.zeros(len(level), int)]
    lobes = mapped_lobes(level, lobe_map_for("specular", level, level))  # the phase reads flake normals
    S = single_lobes(lobes, level.weights)
    lo = level.origin
    size = level.dims * h
    bbox = np.stack([lo, lo + size])
    write_vol(os.path.join(folder, "density.vol"), dense(level, sigma), bbox)
    write_vol(os.path.join(folder, "albedo.vol"), dense(level, alb), bbox)
    write_vol(os.path.join(folder, "S.vol"), dense(level, S, fill=0.0), bbox)
    grid_scale = '<scale x="%r" y="%r" z="%r"/>' % tuple(float(x) for x in size)
    grid_to_world = ('<transform name="to_world">%s<translate x="%r" y="%r" z="%r"/></transform>'
                     % ((grid_scale,) + tuple(float(x) for x in lo)))
    centre = lo + 0.5 * size
    phase_xml = ('<phase type="isotropic"/>' if phase == "isotropic" else
                 '<phase type="sggx"><volume name="S" type="gridvolume"><string name="filename" value="S.vol"/>'
                 '<string name="filter_type" value="nearest"/>%s</volume></phase>' % grid_to_world)
    xml = """<scene version="3.0.0">
    <!-- written by pyvox.export.mitsuba: isotropic density (mean of the axes), max_depth = pyvox + 1 -->
    <integrator type="volpath">
        <integer name="max_depth" value="{max_depth}"/>
        <integer name="rr_depth" value="5"/>
    </integrator>
    <sensor type="perspective">
        <string name="fov_axis" value="y"/>
        <float name="fov" value="{fov!r}"/>
        <transform name="to_world">
            <lookat origin="{origin}" target="{target}" up="{up}"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="{spp}"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="{width}"/>
            <integer name="height" value="{height}"/>
            <string name="pixel_format" value="rgba"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    {emitter}
    <medium type="heterogeneous" id="medium">
        {phase}
        <float name="scale" value="{scale!r}"/>
        <volume name="sigma_t" type="gridvolume">
            <string name="filename" value="density.vol"/>
            <string name="filter_type" value="nearest"/>
            {to_world}
        </volume>
        <volume name="albedo" type="gridvolume">
            <string name="filename" value="albedo.vol"/>
            <string name="filter_type" value="nearest"/>
            {to_world}
        </volume>
    </medium>
    <shape type="cube">
        <transform name="to_world">
            <scale x="{hx!r}" y="{hy!r}" z="{hz!r}"/>
            <translate x="{cx!r}" y="{cy!r}" z="{cz!r}"/>
        </transform>
        <bsdf type="null"/>
        <ref name="interior" id="medium"/>
    </shape>
</scene>
""".format(max_depth=int(max_depth) + 1, fov=float(camera.fov), origin=_lookat(camera.origin),
           target=_lookat(camera.target), up=_lookat(camera.up), spp=int(spp), width=camera.width,
           height=camera.height, emitter=emitter, phase=phase_xml, scale=float(density_scale),
           to_world=grid_to_world, hx=float(size[0] / 2), hy=float(size[1] / 2), hz=float(size[2] / 2),
           cx=float(centre[0]), cy=float(centre[1]), cz=float(centre[2]))
    path = os.path.join(folder, "scene.xml")
    write_text(path, xml)
    return path
