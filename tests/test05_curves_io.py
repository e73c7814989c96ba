"""Curve files: the shared TressFX / BCC / OBJ data, conversions to Catmull-Rom, round trips, bad files."""
import numpy as np
import pytest

from tests.conftest import data_path
from pyvox import curve_io
from pyvox.curves import Curves
from pyvox.reference import curves as ref

# (file, strands, vertices per strand) from ../shared/data/MANIFEST.md
TFX = [("tfx3_bear.tfx", 48113, 4), ("tfx3_back.tfx", 517, 16), ("tfx3_front_top.tfx", 876, 16),
       ("tfx3_side.tfx", 3066, 16), ("tfx3_tail.tfx", 474, 16), ("tfx3_TestHair1.tfx", 10027, 4),
       ("tfx4_Ratboy_mohawk.tfx", 2228, 32), ("sintel_hair.tfx", 228, 32)]


def _bspline(b, t):
    """Uniform cubic B-spline span with controls b (..., 4, 3) at t, written out."""
    t = np.asarray(t)[:, None, None]
    w = [(1 - t) ** 3, 3 * t ** 3 - 6 * t ** 2 + 4, -3 * t ** 3 + 3 * t ** 2 + 3 * t + 1, t ** 3]
    return sum(w[k] * b[None, :, k] for k in range(4)) / 6


@pytest.mark.parametrize("name,strands,verts", TFX)
def test_tressfx_strand_counts(name, strands, verts):
    c = Curves.load(data_path("hair", name), radius=0.01)
    assert c.n_curves == strands
    assert np.all(c.counts == verts)
    assert c.n_points == strands * verts and not c.closed.any()
    assert np.isfinite(c.points).all() and np.ptp(c.points, axis=0).max() > 0


def test_tressfx4_reads_xyz_of_float4():
    path = data_path("hair", "tfx4_Ratboy_mohawk.tfx")
    raw = open(path, "rb").read()
    off = int(np.frombuffer(raw, "<u4", 1, offset=12)[0])
    xyzw = np.frombuffer(raw, "<f4", 2228 * 32 * 4, offset=off).reshape(-1, 4)
    np.testing.assert_array_equal(Curves.load(path).points, xyzw[:, :3])


def test_knitted_tube_bcc():
    path = data_path("curves", "knittube.bcc")
    raw = curve_io.read_bcc_raw(path)
    assert raw["type"] == "BS" and raw["closed"].all()
    c = Curves.load(path)
    assert c.n_curves == 39 and c.n_points == 18228 and c.closed.all()
    assert c.n_segments == 18228
    # Default conversion: the control points are the B-spline's knots.
    idx, _ = curve_io._spans(raw["counts"], raw["closed"])
    b = raw["points"].astype(np.float64)[idx]
    np.testing.assert_allclose(c.points, _bspline(b, [0.0])[0], atol=1e-4)


def test_bspline_exact_conversion_is_the_same_curve():
    raw = curve_io.read_bcc_raw(data_path("curves", "knittube.bcc"))
    exact = Curves.load(data_path("curves", "knittube.bcc"), convert="exact")
    assert exact.ends == "phantom" and exact.n_segments == 18228
    idx, _ = curve_io._spans(raw["counts"], raw["closed"])
    t = np.linspace(0, 1, 7)
    want = _bspline(raw["points"].astype(np.float64)[idx], t)  # (T, S, 3)
    pos, _, _, _, _ = ref.evaluate(exact, t)
    np.testing.assert_allclose(pos.transpose(1, 0, 2), want, atol=1e-4)


def test_bspline_conversions_on_open_curves(rs):
    b = rs.normal(size=(13, 3))
    counts, closed = np.array([6, 7]), np.array([False, False])
    idx, curve = curve_io._spans(counts, closed)
    spans = _bspline(b[idx], np.arange(3) / 3)  # (3, S, 3)
    sampled = curve_io.sample_bspline(b, counts, closed, 0.1, samples_per_segment=3)
    np.testing.assert_array_equal(sampled.counts, [3 * 3 + 1, 4 * 3 + 1])
    for k in range(2):
        got = sampled.points[sampled.offsets[k]:sampled.offsets[k + 1]]
        want = spans[:, curve == k].transpose(1, 0, 2).reshape(-1, 3)
        end = _bspline(b[idx][curve == k][-1:], [1.0])[0, 0]
        np.testing.assert_allclose(got, np.vstack([want, end]), atol=1e-5)
    exact = curve_io.bspline_to_catmull_rom(b, counts, closed, 0.1)
    pos, _, _, _, _ = ref.evaluate(exact, np.linspace(0, 1, 5))
    np.testing.assert_allclose(pos.transpose(1, 0, 2), _bspline(b[idx], np.linspace(0, 1, 5)), atol=1e-5)


