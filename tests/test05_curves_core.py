"""Curves: validation, the segment table the kernel reads, bounds, frames, and the reference spans."""
import numpy as np
import pytest

from pyvox.curves import Curves
from pyvox.reference import curves as ref


def _segments_loop(counts, closed, ends="duplicate"):
    """The segment table written as the plain per-curve loop."""
    rows, cid, o = [], [], 0
    for c, (n, cl) in enumerate(zip(counts, closed)):
        if cl:
            for k in range(n):
                rows.append([o + (k - 1 + j) % n for j in range(4)])
                cid.append(c)
        elif ends == "phantom":
            for k in range(n - 3):
                rows.append([o + k + j for j in range(4)])
                cid.append(c)
        else:
            for k in range(n - 1):
                rows.append([o + min(max(k - 1 + j, 0), n - 1) for j in range(4)])
                cid.append(c)
        o += n
    return np.array(rows, np.int32).reshape(-1, 4), np.array(cid, np.int32)


def _random_curves(rs, n_curves=12, ends="duplicate", **kw):
    counts = rs.integers(4 if ends == "phantom" else 2, 9, n_curves)
    closed = (rs.random(n_curves) < 0.4) & (counts >= 3)
    pts = np.cumsum(rs.normal(size=(counts.sum(), 3)), axis=0)
    return Curves(pts, counts, rs.random(n_curves) * 0.1, closed=closed, ends=ends, **kw)


@pytest.mark.parametrize("ends", ["duplicate", "phantom"])
def test_segment_table_matches_loop(rs, ends):
    for _ in range(5):
        c = _random_curves(rs, ends=ends)
        idx, cid = c.segments()
        want_idx, want_cid = _segments_loop(c.counts, c.closed, ends)
        assert idx.dtype == np.int32 and cid.dtype == np.int32
        np.testing.assert_array_equal(idx, want_idx)
        np.testing.assert_array_equal(cid, want_cid)
        assert c.n_segments == idx.shape[0] == int(c.segment_counts.sum())


def test_sizes_and_radius_forms(rs):
    pts = rs.normal(size=(7, 3))
    c = Curves(pts, [3, 4], 0.5)
    assert (c.n_curves, c.n_points, c.n_segments) == (2, 7, 5)
    np.testing.assert_array_equal(c.offsets, [0, 3, 7])
    np.testing.assert_array_equal(Curves(pts, [3, 4], [0.1, 0.2]).radius, np.float32([0.1] * 3 + [0.2] * 4))
    per_point = np.linspace(0, 1, 7)
    np.testing.assert_allclose(Curves(pts, [3, 4], per_point).radius, per_point, rtol=1e-6)
    assert Curves(pts, [3, 4], 0.5, closed=True).n_segments == 7
    assert Curves(pts, [3, 4], 0.5, closed=[True, False]).n_segments == 6


@pytest.mark.parametrize("kwargs,match", [
    (dict(counts=[1, 6]), "curve 0 has 1 point"),
    (dict(counts=[3, 3]), "sum to 6 but there are 7"),
    (dict(counts=[3, 2, 2], radius=[0.1, -0.2, 0.1]), "radius of curve 1"),
    (dict(radius=np.r_[np.zeros(5), np.nan, 0.0]), "radius of point 5"),
    (dict(radius=-1.0), "radius must be finite and >= 0"),
    (dict(radius=np.inf), "radius must be finite"),
    (dict(radius=np.zeros(4)), "radius must be a scalar"),
    (dict(normals=np.zeros((6, 3))), "normals must be"),
    (dict(material_ids=[0, -1]), "material_ids\\[1\\] is negative"),
    (dict(closed=[True, False, True]), "closed must be"),
    (dict(counts=[3, 4], ends="phantom"), "open curve 0 has 3 points"),
    (dict(counts=[2, 5], closed=True), "closed curve 0 has 2 points"),
    (dict(ends="clamped"), "ends must be one of"),
])
def test_bad_input_names_the_culprit(rs, kwargs, match):
    args = dict(points=rs.normal(size=(7, 3)), counts=[3, 4], radius=0.1)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        Curves(**args)


