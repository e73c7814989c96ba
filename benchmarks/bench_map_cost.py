"""What a normal map costs, against Open3D: the Damaged Helmet with ``conservative=True``.

Four runs at each resolution, interleaved ``--rounds`` times after an untimed round that
builds the kernels (this VM's speed drifts over minutes), best of each:

- ``open3d``: ``VoxelGrid.create_from_triangle_mesh_within_bounds`` at pyvox's voxel size
  (the voxel set only; it reads no texture);
- ``no map``: the mesh loaded with ``normal_map=False``: the same voxel set and samples,
  flat shading;
- ``lists, no lookup``: the mapped mesh with ``pyvox.voxelize.MAP_LOOKUP = False``: every
  sample keeps its triangle's orientation but goes through the orientation lists the map
  needs (one word a sample, the fit's per-sample terms; here every entry stays a list,
  where the map's entries of one orientation become plain records, so this is the lists'
  cost from above and ``lookup`` below from below); a test checks that this gives the
  ``no map`` volume's bits, so the difference is the lists' cost alone;
- ``map``: the mapped mesh as a user runs it: each sample's bilinear lookup as well.

``lookup`` = map - lists, ``lists`` = lists - no map, and ``margin`` = open3d - no map: the
time the map may add for the mapped run to stay faster than Open3D.

    python benchmarks/bench_map_cost.py                       # 512
    python benchmarks/bench_map_cost.py --resolutions 256 512 --rounds 5

Prints a table and writes JSON. Needs ../shared/data.
"""
import argparse
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import bench_voxelize_mesh as BM  # noqa: E402

RUNS = ("open3d", "no map", "lists, no lookup", "map")


def _pyvox_run(mesh, res, lookup):
    import pyvox
    V = sys.modules["pyvox.voxelize"]
    V.MAP_LOOKUP = lookup
    try:
        t = time.perf_counter()
        v = pyvox.voxelize(mesh, resolution=res, conservative=True, progress=False)
        return v, time.perf_counter() - t
    finally:
        V.MAP_LOOKUP = True


def measure(path, res, rounds):
    """One row: the best seconds of each run and the device seconds of its best run."""
    import pyvox
    mapped, flat = pyvox.Mesh.load(path), pyvox.Mesh.load(path, normal_map=False)
    o3d_mesh = BM.open3d_mesh(path)
    plan = {"no map": (flat, True), "lists, no lookup": (mapped, False), "map": (mapped, True)}
    grid = None
    best = {}
    for r in range(rounds + 1):
        for name in RUNS:
            if name == "open3d":
                if grid is None:
                    continue
                _, t = BM.run_open3d(o3d_mesh, grid.voxel_size, (grid.origin, grid.origin + grid.dims * grid.voxel_size))
                v = None
            else:
                v, t = _pyvox_run(plan[name][0], res, plan[name][1])
                if grid is None:
                    grid = v  # pyvox's grid, for Open3D's voxel size and bounds
            if r and (name not in best or t < best[name]["seconds"]):
                best[name] = {"seconds": t}
                if v is not None:
                    best[name].update(voxels=len(v), samples=v.stats["samples"],
                                      device_seconds={k: float(x) for k, x in v.stats["device_seconds"].items()})
    s = {k: best[k]["seconds"] for k in RUNS}
    return {"resolution": res, "runs": best, "lookup_s": s["map"] - s["lists, no lookup"],
            "lists_s": s["lists, no lookup"] - s["no map"], "margin_s": s["open3d"] - s["no map"],
            "open3d_over_map": s["open3d"] / s["map"], "open3d_over_no_map": s["open3d"] / s["no map"]}


def helmet_rows(argv, doc, json_name, header, measure, cells):
    """The helmet benchmarks' command line: ``--resolutions``, ``--rounds``, ``--json``;
    one row ``measure(path, res, rounds)`` a resolution, printed as the table row
    ``cells(row)`` under ``header`` (column names), and the rows written as JSON."""
    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolutions", nargs="*", type=int, default=[512])
    ap.add_argument("--rounds", type=int, default=3, help="interleaved timed rounds (best of)")
    ap.add_argument("--json", default=os.path.join(HERE, "results", json_name))
    a = ap.parse_args(argv)
    path = os.path.join(BM.DATA, BM.SCENES["helmet"])
    if not os.path.exists(path):
        print("shared data not found at %s" % BM.DATA)
        return 1
    import pyvox
    dev = pyvox.select_device().name.strip()
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    rows = []
    for res in a.resolutions:
        row = measure(path, res, a.rounds)
        rows.append(row)
        print("| " + " | ".join(str(x) for x in cells(row)) + " |")
        sys.stdout.flush()
    out = {"device": dev, "cpu_count": os.cpu_count(), "rows": rows}
    if a.json:
        from pyvox.fileio import write_json
        print("wrote %s" % write_json(a.json, out))
    return 0


def _cells(row):
    R = row["runs"]

    def stage(k):
        return " / ".join("%.2f" % R[n]["device_seconds"].get(k, 0.0) for n in RUNS[1:])
    return (row["resolution"], "%.1f M" % (R["map"]["samples"] / 1e6), *("%.2f" % R[n]["seconds"] for n in RUNS),
            stage("emit"), stage("fit"), "%.2f" % row["lookup_s"], "%.2f" % row["lists_s"], "%.2f" % row["margin_s"],
            "%.2f" % row["open3d_over_map"], "%.2f" % row["open3d_over_no_map"])


def main(argv=None):
    return helmet_rows(argv, __doc__, "map_cost.json",
                       ("res", "samples", "open3d s", "no map s", "lists, no lookup s", "map s",
                        "emit (no map / lists / map)", "fit (no map / lists / map)", "lookup s", "lists s", "margin s",
                        "Open3D/map", "Open3D/no map"), measure, _cells)


if __name__ == "__main__":
    sys.exit(main())
