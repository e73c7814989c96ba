"""Path tracer, light transport: white furnace for every phase with and without MIS, the C
tracer against the numpy reference tracer, the tracer's samplers (chi-square), albedo
per material id."""
import math

import numpy as np
import pytest
from scipy import stats

import pyvox
from pyvox.native import ext
from pyvox.reference import render as ref
from pyvox.reference import scenes
from pyvox.render import envmap_cdfs

PHASES = ["isotropic", "specular", "diffuse", "fiber", "fiber-smooth"]


def _phase_kw(phase):
    """render() arguments of a test phase name: "fiber-smooth" is the fiber with roughness 0."""
    return dict(phase="fiber", fiber_roughness=0.0) if phase == "fiber-smooth" else dict(phase=phase)


def per_sample(volume, camera, n, **kw):
    """(n, H, W, 4): n independent one-sample renders (seed k, spp 1), for per-pixel variances."""
    return np.stack([pyvox.render(volume, camera, spp=1, seed=k, progress=False, **kw) for k in range(n)])


def replicates(volume, camera, n, spp, **kw):
    """Mean and standard error per pixel from n independent renders of spp samples each."""
    reps = np.stack([pyvox.render(volume, camera, spp=spp, seed=1000 + k, progress=False, **kw) for k in range(n)])
    return reps.mean(axis=0), reps.std(axis=0, ddof=1) / math.sqrt(n)


@pytest.fixture(scope="module")
def blob16():
    return scenes.blob(16)


@pytest.fixture(scope="module")
def yarn16():
    return scenes.blob(16, orientation="tangents", roughness=0.2)


@pytest.mark.parametrize("mis", [True, False], ids=["mis", "phase-only"])
@pytest.mark.parametrize("phase", PHASES)
@pytest.mark.parametrize("density_scale", [0.5, 4.0])
def test01_white_furnace(phase, mis, density_scale, blob16, yarn16):
    # albedo 1 in a constant environment 1: every path carries exactly 1 back, whatever
    # the density, phase or sampling strategy; with MIS each sample is noisy but unbiased
    vol = yarn16 if phase.startswith("fiber") else blob16
    cam = pyvox.Camera.frame(vol, width=10, height=10, margin=0.6)
    s = per_sample(vol, cam, 128, mis=mis, albedo=1.0, env=1.0, density_scale=density_scale,
                   max_depth=100000, **_phase_kw(phase))
    assert s[..., 3].mean() > 0.3  # the medium fills much of the image
    rgb = s[..., :3]
    if not mis or phase == "fiber-smooth":  # the smooth fiber is never light-sampled
        np.testing.assert_array_equal(rgb, 1.0)
        return
    mean = rgb.mean(axis=0)
    se = rgb.std(axis=0, ddof=1) / math.sqrt(len(s))
    assert abs(rgb.mean() - 1.0) < 0.01, rgb.mean()
    hit = se > 0  # pixels whose camera rays all missed the medium return exactly 1
    np.testing.assert_array_equal(mean[~hit], 1.0)
    z = (mean[hit] - 1.0) / se[hit]
    assert np.all(np.abs(z) < 5) and (z ** 2).mean() < 1.5, (np.abs(z).max(), (z ** 2).mean())


def _env_map(H=16, W=32):
    th = (np.arange(H) + 0.5) / H
    ph = (np.arange(W) + 0.5) / W
    env = np.stack([0.2 + np.cos(np.pi * th)[:, None] ** 2 * np.ones(W),
                    0.5 + 0.4 * np.sin(2 * np.pi * ph)[None, :] * np.ones((H, 1)),
                    np.full((H, W), 0.3)], -1)
    env[2:4, 5:8] = 4.0  # a bright patch: the map's importance sampling matters
    return env


