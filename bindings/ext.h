/* ext.h: what every C file of the pyvox._ext module includes.
 *
 * The module is split by concept (module.c: the method table; batch.c: thin batch
 * wrappers of the shared headers for tests; lod.c: the LoD builder). numpy's C API needs one unique symbol.
 */
#ifndef PYVOX_EXT_H
#define PYVOX_EXT_H
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#define PY_ARRAY_UNIQUE_SYMBOL pyvox_ARRAY_API
#ifndef PYVOX_EXT_MAIN
#define NO_IMPORT_ARRAY
#endif
#include <numpy/arrayobject.h>

/* Contiguous array of dtype `type` from any object, or NULL with an exception set. */
static inline PyArrayObject *pv_array(PyObject *obj, int type)
{
    return (PyArrayObject *)PyArray_FROMANY(obj, type, 0, 0, NPY_ARRAY_C_CONTIGUOUS | NPY_ARRAY_ALIGNED);
}

/* fn(parts + t * size) for t = 0 .. T - 1 (T <= 64), parts 1 .. T - 1 on threads of their
 * own (bindings/merge.c). */
void pv_run_parts(void *(*fn)(void *), void *parts, size_t size, int T);

PyObject *pv_batch_philox(PyObject *self, PyObject *args);
PyObject *pv_batch_sggx(PyObject *self, PyObject *args);
PyObject *pv_tracer_render(PyObject *self, PyObject *args);
PyObject *pv_tracer_probe(PyObject *self, PyObject *args);
PyObject *pv_tracer_sample(PyObject *self, PyObject *args);
PyObject *pv_lod_level(PyObject *self, PyObject *args);
PyObject *pv_lod_distance(PyObject *self, PyObject *args);
PyObject *pv_lod_sample(PyObject *self, PyObject *args);
PyObject *pv_merge_runs(PyObject *self, PyObject *args);
PyObject *pv_curve_bounds(PyObject *self, PyObject *args);
PyObject *pv_order_by_lin(PyObject *self, PyObject *args);
PyObject *pv_unpack_coverage(PyObject *self, PyObject *args);
PyObject *pv_longest_edges(PyObject *self, PyObject *args);
PyObject *pv_mixture_weights(PyObject *self, PyObject *args);
PyObject *pv_plan_cells(PyObject *self, PyObject *args);
PyObject *pv_mesh_to_grid(PyObject *self, PyObject *args);
PyObject *pv_pack_triangles(PyObject *self, PyObject *args);
PyObject *pv_curve_span_rows(PyObject *self, PyObject *args);
PyObject *pv_curve_row_counts(PyObject *self, PyObject *args);
PyObject *pv_curve_transport(PyObject *self, PyObject *args);
PyObject *pv_curve_zero_spans(PyObject *self, PyObject *args);
PyObject *pv_curve_shard_lists(PyObject *self, PyObject *args);
PyObject *pv_curve_subset_points(PyObject *self, PyObject *args);
PyObject *pv_curve_segment_table(PyObject *self, PyObject *args);
PyObject *pv_curve_to_grid(PyObject *self, PyObject *args);
PyObject *pv_block_samples(PyObject *self, PyObject *args);
PyObject *pv_batch_nodes(PyObject *self, PyObject *args);

#endif
