"""Path tracer, the API: Camera, bad input, LoD selection, determinism across threads,
image files, the ``pyvox render`` command."""
import os
import subprocess
import sys

import numpy as np
import pytest

import pyvox
from pyvox.reference import scenes


@pytest.fixture(scope="module")
def blob16():
    return scenes.blob(16)


def small_cam(vol, **kw):
    return pyvox.Camera.frame(vol, width=kw.pop("width", 8), height=kw.pop("height", 8), **kw)


# ---- Camera ---------------------------------------------------------------------------

def test01_camera_basis_and_frame(blob16):
    cam = pyvox.Camera((0, 0, 5), (0, 0, 0), up=(0, 2, 0), fov=30, width=40, height=20)
    np.testing.assert_allclose(cam.forward, [0, 0, -1])
    np.testing.assert_allclose(cam.right, [1, 0, 0])
    np.testing.assert_allclose(cam.up, [0, 1, 0])
    np.testing.assert_allclose(cam.footprint_scale, 2 * np.tan(np.radians(15)) / 20)
    # frame(): every corner of the volume's box projects inside the image
    for direction in [(0.4, 0.5, 1.0), (-1, 0.2, 0.1), (0.1, -0.3, -1)]:
        cam = pyvox.Camera.frame(blob16, direction=direction, width=32, height=24)
        lo, hi = blob16.bbox
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        v = corners - cam.origin
        depth = v @ cam.forward
        assert np.all(depth > 0)
        fx = (v @ cam.right) / depth / (cam.tan_half * cam.width / cam.height)
        fy = (v @ cam.up) / depth / cam.tan_half
        assert np.all(np.abs(fx) < 1) and np.all(np.abs(fy) < 1)
        assert max(np.abs(fx).max(), np.abs(fy).max()) > 0.5  # and fills a good part of it
    # straight down or up (+y cannot be up there; it raised): a plan, +z down the image when
    # looking down; an explicit up parallel to the view still raises
    top = pyvox.Camera.frame(blob16, direction=(0, 1, 0))
    np.testing.assert_allclose(top.forward, [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(top.up, [0, 0, -1], atol=1e-12)
    bottom = pyvox.Camera.frame(blob16, direction=(0, -2, 0))
    np.testing.assert_allclose(bottom.up, [0, 0, 1], atol=1e-12)
    assert np.array_equal(pyvox.Camera.frame(blob16).origin, pyvox.Camera.frame(blob16, up=(0, 1, 0)).origin)
    with pytest.raises(ValueError, match="parallel"):
        pyvox.Camera.frame(blob16, direction=(0, 1, 0), up=(0, 1, 0))


@pytest.mark.parametrize("kwargs,match", [
    (dict(origin=(np.nan, 0, 0)), "origin must be finite"),
    (dict(target=(0, np.inf, 0)), "target must be finite"),
    (dict(fov=0.0), "fov"),
    (dict(fov=180.0), "fov"),
    (dict(fov=np.nan), "fov"),
    (dict(width=0), "width"),
    (dict(height=-3), "height"),
    (dict(origin=(0, 0, 0), target=(0, 0, 0)), "target must differ"),
    (dict(up=(0, 0, 1)), "parallel"),
    (dict(origin=(1, 2)), "3 numbers"),
])
def test02_camera_bad_input(kwargs, match):
    args = dict(origin=(0, 0, 5), target=(0, 0, 0), up=(0, 1, 0), fov=40, width=8, height=8)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        pyvox.Camera(**args)


# ---- render bad input -----------------------------------------------------------------

def test03_render_bad_input(blob16, tmp_path):
    cam = small_cam(blob16)
    r = lambda **kw: pyvox.render(blob16, cam, **dict(dict(spp=1, progress=False), **kw))  # noqa: E731
    with pytest.raises(ValueError, match="spp"):
        r(spp=0)
    with pytest.raises(TypeError, match="spp"):
        r(spp=2.5)
    with pytest.raises(ValueError, match="phase"):
        r(phase="glossy")
    with pytest.raises(ValueError, match="density_mode"):
        r(density_mode="mean")
    with pytest.raises(ValueError, match="lod"):
        r(lod=1)  # a single level has only level 0
    with pytest.raises(ValueError, match="lod"):
        r(lod="near")
    with pytest.raises(ValueError, match="density_scale"):
        r(density_scale=-1.0)
    with pytest.raises(ValueError, match="density_scale"):
        r(density_scale=np.nan)
    with pytest.raises(ValueError, match="albedo"):
        r(albedo=1.5)
    with pytest.raises(ValueError, match="albedo"):
        r(albedo=np.ones((2, 2)))
    with pytest.raises(ValueError, match="material id 2"):
        shifted = pyvox.SparseVolume(blob16.coords, blob16.sggx, blob16.coverage, material=blob16.material + 1,
                                     voxel_size=blob16.voxel_size, dims=blob16.dims)
        pyvox.render(shifted, cam, spp=1, albedo=[[0.5] * 3, [0.2] * 3], progress=False)
    with pytest.raises(ValueError, match="env"):
        r(env=-1.0)
    with pytest.raises(ValueError, match="env map"):
        r(env=np.ones((4, 8, 2)))
    with pytest.raises(ValueError, match="env map"):
        r(env=np.full((4, 8, 3), np.nan))
    with pytest.raises(ValueError, match="sun"):
        r(sun=dict(direction=(0, 1, 0), angular_radius=0.0))
    with pytest.raises(ValueError, match="below 0.001 degrees"):
        r(sun=dict(direction=(0, 1, 0), angular_radius=5e-4))
    with pytest.raises(ValueError, match="sun"):
        r(sun=dict(direction=(0, 0, 0), angular_radius=1.0))
    with pytest.raises(ValueError, match="max_depth"):
        r(max_depth=-1)
    with pytest.raises(ValueError, match="seed"):
        r(seed=-1)
    with pytest.raises(TypeError, match="camera"):
        pyvox.render(blob16, "camera", spp=1, progress=False)
    with pytest.raises(TypeError, match="volume"):
        pyvox.render(np.zeros((4, 4, 4)), cam, spp=1, progress=False)
    # a grey environment image is refused by name; an RGBA one (pyvox's own renders, many
    # HDRIs) is its RGB
    grey = tmp_path / "grey.exr"
    pyvox.write_image(grey, np.ones((4, 8), np.float32))
    with pytest.raises(ValueError, match="environment image must be RGB or RGBA"):
        r(env=str(grey))
    rgba = tmp_path / "rgba.exr"
    env = np.random.default_rng(2).uniform(0, 2, (4, 8, 4)).astype(np.float32)
    pyvox.write_image(rgba, env)
    np.testing.assert_array_equal(r(env=str(rgba)), r(env=env[:, :, :3]))
    with pytest.raises(FileNotFoundError):
        r(env=str(tmp_path / "missing.exr"))


def test04_env_image_path_equals_env_array(blob16, tmp_path, rs):
    env = rs.uniform(0, 2, size=(8, 16, 3)).astype(np.float32)
    path = tmp_path / "env.exr"
    pyvox.write_image(path, env)
    cam = small_cam(blob16)
    a = pyvox.render(blob16, cam, spp=4, env=str(path), progress=False)
    b = pyvox.render(blob16, cam, spp=4, env=env, progress=False)
    np.testing.assert_array_equal(a, b)


# ---- LoD ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def tagged_pyramid():
    """A 3-level pyramid of the 16^3 blob whose level k has material k."""
    pyr = scenes.average_pyramid(scenes.blob(16), 3)
    levels = []
    for k, lev in enumerate(pyr.levels):
        mat = np.full(len(lev), k, np.uint32)
        if k == 0:
            levels.append(pyvox.SparseVolume(lev.coords, lev.sggx, lev.coverage, material=mat,
                                             voxel_size=lev.voxel_size, dims=lev.dims))
        else:
            levels.append(pyvox.LodLevel(lev.coords, lev.lobes, lev.weights, lev.coverage, material=mat,
                                         voxel_size=lev.voxel_size, origin=lev.origin, dims=lev.dims))
    return pyvox.LodPyramid(levels)


def level_energy(pyr, distance, lod):
    """Light scattered first by each level: albedo (1,0,0), (0,1,0), (0,0,1) per level, a sun, no env."""
    c = np.array([0.5, 0.5, 0.5])
    d = np.array([0.2, 0.3, 1.0]) / np.linalg.norm([0.2, 0.3, 1.0])
    cam = pyvox.Camera(c + distance * d, c, fov=40, width=16, height=16)
    img = pyvox.render(pyr, cam, spp=16, lod=lod, phase="isotropic", albedo=np.eye(3), env=0.0,
                       sun=dict(direction=(0.3, 1, 0.5), angular_radius=10, color=1.0), max_depth=1,
                       progress=False)
    return img[..., :3].astype(np.float64).sum(axis=(0, 1)), cam


def test05_lod_auto_coarsens_with_distance(tagged_pyramid):
    # footprint 2 tan(20 deg)/16 per unit distance, h0 = 1/16: level 1 from path length
    # 2.75, level 2 from 5.5; the blob spans +-0.45 about its centre
    e, cam = level_energy(tagged_pyramid, 1.5, "auto")
    assert e[0] > 0 and e[1] == 0 and e[2] == 0
    e, _ = level_energy(tagged_pyramid, 4.0, "auto")
    assert e[1] > 0 and e[0] == 0 and e[2] == 0
    e, _ = level_energy(tagged_pyramid, 12.0, "auto")
    assert e[2] > 0 and e[0] == 0 and e[1] == 0
    # in between, a sweep: the mean level never decreases
    mean_level = []
    for dist in (1.5, 2.6, 2.9, 4.0, 5.3, 5.7, 8.0):
        e, _ = level_energy(tagged_pyramid, dist, "auto")
        mean_level.append((e * np.arange(3)).sum() / e.sum())
    assert np.all(np.diff(mean_level) >= 0) and mean_level[0] == 0 and mean_level[-1] == 2, mean_level
    assert 0 < mean_level[1] < 1  # the level boundary crosses the blob: both levels are seen


@pytest.mark.parametrize("level", [0, 1, 2])
def test06_fixed_level_renders_only_that_level(tagged_pyramid, level):
    for dist in (1.5, 12.0):
        e, _ = level_energy(tagged_pyramid, dist, level)
        assert e[level] > 0 and e.sum() == e[level]


def test06b_a_4096_pyramid_renders_at_every_level_and_auto():
    # a 4096^3 level 0 (2^27 L1 blocks) was refused by the tracer's dense block table; lod=3
    # then needed only level 3's tables (audit helper-21 F4). The sparse tree takes it whole.
    g = np.arange(2048, 2048 + 16)
    c = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)  # a 16^3 cube mid-grid
    vol = pyvox.SparseVolume(c, np.tile([1.0, 1, 1, 0, 0, 0], (len(c), 1)), np.full((len(c), 3), 0.9),
                             dims=(4096, 4096, 4096), voxel_size=1 / 4096)
    pyr = pyvox.build_lod(vol, levels=3, samples=8, progress=False)
    centre = np.full(3, (2048 + 8) / 4096)
    cam = pyvox.Camera(centre + [0.0, 0.0, 0.02], centre, fov=30, width=8, height=8)
    img = pyvox.render(pyr, cam, spp=2, lod=3, progress=False, seed=3)
    np.testing.assert_array_equal(img, pyvox.render(pyr.levels[3], cam, spp=2, progress=False, seed=3))
    assert img[..., 3].max() > 0
    auto = pyvox.render(pyr, cam, spp=2, progress=False, seed=3)
    fine = pyvox.render(pyr, cam, spp=2, lod=0, progress=False, seed=3)
    # the cube (16 voxels of 1/4096 across) fills the view's centre at every level
    for im in (auto, fine):
        assert im[3:5, 3:5, 3].min() > 0.99 and np.all(np.isfinite(im))


def test06c_non_finite_samples_are_reported(blob16):
    # a sample past float32's range (an environment and a sun near 3.4e38 overflow where they
    # add) is counted as 0 so that no pixel is poisoned, and render says how many (it used
    # to drop them silently: audit helper-21 F5)
    cam = pyvox.Camera((0.5, 0.5, -3.0), (0.5, 0.5, 0.5), fov=60, width=8, height=8)
    with pytest.warns(RuntimeWarning, match=r"\d+ of 128 samples were NaN or Inf"):
        img = pyvox.render(blob16, cam, spp=2, env=3e38, progress=False,
                           sun=dict(direction=(0, 0, 1), angular_radius=30, color=3e38))
    assert np.all(np.isfinite(img))
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pyvox.render(blob16, cam, spp=2, env=1.0, progress=False,
                     sun=dict(direction=(0, 0, 1), angular_radius=30, color=3.0))


# ---- determinism ------------------------------------------------------------------------

def test07_threads_and_runs_bit_identical(blob16, rs):
    pyr = scenes.average_pyramid(blob16, 2)
    cam = pyvox.Camera.frame(blob16, width=37, height=21)  # not a multiple of the tile size
    env = rs.uniform(0, 1, size=(8, 16, 3))
    kw = dict(spp=4, phase="diffuse", env=env, sun=dict(direction=(1, 1, 0), angular_radius=3, color=2.0),
              albedo=0.8, density_scale=2.0, progress=False)
    a = pyvox.render(pyr, cam, threads=1, **kw)
    b = pyvox.render(pyr, cam, threads=2, **kw)
    c = pyvox.render(pyr, cam, threads=5, **kw)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, c)
    d = pyvox.render(pyr, cam, threads=2, **dict(kw, progress=True))
    np.testing.assert_array_equal(a, d)
    e = pyvox.render(pyr, cam, threads=2, seed=1, **kw)
    assert not np.array_equal(a, e)


