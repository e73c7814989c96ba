"""Evaluation: FLIP / L1 helpers against hand-made images, the scene registry, and
``compare`` / ``demo`` / ``bench`` end to end at reduced sizes (files that load)."""
import json
import os

import numpy as np
import pytest

import pyvox
from pyvox import evaluate, metrics, scenes
from pyvox.image import read_image, srgb_encode
from pyvox.reference import metrics as ref_metrics

from tests.conftest import DATA, benchmark_module, data_path

pytest.importorskip("flip_evaluator")

# Small sizes: the whole file stays well under a minute on two cores.
TINY = dict(resolution=32, width=24, spp=2, gt_spp=4, levels=3, progress=False, log=None)


def _flat(rgb, h=32, w=32):
    return np.broadcast_to(np.asarray(rgb, np.float64), (h, w, 3)).copy()


# ---------------------------------------------------------------------------------------
# Metrics
# ---------------------------------------------------------------------------------------

def test_identical_images_score_zero(rs):
    img = rs.random((40, 50, 4))
    assert metrics.flip(img, img) == 0.0
    assert metrics.l1(img, img) == 0.0
    assert metrics.flip(img, img, hdr=True) == 0.0
    assert metrics.flip(img, img, mask=img[:, :, 3] > 0.5) == 0.0


