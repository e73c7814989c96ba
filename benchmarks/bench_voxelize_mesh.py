"""Mesh voxelization: pyvox on OpenCL against Open3D and trimesh, same voxel size.

For each scene and resolution: samples, voxels, seconds per stage, samples per second,
peak device memory; pyvox with ``conservative=True`` (the exact overlap set, what Open3D
returns); Open3D's ``VoxelGrid.create_from_triangle_mesh`` (best of 3, as pyvox) and
trimesh's ``voxelize`` (``ray`` and ``subdivide``, one run) at the same voxel size, as time
ratios (peer / pyvox).

    python benchmarks/bench_voxelize_mesh.py                 # full table
    python benchmarks/bench_voxelize_mesh.py --quick         # 256 and 512, two scenes
    python benchmarks/bench_voxelize_mesh.py --json out.json

Peers that would take more than ``--peer-limit`` seconds (predicted from their time at
the previous resolution) are skipped and marked so. Needs ../shared/data.
"""
import argparse
import json
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
DATA = os.path.normpath(os.path.join(HERE, "..", "..", "shared", "data"))
SCENES = {
    "bunny": "meshes/stanford-bunny.obj",
    "dragon": "meshes/dragon_small.obj",
    "potted_plant": "plants/polyhaven_potted_plant_01.glb",
    "helmet": "helmet/DamagedHelmet.glb",
}


def _timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def run_pyvox(mesh, res, conservative=False, repeat=3):
    import pyvox
    best = None
    # the first run of a scene and resolution includes kernel builds (the scene's options, the
    # fit layout its batches pick); the best of the warm ones is reported
    for _ in range(repeat):
        v, t = _timed(lambda: pyvox.voxelize(mesh, resolution=res, conservative=conservative, progress=False))
        if best is None or t < best[1]:
            best = (v, t)
    return best


def run_open3d(path, voxel_size, bounds, repeat=3):
    """Open3D's voxel set at ``voxel_size`` in ``bounds``: (voxels, best seconds of ``repeat``
    runs, as pyvox's; the mesh is loaded once, outside the timing)."""
    import open3d as o3d
    m = o3d.io.read_triangle_mesh(path) if not path.endswith(".glb") else None
    if m is None or len(m.triangles) == 0:
        import trimesh
        tm = trimesh.load(path, force="mesh")
        m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(tm.vertices, np.float64)),
                                      o3d.utility.Vector3iVector(np.asarray(tm.faces, np.int32)))
    best = None
    for _ in range(repeat):
        g, t = _timed(lambda: o3d.geometry.VoxelGrid.create_from_triangle_mesh_within_bounds(
            m, voxel_size, bounds[0], bounds[1]))
        best = t if best is None else min(best, t)
    return len(g.get_voxels()), best


def run_trimesh(path, voxel_size, method):
    import trimesh
    tm = trimesh.load(path, force="mesh")
    g, t = _timed(lambda: tm.voxelized(voxel_size, method=method))
    return int(g.filled_count if method == "ray" else len(g.sparse_indices)), t


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--scenes", nargs="*", default=None)
    ap.add_argument("--resolutions", nargs="*", type=int, default=None)
    ap.add_argument("--peer-limit", type=float, default=120.0)
    ap.add_argument("--no-peers", action="store_true")
    ap.add_argument("--json", default=os.path.join(HERE, "results", "voxelize_mesh.json"))
    a = ap.parse_args(argv)
    if not os.path.isdir(DATA):
        print("shared data not found at %s" % DATA)
        return 1
    import pyvox
    from pyvox.mesh import Mesh
    scenes = a.scenes or (["bunny", "potted_plant"] if a.quick else list(SCENES))
    resolutions = a.resolutions or ([256, 512] if a.quick else [256, 512, 1024])
    rows = []
    dev = pyvox.select_device().name.strip()
    print("device: %s" % dev)
    hdr = ("scene", "res", "samples", "voxels", "s", "Msamp/s", "emit", "gather", "fit", "cover", "peakMiB",
           "cons_s", "cons_vox", "o3d_vox", "o3d/cons", "tm_ray/pv", "tm_sub/pv")
    print(" | ".join(hdr))
    for name in scenes:
        path = os.path.join(DATA, SCENES[name])
        mesh = Mesh.load(path, normal_map=True)
        prev = {}
        for res in resolutions:
            v, t = run_pyvox(mesh, res)
            st = v.stats
            ds = st["device_seconds"]
            c, tc = run_pyvox(mesh, res, conservative=True)  # best of 3 as well: the first may build kernels
            row = {"scene": name, "resolution": res, "samples": st["samples"], "voxels": st["voxels"], "seconds": t,
                   "samples_per_s": st["samples"] / t, "device_seconds": ds, "host_seconds": st["host_seconds"],
                   "peak_device_bytes": st["peak_device_bytes"], "batches": st["batches"], "passes": st["passes"],
                   "conservative_seconds": tc, "conservative_voxels": c.stats["voxels"], "peers": {}}
            bounds = (v.origin, v.origin + v.dims * v.voxel_size)
            if not a.no_peers:
                for peer, fn in (("open3d", lambda: run_open3d(path, v.voxel_size, bounds)),
                                 ("trimesh_ray", lambda: run_trimesh(path, v.voxel_size, "ray")),
                                 ("trimesh_subdivide", lambda: run_trimesh(path, v.voxel_size, "subdivide"))):
                    if prev.get(peer, 0) * 4.5 > a.peer_limit:  # time grows ~ res^2 for surfaces
                        row["peers"][peer] = {"skipped": "predicted over %.0f s" % a.peer_limit}
                        continue
                    try:
                        nv, tp = fn()
                    except Exception as exc:  # a peer missing or failing is reported, not fatal
                        row["peers"][peer] = {"error": "%s: %s" % (type(exc).__name__, exc)}
                        continue
                    row["peers"][peer] = {"voxels": nv, "seconds": tp}
                    prev[peer] = tp
            rows.append(row)
            pr = row["peers"]

            def ratio(p, base):
                return "%.2f" % (pr[p]["seconds"] / base) if "seconds" in pr.get(p, {}) else "-"
            print(" | ".join(str(x) for x in (
                name, res, st["samples"], st["voxels"], "%.2f" % t, "%.1f" % (st["samples"] / t / 1e6),
                "%.2f" % ds.get("emit", 0), "%.2f" % ds.get("gather", 0), "%.2f" % ds.get("fit", 0),
                "%.2f" % ds.get("coverage", 0), "%.0f" % (st["peak_device_bytes"] / 2**20), "%.2f" % tc,
                c.stats["voxels"], pr.get("open3d", {}).get("voxels", "-"), ratio("open3d", tc),
                ratio("trimesh_ray", t), ratio("trimesh_subdivide", t))))
            sys.stdout.flush()
    out = {"device": dev, "cpu_count": os.cpu_count(), "rows": rows}
    if a.json:
        from pyvox.fileio import write_text
        write_text(a.json, json.dumps(out, indent=1, default=float))
        print("wrote %s" % a.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