def test_nan_point_names_point_and_curve(rs):
    pts = rs.normal(size=(7, 3))
    pts[4, 1] = np.nan
    with pytest.raises(ValueError, match="point 4 \\(curve 1\\) is NaN"):
        Curves(pts, [3, 4], 0.1)
    with pytest.raises(ValueError, match="points must be"):
        Curves(rs.normal(size=(7, 2)), [3, 4], 0.1)


def test_catmull_rom_interpolates_with_central_tangents(rs):
    p = rs.normal(size=(4, 3))
    np.testing.assert_allclose(ref.catmull_rom(*p, 0.0), p[1], atol=1e-12)
    np.testing.assert_allclose(ref.catmull_rom(*p, 1.0), p[2], atol=1e-12)
    np.testing.assert_allclose(ref.catmull_rom_derivative(*p, 0.0), (p[2] - p[0]) / 2, atol=1e-12)
    np.testing.assert_allclose(ref.catmull_rom_derivative(*p, 1.0), (p[3] - p[1]) / 2, atol=1e-12)
    t, h = 0.37, 1e-6
    fd = (ref.catmull_rom(*p, t + h) - ref.catmull_rom(*p, t - h)) / (2 * h)
    np.testing.assert_allclose(ref.catmull_rom_derivative(*p, t), fd, atol=1e-6)


def test_spans_join_with_c1_continuity_and_closed_curves_wrap(rs):
    c = _random_curves(rs, 20)
    pos, tan, _, _, cid = ref.evaluate(c, [0.0, 1.0])
    idx, _ = c.segments()
    p = c.points.astype(np.float64)
    d0 = ref.catmull_rom_derivative(*(p[idx[:, k]] for k in range(4)), 0.0)
    d1 = ref.catmull_rom_derivative(*(p[idx[:, k]] for k in range(4)), 1.0)
    same_curve = cid[1:] == cid[:-1]
    np.testing.assert_allclose(pos[1:, 0][same_curve], pos[:-1, 1][same_curve], atol=1e-5)
    np.testing.assert_allclose(d0[1:][same_curve], d1[:-1][same_curve], atol=1e-5)
    for k in np.flatnonzero(c.closed):
        rows = np.flatnonzero(cid == k)
        np.testing.assert_allclose(pos[rows[-1], 1], pos[rows[0], 0], atol=1e-5)
        np.testing.assert_allclose(d1[rows[-1]], d0[rows[0]], atol=1e-5)


def test_evenly_spaced_line_is_sampled_linearly(rs):
    d = rs.normal(size=3)
    pts = np.outer(np.arange(6), d) + 3.0
    c = Curves(pts, [6], 0.1)
    t = ref.subdivision_parameters(60)
    pos, tan, normal, radius, _ = ref.evaluate(c, t)
    # Duplicated end points slow the end spans, so check the inner spans exactly.
    want = 3.0 + (np.arange(1, 4)[:, None] + t[None, :])[..., None] * d
    np.testing.assert_allclose(pos[1:4], want, atol=1e-5)
    np.testing.assert_allclose(tan, np.broadcast_to(d / np.linalg.norm(d), tan.shape), atol=1e-6)
    np.testing.assert_allclose(np.sum(normal * tan, axis=-1), 0, atol=1e-6)
    np.testing.assert_allclose(radius, 0.1, rtol=1e-6)


def test_segment_bounds_contain_dense_samples(rs):
    c = _random_curves(rs, 30)
    lo, hi = c.segment_bounds()
    pos, _, _, radius, _ = ref.evaluate(c, np.linspace(0, 1, 101))
    assert np.all(pos - radius[..., None] >= lo[:, None, :] - 1e-5)
    assert np.all(pos + radius[..., None] <= hi[:, None, :] + 1e-5)
    box = c.bbox
    assert np.all(box[0] <= lo.min(axis=0)) and np.all(box[1] >= hi.max(axis=0))


