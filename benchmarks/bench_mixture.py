"""The tracer's lobe mixture (README, "The lobe mixture"): what drawing a voxel's lobes per
unit of mass costs, and how far it moves an image, beside the weights-only rule it replaced.

For each scene and resolution: an SGGX-H pyramid (K = 3, 3 levels), and per coarse level
- `lobes`: used lobes; `tree s` the level's walk tables (``pyvox.render._base_tables``);
  `weights s` the mixture weights on top (``pyvox.render.mixture_weights``, the C
  ``_ext.mixture_weights``), and their ratio;
- `render s (mass / weights)`: a fixed-level render (specular phase, --size^2, --spp, 2
  threads, best of --repeats) with the mixture weights and with the level's weights alone
  (the rule before session 26), as a ratio: the draw itself costs the same;
- `FLIP vs LoD 0`: each rule's image against the LoD 0 render at 4 x --spp (the compare
  setup of Table 2, one camera), so the rules' errors sit side by side.

    python benchmarks/bench_mixture.py                      # helmet and spot at 256 and 512
    python benchmarks/bench_mixture.py --quick              # spot at 128
"""
import argparse
import importlib
import json
import os
import platform
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
DATA = os.environ.get("PYVOX_DATA") or os.path.normpath(os.path.join(HERE, "..", "..", "shared", "data"))


def load(name):
    import pyvox
    if name == "spot":
        return pyvox.Mesh.load(os.path.join(DATA, "meshes", "spot.obj"))
    from pyvox.scenes import get_scene
    return get_scene(name).primitives(DATA)[0]


def best(f, repeats):
    t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = f()
        t.append(time.perf_counter() - t0)
    return min(t), out


def run(name, res, size, spp, repeats):
    import pyvox
    from pyvox import metrics
    R = importlib.import_module("pyvox.render")
    vol = pyvox.voxelize(load(name), resolution=res, progress=False)
    pyr = pyvox.build_lod(vol, levels=3, method="sggxh", max_lobes=3, progress=False)
    cam = pyvox.Camera.frame(vol, direction=(0.4, 0.5, 1.0), width=size, height=size, margin=0.8)
    kw = dict(phase="specular", env=0.3, sun=dict(direction=(-0.5, 0.8, 0.6), angular_radius=3.0, color=3.0),
              albedo=0.8, threads=2, progress=False)
    gt = pyvox.render(pyr, cam, spp=4 * spp, lod=0, **kw)
    mask = metrics.mask_from_alpha(gt)
    rows = []
    for k in range(1, len(pyr.levels)):
        lv = pyr.levels[k]
        t_tree, base = best(lambda: R._base_tables(lv, "directional", None, {}), 1)
        t_w, _ = best(lambda: R.mixture_weights(base[12], base[13]), repeats)
        plain = pyvox.LodLevel(lv.coords, lv.lobes, lv.weights, lv.coverage, lv.occupancy, lv.material,
                               voxel_size=lv.voxel_size, origin=lv.origin, dims=lv.dims, orientation=lv.orientation)
        pyvox.render(pyr, cam, spp=1, lod=k, **kw)   # warm: tables built
        t_mass, img_mass = best(lambda: pyvox.render(pyr, cam, spp=spp, lod=k, **kw), repeats)
        # the weights-only rule: the copy's memo holds its tables with its own weights (no division)
        memo = R._TABLES.setdefault(plain, {})
        b = R._base_tables(plain, "directional", None, memo)
        memo[("directional", None, "mixture")] = b
        assert R.level_tables(plain, "directional", None, "specular") is b  # what render will read
        levels_w = list(pyr.levels)
        levels_w[k] = plain
        old = pyvox.LodPyramid(levels_w)
        pyvox.render(old, cam, spp=1, lod=k, **kw)
        t_old, img_old = best(lambda: pyvox.render(old, cam, spp=spp, lod=k, **kw), repeats)
        rows.append(dict(scene=name, resolution=res, level=k, voxels=len(lv), lobes=int((lv.weights > 0).sum()),
                         tree_s=t_tree, weights_s=t_w, render_mass_s=t_mass, render_weights_s=t_old,
                         flip_mass=metrics.flip(gt, img_mass, mask), flip_weights=metrics.flip(gt, img_old, mask),
                         l1_mass=metrics.l1(gt, img_mass, mask), l1_weights=metrics.l1(gt, img_old, mask)))
        r = rows[-1]
        print("| %s | %d | %d | %d | %d | %.3f | %.3f | %.1f | %.2f / %.2f (%.2f) | %.4f / %.4f | %.4f / %.4f |" % (
            name, res, k, r["voxels"], r["lobes"], r["tree_s"], r["weights_s"], r["weights_s"] / max(r["tree_s"], 1e-9),
            r["render_mass_s"], r["render_weights_s"], r["render_mass_s"] / r["render_weights_s"],
            r["flip_mass"], r["flip_weights"], r["l1_mass"], r["l1_weights"]), flush=True)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="+", default=["helmet", "spot"])
    ap.add_argument("--resolutions", nargs="+", type=int, default=[256, 512])
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="spot at 128, 64^2, 8 spp, one repeat")
    ap.add_argument("--json", default=os.path.join(HERE, "results", "mixture.json"))
    a = ap.parse_args(argv)
    if a.quick:
        a.scenes, a.resolutions, a.size, a.spp, a.repeats = ["spot"], [128], 64, 8, 1
    print("| scene | res | level | voxels | lobes | tree s | weights s | weights / tree | render s, mass / weights (ratio) "
          "| FLIP vs LoD 0, mass / weights | L1, mass / weights |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | --- | --- |")
    rows = []
    for s in a.scenes:
        for r in a.resolutions:
            rows += run(s, r, a.size, a.spp, a.repeats)
    os.makedirs(os.path.dirname(os.path.abspath(a.json)), exist_ok=True)
    tmp = a.json + ".tmp"
    with open(tmp, "w") as f:
        json.dump(dict(rows=rows, machine=platform.platform(), python=sys.version.split()[0],
                       settings=dict(size=a.size, spp=a.spp, repeats=a.repeats)), f, indent=1)
    os.replace(tmp, a.json)
    print("wrote %s" % a.json)


if __name__ == "__main__":
    main()