CASES = {
    # name: (volume kind, render arguments)
    "isotropic-sun-materials": ("blob", dict(phase="isotropic", albedo=[[0.9, 0.5, 0.3], [0.3, 0.6, 0.9]], env=0.5,
                                             sun=dict(direction=(0.3, 1, 0.2), angular_radius=15, color=(2, 2, 1.5)),
                                             density_scale=2.0)),
    "specular-envmap-lod-auto": ("pyramid", dict(phase="specular", albedo=0.8, env="map", density_scale=3.0)),
    "diffuse-envmap-sun-lod-1": ("pyramid", dict(phase="diffuse", albedo=(0.9, 0.8, 0.7), env="map", lod=1,
                                                 sun=dict(direction=(-0.5, 0.7, 0.2), angular_radius=20,
                                                          color=1.0), density_scale=3.0)),
    "fiber-tangents": ("yarn", dict(phase="fiber", albedo=0.85, env=(0.4, 0.6, 0.9), density_scale=2.0,
                                    sun=dict(direction=(0.1, 1, -0.4), angular_radius=15, color=2.0))),
    # the sun carries most of the light here: the phase-only reference needs more samples
    "fiber-rough-sun": ("yarn", dict(phase="fiber", fiber_roughness=0.6, albedo=0.85, env=0.3, density_scale=2.0,
                                     sun=dict(direction=(0.1, 1, -0.4), angular_radius=15, color=3.0),
                                     ref_spp=4000)),
    "fiber-smooth": ("yarn", dict(phase="fiber", fiber_roughness=0.0, albedo=0.85, env=(0.4, 0.6, 0.9),
                                  density_scale=2.0, sun=dict(direction=(0.1, 1, -0.4), angular_radius=15,
                                                              color=2.0))),
    "specular-isotropic-density": ("blob", dict(phase="specular", albedo=0.9, env="map", density_mode="isotropic",
                                                density_scale=2.0)),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test02_c_tracer_matches_numpy_reference(case, blob16, yarn16):
    # the reference samples directions from the phase only, with one global majorant and
    # no Russian roulette: agreement checks block DDA, regular/delta tracking, light
    # sampling, MIS weights, env-map and sun pdfs, lobe choice and LoD selection
    kind, kw = CASES[case]
    kw = dict(kw)
    ref_spp = kw.pop("ref_spp", 1000)
    vol = {"blob": blob16, "yarn": yarn16, "pyramid": None}[kind]
    if kind == "pyramid":
        vol = scenes.average_pyramid(blob16, 3)
    if isinstance(kw.get("env"), str):
        kw["env"] = _env_map()
    centre = np.array([0.5, 0.5, 0.5])
    d = np.array([0.3, 0.4, 1.0]) / np.linalg.norm([0.3, 0.4, 1.0])
    cam = pyvox.Camera(centre + 1.6 * d, centre, fov=45, width=8, height=8)
    m, var = ref.path_trace(vol, cam, ref_spp, max_depth=12, seed=5, **kw)
    c, se = replicates(vol, cam, 24, 32, max_depth=12, **kw)
    z = (c - m) / np.sqrt(var + se ** 2 + 1e-12)
    assert abs(c[..., :3].mean() - m[..., :3].mean()) < 0.015 * m[..., :3].mean()
    assert np.all(np.abs(z) < 5) and (z[..., :3] ** 2).mean() < 1.6, (np.abs(z).max(), (z ** 2).mean())


def test03_albedo_table_per_material_and_image_orientation(blob16):
    # material 0 is the half x < 0.5, material 1 the other; seen from +z with y up, the
    # image's right half is +x: red on the left, blue on the right
    cam = pyvox.Camera((0.5, 0.5, 3.0), (0.5, 0.5, 0.5), fov=30, width=16, height=16)
    img = pyvox.render(blob16, cam, spp=32, phase="isotropic", albedo=[[1, 0, 0], [0, 0, 1]], env=1.0,
                       max_depth=1, progress=False)
    # green has albedo 0 everywhere, so G is the environment seen through the medium,
    # the same in every channel (one random stream for all three); R - G and B - G are
    # the light scattered by material 0 and 1
    rgb = img[..., :3].astype(np.float64)
    red, blue = rgb[..., 0] - rgb[..., 1], rgb[..., 2] - rgb[..., 1]
    assert red.min() >= -1e-6 and blue.min() >= -1e-6
    assert red[:, :8].sum() > 20 * blue[:, :8].sum() and blue[:, 8:].sum() > 20 * red[:, 8:].sum()


def test04_envmap_sampler_chi2(rs):
    H, W = 8, 16
    env = rs.uniform(0, 1, size=(H, W, 3))
    env[2, :5] = 0.0  # texels with no light are never drawn
    env[5, 7] = 30.0
    marg, cond, _ = envmap_cdfs(env)
    n = 200000
    u = rs.random((n, 2)).astype(np.float32)
    d, pdf, pdf_eval = ext().tracer_sample("envmap", marg, cond, u)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, rtol=1e-5)
    uu, vv = ref.latlong_uv(d.astype(np.float64))
    col = np.minimum((uu * W).astype(int), W - 1)
    row = np.minimum((vv * H).astype(int), H - 1)
    counts = np.bincount(row * W + col, minlength=H * W)
    p = ref.envmap_texel_probs(env).ravel()
    assert counts[p == 0].sum() == 0
    keep = p > 0
    chi2, pval = stats.chisquare(counts[keep], p[keep] / p[keep].sum() * n)
    assert pval > 1e-3, (chi2, pval)
    # the returned pdf is the solid-angle density, and pv_envmap_pdf agrees with it
    np.testing.assert_allclose(pdf, pdf_eval, rtol=2e-3)
    expect = p[row * W + col] * W * H / (2 * np.pi ** 2 * np.sin(np.pi * vv))
    np.testing.assert_allclose(pdf, expect, rtol=2e-3)