def test_transport_matches_reference_loop_and_is_orthonormal(rs):
    c = _random_curves(rs, 25)
    got = c.frame_normals().astype(np.float64)
    want = ref.transport_normals(c)
    np.testing.assert_allclose(got, want, atol=1e-5)
    t = c.point_tangents()
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    np.testing.assert_allclose(np.sum(got * t, axis=1), 0, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1, atol=1e-5)


def test_transport_walk_in_c_gives_the_numpy_bits(rs):
    # the walk along each curve moved to C (one 100k-point curve: 6.0 s in the numpy loop);
    # the same double operations in the same order: the same bits, closed curves, repeated
    # points (zero steps) and axis-aligned tangents (the fallbacks) included
    from pyvox import curves as C
    pts = [rs.normal(size=(n, 3)).cumsum(axis=0) for n in (2, 7, 40, 300)]
    pts.append(np.repeat(np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0]]), 3, axis=0))  # repeats, axis steps
    c = Curves(np.concatenate(pts), [len(p) for p in pts], 0.01, closed=[False, True, False, True, False])
    args = (c.points.astype(np.float64), None, c.counts, c.offsets, c.closed)
    t = c.point_tangents().astype(np.float64)
    t = C._unit(t, fallback=np.tile([1.0, 0, 0], (len(t), 1)))
    args = (args[0], t) + args[2:]
    a, b = C.parallel_transport(*args), C.parallel_transport_numpy(*args)
    assert a.tobytes() == b.tobytes()


def test_transport_on_a_closed_helix_closes_without_a_jump():
    # A closed curve with torsion: the raw transport frame comes back twisted.
    s = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    pts = np.stack([(2 + 0.5 * np.cos(5 * s)) * np.cos(s), (2 + 0.5 * np.cos(5 * s)) * np.sin(s),
                    0.5 * np.sin(5 * s)], axis=1)
    c = Curves(pts, [200], 0.01, closed=True)
    n = c.frame_normals().astype(np.float64)
    steps = np.arccos(np.clip(np.sum(n * np.roll(n, -1, axis=0), axis=1), -1, 1))
    assert steps[-1] < 2 * np.median(steps) + 1e-3


def test_given_normals_are_made_perpendicular(rs):
    pts = np.cumsum(rs.normal(size=(10, 3)), axis=0)
    c = Curves(pts, [10], 0.1, normals=np.tile([0.0, 0.0, 1.0], (10, 1)))
    n = c.frame_normals().astype(np.float64)
    t = c.point_tangents()
    np.testing.assert_allclose(np.sum(n * t, axis=1), 0, atol=1e-5)
    assert np.all(n[:, 2] > 0)


def test_resample_keeps_points_on_the_spline(rs):
    c = _random_curves(rs, 10)
    d = c.resample(5)
    pos, _, _, _, _ = ref.evaluate(c, np.arange(5) / 5)
    _, cid = c.segments()
    for k in range(c.n_curves):
        want = pos[cid == k].reshape(-1, 3)
        got = d.points[d.offsets[k]:d.offsets[k + 1]]
        if not c.closed[k]:
            want = np.vstack([want, c.points[c.offsets[k + 1] - 1]])
        np.testing.assert_allclose(got, want, atol=1e-5)
    np.testing.assert_array_equal(d.closed, c.closed)


def test_subset_and_concatenate_round_trip(rs):
    c = _random_curves(rs, 9)
    parts = [c.subset([0, 1, 2]), c.subset(np.arange(3, 9))]
    assert Curves.concatenate(parts) == c
    assert c.subset([4]).n_points == c.counts[4]
    with pytest.raises(ValueError, match="curve id 9 out of range"):
        c.subset([9])
    # a bool mask picks the curves it marks (it was cast to ids 0 and 1, silently)
    mask = np.zeros(9, bool)
    mask[[2, 3, 7]] = True
    assert c.subset(mask) == c.subset([2, 3, 7])
    with pytest.raises(ValueError, match="mask must have shape"):
        c.subset(mask[:5])
    with pytest.raises(TypeError, match="integers or a bool mask"):
        c.subset([1.7])


