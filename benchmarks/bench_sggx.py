"""SGGX library benchmark: fit error against sample count, and sampler throughput.

1. Fit error. Exact NDF samples of known lobes (the C extension's sampler) are fitted
   back (the C extension's ``pv_sggx_fit``, float32); for each sample count N the table
   gives the largest principal-axis error (degrees) and the largest projected-area-ratio
   error over the lobes, as the median and the maximum over independent streams.
2. Throughput, side by side in one run: samples (or fitted directions) per second of
   numpy (float64, vectorized), the C extension (one thread) and the OpenCL kernel on the
   selected device (PoCL's CPU device by default; kernel time, data already on the
   device, and end to end with the copies), with their ratios.

    python benchmarks/bench_sggx.py [--quick] [--json benchmarks/results/sggx.json]

Prints both tables and writes them as JSON (atomically).
"""
import argparse
import json
import os
import platform
import sys
import time

import numpy as np
from scipy.spatial.transform import Rotation

from pyvox import native, rng, sggx
from pyvox.fileio import write_text

HERE = os.path.dirname(os.path.abspath(__file__))


def lobes():
    """The lobes whose fits are measured: named, float32-representable, rotated."""
    R = Rotation.random(4, random_state=7).as_matrix()
    out = {
        "anisotropic (1, 1/4, 1/100)": sggx.from_matrix(R[0] @ np.diag([1.0, 0.25, 0.01]) @ R[0].T),
        "surface a=0.3": sggx.from_normal(R[1][:, 2], 0.3),
        "fiber a=0.3": sggx.from_tangent(R[2][:, 2], 0.3),
        "surface a=0.05": sggx.from_normal(R[3][:, 2], 0.05),
    }
    return {k: v.astype(np.float32).astype(np.float64) for k, v in out.items()}


def ndf_samples_c(S, n, seed, lobe):
    key = np.tile(np.array([seed, lobe], dtype=np.uint32), (n, 1))
    return native.sggx("ndf_sample", np.broadcast_to(S, (n, 6)), key, np.arange(n, dtype=np.uint32))


def fit_error_table(counts, trials):
    rows = []
    L = lobes()
    for n in counts:
        ang, ratio, per_lobe = [], [], {}
        for t in range(trials):
            worst_a, worst_r = 0.0, 0.0
            for li, (name, S) in enumerate(L.items()):
                d = ndf_samples_c(S, n, 1000 + t, li)
                S_fit = native.fit(d, None, np.array([0, n]))[0].astype(np.float64)
                a, r = sggx.lobe_error(S, S_fit)
                per_lobe.setdefault(name, []).append((a, r))
                worst_a, worst_r = max(worst_a, a), max(worst_r, r)
            ang.append(worst_a)
            ratio.append(worst_r)
        rows.append({
            "N": n, "trials": trials,
            "axis_deg_median": float(np.median(ang)), "axis_deg_max": float(np.max(ang)),
            "area_ratio_median": float(np.median(ratio)), "area_ratio_max": float(np.max(ratio)),
            "per_lobe_median": {k: [float(np.median([x[0] for x in v])), float(np.median([x[1] for x in v]))]
                                for k, v in per_lobe.items()},
        })
    return rows


def _best(f, repeat):
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t)
    return best


