"""What a lower ``sampling_rate`` buys and costs on the normal-mapped helmet, against Open3D.

With ``conservative=True`` the voxel set is the exact overlap set at any rate, so the rate
only sets how many points feed each voxel's lobe, coverage and occupancy (2 (8 rate)^2 a
voxel^2 of surface) and how many bilinear map lookups run. This benchmark prices that knob
on the one scene whose default run is slower than Open3D: at each resolution, the
conservative mapped run at each ``--rates`` (interleaved ``--rounds`` times after an
untimed round, best of each, beside Open3D at pyvox's voxel size), and each volume's
error against a reference at rate ``--ref-rate`` (4x the samples of rate 1 at 2):

- ``lobe err``: per voxel, the relative Frobenius distance of its SGGX matrix (off-diagonal
  terms counted twice) to the reference's, median and 95th percentile over voxels;
- ``cov err``: the mean over voxels and axes of |coverage - reference coverage|;
- ``occ err``: the mean |occupancy - reference occupancy|.

The same rows for rate 1 against the reference are the default's own sampling error, the
floor the lower rates are read against. ``--reuse K ...`` adds rows at rate 1 whose steps
of eight samples of one triangle take the previous step's words for up to K - 1 steps after
a lookup (``pyvox.voxelize.MAP_REUSE``, not a setting; the CPU layout): "fewer orientation
lookups than positions", every sample still listed with its word; ``--flat`` a row without
the map (what ignoring it costs in error).

    python benchmarks/bench_map_rate.py                        # 512, rates 0.25 0.5 1
    python benchmarks/bench_map_rate.py --resolutions 256 512 --rates 0.25 0.354 0.5 0.707 1
    python benchmarks/bench_map_rate.py --rates 0.5 1 --reuse 2 4 8 --flat

Prints a table and writes JSON. Needs ../shared/data.
"""
import argparse
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import bench_voxelize_mesh as BM  # noqa: E402


def _run(mesh, res, rate, reuse=1):
    import pyvox
    V = sys.modules["pyvox.voxelize"]  # the module (pyvox.voxelize is also the function)
    V.MAP_REUSE = reuse
    try:
        t = time.perf_counter()
        v = pyvox.voxelize(mesh, resolution=res, sampling_rate=rate, conservative=True, progress=False)
        return v, time.perf_counter() - t
    finally:
        V.MAP_REUSE = 1


def errors(v, ref):
    """(median lobe error, p95 lobe error, coverage error, occupancy error) of volume v
    against ref; both must hold the same voxels (conservative runs of one mesh)."""
    from pyvox.volume import linear_index
    if not np.array_equal(linear_index(v.coords, v.dims), linear_index(ref.coords, ref.dims)):
        raise AssertionError("the two conservative volumes hold different voxels")
    w = np.array([1, 1, 1, 2, 2, 2], np.float64)
    A, B = ref.sggx.astype(np.float64), v.sggx.astype(np.float64)
    rel = np.sqrt(((B - A) ** 2 * w).sum(1) / (A ** 2 * w).sum(1))
    cov = float(np.abs(v.coverage.astype(np.float64) - ref.coverage).mean())
    occ = float(np.abs(v.occupancy.astype(np.float64) - ref.occupancy).mean())
    return float(np.median(rel)), float(np.percentile(rel, 95)), cov, occ


def measure(path, res, rounds, rates, ref_rate, reuse=(), flat=False):
    import pyvox
    meshes = {False: pyvox.Mesh.load(path)}
    if flat:
        meshes[True] = pyvox.Mesh.load(path, normal_map=False)
    o3d_mesh = BM.open3d_mesh(path)
    ref, ref_s = _run(meshes[False], res, ref_rate)
    runs = [(rate, 1, False) for rate in rates] + [(1.0, k, False) for k in reuse] + ([(1.0, 1, True)] if flat else [])
    best, vols = {}, {}
    for r in range(rounds + 1):
        for run in ("open3d",) + tuple(runs):
            if run == "open3d":
                _, t = BM.run_open3d(o3d_mesh, ref.voxel_size, (ref.origin, ref.origin + ref.dims * ref.voxel_size))
            else:
                v, t = _run(meshes[run[2]], res, run[0], run[1])
                vols[run] = v
            if r and t < best.get(run, float("inf")):
                best[run] = t
    rows = []
    for run in runs:
        rate, k, no_map = run
        med, p95, cov, occ = errors(vols[run], ref)
        rows.append({"rate": rate, "reuse": k, "no_map": no_map, "seconds": best[run], "samples": int(vols[run].stats["samples"]),
                     "lobe_err_median": med, "lobe_err_p95": p95, "coverage_err": cov, "occupancy_err": occ,
                     "open3d_over_pyvox": best["open3d"] / best[run]})
    return {"resolution": res, "voxels": len(ref), "ref_rate": ref_rate, "ref_seconds": ref_s,
            "open3d_seconds": best["open3d"], "rates": rows}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolutions", nargs="*", type=int, default=[512])
    ap.add_argument("--rates", nargs="*", type=float, default=[0.25, 0.5, 1.0])
    ap.add_argument("--ref-rate", type=float, default=2.0)
    ap.add_argument("--reuse", nargs="*", type=int, default=[],
                    help="rows at rate 1 with one map lookup every K steps of eight samples (MAP_REUSE)")
    ap.add_argument("--flat", action="store_true", help="and a row at rate 1 without the map (normal_map=False)")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved timed rounds (best of)")
    ap.add_argument("--json", default=os.path.join(HERE, "results", "map_rate.json"))
    a = ap.parse_args(argv)
    if not a.rates or any(not 0.0 < r <= 64.0 for r in a.rates + [a.ref_rate]):
        ap.error("--rates and --ref-rate must be in (0, 64]")
    if any(k < 2 for k in a.reuse):
        ap.error("--reuse takes K >= 2 (K = 1 is the rate-1 row)")
    if a.rounds < 1:
        ap.error("--rounds must be at least 1")
    path = os.path.join(BM.DATA, BM.SCENES["helmet"])
    if not os.path.exists(path):
        print("shared data not found at %s" % BM.DATA)
        return 1
    import pyvox
    from pyvox.voxelize import _is_cpu
    device = pyvox.select_device()
    dev = device.name.strip()
    if a.reuse and not _is_cpu(device):
        ap.error("--reuse needs a CPU device (MAP_REUSE is modelled in the CPU emission layout only)")
    head = ("res", "rate", "lookups", "samples", "s", "Open3D s", "Open3D/pyvox", "lobe err median / p95", "cov err", "occ err")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    out = []
    for res in a.resolutions:
        row = measure(path, res, a.rounds, a.rates, a.ref_rate, a.reuse, a.flat)
        out.append(row)
        for q in row["rates"]:
            print("| %d | %g | %s | %.1f M | %.2f | %.2f | %.2f | %.4f / %.4f | %.4f | %.4f |" % (
                res, q["rate"], "none (no map)" if q["no_map"] else "1/%d" % q["reuse"] if q["reuse"] > 1 else "all", q["samples"] / 1e6, q["seconds"], row["open3d_seconds"], q["open3d_over_pyvox"],
                q["lobe_err_median"], q["lobe_err_p95"], q["coverage_err"], q["occupancy_err"]))
        sys.stdout.flush()
    if a.json:
        from pyvox.fileio import write_json
        print("wrote %s" % write_json(a.json, {"device": dev, "cpu_count": os.cpu_count(), "rows": out}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
