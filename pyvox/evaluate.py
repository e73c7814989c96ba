"""LoD quality evaluation (DESIGN §7, paper §5.3 and Table 2): :func:`compare` and its outputs.

``compare`` voxelizes a scene, builds LoD 1..``levels`` with every method (``average``,
``fit``, ``sggxh``) and density rule (``projection``, ``mean``), renders the ground truth
(LoD 0, ``gt_spp`` samples a pixel) and every level of every pyramid at one camera and image
size with the level fixed (``lod=k``), and scores each image against the ground truth with
FLIP and L1 over the ground truth's foreground (:mod:`pyvox.metrics`). It also renders LoD 0
at the test ``spp`` twice. With the ground truth's seed (``noise``), it is the score a perfect
level gets here, since every level is rendered with the ground truth's random numbers
(common random numbers: the levels' errors then carry less noise); being the first ``spp``
of the ground truth's own samples, it reads below the Monte Carlo noise of an ``spp`` render
(by ~20% at 4x the samples). With an independent seed (``noise_independent``), it is that
noise: differences between methods smaller than it are noise, not geometry. With
``density_floor`` it renders the ground truth and every level once more with the isotropic
phase: no orientation enters those images, and a level's coverage is the same for every
method, so their error is the density rule's alone, the part no orientation method can
remove.

Outputs in ``out``: every image as EXR (linear) and PNG, ``grid.png`` (rows LoD 1..3,
columns ground truth | average | fit | sggxh, the paper's figures), ``table.md`` and
``table.json`` (with the data attributions of the scene).
"""
import json
import os
import time

import numpy as np

from . import metrics
from .fileio import write_text
from .lod import DENSITIES, METHODS

__all__ = ["compare", "markdown", "write_grid", "used_bytes", "paper_improvement", "view", "independent_seed",
           "noise_floors", "summarize", "table2"]


def used_bytes(level):
    """Storage of a level counting only the lobes in use (weight > 0): what an adaptive-K
    file would hold. Same per-item sizes as :meth:`LodLevel.nbytes` (float32 lobes)."""
    used = int(np.count_nonzero(level.weights > 0))
    return len(level) * 24 + used * 28


def paper_improvement(paper, level=3):
    """The paper's relative FLIP improvement of SGGX-H over naive averaging at ``level``."""
    naive, _, ours = paper[level]
    return (naive - ours) / naive


def _tqdm(progress, **kw):
    from tqdm import tqdm
    return tqdm(disable=not progress, **kw)


def _check_choice(values, allowed, name):
    values = tuple(values)
    if not values:
        raise ValueError("%s must name at least one of %s" % (name, allowed))
    for v in values:
        if v not in allowed:
            raise ValueError("%s must be among %s, got %r" % (name, allowed, v))
    return values


