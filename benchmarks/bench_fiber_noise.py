"""Noise of the fiber phase under a small sun: smooth fiber, rough fiber without and with MIS.

The evaluation light (pyvox.scenes.STUDIO: a dim environment 0.3 plus a sun of irradiance
3 and 3 degrees radius) puts most of the light in a 0.0086 sr disc. The smooth fiber phase
(fiber_roughness 0) is a delta on the cone wo . t = -wi . t, so only phase sampling can
reach the sun; the rough fiber (default 0.25) has a closed-form value and is light-sampled
with MIS. Each row voxelizes the scene at --resolution, renders LoD 0 at 192x192 with the
scene's camera and light at --gt-spp (seed 0) and at --spp (seed 1, independent), and
scores the second against the first with FLIP and L1 over the foreground: the noise an
--spp image carries. "rough, phase only" renders the same model as "rough, MIS", so their
ratio is the gain of light sampling alone; "smooth" is the previous model.

    python benchmarks/bench_fiber_noise.py                  # scarf, hair (shared data), fabric
    python benchmarks/bench_fiber_noise.py --scenes fabric --resolution 64 --width 48   # quick
"""
import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
DATA = os.environ.get("PYVOX_DATA") or os.path.normpath(os.path.join(HERE, "..", "..", "shared", "data"))
VARIANTS = (("smooth", 0.0, True), ("rough, phase only", 0.25, False), ("rough, MIS", 0.25, True))


def scene_volume(name, data, resolution, voxels_per_block):
    """(scene, its volume at ``resolution``), or None (said on stderr) where its data is missing."""
    import pyvox
    from pyvox import scenes
    sc = scenes.get_scene(name)
    try:
        prims = sc.primitives(data)
    except ValueError as exc:  # shared data missing
        print("skip %s: %s" % (name, exc), file=sys.stderr)
        return None
    return sc, pyvox.voxelize(prims if len(prims) > 1 else prims[0], resolution=resolution,
                              voxels_per_block=min(voxels_per_block, resolution), progress=False)


def run_scene(name, args):
    import pyvox
    from pyvox import evaluate, metrics
    got = scene_volume(name, args.data, args.resolution, 32)
    if got is None:
        return []
    sc, vol = got
    cam, rargs = evaluate.view(sc, vol, args.width)
    rargs.pop("seed")
    rows = []
    for label, beta, mis in VARIANTS:
        t0 = time.perf_counter()
        gt = pyvox.render(vol, cam, spp=args.gt_spp, lod=0, seed=0, progress=False, fiber_roughness=beta, mis=mis,
                          **rargs)
        t_gt = time.perf_counter() - t0
        img = pyvox.render(vol, cam, spp=args.spp, lod=0, seed=1, progress=False, fiber_roughness=beta, mis=mis,
                           **rargs)
        mask = metrics.mask_from_alpha(gt)
        rows.append({"scene": name, "variant": label, "fiber_roughness": beta, "mis": mis,
                     "flip": metrics.flip(gt, img, mask), "l1": metrics.l1(gt, img, mask),
                     "gt_seconds": t_gt, "foreground": float(gt[..., 3][mask].mean()) if mask.any() else 0.0})
    base = next(r for r in rows if r["variant"] == "rough, phase only")
    for r in rows:
        r["l1_vs_phase_only"] = r["l1"] / base["l1"]
        r["seconds_vs_phase_only"] = r["gt_seconds"] / base["gt_seconds"]
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scenes", nargs="+", default=["scarf", "hair", "fabric"])
    p.add_argument("--resolution", type=int, default=256)
    p.add_argument("--width", type=int, default=192)
    p.add_argument("--spp", type=int, default=32)
    p.add_argument("--gt-spp", type=int, default=128)
    p.add_argument("--data", default=DATA if os.path.isdir(DATA) else None)
    p.add_argument("--json", default=os.path.join(HERE, "results", "fiber_noise.json"))
    args = p.parse_args(argv)
    rows = []
    for name in args.scenes:
        rows += run_scene(name, args)
    head = ("| scene | phase | FLIP %d vs %d spp | L1 | L1 / phase-only | %d-spp seconds | seconds / phase-only |"
            % (args.spp, args.gt_spp, args.gt_spp))
    print(head)
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: |")
    for r in rows:
        print("| %s | %s | %.4f | %.4f | %.2f | %.1f | %.2f |" % (
            r["scene"], r["variant"], r["flip"], r["l1"], r["l1_vs_phase_only"], r["gt_seconds"],
            r["seconds_vs_phase_only"]))
    from pyvox.fileio import write_text
    write_text(args.json, json.dumps({"settings": vars(args), "rows": rows}, indent=2))
    print("wrote %s" % args.json)


if __name__ == "__main__":
    main()
