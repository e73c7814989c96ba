"""Camera paths per second of pyvox's CPU path tracer, and of Mitsuba 3 on the same scenes.

Scenes (fixed, so runs compare):
  blob64   pyvox.reference.scenes.blob(64): a ball of radius 0.45 in the unit box, SGGX lobes
           about the radial normal (roughness 0.3), coverage 0.5 exp(-(r/R)^2) (1, 0.7, 0.85)
           per axis, material 0 for x < 1/2 and 1 beyond; density_scale 1.
  <mesh>   pyvox.voxelize of a mesh (a trimesh icosphere, subdivisions 4, always; Keenan
           Crane's Spot from ../shared/data when present) at --resolution, normals.
Every scene: albedo (0.9, 0.6, 0.4) / (0.4, 0.6, 0.9) per material, constant environment 1,
the camera of Camera.frame(direction=(0.4, 0.5, 1), margin=0.8), --width x --height, --spp,
--max-depth scattering events (Mitsuba: max_depth + 1), Russian roulette from depth 5.

Rows: pyvox with its own model (specular SGGX phase, directional density) and with the
model Mitsuba renders (isotropic phase, isotropic density), 1 and 2 threads; Mitsuba 3 on
the scene written by pyvox.export.mitsuba, scalar_rgb and llvm_ad_rgb (when a libLLVM >= 16
loads; DRJIT_LIBLLVM_PATH, else the newest /usr/lib/*/libLLVM*.so*), on 2 threads. Times
are the best of --repeats runs after one warm-up run (Mitsuba's JIT compiles then). Ratios
are pyvox isotropic paths/s over Mitsuba's on the same thread count.

    python benchmarks/bench_render.py                 # the README table
    python benchmarks/bench_render.py --quick         # a reduced run, to check it works
"""
import argparse
import glob
import json
import os
import re
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
DATA = os.environ.get("PYVOX_DATA") or os.path.normpath(os.path.join(HERE, "..", "..", "shared", "data"))
ALBEDO = [[0.9, 0.6, 0.4], [0.4, 0.6, 0.9]]


def find_llvm():
    """A libLLVM of version >= 16 for Dr.Jit, or None."""
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    if env:
        return env
    best = None
    for path in glob.glob("/usr/lib/*/libLLVM*.so*") + glob.glob("/usr/lib/llvm-*/lib/libLLVM*.so*"):
        m = re.search(r"libLLVM[-.]?(?:so\.)?(\d+)", os.path.basename(path))
        if m and int(m.group(1)) >= 16 and (best is None or int(m.group(1)) > best[0]):
            best = (int(m.group(1)), path)
    return best[1] if best else None


def scenes_list(args):
    import pyvox
    from pyvox.reference import scenes
    out = [("blob64", scenes.blob(64))] if not args.quick else [("blob32", scenes.blob(32))]
    import trimesh
    ico = trimesh.creation.icosphere(subdivisions=4)
    meshes = [("icosphere", pyvox.Mesh(ico.vertices, ico.faces))]
    spot = os.path.join(DATA, "meshes", "spot.obj")
    if os.path.exists(spot):
        meshes.append(("spot", pyvox.Mesh.load(spot)))
    for name, mesh in meshes:
        t = time.perf_counter()
        vol = pyvox.voxelize(mesh, resolution=args.resolution, voxels_per_block=8, progress=False)
        print("voxelized %s at %d: %d voxels in %.1f s" % (name, args.resolution, len(vol), time.perf_counter() - t))
        out.append(("%s%d" % (name, args.resolution), vol))
    return out


def best_time(fn, repeats):
    fn()  # warm-up (tables, JIT)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def bench_pyvox(vol, cam, args, threads, phase, density_mode):
    import pyvox
    return best_time(lambda: pyvox.render(vol, cam, spp=args.spp, phase=phase, density_mode=density_mode,
                                          albedo=ALBEDO, env=1.0, max_depth=args.max_depth, threads=threads,
                                          progress=False), args.repeats)