def compare(scene, resolution=None, levels=3, methods=METHODS, densities=DENSITIES, width=128, height=None,
            spp=16, gt_spp=None, out=None, voxels_per_block=None, sampling_rate=1.0, lod_options=None,
            seed=0, threads=None, device=None, data=None, progress=True, log=print, density_floor=True):
    """Voxelize, build LoD pyramids, render and score them against the ground truth.

    Parameters
    ----------
    scene : str or Scene, a name of :data:`pyvox.scenes.SCENES` or a mesh / curve file
    resolution : int, leaf voxels along the longest axis (default: the scene's)
    levels : int >= 1, coarse levels (the paper: 3)
    methods : subset of ("average", "fit", "sggxh")
    densities : subset of ("projection", "mean"), coverage rules; every method is built with each
    width, height : int, image size (height defaults to width)
    spp : int, samples per pixel of the LoD images (and of the noise-floor render of LoD 0)
    gt_spp : int, samples per pixel of the ground truth (default ``4 * spp``)
    out : str or None, folder for the images and tables (None: nothing written)
    voxels_per_block, sampling_rate : passed to :func:`pyvox.voxelize`
    lod_options : dict, more :func:`pyvox.build_lod` arguments (max_lobes, samples, bins,
        distance, tolerance, mass)
    seed : int, seed of voxelization, LoD sampling and rendering
    threads : int or None, LoD builder and tracer threads
    device, data : the OpenCL device and the shared data folder
    progress : bool, progress bars
    log : callable or None, prints progress lines
    density_floor : bool, also render the ground truth and every level with the isotropic
        phase (orientation plays no part; the coverage of a level is the same for every
        method): the FLIP / L1 left by the density rule alone, which no orientation method
        can remove (``density_floor`` in the result, per density rule and level)

    Returns
    -------
    dict, JSON-ready: ``scene`` (with attributions), ``settings``, ``voxelize`` (seconds,
    voxels, stats), ``gt``, ``noise`` (FLIP / L1 of LoD 0 at ``spp`` with the ground truth's seed),
    ``noise_independent`` (the same with another seed), ``rows`` (one per
    method, density and level: ``flip``, ``l1``, ``voxels``, ``bytes``, ``bytes_used``,
    ``build_seconds``, ``render_seconds``, ``image``), ``density_floor`` (``{"gt_render_seconds",
    "by_density": {density: {"L<k>": {"flip", "l1", "render_seconds"}}}}``, or absent),
    ``summary``.
    """
    from .lod import build_lod
    from .render import render
    from .scenes import get_scene
    from .voxelize import voxelize

    sc = get_scene(scene)
    methods = _check_choice(methods, METHODS, "methods")
    densities = _check_choice(densities, DENSITIES, "densities")
    height = width if height is None else height
    for v, name in ((width, "width"), (height, "height"), (spp, "spp"), (levels, "levels")):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError("%s must be an integer >= 1, got %r" % (name, v))
    gt_spp = 4 * spp if gt_spp is None else gt_spp
    if isinstance(gt_spp, bool) or not isinstance(gt_spp, (int, np.integer)) or gt_spp < 1:
        raise ValueError("gt_spp must be an integer >= 1, got %r" % (gt_spp,))
    resolution = sc.resolution if resolution is None else resolution
    vpb = voxels_per_block or min(sc.voxels_per_block, _pow2_at_most(resolution))
    lod_options = dict(lod_options or {})
    bad = set(lod_options) - {"max_lobes", "samples", "bins", "distance", "tolerance", "mass"}
    if bad:
        raise ValueError("lod_options takes max_lobes, samples, bins, distance, tolerance, mass; got %s" % sorted(bad))
    from .lod import check_options
    from .voxelize import _validate
    _validate(resolution, vpb, sampling_rate, "auto", None, seed)  # voxelize's own checks, before the work
    for method in methods:  # before the voxelization, not after it
        for density in densities:
            check_options(levels, method, density=density, seed=seed, dims=[resolution], **lod_options)
    say = log or (lambda *a: None)

    t0 = time.perf_counter()
    prims = sc.primitives(data)
    t_load = time.perf_counter() - t0
    say("%s: loaded %s in %.2f s" % (sc.name, ", ".join(type(p).__name__ for p in prims), t_load))
    t0 = time.perf_counter()
    vol = voxelize(prims if len(prims) > 1 else prims[0], resolution=resolution, voxels_per_block=vpb,
                   sampling_rate=sampling_rate, device=device, progress=progress, seed=seed)
    t_vox = time.perf_counter() - t0
    say("%s: voxelized at %d (%s) in %.2f s: %d voxels, %d samples" % (
        sc.name, resolution, "x".join(str(int(d)) for d in vol.dims), t_vox, len(vol), vol.stats.get("samples", 0)))

    pyramids = {}
    with _tqdm(progress, total=len(methods) * len(densities), desc="LoD pyramids", unit="pyramid") as bar:
        for method in methods:
            for density in densities:
                t0 = time.perf_counter()
                pyr = build_lod(vol, levels=levels, method=method, density=density, threads=threads,
                                progress=False, seed=seed, **lod_options)
                pyramids[(method, density)] = (pyr, time.perf_counter() - t0)
                bar.update(1)

    cam, rargs = view(sc, vol, width, height, seed, threads)
    t0 = time.perf_counter()
    gt = render(vol, cam, spp=gt_spp, lod=0, progress=progress, **rargs)
    t_gt = time.perf_counter() - t0
    mask = metrics.mask_from_alpha(gt)
    if not mask.any():
        raise ValueError("the ground-truth render of %r shows nothing (empty alpha); check the camera" % sc.name)
    images = {"gt": gt}
    noise, noise_ind = noise_floors(vol, cam, rargs, spp, gt, mask, images)
    say("%s: ground truth %dx%d at %d spp in %.2f s; noise floor at %d spp: FLIP %.4f, L1 %.4f (another seed: "
        "FLIP %.4f, L1 %.4f)" % (sc.name, width, height, gt_spp, t_gt, spp, noise["flip"], noise["l1"],
                                 noise_ind["flip"], noise_ind["l1"]))

    rows = []
    with _tqdm(progress, total=len(pyramids) * levels, desc="LoD renders", unit="image") as bar:
        for (method, density), (pyr, t_build) in pyramids.items():
            for k in range(1, levels + 1):
                lev = pyr.levels[k]
                t0 = time.perf_counter()
                img = render(pyr, cam, spp=spp, lod=k, progress=False, **rargs)
                name = "%s_%s_L%d" % (method, density, k)
                images[name] = img
                rows.append({"method": method, "density": density, "level": k,
                             "level_resolution": int(lev.dims.max()), "voxels": len(lev),
                             "bytes": int(lev.nbytes()), "bytes_used": used_bytes(lev),
                             "build_seconds": t_build, "render_seconds": time.perf_counter() - t0,
                             "flip": metrics.flip(gt, img, mask), "l1": metrics.l1(gt, img, mask),
                             "image": name})
                bar.update(1)

    floor = None
    if density_floor and rargs["phase"] != "isotropic":  # an isotropic scene is its own floor
        iso = dict(rargs, phase="isotropic")
        t0 = time.perf_counter()
        gt_iso = render(vol, cam, spp=gt_spp, lod=0, progress=False, **iso)
        images["gt_isotropic"] = gt_iso
        floor = {"gt_render_seconds": time.perf_counter() - t0, "by_density": {}}
        with _tqdm(progress, total=len(densities) * levels, desc="density floor", unit="image") as bar:
            for density in densities:
                pyr = next(p for (m, d), (p, _) in pyramids.items() if d == density)
                per = floor["by_density"][density] = {}
                for k in range(1, levels + 1):
                    t0 = time.perf_counter()
                    img = render(pyr, cam, spp=spp, lod=k, progress=False, **iso)
                    images["isotropic_%s_L%d" % (density, k)] = img
                    per["L%d" % k] = {"flip": metrics.flip(gt_iso, img, mask),
                                                 "l1": metrics.l1(gt_iso, img, mask),
                                                 "render_seconds": time.perf_counter() - t0}
                    bar.update(1)

    result = {
        "scene": sc.info(),
        "attribution": list(sc.attribution),
        "settings": {"resolution": int(resolution), "voxels_per_block": int(vpb), "sampling_rate": sampling_rate,
                     "levels": levels, "methods": list(methods), "densities": list(densities), "width": width,
                     "height": height, "spp": spp, "gt_spp": gt_spp, "seed": seed,
                     "lod_options": lod_options, "camera": {"origin": cam.origin.tolist(),
                                                            "target": cam.target.tolist(), "fov": cam.fov},
                     "metrics": "FLIP (flip-evaluator, LDR, sRGB of the clipped linear render, 67 ppd) and L1 "
                                "(linear RGB), both averaged over the ground truth's foreground (alpha > %g)"
                                % metrics.ALPHA_THRESHOLD},
        "voxelize": {"seconds": t_vox, "load_seconds": t_load, "voxels": len(vol), "dims": vol.dims.tolist(),
                     "bytes": int(vol.nbytes()), "stats": _jsonable(vol.stats)},
        "gt": {"spp": gt_spp, "render_seconds": t_gt, "foreground_pixels": int(mask.sum())},
        "noise": noise,
        "noise_independent": noise_ind,
        "rows": rows,
    }
    if floor is not None:
        result["density_floor"] = floor
    result["summary"] = summarize(result, sc.paper)
    if out is not None:
        _write_outputs(out, result, images, levels, methods, densities)
        say("%s: wrote %s" % (sc.name, out))
    return result


