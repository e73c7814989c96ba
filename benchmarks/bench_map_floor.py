"""The least a normal map's per-sample orientation can cost on this device, against the
time it may cost: the Damaged Helmet's lookups in a bare kernel, beside Open3D and pyvox.

``bench_map_cost.py`` prices the map inside the pipeline. This script asks what any
implementation must spend: a bare kernel ``map_floor`` walks the same sample set as the
emission (each triangle's ``tri_n`` points (``pv_lattice_point``), in chunks of 512 consecutive
points of one triangle, eight a step in ``float8``), and in mode

- ``place``: computes each point's barycentrics (pv_place8's operations) and XORs them
  into one word a chunk (nothing else: the base the lookup is measured from);
- ``lookup``: also runs ``emit.cl``'s own ``pv_map_orient8x`` on them (the bilinear taps of
  the packed map, the tangent frame, the normalization and the 32-bit octahedral word the
  volume's lobes are fitted from) and XORs the words.

No merge, no records, no orientation lists in memory, no fit of the words: what is left of
"each sample's orientation from the map" (145.6 M lookups at 512) with this lookup's
operations, its floor ``lookup - place``; the lists and the fit's per-sample terms come on
top of it. In the
same run, interleaved: Open3D (``VoxelGrid.create_from_triangle_mesh_within_bounds`` at
pyvox's voxel size), pyvox with ``conservative=True`` on the mesh loaded with
``normal_map=False`` (the same voxel set and samples), and on the mapped mesh. ``margin`` =
Open3D - no map: what the map may add for the mapped run to stay faster than Open3D.

    python benchmarks/bench_map_floor.py                      # 512
    python benchmarks/bench_map_floor.py --resolutions 256 512 --rounds 5

Prints a table and writes JSON. Needs ../shared/data.
"""
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import bench_voxelize_mesh as BM  # noqa: E402

MODES = ("place", "lookup")

FLOOR_SRC = r"""
/* ---- bench_map_floor.py: the map's per-sample work alone ---------------------------- */
__kernel void map_floor(const uint n_chunks, __global const uint *chunk_tri, __global const uint *chunk_j0,
                        __global const uint *tri_n, __global const float *tri_rot, __global const float *tri_uv,
                        __global const float *tri_tbn, __global const PV_TEXEL *nmap, const int map_w,
                        const int map_h, const int mode, __global uint *out)
{
    uint c = get_global_id(0);
    if (c >= n_chunks) return;
    const uint t = chunk_tri[c], j0 = chunk_j0[c], n = tri_n[t], m = min(512u, n - j0);
    const float fn = (float)n, rx = tri_rot[2 * t], ry = tri_rot[2 * t + 1];
    float8 UV[6], F[9];
    for (int k = 0; k < 6; ++k) UV[k] = (float8)(tri_uv[6 * t + k]);
    for (int k = 0; k < 9; ++k) F[k] = (float8)(tri_tbn[9 * t + k]);
    uint8 x = (uint8)(0u);
    const uint8 lane = (uint8)(0u, 1u, 2u, 3u, 4u, 5u, 6u, 7u);
    for (uint g = 0u; g < m; g += 8u) {
        uint8 d = (uint8)(g) + lane;
        int8 live = d < (uint8)(m);
        uint8 j = (uint8)(j0) + select((uint8)(0u), d, live);
        float8 u0 = pv_frac8((convert_float8(j) + 0.5f) / fn + rx);
        float8 u1 = pv_frac8(pv_lattice_u1_8(j, (uint8)(pv_lattice_bits(n))) + ry);
        float8 hx = 0.5f * u0, hy = 0.5f * u1;
        int8 up = u1 > u0;
        float8 b0 = up ? hx : u0 - hy, b1 = up ? u1 - hx : hy;
        if (mode == 0) { x ^= as_uint8(b0) ^ as_uint8(b1); continue; }
        x ^= pv_map_orient8x(b0, b1, UV, F, nmap, map_w, map_h, 0, (uint8)(0u));
    }
    uint4 h = x.lo ^ x.hi;
    out[c] = h.x ^ h.y ^ h.z ^ h.w;
}
"""


def _emit_options(mesh, res):
    """The build options the pipeline's emission takes for ``mesh`` at ``res`` (one run)."""
    import pyvox
    import pyvox.cl as CL
    seen, orig = [], CL.kernel

    def hook(ctx, program, name, options=()):
        if program == "emit":
            seen.append(tuple(options))
        return orig(ctx, program, name, options)

    CL.kernel = hook
    try:
        pyvox.voxelize(mesh, resolution=res, progress=False)
    finally:
        CL.kernel = orig
    if not seen:
        raise RuntimeError("the emission kernel was not built")
    return seen[0]


