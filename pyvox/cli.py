"""The ``pyvox`` command line: ``pyvox devices | demo | voxelize | lod | render | compare | bench``."""
import argparse
import json
import sys

from . import __version__


def _cmd_devices(args):
    from .cl import devices
    devs = devices()
    if args.json:
        print(json.dumps(devs, indent=2))
        return 0
    if not devs:
        print("no OpenCL device found")
        return 1
    print("%-3s %-40s %-28s %-5s %4s %10s %10s  %s" % ("#", "device", "platform", "type", "CU",
                                                       "mem MiB", "alloc MiB", "OpenCL"))
    for d in devs:
        print("%-3d %-40s %-28s %-5s %4d %10d %10d  %s" % (
            d["index"], d["name"][:40], d["platform"][:28], d["type"], d["compute_units"],
            d["global_mem_bytes"] >> 20, d["max_alloc_bytes"] >> 20, d["opencl_version"]))
    return 0


def _cmd_demo(args):
    from .demo import run_demo
    _check_writable(args.out, folder_ok=True)
    return run_demo(out=args.out, samples=args.samples, device=args.device, resolution=args.resolution,
                    width=args.width, spp=args.spp, progress=not args.quiet)


def _cmd_compare(args):
    from .evaluate import compare, markdown
    from .fileio import write_text
    import os
    lod = {k: getattr(args, k) for k in ("max_lobes", "samples", "bins", "distance", "tolerance", "mass")
           if getattr(args, k) is not None}
    results = []
    if args.out:
        _check_writable(args.out, folder_ok=True)
    if args.json:
        _check_writable(args.json)
    for name in args.scene:
        out = os.path.join(args.out, os.path.basename(name)) if args.out else None
        r = compare(name, resolution=args.resolution, levels=args.levels, methods=args.methods.split(","),
                    densities=args.densities.split(","), width=args.width, height=args.height, spp=args.spp,
                    gt_spp=args.gt_spp, out=out, voxels_per_block=args.voxels_per_block,
                    sampling_rate=args.rate, lod_options=lod, seed=args.seed, threads=args.threads,
                    device=args.device, data=args.data, progress=not args.quiet,
                    density_floor=not args.no_density_floor)
        print(markdown(r))
        results.append(r)
    if len(results) > 1:
        from .evaluate import table2
        print(table2(results))
    if args.json:
        write_text(args.json, json.dumps(results if len(results) > 1 else results[0], indent=1))
        print("wrote %s" % args.json)
    return 0


def _cmd_bench(args):
    from .bench import run_bench, summary_table
    if args.json:
        _check_writable(args.json)
    merged = run_bench(scenes=args.scene, resolutions=args.resolution, json_path=args.json,
                       folder=args.benchmarks, quick=args.quick, peers=not args.no_peers)
    print(summary_table(merged))
    return 0


def _float_or_triple(text, name):
    parts = [float(x) for x in text.split(",")]
    if len(parts) not in (1, 3):
        raise ValueError("%s must be a number or r,g,b, got %r" % (name, text))
    return parts[0] if len(parts) == 1 else parts


def _env_arg(text):
    """--env: a number, r,g,b, or an image file that exists."""
    import os
    if os.path.exists(text):
        return text
    try:
        return _float_or_triple(text, "--env")
    except ValueError:
        raise ValueError("--env %s: no such image file, and not a number or r,g,b" % text) from None


def _lod_arg(text):
    if text == "auto":
        return text
    try:
        return int(text)
    except ValueError:
        raise ValueError("--lod must be a level number or auto, got %r" % text) from None


def _check_image_output(path):
    from .image import _ext
    _ext(path)
    _check_writable(path)


def _cmd_render(args):
    from .image import write_image
    from .render import Camera, render
    from .volume import load
    _check_image_output(args.output)  # before the work, not after it
    env = _env_arg(args.env)
    lod = _lod_arg(args.lod)
    vol = load(args.input)
    up = None if args.up is None else _float_or_triple(args.up, "--up")
    cam = Camera.frame(vol, direction=_float_or_triple(args.direction, "--direction"), up=up, fov=args.fov,
                       width=args.width, height=args.width if args.height is None else args.height)
    img = render(vol, cam, spp=args.spp, lod=lod, phase=args.phase,
                 albedo=_float_or_triple(args.albedo, "--albedo"), env=env, density_scale=args.density_scale,
                 density_mode=args.density_mode, max_depth=args.max_depth, seed=args.seed,
                 threads=args.threads, progress=not args.quiet, fiber_roughness=args.fiber_roughness)
    write_image(args.output, img)
    return 0


