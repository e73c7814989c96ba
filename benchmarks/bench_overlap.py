"""How far the host's work hides behind the device's: the mesh pipeline's batches, timed by
every OpenCL command's profiling events (``timeline.record``), at the default memory budget
(few batches) and under small ones (many).

For each run: the batches, wall seconds, the device's span (first command's start to the last
one's end), the time inside the span when no command ran (``idle``: the host's work between
and inside batches that the device waited for, or the queue's own latency), the longest such
gap, the host-only time before the first command (scene assembly, block plan) and after the
last (the final merge of the batches and the volume), and the read-backs' seconds with the
share that ran while a kernel ran (they have a queue of their own; on a CPU device with
zero-copy buffers they are nearly nothing).

    python benchmarks/bench_overlap.py                    # bunny, dragon, helmet, potted plant at 512
    python benchmarks/bench_overlap.py --scenes bunny --resolutions 512 1024 --budgets 0 400 120

Prints a table and writes JSON. Needs ../shared/data.
"""
import argparse
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import bench_voxelize_mesh as BM  # noqa: E402
import timeline  # noqa: E402


def measure(mesh, res, budget_mib, conservative, rounds):
    """The best-of-``rounds`` (by wall) timeline record of one configuration, and its budget."""
    kw = dict(resolution=res, conservative=conservative)
    if budget_mib:
        kw["memory_budget"] = int(budget_mib * 2**20)
    best = None
    for _ in range(rounds):
        r = timeline.record(mesh, **kw)
        if best is None or r["wall"] < best["wall"]:
            best = r
    return best


def _s(x):
    """Seconds as %.2f, or '-' where not known (None: the device's clock is not the host's)."""
    return "-" if x is None else "%.2f" % x


def row_of(scene, res, budget_mib, r):
    st = r["volume"].stats
    idle = r["span"] - r["covered"]
    longest = max((g[1] for g in r["gaps"]), default=0.0)
    return {"scene": scene, "resolution": res, "budget_mib": budget_mib or None, "batches": int(st["batches"]),
            "wall": r["wall"], "span": r["span"], "idle": idle, "idle_fraction": idle / r["span"] if r["span"] else 0.0,
            "longest_gap": longest, "host_only_before": r["host_only_before"], "host_only_after": r["host_only_after"],
            "read_seconds": r["read_seconds"], "read_hidden_seconds": r["read_hidden_seconds"],
            "host_seconds": dict(st["host_seconds"]), "device_busy_fraction": float(st["device_busy_fraction"])}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="*", default=["bunny", "dragon", "helmet", "potted_plant"],
                    choices=sorted(BM.SCENES))
    ap.add_argument("--resolutions", nargs="*", type=int, default=[512])
    ap.add_argument("--budgets", nargs="*", type=float, default=[0, 400, 120],
                    help="memory budgets in MiB (0: the default)")
    ap.add_argument("--conservative", action="store_true", help="conservative=True runs")
    ap.add_argument("--rounds", type=int, default=2,
                    help="runs of each (best wall kept); one untimed run a scene and resolution builds the kernels")
    ap.add_argument("--json", default=os.path.join(HERE, "results", "overlap.json"))
    a = ap.parse_args(argv)
    if a.rounds < 1:
        ap.error("--rounds must be at least 1")
    if not os.path.isdir(BM.DATA):
        print("shared data not found at %s" % BM.DATA)
        return 1
    import pyvox
    dev = pyvox.select_device().name.strip()
    head = ("scene", "res", "budget MiB", "batches", "wall s", "span s", "idle s (% of span)", "longest gap ms",
            "host only before / after s", "read-backs s (hidden)")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    rows = []
    for scene in a.scenes:
        path = os.path.join(BM.DATA, BM.SCENES[scene])
        mesh = pyvox.Mesh.load(path, normal_map=scene not in BM.NO_MAP)
        for res in a.resolutions:
            pyvox.voxelize(mesh, resolution=res, conservative=a.conservative, progress=False)  # builds, frames
            for budget in a.budgets:
                try:
                    r = measure(mesh, res, budget, a.conservative, a.rounds)
                except ValueError as e:  # a budget the scene cannot keep to: the error says what it needs
                    print("| %s | %d | %g | refused: %s |" % (scene, res, budget, str(e).split(";")[0][:80]))
                    continue
                q = row_of(scene, res, budget, r)
                rows.append(q)
                print("| %s | %d | %s | %d | %.2f | %.2f | %.3f (%.1f%%) | %.0f | %s / %s | %.3f (%.0f%%) |" % (
                    scene, res, "%g" % budget if budget else "default", q["batches"], q["wall"], q["span"], q["idle"],
                    100 * q["idle_fraction"], 1e3 * q["longest_gap"], _s(q["host_only_before"]), _s(q["host_only_after"]),
                    q["read_seconds"], 100 * q["read_hidden_seconds"] / q["read_seconds"] if q["read_seconds"] else 0))
                sys.stdout.flush()
    if a.json:
        from pyvox.fileio import write_json
        print("wrote %s" % write_json(a.json, {"device": dev, "cpu_count": os.cpu_count(),
                                               "conservative": a.conservative, "rows": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