def test_polyline_exact_conversion_is_straight(rs):
    p = rs.normal(size=(5, 3))
    exact = curve_io.polyline_to_catmull_rom(p, [5], [True], 0.1)
    t = np.linspace(0, 1, 9)
    pos, _, _, _, _ = ref.evaluate(exact, t)
    a, b = p, np.roll(p, -1, axis=0)
    np.testing.assert_allclose(pos, a[:, None] + t[None, :, None] * (b - a)[:, None], atol=1e-5)


def test_obj_polylines():
    c = Curves.load(data_path("curves", "polylines.obj"))
    # Each 'l' record lists 4801 indices whose last repeats the first: closed, 4800 points.
    assert c.n_curves == 2 and c.closed.all()
    np.testing.assert_array_equal(c.counts, [4800, 4800])
    assert np.abs(c.points).max() <= 1.0 + 1e-6


def test_obj_chained_segments_and_indices(tmp_path):
    path = tmp_path / "chain.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nv 3 1 0\nl 1 2\nl 2 3\nl -2 -1\nl 1/1 3/1\n")
    c = Curves.load(path)
    np.testing.assert_array_equal(c.counts, [4, 2])
    np.testing.assert_array_equal(c.points[:4, 0], [0, 1, 2, 3])


@pytest.mark.parametrize("ext", [".npz", ".bcc", ".obj"])
def test_round_trips(rs, tmp_path, ext):
    counts = np.array([5, 3, 7])
    c = Curves(rs.normal(size=(15, 3)), counts, rs.random(15), normals=rs.normal(size=(15, 3)),
               material_ids=[0, 2, 1], closed=[True, False, True])
    path = tmp_path / ("c" + ext)
    c.save(path)
    back = Curves.load(path, radius=0.0)
    np.testing.assert_array_equal(back.counts, c.counts)
    np.testing.assert_array_equal(back.closed, c.closed)
    if ext == ".npz":
        assert back == c
    else:
        np.testing.assert_allclose(back.points, c.points, rtol=1e-6 if ext == ".obj" else 0)
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary left behind


@pytest.mark.parametrize("ext", [".npz", ".bcc", ".obj"])
def test_round_trips_of_far_curves(rs, tmp_path, ext):
    # far float64 curves are stored from their origin (Curves.origin): .npz keeps it and the
    # stored points bit for bit; .obj writes world coordinates in full (17 digits), .bcc in
    # float32 (its format)
    world = rs.normal(size=(15, 3)) + [2e6, -3e5, 7e4]
    c = Curves(world, [5, 3, 7], 0.01)
    assert c.origin.any()
    c.save(tmp_path / ("c" + ext))
    back = Curves.load(tmp_path / ("c" + ext), radius=0.01)
    if ext == ".npz":
        assert back == c and np.array_equal(back.origin, c.origin)
    else:
        tol = 1e-9 if ext == ".obj" else 0.25  # float32 at 2e6: 0.125 apart
        assert np.abs(back.world_points() - c.world_points()).max() <= tol


def test_npz_keeps_phantom_ends(tmp_path, rs):
    c = curve_io.polyline_to_catmull_rom(rs.normal(size=(4, 3)), [4], [False], 0.2)
    c.save(tmp_path / "p.npz")
    assert Curves.load(tmp_path / "p.npz") == c
    with pytest.raises(ValueError, match="only .npz keeps"):
        c.save(tmp_path / "p.bcc")


def _truncated(src, tmp_path, frac, name):
    data = open(src, "rb").read()
    out = tmp_path / name
    out.write_bytes(data[: int(len(data) * frac)] if frac < 1 else data[:-int(frac)])
    return out


@pytest.mark.parametrize("name", ["tfx3_tail.tfx", "tfx4_Ratboy_mohawk.tfx"])
@pytest.mark.parametrize("frac", [0.001, 0.5, 0.9])
def test_truncated_tressfx(tmp_path, name, frac):
    path = _truncated(data_path("hair", name), tmp_path, frac, name)
    with pytest.raises(ValueError, match="truncated|too short"):
        Curves.load(path)


@pytest.mark.parametrize("frac", [0.1, 0.5, 0.999, 12])
def test_truncated_bcc(tmp_path, frac):
    path = _truncated(data_path("curves", "knittube.bcc"), tmp_path, frac, "k.bcc")
    with pytest.raises(ValueError, match="truncated|too short"):
        Curves.load(path)


@pytest.mark.parametrize("frac", [0.3, 0.97, 100])
def test_truncated_obj(tmp_path, frac):
    path = _truncated(data_path("curves", "polylines.obj"), tmp_path, frac, "p.obj")
    with pytest.raises(ValueError, match="truncated|no 'l'|out of range"):
        Curves.load(path)


