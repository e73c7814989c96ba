"""Path tracer, the medium: delta, ratio and regular tracking against exact optical depth,
a homogeneous slab against the analytic transmittance and single scattering, empty and
opaque volumes, extreme densities."""
import math

import numpy as np
import pytest

import pyvox
from pyvox.native import ext
from pyvox.reference import render as ref
from pyvox.reference import scenes
from pyvox.render import prepare


def slab(n=32, thickness=4, h=1.0 / 16, coverage=(0.3, 0.5, 0.2)):
    """An n x thickness x n block of identical voxels: a homogeneous, directional slab in y."""
    g = np.stack(np.meshgrid(np.arange(n), np.arange(thickness), np.arange(n), indexing="ij"), -1).reshape(-1, 3)
    S = np.tile([1.0, 1.0, 1.0, 0.0, 0.0, 0.0], (len(g), 1))
    cov = np.tile(coverage, (len(g), 1))
    return pyvox.SparseVolume(g, S, cov, voxel_size=h, dims=(n, thickness, n))


def slab_sigma(coverage, h, d):
    """sigma_t(d) of the slab (DESIGN §6)."""
    s = -np.log1p(-np.asarray(coverage, np.float64)) / h
    d = np.asarray(d, np.float64) / np.linalg.norm(d)
    return float(np.sum(d * d * s))


