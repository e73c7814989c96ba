"""Mesh voxelization: pyvox on OpenCL against Open3D and trimesh, same voxel size.

For each scene and resolution: samples, voxels, seconds per stage, samples per second,
peak device memory; pyvox with ``conservative=True`` (the exact overlap set, what Open3D
returns); Open3D's ``VoxelGrid.create_from_triangle_mesh`` and trimesh's ``voxelize``
(``ray`` and ``subdivide``) at the same voxel size, as time ratios (peer / pyvox). The
helmet and the potted plant (two normal maps, pot and leaves) run twice: with their maps,
and as ``helmet_no_map`` / ``potted_plant_no_map`` (the same geometry, flat shading) for
the like-for-like comparison with Open3D, which reads no texture. pyvox's
two runs and Open3D's are interleaved, best of ``--rounds`` (3) each after an untimed round
that builds the kernels; trimesh (11-120x slower) runs once.

    python benchmarks/bench_voxelize_mesh.py                 # full table
    python benchmarks/bench_voxelize_mesh.py --quick         # 256 and 512, two scenes
    python benchmarks/bench_voxelize_mesh.py --json out.json

Peers that would take more than ``--peer-limit`` seconds (predicted from their time at
the previous resolution) are skipped and marked so. Needs ../shared/data.
"""
import argparse
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
DATA = os.environ.get("PYVOX_DATA") or os.path.normpath(os.path.join(HERE, "..", "..", "shared", "data"))
SCENES = {
    "bunny": "meshes/stanford-bunny.obj",
    "dragon": "meshes/dragon_small.obj",
    "potted_plant": "plants/polyhaven_potted_plant_01.glb",
    "potted_plant_no_map": "plants/polyhaven_potted_plant_01.glb",
    "helmet": "helmet/DamagedHelmet.glb",
    "helmet_no_map": "helmet/DamagedHelmet.glb",
}
#: scenes loaded without their normal map: the same geometry and voxel set, flat shading, so
#: the conservative run does Open3D's work plus the sampling, without the per-sample map
#: lookup and orientation lists (the like-for-like row against Open3D)
NO_MAP = {"helmet_no_map", "potted_plant_no_map"}


def _timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def run_pyvox(mesh, res, conservative=False):
    import pyvox
    return _timed(lambda: pyvox.voxelize(mesh, resolution=res, conservative=conservative, progress=False))


def open3d_mesh(path):
    """The scene as an Open3D TriangleMesh (loaded once, outside the timing)."""
    try:
        import open3d as o3d
    except ImportError as exc:  # the comparison is the point of the scripts that call this
        raise SystemExit("this benchmark times Open3D beside pyvox, and open3d is not installed (%s): "
                         "pip install '.[bench]' (open3d needs the system libusb-1.0)" % exc)
    m = o3d.io.read_triangle_mesh(path) if not path.endswith(".glb") else None
    if m is None or len(m.triangles) == 0:
        import trimesh
        tm = trimesh.load(path, force="mesh")
        m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(tm.vertices, np.float64)),
                                      o3d.utility.Vector3iVector(np.asarray(tm.faces, np.int32)))
    return m


def run_open3d(m, voxel_size, bounds):
    """Open3D's voxel set of mesh ``m`` at ``voxel_size`` in ``bounds``: (voxels, seconds)."""
    import open3d as o3d
    g, t = _timed(lambda: o3d.geometry.VoxelGrid.create_from_triangle_mesh_within_bounds(
        m, voxel_size, bounds[0], bounds[1]))
    return len(g.get_voxels()), t


def best_of_rounds(mesh, res, rounds, o3d_mesh=None):
    """pyvox's default run, its conservative run and Open3D's, interleaved ``rounds`` times
    (this VM's speed drifts over minutes: interleaving puts the three in the same phases);
    the best time of each. A first untimed round builds the kernels. Returns ((volume, s),
    (conservative volume, s), (Open3D voxels, s) or None)."""
    import pyvox
    run_pyvox(mesh, res)
    run_pyvox(mesh, res, conservative=True)
    best = [None, None, None]
    for _ in range(rounds):
        runs = [run_pyvox(mesh, res), run_pyvox(mesh, res, conservative=True)]
        if o3d_mesh is not None:
            v = runs[0][0]
            runs.append(run_open3d(o3d_mesh, v.voxel_size, (v.origin, v.origin + v.dims * v.voxel_size)))
        for i, r in enumerate(runs):
            if best[i] is None or r[1] < best[i][1]:
                best[i] = r
    return best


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
    ap.add_argument("--no-trimesh", action="store_true", help="Open3D as the only peer (trimesh takes minutes a row)")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved timed rounds (best of)")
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
        mesh = Mesh.load(path, normal_map=name not in NO_MAP)
        prev = {}
        o3d_m = None
        if not a.no_peers:
            try:
                o3d_m = open3d_mesh(path)
            except Exception as exc:  # a peer missing or failing is reported, not fatal
                o3d_m = "%s: %s" % (type(exc).__name__, exc)
        for res in resolutions:
            (v, t), (c, tc), o3d = best_of_rounds(mesh, res, a.rounds, o3d_m if not isinstance(o3d_m, str) else None)
            st = v.stats
            ds = st["device_seconds"]
            row = {"scene": name, "resolution": res, "samples": st["samples"], "voxels": st["voxels"], "seconds": t,
                   "samples_per_s": st["samples"] / t, "device_seconds": ds, "host_seconds": st["host_seconds"],
                   "peak_device_bytes": st["peak_device_bytes"], "batches": st["batches"], "passes": st["passes"],
                   "conservative_seconds": tc, "conservative_voxels": c.stats["voxels"], "peers": {}}
            if not a.no_peers:
                if o3d is not None:
                    row["peers"]["open3d"] = {"voxels": o3d[0], "seconds": o3d[1]}
                elif isinstance(o3d_m, str):
                    row["peers"]["open3d"] = {"error": o3d_m}
                for peer, fn in (("trimesh_ray", lambda: run_trimesh(path, v.voxel_size, "ray")),
                                 ("trimesh_subdivide", lambda: run_trimesh(path, v.voxel_size, "subdivide"))):
                    if a.no_trimesh:
                        row["peers"][peer] = {"skipped": "--no-trimesh"}
                        continue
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
        from pyvox.fileio import write_json
        print("wrote %s" % write_json(a.json, out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
