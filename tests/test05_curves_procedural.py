"""Procedural fabric, yarn expansion and hair: sizes, determinism, chunking, geometry, samplers."""
import math

import numpy as np
import pytest
from scipy import stats
from scipy.spatial import cKDTree

from tests.conftest import data_path
from pyvox import procedural
from pyvox.curves import Curves


@pytest.mark.parametrize("kind", ["flat", "folded", "hanging"])
def test_fabric_defaults_are_small_and_sized_as_predicted(kind):
    c = procedural.fabric(kind)
    size = procedural.fabric_size(kind=kind)
    assert c.n_segments == size["segments"] < 50_000
    assert (c.n_curves, c.n_points) == (size["curves"], size["points"])
    assert c.normals is not None and np.isfinite(c.points).all()
    assert set(np.unique(c.material_ids)) == {0, 1}
    assert np.sum(c.material_ids == 0) == 4 * size["fibers_per_yarn"]


def test_fabric_size_matches_generation_for_other_settings():
    kw = dict(n_warp=3, n_weft=5, plies=2, fibers_per_ply=4, points_per_spacing=5)
    c = procedural.fabric("hanging", **kw)
    size = procedural.fabric_size(kind="hanging", subdivisions=60, **kw)
    assert (c.n_curves, c.n_points, c.n_segments) == (size["curves"], size["points"], size["segments"])
    assert size["samples"] == 60 * size["segments"]


@pytest.mark.parametrize("kind", ["flat", "folded", "hanging"])
def test_table3_settings_reproduce_the_paper_node_counts(kind):
    size = procedural.fabric_size(kind=kind, **procedural.TABLE3[kind])
    paper = procedural.PAPER_TABLE3_NODES[kind]
    assert size["fibers_per_yarn"] == 150
    # Nodes read as segments or as control points: both within 0.25% of the paper.
    assert abs(size["segments"] / paper - 1) < 2.5e-3
    assert abs(size["points"] / paper - 1) < 2.5e-3


def test_hanging_table3_chunk_matches_the_per_yarn_size():
    kw = procedural.TABLE3["hanging"]
    first = next(procedural.fabric("hanging", chunks=True, **kw))
    per_fiber = kw["n_weft"] * kw["points_per_spacing"]  # a warp yarn crosses every weft yarn
    assert first.n_curves == 150 and first.n_segments == 150 * per_fiber
    total = procedural.fabric_size(kind="hanging", **kw)["segments"]
    assert total == 150 * per_fiber * kw["n_warp"] + 150 * kw["n_warp"] * kw["points_per_spacing"] * kw["n_weft"]


def test_fabric_is_deterministic_and_chunking_changes_nothing():
    a = procedural.fabric("folded", seed=3)
    assert a == procedural.fabric("folded", seed=3)
    assert not np.array_equal(a.points, procedural.fabric("folded", seed=4).points)
    for chunks in (True, 3):
        parts = list(procedural.fabric("folded", seed=3, chunks=chunks))
        assert len(parts) == (8 if chunks is True else 3)
        assert Curves.concatenate(parts) == a


def test_plain_weave_alternates_over_and_under():
    sp, nw, nf = 1.0, 4, 4
    c = procedural.fabric("flat", n_warp=nw, n_weft=nf, spacing=sp, seed=1)
    f = procedural.fabric_size(n_warp=nw, n_weft=nf)["fibers_per_yarn"]
    yarn = np.repeat(np.arange(c.n_curves) // f, c.counts)
    p = c.points
    for i in range(nf):
        for j in range(nw):
            x, y = (i + 0.5) * sp, (j + 0.5) * sp
            near = (np.abs(p[:, 0] - x) < 0.1) & (np.abs(p[:, 1] - y) < 0.1)
            warp_z = p[near & (yarn == j), 2].mean()
            weft_z = p[near & (yarn == nw + i), 2].mean()
            assert (warp_z > weft_z) == ((i + j) % 2 == 0)


def test_fibers_stay_inside_their_yarn():
    r_yarn = 0.3
    c = procedural.fabric("flat", yarn_radius=r_yarn, seed=2)
    f = procedural.fabric_size()["fibers_per_yarn"]
    # Warp yarn 0 centre line: z = crimp cos(pi (x - 1/2)), crimp = yarn radius.
    x = np.linspace(-1, 5, 20001)
    centre = np.stack([x, np.full_like(x, 0.5), r_yarn * np.cos(np.pi * (x - 0.5))], axis=1)
    d, _ = cKDTree(centre).query(c.points[: c.offsets[f]])
    assert d.max() <= r_yarn * 1.001
    assert d.max() > 0.5 * r_yarn  # fibers fill the cross-section, not just its centre


def test_crimp_normals_point_out_of_the_patch():
    c = procedural.fabric("flat", seed=0)
    t = c.point_tangents()
    n = c.normals.astype(np.float64)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1, atol=1e-5)
    assert np.all(n[:, 2] > 0.5)
    # The crimp normal is z made perpendicular to the yarn axis, so it is nearly
    # perpendicular to the fibers too (they twist about that axis).
    cos = np.abs(np.sum(n * t, axis=1)) / np.linalg.norm(t, axis=1)
    assert np.median(cos) < 0.3


