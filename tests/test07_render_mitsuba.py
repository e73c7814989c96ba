"""Path tracer against Mitsuba 3 on an exported volume, and the export's file format.

Mitsuba 3.9.1's built-in ``sggx`` phase samples the wrong distribution (DESIGN §4), so the
comparison uses the isotropic phase and the isotropic density mode, where the two
renderers solve the same transport problem.
"""
import math
import os
import struct
import xml.etree.ElementTree as ET

import numpy as np
import pytest

import pyvox
from pyvox import export
from pyvox.render import convert_lobes
from pyvox.volume import LodLevel
from pyvox.reference import scenes


def read_vol(path):
    """Mitsuba's .vol (version 3, float32): (grid (Z, Y, X, C), bbox (2, 3))."""
    with open(path, "rb") as f:
        raw = f.read()
    assert raw[:3] == b"VOL" and raw[3] == 3
    enc, X, Y, Z, C = struct.unpack("<iiiii", raw[4:24])
    assert enc == 1
    bbox = np.array(struct.unpack("<6f", raw[24:48])).reshape(2, 3)
    data = np.frombuffer(raw[48:], dtype="<f4")
    assert data.size == X * Y * Z * C
    return data.reshape(Z, Y, X, C), bbox


def test01_export_writes_grids_and_scene(tmp_path):
    vol = scenes.blob(8, origin=(1.0, -2.0, 0.5))
    cam = pyvox.Camera.frame(vol, width=20, height=10, fov=35)
    albedo = [[0.9, 0.5, 0.3], [0.3, 0.6, 0.9]]
    scene = export.mitsuba(vol, str(tmp_path / "m"), camera=cam, env=(0.5, 1, 2), albedo=albedo,
                           density_scale=3.0, spp=7, max_depth=9)
    files = sorted(os.listdir(tmp_path / "m"))
    assert files == ["S.vol", "albedo.vol", "density.vol", "scene.xml"]
    dens, bbox = read_vol(tmp_path / "m" / "density.vol")
    np.testing.assert_allclose(bbox, [[1.0, -2.0, 0.5], [2.0, -1.0, 1.5]])
    assert dens.shape == (8, 8, 8, 1)
    c = vol.coords
    sigma = (-np.log1p(-vol.coverage.astype(np.float64)) / vol.voxel_size).mean(axis=1)
    np.testing.assert_allclose(dens[c[:, 2], c[:, 1], c[:, 0], 0], sigma, rtol=1e-6)
    empty = np.ones(dens.shape[:3], bool)
    empty[c[:, 2], c[:, 1], c[:, 0]] = False
    assert np.all(dens[empty] == 0)
    alb, _ = read_vol(tmp_path / "m" / "albedo.vol")
    np.testing.assert_allclose(alb[c[:, 2], c[:, 1], c[:, 0]], np.float32(albedo)[vol.material])
    S, _ = read_vol(tmp_path / "m" / "S.vol")
    np.testing.assert_allclose(S[c[:, 2], c[:, 1], c[:, 0]], vol.sggx)
    root = ET.parse(scene).getroot()
    assert root.find("integrator/integer[@name='max_depth']").get("value") == "10"
    assert root.find("sensor/sampler/integer").get("value") == "7"
    assert root.find("sensor/film/integer[@name='width']").get("value") == "20"
    assert float(root.find("sensor/float[@name='fov']").get("value")) == 35.0
    assert root.find("medium/phase").get("type") == "isotropic"
    with pytest.raises(ValueError, match="phase"):
        export.mitsuba(vol, str(tmp_path / "n"), phase="hg")
    assert root.find("emitter").get("type") == "constant"
    with pytest.raises(ValueError, match="env"):
        export.mitsuba(vol, str(tmp_path / "n"), env=np.ones((4, 8, 2)))
    env = np.random.default_rng(3).uniform(0, 2, size=(4, 8, 3)).astype(np.float32)
    scene = export.mitsuba(vol, str(tmp_path / "e"), env=env)
    assert ET.parse(scene).getroot().find("emitter").get("type") == "envmap"
    np.testing.assert_array_equal(pyvox.read_image(tmp_path / "e" / "env.exr"), env)


def test01b_tangent_lobes_export_as_flake_lobes(tmp_path):
    """S.vol holds flake normals, what a microflake phase reads: a curve volume's tangent lobes
    go out as their fiber-like flake lobes (render's specular conversion), a mesh's as they are."""
    vol = scenes.blob(8, orientation="tangents")
    export.mitsuba(vol, str(tmp_path / "t"), phase="sggx")
    S, _ = read_vol(tmp_path / "t" / "S.vol")
    c = vol.coords
    got = S[c[:, 2], c[:, 1], c[:, 0]]
    np.testing.assert_allclose(got, convert_lobes(vol.sggx, "flakes"), atol=1e-6)
    # a fiber's flake lobe is flat across the tangent: the tangent is its smallest eigenvector
    t = np.linalg.eigh(pyvox.sggx.to_matrix(vol.sggx[:1]))[1][0][:, -1]
    assert float(t @ pyvox.sggx.to_matrix(got[:1])[0] @ t) < 0.2
    assert not np.allclose(got, vol.sggx, atol=1e-2)


