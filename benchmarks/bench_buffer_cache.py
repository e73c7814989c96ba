"""The cost and benefit of the idle-buffer cache (pyvox/clmem.py ``BUFFER_CACHE``).

For each scene and resolution: warm runs of ``pyvox.voxelize`` (default and
``conservative=True``) with the cache off (every call allocates fresh device memory, which
a CPU device faults in page by page) and on (a call reuses the buffers the previous one
left), interleaved ``--rounds`` times after an untimed round; best and median seconds of
each, the ratio off / on, the bytes reused and held idle after the call, and whether the
volumes are the same bits.

    python benchmarks/bench_buffer_cache.py                  # 4 scenes at 512
    python benchmarks/bench_buffer_cache.py --resolutions 256 512 --rounds 7

Needs ../shared/data.
"""
import argparse
import hashlib
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from bench_voxelize_mesh import DATA, NO_MAP, SCENES  # noqa: E402


def _digest(v):
    m = hashlib.sha1()
    for f in ("coords", "lobes", "coverage", "occupancy", "count", "material"):
        m.update(np.ascontiguousarray(getattr(v, f)).tobytes())
    return m.hexdigest()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="*", default=["bunny", "dragon", "potted_plant", "helmet"])
    ap.add_argument("--resolutions", nargs="*", type=int, default=[512])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json", default=os.path.join(HERE, "results", "buffer_cache.json"))
    a = ap.parse_args(argv)
    if not os.path.isdir(DATA):
        print("shared data not found at %s" % DATA)
        return 1
    import pyvox
    from pyvox import clmem
    from pyvox.mesh import Mesh
    dev = pyvox.select_device().name.strip()
    print("device: %s" % dev)
    print("scene | res | conservative | off best / median s | on best / median s | off/on (best) | "
          "reused MiB | idle MiB | same bits")
    rows = []
    saved = clmem.BUFFER_CACHE
    try:
        for name in a.scenes:
            mesh = Mesh.load(os.path.join(DATA, SCENES[name]), normal_map=name not in NO_MAP)
            for res in a.resolutions:
                for cons in (False, True):
                    times = {False: [], True: []}
                    digests, reused, idle = {}, 0, 0
                    for r in range(a.rounds + 1):
                        for on in (False, True):
                            clmem.BUFFER_CACHE = on
                            t = time.perf_counter()
                            v = pyvox.voxelize(mesh, resolution=res, conservative=cons, progress=False)
                            t = time.perf_counter() - t
                            digests.setdefault(on, set()).add(_digest(v))
                            if r == 0:
                                continue  # builds kernels, fills the cache
                            times[on].append(t)
                            if on:
                                reused, idle = v.stats["reused_device_bytes"], clmem.cached_bytes()
                    same = len(digests[False] | digests[True]) == 1
                    row = {"scene": name, "resolution": res, "conservative": cons,
                           "off_seconds": times[False], "on_seconds": times[True],
                           "ratio_best": min(times[False]) / min(times[True]),
                           "ratio_median": float(np.median(times[False]) / np.median(times[True])),
                           "reused_bytes": int(reused), "idle_bytes": int(idle),
                           "peak_device_bytes": int(v.stats["peak_device_bytes"]), "same_bits": same}
                    rows.append(row)
                    print(" | ".join(str(x) for x in (
                        name, res, cons, "%.3f / %.3f" % (min(times[False]), np.median(times[False])),
                        "%.3f / %.3f" % (min(times[True]), np.median(times[True])), "%.2f" % row["ratio_best"],
                        "%.0f" % (reused / 2**20), "%.0f" % (idle / 2**20), same)))
                    sys.stdout.flush()
    finally:
        clmem.BUFFER_CACHE = saved
    out = {"device": dev, "cpu_count": os.cpu_count(), "rounds": a.rounds, "rows": rows}
    if a.json:
        from pyvox.fileio import write_json
        print("wrote %s" % write_json(a.json, out))
    return 0 if all(r["same_bits"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
