"""The memory plan's mask slots for normal-mapped meshes: the flat rule against ``n / 6``.

A record of more than one sample gets a 64-byte L3 mask; the batches' memory plan reserves
mask slots from :meth:`MeshNodes._mask_estimates` (1.5x each triangle's term). A normal map
used to get ``n / 6`` a triangle of n samples (records that followed the texels, before the
orientation lists); with the lists a record is a voxel's samples of one triangle in a chunk,
as on flat shading, so the flat rule applies. For each scene, resolution and budget, both
rules side by side in one process (interleaved, best of ``--rounds`` walls): masks made,
mask slots planned (and the ratio), batches, peak device MiB, seconds, and whether the two
volumes are the same bits (the plan moves batches, never the volume).

    python benchmarks/bench_mask_plan.py                       # table, JSON
    python benchmarks/bench_mask_plan.py --res 256 512 --budgets 0 400

Needs ../shared/data (the helmet and the potted plant, with their maps).
"""
import argparse
import hashlib
import importlib
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
DATA = os.environ.get("PYVOX_DATA") or os.path.normpath(os.path.join(HERE, "..", "..", "shared", "data"))
SCENES = {"helmet": "helmet/DamagedHelmet.glb", "potted_plant": "plants/polyhaven_potted_plant_01.glb"}


def _hash(v):
    h = hashlib.sha1()
    for f in ("coords", "count", "sggx", "coverage", "occupancy", "material"):
        h.update(np.ascontiguousarray(getattr(v, f)).tobytes())
    return h.hexdigest()[:12]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", nargs="+", default=list(SCENES), choices=list(SCENES))
    ap.add_argument("--res", nargs="+", type=int, default=[256, 512, 1024])
    ap.add_argument("--budgets", nargs="+", type=float, default=[0, 400],
                    help="memory budgets in MiB (0: the default)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--json", default=os.path.join(HERE, "results", "mask_plan.json"))
    args = ap.parse_args(argv)
    if args.rounds < 1:
        ap.error("--rounds must be at least 1")
    for s in args.scenes:
        if not os.path.exists(os.path.join(DATA, SCENES[s])):
            raise SystemExit("needs %s (the shared data folder; PYVOX_DATA names another)" % os.path.join(DATA, SCENES[s]))
    import pyvox
    V = importlib.import_module("pyvox.voxelize")
    flat_terms = V.MeshNodes._mask_estimates

    def old_terms(self, ids):  # the rule before: n / 6 a triangle wherever there is a map
        return self.tri_n[ids].astype(np.int64) / 6.0 if self.has_map else flat_terms(self, ids)

    planned = {}
    init = V._MemoryPlan.__init__

    def spy(self, *a, **k):
        init(self, *a, **k)
        planned["masks"] = int(self.masks.sum())

    V._MemoryPlan.__init__ = spy
    rules = {"n/6": old_terms, "flat": flat_terms}  # mask_estimate sums these terms
    rows = []
    print("| scene | res | budget MiB | masks made | planned n/6 (x made) | planned flat (x made) | batches n/6 / flat "
          "| peak MiB n/6 / flat | s n/6 / flat | same bits |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    try:
        for s in args.scenes:
            mesh = pyvox.Mesh.load(os.path.join(DATA, SCENES[s]))
            for res in args.res:
                for bud in args.budgets:
                    kw = dict(resolution=res, progress=False, memory_budget=int(bud * 2**20) if bud else None)
                    out = {r: {"walls": []} for r in rules}
                    for rnd in range(args.rounds + 1):  # round 0 builds the kernels, untimed
                        for r in (list(rules) if rnd % 2 == 0 else list(rules)[::-1]):
                            V.MeshNodes._mask_estimates = rules[r]
                            t = time.perf_counter()
                            try:
                                v = pyvox.voxelize(mesh, **kw)
                            except ValueError as exc:  # a budget too small for the dearest block
                                out[r]["refused"] = str(exc).split(";")[0]
                                continue
                            dt = time.perf_counter() - t
                            if rnd:
                                out[r]["walls"].append(dt)
                            out[r].update(batches=v.stats["batches"], peak_mib=v.stats["peak_device_bytes"] / 2**20,
                                          masks=v.stats["masks"], mask_overflow=v.stats["mask_overflow"],
                                          planned=planned["masks"], hash=_hash(v))
                    a, b = out["n/6"], out["flat"]
                    if "hash" not in a or "hash" not in b:
                        print("| %s | %d | %s | refused: %s |" % (s, res, bud or "default", a.get("refused") or b.get("refused")))
                        rows.append({"scene": s, "res": res, "budget_mib": bud, "rules": out})
                        continue
                    row = {"scene": s, "res": res, "budget_mib": bud, "rules": out, "same_bits": a["hash"] == b["hash"]}
                    rows.append(row)
                    print("| %s | %d | %s | %s | %s (%.1f) | %s (%.1f) | %d / %d | %.0f / %.0f | %.2f / %.2f | %s |" % (
                        s, res, "%.0f" % bud if bud else "default", format(b["masks"], ","), format(a["planned"], ","),
                        a["planned"] / b["masks"], format(b["planned"], ","), b["planned"] / b["masks"], a["batches"],
                        b["batches"], a["peak_mib"], b["peak_mib"], min(a["walls"]), min(b["walls"]),
                        "yes" if row["same_bits"] else "NO"), flush=True)
    finally:
        V.MeshNodes._mask_estimates = flat_terms
        V._MemoryPlan.__init__ = init
    from pyvox.fileio import write_json
    print("wrote %s" % write_json(args.json, {"device": pyvox.select_device().name.strip(), "rows": rows}))
    return 0 if all(r.get("same_bits", True) for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