def noise_floors(vol, cam, rargs, spp, gt, mask, images=None):
    """LoD 0 at ``spp`` scored against the ground truth ``gt`` over ``mask``, rendered with
    the ground truth's seed (``rargs["seed"]``: what a perfect level scores under common
    random numbers) and with :func:`independent_seed` of it (the Monte Carlo noise of an
    ``spp`` render).

    Returns
    -------
    (noise, noise_independent): dicts of ``flip``, ``l1`` and ``render_seconds`` (the second
    with its ``seed``); the images go to ``images["lod0"]`` and ``["lod0_independent"]``
    """
    from .render import render
    images = {} if images is None else images
    seed0 = rargs.get("seed", 0)
    out = []
    for name, seed in (("lod0", seed0), ("lod0_independent", independent_seed(seed0))):
        t0 = time.perf_counter()
        images[name] = render(vol, cam, spp=spp, lod=0, progress=False, **dict(rargs, seed=seed))
        out.append({"flip": metrics.flip(gt, images[name], mask), "l1": metrics.l1(gt, images[name], mask),
                    "render_seconds": time.perf_counter() - t0})
    out[1]["seed"] = independent_seed(seed0)
    return out[0], out[1]


def independent_seed(seed):
    """A render seed whose streams share nothing with ``seed``'s (the tracer keys its streams
    by (seed, pixel)): the golden-ratio step, so it is not a neighbouring user seed."""
    return (int(seed) + 0x9E3779B9) % (1 << 32)