def _cmd_lod(args):
    from .lod import build_lod
    from .volume import SparseVolume, load
    from .cluster import client_from_args
    client = None
    try:
        _check_output(args.output)  # before the work, not after it
        vol = load(args.input)
        if not isinstance(vol, SparseVolume):
            vol = vol.levels[0]
        client = client_from_args(args)  # --scheduler: build on the Dask cluster
        pyr = build_lod(vol, levels=args.levels, method=args.method, max_lobes=args.max_lobes,
                        samples=args.samples, bins=args.bins, distance=args.distance,
                        tolerance=args.tolerance, density=args.density, threads=args.threads,
                        progress=not args.quiet, seed=args.seed, client=client, mass=args.mass)
        pyr.save(args.output)
    finally:
        if client is not None:
            client.close()
    print("%s: %s" % (args.output, pyr))
    return 0


_CURVE_EXT = (".tfx", ".bcc")


def _obj_records(path):
    """(faces, polylines): whether an OBJ file holds ``f`` and ``l`` records (one regex
    search each over the mapped file: a Python loop over a mesh's lines took 0.6 s a 24 MB)."""
    import mmap
    import re
    with open(path, "rb") as f:
        try:
            mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        except ValueError:  # an empty file cannot be mapped
            return False, False
        with mm:
            return (re.search(rb"(?m)^[ \t]*f[ \t]", mm) is not None,
                    re.search(rb"(?m)^[ \t]*l[ \t]", mm) is not None)


def _obj_has_faces(path):
    """Whether an OBJ file holds faces (``f``); one that holds none but polylines (``l``)
    is read as curves. One with both is a mesh, and says that its polylines are left out."""
    faces, lines = _obj_records(path)
    if faces and lines:
        print("pyvox voxelize: %s holds faces and polylines; it is read as a mesh and its polylines are not "
              "voxelized (give them in an OBJ file of their own)" % path, file=sys.stderr)
    return faces or not lines


def load_primitives(path, curve_radius=0.0, normal_map=True):
    """A mesh (trimesh formats) or, for curve formats, a curve collection, by extension
    (``curve_radius``: the radius of curves whose file stores none; ``normal_map``: a
    mesh's glTF normal textures, :meth:`pyvox.Mesh.load`)."""
    import os
    if not os.path.exists(path):
        raise ValueError("no such file: %s" % path)
    low = path.lower()
    if low.endswith(_CURVE_EXT) or low.endswith(".npz") or (low.endswith(".obj") and not _obj_has_faces(path)):
        try:
            from .curves import Curves
        except ImportError:
            raise ValueError("%s is a curve file, but this pyvox has no curve support" % path)
        if low.endswith(".npz"):
            if curve_radius:
                print("pyvox voxelize: --curve-radius is ignored for %s, which stores its curves' radius" % path,
                      file=sys.stderr)
            return Curves.load(path)
        return Curves.load(path, radius=curve_radius)
    from .mesh import Mesh
    return Mesh.load(path, normal_map=normal_map)