def throughput_table(n, n_np, repeat):
    """samples/s for vndf, ndf_sample and fit (directions/s, segments of 64)."""
    import pyopencl as cl
    from pyvox.clsggx import SGGXKernels

    sk = SGGXKernels()
    dev = sk.ctx.devices[0]
    g = np.random.default_rng(0)
    S = sggx.from_normal(g.normal(size=(n, 3)), g.uniform(0.01, 1.0, n)).astype(np.float32)
    wi = g.normal(size=(n, 3))
    wi = (wi / np.linalg.norm(wi, axis=1, keepdims=True)).astype(np.float32)
    u = rng.rand4(1, 2, np.arange(n), 0, 0)[:, :2]
    key = np.stack([np.full(n, 3), np.arange(n) // 64], 1).astype(np.uint32)
    j = (np.arange(n) % 64).astype(np.uint32)
    seg = 64
    off = np.arange(0, n + 1, seg, dtype=np.uint32)
    off_np = np.arange(0, n_np + 1, seg)

    mf = cl.mem_flags
    buf = lambda a: cl.Buffer(sk.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a))
    bS, bwi, bu, bkey, bj, boff = buf(S), buf(wi), buf(u), buf(key), buf(j), buf(off)
    bout = cl.Buffer(sk.ctx, mf.WRITE_ONLY, n * 6 * 4)
    k_sample, k_ndf, k_fit = sk.prg.sggx_sample, sk.prg.sggx_sample_ndf, sk.prg.sggx_fit

    def run_cl(launch):
        def f():
            launch()
            sk.queue.finish()
        return f

    ops = {
        "vndf": dict(
            numpy=lambda: sggx.sample_vndf(S[:n_np], wi[:n_np], u[:n_np]),
            c=lambda: native.sggx("vndf", S, wi, u),
            cl=run_cl(lambda: k_sample(sk.queue, (n,), None, np.uint32(n), np.int32(0), bS, bwi, bu, bout)),
            cl_e2e=lambda: sk.sample("vndf", S, wi, u),
            items=n, items_np=n_np),
        "ndf_sample (exact, whole sphere)": dict(
            numpy=lambda: sggx.sample_ndf(S[:n_np // 64], 64, seed=3),
            c=lambda: native.sggx("ndf_sample", S, key, j),
            cl=run_cl(lambda: k_ndf(sk.queue, (n,), None, np.uint32(n), bS, bkey, bj, bout)),
            cl_e2e=lambda: sk.sample_ndf(S, key, j),
            items=n, items_np=(n_np // 64) * 64),
        "fit (directions, 64 a segment)": dict(
            numpy=lambda: sggx.fit(wi[:n_np], offsets=off_np),
            c=lambda: native.fit(wi, None, off),
            cl=run_cl(lambda: k_fit(sk.queue, (len(off) - 1,), None, np.uint32(len(off) - 1), bwi, None, boff, bout)),
            cl_e2e=lambda: sk.fit(wi, None, off),
            items=n, items_np=n_np),
    }
    rows = []
    for name, o in ops.items():
        o["cl"]()  # build and warm up
        o["cl_e2e"]()
        t = {b: _best(o[b], repeat) for b in ("numpy", "c", "cl", "cl_e2e")}
        rate = {"numpy": o["items_np"] / t["numpy"], "c": o["items"] / t["c"],
                "opencl": o["items"] / t["cl"], "opencl_with_copies": o["items"] / t["cl_e2e"]}
        rows.append({"op": name, "n": o["items"], "n_numpy": o["items_np"], "per_s": rate,
                     "c_over_numpy": rate["c"] / rate["numpy"],
                     "opencl_over_numpy": rate["opencl"] / rate["numpy"],
                     "opencl_over_c": rate["opencl"] / rate["c"]})
    device = "%s (%s, %d compute units)" % (dev.name.strip(), dev.platform.name.strip(), dev.max_compute_units)
    return rows, device


def print_tables(fit_rows, tp_rows, device):
    print("\nFit error against sample count (worst of %d lobes; median / max over %d streams)"
          % (len(lobes()), fit_rows[0]["trials"]))
    print("| N | axis error (deg) median | max | area-ratio error median | max |")
    print("| ---: | ---: | ---: | ---: | ---: |")
    for r in fit_rows:
        print("| %d | %.3f | %.3f | %.2f%% | %.2f%% |" % (
            r["N"], r["axis_deg_median"], r["axis_deg_max"], 100 * r["area_ratio_median"],
            100 * r["area_ratio_max"]))
    print("\nThroughput, items/s (OpenCL on %s)" % device)
    print("| op | numpy | C (1 thread) | OpenCL kernel | OpenCL + copies | C/numpy | OpenCL/numpy | OpenCL/C |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for r in tp_rows:
        p = r["per_s"]
        print("| %s | %.3g | %.3g | %.3g | %.3g | %.1fx | %.1fx | %.2fx |" % (
            r["op"], p["numpy"], p["c"], p["opencl"], p["opencl_with_copies"], r["c_over_numpy"],
            r["opencl_over_numpy"], r["opencl_over_c"]))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="reduced sizes (a smoke run)")
    ap.add_argument("--json", default=os.path.join(HERE, "results", "sggx.json"))
    args = ap.parse_args(argv)
    if args.quick:
        counts, trials, n, n_np, repeat = [100, 1000, 10_000, 100_000], 3, 1 << 18, 1 << 16, 2
    else:
        counts, trials, n, n_np, repeat = [100, 1000, 10_000, 100_000, 1_000_000], 8, 1 << 21, 1 << 18, 3
    t0 = time.perf_counter()
    fit_rows = fit_error_table(counts, trials)
    tp_rows, device = throughput_table(n, n_np, repeat)
    print_tables(fit_rows, tp_rows, device)
    out = {"benchmark": "sggx", "quick": args.quick, "device": device,
           "host": {"machine": platform.machine(), "cpus": os.cpu_count(), "python": sys.version.split()[0]},
           "fit_error": fit_rows, "throughput": tp_rows, "seconds": time.perf_counter() - t0}
    write_text(args.json, json.dumps(out, indent=1) + "\n")
    print("\nwrote %s (%.0f s)" % (args.json, out["seconds"]))


if __name__ == "__main__":
    main()