def view(scene, volume, width, height=None, seed=0, threads=None):
    """The camera and render arguments ``compare`` uses for ``scene`` (framing ``volume``).

    Returns
    -------
    (Camera, dict of :func:`pyvox.render` keyword arguments: phase, albedo, env, sun, seed, threads)
    """
    from .render import Camera
    cam = Camera.frame(volume, direction=scene.direction, fov=scene.fov, width=width,
                       height=width if height is None else height, margin=scene.margin)
    return cam, dict(phase=scene.phase, albedo=scene.albedo, env=scene.light.get("env", 1.0),
                     sun=scene.light.get("sun"), seed=seed, threads=threads)


def scene_volume(scene, resolution=None, data=None, sampling_rate=1.0, seed=0, progress=False):
    """Voxelize a built-in scene as :func:`compare` does: its primitives from ``data``, the
    scene's block size capped at the largest power of two in ``resolution``.

    Returns
    -------
    (Scene, SparseVolume)
    """
    from .scenes import get_scene
    from .voxelize import voxelize
    sc = get_scene(scene)
    resolution = sc.resolution if resolution is None else resolution
    prims = sc.primitives(data)
    vol = voxelize(prims if len(prims) > 1 else prims[0], resolution=resolution,
                   voxels_per_block=min(sc.voxels_per_block, _pow2_at_most(resolution)),
                   sampling_rate=sampling_rate, progress=progress, seed=seed)
    return sc, vol


def _pow2_at_most(n):
    return 1 << (max(int(n), 2).bit_length() - 1)


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return x


def _row(result, method, density, level):
    for r in result["rows"]:
        if r["method"] == method and r["density"] == density and r["level"] == level:
            return r
    return None


def summarize(result, paper=None):
    """Per density: whether sggxh has the lowest FLIP at every level, and the level-3 (last
    level) relative improvement over average, next to the paper's where it has the scene."""
    s = {}
    levels = result["settings"]["levels"]
    for density in result["settings"]["densities"]:
        d = {"sggxh_lowest_flip": {}, "sggxh_lowest_l1": {}}
        for k in range(1, levels + 1):
            rows = {m: _row(result, m, density, k) for m in result["settings"]["methods"]}
            if "sggxh" in rows and len(rows) > 1:
                others = [r for m, r in rows.items() if m != "sggxh"]
                d["sggxh_lowest_flip"]["L%d" % k] = all(rows["sggxh"]["flip"] < r["flip"] for r in others)
                d["sggxh_lowest_l1"]["L%d" % k] = all(rows["sggxh"]["l1"] < r["l1"] for r in others)
            if "sggxh" in rows and "average" in rows:
                a, o = rows["average"]["flip"], rows["sggxh"]["flip"]
                d.setdefault("improvement_over_average", {})["L%d" % k] = (a - o) / a if a > 0 else 0.0
        if paper and "improvement_over_average" in d and levels in paper:
            d["paper_improvement"] = paper_improvement(paper, levels)
            d["meets_paper"] = d["improvement_over_average"]["L%d" % levels] >= d["paper_improvement"]
        s[density] = d
    return s


# ---------------------------------------------------------------------------------------
# Outputs
# ---------------------------------------------------------------------------------------

