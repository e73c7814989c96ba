"""``pyvox demo``: the end-to-end job on built-in data.

Until the voxelizers and the renderer land, the demo exercises what exists: it selects
an OpenCL device, builds the SGGX kernels, draws exact NDF samples of three lobes on the
device, fits a lobe back to each sample set, compares with the C extension and numpy,
and writes ``summary.json`` to the output folder.
"""
import json
import os
import time

import numpy as np

from . import sggx
from .cl import devices, select_device
from .fileio import write_text


def _distinct_axis(lam):
    """Index of the eigenvalue farthest from the other two (its axis is well defined)."""
    gaps = [min(abs(lam[k] - lam[j]) for j in range(3) if j != k) for k in range(3)]
    return int(np.argmax(gaps))


def _angle_deg(a, b):
    c = abs(float(np.dot(a, b)) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return float(np.degrees(np.arccos(min(c, 1.0))))


def run_demo(out="pyvox_demo", samples=1 << 20, device=None):
    from .clsggx import SGGXKernels
    from . import native

    dev = select_device(device)
    print("pyvox demo: device %s (%s)" % (dev.name.strip(), dev.platform.name.strip()))
    t0 = time.perf_counter()
    k = SGGXKernels(dev)
    t_build = time.perf_counter() - t0
    print("  built sggx_batch.cl in %.2f s" % t_build)

    rs = np.random.default_rng(7)
    axis = rs.normal(size=3)
    axis /= np.linalg.norm(axis)
    lobes = {
        "fiber a=0.1": sggx.from_tangent(axis, 0.1),
        "surface a=0.2": sggx.from_normal(axis, 0.2),
        "anisotropic": sggx.from_axes(np.linalg.qr(rs.normal(size=(3, 3)))[0].T, np.array([1.0, 0.5, 0.1])),
    }
    rows = []
    n = int(samples)
    for i, (name, S) in enumerate(lobes.items()):
        Sb = np.broadcast_to(S.astype(np.float32), (n, 6))
        key = np.tile(np.array([[1, i]], dtype=np.uint32), (n, 1))
        j = np.arange(n, dtype=np.uint32)
        t0 = time.perf_counter()
        m_cl = k.sample_ndf(Sb, key, j)
        t_cl = time.perf_counter() - t0
        t0 = time.perf_counter()
        m_c = native.sggx("ndf_sample", Sb, key, j)
        t_c = time.perf_counter() - t0
        S_fit = k.fit(m_cl, None, np.array([0, n]))[0].astype(np.float64)
        lam0, vec0 = sggx.eigen(S)
        lam1, vec1 = sggx.eigen(S_fit)
        rows.append({
            "lobe": name,
            "samples": n,
            "opencl_samples_per_s": n / t_cl,
            "c_samples_per_s": n / t_c,
            "opencl_vs_c_max_abs": float(np.max(np.abs(m_cl - m_c))),
            "fit_axis_error_deg": _angle_deg(vec0[_distinct_axis(lam0)], vec1[_distinct_axis(lam0)]),
            "fit_sigma_ratio_error": float(np.max(np.abs(np.sqrt(lam1 / lam1[0]) / np.sqrt(lam0 / lam0[0]) - 1.0))),
        })
    print("  %-14s %12s %14s %14s %10s %10s" % ("lobe", "samples", "OpenCL M/s", "C M/s", "axis err", "sigma err"))
    for r in rows:
        print("  %-14s %12d %14.1f %14.1f %9.3fd %9.2f%%" % (
            r["lobe"], r["samples"], r["opencl_samples_per_s"] / 1e6, r["c_samples_per_s"] / 1e6,
            r["fit_axis_error_deg"], 100 * r["fit_sigma_ratio_error"]))
    summary = {"device": dev.name.strip(), "build_seconds": t_build, "lobes": rows,
               "devices": devices(),
               "note": "voxelization, LoD and rendering join the demo as their issues land"}
    path = os.path.join(out, "summary.json")
    write_text(path, json.dumps(summary, indent=2))
    print("pyvox demo: drew and refitted %d SGGX samples per lobe; wrote %s" % (n, path))
    return 0
