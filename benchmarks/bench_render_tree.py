"""The tracer's walk structure across resolutions: bytes and render time of the sparse tree,
beside what the dense block table it replaced would take.

Scenes (fixed, so runs compare):
  lines<R>  200 random straight segments in a R^3 grid, one voxel thick (voxels = every cell
            a segment's points fall in, two points a voxel of length), coverage 0.7 on every
            axis, isotropic lobes: hair-like sparsity whose voxel count grows with R;
  spot<R>   Keenan Crane's Spot (../shared/data, or PYVOX_DATA) voxelized at R, normals;
  hair<R>   the `hair` evaluation scene (TressFX ponytail, 4 parts) voxelized at R (--hair).
Every scene: Camera.frame(direction=(0.4, 0.5, 1), margin=0.8), --size^2 pixels, --spp,
specular phase, constant environment, 2 threads; time is the best of --repeats renders
after one warm-up (which builds the tables, timed apart as `tables s`).

Columns: `tree MiB` is the walk structure the tracer reads besides the per-voxel arrays
(top grid, node tiers, block majorants, voxel order: ``pyvox.render.table_bytes``);
`dense MiB` is what the dense layout took for the same level (4 bytes a grid block, 2 KiB
and 12 bytes an occupied block), computed, and `refused` where its 2^24-block limit
stopped the render (grids past 2048^3). The same script runs on an install of the dense
layout's code (commit f93fdf6), where `tree MiB` reports its own table bytes, for an A/B of
the render times:

    python benchmarks/bench_render_tree.py                 # the README table
    python benchmarks/bench_render_tree.py --quick         # a reduced run, to check it works
    python benchmarks/bench_render_tree.py --lines --spot --hair 1024 4096   # real strands
"""
import argparse
import importlib
import json
import os
import platform
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
DATA = os.environ.get("PYVOX_DATA") or os.path.normpath(os.path.join(HERE, "..", "..", "shared", "data"))
DENSE_LIMIT = 1 << 24


def lines(res, n=200, seed=0):
    import pyvox
    rng = np.random.default_rng(seed)
    pts = []
    for _ in range(n):
        a, b = rng.uniform(0.1, 0.9, 3) * res, rng.uniform(0.1, 0.9, 3) * res
        m = int(np.abs(b - a).max() * 2)
        pts.append(np.floor(a + (b - a) * np.linspace(0, 1, m)[:, None]).astype(np.int64))
    c = np.unique(np.concatenate(pts), axis=0)
    return pyvox.SparseVolume(c, np.tile([1.0, 1, 1, 0, 0, 0], (len(c), 1)), np.full((len(c), 3), 0.7),
                              dims=(res,) * 3, voxel_size=1.0 / res)


def walk_bytes(R, tables):
    if hasattr(R, "table_bytes"):
        return R.table_bytes(tables)
    return int(sum(a.nbytes for a in tables[4:7]))  # the dense layout (f93fdf6): block_of, maj, vox


def dense_bytes(vol):
    c = vol.coords.astype(np.int64) // 8
    bdims = (vol.dims.astype(np.int64) + 7) // 8
    nb = len(np.unique(c[:, 0] + bdims[0] * (c[:, 1] + bdims[1] * c[:, 2])))
    nbt = int(np.prod(bdims))
    return 4 * nbt + (2048 + 12) * nb, nbt, nb


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--lines", type=int, nargs="*", default=[512, 2048, 8192, 65536])
    p.add_argument("--spot", type=int, nargs="*", default=[256, 512, 1024])
    p.add_argument("--hair", type=int, nargs="*", default=[])
    p.add_argument("--size", type=int, default=128)
    p.add_argument("--spp", type=int, default=16)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--quick", action="store_true", help="lines at 256 and 4096, Spot at 128, 64^2, 4 spp, 1 repeat")
    p.add_argument("--label", default=None, help="a name for this install in the JSON (default: the pyvox version)")
    p.add_argument("--json", default=os.path.join(HERE, "results", "render_tree.json"))
    args = p.parse_args(argv)
    if args.quick:
        args.lines, args.spot, args.size, args.spp, args.repeats = [256, 4096], [128], 64, 4, 1

    import pyvox
    R = importlib.import_module("pyvox.render")
    scenes = [("lines%d" % r, lambda r=r: lines(r)) for r in args.lines]
    spot = os.path.join(DATA, "meshes", "spot.obj")
    if args.spot and os.path.exists(spot):
        mesh = pyvox.Mesh.load(spot)
        scenes += [("spot%d" % r, lambda r=r: pyvox.voxelize(mesh, resolution=r, progress=False)) for r in args.spot]
    elif args.spot:
        print("no %s: Spot rows skipped" % spot)
    if args.hair:
        from pyvox import scenes as named
        try:
            strands = named.get_scene("hair").primitives(DATA)
            scenes += [("hair%d" % r, lambda r=r: pyvox.voxelize(strands, resolution=r, progress=False))
                       for r in args.hair]
        except (ValueError, OSError, ImportError) as exc:
            print("hair rows skipped: %s" % exc)
    rows = []
    hdr = "| scene | voxels | L1 blocks | dense MiB | tree MiB | dense / tree | tables s | render s | mean | alpha |"
    print(hdr)
    print("|" + "---|" * (hdr.count("|") - 1))
    for name, make in scenes:
        vol = make()
        dense, nbt, nb = dense_bytes(vol)
        cam = pyvox.Camera.frame(vol, direction=(0.4, 0.5, 1), margin=0.8, width=args.size, height=args.size)
        row = dict(scene=name, voxels=len(vol), blocks=nb, dense_bytes=dense, dense_refused=nbt > DENSE_LIMIT)
        try:
            t = time.perf_counter()
            tables = R.level_tables(vol)
            row["tables_s"] = time.perf_counter() - t
            row["tree_bytes"] = walk_bytes(R, tables)
            times, img = [], None
            for _ in range(args.repeats + 1):
                t = time.perf_counter()
                img = pyvox.render(vol, cam, spp=args.spp, progress=False, seed=2, threads=2)
                times.append(time.perf_counter() - t)
            row["render_s"] = min(times[1:])
            row["mean"], row["alpha"] = float(img[..., :3].mean()), float(img[..., 3].mean())
        except (ValueError, MemoryError) as exc:
            row["error"] = str(exc)
        rows.append(row)
        ok = "error" not in row
        print("| %s | %d | %d | %s | %s | %s | %s | %s | %s | %s |" % (
            name, len(vol), nb, ("refused (%.0f)" % (dense / 2**20)) if row["dense_refused"] else "%.1f" % (dense / 2**20),
            "%.1f" % (row["tree_bytes"] / 2**20) if ok else "-",
            "%.0f" % (dense / row["tree_bytes"]) if ok else "-",
            "%.2f" % row["tables_s"] if ok else "-", "%.2f" % row["render_s"] if ok else row["error"][:60],
            "%.6f" % row["mean"] if ok else "-", "%.4f" % row["alpha"] if ok else "-"), flush=True)
    out = dict(label=args.label or getattr(pyvox, "__version__", "?"), machine=platform.node(),
               cpus=os.cpu_count(), size=args.size, spp=args.spp, repeats=args.repeats, rows=rows)
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    tmp = args.json + ".tmp"
    with open(tmp, "w") as f:
        json.dump(out, f, indent=1)
    os.replace(tmp, args.json)
    print("wrote", args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