def markdown(result):
    """The Table 2 analogue (FLIP and L1 per level and method) and the storage/time table."""
    st = result["settings"]
    methods, levels = st["methods"], st["levels"]
    res = st["resolution"]
    opts = st.get("lod_options") or {}
    extra = "; LoD %s" % ", ".join("%s=%s" % kv for kv in sorted(opts.items())) if opts else ""
    seed = "; seed %d" % st["seed"] if st.get("seed") else ""
    lines = ["### %s (%d), %dx%d, %d spp (ground truth %d spp)%s%s" % (
        result["scene"]["name"], res, st["width"], st["height"], st["spp"], st["gt_spp"], extra, seed), ""]
    for density in st["densities"]:
        head = "| level (res) | " + " | ".join("FLIP %s" % m for m in methods) + " | " + \
               " | ".join("L1 %s" % m for m in methods) + " |"
        lines += ["density `%s`:" % density, "", head, "|" + " ---: |" * (1 + 2 * len(methods))]
        for k in range(1, levels + 1):
            rows = [_row(result, m, density, k) for m in methods]
            best_f = min(r["flip"] for r in rows)
            best_l = min(r["l1"] for r in rows)
            cells = ["**%.4f**" % r["flip"] if r["flip"] == best_f else "%.4f" % r["flip"] for r in rows]
            cells += ["**%.4f**" % r["l1"] if r["l1"] == best_l else "%.4f" % r["l1"] for r in rows]
            lines.append("| %d (%d) | %s |" % (k, rows[0]["level_resolution"], " | ".join(cells)))
        lines.append("")
    n = result["noise"]
    lines += ["noise floor (LoD 0 at %d spp against the ground truth, its random numbers, as every level's: what "
              "a perfect level scores here): FLIP %.4f, L1 %.4f" % (st["spp"], n["flip"], n["l1"]), ""]
    n = result.get("noise_independent")
    if n is not None:
        lines += ["Monte Carlo noise (LoD 0 at %d spp, another seed): FLIP %.4f, L1 %.4f" % (
            st["spp"], n["flip"], n["l1"]), ""]
    for density, per in (result.get("density_floor") or {}).get("by_density", {}).items():
        lines += ["density floor, `%s` (isotropic phase, ground truth and levels alike: the error of the "
                  "density rule alone, shared by every method): %s" % (density, ", ".join(
                      "level %d FLIP %.4f, L1 %.4f" % (k, per["L%d" % k]["flip"], per["L%d" % k]["l1"])
                      for k in range(1, levels + 1))), ""]
    lines += ["| method | density | build s | " + " | ".join("L%d bytes (used)" % k for k in range(1, levels + 1)) + " |",
              "| --- | --- | ---: |" + " ---: |" * levels]
    seen = []
    for r in result["rows"]:
        key = (r["method"], r["density"])
        if key in seen:
            continue
        seen.append(key)
        cells = []
        for k in range(1, levels + 1):
            rk = _row(result, r["method"], r["density"], k)
            cells.append("%s (%s)" % (_size(rk["bytes"]), _size(rk["bytes_used"])))
        lines.append("| %s | %s | %.2f | %s |" % (r["method"], r["density"], r["build_seconds"], " | ".join(cells)))
    v = result["voxelize"]
    lines += ["", "LoD 0: %d voxels, %s; voxelized in %.2f s; ground truth rendered in %.2f s" % (
        v["voxels"], _size(v["bytes"]), v["seconds"], result["gt"]["render_seconds"])]
    for density, d in result["summary"].items():
        if "improvement_over_average" in d:
            imp = d["improvement_over_average"]["L%d" % levels]
            text = "sggxh vs average at level %d (%s): %+.1f%% FLIP" % (levels, density, 100 * imp)
            if "paper_improvement" in d:
                text += " (paper: %+.1f%%)" % (100 * d["paper_improvement"])
            lines.append(text)
    if result["attribution"]:
        lines += ["", "Data: " + "; ".join(result["attribution"])]
    return "\n".join(lines) + "\n"