# ---- images -----------------------------------------------------------------------------

def test08_image_files_round_trip(tmp_path, rs):
    img = rs.uniform(0, 4, size=(5, 7, 4)).astype(np.float32)
    pyvox.write_image(tmp_path / "a.exr", img)
    np.testing.assert_array_equal(pyvox.read_image(tmp_path / "a.exr"), img)
    ldr = rs.uniform(0, 1, size=(5, 7, 3)).astype(np.float32)
    pyvox.write_image(tmp_path / "a.png", ldr)
    back = pyvox.read_image(tmp_path / "a.png")
    from pyvox.image import srgb_encode
    assert np.abs(srgb_encode(back) - srgb_encode(ldr)).max() <= 0.5 / 255 + 1e-6
    assert np.abs(back - ldr).max() > 1e-4  # 8 bits: the round trip is not exact
    with pytest.raises(ValueError, match="not supported"):
        pyvox.write_image(tmp_path / "a.bmpx", img)
    with pytest.raises(ValueError, match="NaN"):
        pyvox.write_image(tmp_path / "b.exr", np.full((2, 2, 3), np.nan))
    assert not (tmp_path / "b.exr").exists()
    with pytest.raises(ValueError, match="image must be"):
        pyvox.write_image(tmp_path / "b.exr", np.ones((2, 2, 5)))
    with pytest.raises(FileNotFoundError):
        pyvox.read_image(tmp_path / "none.exr")
    (tmp_path / "junk.exr").write_bytes(b"not an image at all")
    with pytest.raises(ValueError, match="cannot read"):
        pyvox.read_image(tmp_path / "junk.exr")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.exr", "a.png", "junk.exr"]  # no temporaries left