def test_flip_refuses_what_flip_evaluator_would_exit_on(rs):
    # flip-evaluator ends the process (C exit(-1)) on an HDR reference darker than its median
    # clamp, sys.exits on ppd <= 0, returns NaN for ppd NaN and 0 ("identical") for a negative
    # exposure: each is a ValueError naming it here, and a dark reference leaves the process alive
    import subprocess
    import sys
    img = rs.random((8, 8, 3))
    for kw, what in ((dict(ppd=0), "ppd"), (dict(ppd=-5), "ppd"), (dict(ppd=float("nan")), "ppd"),
                     (dict(hdr=True, exposure=-1), "exposure"), (dict(hdr=True, exposure=0), "exposure"),
                     (dict(hdr=True, exposure=1e300), "overflows")):
        with pytest.raises(ValueError, match=what):
            metrics.flip(img, img * 0.5, **kw)
    dark = np.zeros((8, 8, 3))
    dark[0, 0] = 1e-7
    with pytest.raises(ValueError, match="light"):
        metrics.flip(dark, img, hdr=True)
    assert 0 < metrics.flip(dark * 100, img, hdr=True) < 1   # a brighter exposure of it runs
    assert metrics.flip(dark, img, hdr=True, exposure=100) == metrics.flip(dark * 100, img * 100, hdr=True)
    code = ("import numpy as np, pyvox\n"
            "try:\n    pyvox.metrics.flip(np.zeros((8, 8, 3)), np.ones((8, 8, 3)), hdr=True)\n"
            "except ValueError:\n    print('refused')\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "refused", (r.returncode, r.stdout, r.stderr)


@pytest.mark.parametrize("pair", range(8))
def test_flip_of_flat_images_is_the_colour_term(pair):
    # FLIP's colour pipeline, written independently (pyvox/reference/metrics.py), gives the
    # exact error of two constant images; the package must agree at every pixel.
    rs = np.random.default_rng(pair)
    a, b = rs.random(3), rs.random(3)
    if pair == 0:
        a, b = np.zeros(3), np.ones(3)          # black vs white: 0.9674
    elif pair == 1:
        b = np.clip(a + 0.02 * rs.normal(size=3), 0, 1)   # a small difference (linear part of the remap)
    # metrics.flip takes linear values and sRGB-encodes them: feed the decoded colours
    lin_a, lin_b = ref_metrics.srgb_to_linear(a), ref_metrics.srgb_to_linear(b)
    expect = ref_metrics.flat_flip(a, b)
    m = metrics.flip_map(_flat(lin_a), _flat(lin_b))
    assert m.shape == (32, 32)
    assert np.allclose(m, expect, atol=5e-4, rtol=0), (m.min(), m.max(), expect)
    assert metrics.flip(_flat(lin_a), _flat(lin_b)) == pytest.approx(expect, abs=5e-4)
    if pair == 0:
        assert expect == pytest.approx(0.9674, abs=1e-4)


def test_flip_mask_selects_the_region():
    # The right half differs; far from the seam the map is the flat-image value there and
    # exactly 0 in the left half, so masked means are known.
    ref = _flat([0.2, 0.3, 0.4], 48, 96)
    test = ref.copy()
    test[:, 48:] = [0.6, 0.1, 0.1]
    left = np.zeros((48, 96), bool)
    left[:, :24] = True
    right = np.zeros((48, 96), bool)
    right[:, 72:] = True
    expect = ref_metrics.flat_flip(srgb_encode([0.2, 0.3, 0.4]), srgb_encode([0.6, 0.1, 0.1]))
    assert metrics.flip(ref, test, mask=left) == 0.0
    assert metrics.flip(ref, test, mask=right) == pytest.approx(expect, abs=5e-4)
    whole = metrics.flip(ref, test)
    assert 0.4 * expect < whole < 0.6 * expect + 0.05   # about half the pixels differ, plus the seam


def test_ldr_tone_map_and_exposure():
    x = _flat([0.5, 0.0, 2.0], 2, 2)
    y = metrics.to_ldr(x)
    assert y.dtype == np.float32
    assert np.allclose(y[0, 0], [0.735357, 0.0, 1.0], atol=1e-5)    # sRGB(0.5), clipped 2.0
    assert np.allclose(metrics.to_ldr(x, exposure=0.5)[0, 0], srgb_encode([0.25, 0.0, 1.0]), atol=1e-6)
    # brighter exposure makes a dark difference visible: FLIP grows
    a, b = _flat([0.01, 0.01, 0.01]), _flat([0.02, 0.02, 0.02])
    assert metrics.flip(a, b, exposure=8.0) > metrics.flip(a, b)


def test_l1_known_values():
    ref = np.zeros((4, 5, 4))
    test = np.zeros((4, 5, 4))
    test[..., 0] = 0.3           # one channel of three: mean 0.1
    test[..., 3] = 1.0           # alpha is ignored
    assert metrics.l1(ref, test) == pytest.approx(0.1)
    test[0, 0, :3] = [1.0, 1.0, 1.0]
    mask = np.zeros((4, 5), bool)
    mask[0, 0] = True
    assert metrics.l1(ref, test, mask) == pytest.approx(1.0)
    assert metrics.l1(ref, test) == pytest.approx((19 * 0.1 + 1.0) / 20)
    assert metrics.l1(ref[..., 0], test[..., 0]) == pytest.approx(metrics.l1(ref, np.repeat(test[..., :1], 3, 2)))


def test_mask_from_alpha():
    img = np.zeros((3, 4, 4), np.float32)
    img[1, 2, 3] = 0.5
    img[0, 0, 3] = 1e-4
    m = metrics.mask_from_alpha(img)
    assert m.sum() == 1 and m[1, 2]
    assert metrics.mask_from_alpha(img, threshold=0.0).sum() == 2
    with pytest.raises(ValueError, match="RGBA"):
        metrics.mask_from_alpha(img[..., :3])


def test_metrics_bad_input(rs):
    a = rs.random((8, 8, 3))
    with pytest.raises(ValueError, match="differ in size"):
        metrics.l1(a, a[:4])
    with pytest.raises(ValueError, match="NaN"):
        metrics.flip(a, np.full_like(a, np.nan))
    with pytest.raises(ValueError, match="mask selects no pixel"):
        metrics.l1(a, a, mask=np.zeros((8, 8), bool))
    with pytest.raises(ValueError, match="mask must have"):
        metrics.flip(a, a, mask=np.ones((4, 4), bool))
    with pytest.raises(ValueError, match="image"):
        metrics.l1(rs.random((8, 8, 2)), rs.random((8, 8, 2)))
    with pytest.raises(ValueError, match="exposure"):
        metrics.flip(a, a, exposure=0.0)


# ---------------------------------------------------------------------------------------
# Scenes
# ---------------------------------------------------------------------------------------

def test_woven_mesh_is_a_crimped_weave():
    m = scenes.woven_mesh(n_warp=2, n_weft=3, plies=2, sides=5, points_per_spacing=6)
    lo, hi = m.bbox()
    assert hi[0] - lo[0] == pytest.approx(3.0, abs=0.5) and hi[1] - lo[1] == pytest.approx(2.0, abs=0.5)
    assert hi[2] - lo[2] < 1.0                       # a thin patch
    assert set(np.unique(m.material_ids)) == {0, 1}  # warp and weft
    n = m.face_normals()[0]
    assert np.all(np.isfinite(n)) and np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)
    with pytest.raises(ValueError):
        scenes.woven_mesh(sides=2)