def table2(results, density="projection"):
    """The paper's Table 2 layout over several :func:`compare` results: FLIP per scene and
    level for each method, the sggxh gain over average, and the paper's numbers where it has them."""
    from .scenes import SCENES
    lines = ["| scene (res) | level (res) | average | fit | sggxh | sggxh vs average | paper naive / fit / ours |",
             "| --- | --- | ---: | ---: | ---: | ---: | --- |"]
    for r in results:
        st = r["settings"]
        if density not in st["densities"]:
            continue
        paper = getattr(SCENES.get(r["scene"]["name"]), "paper", None) or {}
        for k in range(1, st["levels"] + 1):
            row = {m: _row(r, m, density, k) for m in st["methods"]}
            best = min(x["flip"] for x in row.values())
            cells = []
            for m in ("average", "fit", "sggxh"):
                x = row.get(m)
                cells.append("-" if x is None else ("**%.4f**" % x["flip"] if x["flip"] == best else "%.4f" % x["flip"]))
            gain = ("%+.1f%%" % (100 * (row["average"]["flip"] - row["sggxh"]["flip"]) / row["average"]["flip"])
                    if "average" in row and "sggxh" in row else "-")
            p = paper.get(k)
            lines.append("| %s | %d (%d) | %s | %s | %s |" % (
                "%s (%d)" % (r["scene"]["name"], st["resolution"]) if k == 1 else "", k,
                next(iter(row.values()))["level_resolution"], " | ".join(cells), gain,
                "%.3f / %.3f / %.3f (%+.1f%%)" % (p + (100 * (p[0] - p[2]) / p[0],)) if p else "-"))
    return "\n".join(lines) + "\n"


def _size(b):
    for unit in ("B", "KiB", "MiB", "GiB"):
        if b < 1024 or unit == "GiB":
            return ("%d %s" % (b, unit)) if unit == "B" else ("%.1f %s" % (b, unit))
        b /= 1024.0


def write_grid(path, gt, rows, labels=None, col_labels=None):
    """Write an image grid: one row per entry of ``rows``, ground truth first in each row.

    Parameters
    ----------
    path : str, image file (PNG or EXR)
    gt : (H, W, 3 or 4) float, linear ground truth
    rows : list of lists of (H, W, 3 or 4) float linear images
    labels : list of str or None, a label drawn at the left of each row
    col_labels : list of str or None, labels drawn on the first row (including the ground truth)

    Returns
    -------
    (rows*H, (1 + cols)*W, 3) float32, the grid written
    """
    from .image import write_image
    h, w = gt.shape[:2]
    ncol = 1 + max(len(r) for r in rows)
    grid = np.zeros((len(rows) * h, ncol * w, 3), np.float32)
    for i, r in enumerate(rows):
        for j, img in enumerate([gt] + list(r)):
            if img.shape[:2] != (h, w):
                raise ValueError("grid images must all be %dx%d, got %s" % (w, h, img.shape[:2]))
            grid[i * h:(i + 1) * h, j * w:(j + 1) * w] = img[:, :, :3]
    _stamp(grid, h, w, labels, col_labels)
    write_image(path, grid)
    return grid


def _stamp(grid, h, w, labels, col_labels):
    """Draw small white-on-black labels into the grid's top-left corners (PIL's default font)."""
    if not labels and not col_labels:
        return
    from PIL import Image, ImageDraw
    m = Image.new("L", (grid.shape[1], grid.shape[0]), 0)
    bg = Image.new("L", m.size, 0)
    d, db = ImageDraw.Draw(m), ImageDraw.Draw(bg)
    spots = []
    for j, t in enumerate(col_labels or []):
        spots.append((j * w + 2, 2, t))
    for i, t in enumerate(labels or []):
        spots.append((2, i * h + h - 12, t))
    for x, y, t in spots:
        box = d.textbbox((x, y), t)
        db.rectangle((box[0] - 1, box[1] - 1, box[2] + 1, box[3] + 1), fill=255)
        d.text((x, y), t, fill=255)
    text = np.asarray(m, np.float32)[:, :, None] / 255.0
    back = np.asarray(bg, np.float32)[:, :, None] / 255.0
    grid *= 1.0 - 0.6 * back
    np.maximum(grid, text, out=grid)


def _write_outputs(out, result, images, levels, methods, densities):
    from .image import write_image
    os.makedirs(out, exist_ok=True)
    for name, img in images.items():
        write_image(os.path.join(out, name + ".exr"), img)
        write_image(os.path.join(out, name + ".png"), img)
    density = densities[0]
    grid_methods = [m for m in ("average", "fit", "sggxh") if m in methods]
    rows = [[images["%s_%s_L%d" % (m, density, k)] for m in grid_methods] for k in range(1, levels + 1)]
    write_grid(os.path.join(out, "grid.png"), images["gt"], rows,
               labels=["LoD %d" % k for k in range(1, levels + 1)],
               col_labels=["ground truth"] + grid_methods)
    result["grid"] = "grid.png"
    write_text(os.path.join(out, "table.md"), markdown(result))
    write_text(os.path.join(out, "table.json"), json.dumps(result, indent=1))
