"""Scale-out on Dask (issue 9): 1 and 2 workers against the single-process run, bytes per shard.

For one mesh scene: the single-process ``voxelize`` + ``build_lod`` (in this process), then a
``LocalCluster`` of N worker processes (1 thread each) running the same through
``client=``; wall times (best of ``--repeat`` after a warm-up run that builds the kernels on
the workers), the ratio cluster / single (the overhead of the distribution on this machine),
and what travels: the primitives once per worker (scattered), the task message per shard,
the voxels and coarse levels back per shard; beside it, what sending the primitives with
every task would cost (the alternative), as a ratio. Every cluster result is checked bit for
bit against the single-process one.

    python benchmarks/bench_cluster.py                       # bunny, resolution 256
    python benchmarks/bench_cluster.py --quick               # spot, resolution 128
    python benchmarks/bench_cluster.py --workers 1,2 --json benchmarks/results/cluster.json

On one machine the workers share its cores: by default each worker gets cores / N (PoCL's
``POCL_MAX_PTHREAD_COUNT`` and the LoD builder's threads), as it would get its own GPU; one
more row lets every worker use all cores (oversubscribed). The ratio is the overhead of the
distribution here (replicated stage 1, transfers, merge), not a speed-up: on N GPUs each
worker has a device of its own.
Needs ../shared/data (falls back to a procedural torus when absent).
"""
import argparse
import json
import os
import platform
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
DATA = os.environ.get("PYVOX_DATA") or os.path.normpath(os.path.join(HERE, "..", "..", "shared", "data"))
SCENES = {"bunny": "meshes/stanford-bunny.obj", "spot": "meshes/spot.obj"}
FIELDS = ("coords", "lobes", "weights", "coverage", "occupancy", "material")


def load_scene(name):
    import pyvox
    path = os.path.join(DATA, SCENES[name])
    if os.path.exists(path):
        return pyvox.Mesh.load(path), name
    import trimesh
    t = trimesh.creation.torus(major_radius=1.0, minor_radius=0.3, major_sections=256, minor_sections=128)
    return pyvox.Mesh(t.vertices, t.faces), "torus (%s absent)" % name


def best(fn, repeat):
    out, t = None, np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        t = min(t, time.perf_counter() - t0)
    return out, t