def test_scene_registry_names_and_errors():
    for name in ("fabric", "fabric-mesh", "scarf", "helmet", "table", "plant", "grass", "hair"):
        assert name in scenes.SCENES
        info = scenes.SCENES[name].info()
        assert json.loads(json.dumps(info))["name"] == name
    for name in ("scarf", "helmet", "table"):
        assert scenes.SCENES[name].paper is not None
    assert evaluate.paper_improvement(scenes.SCENES["scarf"].paper) == pytest.approx((0.281 - 0.202) / 0.281)
    with pytest.raises(ValueError, match="no scene named"):
        scenes.get_scene("no-such-scene")
    with pytest.raises(ValueError, match="does not exist"):
        scenes.SCENES["helmet"].paths(data="/no/such/folder")
    if not scenes.has_curves():
        with pytest.raises(ValueError, match="curve support"):
            scenes.SCENES["fabric"].primitives()
        assert scenes.default_fabric().name == "fabric-mesh"
    else:
        assert scenes.default_fabric().name == "fabric"


def _manifest_rows(text):
    """{file pattern: license cell} from MANIFEST.md's table (first cell: a path, a glob,
    ``a/{x,y}.ext`` braces, or ``a/x, y`` lists in one folder)."""
    import re
    out = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 5 or "/" not in cells[0]:
            continue
        first = re.sub(r"\s*\(.*\)", "", cells[0])
        folder = first.split("/")[0]
        for part in first.split(", "):
            part = part if "/" in part else folder + "/" + part
            m = re.match(r"(.*)\{(.*)\}(.*)", part)
            for alt in (m.group(2).split(",") if m else [None]):
                out[part if alt is None else m.group(1) + alt + m.group(3)] = cells[-1]
    return out


def test_scene_files_and_attributions_match_the_manifest():
    import fnmatch
    rows = _manifest_rows(open(data_path("MANIFEST.md"), encoding="utf-8").read())
    assert "hair/tfx3_tail.tfx" in rows and "plants/polyhaven_*.glb" in rows
    for sc in scenes.SCENES.values():
        if sc.files:
            assert sc.attribution, sc.name
        text = " ".join(sc.attribution)
        for f in sc.files:
            assert os.path.exists(os.path.join(DATA, f)), f
            lic = next((v for k, v in rows.items() if fnmatch.fnmatch(f, k)), None)
            assert lic is not None, f
            # the credit carries the manifest's license (its first clause)
            assert lic.split(",")[0].split(";")[0].split(" (")[0] in text, (sc.name, lic)


def test_table_scene_puts_the_tea_set_on_the_table():
    sc = scenes.SCENES["table"]
    table, tea = sc.primitives(data=os.path.dirname(data_path("table")))
    assert tea.bbox()[0, 1] == pytest.approx(table.bbox()[1, 1], abs=1e-9)


# ---------------------------------------------------------------------------------------
# compare, demo, bench end to end
# ---------------------------------------------------------------------------------------