@pytest.mark.parametrize("radius", [25.0, 0.01])
def test05_cone_sampler_chi2(radius, rs):
    # the cone is given by omc = 1 - cos r (in float32, cos r rounds to 1 below ~0.014 degrees);
    # 1 - cos theta is read back from |d x a|, which keeps its precision in a small cone
    axis = np.array([0.3, -0.5, 0.81], np.float32)
    axis /= np.linalg.norm(axis)
    omc = 2.0 * math.sin(0.5 * math.radians(radius)) ** 2
    n = 100000
    d = ext().tracer_sample("cone", axis, np.array([omc], np.float32), rs.random((n, 2)).astype(np.float32))
    d = d.astype(np.float64)
    a = axis.astype(np.float64)
    sin2 = (np.cross(d, a) ** 2).sum(axis=1) / (d * d).sum(axis=1)
    one_minus = sin2 / (1.0 + np.sqrt(1.0 - sin2))            # 1 - cos theta without cancellation
    assert np.all(d @ a > 0) and one_minus.max() <= omc * (1 + 2e-3)
    # uniform in solid angle: 1 - cos theta uniform on [0, omc], azimuth uniform
    b1 = np.cross(a, [1.0, 0, 0])
    b1 /= np.linalg.norm(b1)
    b2 = np.cross(a, b1)
    phi = np.arctan2(d @ b2, d @ b1)
    ci = np.minimum((one_minus / omc * 8).astype(int), 7)
    pi_ = np.minimum(((phi + np.pi) / (2 * np.pi) * 8).astype(int), 7)
    counts = np.bincount(ci * 8 + pi_, minlength=64)
    chi2, pval = stats.chisquare(counts)
    assert pval > 1e-3, (chi2, pval)


