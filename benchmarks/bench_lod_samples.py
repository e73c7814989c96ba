"""The LoD builder's N (SGGX samples a lobe) against LoD seeds (README, "Choosing settings").

For each scene: voxelize once at --resolution, render the ground truth (LoD 0 at 4 x --spp,
the camera and light of ``pyvox compare``), then for each N and each LoD seed build an
SGGX-H pyramid (K = 3, 3 levels) and render its levels at --spp with the ground truth's
render seed (common random numbers: only the pyramid differs). Prints per scene and level
the FLIP mean over the seeds for each N, its seed-to-seed standard deviation, and the
difference from the largest N; then the build seconds per N, as ratios to the largest N.

    python benchmarks/bench_lod_samples.py                   # five Table 2 meshes, N 32 / 64 / 256, seeds 0-2
    python benchmarks/bench_lod_samples.py --quick           # fabric-mesh at 64, N 16 / 32, seeds 0-1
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


def run(name, res, size, spp, samples, seeds):
    import pyvox
    from pyvox import evaluate, metrics
    from pyvox.scenes import get_scene
    sc = get_scene(name)
    prims = sc.primitives(DATA)
    vol = pyvox.voxelize(prims if len(prims) > 1 else prims[0], resolution=res, progress=False)
    cam, rargs = evaluate.view(sc, vol, size, size, 0, None)
    gt = pyvox.render(vol, cam, spp=4 * spp, lod=0, progress=False, **rargs)
    mask = metrics.mask_from_alpha(gt)
    runs = []
    for n in samples:
        for seed in seeds:
            t0 = time.perf_counter()
            pyr = pyvox.build_lod(vol, levels=3, method="sggxh", max_lobes=3, samples=n, seed=seed, progress=False)
            build = time.perf_counter() - t0
            flip = [metrics.flip(gt, pyvox.render(pyr, cam, spp=spp, lod=k, progress=False, **rargs), mask)
                    for k in (1, 2, 3)]
            runs.append(dict(scene=name, samples=n, seed=seed, build_s=build, flip=flip))
            print("  %s N %d seed %d: build %.2f s, FLIP %s" % (name, n, seed, build, " / ".join("%.4f" % f for f in flip)),
                  flush=True)
    return runs


def summary(runs, samples):
    ref = max(samples)
    rows = []
    for name in dict.fromkeys(r["scene"] for r in runs):
        by = {n: np.array([r["flip"] for r in runs if r["scene"] == name and r["samples"] == n]) for n in samples}
        build = {n: float(np.mean([r["build_s"] for r in runs if r["scene"] == name and r["samples"] == n]))
                 for n in samples}
        for k in range(3):
            rows.append(dict(scene=name, level=k + 1, mean={n: float(by[n][:, k].mean()) for n in samples},
                             sd={n: float(by[n][:, k].std(ddof=1)) if len(by[n]) > 1 else 0.0 for n in samples},
                             build_s=build))
    print("\n| scene | level | " + " | ".join("FLIP N=%d" % n for n in samples) + " | "
          + " | ".join("N=%d - N=%d" % (n, ref) for n in samples if n != ref) + " | seed sd (" + " / ".join(
              str(n) for n in samples) + ") |")
    print("| --- | ---: | " + " | ".join("---:" for _ in samples) + " | "
          + " | ".join("---:" for n in samples if n != ref) + " | --- |")
    for r in rows:
        print("| %s | %d | %s | %s | %s |" % (
            r["scene"], r["level"], " | ".join("%.4f" % r["mean"][n] for n in samples),
            " | ".join("%+.4f" % (r["mean"][n] - r["mean"][ref]) for n in samples if n != ref),
            " / ".join("%.4f" % r["sd"][n] for n in samples)))
    print("\nbuild s, 3 levels, mean over seeds (ratio to N=%d):" % ref)
    for name in dict.fromkeys(r["scene"] for r in rows):
        b = next(r["build_s"] for r in rows if r["scene"] == name)
        print("  %s: %s" % (name, ", ".join("N=%d %.2f (%.2f)" % (n, b[n], b[n] / b[ref]) for n in samples)))
    diffs = {n: [r["mean"][n] - r["mean"][ref] for r in rows] for n in samples if n != ref}
    rms = {n: float(np.sqrt(np.mean([r["sd"][n] ** 2 for r in rows]))) for n in samples}
    for n, d in diffs.items():
        print("N=%d - N=%d over %d cells: mean %+.4f, range %+.4f .. %+.4f" % (n, ref, len(d), np.mean(d), min(d), max(d)))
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
    ap.add_argument("--quick", action="store_true", help="fabric-mesh at 64, 48^2, 4 spp, N 16 / 32, seeds 0-1")
    ap.add_argument("--json", default=os.path.join(HERE, "results", "lod_samples.json"))
    a = ap.parse_args(argv)
    if a.quick:
        a.scenes, a.resolution, a.size, a.spp, a.samples, a.seeds = ["fabric-mesh"], 64, 48, 4, [16, 32], [0, 1]
    if len(set(a.samples)) != len(a.samples) or min(a.samples) < 1:
        raise SystemExit("--samples: distinct positive values")
    runs = []
    for s in a.scenes:
        runs += run(s, a.resolution, a.size, a.spp, a.samples, a.seeds)
    rows, rms = summary(runs, a.samples)
    os.makedirs(os.path.dirname(os.path.abspath(a.json)), exist_ok=True)
    tmp = a.json + ".tmp"
    with open(tmp, "w") as f:
        json.dump(dict(runs=runs, rows=rows, rms_sd=rms, machine=platform.platform(), python=sys.version.split()[0],
                       settings=dict(resolution=a.resolution, size=a.size, spp=a.spp, samples=a.samples,
                                     seeds=a.seeds)), f, indent=1)
    os.replace(tmp, a.json)
    print("wrote %s" % a.json)
    return dict(runs=runs, rows=rows, rms_sd=rms)


if __name__ == "__main__":
    main()
