"""The speed/accuracy trade (DESIGN §7): sweep one setting at a time, record cost and error.

Settings swept around a base point (sggxh, K=3, N=256, B=16, histogram distance, no
tolerance, sampling rate 1, the base resolution):

* voxelization: sampling ``rate`` and ``resolution``; cost = voxelization seconds and
  LoD-0 bytes, error = FLIP / L1 of LoD 0 against the ground truth (LoD 0 at the highest
  rate and resolution of the sweep, same camera);
* LoD: ``K`` (max lobes), ``N`` (samples per lobe), ``B`` (bins), ``distance`` and the
  adaptive ``tolerance`` (with K = 4 as the cap); cost = build seconds and the bytes of levels 1..L counting used
  lobes only, error = FLIP / L1 of each level against the ground truth (LoD 0 at the base
  resolution), averaged over the levels. ``average`` and ``fit`` are plotted as reference points.

Writes ``sweep.json`` and two plots, ``sweep_time.png`` (error against seconds) and
``sweep_bytes.png`` (error against bytes), one series per setting, points labelled by value.

    python benchmarks/sweep.py                       # helmet at 128, 128x128 images
    python benchmarks/sweep.py --quick               # the procedural fabric, smaller
    python benchmarks/sweep.py --scene fabric-mesh --resolution 128 --out benchmarks/results/sweep
"""
import argparse
import json
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


def _render_error(render, metrics, vol_or_pyr, cam, rargs, spp, gt, mask, levels):
    fl, l1 = [], []
    for k in levels:
        img = render(vol_or_pyr, cam, spp=spp, lod=k, progress=False, **rargs)
        fl.append(metrics.flip(gt, img, mask))
        l1.append(metrics.l1(gt, img, mask))
    return fl, l1