class Floor:
    """The bare kernel's inputs for ``mesh`` (one normal-mapped :class:`pyvox.Mesh`) at
    ``res``: the pipeline's triangles (split as it splits them), their sample counts
    (``pyvox.reference.voxelize.tri_prepare``, the kernel's), the map (packed as the
    pipeline packs it, or float), the chunks, and the kernel built with the emission's
    options."""

    def __init__(self, mesh, res):
        import pyopencl as cl
        import pyvox
        import pyvox.cl as CL
        from pyvox.reference import voxelize as R
        V = sys.modules["pyvox.voxelize"]
        nodes = V.MeshNodes([mesh], "normals")
        nodes.mat_base = 0
        grid = V.Grid(nodes.bbox(), res, 64)  # voxelize's default voxels_per_block
        tri, extra = nodes._assemble(grid, 0, 1)
        density = nodes.density(1.0)
        max_samples = int(min(2**31, np.ceil(0.5 * (grid.V / 2.0) ** 2 * density) + 1))  # MeshNodes.prepare's cap
        n, _ = R.tri_prepare(R.relative_triangles(tri)[0], density, max_samples)
        n = self.tri_n = n.astype(np.uint32)
        self.samples = int(n.sum(dtype=np.int64))
        per = (n.astype(np.int64) + 511) // 512
        self.chunk_tri = np.repeat(np.arange(len(n), dtype=np.uint32), per)
        first = np.repeat(np.cumsum(per) - per, per)
        self.chunk_j0 = ((np.arange(len(self.chunk_tri)) - first) * 512).astype(np.uint32)
        rot = np.random.default_rng(0).random((len(n), 2)).astype(np.float32)
        ctx = CL.context()
        self.queue = cl.CommandQueue(ctx)
        src = open(os.path.join(CL.kernel_dir(), "emit.cl")).read() + FLOOR_SRC
        prg = CL.build_source(ctx, src, "emit.cl + bench_map_floor", _emit_options(mesh, res))
        self.k = cl.Kernel(prg, "map_floor")
        mf = cl.mem_flags

        def buf(a):
            return cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a))
        nm = nodes.nmap
        self.nc = len(self.chunk_tri)
        self.args = (np.uint32(self.nc), buf(self.chunk_tri), buf(self.chunk_j0), buf(n), buf(rot),
                     buf(extra["uv"].astype(np.float32).reshape(-1, 6)), buf(extra["tbn"].astype(np.float32)),
                     buf(nodes.packed_map if nodes.packed_map is not None else np.asarray(nm, np.float32)),
                     np.int32(nm.shape[1]), np.int32(nm.shape[0]))
        self.out = cl.Buffer(ctx, mf.WRITE_ONLY, 4 * self.nc)

    def run(self, mode):
        """Seconds of one ``map_floor`` call in ``mode`` (one of ``MODES``)."""
        t = time.perf_counter()
        self.k(self.queue, (-(-self.nc // 64) * 64,), (64,), *self.args, np.int32(MODES.index(mode)), self.out).wait()
        return time.perf_counter() - t

    def chunk_words(self):
        """(chunks,) uint32: the last run's XOR of each chunk's words."""
        import pyopencl as cl
        h = np.empty(self.nc, np.uint32)
        cl.enqueue_copy(self.queue, h, self.out)
        return h


def _pyvox(mesh, res):
    import pyvox
    t = time.perf_counter()
    v = pyvox.voxelize(mesh, resolution=res, conservative=True, progress=False)
    return v, time.perf_counter() - t


def measure(path, res, rounds):
    """One row: the best seconds of each run, interleaved ``rounds`` times after an untimed one."""
    import pyvox
    mapped, flat = pyvox.Mesh.load(path), pyvox.Mesh.load(path, normal_map=False)
    fl = Floor(mapped, res)
    o3d_mesh = BM.open3d_mesh(path)
    best = {}
    grid = None
    runs = MODES + ("open3d", "no map", "map")
    for r in range(rounds + 1):
        for name in runs:
            if name in MODES:
                t = fl.run(name)
            elif name == "open3d":
                if grid is None:
                    continue
                _, t = BM.run_open3d(o3d_mesh, grid.voxel_size, (grid.origin, grid.origin + grid.dims * grid.voxel_size))
            else:
                v, t = _pyvox(flat if name == "no map" else mapped, res)
                if name == "map" and v.stats["samples"] != fl.samples:
                    raise RuntimeError("the floor's samples (%d) are not the pipeline's (%d)"
                                       % (fl.samples, v.stats["samples"]))
                grid = grid or v
            if r:
                best[name] = min(best.get(name, t), t)
    margin = best["open3d"] - best["no map"]
    return {"resolution": res, "samples": fl.samples, "chunks": fl.nc, "seconds": best,
            "lookup_floor_s": best["lookup"] - best["place"],
            "map_adds_s": best["map"] - best["no map"], "margin_s": margin}


def _cells(row):
    s, floor = row["seconds"], row["lookup_floor_s"]
    return (row["resolution"], "%.1f M" % (row["samples"] / 1e6), *("%.2f" % s[k] for k in MODES), "%.2f" % floor,
            "%.0f" % (row["samples"] / floor / 1e6), "%.2f" % s["open3d"], "%.2f" % s["no map"], "%.2f" % s["map"],
            "%.2f" % row["map_adds_s"], "%.2f" % row["margin_s"],
            "%.2f" % (floor / row["margin_s"]) if row["margin_s"] > 0 else "-")


def main(argv=None):
    import bench_map_cost as BC
    return BC.helmet_rows(argv, __doc__, "map_floor.json",
                          ("res", "samples", "place s", "lookup s", "lookup alone s", "M lookups/s", "Open3D s",
                           "no map s", "map s", "map adds s", "margin s", "lookup alone / margin"), measure, _cells)


if __name__ == "__main__":
    sys.exit(main())
