"""LoD builder benchmark (issue 6): throughput, C against numpy, sampler cost, bytes per level.

1. Throughput: coarse voxels per second building LoD 1 of a dense synthetic woven volume
   (every leaf its own fiber lobe, so every coarse voxel gathers 8 distinct lobes: the
   builder's full work), for every method, N in
   {64, 256, 1024}, B in {8, 16, 32}, each distance, 1 and 2 threads; wall time (best of
   --reps) and CPU time, so a shared machine's load shows as the gap between the two.
2. The C builder against the numpy reference (pyvox.reference.lod), same volume cut to a
   small block, 1 thread, as a ratio.
3. The NDF samplers side by side: the builder's vectorized rounds, the same sampler one
   sample at a time, and pv_sggx_sample_ndf (VNDF-based), ns a sample and ratios.
4. Bytes per level per method over 3 levels: dense arrays (N x K lobes, float32 and 8-bit
   lobes) and compact (only the lobes in use, what adaptive K saves).

    python benchmarks/bench_lod.py [--quick] [--side 32] [--reps 2] [--json benchmarks/results/lod.json]

Prints the tables and writes them as JSON (atomically). Targets (issue 6, 2 cores):
sggxh N=256 >= 20k coarse voxels/s, closed-form distance >= 200k.
"""
import argparse
import json
import os
import platform
import time

# numpy's BLAS threads spin after a call and would compete with the builder's threads.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import numpy as np  # noqa: E402

from pyvox import lod, sggx  # noqa: E402
from pyvox.fileio import write_text  # noqa: E402
from pyvox.reference import lod as rlod  # noqa: E402
from pyvox.volume import SparseVolume  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
TARGETS = {"sggxh_N256_2threads": 20_000, "closed_2threads": 200_000}


