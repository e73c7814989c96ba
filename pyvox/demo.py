"""``pyvox demo``: the main job on the built-in procedural fabric, in about a minute on 2 cores.

It voxelizes the fabric, builds the LoD pyramid with every method (``average``, ``fit``,
``sggxh``) and density rule, renders the ground truth and every level, prints the FLIP / L1
table and the timing table, and writes the images, ``grid.png``, ``table.md``,
``table.json`` and ``timing.md`` into the folder it names (:func:`pyvox.evaluate.compare`
does the work). Without curve support the fabric is the woven triangle-tube stand-in
(``fabric-mesh``), and the demo says so.
"""
import os

from .fileio import write_text

#: Demo sizes: leaf resolution, image edge, samples per pixel (ground truth: 4x).
RESOLUTION, WIDTH, SPP = 128, 128, 32


def timing_table(result):
    """Markdown table of where the time went: voxelization stages, LoD builds, renders."""
    v = result["voxelize"]
    st = v["stats"]
    lines = ["| step | seconds |", "| --- | ---: |",
             "| load primitives | %.2f |" % v["load_seconds"],
             "| voxelize (total, %d samples, %d voxels) | %.2f |" % (st.get("samples", 0), v["voxels"], v["seconds"])]
    for stage, s in st.get("device_seconds", {}).items():
        lines.append("| &nbsp; device: %s | %.3f |" % (stage, s))
    for stage, s in st.get("host_seconds", {}).items():
        lines.append("| &nbsp; host: %s | %.3f |" % (stage, s))
    seen = set()
    for r in result["rows"]:
        key = (r["method"], r["density"])
        if key not in seen:
            seen.add(key)
            lines.append("| LoD build %s / %s (%d levels) | %.2f |" % (r["method"], r["density"],
                                                                      result["settings"]["levels"], r["build_seconds"]))
    lines.append("| render ground truth (%d spp) | %.2f |" % (result["gt"]["spp"], result["gt"]["render_seconds"]))
    rs = [r["render_seconds"] for r in result["rows"]]
    lines.append("| render %d LoD images (%d spp), total | %.2f |" % (len(rs), result["settings"]["spp"], sum(rs)))
    floor = result.get("density_floor")
    if floor:
        per = [v["render_seconds"] for lv in floor["by_density"].values() for v in lv.values()]
        lines.append("| density floor: isotropic ground truth + %d level images | %.2f |" % (
            len(per), floor["gt_render_seconds"] + sum(per)))
    return "\n".join(lines) + "\n"


def run_demo(out="pyvox_demo", samples=None, device=None, resolution=RESOLUTION, width=WIDTH, spp=SPP,
             levels=3, progress=True):
    """Run the demo and write its outputs into ``out``.

    Parameters
    ----------
    out : str, output folder (created)
    samples : int or None, N: SGGX NDF samples per lobe of the LoD builder (default 32)
    device : OpenCL device index or name (see :func:`pyvox.select_device`)
    resolution : int, leaf voxels along the fabric's longest axis
    width : int, image edge in pixels
    spp : int, samples per pixel of the LoD images (the ground truth gets 4x)
    levels : int, coarse levels
    progress : bool, progress bars

    Returns
    -------
    int, 0 (the process exit status)
    """
    from . import evaluate, scenes
    sc = scenes.default_fabric()
    print("pyvox demo: scene %r: %s" % (sc.name, sc.description))
    if sc.name != "fabric":
        print("pyvox demo: this pyvox has no curve support (pyvox.Curves), so the demo's fabric is the woven "
              "triangle-tube stand-in instead of explicit fibers")
    lod_options = {} if samples is None else {"samples": int(samples)}
    result = evaluate.compare(sc, resolution=resolution, levels=levels, width=width, spp=spp, out=out,
                              lod_options=lod_options, device=device, progress=progress)
    timing = timing_table(result)
    write_text(os.path.join(out, "timing.md"), timing)
    print()
    print(evaluate.markdown(result))
    print(timing)
    print("pyvox demo: wrote the images, grid.png, table.md, table.json and timing.md to %s" % out)
    return 0