def _many_curves(rs, ends):
    """~120 K spans (the C helpers cut work into threads from 65536 rows on)."""
    counts = rs.integers(4 if ends == "phantom" else 2, 80, 3000)
    closed = (rs.random(3000) < 0.3) & (counts >= 3)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return counts.astype(np.int64), offsets, closed


@pytest.mark.parametrize("ends", ["duplicate", "phantom"])
def test_segment_table_in_c_equals_numpy_for_any_thread_count(rs, ends):
    from pyvox import _ext
    from pyvox.curves import _segment_table, _segment_table_numpy
    counts, offsets, closed = _many_curves(rs, ends)
    want_idx, want_cid = _segment_table_numpy(counts, offsets, closed, ends)
    assert len(want_idx) > 65536
    idx, cid = _segment_table(counts, offsets, closed, ends)
    np.testing.assert_array_equal(idx, want_idx)
    np.testing.assert_array_equal(cid, want_cid)
    for threads in (1, 2, 3, 7):
        i2, c2 = np.full_like(want_idx, -1), np.full_like(want_cid, -1)
        _ext.curve_segment_table(counts, offsets, closed, ends == "phantom", i2, c2, threads)
        assert np.array_equal(i2, want_idx) and np.array_equal(c2, want_cid)
    with pytest.raises(ValueError, match="spans, index has"):
        _ext.curve_segment_table(counts, offsets, closed, ends == "phantom", want_idx[:-1].copy(), None)
    bad = counts.copy()
    bad[5] = 1
    with pytest.raises(ValueError, match="curve 5 has 1 points"):
        _ext.curve_segment_table(bad, offsets, closed, ends == "phantom", want_idx.copy(), None)


