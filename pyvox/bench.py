"""``pyvox bench``: the voxelization table (paper Table 3 on this machine) from the benchmark scripts.

The scripts live in the source tree's ``benchmarks/`` folder (they are not installed with
the package): ``bench_voxelize_mesh.py`` (meshes, against Open3D and trimesh) and, with
curve support, ``bench_voxelize_fabric.py`` (the procedural fabrics of Table 3). Each
script exposes ``SCENES`` and ``main(argv)`` taking ``--scenes``, ``--resolutions`` (leaf
voxels along the longest axis) and ``--json``; this module picks their rows by scene and by
resolution written as the paper does, ``blocks x voxels per block`` (``32x64`` = 2048),
runs them, and merges their JSON into one table.
"""
import importlib.util
import json
import os
import sys
import tempfile

from .fileio import write_text

__all__ = ["SCRIPTS", "find_benchmarks", "parse_resolution", "run_bench"]

SCRIPTS = ("bench_voxelize_mesh.py", "bench_voxelize_fabric.py")
#: Block edge the scripts use when they take no ``--voxels-per-block`` (``pyvox.voxelize``'s default).
DEFAULT_VPB = 64


def find_benchmarks(folder=None):
    """The benchmarks folder: ``folder``, else ``./benchmarks``, else the one beside this source tree."""
    here = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "benchmarks")
    for cand in ([folder] if folder else ["benchmarks", here]):
        if os.path.isdir(cand) and any(os.path.exists(os.path.join(cand, s)) for s in SCRIPTS):
            return os.path.normpath(cand)
    raise ValueError("pyvox bench runs the scripts of the source tree's benchmarks/ folder (%s), which is not "
                     "here; run it from the repository root or pass --benchmarks DIR"
                     % (folder or "./benchmarks"))


def parse_resolution(text):
    """``"32x64"`` -> (32, 64): L1 blocks along the longest axis and voxels per block; a
    plain number ``"2048"`` -> (2048 // 64, 64) when divisible, else (1, 2048)."""
    t = str(text).lower().replace(" ", "")
    try:
        if "x" in t:
            a, b = (int(x) for x in t.split("x"))
        else:
            r = int(t)
            a, b = (r // DEFAULT_VPB, DEFAULT_VPB) if r % DEFAULT_VPB == 0 and r >= DEFAULT_VPB else (1, r)
    except ValueError:
        raise ValueError("resolution must be BLOCKSxVOXELS (e.g. 32x64) or a number, got %r" % (text,)) from None
    if a < 1 or b < 1 or a * b > 65536:
        raise ValueError("resolution %r must give 1..65536 voxels along the longest axis" % (text,))
    return a, b


def _load(path):
    spec = importlib.util.spec_from_file_location("pyvox_bench_" + os.path.basename(path)[:-3], path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def run_bench(scenes=None, resolutions=None, json_path=None, folder=None, quick=False, peers=True, log=print):
    """Run the voxelization benchmark scripts on the chosen rows and merge their tables.

    Parameters
    ----------
    scenes : list of str or None, scene names (each goes to the script that has it); None: all
    resolutions : list of str or None, ``"32x64"`` or plain numbers; None: each script's default
    json_path : str or None, where to write the merged JSON
    folder : str or None, the benchmarks folder (see :func:`find_benchmarks`)
    quick : bool, the scripts' reduced table (``--quick``)
    peers : bool, run the other voxelizers the scripts compare with
    log : callable

    Returns
    -------
    dict with ``scripts`` (each script's JSON) and ``rows`` (all rows, with ``script``)
    """
    folder = find_benchmarks(folder)
    res = [parse_resolution(r) for r in (resolutions or [])]
    merged = {"scripts": {}, "rows": [], "skipped": []}
    wanted = set(scenes or [])
    scripts = []
    for name in SCRIPTS:
        path = os.path.join(folder, name)
        if not os.path.exists(path):
            merged["skipped"].append("%s: not in %s" % (name, folder))
            continue
        scripts.append((name, open(path, encoding="utf-8").read(), _load(path)))
    missing = wanted - {s for _, _, mod in scripts for s in getattr(mod, "SCENES", [])}
    if missing:  # before any script runs, not after
        raise ValueError("no benchmark script has the scene(s) %s" % ", ".join(sorted(missing)))
    for name, source, mod in scripts:
        known = list(getattr(mod, "SCENES", []))
        pick = [s for s in known if s in wanted] if wanted else None
        if wanted and not pick:
            continue
        groups = {}
        for a, b in res:
            groups.setdefault(b, []).append(a * b)
        takes_vpb = "--voxels-per-block" in source
        if not takes_vpb and any(b != DEFAULT_VPB for b in groups):
            log("pyvox bench: %s takes no --voxels-per-block; it runs %s with its default block size"
                % (name, ", ".join("%dx%d" % r for r in res if r[1] != DEFAULT_VPB)))
            groups = {DEFAULT_VPB: sorted({a * b for a, b in res})}
        for vpb, rlist in (groups.items() if groups else [(None, None)]):
            with tempfile.TemporaryDirectory() as tmp:
                out = os.path.join(tmp, "out.json")
                argv = ["--json", out]
                if pick:
                    argv += ["--scenes"] + pick
                if rlist:
                    argv += ["--resolutions"] + [str(r) for r in rlist]
                if vpb is not None and takes_vpb:
                    argv += ["--voxels-per-block", str(vpb)]
                if quick:
                    argv.append("--quick")
                if not peers and "--no-peers" in source:
                    argv.append("--no-peers")
                log("pyvox bench: %s %s" % (name, " ".join(argv[2:])))
                sys.stdout.flush()
                rc = mod.main(argv)
                if rc:
                    raise RuntimeError("%s exited with status %s" % (name, rc))
                with open(out, encoding="utf-8") as f:
                    data = json.load(f)
            merged["scripts"].setdefault(name, []).append(data)
            for row in data.get("rows", []):
                merged["rows"].append(dict(row, script=name))
    if json_path:
        write_text(json_path, json.dumps(merged, indent=1, default=float))
        log("pyvox bench: wrote %s" % json_path)
    return merged


def summary_table(merged):
    """Markdown: one line per row with the columns every script reports."""
    lines = ["| script | scene | resolution | samples | voxels | seconds | M samples/s | peak MiB |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in merged["rows"]:
        lines.append("| %s | %s | %s | %s | %s | %.2f | %.1f | %.0f |" % (
            r["script"].replace("bench_voxelize_", "").replace(".py", ""), r.get("scene", "?"),
            r.get("resolution", "?"), r.get("samples", "?"), r.get("voxels", "?"), r.get("seconds", float("nan")),
            r.get("samples_per_s", float("nan")) / 1e6, r.get("peak_device_bytes", float("nan")) / 2 ** 20))
    return "\n".join(lines) + "\n"
