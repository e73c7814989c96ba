"""Noise floors of `pyvox compare`: LoD 0 at --spp scored against the --gt-spp ground truth.

`compare` renders every level with the ground truth's seed (common random numbers), so the
floor a perfect level would reach there is LoD 0 with that seed: the first --spp of the
ground truth's own samples, correlated with it. An --spp render's Monte Carlo noise is LoD 0
with an independent seed (`pyvox.evaluate.independent_seed`). Each row voxelizes the scene
at --resolution, renders the ground truth and both LoD 0 images with the scene's camera and
light (`pyvox.evaluate.view`), and scores them with FLIP and L1 over the foreground: the
`compare` setup without the LoD builds.

    python benchmarks/bench_noise_floor.py            # the eight evaluation scenes (shared data)
    python benchmarks/bench_noise_floor.py --scenes fabric --resolution 64 --width 48   # quick
"""
import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from bench_fiber_noise import scene_volume  # noqa: E402
DATA = os.environ.get("PYVOX_DATA") or os.path.normpath(os.path.join(HERE, "..", "..", "shared", "data"))
SCENES = ["helmet", "table", "plant", "grass", "fabric-mesh", "scarf", "hair", "fabric"]


def run_scene(name, args):
    import pyvox
    from pyvox import evaluate, metrics, scenes
    t0 = time.perf_counter()
    got = scene_volume(name, args.data, args.resolution, scenes.get_scene(name).voxels_per_block)
    if got is None:
        return None
    sc, vol = got
    cam, rargs = evaluate.view(sc, vol, args.width, args.width, args.seed)
    gt = pyvox.render(vol, cam, spp=args.gt_spp, lod=0, progress=False, **rargs)
    same, other = evaluate.noise_floors(vol, cam, rargs, args.spp, gt, metrics.mask_from_alpha(gt))
    return {"scene": name, "flip_same_seed": same["flip"], "flip_other_seed": other["flip"],
            "l1_same_seed": same["l1"], "l1_other_seed": other["l1"], "seconds": time.perf_counter() - t0}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scenes", nargs="+", default=SCENES)
    p.add_argument("--resolution", type=int, default=256)
    p.add_argument("--width", type=int, default=192)
    p.add_argument("--spp", type=int, default=32)
    p.add_argument("--gt-spp", type=int, default=128)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--data", default=DATA if os.path.isdir(DATA) else None)
    p.add_argument("--json", default=os.path.join(HERE, "results", "noise_floor.json"))
    args = p.parse_args(argv)
    rows = [r for r in (run_scene(name, args) for name in args.scenes) if r is not None]
    print("| scene | FLIP, gt's seed | FLIP, another seed | L1, gt's seed | L1, another seed | L1 ratio |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    for r in rows:
        print("| %s | %.4f | %.4f | %.4f | %.4f | %.2f |" % (
            r["scene"], r["flip_same_seed"], r["flip_other_seed"], r["l1_same_seed"], r["l1_other_seed"],
            r["l1_same_seed"] / r["l1_other_seed"]))
    from pyvox.fileio import write_text
    write_text(args.json, json.dumps({"settings": vars(args), "rows": rows}, indent=2))
    print("wrote %s" % args.json)


if __name__ == "__main__":
    main()
