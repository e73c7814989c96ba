"""Where one voxelization's device time goes: every OpenCL command it enqueues, timed by its
profiling events, summed by kernel (and read / write / fill / copy), with the device's busy
and idle time over the run's span.

    python benchmarks/timeline.py --fabric flat --res 64            # Table 3 flat fabric, 32 x 64
    python benchmarks/timeline.py --fabric flat --res 64 --quarter  # a quarter of its yarns
    python benchmarks/timeline.py --mesh ../shared/data/meshes/stanford-bunny.obj --resolution 512
    python benchmarks/timeline.py --fabric flat --res 64 --gaps 40   # and where the device waits

Commands on the read-back queue overlap the main queue's kernels, so "busy" (the sum of
every command's time) can exceed the span. Prints a table and writes JSON (``--json``).
"""
import argparse
import collections
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


def _hook(events, gate=None):
    """Record every kernel launch and transfer pyopencl enqueues (name, event, bytes) into
    ``events``; with ``gate`` (a one-element list), only while gate[0] is true (an event
    holds its host array, so nothing is kept between recordings)."""
    import pyopencl as cl
    call, copy, fill = cl.Kernel.__call__, cl.enqueue_copy, cl.enqueue_fill_buffer

    def put(item):
        if gate is None or gate[0]:
            events.append(item)

    def kcall(self, *a, **k):
        e = call(self, *a, **k)
        put((self.function_name, e, 0))
        return e

    def ecopy(queue, dest, src, **kw):
        e = copy(queue, dest, src, **kw)
        if isinstance(dest, np.ndarray):
            put(("read", e, dest.nbytes))
        elif isinstance(src, np.ndarray):
            put(("write", e, src.nbytes))
        else:
            put(("copy", e, 0))
        return e

    def efill(*a, **k):
        e = fill(*a, **k)
        put(("fill", e, 0))
        return e

    cl.Kernel.__call__, cl.enqueue_copy, cl.enqueue_fill_buffer = kcall, ecopy, efill


_EVENTS = None
_GATE = [False]  # record() on: the hook keeps events only then
_TRANSFERS = ("read", "write", "fill", "copy")


def _union(iv):
    """The union of intervals [(start, end)] as sorted disjoint intervals."""
    out = []
    for s0, s1 in sorted(iv):
        if out and s0 <= out[-1][1]:
            out[-1][1] = max(out[-1][1], s1)
        else:
            out.append([s0, s1])
    return out


def _intersection(a, b):
    """The length of the intersection of two sorted disjoint interval lists."""
    i = j = 0
    tot = 0
    while i < len(a) and j < len(b):
        lo, hi = max(a[i][0], b[j][0]), min(a[i][1], b[j][1])
        tot += max(0, hi - lo)
        if a[i][1] < b[j][1]:
            i += 1
        else:
            j += 1
    return tot