def bench_mitsuba(mi, dr, scene_xml, args, variant, threads):
    mi.set_variant(variant)
    dr.set_thread_count(threads)
    scene = mi.load_file(scene_xml)
    mean = []

    def run():
        img = mi.render(scene, seed=0, spp=args.spp)
        mean.append(float(np.array(img)[..., :3].mean()))
    return best_time(run, args.repeats), mean[-1]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--width", type=int, default=128)
    p.add_argument("--height", type=int, default=128)
    p.add_argument("--spp", type=int, default=64)
    p.add_argument("--max-depth", type=int, default=32)
    p.add_argument("--resolution", type=int, default=128, help="voxelization resolution of the meshes")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--quick", action="store_true", help="64x64, 8 spp, resolution 64, a 32^3 blob")
    p.add_argument("--no-mitsuba", action="store_true")
    p.add_argument("--json", default=os.path.join(HERE, "results", "render.json"))
    args = p.parse_args(argv)
    if args.quick:
        args.width = args.height = 64
        args.spp, args.resolution, args.repeats = 8, 64, 1

    llvm = find_llvm()
    if llvm and "DRJIT_LIBLLVM_PATH" not in os.environ:
        os.environ["DRJIT_LIBLLVM_PATH"] = llvm  # read when drjit is imported
    mi = dr = None
    variants = []
    if not args.no_mitsuba:
        try:
            import drjit as dr
            import mitsuba as mi
            variants = ["scalar_rgb"]
            if llvm:
                try:
                    mi.set_variant("llvm_ad_rgb")
                    variants.append("llvm_ad_rgb")
                except Exception as exc:  # noqa: BLE001 - report and go on without it
                    print("llvm_ad_rgb unavailable (%s): %s" % (llvm, exc))
            else:
                print("no libLLVM >= 16 found: llvm_ad_rgb skipped")
        except ImportError:
            print("mitsuba not importable: Mitsuba rows skipped")

    import pyvox
    from pyvox import export
    import tempfile
    rows = []
    folder = tempfile.mkdtemp(prefix="pyvox_bench_render_")  # the exported scenes (large .vol grids)
    for name, vol in scenes_list(args):
        cam = pyvox.Camera.frame(vol, width=args.width, height=args.height, margin=0.8)
        paths = args.width * args.height * args.spp
        ours = {}
        for phase, mode in (("specular", "directional"), ("isotropic", "isotropic")):
            for threads in (1, 2):
                t = bench_pyvox(vol, cam, args, threads, phase, mode)
                ours[(phase, threads)] = paths / t
                rows.append(dict(scene=name, renderer="pyvox", variant="%s/%s" % (phase, mode), threads=threads,
                                 seconds=t, paths_per_s=paths / t))
        if variants:
            xml = export.mitsuba(vol, os.path.join(folder, name), camera=cam, env=1.0, albedo=ALBEDO,
                                 spp=args.spp, max_depth=args.max_depth)
            for variant in variants:
                t, mean = bench_mitsuba(mi, dr, xml, args, variant, 2)
                rows.append(dict(scene=name, renderer="mitsuba", variant=variant, threads=2, seconds=t,
                                 paths_per_s=paths / t, image_mean=mean))
        for r in rows:
            if r["scene"] == name and r["renderer"] == "mitsuba":
                r["pyvox_isotropic_ratio"] = ours[("isotropic", 2)] / r["paths_per_s"]
                r["pyvox_specular_ratio"] = ours[("specular", 2)] / r["paths_per_s"]

    print()
    print("%dx%d, %d spp, max_depth %d; camera paths per second (best of %d); machine shared with other jobs"
          % (args.width, args.height, args.spp, args.max_depth, args.repeats))
    print("| scene | renderer | model / variant | threads | seconds | paths/s | pyvox iso / this | pyvox spec / this |")
    print("| --- | --- | --- | ---: | ---: | ---: | ---: | ---: |")
    for r in rows:
        ratio = ("%.2fx" % r["pyvox_isotropic_ratio"]) if "pyvox_isotropic_ratio" in r else ""
        ratio2 = ("%.2fx" % r["pyvox_specular_ratio"]) if "pyvox_specular_ratio" in r else ""
        print("| %s | %s | %s | %d | %.3f | %.0f | %s | %s |" % (r["scene"], r["renderer"], r["variant"], r["threads"],
                                                               r["seconds"], r["paths_per_s"], ratio, ratio2))
    result = dict(config=dict(width=args.width, height=args.height, spp=args.spp, max_depth=args.max_depth,
                              resolution=args.resolution, repeats=args.repeats, quick=args.quick,
                              libllvm=llvm, variants=variants, cpus=os.cpu_count(),
                              loadavg=os.getloadavg(), python=sys.version.split()[0]),
                  rows=rows)
    from pyvox.fileio import write_text
    import shutil
    shutil.rmtree(folder, ignore_errors=True)
    write_text(args.json, json.dumps(result, indent=2))
    print("wrote %s" % args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