def sweep(scene="helmet", resolution=128, width=128, spp=16, gt_spp=64, levels=3, quick=False, seed=0, log=print):
    """Run the sweep; returns the JSON-ready dict (see the module docstring)."""
    from tqdm import tqdm

    import pyvox
    from pyvox import evaluate, metrics
    from pyvox.scenes import get_scene
    render = pyvox.render
    sc = get_scene(scene)
    prims = sc.primitives()
    prims = prims if len(prims) > 1 else prims[0]
    vpb = min(sc.voxels_per_block, resolution)
    if quick:
        rates, resolutions = (0.5, 1.0, 2.0), (resolution // 2, resolution)
        Ks, Ns, Bs, tols = (1, 2, 3, 4), (32, 128, 512), (4, 16, 32), (0.02, 0.05, 0.1)
    else:
        rates, resolutions = (0.25, 0.5, 1.0, 2.0, 4.0), (resolution // 4, resolution // 2, resolution, 2 * resolution)
        Ks, Ns, Bs, tols = (1, 2, 3, 4, 6, 8), (16, 32, 64, 128, 256, 512, 1024), (4, 8, 16, 32, 64), \
            (0.005, 0.01, 0.02, 0.05, 0.1, 0.2)
    distances = ("histogram", "sliced", "closed")
    points = []

    def vox(rate, res):
        t0 = time.perf_counter()
        v = pyvox.voxelize(prims, resolution=res, voxels_per_block=min(vpb, res), sampling_rate=rate,
                           progress=False, seed=seed)
        return v, time.perf_counter() - t0

    base, _ = vox(1.0, resolution)  # also warms the kernel cache, so timings below exclude builds
    base, t_base = vox(1.0, resolution)
    cam, rargs = evaluate.view(sc, base, width, width, seed)
    gt_res, _ = vox(1.0, max(resolutions)) if max(resolutions) > resolution else (base, 0.0)
    gt_rate, _ = vox(max(rates), resolution)
    gts = {}
    for name, v in (("base", base), ("resolution", gt_res), ("rate", gt_rate)):
        img = render(v, cam, spp=gt_spp, lod=0, progress=False, **rargs)
        gts[name] = (img, metrics.mask_from_alpha(img))
    log("sweep: %s at %d, %dx%d, %d spp (ground truth %d)" % (sc.name, resolution, width, width, spp, gt_spp))

    total = len(rates) + len(resolutions) + len(Ks) + len(Ns) + len(Bs) + len(distances) + len(tols) + 2
    bar = tqdm(total=total, desc="sweep", unit="point")
    for setting, values in (("rate", rates), ("resolution", resolutions)):
        gt, mask = gts[setting]
        for val in values:
            v, t = vox(val, resolution) if setting == "rate" else vox(1.0, val)
            fl, l1 = _render_error(render, metrics, v, cam, rargs, spp, gt, mask, [0])
            points.append({"setting": setting, "value": val, "seconds": t, "bytes": int(v.nbytes()),
                           "voxels": len(v), "samples": int(v.stats.get("samples", 0)), "flip": fl[0], "l1": l1[0],
                           "flip_levels": fl, "l1_levels": l1})
            bar.update(1)
    gt, mask = gts["base"]
    base_lod = dict(method="sggxh", max_lobes=3, samples=256, bins=16, distance="histogram", tolerance=None)
    lod_points = [("method", m, dict(base_lod, method=m)) for m in ("average", "fit")]
    lod_points += [("K", k, dict(base_lod, max_lobes=k)) for k in Ks]
    lod_points += [("N", n, dict(base_lod, samples=n)) for n in Ns]
    lod_points += [("B", b, dict(base_lod, bins=b)) for b in Bs]
    lod_points += [("distance", d, dict(base_lod, distance=d)) for d in distances]
    lod_points += [("tolerance", tol, dict(base_lod, max_lobes=4, tolerance=tol)) for tol in tols]
    for setting, val, kw in lod_points:
        t0 = time.perf_counter()
        pyr = pyvox.build_lod(base, levels=levels, progress=False, seed=seed, **kw)
        t = time.perf_counter() - t0
        fl, l1 = _render_error(render, metrics, pyr, cam, rargs, spp, gt, mask, range(1, levels + 1))
        points.append({"setting": setting, "value": val, "seconds": t,
                       "bytes": int(sum(evaluate.used_bytes(lv) for lv in pyr.levels[1:])),
                       "bytes_dense": int(sum(lv.nbytes() for lv in pyr.levels[1:])),
                       "flip": float(np.mean(fl)), "l1": float(np.mean(l1)), "flip_levels": fl, "l1_levels": l1,
                       "params": kw})
        bar.update(1)
    bar.close()
    noise, _ = _render_error(render, metrics, base, cam, rargs, spp, gt, mask, [0])
    return {"scene": sc.info(), "attribution": list(sc.attribution), "resolution": resolution, "width": width,
            "spp": spp, "gt_spp": gt_spp, "levels": levels, "base_voxelize_seconds": t_base,
            "noise_flip": noise[0], "base_lod": base_lod, "device": pyvox.select_device().name.strip(),
            "cpu_count": os.cpu_count(), "points": points}


def plot(result, folder):
    """Error-vs-seconds and error-vs-bytes plots, one series per setting; returns the file paths."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    paths = []
    series = {}
    for p in result["points"]:
        series.setdefault(p["setting"], []).append(p)
    for xkey, xlabel, fname in (("seconds", "seconds (voxelization or LoD build)", "sweep_time.png"),
                                ("bytes", "bytes (LoD 0, or LoD 1..L with used lobes)", "sweep_bytes.png")):
        fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
        for ax, group in zip(axes, (("rate", "resolution"), ("method", "K", "N", "B", "distance", "tolerance"))):
            for name in group:
                pts = series.get(name, [])
                if not pts:
                    continue
                x = [p[xkey] for p in pts]
                y = [p["flip"] for p in pts]
                ax.plot(x, y, "o-" if name != "method" and name != "distance" else "o", label=name)
                for p in pts:
                    ax.annotate(str(p["value"]), (p[xkey], p["flip"]), fontsize=7, xytext=(3, 3),
                                textcoords="offset points")
            ax.axhline(result["noise_flip"], color="grey", lw=0.8, ls="--", label="noise floor")
            ax.set_xscale("log")
            ax.set_xlabel(xlabel)
            ax.set_ylabel("FLIP" + (" (LoD 0)" if group[0] == "rate" else " (mean over LoD 1..%d)" % result["levels"]))
            ax.set_title("voxelization" if group[0] == "rate" else "level of detail (sggxh unless method)")
            ax.legend(fontsize=8)
        fig.suptitle("%s, resolution %d, %dx%d at %d spp" % (result["scene"]["name"], result["resolution"],
                                                             result["width"], result["width"], result["spp"]))
        fig.tight_layout()
        path = os.path.join(folder, fname)
        from pyvox.fileio import atomic_path
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=90, format="png")
        plt.close(fig)
        paths.append(path)
    return paths


def table(result):
    lines = ["| setting | value | seconds | bytes | FLIP | L1 | FLIP per level |", "| --- | --- | ---: | ---: | ---: | ---: | --- |"]
    for p in result["points"]:
        lines.append("| %s | %s | %.2f | %d | %.4f | %.4f | %s |" % (
            p["setting"], p["value"], p["seconds"], p["bytes"], p["flip"], p["l1"],
            " / ".join("%.4f" % f for f in p["flip_levels"])))
    lines.append("")
    lines.append("noise floor (LoD 0 at %d spp vs the ground truth): FLIP %.4f" % (result["spp"], result["noise_flip"]))
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default=None, help="default helmet (fabric-mesh with --quick)")
    ap.add_argument("--resolution", type=int, default=None, help="base resolution (default 128, 64 with --quick)")
    ap.add_argument("--width", type=int, default=None, help="image edge (default 128, 96 with --quick)")
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--gt-spp", type=int, default=64)
    ap.add_argument("--levels", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="fewer points, smaller sizes")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "sweep"))
    a = ap.parse_args(argv)
    scene = a.scene or ("fabric-mesh" if a.quick else "helmet")
    res = a.resolution or (64 if a.quick else 128)
    width = a.width or (96 if a.quick else 128)
    r = sweep(scene, res, width, a.spp, a.gt_spp, a.levels, a.quick)
    from pyvox.fileio import write_text
    os.makedirs(a.out, exist_ok=True)
    write_text(os.path.join(a.out, "sweep.json"), json.dumps(r, indent=1, default=float))
    write_text(os.path.join(a.out, "sweep.md"), table(r))
    print(table(r))
    try:
        for p in plot(r, a.out):
            print("wrote %s" % p)
    except ImportError as exc:  # the table and JSON stand without the plots
        print("plots skipped: %s (pip install '.[bench]')" % exc, file=sys.stderr)
    print("wrote %s" % os.path.join(a.out, "sweep.json"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