def _cmd_voxelize(args):
    import time
    from .voxelize import voxelize
    from .cluster import client_from_args
    t0 = time.perf_counter()
    client = None
    try:
        _check_output(args.output)  # before the work, not after it
        budget = _mib(args.memory_budget)
        prims = [load_primitives(p, args.curve_radius, normal_map=not args.no_normal_map) for p in args.input]
        client = client_from_args(args)  # --scheduler: one task per shard on the Dask cluster
        vol = voxelize(prims if len(prims) > 1 else prims[0], resolution=args.resolution,
                       voxels_per_block=args.voxels_per_block, sampling_rate=args.rate,
                       orientation=args.orientation, conservative=args.conservative, device=args.device,
                       memory_budget=budget,
                       progress=not args.quiet, seed=args.seed, client=client,
                       subdivisions=args.subdivisions, shard_spans=args.shard_spans)
        vol.save(args.output)
    finally:
        if client is not None:
            client.close()
    st = vol.stats
    print("%s: %d voxels, %d samples, grid %s, %d batches, voxelized in %.2f s (%.1f M samples/s), %.2f s with "
          "loading and saving, peak device %.1f MiB -> %s" % (
              ", ".join(args.input), st["voxels"], st["samples"], "x".join(str(int(d)) for d in vol.dims),
              st["batches"], st["seconds"], st["samples"] / max(st["seconds"], 1e-9) / 1e6, time.perf_counter() - t0,
              st["peak_device_bytes"] / 2**20, args.output))
    by = st.get("skipped_by_kind") or {"triangles": st.get("skipped_degenerate", 0)}
    if by.get("triangles"):
        print("pyvox voxelize: %d degenerate faces (zero area, or too thin for float32) drew no samples and are not "
              "in the volume (conservative=True skips them too)" % by["triangles"], file=sys.stderr)
    if by.get("curve spans"):
        print("pyvox voxelize: %d zero-length curve spans drew no samples and are not in the volume"
              % by["curve spans"], file=sys.stderr)
    return 0


def _mib(x):
    """--memory-budget MiB -> bytes (None: the default); named in MiB where it is below
    voxelize's 1 MiB (whose check speaks bytes) or not finite."""
    import math
    if x is None:
        return None
    if not (math.isfinite(x) and x >= 1):
        raise ValueError("--memory-budget is in MiB and must be a finite number >= 1, got %r" % (x,))
    return int(x * 2**20)


def _check_output(path):
    """A clear error for an output path that cannot be written, before any work."""
    if not str(path).lower().endswith(".npz"):
        raise ValueError("the output must be a .npz file, got %r" % path)
    _check_writable(path)


def _check_writable(path, folder_ok=False):
    """A clear error, before any work, for a path no file (or, ``folder_ok``, no folder)
    can be written at."""
    import os
    path = shown = str(path)
    if folder_ok:
        if os.path.exists(path) and not os.path.isdir(path):
            raise ValueError("the output folder %s is a file" % path)
        path = os.path.join(path, "x")
    elif os.path.isdir(path):
        raise ValueError("the output %s is a directory" % path)
    folder = os.path.dirname(os.path.abspath(path))
    while not os.path.exists(folder):  # saving creates the missing folders: the first existing one decides
        folder = os.path.dirname(folder)
    if not os.path.isdir(folder):
        raise ValueError("the output %s lies under %s, which is a file" % (shown, folder))
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ValueError("the output folder %s is not writable" % folder)