@pytest.mark.parametrize("kind", ["folded", "hanging"])
def test_bends_are_isometric(kind):
    prof = procedural._Profile(kind, 8.0, math.pi, None, None, 1.0)
    x = np.linspace(0, 8, 4001)
    zero = np.zeros_like(x)
    p, _ = prof.bend(x, zero, zero, zero, zero, zero + 1)
    steps = np.linalg.norm(np.diff(p.astype(np.float64), axis=0), axis=1)
    np.testing.assert_allclose(steps, 8 / 4000, rtol=2e-3)
    assert np.ptp(p[:, 2]) > 0.3  # it really bends (folds of a 2-unit wavelength here)


def test_folded_patch_wraps_the_cylinder():
    length, angle = 8.0, math.pi
    prof = procedural._Profile("folded", length, angle, None, None, 1.0)
    radius = length / (2 * angle)
    x = np.linspace(length / 2 - radius * angle / 2, length / 2 + radius * angle / 2, 101)
    zero = np.zeros_like(x)
    p, n = prof.bend(x, zero, zero, zero, zero, zero + 1)
    top = prof.bend(np.array([length / 2]), np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1), np.ones(1))[0][0]
    axis = np.array([top[0], top[2] - radius])
    np.testing.assert_allclose(np.hypot(p[:, 0] - axis[0], p[:, 2] - axis[1]), radius, rtol=1e-4)
    # The bent normal points away from the cylinder axis.
    out = np.stack([p[:, 0] - axis[0], p[:, 2] - axis[1]], axis=1) / radius
    np.testing.assert_allclose(np.sum(out * n[:, [0, 2]], axis=1), 1, atol=1e-4)


def test_radial_fiber_density_chi_square():
    eps, beta, n = 0.1, 2.0, 200_000
    xy = procedural._radial_samples(np.random.default_rng(5), n, eps, beta)
    r = np.hypot(xy[:, 0], xy[:, 1])
    edges = np.linspace(0, 1, 21)
    fine = np.linspace(0, 1, 200_001)
    pdf = ((1 - 2 * eps) * ((np.e - np.exp(fine)) / (np.e - 1)) ** beta + eps) * fine  # area element R dR
    cdf = np.concatenate([[0], np.cumsum(0.5 * (pdf[1:] + pdf[:-1]))])
    cdf /= cdf[-1]
    expected = np.diff(np.interp(edges, fine, cdf)) * n
    observed, _ = np.histogram(r, edges)
    assert stats.chisquare(observed, expected).pvalue > 1e-3
    angle_hist, _ = np.histogram(np.arctan2(xy[:, 1], xy[:, 0]), np.linspace(-np.pi, np.pi, 17))
    assert stats.chisquare(angle_hist).pvalue > 1e-3


def test_fibers_from_a_straight_yarn_are_helices():
    pts = np.stack([np.zeros(11), np.zeros(11), np.linspace(0, 10, 11)], axis=1)
    yarn = Curves(pts, [11], 0.5)
    pt, ft = 0.25, 0.5
    f = procedural.fibers_from_yarns(yarn, plies=1, fibers_per_ply=6, ply_twist=pt, fiber_twist=ft,
                                     points_per_segment=8, seed=1)
    assert f.n_curves == 6 and np.all(f.counts == 81)
    p = f.points.astype(np.float64).reshape(6, 81, 3)
    radial = np.hypot(p[..., 0], p[..., 1])
    np.testing.assert_allclose(radial, np.broadcast_to(radial[:, :1], radial.shape), atol=1e-5)  # constant radius per fiber
    assert radial.max() <= 0.5 + 1e-6
    ang = np.unwrap(np.arctan2(p[..., 1], p[..., 0]), axis=1)
    # The helix angle advances with arc length (steps shorten near the duplicated ends).
    np.testing.assert_allclose(np.diff(ang, axis=1), 2 * np.pi * (pt + ft) * np.diff(p[..., 2], axis=1), atol=1e-4)