def identical(a, b):
    if len(a) != len(b):
        return False
    for la, lb in zip(a.levels, b.levels):
        if len(la) != len(lb) or not all(np.array_equal(getattr(la, f).view(np.uint8), getattr(lb, f).view(np.uint8))
                                         for f in FIELDS):
            return False
    return True


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="bunny", choices=sorted(SCENES))
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--voxels-per-block", type=int, default=32)
    ap.add_argument("--levels", type=int, default=3)
    ap.add_argument("--samples", type=int, default=32, help="LoD N (SGGX samples a lobe); the README's table: 256")
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--more-shards", type=int, default=4,
                    help="one more run on the largest cluster with this many shards (0: none)")
    ap.add_argument("--quick", action="store_true", help="spot at resolution 128, V=16, one repeat")
    ap.add_argument("--json", default=os.path.join(HERE, "results", "cluster.json"))
    a = ap.parse_args(argv)
    if a.quick:
        a.scene, a.resolution, a.voxels_per_block, a.repeat = "spot", 128, 16, 1

    import distributed
    import pyvox
    from pyvox import cluster
    from pyvox.fileio import write_text

    mesh, scene = load_scene(a.scene)
    vk = dict(resolution=a.resolution, voxels_per_block=a.voxels_per_block, progress=False)
    pyvox.voxelize(mesh, **vk)  # warm-up: kernel builds
    vol1, t_vox1 = best(lambda: pyvox.voxelize(mesh, **vk), a.repeat)
    pyr1, t_lod1 = best(lambda: pyvox.build_lod(vol1, levels=a.levels, samples=a.samples, progress=False), a.repeat)
    rows = [{"config": "single process", "workers": 0, "shards": 1, "voxelize_s": t_vox1, "lod_s": t_lod1,
             "total_s": t_vox1 + t_lod1, "ratio": 1.0, "identical": True}]
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    configs = [(int(x), None, True) for x in a.workers.split(",") if x.strip()]
    n_max = configs[-1][0]
    if a.more_shards:
        configs.append((n_max, a.more_shards, True))
    if n_max > 1:
        configs.append((n_max, None, False))
    for n, n_shards, split in configs:
        # split: each worker gets cores / n (PoCL threads and LoD threads), as it would get its
        # own GPU; otherwise every worker's PoCL and LoD builder use all cores (oversubscribed).
        share = max(cores // n, 1) if split else None
        env = {"POCL_MAX_PTHREAD_COUNT": str(share)} if split else {}
        t0 = time.perf_counter()
        with distributed.LocalCluster(n_workers=n, processes=True, threads_per_worker=1, dashboard_address=None,
                                      silence_logs=40, env=env) as lc, distributed.Client(lc) as c:
            startup = time.perf_counter() - t0
            vox = lambda: cluster.voxelize(mesh, c, shards=n_shards, **vk)
            lod_ = lambda v: cluster.build_lod(v, c, levels=a.levels, samples=a.samples, threads=share, progress=False)
            lod_(vox())  # warm-up: kernel builds on the workers
            vol, t_vox = best(vox, a.repeat)
            pyr, t_lod = best(lambda: lod_(vol), a.repeat)
            cs, ls = vol.stats["cluster"], pyr.cluster_stats
            shards = cs["shards"]
            per_task = np.mean([s["bytes_sent"] for s in shards])
            back = np.mean([s["bytes_returned"] for s in shards]) + np.mean([s["bytes_returned"] for s in ls["shards"]])
            scattered = cs["payload_bytes"] * n + per_task * len(shards)
            naive = (cs["payload_bytes"] + per_task) * len(shards)
            rows.append({
                "config": "dask, %d worker%s%s%s" % (n, "s" if n > 1 else "", ", %d shards" % n_shards if n_shards else "",
                                                     ", cores shared" if not split else ""),
                "cores_per_worker": share or cores,
                "workers": n, "shards": len(shards),
                "voxelize_s": t_vox, "lod_s": t_lod, "total_s": t_vox + t_lod,
                "ratio": (t_vox + t_lod) / (t_vox1 + t_lod1), "voxelize_ratio": t_vox / t_vox1,
                "lod_ratio": t_lod / t_lod1,
                "identical": identical(pyr, pyr1) and np.array_equal(vol.count, vol1.count),
                "cluster_startup_s": startup, "plan_s": cs["plan_seconds"], "merge_s": cs["merge_seconds"],
                "shard_seconds": [s["seconds"] for s in shards], "shard_samples": [s["samples"] for s in shards],
                "lod_on_shard_worker": all(s["worker"] == s.get("shard_worker") for s in ls["shards"]),
                "payload_bytes_per_worker": cs["payload_bytes"], "task_bytes_per_shard": per_task,
                "bytes_back_per_shard": back, "bytes_out_scattered": scattered, "bytes_out_per_task_alternative": naive,
                "alternative_over_scattered": naive / scattered})

    print("Cluster overhead: %s (%d triangles), resolution %d, V=%d, LoD %d levels; %s, %d cores (shared machine)"
          % (scene, mesh.n_faces, a.resolution, a.voxels_per_block, a.levels, platform.processor() or platform.machine(),
             os.cpu_count()))
    print("voxels %d, samples %d, blocks %d" % (len(vol1), vol1.stats["samples"], vol1.stats["blocks"]))
    hdr = "%-29s %6s %10s %8s %8s %7s %9s %12s %12s %12s %6s"
    print(hdr % ("config", "shards", "voxelize s", "lod s", "total s", "ratio", "identical", "task B/shard",
                 "prims B/wkr", "back B/shard", "alt/sc"))
    for r in rows:
        print(hdr % (r["config"], r["shards"], "%.2f" % r["voxelize_s"], "%.2f" % r["lod_s"], "%.2f" % r["total_s"],
                     "%.2f" % r["ratio"], "yes" if r["identical"] else "NO",
                     "%d" % r.get("task_bytes_per_shard", 0), "%d" % r.get("payload_bytes_per_worker", 0),
                     "%d" % r.get("bytes_back_per_shard", 0), "%.2f" % r.get("alternative_over_scattered", 1.0)))
    out = {"scene": scene, "triangles": int(mesh.n_faces), "resolution": a.resolution,
           "voxels_per_block": a.voxels_per_block, "levels": a.levels, "voxels": len(vol1),
           "samples": int(vol1.stats["samples"]), "blocks": int(vol1.stats["blocks"]), "repeat": a.repeat,
           "cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(), "rows": rows}
    if a.json:
        write_text(a.json, json.dumps(out, indent=2, default=float))
        print("wrote", a.json)
    return 0 if all(r["identical"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