def build_parser():
    p = argparse.ArgumentParser(prog="pyvox", description=__doc__)
    p.add_argument("--version", action="version", version="pyvox " + __version__)
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    d = sub.add_parser("devices", help="list the OpenCL devices pyvox can use")
    d.add_argument("--json", action="store_true", help="print JSON")
    d.set_defaults(func=_cmd_devices)
    lo = sub.add_parser("lod", help="build a LoD pyramid from a volume (.npz) and save it")
    lo.add_argument("input", help="volume or pyramid file (.npz); a pyramid's level 0 is used")
    lo.add_argument("-o", "--output", required=True, help="pyramid file to write (.npz)")
    lo.add_argument("--levels", type=int, default=3, help="coarse levels (default 3)")
    lo.add_argument("--method", default="sggxh", help="sggxh | fit | average (default sggxh)")
    lo.add_argument("--max-lobes", type=int, default=3, help="K, lobes per voxel (default 3)")
    lo.add_argument("--samples", type=int, default=32, help="N, samples per lobe (default 32)")
    lo.add_argument("--bins", type=int, default=16, help="B, histogram bins (default 16)")
    lo.add_argument("--distance", default="histogram", help="histogram | sliced | closed")
    lo.add_argument("--tolerance", type=float, default=None, help="adaptive K: merge while closer than this")
    lo.add_argument("--density", default="projection", help="projection | mean")
    lo.add_argument("--mass", default="count_coverage",
                    help="leaf lobe mass: count_coverage (samples x mean coverage, default) | count (samples)")
    lo.add_argument("--threads", type=int, default=None, help="threads (default: all cores)")
    lo.add_argument("--seed", type=int, default=0)
    lo.add_argument("--quiet", action="store_true", help="no progress bar")
    from .cluster import add_cluster_args
    add_cluster_args(lo)
    lo.set_defaults(func=_cmd_lod)
    m = sub.add_parser("demo", help="run the built-in end-to-end job and write its outputs")
    m.add_argument("--out", default="pyvox_demo", help="output folder (default: pyvox_demo)")
    m.add_argument("--samples", type=int, default=None, help="N, SGGX samples per lobe of the LoD builder (default 32)")
    m.add_argument("--device", default=None, help="device index or name (default: PYVOX_DEVICE, a GPU, else CPU)")
    m.add_argument("--resolution", type=int, default=128, help="leaf voxels along the longest axis (default 128)")
    m.add_argument("--width", type=int, default=128, help="image edge in pixels (default 128)")
    m.add_argument("--spp", type=int, default=32, help="samples per pixel of LoD images; ground truth 4x (default 32)")
    m.add_argument("--quiet", action="store_true", help="no progress bars")
    m.set_defaults(func=_cmd_demo)
    c = sub.add_parser("compare", help="LoD quality table (paper Table 2): FLIP and L1 of every method and level")
    c.add_argument("scene", nargs="+", help="scene names (fabric, fabric-mesh, scarf, helmet, table, plant, grass, "
                   "hair) or mesh / curve files")
    c.add_argument("--resolution", type=int, default=None, help="leaf voxels along the longest axis (default: the scene's)")
    c.add_argument("--levels", type=int, default=3)
    c.add_argument("--methods", default="average,fit,sggxh", help="comma-separated (default average,fit,sggxh)")
    c.add_argument("--densities", default="projection,mean", help="comma-separated (default projection,mean)")
    c.add_argument("--width", type=int, default=128)
    c.add_argument("--height", type=int, default=None)
    c.add_argument("--spp", type=int, default=16, help="samples per pixel of the LoD images (default 16)")
    c.add_argument("--gt-spp", type=int, default=None, help="samples per pixel of the ground truth (default 4 x spp)")
    c.add_argument("--voxels-per-block", type=int, default=None)
    c.add_argument("--rate", type=float, default=1.0, help="sampling rate (default 1)")
    c.add_argument("--max-lobes", type=int, default=None, help="K (default 3)")
    c.add_argument("--samples", type=int, default=None, help="N (default 32)")
    c.add_argument("--bins", type=int, default=None, help="B (default 16)")
    c.add_argument("--distance", default=None, help="histogram | sliced | closed")
    c.add_argument("--tolerance", type=float, default=None, help="adaptive K tolerance")
    c.add_argument("--mass", default=None, help="leaf lobe mass: count_coverage (default) | count")
    c.add_argument("--out", default=None, help="folder for images, grid.png, table.md/json (one subfolder a scene)")
    c.add_argument("--json", default=None, help="write the table(s) as JSON here")
    c.add_argument("--data", default=None, help="shared data folder (default PYVOX_DATA or ../shared/data)")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--threads", type=int, default=None)
    c.add_argument("--device", default=None)
    c.add_argument("--no-density-floor", action="store_true",
                   help="skip the isotropic-phase renders that measure the density rule's share of the error")
    c.add_argument("--quiet", action="store_true", help="no progress bars")
    c.set_defaults(func=_cmd_compare)
    b = sub.add_parser("bench", help="voxelization table (paper Table 3) from the benchmark scripts")
    b.add_argument("--scene", action="append", default=None, help="a row's scene (repeatable; default all)")
    b.add_argument("--resolution", action="append", default=None,
                   help="BLOCKSxVOXELS, e.g. 32x64, or voxels along the longest axis (repeatable)")
    b.add_argument("--json", default=None, help="write the merged table as JSON here")
    b.add_argument("--benchmarks", default=None, help="the benchmarks folder (default ./benchmarks)")
    b.add_argument("--quick", action="store_true", help="the scripts' reduced tables")
    b.add_argument("--no-peers", action="store_true", help="skip the other voxelizers")
    b.set_defaults(func=_cmd_bench)
    r = sub.add_parser("render", help="path-trace a volume or pyramid (.npz) to an image (EXR, PNG)")
    r.add_argument("input", help="volume or pyramid file written by pyvox (.npz)")
    r.add_argument("-o", "--output", required=True, help="image file (.exr keeps linear float RGBA)")
    r.add_argument("--spp", type=int, default=64, help="samples per pixel (default 64)")
    r.add_argument("--lod", default="auto", help="'auto' (footprint rule) or a level index (default auto)")
    r.add_argument("--width", type=int, default=256, help="image width in pixels (default 256)")
    r.add_argument("--height", type=int, default=None, help="image height in pixels (default: --width)")
    r.add_argument("--fov", type=float, default=40.0, help="vertical field of view, degrees")
    r.add_argument("--direction", default="0.4,0.5,1", help="camera direction from the centre, x,y,z")
    r.add_argument("--up", default=None, help="camera up, x,y,z (default +y; -z for a view from straight above)")
    r.add_argument("--phase", default="specular", help="specular, diffuse, fiber or isotropic")
    from .render import FIBER_ROUGHNESS
    r.add_argument("--fiber-roughness", type=float, default=FIBER_ROUGHNESS,
                   help="the fiber phase's longitudinal roughness in [0, 1] (0: smooth cone; default %(default)s)")
    r.add_argument("--albedo", default="0.9", help="number or r,g,b")
    r.add_argument("--env", default="1.0", help="constant radiance, r,g,b, or a lat-long image path")
    r.add_argument("--density-scale", type=float, default=1.0)
    r.add_argument("--density-mode", default="directional", help="directional or isotropic")
    r.add_argument("--max-depth", type=int, default=64)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--threads", type=int, default=None, help="default: all available cores")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=_cmd_render)
    v = sub.add_parser("voxelize", help="voxelize meshes (and curves) into a sparse SGGX volume (.npz)")
    v.add_argument("input", nargs="+", help="mesh files (OBJ, PLY, STL, glTF/GLB) or curve files")
    v.add_argument("-o", "--output", required=True, help="output .npz")
    v.add_argument("--resolution", type=int, default=512, help="voxels along the longest axis (default 512)")
    v.add_argument("--voxels-per-block", type=int, default=64, help="L1 block edge in voxels (default 64)")
    v.add_argument("--rate", type=float, default=1.0,
                   help="sampling rate in (0, 64]: surface samples are spaced an L3 cell (1/8 voxel) / "
                   "(rate sqrt 2) (default 1)")
    v.add_argument("--orientation", default="auto", choices=["auto", "normals", "tangents"],
                   help="what each sample's lobe is fitted to: surface normals, or tangents (curves, "
                   "brushed surfaces); auto: each primitive's own (default auto)")
    v.add_argument("--conservative", action="store_true", help="add every voxel a triangle touches")
    v.add_argument("--no-normal-map", action="store_true",
                   help="meshes flat-shaded: their glTF normal textures are not read (faster; the same voxel set)")
    v.add_argument("--memory-budget", type=float, default=None,
                   help="device memory in MiB the call may use, at least 1 (default: a safe fraction of the "
                   "device's memory and largest allocation)")
    v.add_argument("--seed", type=int, default=0,
                   help="seed of the point sets' rotations, 0 .. 2^32 - 1 (default 0; the same seed gives "
                   "the same volume)")
    v.add_argument("--subdivisions", type=int, default=None, help="curves: fixed samples per span (the paper: 60)")
    v.add_argument("--shard-spans", type=int, default=None,
                   help="curves: most spans one pass holds; more go in shards of block rows (default 2^24)")
    v.add_argument("--curve-radius", type=float, default=0.0, help="radius of curves from files that store none (.tfx, .bcc, .obj; a .npz keeps its own)")
    v.add_argument("--device", default=None, help="device index or name")
    v.add_argument("--quiet", action="store_true", help="no progress bar")
    add_cluster_args(v)
    v.set_defaults(func=_cmd_voxelize)
    return p


def _exit_on_sigterm(signum, frame):
    # SIGTERM (timeout, kill, a batch scheduler) ends Python without unwinding, so an
    # atomic write in progress would leave its temporary file; as SystemExit it unwinds
    raise SystemExit(128 + signum)


def main(argv=None):
    import signal
    import threading
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    main_thread = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGTERM, _exit_on_sigterm) if main_thread else None
    from .errors import PyvoxError
    try:
        return args.func(args)
    except (ValueError, TypeError, OSError, ConnectionError, PyvoxError) as exc:  # a user's error, in one line
        print("pyvox %s: %s" % (args.command, exc), file=sys.stderr)
        return 2
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, old)