@pytest.mark.parametrize("beta", [0.0, 0.25])
@pytest.mark.parametrize("seed", [0, 1])
def test06_fiber_sampler_matches_reference_two_sample_chi2(seed, beta, rs):
    # pv_fiber_sample draws a tangent t ~ D(t)|sin(wi, t)| and scatters on its cone (beta 0)
    # or the rough fiber's lobe; the numpy reference does the same from
    # pyvox.sggx.sample_ndf, with its own numbers
    S = pyvox.sggx.from_normal(np.array([[0.2, 0.9, -0.4]]), 0.35)[0]
    wi = np.array([0.6, -0.2, 0.77])
    wi /= np.linalg.norm(wi)
    n = 40000
    Sn = np.tile(S, (n, 1)).astype(np.float32)
    win = np.tile(wi, (n, 1)).astype(np.float32)
    key = np.stack([np.full(n, seed + 7), np.arange(n)], 1).astype(np.uint32)
    wo_c = ext().tracer_sample("fiber", Sn, win, key, beta).astype(np.float64)
    wo_r = ref._fiber_sample(Sn.astype(np.float64), win.astype(np.float64), np.random.default_rng(seed), beta=beta)
    np.testing.assert_allclose(np.linalg.norm(wo_c, axis=1), 1.0, rtol=1e-5)

    def bins(w):
        ct = np.minimum(((w[:, 2] + 1) / 2 * 10).astype(int), 9)
        ph = np.minimum(((np.arctan2(w[:, 1], w[:, 0]) + np.pi) / (2 * np.pi) * 12).astype(int), 11)
        return np.bincount(ct * 12 + ph, minlength=120)

    table = np.stack([bins(wo_c), bins(wo_r)])
    table = table[:, table.sum(axis=0) >= 10]
    chi2, pval, _, _ = stats.chi2_contingency(table)
    assert pval > 1e-3, (chi2, pval)
    # the scatter is not isotropic: the test has power
    assert stats.chisquare(table[0]).pvalue < 1e-6


def _unit(v):
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@pytest.mark.parametrize("beta", [0.05, 0.25, 1.0])
def test08_rough_fiber_pdf_normalised_reciprocal_and_c_equals_reference(beta, rs):
    # the C phase value (pv_fiber_rough_eval) equals the reference's sum of tent images,
    # integrates to 1 over the sphere for every wi, and is reciprocal
    t = _unit([0.3, -0.5, 0.8])
    n = 400000
    d = _unit(rs.normal(size=(n, 3)))
    for wi in (_unit([0.9, 0.1, -0.2]), t * 0.999 + 0.0447 * _unit(np.cross(t, [1.0, 0, 0])), _unit([-0.2, 0.3, 0.1])):
        wi = _unit(wi)
        pc = ext().tracer_sample("fiber_eval", np.tile(t, (n, 1)).astype(np.float32),
                                 np.tile(wi, (n, 1)).astype(np.float32), d.astype(np.float32), beta)
        pr = ref.fiber_rough_pdf(t, wi, d, beta)
        np.testing.assert_allclose(pc, pr, rtol=2e-4, atol=2e-4 * pr.max())
        f = pr * 4 * np.pi  # uniform directions: E[f] = the integral of the pdf
        assert abs(f.mean() - 1.0) < 5 * f.std() / math.sqrt(n), (f.mean(), f.std() / math.sqrt(n))
        np.testing.assert_allclose(ref.fiber_rough_pdf(t, wi, d[:1000], beta),
                                   ref.fiber_rough_pdf(t, d[:1000], wi, beta), rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="beta"):
        ext().tracer_sample("fiber_eval", t[None].astype(np.float32), t[None].astype(np.float32),
                            t[None].astype(np.float32), 0.0)


