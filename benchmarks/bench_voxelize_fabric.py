"""Curve voxelization: the paper's Table 3 (procedural fabric of explicit fibers) and TressFX hair.

Rows: fabric "flat", "folded" and "hanging" (pyvox.procedural.TABLE3: 8.36 M / 8.23 M /
163 M spans, 150 fibers a yarn, 60 subdivisions a span) at resolutions "32 x 32", "32 x 64"
and "32 x 128" (1st x 2nd level: 32 L1 blocks a side of V = 32, 64, 128 leaf voxels, so
resolution 1024, 2048, 4096; DESIGN §2), then the TressFX bear and ponytail with the
paper's 60 subdivisions and with adaptive sampling (spacing one L3 cell). Per row: spans
(nodes), fibers, subdivisions, samples, voxels, batches, device seconds per stage, total
seconds, samples per second, peak device and host memory, and the paper's time ("Ours"
column of Table 3, a low-end GPU) as a ratio. Each row runs in its own process so its peak
host memory (ru_maxrss) is its own.

    python benchmarks/bench_voxelize_fabric.py --quick      # every row at 1/16 the spans (yarns / 4 a side)
    python benchmarks/bench_voxelize_fabric.py              # Table 3 sizes (hanging: in shards of block rows)
    python benchmarks/bench_voxelize_fabric.py --scenes flat --res 64   # one row
    pyvox bench --scene flat --resolution 32x64                            # the same through the CLI

``--resolutions R`` (leaf voxels along the longest axis) with ``--voxels-per-block V`` is the
``pyvox bench`` interface (default V = R / 32: the paper's 32 blocks). A row whose predicted
peak host memory exceeds --max-host-gb is not started; its line says what it would need.
Writes --json (default benchmarks/results/voxelize_fabric.json).
"""
import argparse
import json
import os
import resource
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
DATA = os.environ.get("PYVOX_DATA") or os.path.normpath(os.path.join(HERE, "..", "..", "shared", "data"))
#: Table 3 of the paper, "Ours" column (seconds) by kind and 2nd-level size.
PAPER_SECONDS = {"flat": {32: 3.450, 64: 6.058, 128: 22.339},
                 "folded": {32: 3.521, 64: 6.156, 128: 21.152},
                 "hanging": {32: 20.485, 64: 22.346, 128: 36.113}}
SCENES = ["flat", "folded", "hanging", "bear", "ponytail"]
HAIR = {"bear": ["hair/tfx3_bear.tfx"],
        "ponytail": ["hair/tfx3_back.tfx", "hair/tfx3_front_top.tfx", "hair/tfx3_side.tfx", "hair/tfx3_tail.tfx"]}
#: Peak host memory of a row, extrapolated from the flat fabric rows measured on PoCL
#: (0.49 M spans: 2.1 GiB; 8.35 M spans at 32 x 64: 11.0 GiB with a 5.4 GiB budget): the
#: interpreter, the batch buffers (28 bytes a sample up to the memory budget, a quarter
#: of the device's memory) and ~490 bytes a span (the Curves, their device copy, the
#: vertex-map pairs and hash table, the output voxels and their sort).
HOST_FIXED_GB, HOST_PER_SAMPLE_B, HOST_PER_SPAN_B, BUDGET_GB = 1.5, 28.0, 490.0, 5.4
#: A scene of more spans than pyvox.voxelize_curves.SHARD_SPANS is voxelized in shards of
#: block rows: the curves (28 bytes a point), their span table (20 bytes a span), block rows
#: (8) and shard lists (~4.4) stay for the run; the batches and per-span state are one
#: shard's. Measured: the 163 M-span hanging fabric peaks at 11.4 GiB (its generation).
HOST_SHARDED_PER_SPAN_B = 60.0

STAGES = ("curve_prepare", "vertex_map", "emit", "gather", "fit", "coverage")