@pytest.mark.parametrize("ext", [".exr", ".hdr", ".tif", ".tiff", ".png", ".jpg", ".jpeg"])
def test08_every_format_takes_rgba_and_grey(tmp_path, rs, ext):
    # render returns RGBA: every format listed must take it (.hdr has no alpha and failed
    # with an empty message); a grey image too
    channels = {".hdr": (3, 3), ".jpg": (3, 1), ".jpeg": (3, 1)}.get(ext, (4, 1))
    y, x = np.mgrid[0:16, 0:16] / 15.0  # smooth: JPEG's chroma subsampling smears noise
    rgba = np.stack([x, y, 0.5 * (x + y), 1.0 - 0.9 * x * y], axis=2)
    for img, c in ((rgba, channels[0]), (x * y, channels[1])):
        img = img.astype(np.float32)
        img[0, 0, ...] = 0.0  # alpha 0 (and a black grey pixel)
        pyvox.write_image(tmp_path / ("a" + ext), img)
        back = pyvox.read_image(tmp_path / ("a" + ext))
        assert back.shape == (16, 16, c)
        tol = {".hdr": 0.02, ".jpg": 0.02, ".jpeg": 0.02, ".png": 0.01}.get(ext, 0.0)
        ref = img if img.ndim == 3 else img[:, :, None]
        # the channels as given: PNG's colours are not divided or multiplied by alpha
        err = np.abs(back[:, :, :min(c, 3)] - ref[:, :, :min(c, 3)])
        assert (err.mean() if ext in (".jpg", ".jpeg") else err.max()) <= tol  # JPEG: lossy
        if c == 4:
            assert np.abs(back[:, :, 3] - ref[:, :, 3]).max() <= (0.5 / 255 + 1e-6 if ext == ".png" else 0.0)
    assert os.listdir(tmp_path) == ["a" + ext]