def test_compare_end_to_end_writes_loadable_files(tmp_path):
    out = str(tmp_path / "cmp")
    r = evaluate.compare("fabric-mesh", out=out, **TINY)
    rows = r["rows"]
    assert len(rows) == 3 * 2 * 3
    assert {(x["method"], x["density"]) for x in rows} == {(m, d) for m in ("average", "fit", "sggxh")
                                                           for d in ("projection", "mean")}
    for x in rows:
        assert 0.0 < x["flip"] <= 1.0 and x["l1"] > 0.0     # a coarse level differs from the ground truth
        assert x["bytes_used"] <= x["bytes"] and x["voxels"] > 0
    by = {(x["method"], x["level"]): x for x in rows if x["density"] == "projection"}
    assert by[("sggxh", 1)]["bytes"] > by[("average", 1)]["bytes"]   # K = 3 lobes cost storage
    assert by[("average", 3)]["voxels"] < by[("average", 1)]["voxels"]
    assert 0.0 < r["noise"]["flip"] < 1.0
    # the floor with the ground truth's random numbers is its first spp samples: it reads below
    # an independent render's Monte Carlo noise (audit helper-21 F6)
    assert r["noise_independent"]["seed"] != r["settings"]["seed"]
    assert r["noise"]["l1"] < r["noise_independent"]["l1"]
    stored = json.load(open(os.path.join(out, "table.json")))
    assert stored["rows"] == json.loads(json.dumps(rows))
    assert stored["settings"]["resolution"] == 32
    md = open(os.path.join(out, "table.md")).read()
    assert "FLIP sggxh" in md and "noise floor" in md and "Monte Carlo noise" in md
    grid = read_image(os.path.join(out, "grid.png"))
    assert grid.shape == (3 * 24, 4 * 24, 3)
    gt = read_image(os.path.join(out, "gt.exr"))
    assert gt.shape == (24, 24, 4) and gt[..., 3].max() > 0
    lod = read_image(os.path.join(out, "sggxh_mean_L2.exr"))
    assert lod.shape == (24, 24, 4)
    # the stored metrics are those of the stored images
    mask = metrics.mask_from_alpha(gt)
    assert metrics.l1(gt, lod, mask) == pytest.approx(by_row(rows, "sggxh", "mean", 2)["l1"], rel=1e-6)
    # the density floor: isotropic-phase renders of the ground truth and of each level
    floor = r["density_floor"]["by_density"]
    assert set(floor) == {"projection", "mean"} and set(floor["mean"]) == {"L1", "L2", "L3"}
    assert all(0.0 < floor[d]["L%d" % k]["flip"] <= 1.0 for d in floor for k in (1, 2, 3))
    assert "density floor" in md
    gt_iso = read_image(os.path.join(out, "gt_isotropic.exr"))
    iso = read_image(os.path.join(out, "isotropic_mean_L2.exr"))
    assert metrics.l1(gt_iso, iso, mask) == pytest.approx(floor["mean"]["L2"]["l1"], rel=1e-6)
    assert not np.array_equal(gt_iso, gt)  # the phase changes the picture


def test_density_floor_is_the_same_for_every_method():
    # the floor renders one method's pyramid per density rule: the levels' coverage is the
    # same for every method and the isotropic phase reads no lobe, so any method gives the
    # same image bits
    from pyvox.lod import build_lod
    sc = scenes.get_scene("fabric-mesh")
    vol = pyvox.voxelize(sc.primitives()[0], resolution=32, voxels_per_block=16, progress=False)
    cam, rargs = evaluate.view(sc, vol, 16)
    rargs["phase"] = "isotropic"
    imgs = [pyvox.render(build_lod(vol, levels=2, method=m, progress=False), cam, spp=2, lod=2, progress=False, **rargs)
            for m in ("average", "sggxh")]
    np.testing.assert_array_equal(imgs[0], imgs[1])
    r = evaluate.compare("fabric-mesh", **dict(TINY, levels=1, densities=("projection",), density_floor=False))
    assert "density_floor" not in r and "density floor" not in evaluate.markdown(r)
    assert "; LoD" not in evaluate.markdown(r).splitlines()[0]


def test_markdown_names_lod_options_and_seed():
    # a table built with other LoD settings or seed says so in its title line
    r = evaluate.compare("fabric-mesh", **dict(TINY, levels=1, methods=("sggxh",), densities=("projection",),
                                                density_floor=False, seed=3,
                                                lod_options=dict(mass="count", samples=16)))
    title = evaluate.markdown(r).splitlines()[0]
    assert title.endswith("; LoD mass=count, samples=16; seed 3"), title