def test01c_several_lobes_export_as_the_fit_of_their_mixture(tmp_path):
    """A voxel of several lobes goes out as the closed-form fit of its mixture (the limit of
    fitting its pooled flakes), not the average of the matrices, which over-weights broad
    lobes: a flat lobe and an isotropic one of equal mass fit diag(1/9, 1/9, 1) (mean |m.z|
    = 1/2 + 1/4, |m.x| = 1/4), where the average is diag(1/2, 1/2, 1). A voxel of one
    weighted lobe keeps its bits."""
    flat, iso = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0], [1.0, 1.0, 1.0, 0.0, 0.0, 0.0]
    tilted = pyvox.sggx.from_normal([0.6, 0.0, 0.8], 0.05)
    lobes = np.array([[flat, iso], [tilted, iso], [flat, tilted]])
    weights = np.array([[0.5, 0.5], [1.0, 0.0], [0.25, 0.75]])
    got = export.single_lobes(lobes, weights)
    np.testing.assert_allclose(got[0], [1 / 9, 1 / 9, 1, 0, 0, 0], atol=1e-12)
    assert np.array_equal(got[1], tilted)
    np.testing.assert_allclose(got[2], pyvox.sggx.refit_exact(lobes[2], weights[2]), atol=0)
    # the fit of pooled NDF samples tends to it
    d = np.concatenate([pyvox.sggx.sample_ndf(S, n, seed=i + 1) for i, (S, n) in enumerate(((flat, 40000), (tilted, 120000)))])
    np.testing.assert_allclose(pyvox.sggx.fit(d), got[2], atol=5e-3)
    lev = LodLevel(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]]), lobes, weights, np.full((3, 3), 0.5), dims=(2, 2, 1))
    export.mitsuba(lev, str(tmp_path / "k"), phase="sggx")
    S, _ = read_vol(tmp_path / "k" / "S.vol")
    np.testing.assert_allclose(S[lev.coords[:, 2], lev.coords[:, 1], lev.coords[:, 0]], got, rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match="weights"):
        export.single_lobes(lobes, weights[:, :1])


def test02_agrees_with_mitsuba_isotropic(tmp_path):
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    vol = scenes.blob(16)
    cam = pyvox.Camera.frame(vol, width=16, height=16, margin=0.75)
    kw = dict(env=(0.8, 1.0, 1.2), albedo=[[0.9, 0.5, 0.3], [0.3, 0.6, 0.9]], density_scale=2.0, max_depth=64)
    scene = mi.load_file(export.mitsuba(vol, str(tmp_path / "m"), camera=cam, spp=16, **kw))
    n, spp = 16, 16  # 256 samples per pixel in all, as independent replicates for the noise
    ours = np.stack([pyvox.render(vol, cam, spp=spp, seed=k, phase="isotropic", density_mode="isotropic",
                                  progress=False, **kw)[..., :3] for k in range(n)]).astype(np.float64)
    theirs = np.stack([np.array(mi.render(scene, seed=k, spp=spp))[..., :3] for k in range(n)]).astype(np.float64)
    assert theirs.shape == ours.shape
    a, b = ours.mean(axis=0), theirs.mean(axis=0)
    # noise of both means, floored at float32 rounding (Mitsuba's background pixels vary
    # in the last bits between runs)
    se = np.sqrt(ours.var(axis=0, ddof=1) / n + theirs.var(axis=0, ddof=1) / n + (1e-6 * b) ** 2)
    z = (a - b) / se
    medium = ours.std(axis=0).max(axis=-1) > 0
    assert medium.sum() > 0.4 * medium.size  # the medium covers much of the image
    assert abs(a.mean() - b.mean()) < 0.01 * b.mean(), (a.mean(), b.mean())
    for ch in range(3):  # per channel too: the albedo per material and the env colour
        assert abs(a[..., ch].mean() - b[..., ch].mean()) < 0.01 * b[..., ch].mean()
    assert np.all(np.abs(z) < 5) and (z ** 2).mean() < 1.5, (np.abs(z).max(), (z ** 2).mean())
    # the medium is visible: the comparison is not of two backgrounds
    assert np.abs(a - np.array([0.8, 1.0, 1.2])).max() > 0.3
    assert math.isfinite(float(z.sum()))


def test03_agrees_with_mitsuba_under_an_env_map(tmp_path):
    # the lat-long convention is Mitsuba's; its envmap filters bilinearly, so the map is
    # given with every texel repeated 8x8 (nearest and bilinear then differ only in thin
    # bands at the texel edges), and pixels are compared in the mean and on average
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    vol = scenes.blob(16)
    cam = pyvox.Camera.frame(vol, direction=(0.3, 0.2, 1.0), width=16, height=16, fov=60, margin=0.6)
    rs = np.random.default_rng(11)
    env = np.repeat(np.repeat(rs.uniform(0.1, 2.0, size=(8, 16, 3)), 8, axis=0), 8, axis=1).astype(np.float32)
    kw = dict(env=env, albedo=0.8, density_scale=2.0, max_depth=64)
    scene = mi.load_file(export.mitsuba(vol, str(tmp_path / "m"), camera=cam, spp=256, **kw))
    ours = pyvox.render(vol, cam, spp=256, phase="isotropic", density_mode="isotropic", progress=False,
                        **kw)[..., :3].astype(np.float64)
    theirs = np.array(mi.render(scene, seed=3))[..., :3].astype(np.float64)
    for ch in range(3):
        assert abs(ours[..., ch].mean() - theirs[..., ch].mean()) < 0.01 * theirs[..., ch].mean()
    # per pixel: 256-spp noise and the filter bands give ~3% mean absolute difference;
    # a mirrored, flipped or rotated map gives over 30% (measured)
    assert np.abs(ours - theirs).mean() < 0.08 * theirs.mean()
    assert ours.std() > 0.2  # the map shows: the test would see a rotated or mirrored map