def test08_image_writes_that_cannot_finish_keep_the_old_file(tmp_path, monkeypatch):
    # a write that fails part way (a file-size limit stands in for a full disk or a quota):
    # an OSError naming the file, the old file kept, no temporary left, the process alive.
    # OpenImageIO's PNG writer reported such a write as success and left an empty file;
    # libjpeg's ended the process (exit 1, no exception).
    from pyvox import image
    script = (
        "import os, resource, sys, numpy as np, pyvox\n"
        "os.chdir(sys.argv[1])\n"
        "for name in ('keep.png', 'keep.jpg', 'keep.exr'):\n"
        "    pyvox.write_image(name, np.full((4, 4, 3), 0.5, np.float32))\n"
        "before = {n: open(n, 'rb').read() for n in os.listdir('.')}\n"
        "resource.setrlimit(resource.RLIMIT_FSIZE, (20000, 20000))\n"
        "big = np.random.default_rng(0).random((200, 200, 3)).astype(np.float32)\n"
        "for name in before:\n"
        "    try:\n"
        "        pyvox.write_image(name, big)\n"
        "        print(name, 'no error')\n"
        "    except OSError as e:\n"
        "        print(name, 'OSError', name in str(e))\n"
        "print('same', all(open(n, 'rb').read() == b for n, b in before.items()), sorted(os.listdir('.')))\n")
    p = subprocess.run([sys.executable, "-c", script, str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    lines = p.stdout.strip().splitlines()
    assert sorted(lines[:3]) == ["keep.exr OSError True", "keep.jpg OSError True", "keep.png OSError True"], p.stdout
    assert lines[3] == "same True ['keep.exr', 'keep.jpg', 'keep.png']", p.stdout
    # a written file that does not read back whole (the PNG writer's empty file)
    good = tmp_path / "keep.png"
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    with pytest.raises(OSError, match="keep.png: the written file does not read back"):
        image._check_written(image._oiio(), str(empty), str(good), 4, 4, 4)


# ---- CLI ---------------------------------------------------------------------------------

def test09_cli_render(tmp_path, blob16):
    src = tmp_path / "blob.npz"
    scenes.average_pyramid(blob16, 2).save(str(src))
    out = tmp_path / "out.exr"
    cmd = [sys.executable, "-m", "pyvox", "render", str(src), "-o", str(out), "--spp", "4", "--lod", "auto",
           "--width", "12", "--height", "10", "--threads", "2"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "render" in p.stderr and "120/120" in p.stderr  # the progress bar ran to the end
    img = pyvox.read_image(out)
    assert img.shape == (10, 12, 4)
    pyr = pyvox.load(str(src))
    cam = pyvox.Camera.frame(pyr, width=12, height=10)
    np.testing.assert_array_equal(img, pyvox.render(pyr, cam, spp=4, progress=False))
    bad = subprocess.run(cmd[:4] + [str(tmp_path / "missing.npz"), "-o", str(tmp_path / "x.exr")],
                         capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert bad.returncode == 2 and "missing.npz" in bad.stderr and not (tmp_path / "x.exr").exists()
    bad = subprocess.run(cmd + ["--lod", "7"], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert bad.returncode == 2 and "lod" in bad.stderr
    # --width alone gives a square image, as in `pyvox compare` (it gave width x 256)
    sq = subprocess.run(cmd[:7] + ["--spp", "1", "--width", "9", "--quiet"], capture_output=True, text=True,
                        timeout=120, cwd=tmp_path)
    assert sq.returncode == 0, sq.stderr
    assert pyvox.read_image(out).shape == (9, 9, 4)
    assert sorted(os.listdir(tmp_path)) == ["blob.npz", "out.exr"]
    # a top view from the command line, and --up
    top = subprocess.run(cmd[:7] + ["--spp", "1", "--width", "9", "--quiet", "--direction", "0,1,0"],
                         capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert top.returncode == 0, top.stderr
    cam = pyvox.Camera.frame(pyr, direction=(0, 1, 0), width=9, height=9)
    np.testing.assert_array_equal(pyvox.read_image(out), pyvox.render(pyr, cam, spp=1, progress=False))
    side = subprocess.run(cmd[:7] + ["--spp", "1", "--width", "9", "--quiet", "--up", "1,0,0"],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert side.returncode == 0, side.stderr
    cam = pyvox.Camera.frame(pyr, up=(1, 0, 0), width=9, height=9)
    np.testing.assert_array_equal(pyvox.read_image(out), pyvox.render(pyr, cam, spp=1, progress=False))
    # any OSError is a user's error, said in one line (a folder given as input, an output
    # under a file): exit 2, no traceback
    for inp, outp in ((str(tmp_path), str(tmp_path / "y.exr")), (str(src), str(src / "sub.png"))):
        bad = subprocess.run(cmd[:4] + [inp, "-o", outp], capture_output=True, text=True, timeout=120, cwd=tmp_path)
        last = bad.stderr.strip().splitlines()[-1]
        assert bad.returncode == 2 and last.startswith("pyvox render: ") and "Traceback" not in bad.stderr


def test09_cli_sigterm_during_a_write_leaves_no_temporary(tmp_path, blob16):
    # SIGTERM (timeout, kill, schedulers) used to end Python without unwinding atomic_path,
    # leaving the temporary file beside the output; it now exits 143 and cleans up
    src = tmp_path / "blob.npz"
    scenes.average_pyramid(blob16, 2).save(str(src))
    out = tmp_path / "out.exr"  # EXR: written by OpenImageIO into the temporary, then read back
    out.write_bytes(b"old")
    script = (
        "import os, signal, time, sys\n"
        "from pyvox import image, cli\n"
        "def stop(*a):\n"
        "    os.kill(os.getpid(), signal.SIGTERM)\n"
        "    time.sleep(30)\n"
        "image._check_written = stop\n"
        "sys.exit(cli.main(['render', %r, '-o', %r, '--spp', '1', '--width', '8', '--height', '8', '--quiet']))\n"
        % (str(src), str(out)))
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 143, p.stderr
    assert out.read_bytes() == b"old"
    assert sorted(os.listdir(tmp_path)) == ["blob.npz", "out.exr"]


def test10_three_albedo_numbers_for_three_materials_warn(blob16):
    # a (3,) albedo is an RGB colour; on a volume of material ids 0, 1, 2 a user may have meant
    # one grey per material, which is the (3, 1) table (new): it warns, and the table renders
    mat = (np.arange(len(blob16)) % 3).astype(np.uint32)
    vol = pyvox.SparseVolume(blob16.coords, blob16.sggx, blob16.coverage, material=mat)
    cam = pyvox.Camera.frame(vol, width=8, height=8)
    with pytest.warns(RuntimeWarning, match="one RGB colour"):
        rgb = pyvox.render(vol, cam, spp=2, albedo=[0.1, 0.5, 0.9], progress=False)
    grey = pyvox.render(vol, cam, spp=2, albedo=[[0.1], [0.5], [0.9]], progress=False)
    np.testing.assert_array_equal(grey, pyvox.render(vol, cam, spp=2, albedo=[[0.1] * 3, [0.5] * 3, [0.9] * 3],
                                                     progress=False))
    assert not np.array_equal(rgb, grey)
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pyvox.render(vol, cam, spp=1, albedo=[0.5, 0.5, 0.5], progress=False)   # a grey triple: no doubt
        pyvox.render(blob16, cam, spp=1, albedo=[0.1, 0.5, 0.9], progress=False)  # one material