def test_fibers_from_closed_yarns_close_smoothly():
    s = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    ring = Curves(np.stack([3 * np.cos(s), 3 * np.sin(s), 0.3 * np.sin(3 * s)], axis=1), [40], 0.2, closed=True)
    f = procedural.fibers_from_yarns(ring, plies=3, fibers_per_ply=4, points_per_segment=3, seed=2)
    assert f.closed.all() and f.n_curves == 12
    for k in range(f.n_curves):
        q = f.points[f.offsets[k]:f.offsets[k + 1]].astype(np.float64)
        steps = np.linalg.norm(np.diff(np.vstack([q, q[:1]]), axis=0), axis=1)
        assert steps[-1] < 2.0 * np.median(steps)
    assert f == procedural.fibers_from_yarns(ring, plies=3, fibers_per_ply=4, points_per_segment=3, seed=2)


def test_fibers_from_the_knitted_tube():
    yarns = Curves.load(data_path("curves", "knittube.bcc"))
    f = procedural.fibers_from_yarns(yarns, plies=3, fibers_per_ply=2, yarn_radius=0.05, points_per_segment=2)
    assert f.n_curves == 39 * 6 and f.closed.all()
    centre = np.repeat(yarns.resample(2).points, 1, axis=0)
    per_yarn = np.repeat(yarns.counts * 2, 6)
    assert np.array_equal(f.counts, per_yarn)
    # Fiber point i of a yarn lies within the yarn radius of that yarn's centre point i.
    o = 0
    for y in range(39):
        n = int(yarns.counts[y]) * 2
        c = centre[yarns.offsets[y] * 2: yarns.offsets[y] * 2 + n]
        q = f.points[o: o + 6 * n].reshape(6, n, 3)
        assert np.linalg.norm(q - c[None], axis=2).max() <= 0.05 * 1.001
        o += 6 * n
    with pytest.raises(ValueError, match="pass yarn_radius"):
        procedural.fibers_from_yarns(yarns)


def test_hair_strands():
    h = procedural.hair(n_strands=300, points_per_strand=12, seed=7)
    assert h.n_curves == 300 and np.all(h.counts == 12) and h == procedural.hair(n_strands=300, points_per_strand=12, seed=7)
    assert not np.array_equal(h.points, procedural.hair(n_strands=300, points_per_strand=12, seed=8).points)
    p = h.points.astype(np.float64).reshape(300, 12, 3)
    roots = np.linalg.norm(p[:, 0], axis=1)
    np.testing.assert_allclose(roots, 1.0, atol=1e-6)  # curl starts at zero on the scalp
    assert np.linalg.norm(p, axis=2).min() >= 1.0 - 0.03 - 1e-6  # outside the scalp, up to the curl
    still = procedural.hair(n_strands=300, points_per_strand=12, seed=7, gravity=0.0).points.reshape(300, 12, 3)
    assert p[:, -1, 1].mean() < still[:, -1, 1].mean() - 0.3  # gravity pulls the tips down
    np.testing.assert_allclose(p[:, 0], still[:, 0], atol=1e-6)  # from the same roots


@pytest.mark.parametrize("call,match", [
    (lambda: procedural.fabric("wrinkled"), "kind must be one of"),
    (lambda: procedural.fabric(n_warp=0), "n_warp must be an integer >= 1"),
    (lambda: procedural.fabric(yarn_radius=-1), "yarn_radius must be finite and > 0"),
    (lambda: procedural.fabric(chunks=-2), "chunks must be an integer"),
    (lambda: procedural.hair(points_per_strand=1), "points_per_strand must be an integer >= 2"),
    (lambda: procedural.fibers_from_yarns(np.zeros((3, 3))), "must be a pyvox.Curves"),
])
def test_bad_generator_arguments(call, match):
    with pytest.raises((ValueError, TypeError), match=match):
        call()


def test_procedural_inputs_are_named():
    # audit helper-20 F12: numpy errors, or NaN twists reported as NaN points
    with pytest.raises(ValueError, match="yarn curves are empty"):
        procedural.fibers_from_yarns(Curves(np.zeros((0, 3)), np.zeros(0, int), 0.1))
    with pytest.raises(ValueError, match="ply_twist must be finite"):
        procedural.fabric(ply_twist=float("nan"))
    with pytest.raises(ValueError, match="n_warp must be an integer"):
        procedural.fabric(n_warp=float("nan"))
    with pytest.raises(ValueError, match="seed must be an integer >= 0"):
        procedural.hair(seed=-1)
    with pytest.raises(ValueError, match="seed must be an integer >= 0"):
        procedural.hair(seed=1.5)
    yarn = Curves(np.stack([np.linspace(0, 4, 9), np.zeros(9), np.zeros(9)], 1), [9], 0.2)
    with pytest.raises(ValueError, match="fiber_twist must be finite"):
        procedural.fibers_from_yarns(yarn, fiber_twist=float("inf"))
