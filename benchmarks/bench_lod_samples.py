"""The LoD builder's N (SGGX samples a lobe) against LoD seeds, and the sampling-free
``closed`` distance beside them (README, "Choosing settings").

For each scene: voxelize once at --resolution as ``pyvox compare`` does (the scene's block
size), render the ground truth (LoD 0 at 4 x --spp, compare's camera and light), then for
each N and each LoD seed build an SGGX-H pyramid (K = 3, 3 levels, histogram distance) and
render its levels at --spp with the ground truth's render seed (common random numbers: only
the pyramid differs); with --closed, also the closed distance's pyramid (no samples, so one
seed). Prints per scene and level the FLIP mean over the seeds for each N, its
seed-to-seed standard deviation, the difference from the largest N, and the closed
distance's FLIP; then the build seconds, as ratios to the largest N.

    python benchmarks/bench_lod_samples.py --closed          # five Table 2 meshes, N 32 / 64 / 256, seeds 0-2
    python benchmarks/bench_lod_samples.py --quick           # fabric-mesh at 64, N 16 / 32, seeds 0-1, closed
"""
import argparse
import json
import os
import platform
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
DATA = os.environ.get("PYVOX_DATA") or os.path.normpath(os.path.join(HERE, "..", "..", "shared", "data"))


def run(name, res, size, spp, samples, seeds, closed=False):
    import pyvox
    from pyvox import evaluate, metrics
    sc, vol = evaluate.scene_volume(name, res, DATA)  # as compare
    cam, rargs = evaluate.view(sc, vol, size, size, 0, None)
    gt = pyvox.render(vol, cam, spp=4 * spp, lod=0, progress=False, **rargs)
    mask = metrics.mask_from_alpha(gt)
    runs = []
    configs = [("histogram", n, seed) for n in samples for seed in seeds] + ([("closed", 0, 0)] if closed else [])
    for distance, n, seed in configs:
        t0 = time.perf_counter()
        pyr = pyvox.build_lod(vol, levels=3, method="sggxh", max_lobes=3, samples=max(n, 1), seed=seed,
                              distance=distance, progress=False)
        build = time.perf_counter() - t0
        flip = [metrics.flip(gt, pyvox.render(pyr, cam, spp=spp, lod=k, progress=False, **rargs), mask)
                for k in (1, 2, 3)]
        runs.append(dict(scene=name, distance=distance, samples=n, seed=seed, build_s=build, flip=flip))
        print("  %s %s N %d seed %d: build %.2f s, FLIP %s" % (name, distance, n, seed, build,
                                                            " / ".join("%.4f" % f for f in flip)), flush=True)
    return runs


def summary(runs, samples):
    ref = max(samples)
    closed = any(r["distance"] == "closed" for r in runs)
    rows = []
    for name in dict.fromkeys(r["scene"] for r in runs):
        mine = [r for r in runs if r["scene"] == name]
        by = {n: np.array([r["flip"] for r in mine if r["distance"] == "histogram" and r["samples"] == n]) for n in samples}
        build = {n: float(np.mean([r["build_s"] for r in mine if r["distance"] == "histogram" and r["samples"] == n]))
                 for n in samples}
        cl = next((r for r in mine if r["distance"] == "closed"), None)
        if cl:
            build["closed"] = cl["build_s"]
        for k in range(3):
            rows.append(dict(scene=name, level=k + 1, mean={n: float(by[n][:, k].mean()) for n in samples},
                             sd={n: float(by[n][:, k].std(ddof=1)) if len(by[n]) > 1 else 0.0 for n in samples},
                             closed=cl["flip"][k] if cl else None, build_s=build))
    others = [n for n in samples if n != ref]
    print("\n| scene | level | " + " | ".join("FLIP N=%d" % n for n in samples) + " | "
          + "".join("N=%d - N=%d | " % (n, ref) for n in others) + "seed sd (" + " / ".join(
              str(n) for n in samples) + ") |" + (" closed | closed - N=%d |" % ref if closed else ""))
    print("| --- | ---: | " + " | ".join("---:" for _ in samples) + " | "
          + "".join("---: | " for _ in others) + "--- |" + (" ---: | ---: |" if closed else ""))
    for r in rows:
        print("| %s | %d | %s | %s%s |%s" % (
            r["scene"], r["level"], " | ".join("%.4f" % r["mean"][n] for n in samples),
            "".join("%+.4f | " % (r["mean"][n] - r["mean"][ref]) for n in others),
            " / ".join("%.4f" % r["sd"][n] for n in samples),
            " %.4f | %+.4f |" % (r["closed"], r["closed"] - r["mean"][ref]) if closed else ""))
    print("\nbuild s, 3 levels, mean over seeds (ratio to N=%d):" % ref)
    for name in dict.fromkeys(r["scene"] for r in rows):
        b = next(r["build_s"] for r in rows if r["scene"] == name)
        print("  %s: %s" % (name, ", ".join("%s %.2f (%.2f)" % ("N=%d" % n if n != "closed" else n, b[n], b[n] / b[ref])
                                          for n in list(samples) + (["closed"] if closed else []))))
    diffs = {n: [r["mean"][n] - r["mean"][ref] for r in rows] for n in samples if n != ref}
    if closed:
        diffs["closed"] = [r["closed"] - r["mean"][ref] for r in rows]
    rms = {n: float(np.sqrt(np.mean([r["sd"][n] ** 2 for r in rows]))) for n in samples}
    for n, d in diffs.items():
        print("%s - N=%d over %d cells: mean %+.4f, range %+.4f .. %+.4f, lower in %d" % (
            "N=%d" % n if n != "closed" else n, ref, len(d), np.mean(d), min(d), max(d), sum(x < 0 for x in d)))
    print("rms seed sd: " + ", ".join("N=%d %.4f" % (n, rms[n]) for n in samples))
    return rows, rms


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="+", default=["helmet", "table", "plant", "grass", "fabric-mesh"])
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--size", type=int, default=192)
    ap.add_argument("--spp", type=int, default=32)
    ap.add_argument("--samples", nargs="+", type=int, default=[32, 64, 256])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--closed", action="store_true", help="also the closed distance (no samples, one seed)")
    ap.add_argument("--quick", action="store_true", help="fabric-mesh at 64, 48^2, 4 spp, N 16 / 32, seeds 0-1, closed")
    ap.add_argument("--json", default=os.path.join(HERE, "results", "lod_samples.json"))
    a = ap.parse_args(argv)
    if a.quick:
        a.scenes, a.resolution, a.size, a.spp, a.samples, a.seeds = ["fabric-mesh"], 64, 48, 4, [16, 32], [0, 1]
        a.closed = True
    if len(set(a.samples)) != len(a.samples) or min(a.samples) < 1:
        raise SystemExit("--samples: distinct positive values")
    runs = []
    for s in a.scenes:
        runs += run(s, a.resolution, a.size, a.spp, a.samples, a.seeds, a.closed)
    rows, rms = summary(runs, a.samples)
    os.makedirs(os.path.dirname(os.path.abspath(a.json)), exist_ok=True)
    tmp = a.json + ".tmp"
    with open(tmp, "w") as f:
        json.dump(dict(runs=runs, rows=rows, rms_sd=rms, machine=platform.platform(), python=sys.version.split()[0],
                       settings=dict(resolution=a.resolution, size=a.size, spp=a.spp, samples=a.samples,
                                     seeds=a.seeds, closed=a.closed)), f, indent=1)
    os.replace(tmp, a.json)
    print("wrote %s" % a.json)
    return dict(runs=runs, rows=rows, rms_sd=rms)


if __name__ == "__main__":
    main()
