"""One lobe a voxel in place of an SGGX-H level's mixture (what ``pyvox.export.mitsuba``
writes to ``S.vol``, where a phase reads one lobe): the closed-form fit of the mixture
(``pyvox.export.single_lobes``, ``sggx.refit_exact``) against the weighted average of the
matrices that the export wrote before, rendered by pyvox beside the mixture itself.

For each scene: voxelize as ``pyvox compare`` does, render the ground truth (LoD 0 at
4 x --spp), build the default SGGX-H pyramid (K = 3), and render each level three ways
with one render seed (common random numbers: only the lobes differ): the mixture, the
average, the refit. Prints FLIP against the mixture's own image (how far a one-lobe
export is from what pyvox renders) and against the ground truth, and writes JSON.

    python benchmarks/bench_export_lobe.py                      # helmet, table, hair, scarf at 256
    python benchmarks/bench_export_lobe.py --quick              # fabric-mesh at 64
"""
import argparse
import json
import os
import platform
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
DATA = os.environ.get("PYVOX_DATA") or os.path.normpath(os.path.join(HERE, "..", "..", "shared", "data"))


def one_lobe_pyramid(pyr, how):
    """``pyr`` with every level past 0 at one lobe a voxel: ``how`` is "average" or "refit"."""
    from pyvox.export import single_lobes
    from pyvox.volume import LodLevel, LodPyramid
    out = [pyr.levels[0]]
    for lev in pyr.levels[1:]:
        if how == "average":
            w = lev.weights / np.maximum(lev.weights.sum(axis=1, keepdims=True), 1e-30)
            S = (lev.lobes * w[:, :, None]).sum(axis=1)
        else:
            S = single_lobes(lev.lobes, lev.weights)
        out.append(LodLevel(lev.coords, S[:, None, :], np.ones((len(lev), 1)), lev.coverage, lev.occupancy,
                            lev.material, lev.voxel_size, lev.origin, lev.dims, lev.orientation))
    return LodPyramid(out, dict(pyr.params, one_lobe=how))


def run(name, res, size, spp):
    import pyvox
    from pyvox import evaluate, metrics
    sc, vol = evaluate.scene_volume(name, res, DATA)  # as compare
    cam, rargs = evaluate.view(sc, vol, size, size, 0, None)
    gt = pyvox.render(vol, cam, spp=4 * spp, lod=0, progress=False, **rargs)
    mask = metrics.mask_from_alpha(gt)
    pyr = pyvox.build_lod(vol, levels=3, progress=False)
    pyrs = {"mixture": pyr, "average": one_lobe_pyramid(pyr, "average"), "refit": one_lobe_pyramid(pyr, "refit")}
    rows = []
    for k in (1, 2, 3):
        lev = pyr.levels[k]
        multi = float(((lev.weights > 0).sum(axis=1) > 1).mean())
        img = {how: pyvox.render(p, cam, spp=spp, lod=k, progress=False, **rargs) for how, p in pyrs.items()}
        row = dict(scene=name, level=k, voxels=len(lev), multi_lobe=multi,
                   to_mixture={h: float(metrics.flip(img["mixture"], img[h], mask)) for h in ("average", "refit")},
                   to_gt={h: float(metrics.flip(gt, img[h], mask)) for h in img})
        rows.append(row)
        print("  %s level %d: %d voxels, %.0f%% several lobes; FLIP to the mixture average %.4f refit %.4f; "
              "to GT mixture %.4f average %.4f refit %.4f" % (
                  name, k, len(lev), 100 * multi, row["to_mixture"]["average"], row["to_mixture"]["refit"],
                  row["to_gt"]["mixture"], row["to_gt"]["average"], row["to_gt"]["refit"]), flush=True)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["helmet", "table", "hair", "scarf"])
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--width", type=int, default=192)
    ap.add_argument("--spp", type=int, default=32)
    ap.add_argument("--quick", action="store_true", help="fabric-mesh at 64, 64^2, 8 spp")
    ap.add_argument("--json", default="bench_export_lobe.json")
    a = ap.parse_args(argv)
    if a.quick:
        a.scenes, a.resolution, a.width, a.spp = ["fabric-mesh"], 64, 64, 8
    rows = []
    for name in a.scenes:
        rows += run(name, a.resolution, a.width, a.spp)
    print("\n| scene | level | several lobes | FLIP to mixture: average | refit | FLIP to GT: mixture | average | refit |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for r in rows:
        print("| %s | %d | %.0f%% | %.4f | %.4f | %.4f | %.4f | %.4f |" % (
            r["scene"], r["level"], 100 * r["multi_lobe"], r["to_mixture"]["average"], r["to_mixture"]["refit"],
            r["to_gt"]["mixture"], r["to_gt"]["average"], r["to_gt"]["refit"]))
    if a.json:
        from pyvox.fileio import write_text
        write_text(a.json, json.dumps(dict(args=vars(a), python=sys.version.split()[0], machine=platform.platform(),
                                           rows=rows), indent=1))
    return rows


if __name__ == "__main__":
    main()