def record(prims, **vkw):
    """One ``pyvox.voxelize(prims, **vkw)`` with every OpenCL command it enqueues timed:
    a dict of the volume, wall seconds, the device's span (first command's start to the last
    one's end), busy (the sum of the commands' times), covered (their union: the device's
    busy wall time), idle gaps [(seconds after the first command, seconds, the command after
    it)], host-only seconds before the first command and after the last (None where the
    device's profiling clock is not the host's CLOCK_MONOTONIC_RAW, PoCL's), and per
    command totals: seconds, count, bytes."""
    import pyvox
    global _EVENTS
    if _EVENTS is None:
        _EVENTS = []
        _hook(_EVENTS, _GATE)
    events = _EVENTS
    del events[:]
    _GATE[0] = True
    try:
        raw0 = time.clock_gettime_ns(time.CLOCK_MONOTONIC_RAW)
        t = time.perf_counter()
        vol = pyvox.voxelize(prims, progress=False, **vkw)
        wall = time.perf_counter() - t
        raw1 = time.clock_gettime_ns(time.CLOCK_MONOTONIC_RAW)
    finally:
        _GATE[0] = False
        if sys.exc_info()[0] is not None:
            del events[:]
    tot, cnt, nbytes = collections.defaultdict(float), collections.Counter(), collections.Counter()
    spans = []
    for name, e, nb in events:
        try:
            s, en = e.profile.start, e.profile.end
        except Exception:  # markers and commands without profiling
            continue
        tot[name] += (en - s) * 1e-9
        cnt[name] += 1
        nbytes[name] += nb
        spans.append((s, en, name))
    del events[:]
    spans.sort()
    last_end = max(en for _, en, _ in spans) if spans else 0  # not the last-started one's end
    span = (last_end - spans[0][0]) * 1e-9 if spans else 0.0
    busy_iv = _union([(s0, s1) for s0, s1, _ in spans])  # the device's busy wall time
    covered = sum(e1 - e0 for e0, e1 in busy_iv) * 1e-9
    first_name = {}  # the command that starts at each time (spans are sorted: the first one)
    for s0, _, name in spans:
        first_name.setdefault(s0, name)
    # (start of the idle gap after the first command, seconds, the command after it)
    gaps = [((a[1] - spans[0][0]) * 1e-9, (b[0] - a[1]) * 1e-9, first_name[b[0]]) for a, b in zip(busy_iv, busy_iv[1:])]
    # the read-backs (their own queue) against the kernels: the share of the reads' time
    # that ran while some kernel ran
    kern = _union([(s0, s1) for s0, s1, name in spans if name not in _TRANSFERS])
    reads = _union([(s0, s1) for s0, s1, name in spans if name == "read"])
    read_s = sum(e1 - e0 for e0, e1 in reads) * 1e-9
    read_hidden = _intersection(reads, kern) * 1e-9
    before = (spans[0][0] - raw0) * 1e-9 if spans else 0.0
    after = (raw1 - last_end) * 1e-9 if spans else 0.0
    if not (0.0 <= before <= wall and 0.0 <= after <= wall):
        before = after = None  # the device's clock is not the host's
    return {"volume": vol, "wall": wall, "span": span, "busy": sum(tot.values()), "covered": covered, "gaps": gaps,
            "host_only_before": before, "host_only_after": after, "read_seconds": read_s,
            "read_hidden_seconds": read_hidden,
            "commands": [{"command": k, "seconds": tot[k], "count": cnt[k], "bytes": nbytes[k]}
                         for k in sorted(tot, key=lambda k: -tot[k])]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fabric", choices=["flat", "folded", "hanging"], help="a Table 3 fabric")
    ap.add_argument("--res", type=int, default=64, help="2nd-level size V of the fabric's 32 x V (default 64)")
    ap.add_argument("--quarter", action="store_true", help="the fabric with half its yarns a side")
    ap.add_argument("--mesh", help="a mesh file instead")
    ap.add_argument("--resolution", type=int, default=512, help="the mesh's resolution")
    ap.add_argument("--conservative", action="store_true", help="voxelize with conservative=True")
    ap.add_argument("--no-map", action="store_true", help="load the mesh without its normal maps (flat shading)")
    ap.add_argument("--budget", type=float, default=None, metavar="MIB",
                    help="memory_budget in MiB (a small one splits the run into many batches)")
    ap.add_argument("--gaps", type=float, default=None, metavar="MS",
                    help="also list the device's idle gaps longer than MS milliseconds, by the command after each")
    ap.add_argument("--json", default=os.path.join(HERE, "results", "timeline.json"))
    args = ap.parse_args(argv)
    if not args.fabric and not args.mesh:
        ap.error("give --fabric or --mesh")
    import pyvox
    from pyvox import procedural
    if args.fabric:
        kw = dict(procedural.TABLE3[args.fabric])
        if args.quarter:
            kw["n_warp"], kw["n_weft"] = max(1, kw["n_warp"] // 2), max(1, kw["n_weft"] // 2)
        prims = procedural.fabric(args.fabric, **kw)
        vkw = dict(resolution=32 * args.res, voxels_per_block=args.res, subdivisions=60)
        warm = pyvox.Curves(np.array([[0, 0, 0], [1, 0.5, 0.2], [2, 0, 0.1]]), [3], 0.01)
    else:
        prims = warm = pyvox.Mesh.load(args.mesh, normal_map=not args.no_map)
        vkw = dict(resolution=args.resolution)
    if args.conservative:
        vkw["conservative"] = True
    if args.budget is not None:
        vkw["memory_budget"] = int(args.budget * 2**20)
    warm_kw = {k: v for k, v in vkw.items() if k != "memory_budget"}
    pyvox.voxelize(warm, progress=False, **dict(warm_kw, resolution=min(vkw["resolution"], 64),
                                                 voxels_per_block=min(vkw.get("voxels_per_block", 64), 64)))  # builds
    r = record(prims, **vkw)
    vol, wall, span, busy, covered, gaps = r["volume"], r["wall"], r["span"], r["busy"], r["covered"], r["gaps"]
    before, after = r["host_only_before"], r["host_only_after"]
    st = vol.stats
    print("wall %.2f s, %d samples, %d records, %d voxels, %d batches, %.1f M samples/s"
          % (wall, st["samples"], st["records"], st["voxels"], st["batches"], st["samples"] / wall / 1e6))
    print("device span %.2f s, commands %.2f s, some command running %.2f s, idle %.2f s"
          % (span, busy, covered, span - covered))
    print("host seconds:", {k: round(v, 2) for k, v in st["host_seconds"].items()})
    ends = ("%.2f s before the first command, %.2f s after the last" % (before, after) if before is not None
            else "not known (the device's clock is not the host's)")
    print("host only: %s; inside the span the device idles %.2f s (%.1f%% of it)"
          % (ends, span - covered, 100.0 * (span - covered) / span if span else 0.0))
    print("read-backs %.3f s, %.3f s of it (%.0f%%) while a kernel ran" % (
        r["read_seconds"], r["read_hidden_seconds"],
        100.0 * r["read_hidden_seconds"] / r["read_seconds"] if r["read_seconds"] else 0.0))
    if args.gaps is not None:
        long_gaps = [g for g in gaps if g[1] * 1e3 > args.gaps]
        print("idle gaps over %g ms: %d, %.2f s in all" % (args.gaps, len(long_gaps), sum(g[1] for g in long_gaps)))
        for at, sec, name in long_gaps:
            print("  +%.2f s: idle %.3f s before %s" % (at, sec, name))
    print("| command | seconds | count | GB |")
    print("|---|---|---|---|")
    rows = r["commands"]
    for c in rows:
        print("| %s | %.3f | %d | %s |" % (c["command"], c["seconds"], c["count"], "%.2f" % (c["bytes"] / 1e9) if c["bytes"] else ""))
    from pyvox.fileio import write_json
    write_json(args.json, {"args": vars(args), "wall": wall, "span": span, "busy": busy, "covered": covered,
                           "host_only_before": before, "host_only_after": after,
                           "read_seconds": r["read_seconds"], "read_hidden_seconds": r["read_hidden_seconds"],
                           "gaps": gaps, "commands": rows,
                           "stats": {k: st[k] for k in ("samples", "records", "voxels", "batches", "host_seconds",
                                                       "passes")}})
    return 0


if __name__ == "__main__":
    sys.exit(main())