def probe(op, volume, origins, dirs, n, density_scale=1.0, regular_depth=4.0, seed=0):
    """n independent samples of each ray's transmittance estimate, (rays, n) float64.

    Each sample is its own ray id (key) in tracer_probe, so the samples are independent.
    """
    cam = pyvox.Camera((0, 0, -5), (0, 0, 0), width=1, height=1)
    args = prepare(volume, cam, spp=1, lod=0, density_scale=density_scale, regular_depth=regular_depth,
                   seed=seed, threads=1)
    o = np.repeat(np.asarray(origins, np.float64), n, axis=0)
    d = np.repeat(np.asarray(dirs, np.float32), n, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return ext().tracer_probe(op, *args, o, d, 1).reshape(len(origins), n)


@pytest.mark.parametrize("op", ["delta", "ratio"])
@pytest.mark.parametrize("regular_depth", [np.inf, 0.0], ids=["woodcock", "regular"])
def test01_tracking_unbiased_on_heterogeneous_blob(op, regular_depth, rs):
    # delta (flight escapes or not) and ratio tracking through the SGGX blob, directional
    # density, against the exact optical depth cut at every voxel plane
    vol = scenes.blob(16)
    n_rays, n = 12, 4000
    dirs = rs.normal(size=(n_rays, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    target = 0.5 + 0.35 * rs.uniform(-1, 1, size=(n_rays, 3))
    origins = target - 2.0 * dirs
    T = ref.transmittance(vol, origins, dirs.astype(np.float32).astype(np.float64), density_scale=0.25)
    assert T.min() < 0.3 and T.max() > 0.6  # the rays see a range of optical depths
    est = probe(op, vol, origins, dirs, n, density_scale=0.25, regular_depth=regular_depth)
    mean, se = est.mean(axis=1), est.std(axis=1, ddof=1) / math.sqrt(n)
    if regular_depth == 0.0 and op == "ratio":
        # regular tracking of a shadow ray is exact: no variance at all
        assert np.all(se == 0)
        np.testing.assert_allclose(mean, T, rtol=2e-5, atol=1e-7)
        return
    if op == "delta":
        assert set(np.unique(est)) <= {0.0, 1.0}
    z = (mean - T) / se
    assert np.all(np.abs(z) < 4.5), (mean, T, z)


@pytest.mark.parametrize("density_scale,regular_depth", [(0.5, np.inf), (0.5, 0.0), (2.0, 4.0)],
                         ids=["woodcock", "regular", "default"])
def test02_slab_transmittance_matches_beer_lambert(density_scale, regular_depth):
    cov, h, thick = (0.3, 0.5, 0.2), 1.0 / 16, 4
    vol = slab(coverage=cov, h=h, thickness=thick)
    dirs = np.array([[0, -1, 0], [0.4, -1, 0.1], [-0.3, -1, 0.6], [0.9, -1, -0.5]], np.float64)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    centre = np.array([1.0, 0.5 * thick * h, 1.0])
    origins = centre - 0.8 * dirs / -dirs[:, 1:2]  # from above, all cross the slab near its centre
    tau = np.array([density_scale * slab_sigma(cov, h, d) * thick * h / -d[1] for d in dirs])
    assert 0.5 < tau.min() and tau.max() < 8
    T = np.exp(-tau)
    for op in ("delta", "ratio"):
        est = probe(op, vol, origins, dirs, 3000, density_scale=density_scale, regular_depth=regular_depth)
        mean, se = est.mean(axis=1), est.std(axis=1, ddof=1) / math.sqrt(est.shape[1])
        if regular_depth == 0.0 and op == "ratio":
            np.testing.assert_allclose(mean, T, rtol=1e-5)
        else:
            assert np.all(np.abs(mean - T) < 4.5 * se), (op, mean, T)


def test03_slab_single_scattering_matches_analytic():
    # sun from above, no environment, isotropic phase, max_depth=1: the image is the
    # single-scattered radiance of an infinite slab (the slab is 12x wider than the sun's
    # lateral offset and the view's footprint)
    cov, h, thick = (0.3, 0.5, 0.2), 1.0 / 16, 4
    vol = slab(n=64, coverage=cov, h=h, thickness=thick)
    sun_dir = np.array([0.3, 1.0, 0.2])
    sun_dir /= np.linalg.norm(sun_dir)
    E, albedo, W = 2.0, 0.8, 12
    cam = pyvox.Camera((2.0, 2.25, 2.0), (2.0, 0.0, 2.1), up=(0, 0, 1), fov=8.0, width=W, height=W)
    reps = np.stack([pyvox.render(vol, cam, spp=32, phase="isotropic", albedo=albedo, env=0.0, seed=seed,
                                  sun=dict(direction=sun_dir, angular_radius=0.5, color=E), max_depth=1,
                                  progress=False) for seed in range(32)])
    img, se = reps.mean(axis=0), reps.std(axis=0, ddof=1) / math.sqrt(len(reps))
    # the analytic value averaged over an 8x8 grid of film positions in each pixel
    f = (np.arange(8 * W) + 0.5) / (8 * W)
    sx = (2 * f - 1) * cam.tan_half
    d = cam.forward[None, None] + sx[None, :, None] * cam.right + (-sx)[:, None, None] * cam.up
    d = d.reshape(-1, 3) / np.linalg.norm(d.reshape(-1, 3), axis=1, keepdims=True)
    s_sun = slab_sigma(cov, h, sun_dir)
    L = np.array([ref.slab_single_scatter(slab_sigma(cov, h, v), s_sun, thick * h, -v[1], sun_dir[1], albedo, E)
                  for v in d]).reshape(W, 8, W, 8).mean(axis=(1, 3))
    got, expect = img[..., 0].mean(), L.mean()
    assert abs(got - expect) < 0.01 * expect, (got, expect)
    z = (img[..., 0] - L) / se[..., 0]
    assert np.all(np.abs(z) < 5) and (z ** 2).mean() < 1.5, z
    np.testing.assert_array_equal(img[..., 0], img[..., 2])  # a grey medium stays grey
    # a camera ray meets the slab with probability 1 - exp(-2.8) at normal incidence
    assert 0.9 < img[..., 3].mean() < 0.97


def test04_empty_volume_renders_constant_env_exactly_with_alpha_0():
    vol = pyvox.SparseVolume(np.zeros((0, 3), np.int32), np.zeros((0, 6)), np.zeros((0, 3)), dims=(8, 8, 8),
                             voxel_size=0.125)
    cam = pyvox.Camera.frame(vol, width=9, height=7)
    img = pyvox.render(vol, cam, spp=4, env=(0.25, 0.5, 2.0), progress=False)
    assert img.shape == (7, 9, 4) and img.dtype == np.float32
    np.testing.assert_array_equal(img[..., :3], np.broadcast_to(np.float32([0.25, 0.5, 2.0]), (7, 9, 3)))
    np.testing.assert_array_equal(img[..., 3], 0.0)


def test05_empty_volume_renders_env_map_with_the_camera_stream(rs):
    # the same random counters as pv_trace_sample: key (seed, pixel), counter
    # (sample, 0xFFFFFFFF, CAMERA << 24), two uniforms for the film jitter
    from pyvox import rng
    vol = pyvox.SparseVolume(np.zeros((0, 3), np.int32), np.zeros((0, 6)), np.zeros((0, 3)), dims=(4, 4, 4))
    env = rs.uniform(0.0, 3.0, size=(8, 16, 3)).astype(np.float32)
    W, H, spp, seed = 10, 6, 3, 17
    cam = pyvox.Camera((0.3, -0.2, 5.0), (0.5, 0.4, 0.5), up=(0.1, 1, 0), fov=120.0, width=W, height=H)
    img = pyvox.render(vol, cam, spp=spp, env=env, seed=seed, progress=False)
    py, px, k = np.meshgrid(np.arange(H), np.arange(W), np.arange(spp), indexing="ij")
    u = rng.u01(rng.philox4x32(np.stack([k, np.full_like(k, 0xFFFFFFFF), np.full_like(k, 1 << 24),
                                         np.zeros_like(k)], -1).astype(np.uint32),
                               np.stack([np.full_like(k, seed), py * W + px], -1).astype(np.uint32)))
    sx = (2.0 * (px + u[..., 0].astype(np.float64)) / W - 1.0) * cam.tan_half * (W / H)
    sy = (1.0 - 2.0 * (py + u[..., 1].astype(np.float64)) / H) * cam.tan_half
    d = cam.forward + sx[..., None] * cam.right + sy[..., None] * cam.up
    d = (d / np.linalg.norm(d, axis=-1, keepdims=True)).astype(np.float32).reshape(-1, 3)
    expect = ref._env_lookup(env, d.astype(np.float64)).reshape(H, W, spp, 3).mean(axis=2)
    np.testing.assert_allclose(img[..., :3], expect, rtol=1e-6)
    np.testing.assert_array_equal(img[..., 3], 0.0)


def test06_opaque_block_alpha_is_one_behind_it():
    g = np.stack(np.meshgrid(*[np.arange(8)] * 3, indexing="ij"), -1).reshape(-1, 3)
    vol = pyvox.SparseVolume(g, np.tile([1.0, 1, 1, 0, 0, 0], (512, 1)), np.ones((512, 3)), voxel_size=1 / 8)
    # the front face (z = 1) fills the central half of the image, the back face 40%
    cam = pyvox.Camera((0.5, 0.5, 5.0), (0.5, 0.5, 0.5), fov=2 * math.degrees(math.atan(0.25)), width=20, height=20)
    img = pyvox.render(vol, cam, spp=16, env=1.0, albedo=0.5, progress=False)
    a = img[..., 3]
    inner = slice(6, 14)  # pixels whose footprint lies inside the back face's silhouette
    np.testing.assert_array_equal(a[inner, inner], 1.0)
    outer = np.ones_like(a, bool)
    outer[5:15, 5:15] = False  # pixels entirely outside the front face's silhouette
    np.testing.assert_array_equal(a[outer], 0.0)
    assert np.all(img[outer][:, :3] == 1.0)
    # an opaque block lets no environment light through: what is seen is scattered light
    assert np.all(img[inner, inner, :3] < 0.6)


@pytest.mark.parametrize("density_scale", [0.0, 1e6])
def test07_extreme_densities_are_finite(density_scale):
    vol = scenes.blob(16)
    cam = pyvox.Camera.frame(vol, width=12, height=12, margin=0.7)
    sun = dict(direction=(0.2, 1, 0.3), angular_radius=2.0, color=3.0)
    for phase in ("specular", "diffuse", "fiber", "isotropic"):
        img = pyvox.render(vol, cam, spp=8, phase=phase, env=0.7, sun=sun, albedo=0.95,
                           density_scale=density_scale, max_depth=32, progress=False)
        assert np.all(np.isfinite(img)), phase
        assert np.all(img >= 0)
        if density_scale == 0.0:
            assert np.all(img[..., 3] == 0.0)
            np.testing.assert_array_equal(img[..., :3], np.float32(0.7))
        else:
            # every ray that meets a voxel stops in it; light comes back off the surface
            assert set(np.unique(img[..., 3])) <= set(np.arange(9) / 8.0)
            assert img[..., 3].max() == 1.0 and img[img[..., 3] == 1.0][:, :3].max() > 0.0


@pytest.mark.parametrize("dims,tiers", [((5000, 3000, 700), 2), ((600, 300, 150), 1), ((200, 150, 70), 0)])
def test08_sparse_tree_maps_every_voxel_to_its_id(rs, dims, tiers):
    # the tracer's block tree (bindings/tracer.h) decoded from its definition: each voxel's
    # position holds its id and its sigma, every other cell is empty. Grids that are not a
    # multiple of the top cell on any axis, with each number of tiers; clusters (full masks)
    # and scattered voxels (lone bits).
    from pyvox.render import _sigma, level_tables, top_tiers
    dims = np.array(dims)
    assert top_tiers(dims) == tiers
    blob = np.stack(np.meshgrid(*[np.arange(8)] * 3, indexing="ij"), -1).reshape(-1, 3)
    at = dims // 3 // 8 * 8
    c = np.concatenate([blob + at, blob + dims - 8, rs.integers(0, dims, (1500, 3))])
    c = np.unique(c, axis=0)
    n = len(c)
    vol = pyvox.SparseVolume(c, np.tile([1.0, 1, 1, 0, 0, 0], (n, 1)), rs.uniform(0.05, 0.95, (n, 3)),
                             dims=tuple(dims), voxel_size=0.01)
    c = vol.coords.astype(np.int64)  # the volume's own voxel order (it sorts its input)
    t = level_tables(vol)
    assert t[2] == tiers and all(len(t[6 + k]) == 0 for k in range(tiers + 1, 3))
    pos = ref.tree_lookup(t, c)
    assert np.all(pos >= 0)
    np.testing.assert_array_equal(t[10][pos], np.arange(n))
    np.testing.assert_array_equal(t[11][pos], _sigma(vol, "directional"))
    occupied = set(map(tuple, c.tolist()))
    probe_cells = np.concatenate([rs.integers(0, dims, (400, 3)), blob + at + 8, blob + at - 8])
    empty = np.array([x for x in probe_cells.tolist() if tuple(x) not in occupied])
    assert len(empty) > 400 and np.all(ref.tree_lookup(t, empty) == -1)
    # majorants: the max over each block's voxels
    blocks = {}
    for p, x in zip(pos.tolist(), c.tolist()):
        blocks.setdefault(tuple(v // 8 for v in x), []).append(p)
    assert len(blocks) == len(t[9])
    sig = t[11]
    want = np.array(sorted((min(ps), *sig[ps].max(axis=0)) for ps in blocks.values()))[:, 1:]
    np.testing.assert_array_equal(t[9], want.astype(np.float32))


def test09_walk_exact_across_a_65536_grid():
    # three 8^3 clusters along a 65536^3 grid (the dense block table of 8192^3 entries could
    # not be built), voxel edge 0.37 (not a power of two): regular ratio tracking is exact,
    # so it must give the optical depth of the exact plane-by-plane reference, and delta
    # tracking must agree in the mean
    rs = np.random.default_rng(7)
    blob = np.stack(np.meshgrid(*[np.arange(8)] * 3, indexing="ij"), -1).reshape(-1, 3)
    c = np.concatenate([blob + [3, 30000, 30000], blob + [31001, 30000, 30001], blob + [65527, 30001, 30000]])
    n = len(c)
    vol = pyvox.SparseVolume(c, np.tile([1.0, 1, 1, 0, 0, 0], (n, 1)), rs.uniform(0.01, 0.06, (n, 3)),
                             dims=(65536,) * 3, voxel_size=0.37)
    h = 0.37
    origins = np.array([[-5.0, 30004.1 * h, 30004.3 * h], [-5.0, 30003.0 * h, 30005.6 * h],
                        [65540 * h, 30004.5 * h, 30003.9 * h]])
    dirs = np.array([[1.0, 1.5e-5, 1e-6], [1.0, 2e-6, -5e-6], [-1.0, -1e-6, 4e-6]])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    dirs = dirs.astype(np.float32).astype(np.float64)  # the tracer's float32 directions
    tau = np.array([ref.optical_depth(vol, o, d) for o, d in zip(origins, dirs)])
    assert np.all(tau > 0.2), tau  # every ray crosses clusters
    exact = probe("ratio", vol, origins, dirs, 2, regular_depth=0.0)
    np.testing.assert_allclose(exact, np.repeat(np.exp(-tau)[:, None], 2, axis=1), rtol=1e-5)
    est = probe("delta", vol, origins, dirs, 4000, regular_depth=np.inf)
    mean, se = est.mean(axis=1), est.std(axis=1, ddof=1) / math.sqrt(est.shape[1])
    assert np.all(np.abs(mean - np.exp(-tau)) < 4.5 * se), (mean, np.exp(-tau))


def test10_tree_memory_follows_the_voxels_not_the_grid(rs):
    # the same voxels at the same offset within a 512^3 cell in a 4096^3 and a 65536^3 grid
    # (both with 512^3 top cells): the same nodes, majorants and order bit for bit; only the
    # top grid grows (4 bytes a 512^3 cell: 8 MiB at 65536^3, where a dense block table would
    # take 2 TiB)
    from pyvox.render import level_tables, table_bytes
    c = np.unique(rs.integers(0, 700, (3000, 3)), axis=0)
    S, cov = np.tile([1.0, 1, 1, 0, 0, 0], (len(c), 1)), rs.uniform(0.1, 0.9, (len(c), 3))
    small = level_tables(pyvox.SparseVolume(c, S, cov, dims=(4096,) * 3))
    big = level_tables(pyvox.SparseVolume(c + 512 * 77, S, cov, dims=(65536,) * 3))
    assert small[2] == big[2] == 2
    for k in range(6, 12):
        np.testing.assert_array_equal(small[k], big[k])
    assert big[5].nbytes == 128 ** 3 * 4
    assert table_bytes(big) - big[5].nbytes == table_bytes(small) - small[5].nbytes


@pytest.mark.parametrize("what", ["node0", "node1", "node2", "top", "voxel", "tiers", "extra tier"])
def test11_tracer_refuses_tables_that_point_outside(what):
    # the C side checks every index the walk can read (tracer_py.c), so a bad table is an
    # error, not a read past an array
    rs = np.random.default_rng(3)
    c = np.unique(rs.integers(0, 4096, (500, 3)), axis=0)
    vol = pyvox.SparseVolume(c, np.tile([1.0, 1, 1, 0, 0, 0], (len(c), 1)), np.full((len(c), 3), 0.5),
                             dims=(4096,) * 3)
    cam = pyvox.Camera((0, 0, -5), (0, 0, 0), width=1, height=1)
    args = list(prepare(vol if what != "extra tier" else scenes.blob(16), cam, spp=1, lod=0, threads=1))
    lev = list(args[0][0])
    k = {"top": 5, "node0": 6, "node1": 7, "node2": 8, "voxel": 10, "tiers": 2, "extra tier": 8}[what]
    if what == "tiers":
        lev[k], match = 3, "bad level grid"
    elif what == "extra tier":
        lev[k], match = np.zeros((1, 24), np.uint32), "tier above the top"  # blob16: flat, no node tier
    else:
        a, match = lev[k].copy(), "out of range"
        if what.startswith("node"):
            a[-1, 23] = 1 << 30  # the last word's first child: far past the children
        elif what == "top":
            a[a.argmax()] = 1 << 30
        else:
            a[0] = len(a)
        lev[k] = a
    args[0] = (tuple(lev),)
    o, d = np.zeros((1, 3)), np.array([[0, 0, 1]], np.float32)
    with pytest.raises(ValueError, match=match):
        ext().tracer_probe("ratio", *args, o, d, 1)


def _slab_depth(vol, o, d):
    """Exact optical depth by intersecting the ray with each voxel's box (t >= 0)."""
    from pyvox.render import _sigma
    o, d = np.asarray(o, np.float64), np.asarray(d, np.float64)
    lo = np.asarray(vol.origin) + vol.coords.astype(np.float64) * vol.voxel_size
    hi = lo + vol.voxel_size
    t0, t1 = np.zeros(len(lo)), np.full(len(lo), np.inf)
    for a in range(3):
        if d[a] == 0:  # parallel to the axis: inside the voxels whose slab holds o (o off their faces)
            t1 = np.where((lo[:, a] < o[a]) & (o[a] < hi[:, a]), t1, -np.inf)
            continue
        n, f = (lo[:, a] - o[a]) / d[a], (hi[:, a] - o[a]) / d[a]
        t0, t1 = np.maximum(t0, np.minimum(n, f)), np.minimum(t1, np.maximum(n, f))
    s = np.asarray(_sigma(vol, "directional"), np.float64) @ (d * d / (d @ d))
    return float((s * np.clip(t1 - t0, 0, None)).sum())


def test12_grazing_rays_cross_planes_where_the_planes_say_at_every_tier(monkeypatch):
    # a ray one ulp below the plane y = 520 with slope 1e-15 crosses it at t = 113.7; its
    # rounded position reads y = 520 from t ~ 57 on. A child DDA that took its first cell from
    # that position kept the wrong row for the rest of a 64^3 cell (helper-25 F1: T 0.3827
    # against 0.4018); the first cell is now checked against the planes, so every tier count
    # gives the exact value and the same bits
    import importlib
    R = importlib.import_module("pyvox.render")
    x = np.arange(1024)
    c = np.stack([x, np.full_like(x, 520), np.full_like(x, 100)], 1)
    o = np.array([[-1.0, 520.0 - 2.0 ** -43, 100.5]])
    d = np.array([[1.0, 1e-15, 0.0]], np.float32)
    rs = np.random.default_rng(5)
    # and a bundle of grazing rays along block and 64^3 planes through scattered voxels
    cc = np.unique(np.concatenate([c, rs.integers(0, 1024, (3000, 3))]), axis=0)
    planes = rs.choice([64, 128, 512, 520, 576], 40)
    oo = np.stack([np.full(40, -1.0), planes + rs.choice([-1, 1], 40) * 2.0 ** -40, rs.uniform(1, 1023, 40)], 1)
    dd = np.stack([np.ones(40), rs.uniform(-1e-13, 1e-13, 40), rs.uniform(-0.3, 0.3, 40)], 1).astype(np.float32)
    dd /= np.linalg.norm(dd, axis=1, keepdims=True)
    got = {}
    for tiers in (0, 1, 2):
        monkeypatch.setattr(R, "top_tiers", lambda dims, t=tiers: t)
        one = pyvox.SparseVolume(c, np.tile([1.0, 1, 1, 0, 0, 0], (len(c), 1)), np.full((len(c), 3), 0.001),
                                 dims=(1024,) * 3)
        many = pyvox.SparseVolume(cc, np.tile([1.0, 1, 1, 0, 0, 0], (len(cc), 1)), np.full((len(cc), 3), 0.2),
                                  dims=(1024,) * 3)
        assert R.level_tables(one)[2] == tiers
        T = probe("ratio", one, o, d, 1, regular_depth=0.0)[0, 0]
        np.testing.assert_allclose(T, np.exp(-_slab_depth(one, o[0], d[0])), rtol=1e-6)
        got[tiers] = (T, probe("ratio", many, oo, dd, 1, regular_depth=0.0),
                      probe("delta", many, oo, dd, 8, regular_depth=np.inf))
    want = np.exp(-np.array([_slab_depth(many, a, b) for a, b in zip(oo, dd.astype(np.float64))]))
    np.testing.assert_allclose(got[0][1][:, 0], want, rtol=2e-5)
    for tiers in (1, 2):
        for a, b in zip(got[0], got[tiers]):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("dims", [(2 ** 31 - 1,) * 3, (8 * 769546, 8 * 494770, 8 * 48448661), (2 ** 21, 2 ** 21, 2 ** 20)],
                         ids=["2^31-1 cubed", "cells wrap int64 to 4", "2^62 cells"])
@pytest.mark.parametrize("empty", [True, False])
def test13_grids_past_the_top_grid_are_refused_not_wrapped(dims, empty):
    # numpy's product of the cell counts wrapped in int64: a (2^31-1)^3 grid became a flat
    # one with 0 top cells, a grid of 2^64 + 4 cells one of 4, and render read far outside
    # them (helper-25 F2: a segfault). Grids past 2^63 cells are refused where the volume is
    # made now (their linear index wraps too: session 28); the tracer refuses the rest of
    # what its top grid cannot hold
    c = np.zeros((0, 3), int) if empty else np.array([[0, 0, 0], [9, 0, 0]])
    make = lambda: pyvox.SparseVolume(c, np.tile([1.0, 1, 1, 0, 0, 0], (len(c), 1)), np.full((len(c), 3), 0.5),
                                      dims=dims)
    if math.prod(dims) >= 2 ** 63:
        with pytest.raises(ValueError, match="int64 linear index"):
            make()
        return
    cam = pyvox.Camera((-1.0, -1.0, -1.0), (10.0, 10.0, 10.0), width=2, height=2)
    with pytest.raises(ValueError, match="top grid holds at most"):
        pyvox.render(make(), cam, spp=1, progress=False, threads=1)


def test14_probe_takes_sixteen_levels_and_an_env_map():
    # 16 levels and an environment map are 169 arrays: the reference table held 168 (helper-25 F3)
    vol = pyvox.SparseVolume(np.array([[1, 1, 1]]), np.array([[1.0, 1, 1, 0, 0, 0]]), np.full((1, 3), 0.5),
                             dims=(4, 4, 4))
    cam = pyvox.Camera((0, 0, -5), (0, 0, 0), width=1, height=1)
    args = list(prepare(vol, cam, spp=1, lod=0, env=np.ones((8, 16, 3), np.float32), threads=1, regular_depth=0.0))
    assert args[4] is not None
    args[0] = tuple(args[0]) * 16
    o, d = np.array([[1.5, 1.5, -1.0]]), np.array([[0, 0, 1]], np.float32)
    T = ext().tracer_probe("ratio", *args, o, d, 1)
    np.testing.assert_allclose(T, np.exp(-(-np.log1p(-0.5))), rtol=1e-6)


def test15_regular_tracking_reaches_the_last_block_of_a_2_31_grid():
    # lo + 8 overflowed int for the last L1 block of a grid 2^31 - 7 .. 2^31 - 1 long, and
    # regular tracking skipped it (helper-25 F4: T 1.0 instead of 0.5)
    X = 2 ** 31 - 1
    vol = pyvox.SparseVolume(np.array([[X - 1, 0, 0]]), np.array([[1.0, 1, 1, 0, 0, 0]]), np.full((1, 3), 0.5),
                             dims=(X, 1, 1))
    T = probe("ratio", vol, [[X + 2.0, 0.5, 0.5], [X - 1.5, 0.5, 0.5], [X - 0.5, 0.5, 0.5]],
              [[-1.0, 0, 0], [1.0, 0, 0], [1.0, 0, 0]], 1, regular_depth=0.0)[:, 0]
    np.testing.assert_allclose(T, [0.5, 0.5, 0.5 ** 0.5], rtol=1e-6)  # sigma = ln 2 a voxel
