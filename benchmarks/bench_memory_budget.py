"""Does a voxelization keep its ``memory_budget``? Peak device memory against the budget.

For each scene and sampling rate: the default run's peak device bytes and batches, then
runs under fractions of that peak (each a fresh budget; a budget a block cannot fit is
refused up front, naming the least that fits, and reported as such): peak / budget (at
most 1 when the plan holds), batches, and whether the volume is the default run's, bit
for bit. Scenes: a procedural flat fabric (8 x 8 yarns of curves) and the icosphere(4)
the mesh tests use; ``--mesh PATH`` adds a mesh file.

    python benchmarks/bench_memory_budget.py                      # table, JSON
    python benchmarks/bench_memory_budget.py --rates 0.1 1 --fractions 0.5

Deterministic in what it counts (peaks are the bytes the pipeline asks for), so any
machine with the same device memory gives the same table.
"""
import argparse
import hashlib
import json
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


def _hash(v):
    h = hashlib.sha1()
    for f in ("coords", "count", "sggx", "coverage", "occupancy", "material"):
        h.update(np.ascontiguousarray(getattr(v, f)).tobytes())
    return h.hexdigest()[:12]


def _scenes(args):
    import trimesh
    import pyvox
    out = [("fabric 8x8", lambda: pyvox.procedural.fabric("flat", n_warp=8, n_weft=8))]
    t = trimesh.creation.icosphere(4)
    out.append(("icosphere(4)", lambda: pyvox.Mesh(t.vertices, t.faces)))
    for p in args.mesh or []:
        out.append((os.path.basename(p), lambda p=p: pyvox.Mesh.load(p)))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rates", type=float, nargs="+", default=[0.1, 0.25, 0.5])
    ap.add_argument("--resolutions", type=int, nargs="+", default=[256, 512])
    ap.add_argument("--fractions", type=float, nargs="+", default=[0.5, 0.25, 0.12])
    ap.add_argument("--mesh", nargs="*", help="mesh files to add")
    ap.add_argument("--conservative", action="store_true", help="meshes with conservative=True")
    ap.add_argument("--json", default=os.path.join(HERE, "results", "memory_budget.json"))
    a = ap.parse_args(argv)
    import pyvox
    rows = []
    print("scene | res | rate | default peak MiB | batches | budget MiB | peak MiB | peak/budget | batches | same bits")
    print("|".join(["---"] * 10))
    for name, make in _scenes(a):
        prims = make()
        cons = a.conservative and isinstance(prims, pyvox.Mesh)
        for res in a.resolutions:
            for rate in a.rates:
                kw = dict(resolution=res, sampling_rate=rate, conservative=cons, progress=False)
                w = pyvox.voxelize(prims, **kw)
                peak0, h0 = w.stats["peak_device_bytes"], _hash(w)
                for frac in a.fractions:
                    budget = int(peak0 * frac)
                    row = {"scene": name, "resolution": res, "rate": rate, "conservative": cons,
                           "default_peak": peak0, "default_batches": w.stats["batches"], "budget": budget}
                    try:
                        v = pyvox.voxelize(prims, memory_budget=budget, **kw)
                    except ValueError as exc:
                        row["refused"] = str(exc)
                        print("%s | %d | %g | %.1f | %d | %.1f | refused: %s" % (
                            name, res, rate, peak0 / 2**20, w.stats["batches"], budget / 2**20, str(exc)[:60]))
                    else:
                        row.update(peak=v.stats["peak_device_bytes"], batches=v.stats["batches"], same=_hash(v) == h0)
                        print("%s | %d | %g | %.1f | %d | %.1f | %.1f | %.2f | %d | %s" % (
                            name, res, rate, peak0 / 2**20, w.stats["batches"], budget / 2**20, row["peak"] / 2**20,
                            row["peak"] / budget, row["batches"], "yes" if row["same"] else "NO"))
                    rows.append(row)
                    sys.stdout.flush()
    kept = [r for r in rows if "peak" in r]
    worst = max((r["peak"] / r["budget"] for r in kept), default=0.0)
    print("runs %d, refused %d, worst peak/budget %.3f, all the default's bits: %s" % (
        len(kept), len(rows) - len(kept), worst, all(r["same"] for r in kept)))
    os.makedirs(os.path.dirname(os.path.abspath(a.json)), exist_ok=True)
    tmp = a.json + ".tmp"
    with open(tmp, "w") as fh:
        json.dump({"rows": rows, "worst_peak_over_budget": worst}, fh, indent=1)
    os.replace(tmp, a.json)
    print("wrote %s" % a.json)
    return 0 if worst <= 1.0 else 1


if __name__ == "__main__":
    sys.exit(main())
