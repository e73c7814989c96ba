"""The fiber phase's lobe choice (README, "The lobe mixture"): what the exact fiber
cross-section costs.

- `cross`: ``pv_fiber_cross`` (the C tracer's per-lobe area for the fiber phase, flake area x
  E|sin(wi, t)| by Ramanujan-Cantrell) over random lobes and directions, ns a call, beside
  the numpy reference ``pyvox.sggx.fiber_cross_section`` (eigenvalues and Carlson's R_G) and
  its largest relative difference from it;
- `renders`: fixed-level renders of SGGX-H pyramids (K = 3) of curve scenes with the fiber
  phase, the camera and light of ``pyvox compare``, best of --repeats, and each image's mean.
  Run the script under two builds (e.g. a worktree of the commit before) to compare rules:
  the renders and means print the same way, and a build without ``pv_fiber_cross`` skips
  the first part.

    python benchmarks/bench_fiber_cross.py                 # hair and scarf at 256
    python benchmarks/bench_fiber_cross.py --quick         # the procedural fabric at 64
"""
import argparse
import json
import os
import platform
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from bench_mixture import best  # noqa: E402  (best of n wall times, and the last result)
DATA = os.environ.get("PYVOX_DATA") or os.path.normpath(os.path.join(HERE, "..", "..", "shared", "data"))


def cross_part(n, repeats):
    from pyvox import sggx
    from pyvox.native import ext
    rs = np.random.default_rng(0)
    q, _ = np.linalg.qr(rs.normal(size=(n, 3, 3)))
    lam = 10.0 ** (-4.0 * rs.random((n, 3)))
    lam[:, 0] = 1.0
    S = sggx.from_matrix(np.einsum("nik,nk,njk->nij", q, lam, q)).astype(np.float32)
    w = rs.normal(size=(n, 3))
    w = (w / np.linalg.norm(w, axis=1, keepdims=True)).astype(np.float32)
    try:
        t_c, got = best(lambda: ext().tracer_sample("fiber_cross", S, w, None), repeats)
    except ValueError:  # a build before pv_fiber_cross
        return None
    S64 = S.astype(np.float64)
    t_np, want = best(lambda: sggx.flake_area(S64) * sggx.fiber_cross_section(S64, w), 1)
    rel = float(np.max(np.abs(got / want - 1)))
    return dict(lobes=n, c_ns=t_c / n * 1e9, numpy_ns=t_np / n * 1e9, max_rel=rel)


def render_part(name, res, size, spp, repeats):
    import pyvox
    from pyvox import evaluate
    from pyvox.scenes import get_scene
    sc = get_scene(name)
    prims = sc.primitives(DATA)
    vol = pyvox.voxelize(prims if len(prims) > 1 else prims[0], resolution=res, progress=False)
    pyr = pyvox.build_lod(vol, levels=3, method="sggxh", max_lobes=3, progress=False)
    cam, rargs = evaluate.view(sc, vol, size, size, 0, 2)
    rargs = dict(rargs, phase="fiber")
    rows = []
    for k in (1, 2, 3):
        pyvox.render(pyr, cam, spp=1, lod=k, progress=False, **rargs)  # warm: tables built
        t, img = best(lambda: pyvox.render(pyr, cam, spp=spp, lod=k, progress=False, **rargs), repeats)
        lv = pyr.levels[k]
        rows.append(dict(scene=name, resolution=res, level=k, voxels=len(lv), multi_lobe=int(((lv.weights > 0).sum(1) > 1).sum()),
                         render_s=t, mean=float(img[..., :3].mean())))
        r = rows[-1]
        print("| %s | %d | %d | %d | %d | %.3f | %.5f |" % (name, res, k, r["voxels"], r["multi_lobe"], t, r["mean"]),
              flush=True)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="+", default=["hair", "scarf"])
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--size", type=int, default=192)
    ap.add_argument("--spp", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--lobes", type=int, default=1 << 20, help="lobes for the per-call timing")
    ap.add_argument("--quick", action="store_true", help="the procedural fabric at 64, 48^2, 4 spp, one repeat")
    ap.add_argument("--json", default=os.path.join(HERE, "results", "fiber_cross.json"))
    a = ap.parse_args(argv)
    if a.quick:
        a.scenes, a.resolution, a.size, a.spp, a.repeats, a.lobes = ["fabric"], 64, 48, 4, 1, 1 << 14
    cross = cross_part(a.lobes, a.repeats)
    if cross:
        print("pv_fiber_cross: %.1f ns a lobe (numpy reference %.0f ns), largest relative difference %.2e over %d lobes"
              % (cross["c_ns"], cross["numpy_ns"], cross["max_rel"], cross["lobes"]))
    else:
        print("this build has no pv_fiber_cross (the rule before session 27): renders only")
    print("| scene | res | level | voxels | multi-lobe voxels | render s | image mean |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    rows = []
    for s in a.scenes:
        rows += render_part(s, a.resolution, a.size, a.spp, a.repeats)
    os.makedirs(os.path.dirname(os.path.abspath(a.json)), exist_ok=True)
    tmp = a.json + ".tmp"
    with open(tmp, "w") as f:
        json.dump(dict(cross=cross, rows=rows, machine=platform.platform(), python=sys.version.split()[0],
                       settings=dict(size=a.size, spp=a.spp, repeats=a.repeats, resolution=a.resolution)), f, indent=1)
    os.replace(tmp, a.json)
    print("wrote %s" % a.json)
    return dict(cross=cross, rows=rows)


if __name__ == "__main__":
    main()