def _fabric_args(kind, quick):
    from pyvox import procedural as P
    kw = dict(P.TABLE3[kind])
    if quick:
        kw["n_warp"] = max(1, kw["n_warp"] // 4)
        kw["n_weft"] = max(1, kw["n_weft"] // 4)
    return kw


def run_row(spec):
    """One measurement in this process; returns the row dict."""
    import numpy as np
    import pyvox
    from pyvox import procedural as P
    t0 = time.perf_counter()
    if spec["family"] == "fabric":
        kw = _fabric_args(spec["kind"], spec["quick"])
        prims = P.fabric(spec["kind"], **kw)
        fibers = kw["plies"] * kw["fibers_per_ply"]
        curves = prims.n_curves
        spans = prims.n_segments
    else:
        prims = []
        for rel in HAIR[spec["kind"]]:
            c = pyvox.Curves.load(os.path.join(DATA, rel))
            prims.append(c)
        ext = max(float((c.bbox[1] - c.bbox[0]).max()) for c in prims)
        prims = [pyvox.Curves(c.points, c.counts, 2e-5 * ext) for c in prims]  # hair radius: 2e-5 scene
        fibers = None
        curves = sum(c.n_curves for c in prims)
        spans = sum(c.n_segments for c in prims)
    t_gen = time.perf_counter() - t0
    V = spec["V"]
    kw = dict(resolution=spec["resolution"], voxels_per_block=V, subdivisions=spec["subdivisions"], progress=False)
    # warm-up on a tiny scene with the same build options (kernel builds are not timed)
    tiny = pyvox.Curves(np.array([[0, 0, 0], [1, 0.5, 0.2], [2, 0, 0.1]]), [3], 0.01,
                        material_ids=[1] if (spec["family"] == "fabric" or len(prims) > 1) else None)
    pyvox.voxelize(tiny, **kw)
    t1 = time.perf_counter()
    vol = pyvox.voxelize(prims, **kw)
    t_vox = time.perf_counter() - t1
    st = vol.stats
    return {"scene": spec["kind"], "family": spec["family"], "kind": spec["kind"], "quick": spec["quick"],
            "level1": -(-spec["resolution"] // V), "level2": V, "resolution": spec["resolution"],
            "spans": spans, "nodes_after_split": st["nodes"]["curve spans"]["after_split"], "curves": curves,
            "fibers_per_yarn": fibers, "subdivisions": spec["subdivisions"], "samples": st["samples"],
            "voxels": st["voxels"], "blocks": st["blocks"], "batches": st["batches"], "shards": st.get("shards", 1), "generate_seconds": t_gen,
            "seconds": t_vox, "samples_per_s": st["samples"] / t_vox, "device_seconds": st["device_seconds"],
            "host_seconds": st["host_seconds"], "peak_device_bytes": st["peak_device_bytes"],
            "memory_budget": st["memory_budget"], "peak_host_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
            "device": st["device"]}


def _predict_host_gb(spans, samples):
    from pyvox.voxelize_curves import SHARD_SPANS
    batches = min(BUDGET_GB, HOST_PER_SAMPLE_B * samples / 1e9)
    if spans > SHARD_SPANS:
        return HOST_FIXED_GB + batches + HOST_SHARDED_PER_SPAN_B * spans / 1e9
    return HOST_FIXED_GB + batches + HOST_PER_SPAN_B * spans / 1e9


def _fmt(row):
    ds = row["device_seconds"]
    fabric = row["family"] == "fabric"
    paper = PAPER_SECONDS[row["kind"]].get(row["level2"]) if fabric and not row["quick"] and row["level1"] == 32 else None
    name = row["kind"] + (" (1/16)" if row["quick"] and fabric else "")
    return "| %s | %d x %d | %s | %s | %s | %s | %s | %s | %s | %.2f | %.1f | %.2f | %.2f | %.2f | %.1f | %.1f | %s |" % (
        name, row["level1"], row["level2"], "{:,}".format(row["spans"]), row["fibers_per_yarn"] or "-",
        row["subdivisions"] or "adaptive", "{:,}".format(row["samples"]), "{:,}".format(row["voxels"]),
        ("%d in %d shards" % (row["batches"], row["shards"])) if row.get("shards", 1) > 1 else "%d" % row["batches"],
        "%.1f" % row["generate_seconds"], row["seconds"], row["samples_per_s"] / 1e6,
        ds.get("emit", 0), ds.get("gather", 0), ds.get("fit", 0), row["peak_device_bytes"] / 2**30,
        row["peak_host_bytes"] / 2**30, ("%.1f (%.2fx)" % (paper, row["seconds"] / paper)) if paper else "-")


HEADER = ("| scene | 1st x 2nd | spans (nodes) | fibers/yarn | subdiv. | samples | voxels | batches | gen s | "
          "voxelize s | Msamples/s | emit s | gather s | fit s | peak dev GiB | peak host GiB | paper s (ours/paper) |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fabric at 1/16 the Table 3 spans (yarns / 4 a side)")
    ap.add_argument("--scenes", "--kinds", nargs="*", default=None, help="flat folded hanging bear ponytail")
    ap.add_argument("--res", nargs="*", type=int, default=None, help="2nd-level sizes V of 32 x V: 32 64 128")
    ap.add_argument("--resolutions", nargs="*", type=int, default=None,
                    help="leaf voxels along the longest axis (instead of --res)")
    ap.add_argument("--voxels-per-block", type=int, default=None, help="with --resolutions (default R / 32)")
    ap.add_argument("--max-host-gb", type=float, default=22.0)
    ap.add_argument("--json", default=os.path.join(HERE, "results", "voxelize_fabric.json"))
    ap.add_argument("--row", default=None, help=argparse.SUPPRESS)  # internal: run one row, print JSON
    a = ap.parse_args(argv)
    if a.row:
        print("ROW " + json.dumps(run_row(json.loads(a.row)), default=float))
        return 0
    kinds = a.scenes or list(SCENES)
    if a.resolutions:
        grid = [(r, a.voxels_per_block or max(2, r // 32)) for r in a.resolutions]
    else:
        grid = [(32 * V, V) for V in (a.res or [32, 64, 128])]
    specs = []
    for k in kinds:
        if k in PAPER_SECONDS:
            for R, V in grid:
                specs.append({"family": "fabric", "kind": k, "resolution": R, "V": V, "subdivisions": 60,
                              "quick": a.quick})
        elif k in HAIR:
            for R, V in [g for g in grid if g[0] <= 2048]:
                for sub in (60, None):
                    specs.append({"family": "hair", "kind": k, "resolution": R, "V": V, "subdivisions": sub,
                                  "quick": a.quick})
        else:
            ap.error("unknown scene %r (known: %s)" % (k, ", ".join(SCENES)))
    rows, skipped = [], []
    print("machine: %d CPU cores (shared with other jobs while measured)" % os.cpu_count())
    print(HEADER)
    for spec in specs:
        if spec["family"] == "fabric":
            from pyvox import procedural as P
            size = P.fabric_size(kind=spec["kind"], subdivisions=spec["subdivisions"],
                                 **_fabric_args(spec["kind"], spec["quick"]))
            spans = size["segments"]
            need = _predict_host_gb(spans, size["samples"])
            if need > a.max_host_gb:
                msg = "%s %d x %d: not run, %s spans need at least %.0f GB of host memory (over --max-host-gb %.0f)" % (
                    spec["kind"], -(-spec["resolution"] // spec["V"]), spec["V"], "{:,}".format(spans), need,
                    a.max_host_gb)
                print("| " + msg + " |")
                skipped.append({"spec": spec, "spans": spans, "predicted_host_gb": need, "reason": msg})
                continue
        p = subprocess.run([sys.executable, os.path.abspath(__file__), "--row", json.dumps(spec)],
                           capture_output=True, text=True)
        line = next((ln for ln in p.stdout.splitlines() if ln.startswith("ROW ")), None)
        if p.returncode or line is None:
            err = (p.stderr.strip().splitlines() or ["exit %d" % p.returncode])[-1]
            print("| %s at %d (V %d) failed: %s |" % (spec["kind"], spec["resolution"], spec["V"], err))
            skipped.append({"spec": spec, "reason": err, "failed": True})
            continue
        row = json.loads(line[4:])
        rows.append(row)
        print(_fmt(row))
        sys.stdout.flush()
    out = {"cpu_count": os.cpu_count(), "command": " ".join(["python", "benchmarks/bench_voxelize_fabric.py"] + (argv or sys.argv[1:])),
           "note": "machine shared with other jobs while measured", "rows": rows, "not_run": skipped}
    if a.json:
        from pyvox.fileio import write_json
        print("wrote %s" % write_json(a.json, out))
    failed = [x for x in skipped if x.get("failed")]
    if failed:  # a row that failed (not one skipped for memory) is the run's failure, for pyvox bench too
        print("%d row(s) failed" % len(failed), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