def test_truncated_npz(tmp_path, rs):
    Curves(rs.normal(size=(50, 3)), [25, 25], 0.1).save(tmp_path / "c.npz")
    path = _truncated(tmp_path / "c.npz", tmp_path, 0.6, "cut.npz")
    with pytest.raises(ValueError, match="truncated or corrupt"):
        Curves.load(path)


def test_wrong_files(tmp_path):
    junk = b"\x00\xff" * 200
    for name, match in [("a.tfx", "not a TressFX"), ("a.bcc", "not a BCC"), ("a.obj", "not a text OBJ"),
                        ("a.npz", "truncated or corrupt"), ("a.ply", "unknown curve file extension")]:
        (tmp_path / name).write_bytes(junk)
        with pytest.raises(ValueError, match=match):
            Curves.load(tmp_path / name)
    bcc = bytearray(64)
    bcc[0:6] = b"BCC\x44CC"
    bcc[6] = 3
    (tmp_path / "t.bcc").write_bytes(bytes(bcc))
    with pytest.raises(ValueError, match="type 'CC' is not supported"):
        Curves.load(tmp_path / "t.bcc")
    (tmp_path / "bad.obj").write_text("v 0 0 0\nv 1 0 0\nl 1 3\n")
    with pytest.raises(ValueError, match="line 3: vertex index 3 out of range"):
        Curves.load(tmp_path / "bad.obj")
    (tmp_path / "one.obj").write_text("v 0 0 0\nv 1 0 0\nl 1\n")
    with pytest.raises(ValueError, match="line 3: a polyline needs at least 2"):
        Curves.load(tmp_path / "one.obj")
    with pytest.raises(FileNotFoundError):
        Curves.load(tmp_path / "absent.tfx")


def test_reader_errors_from_the_curves_checks_name_the_file(tmp_path):
    # errors of Curves' own checks (a NaN point, a closed 2-point curve) did not name the file,
    # nor did an OBJ index 0 give its own index (audit helper-20 F5, F6)
    cases = {"nan.obj": "v 0 0 0\nv nan 0 0\nl 1 2\n", "closed2.obj": "v 0 0 0\nv 1 0 0\nl 1 2 1\n",
             "zero.obj": "v 0 0 0\nv 1 0 0\nl 0 1\n", "back.obj": "v 0 0 0\nv 1 0 0\nl -3 1\n"}
    want = {"nan.obj": "NaN or Inf", "closed2.obj": "closed curve 0 has 2 points", "zero.obj": "vertex index 0: OBJ",
            "back.obj": "index -3 counts back past the 2 vertices"}
    for name, text in cases.items():
        p = tmp_path / name
        p.write_text(text)
        with pytest.raises(ValueError) as e:
            curve_io.load(p, radius=0.01)
        assert str(p) in str(e.value) and want[name] in str(e.value), str(e.value)
    np.savez(tmp_path / "bad.npz", x=np.zeros(3))
    c = Curves(np.zeros((4, 3)) + np.arange(4)[:, None], [4], 0.01)
    c.save(tmp_path / "good.npz")
    with np.load(tmp_path / "good.npz") as z:
        arrs = {k: z[k] for k in z.files}
    arrs["counts"] = np.array([5])  # counts that disagree with the points
    np.savez(tmp_path / "counts.npz", **arrs)
    with pytest.raises(ValueError, match=str(tmp_path / "counts.npz") + ".*counts sum to 5"):
        curve_io.load(tmp_path / "counts.npz")


def test_an_obj_of_faces_and_polylines_says_what_it_leaves_out(tmp_path):
    p = tmp_path / "mixed.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nl 1 4\n")
    with pytest.warns(UserWarning, match="1 faces are not curves") as rec:
        c = curve_io.load(p, radius=0.01)
    assert c.n_curves == 1 and rec[0].filename == __file__  # the warning points at the caller


def test_curves_rough_edges_say_what_is_wrong(tmp_path, rs):
    # (helper-29's hunt) a curves file given where a volume belongs, a non-integer resample
    # count (2.5 was taken as 2, True as 1), a non-Curves part of a concatenation
    import pyvox
    c = Curves(rs.random((12, 3)), [4, 4, 4], 0.01)
    c.save(tmp_path / "c.npz")
    with pytest.raises(ValueError, match="holds curves.*voxelize it first"):
        pyvox.load(tmp_path / "c.npz")
    for bad in (2.5, True):
        with pytest.raises(ValueError, match="points_per_segment must be an integer"):
            c.resample(bad)
    assert c.resample(np.int64(2)) == c.resample(2)
    with pytest.raises(TypeError, match=r"parts\[1\] is a int"):
        Curves.concatenate([c, 5])
    quad = pyvox.Mesh(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0]], float), np.array([[0, 1, 2]]))
    with pytest.warns(RuntimeWarning, match="subdivisions applies to curves only"):
        pyvox.voxelize(quad, resolution=8, subdivisions=4, progress=False)