def by_row(rows, method, density, level):
    return next(x for x in rows if (x["method"], x["density"], x["level"]) == (method, density, level))


def test_compare_is_deterministic_across_threads():
    kw = dict(TINY, methods=("sggxh",), densities=("projection",), levels=2, width=16)
    a = evaluate.compare("fabric-mesh", threads=1, **kw)
    b = evaluate.compare("fabric-mesh", threads=2, **kw)
    assert [(x["flip"], x["l1"], x["bytes"]) for x in a["rows"]] == [(x["flip"], x["l1"], x["bytes"]) for x in b["rows"]]
    assert a["noise"]["flip"] == b["noise"]["flip"]


def test_compare_bad_input():
    with pytest.raises(ValueError, match="methods"):
        evaluate.compare("fabric-mesh", methods=("median",), **TINY)
    with pytest.raises(ValueError, match="densities"):
        evaluate.compare("fabric-mesh", densities=(), **TINY)
    with pytest.raises(ValueError, match="spp"):
        evaluate.compare("fabric-mesh", **dict(TINY, spp=0))
    with pytest.raises(ValueError, match="lod_options"):
        evaluate.compare("fabric-mesh", lod_options={"colour": 1}, **TINY)


def test_compare_checks_its_lod_options_before_it_voxelizes(monkeypatch):
    # levels past the resolution, an unknown distance or mass were found after the scene was
    # voxelized (minutes on a real scene); demo runs through compare
    import sys
    def boom(*a, **k):
        raise AssertionError("voxelized before the options were checked")
    monkeypatch.setattr(sys.modules["pyvox.voxelize"], "voxelize", boom)
    for kw, what in ((dict(levels=9), "levels=9 is beyond"), (dict(lod_options={"distance": "kl"}), "distance"),
                     (dict(lod_options={"mass": "foo"}), "mass"), (dict(lod_options={"max_lobes": 0}), "max_lobes"),
                     (dict(lod_options={"tolerance": -1.0}), "tolerance"), (dict(resolution=0), "resolution must lie in"),
                     (dict(resolution=2.5), "resolution must be")):
        with pytest.raises(ValueError, match=what):
            evaluate.compare("fabric-mesh", **dict(TINY, **kw))
    with pytest.raises(AssertionError, match="voxelized before"):   # and good options reach it
        evaluate.compare("fabric-mesh", **dict(TINY, levels=5))


def test_cli_compare_json(tmp_path):
    from pyvox.cli import main
    path = str(tmp_path / "t.json")
    rc = main(["compare", "fabric-mesh", "--resolution", "32", "--width", "16", "--spp", "2", "--levels", "2",
               "--methods", "average,sggxh", "--densities", "projection", "--json", path, "--quiet"])
    assert rc == 0
    t = json.load(open(path))
    assert [(x["method"], x["level"]) for x in t["rows"]] == [("average", 1), ("average", 2), ("sggxh", 1), ("sggxh", 2)]
    assert main(["compare", "no-such-scene", "--quiet"]) == 2