@pytest.mark.parametrize("beta", [0.1, 0.25, 0.8])
def test09_rough_fiber_sampler_chi2_against_its_pdf(beta, rs):
    # samples of the rough lobe, binned in (s = wo . t, azimuth), against the pdf's
    # probability of each bin (1-D quadrature in s; the azimuth is uniform). wi near
    # grazing makes the fold at s = +-1 matter.
    t = _unit([0.2, 0.9, -0.4])
    n = 100000
    for s0 in (0.1, 0.93):
        wi = -(s0 * t) + math.sqrt(1 - s0 * s0) * _unit(np.cross(t, [0.0, 0.0, 1.0]))
        wo = ref.fiber_rough_scatter(np.tile(t, (n, 1)), np.tile(wi, (n, 1)), beta, rs.random(n), rs.random(n))
        np.testing.assert_allclose(np.linalg.norm(wo, axis=1), 1.0, rtol=1e-12)
        b1 = _unit(np.cross(t, [1.0, 0, 0]))
        b2 = np.cross(t, b1)
        s = wo @ t
        phi = np.arctan2(wo @ b2, wo @ b1)
        edges = np.linspace(-1, 1, 41)
        sb = np.clip(np.searchsorted(edges, s, side="right") - 1, 0, 39)
        pb = np.minimum(((phi + np.pi) / (2 * np.pi) * 6).astype(int), 5)
        counts = np.bincount(sb * 6 + pb, minlength=240).reshape(40, 6)
        # pdf of s along a great circle through t: fiber_rough_pdf * 2 pi, integrated per bin
        fine = np.linspace(-1, 1, 40 * 400 + 1)
        mid = 0.5 * (fine[1:] + fine[:-1])
        w = mid[:, None] * t + np.sqrt(1 - mid[:, None] ** 2) * b1
        dens = ref.fiber_rough_pdf(t, wi, w, beta) * 2 * np.pi * np.diff(fine)
        p_s = dens.reshape(40, 400).sum(axis=1)
        assert abs(p_s.sum() - 1.0) < 1e-6
        expected = (p_s[:, None] / 6.0 * n).repeat(6, axis=1)
        keep = expected > 5
        assert counts[~keep].sum() <= max(5, 1e-3 * n)
        chi2, pval = stats.chisquare(counts[keep], expected[keep] * counts[keep].sum() / expected[keep].sum())
        assert pval > 1e-3, (beta, s0, chi2, pval)


@pytest.mark.parametrize("phase", ["specular", "diffuse"])
def test07_white_furnace_on_multi_lobe_lod_levels(phase, blob16):
    # a pyramid from the LoD builder: levels 1 and 2 hold up to 3 weighted lobes a voxel,
    # so the lobe mixture (lobe chosen ~ weight x projected area, MIS per lobe) is tested
    from pyvox.lod import build_lod
    pyr = build_lod(blob16, levels=2, method="sggxh", max_lobes=3, progress=False)
    assert (pyr.levels[2].weights > 0).sum(axis=1).max() >= 2
    cam = pyvox.Camera.frame(blob16, width=10, height=10, margin=0.6)
    for lod in (1, 2):
        # 1024 one-sample renders: the image mean's standard error is 0.0008 (specular) to
        # 0.0021 (diffuse, level 2), so the 1% check is over 4.7 sigma (at 128 it was 1.7)
        s = per_sample(pyr, cam, 1024, lod=lod, phase=phase, albedo=1.0, env=1.0, density_scale=2.0,
                       max_depth=100000)
        rgb = s[..., :3]
        assert abs(rgb.mean() - 1.0) < 0.01, (lod, rgb.mean())
        mean, se = rgb.mean(axis=0), rgb.std(axis=0, ddof=1) / math.sqrt(len(s))
        hit = se > 0
        z = (mean[hit] - 1.0) / se[hit]
        assert np.all(np.abs(z) < 5) and (z ** 2).mean() < 1.5, (np.abs(z).max(), (z ** 2).mean())
        flat = pyvox.render(pyr, cam, spp=16, lod=lod, phase=phase, albedo=1.0, env=1.0, density_scale=2.0,
                            max_depth=100000, mis=False, progress=False)
        np.testing.assert_array_equal(flat[..., :3], 1.0)


def test08_small_sun_keeps_its_brightness(blob16):
    # the sun's irradiance is fixed, so with the isotropic phase its size only softens shadows;
    # with cos r in float32 the disc darkened below ~0.05 degrees and went black at 0.01
    # (audit helper-21 F1): the tracer now keeps 1 - cos r and tests |d x a|
    cam = pyvox.Camera((0.5, 0.5, 2.5), (0.5, 0.5, 0.5), fov=30, width=12, height=12)

    def mean(r):
        img = pyvox.render(blob16, cam, spp=64, phase="isotropic", env=0.0, max_depth=4, progress=False,
                           sun=dict(direction=(0.3, 1, 0.2), angular_radius=r, color=3.0))
        return float(img[..., :3].mean())
    big = mean(2.0)
    assert big > 0.05
    for r in (0.05, 0.01, 0.002):
        assert abs(mean(r) / big - 1.0) < 0.02, r