def test_grid_coordinates_in_c_equal_the_numpy_expression(rs):
    # CurveNodes.prepare's float32 grid coordinates: (p - origin) / h and r / h in float64,
    # rounded once; the C form on any number of threads gives the same bits
    from pyvox import _ext
    from pyvox.voxelize_curves import to_grid32
    P = 100_003
    pts = (rs.normal(size=(P, 3)) * 10 ** rs.uniform(-4, 4, (P, 1)) + 1e3).astype(np.float32)
    rad = (rs.random(P) * 10 ** rs.uniform(-6, 0, P)).astype(np.float32)
    origin, h = np.array([999.3, -2.5e3, 1e-7]), 0.0123456789
    want_cp = to_grid32(pts, origin, h)
    want_r = (rad.astype(np.float64) / h).astype(np.float32)
    for threads in (1, 2, 5):
        cp, r = np.empty_like(want_cp), np.empty_like(want_r)
        _ext.curve_to_grid(pts, rad, origin, h, cp, r, threads)
        assert np.array_equal(cp, want_cp) and np.array_equal(r, want_r)
    with pytest.raises(ValueError, match="h > 0"):
        _ext.curve_to_grid(pts, rad, origin, 0.0, cp, r)
    # the kernels' form: every chunk of CP_CHUNK points from its origin cell, a multiple of V
    from pyvox.voxelize_curves import CP_CHUNK, to_grid_cells
    for V in (4, 64):
        want_cp, want_o = to_grid_cells(pts, origin, h, V)
        assert want_o.shape == (-(-P // CP_CHUNK), 3) and not (want_o % V).any()
        # from the cell the points are within the chunk's own extent, and put back they are
        # the absolute coordinates to float32's rounding of that extent
        back = want_cp.astype(np.float64) + np.repeat(want_o, CP_CHUNK, axis=0)[:P]
        g = (pts.astype(np.float64) - origin) / h
        starts = np.arange(0, P, CP_CHUNK)
        ext = np.repeat(np.maximum.reduceat(g, starts) - np.minimum.reduceat(g, starts), CP_CHUNK, axis=0)[:P]
        assert np.all(want_cp >= 0) and np.all(want_cp <= (ext + V) * (1 + 2.0**-23))
        assert np.all(np.abs(back - g) <= np.spacing(np.float32(ext + V)))
        for threads in (1, 2, 5):
            cp, r, o = np.empty_like(want_cp), np.empty_like(want_r), np.empty_like(want_o)
            _ext.curve_to_grid(pts, rad, origin, h, cp, r, threads, V, o)
            assert np.array_equal(cp, want_cp) and np.array_equal(o, want_o) and np.array_equal(r, want_r)
    with pytest.raises(ValueError, match="corg"):
        _ext.curve_to_grid(pts, rad, origin, h, cp, r, 1, 4, np.empty((3, 3), np.int32))


def test_curve_bounds_do_not_depend_on_threads(rs):
    from pyvox import _ext
    from pyvox.curves import _segment_table
    counts, offsets, closed = _many_curves(rs, "duplicate")
    pts = np.cumsum(rs.normal(size=(int(offsets[-1]), 3)), 0).astype(np.float32)
    rad = rs.uniform(0, 0.5, len(pts)).astype(np.float32)
    idx, _ = _segment_table(counts, offsets, closed, "duplicate")
    boxes = []
    for threads in (1, 2, 3):
        lo, hi = np.full(3, np.inf, np.float32), np.full(3, -np.inf, np.float32)
        _ext.curve_bounds(pts, rad, idx, lo, hi, threads)
        boxes.append(np.concatenate([lo, hi]))
    assert all(np.array_equal(b, boxes[0]) for b in boxes) and np.all(np.isfinite(boxes[0]))


def test_extreme_and_odd_inputs_are_named(rs):
    # audit helper-20 F8-F10, F12: values past uint32 / float32 wrapped or read as NaN, odd
    # types were taken or failed in numpy, and arrays edited in place skipped every check
    pts = rs.uniform(size=(20, 3))
    with pytest.raises(ValueError, match="past the uint32 ids"):
        Curves(pts, [10, 10], 0.01, material_ids=[2**32 + 5, 0])
    with pytest.raises(ValueError, match="past float32's range"):
        Curves(pts, [10, 10], 1e39)
    with pytest.raises(ValueError, match="point 1 is .*past float32's range"):
        Curves(np.array([[0.0, 0, 0], [5e38, 0, 0]]), [2], 0.01)
    with pytest.raises(ValueError, match="closed must be"):
        Curves(pts, [10, 10], 0.01, closed="no")
    with pytest.raises(ValueError, match="real numbers"):
        Curves(pts.astype(complex), [10, 10], 0.01)
    with pytest.raises(ValueError, match="origin must be 3"):
        Curves(pts, [10, 10], 0.01, origin=[0, 0])
    with pytest.raises(ValueError, match="counts must fit int64"):
        Curves(pts, np.array([2**64 - 1, 1], np.uint64), 0.01)
    mine = pts.astype(np.float32)
    c = Curves(mine, [10, 10], 0.01)
    with pytest.raises(ValueError, match="read-only"):
        c.points[3] = np.nan
    with pytest.raises(ValueError, match="read-only"):
        c.radius[:] = -1
    with pytest.raises(AttributeError, match="make a new Curves"):
        c.points = mine
    mine[0] = 7.0  # the caller's own array stays writable, and the curves keep their copy
    assert float(c.points[0, 0]) != 7.0
    import copy
    import pickle
    for back in (pickle.loads(pickle.dumps(c, protocol=2)), copy.deepcopy(c)):  # how Dask ships curves
        assert not back.points.flags.writeable and np.array_equal(back.points, c.points)
    assert Curves(pts, [10, 10], 0.01, closed=np.array([1, 0])).closed.tolist() == [True, False]


def test_material_ids_past_uint32_across_curve_sets_are_refused(rs):
    import pyvox
    a = Curves(rs.uniform(size=(10, 3)), [10], 0.01, material_ids=[2**31])
    b = Curves(rs.uniform(size=(10, 3)), [10], 0.01, material_ids=[2**31])
    with pytest.raises(ValueError, match="past uint32"):  # 2^31 + 1 + 2^31 + 1 ids: the offset wrapped to 1
        pyvox.voxelize([a, b], resolution=16, voxels_per_block=8, progress=False)