def test_cli_user_errors_in_one_line_before_the_work(tmp_path, capsys, monkeypatch):
    # every command: a bad device, an output that cannot be written, a bad flag value is one
    # line and exit 2, found before the work (these used to be tracebacks, or came after
    # minutes of rendering / building)
    from pyvox import bench, cli
    with monkeypatch.context() as mp:
        mp.setenv("PYVOX_DEVICE", "no-such-device")
        assert cli.main(["demo", "--out", str(tmp_path / "d"), "--resolution", "16", "--quiet"]) == 2
        assert "no-such-device" in capsys.readouterr().err.strip().splitlines()[-1]
    blocker = tmp_path / "file"
    blocker.write_text("x")
    ran = []
    monkeypatch.setattr(evaluate, "compare", lambda *a, **k: ran.append("compare"))
    monkeypatch.setattr(bench, "_load", lambda path: type("M", (), {
        "SCENES": ["bunny"], "main": staticmethod(lambda argv: ran.append(path) or 1)}))
    monkeypatch.setattr(bench, "find_benchmarks", lambda folder: str(tmp_path))
    for name in bench.SCRIPTS:
        (tmp_path / name).write_text("")
    cases = [
        (["demo", "--out", str(blocker), "--quiet"], "is a file"),
        (["compare", "fabric-mesh", "--out", str(blocker), "--quiet"], "is a file"),
        (["compare", "fabric-mesh", "--json", str(blocker / "t.json"), "--quiet"], "which is a file"),
        (["bench", "--scene", "bunny", "--json", str(blocker / "b.json")], "which is a file"),
        (["bench", "--scene", "bunny", "--scene", "nosuch"], "nosuch"),
        (["render", str(tmp_path / "none.npz"), "-o", str(tmp_path / "o.xyz")], "not supported"),
        (["render", str(tmp_path / "none.npz"), "-o", str(blocker / "o.exr")], "which is a file"),
        (["render", str(tmp_path / "none.npz"), "-o", str(tmp_path / "o.exr"), "--env", "nosuch.exr"],
         "--env nosuch.exr: no such image file"),
        (["render", str(tmp_path / "none.npz"), "-o", str(tmp_path / "o.exr"), "--lod", "abc"], "--lod must be"),
        (["lod", str(tmp_path / "none.npz"), "-o", str(tmp_path / "o.txt")], "must be a .npz"),
        (["voxelize", str(tmp_path / "none.obj"), "-o", str(tmp_path / "v.npz"), "--memory-budget", "0.5"],
         "--memory-budget is in MiB"),  # it was said in bytes, after the mesh was read
    ]
    for argv, said in cases:
        capsys.readouterr()
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert err and err[-1].startswith("pyvox %s: " % argv[0]) and said in err[-1], (argv, err)
    assert ran == []  # no comparison, no benchmark script ran (none was even run for "bunny")


def test_cli_voxelizes_obj_polylines(tmp_path, capsys):
    from pyvox import cli
    src = tmp_path / "lines.obj"
    src.write_text("v 0 0 0\nv 1 0.2 0\nv 2 0 0.1\nv 3 0.3 0\nl 1 2 3 4\n")
    out = tmp_path / "lines.npz"
    assert cli.main(["voxelize", str(src), "-o", str(out), "--resolution", "32", "--curve-radius", "0.01",
                     "--quiet"]) == 0
    v = pyvox.load(str(out))
    direct = pyvox.voxelize(pyvox.Curves.load(str(src), radius=0.01), resolution=32, progress=False)
    assert len(v) > 0 and np.array_equal(v.coords, direct.coords)
    # a .npz keeps its own radius: --curve-radius is ignored there, and says so
    pyvox.Curves.load(str(src), radius=0.0).save(str(tmp_path / "zero.npz"))
    capsys.readouterr()
    assert cli.main(["voxelize", str(tmp_path / "zero.npz"), "-o", str(tmp_path / "z.npz"), "--resolution", "32",
                     "--curve-radius", "0.01", "--quiet"]) == 0
    assert "--curve-radius is ignored for" in capsys.readouterr().err
    tri = tmp_path / "tri.obj"
    tri.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nl 1 2\nf 1 2 3\n")  # faces: a mesh
    assert cli.load_primitives(str(tri)).__class__.__name__ == "Mesh"


