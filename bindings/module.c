/* module.c: the pyvox._ext method table. */
#define PYVOX_EXT_MAIN
#include "ext.h"

static PyMethodDef methods[] = {
    {"merge_runs", pv_merge_runs, METH_VARARGS,
     "merge_runs(lins, fields, out_lin, outs): k-way merge of voxel runs sorted by linear index "
     "(pyvox/voxelize.py); optional out_coords, X, Y: coordinates from the keys"},
    {"order_by_lin", pv_order_by_lin, METH_VARARGS,
     "order_by_lin(lin, X, order) -> bool: sorting permutation by grid rows (False: rows too sparse)"},
    {"unpack_coverage", pv_unpack_coverage, METH_VARARGS,
     "unpack_coverage(covocc, coverage, occupancy): per-axis coverage and occupancy from coverage.cl's packed counts"},
    {"curve_bounds", pv_curve_bounds, METH_VARARGS,
     "curve_bounds(points, radius, index, lo, hi): grown Bezier-control box of Catmull-Rom spans, "
     "lo/hi updated in place (pyvox/voxelize_curves.py)"},
    {"curve_span_rows", pv_curve_span_rows, METH_VARARGS,
     "curve_span_rows(points, radius, index, origin, h, V, nb, out): (4, S) int16 block rows a span can meet"},
    {"curve_zero_spans", pv_curve_zero_spans, METH_VARARGS,
     "curve_zero_spans(points, index, out[, threads]) -> n: zero-length spans, rewritten as four times p1 in out"},
    {"curve_transport", pv_curve_transport, METH_VARARGS,
     "curve_transport(points, tangents, counts, offsets, normals[, threads]): rotation-minimising normals"},
    {"curve_row_counts", pv_curve_row_counts, METH_VARARGS,
     "curve_row_counts(rows, NBY, counts): spans meeting each block row, added to counts"},
    {"curve_shard_lists", pv_curve_shard_lists, METH_VARARGS,
     "curve_shard_lists(rows, NBY, starts) -> (offsets, spans): the spans of each shard of block rows"},
    {"curve_subset_points", pv_curve_subset_points, METH_VARARGS,
     "curve_subset_points(index, spans, remap, local, pid) -> count: the points a span subset uses"},
    {"curve_segment_table", pv_curve_segment_table, METH_VARARGS,
     "curve_segment_table(counts, offsets, closed, phantom, index, curve[, threads]): the (S, 4) control "
     "indices and curve ids of Catmull-Rom spans (pyvox/curves.py _segment_table)"},
    {"curve_to_grid", pv_curve_to_grid, METH_VARARGS,
     "curve_to_grid(points, radius, origin, h, cp, rad[, threads[, V, corg]]): float32 grid coordinates "
     "((p - origin) / h and r / h in float64); with V and corg, each chunk of 8 points from its origin cell"},
    {"mixture_weights", pv_mixture_weights, METH_VARARGS,
     "mixture_weights(lobes, weights, out): weights / flake area of each lobe (pyvox.render.mixture_weights)"},
    {"longest_edges", pv_longest_edges, METH_VARARGS,
     "longest_edges(tri, out): (m,) longest edge of (m, 3, 3) float64 triangles (voxelize._longest_edges)"},
    {"mesh_to_grid", pv_mesh_to_grid, METH_VARARGS,
     "mesh_to_grid(vertices, faces, origin, h, tri): (m, 3, 3) float64 grid-space corners (voxelize.Grid.to_grid, np.take)"},
    {"pack_triangles", pv_pack_triangles, METH_VARARGS,
     "pack_triangles(tri, out): (m, 12) float32 kernel triangles from their origin cells (voxelize._pack_triangles)"},
    {"plan_cells", pv_plan_cells, METH_VARARGS,
     "plan_cells(tri, n, sizes, grow, out): each triangle's grown-cell bound at each size (MeshNodes.plan_bounds)"},
    {"block_samples", pv_block_samples, METH_VARARGS,
     "block_samples(node_list, block_off, node_n, out): each block's samples over its (node, block) pairs"},
    {"batch_nodes", pv_batch_nodes, METH_VARARGS,
     "batch_nodes(node_list, block_off, bounds, m) -> (offsets, nodes): each batch's distinct nodes, ascending"},
    {"philox4x32", pv_batch_philox, METH_VARARGS,
     "philox4x32(counter (n,4) uint32, key (n,2) uint32) -> (n,4) uint32"},
    {"sggx", pv_batch_sggx, METH_VARARGS,
     "sggx(op: str, *arrays) -> array: batch calls of pv/sggx.h functions (tests)"},
    {"render", pv_tracer_render, METH_VARARGS,
     "render(levels, cam, ints, flts, env_map, env_marg, env_cond, albedo, out, progress): path tracer "
     "(pyvox/render.py packs the arguments; see tracer_py.c)"},
    {"tracer_probe", pv_tracer_probe, METH_VARARGS,
     "tracer_probe(op, <scene>, origins, dirs, n_samples) -> (n,) transmittance estimates (tests)"},
    {"tracer_sample", pv_tracer_sample, METH_VARARGS,
     "tracer_sample(op, a0, a1, a2): batch calls of the tracer's samplers (tests)"},
    {"lod_level", pv_lod_level, METH_VARARGS,
     "lod_level(inputs, outputs, p0, p1, method, distance, density, K, N, B, tolerance, seed, "
     "level, threads): build coarse voxels [p0, p1) of one LoD level (see pyvox/lod.py)"},
    {"lod_distance", pv_lod_distance, METH_VARARGS,
     "lod_distance(kind, a, b, bins) -> float: the SGGX-H lobe distances (tests)"},
    {"lod_sample", pv_lod_sample, METH_VARARGS,
     "lod_sample(S, keys, n, mode) -> (L, n, 3) float32: the LoD NDF samplers (tests, benchmarks)"},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef moduledef = {PyModuleDef_HEAD_INIT, "_ext",
                                       "C kernels of pyvox (shared pv/*.h headers).", -1, methods};

PyMODINIT_FUNC PyInit__ext(void)
{
    import_array();
    return PyModule_Create(&moduledef);
}