def fabric_volume(side, seed=0):
    """A dense side^3 block woven like a fabric: layers 2 leaves thick alternate warp (x) and
    weft (y) fibers, 15% of the leaves hold binder fibers (z); each leaf its own fiber lobe
    (axis jittered by 0.1, roughness 0.1-0.4), counts 1..40, coverage 0.05..0.9. Every
    coarse voxel gathers 8 distinct lobes (the builder's full work), mostly of one family
    at level 1 and of two or three above, as in a real fabric."""
    rs = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)
    n = len(g)
    axis = np.where(((g[:, 2] // 2) % 2 == 0)[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    axis[rs.uniform(size=n) < 0.15] = [0.0, 0.0, 1.0]
    S = sggx.from_tangent(axis + rs.normal(scale=0.1, size=(n, 3)), rs.uniform(0.1, 0.4, n))
    return SparseVolume(g, S, rs.uniform(0.05, 0.9, (n, 3)), count=rs.integers(1, 41, n),
                        material=rs.integers(0, 3, n))


def timed(f, reps):
    """Best wall time and the CPU time (all threads) of that run."""
    best = (np.inf, np.inf)
    for _ in range(reps):
        w, c = time.perf_counter(), time.process_time()
        f()
        w, c = time.perf_counter() - w, time.process_time() - c
        if w < best[0]:
            best = (w, c)
    return best


def configs():
    for th in (1, 2):
        yield dict(method="average", threads=th)
        yield dict(method="sggxh", distance="closed", threads=th)
        for N in (64, 256, 1024):
            yield dict(method="fit", samples=N, threads=th)
            for dist in ("histogram", "sliced"):
                for B in (8, 16, 32):
                    yield dict(method="sggxh", distance=dist, samples=N, bins=B, threads=th)
        yield dict(method="sggxh", distance="histogram", samples=256, bins=16, tolerance=0.05, threads=th)


def throughput(vol, reps):
    m = len(lod.group(vol.coords, vol.dims)[0])
    lod.build_lod(vol, levels=1, samples=8, progress=False)   # warm-up: imports, first-touch pages
    rows = []
    for cfg in configs():
        w, c = timed(lambda: lod.build_lod(vol, levels=1, progress=False, **cfg), reps)
        rows.append(dict(cfg, coarse_voxels=m, wall_s=w, cpu_s=c, voxels_per_s=m / w, voxels_per_cpu_s=m / c))
    return rows


def reference_ratio(vol, side):
    small = SparseVolume(vol.coords[np.all(vol.coords < side, axis=1)],
                         vol.sggx[np.all(vol.coords < side, axis=1)],
                         vol.coverage[np.all(vol.coords < side, axis=1)],
                         count=vol.count[np.all(vol.coords < side, axis=1)])
    m = len(lod.group(small.coords, small.dims)[0])
    rows = []
    for cfg in (dict(method="average"), dict(method="fit"), dict(method="sggxh", distance="histogram"),
                dict(method="sggxh", distance="sliced"), dict(method="sggxh", distance="closed")):
        kw = dict(levels=1, samples=256, bins=16, **cfg)
        tr, _ = timed(lambda: rlod.build_lod(small, **kw), 1)
        tc, _ = timed(lambda: lod.build_lod(small, threads=1, progress=False, **kw), 3)
        rows.append(dict(cfg, coarse_voxels=m, numpy_s=tr, c_s=tc, speedup=tr / tc))
    return rows


def sampler_table(n_lobes=256, n=4096):
    rs = np.random.default_rng(3)
    S = np.concatenate([sggx.from_tangent(rs.normal(size=(n_lobes // 2, 3)), rs.uniform(0.1, 0.4, n_lobes // 2)),
                        sggx.from_normal(rs.normal(size=(n_lobes // 2, 3)), rs.uniform(0.1, 0.4, n_lobes // 2))])
    key = rs.integers(0, 2**32, (n_lobes, 2), dtype=np.uint64).astype(np.uint32)
    rows = []
    for name in lod.SAMPLERS:
        _, c = timed(lambda: lod.sample_ndf(S, n, key, name), 3)
        rows.append(dict(sampler=name, ns_per_sample=c / (n_lobes * n) * 1e9))
    base = rows[0]["ns_per_sample"]
    for r in rows:
        r["vs_builder"] = r["ns_per_sample"] / base
    return rows


def bytes_table(vol, levels):
    rows = []
    variants = [("average", dict(method="average")), ("fit", dict(method="fit")),
                ("sggxh K=3", dict(method="sggxh", max_lobes=3)),
                ("sggxh K=3 tol=0.05", dict(method="sggxh", max_lobes=3, tolerance=0.05)),
                ("sggxh K=3 closed", dict(method="sggxh", max_lobes=3, distance="closed")),
                ("sggxh K=3 closed tol=0.1", dict(method="sggxh", max_lobes=3, distance="closed", tolerance=0.1))]
    for name, kw in variants:
        pyr = lod.build_lod(vol, levels=levels, samples=256, bins=16, progress=False, **kw)
        for k, lev in enumerate(pyr.levels):
            used = (lev.weights > 0).sum(axis=1)
            rows.append(dict(method=name, level=k, voxels=len(lev), mean_lobes=float(used.mean()),
                             dense_bytes=lev.nbytes(), dense_bytes_8bit=lev.nbytes(encoded=True),
                             compact_bytes=int(len(lev) * 25 + used.sum() * 28),
                             compact_bytes_8bit=int(len(lev) * 25 + used.sum() * 10)))
    return rows


def cpu_name():
    try:
        with open("/proc/cpuinfo") as f:
            return next(l.split(":", 1)[1].strip() for l in f if l.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--side", type=int, default=32, help="leaf block edge (default 32: 4096 coarse voxels)")
    ap.add_argument("--reps", type=int, default=2, help="timed runs per configuration (best wall time)")
    ap.add_argument("--quick", action="store_true", help="side 12, 1 rep: checks the script runs")
    ap.add_argument("--json", default=os.path.join(HERE, "results", "lod.json"))
    a = ap.parse_args(argv)
    if a.quick:
        a.side, a.reps = 12, 1
    vol = fabric_volume(a.side)
    load0 = os.getloadavg()
    thr = throughput(vol, a.reps)
    ref = reference_ratio(vol, 8 if not a.quick else 4)
    smp = sampler_table(64 if a.quick else 256)
    byt = bytes_table(vol, 3)
    load1 = os.getloadavg()

    print("LoD 1 of a %d^3 fabric block (%d coarse voxels); %s, %d cores, load average %.1f -> %.1f"
          % (a.side, thr[0]["coarse_voxels"], cpu_name(), os.cpu_count(), load0[0], load1[0]))
    print("%-7s %-9s %5s %3s %4s %3s %9s %9s %12s %12s" % ("method", "distance", "N", "B", "tol", "thr",
                                                         "wall s", "cpu s", "vox/s", "vox/cpu-s"))
    for r in thr:
        print("%-7s %-9s %5s %3s %4s %3d %9.3f %9.3f %12.0f %12.0f" % (
            r["method"], r.get("distance", "-") if r["method"] == "sggxh" else "-",
            r.get("samples", "-") if r["method"] != "average" and r.get("distance") != "closed" else "-",
            r.get("bins", "-") if r["method"] == "sggxh" and r.get("distance") != "closed" else "-",
            r.get("tolerance", "-") or "-", r["threads"], r["wall_s"], r["cpu_s"], r["voxels_per_s"],
            r["voxels_per_cpu_s"]))

    def pick(**kw):
        return next(r for r in thr if all(r.get(k) == v for k, v in kw.items()) and r.get("tolerance") is None)
    hit = {"sggxh_N256_2threads": pick(method="sggxh", distance="histogram", samples=256, bins=16, threads=2),
           "closed_2threads": pick(method="sggxh", distance="closed", threads=2)}
    targets = {}
    for k, r in hit.items():
        one = pick(**{kk: r[kk] for kk in ("method", "distance", "samples", "bins") if kk in r}, threads=1)
        targets[k] = dict(target=TARGETS[k], voxels_per_s=r["voxels_per_s"],
                          voxels_per_cpu_s_x2=2 * one["voxels_per_cpu_s"], met=r["voxels_per_s"] >= TARGETS[k])
        print("target %-22s >= %7d vox/s: %9.0f wall (2 threads), %9.0f = 2 x 1-thread per CPU-s  %s"
              % (k, TARGETS[k], r["voxels_per_s"], 2 * one["voxels_per_cpu_s"], "met" if targets[k]["met"] else "MISSED"))

    print("\nC builder vs numpy reference (%d coarse voxels, N=256, B=16, 1 thread)" % ref[0]["coarse_voxels"])
    for r in ref:
        print("  %-7s %-9s numpy %8.3f s  C %8.5f s  speedup %7.0fx" % (
            r["method"], r.get("distance", "-"), r["numpy_s"], r["c_s"], r["speedup"]))
    print("\nNDF samplers (CPU ns a sample, 1 thread)")
    for r in smp:
        print("  %-8s %7.1f ns  x%.2f" % (r["sampler"], r["ns_per_sample"], r["vs_builder"]))
    print("\nBytes per level (compact: lobes in use only; 8-bit: 6-byte lobes, paper eq. 17)")
    print("  %-24s %5s %8s %6s %12s %12s %12s %12s" % ("method", "level", "voxels", "lobes", "dense", "dense 8bit",
                                                         "compact", "compact 8bit"))
    for r in byt:
        print("  %-24s %5d %8d %6.2f %12d %12d %12d %12d" % (
            r["method"], r["level"], r["voxels"], r["mean_lobes"], r["dense_bytes"], r["dense_bytes_8bit"],
            r["compact_bytes"], r["compact_bytes_8bit"]))

    print("\nREADME table (coarse voxels per second; CPU-s: per second of CPU time, 1 thread)\n")
    print("| method | distance | N | B | 1 thread | 2 threads | per CPU-s |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: |")
    for r1 in (r for r in thr if r["threads"] == 1 and r.get("bins", 16) == 16):
        r2 = next(r for r in thr if r["threads"] == 2 and all(r.get(k) == r1.get(k) for k in
                                                                ("method", "distance", "samples", "bins", "tolerance")))
        closed = r1.get("distance") == "closed"
        print("| %s | %s | %s | %s | %.0f | %.0f | %.0f |" % (
            r1["method"] + (" tol=%g" % r1["tolerance"] if r1.get("tolerance") else ""),
            r1.get("distance", "-") if r1["method"] == "sggxh" else "-",
            r1.get("samples", "-") if not closed else "-", r1.get("bins", "-") if not closed else "-",
            r1["voxels_per_s"], r2["voxels_per_s"], r1["voxels_per_cpu_s"]))

    out = {"machine": {"cpu": cpu_name(), "cores": os.cpu_count(),
                       "loadavg_start": load0, "loadavg_end": load1, "shared": True},
           "volume": {"side": a.side, "leaves": len(vol), "coarse_voxels": thr[0]["coarse_voxels"]},
           "reps": a.reps, "throughput": thr, "targets": targets, "reference": ref, "samplers": smp, "bytes": byt}
    write_text(a.json, json.dumps(out, indent=1))
    print("\nwrote %s" % a.json)


if __name__ == "__main__":
    main()