def test_demo_end_to_end(tmp_path, capsys):
    from pyvox.cli import main
    out = str(tmp_path / "demo")
    rc = main(["demo", "--out", out, "--resolution", "32", "--width", "24", "--spp", "2", "--quiet"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "FLIP sggxh" in text and "LoD build sggxh" in text and "voxelize" in text
    if not scenes.has_curves():
        assert "stand-in" in text
    for f in ("grid.png", "table.md", "table.json", "timing.md", "gt.exr", "gt.png", "average_projection_L3.png"):
        assert os.path.getsize(os.path.join(out, f)) > 0, f
    assert read_image(os.path.join(out, "grid.png")).shape == (3 * 24, 4 * 24, 3)
    t = json.load(open(os.path.join(out, "table.json")))
    assert len(t["rows"]) == 18


def test_bench_resolution_parsing():
    from pyvox.bench import parse_resolution
    assert parse_resolution("32x64") == (32, 64)
    assert parse_resolution("2048") == (32, 64)
    assert parse_resolution("100") == (1, 100)
    for bad in ("32x", "x", "0x64", "1024x128"):
        with pytest.raises(ValueError):
            parse_resolution(bad)


def test_bench_runs_a_row(tmp_path):
    from pyvox.bench import find_benchmarks, run_bench
    data_path("meshes", "stanford-bunny.obj")
    here = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks")
    with pytest.raises(ValueError, match="benchmarks"):
        find_benchmarks(str(tmp_path))
    path = str(tmp_path / "bench.json")
    merged = run_bench(scenes=["bunny"], resolutions=["1x64"], json_path=path, folder=here, peers=False, log=lambda *a: None)
    rows = merged["rows"]
    assert len(rows) == 1 and rows[0]["scene"] == "bunny" and rows[0]["resolution"] == 64
    assert rows[0]["voxels"] > 0 and rows[0]["samples"] > 0
    assert json.load(open(path))["rows"][0]["voxels"] == rows[0]["voxels"]
    with pytest.raises(ValueError, match="no benchmark script has"):
        run_bench(scenes=["nothing-here"], folder=here, log=lambda *a: None)


def test_bench_lod_samples_quick_runs(tmp_path):
    # benchmarks/bench_lod_samples.py --quick: N against LoD seeds, same renders per seed
    bench_lod_samples = benchmark_module("bench_lod_samples")
    out = tmp_path / "lod_samples.json"
    res = bench_lod_samples.main(["--quick", "--json", str(out)])
    assert json.loads(out.read_text())["settings"]["samples"] == [16, 32]
    assert [r["level"] for r in res["rows"]] == [1, 2, 3]
    runs = res["runs"]
    assert len(runs) == 5 and all(r["build_s"] > 0 and all(0 < f < 1 for f in r["flip"]) for r in runs)
    assert [r["distance"] for r in runs] == ["histogram"] * 4 + ["closed"]
    assert all(r["closed"] == runs[4]["flip"][r["level"] - 1] for r in res["rows"])
    # the seed changes the pyramid (so the spread is measured), and a rerun repeats it bit for bit
    assert runs[0]["flip"] != runs[1]["flip"]
    again = bench_lod_samples.run("fabric-mesh", 64, 48, 4, [16], [0])
    assert again[0]["flip"] == runs[0]["flip"]


def test_bench_export_lobe_quick_runs(tmp_path):
    # benchmarks/bench_export_lobe.py --quick: one lobe a voxel (average, refit) beside the mixture
    from pyvox.export import single_lobes
    bench_export_lobe = benchmark_module("bench_export_lobe")
    out = tmp_path / "export_lobe.json"
    rows = bench_export_lobe.main(["--quick", "--json", str(out)])
    assert [r["level"] for r in json.loads(out.read_text())["rows"]] == [1, 2, 3]
    assert all(0 < r["multi_lobe"] <= 1 and all(0 < f < 1 for f in r["to_mixture"].values()) for r in rows)
    assert all(r["to_mixture"]["average"] != r["to_mixture"]["refit"] for r in rows)
    vol = pyvox.SparseVolume(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 1]]),
                             pyvox.sggx.from_normal(np.eye(3)[[0, 1, 2, 2]], 0.05), np.full((4, 3), 0.4))
    pyr = pyvox.build_lod(vol, levels=1, progress=False)
    lev = pyr.levels[1]
    assert lev.lobes.shape[1] > 1 and (lev.weights > 0).sum() > 1
    one = bench_export_lobe.one_lobe_pyramid(pyr, "refit")
    assert one.levels[0] is vol and one.levels[1].lobes.shape[1] == 1
    np.testing.assert_allclose(one.levels[1].lobes[:, 0], single_lobes(lev.lobes, lev.weights), rtol=1e-6)
    np.testing.assert_array_equal(one.levels[1].coverage, lev.coverage)
