"""What the host's waits on its own uploads cost: ``clmem.HOLD_COPIES`` on (the pool keeps
each upload's event until the copy is done, the host goes on) against off (the event is
dropped at once, and pyopencl's NannyEvent waits, when deleted, for the copy and so for
every command queued ahead of it: every "non-blocking" upload was a wait for the device,
the behaviour before session 29), interleaved, best of ``--rounds`` each.

Per row: batches, wall seconds, the device's busy share of the wall
(``stats["device_busy_fraction"]``: the summed kernel times over the wall) and the idle
seconds (the wall less the kernel time: what the device waited for) for each, and the ratio
of the walls. No timeline hook here: ``timeline.record`` keeps every event, which
hides the waits (benchmarks/bench_overlap.py measured the pipeline with the copies held).

    python benchmarks/bench_upload_wait.py                       # the mesh scenes at 512
    python benchmarks/bench_upload_wait.py --fabric 32           # and the Table 3 flat fabric at 32 x 32

Prints a table and writes JSON. Needs ../shared/data for the meshes.
"""
import argparse
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import bench_voxelize_mesh as BM  # noqa: E402

#: (scene, memory budget in MiB; 0: the default) rows of the mesh part
ROWS = [("bunny", 0), ("bunny", 400), ("bunny", 120), ("dragon", 0), ("dragon", 120), ("helmet", 0),
        ("helmet", 400), ("potted_plant", 0), ("potted_plant", 400)]


def interleaved(run, rounds):
    """``run()`` (a volume) with HOLD_COPIES True and False, alternating which goes first;
    returns {True: [(wall, busy, batches)], False: [...]}."""
    from pyvox import clmem
    out = {True: [], False: []}
    saved = clmem.HOLD_COPIES
    try:
        for r in range(rounds):
            for hold in ((True, False) if r % 2 == 0 else (False, True)):
                clmem.HOLD_COPIES = hold
                t = time.perf_counter()
                v = run()
                out[hold].append((time.perf_counter() - t, float(v.stats["device_busy_fraction"]),
                                  int(v.stats["batches"])))
    finally:
        clmem.HOLD_COPIES = saved
    return out


def summary(name, budget, res, runs):
    best = {h: min(runs[h]) for h in runs}
    return {"scene": name, "budget_mib": budget or None, "resolution": res, "batches": best[True][2],
            "held_wall": best[True][0], "held_busy": best[True][1], "dropped_wall": best[False][0],
            "dropped_busy": best[False][1], "dropped_over_held": best[False][0] / best[True][0],
            # the wall less the kernels' time: what the device waited for (host work, queue latency)
            "held_idle": best[True][0] * (1.0 - best[True][1]), "dropped_idle": best[False][0] * (1.0 - best[False][1]),
            "held_walls": [x[0] for x in runs[True]], "dropped_walls": [x[0] for x in runs[False]]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolution", type=int, default=512)
    ap.add_argument("--scenes", nargs="*", default=None, choices=sorted(BM.SCENES),
                    help="mesh scenes (default: the rows of ROWS; a scene outside them runs at the default budget)")
    ap.add_argument("--fabric", nargs="*", type=int, default=[],
                    help="also the Table 3 flat fabric at 32 x V for each V given (7-30 s a run)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", default=os.path.join(HERE, "results", "upload_wait.json"))
    a = ap.parse_args(argv)
    if a.rounds < 1:
        ap.error("--rounds must be at least 1")
    import pyvox
    rows = [r for r in ROWS if a.scenes is None or r[0] in a.scenes]
    rows += [(sc, 0) for sc in (a.scenes or ()) if sc not in {r[0] for r in ROWS}]  # others: the default budget
    if rows and not os.path.isdir(BM.DATA):
        print("shared data not found at %s" % BM.DATA)
        return 1
    head = ("scene", "res", "budget MiB", "batches", "held: wall s (busy, idle s)", "dropped: wall s (busy, idle s)",
            "dropped / held")
    print("device: %s" % pyvox.select_device().name.strip())
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    out = []

    def show(q):
        out.append(q)
        print("| %s | %s | %s | %d | %.2f (%.3f, %.3f) | %.2f (%.3f, %.3f) | %.2f |" % (
            q["scene"], q["resolution"], "%g" % q["budget_mib"] if q["budget_mib"] else "default", q["batches"],
            q["held_wall"], q["held_busy"], q["held_idle"], q["dropped_wall"], q["dropped_busy"], q["dropped_idle"],
            q["dropped_over_held"]))
        sys.stdout.flush()

    meshes = {}
    for scene, budget in rows:
        if scene not in meshes:
            meshes[scene] = pyvox.Mesh.load(os.path.join(BM.DATA, BM.SCENES[scene]), normal_map=scene not in BM.NO_MAP)
        kw = dict(resolution=a.resolution, progress=False, memory_budget=int(budget * 2**20) if budget else None)
        pyvox.voxelize(meshes[scene], **kw)  # builds the kernels, the mesh's frames, the buffer cache
        show(summary(scene, budget, a.resolution, interleaved(lambda: pyvox.voxelize(meshes[scene], **kw), a.rounds)))
    if a.fabric:
        from pyvox import procedural as P
        prims = P.fabric("flat", **P.TABLE3["flat"])
        for V in a.fabric:
            kw = dict(resolution=32 * V, voxels_per_block=V, subdivisions=P.TABLE3_SUBDIVISIONS, progress=False)
            pyvox.voxelize(prims, **kw)
            show(summary("flat fabric 32 x %d" % V, 0, 32 * V, interleaved(lambda: pyvox.voxelize(prims, **kw), a.rounds)))
    if a.json:
        from pyvox.fileio import write_json
        print("wrote %s" % write_json(a.json, {"device": pyvox.select_device().name.strip(),
                                               "cpu_count": os.cpu_count(), "rounds": a.rounds, "rows": out}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
