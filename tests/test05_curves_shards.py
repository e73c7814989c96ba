"""Sharded curve voxelization (pyvox/voxelize_curves.py ``voxelize_shards``): a scene of more
spans than ``shard_spans`` goes through the pipeline in shards of L1 block rows, each
holding only the spans its rows meet; the volume must not change by a bit (issue 5: the
163 M-span hanging fabric within 24 GiB)."""
import numpy as np
import pytest

import pyvox
from pyvox import procedural
from tests.conftest import same_bits

VC = __import__("sys").modules["pyvox.voxelize_curves"]

_FIELDS = ("coords", "lobes", "coverage", "occupancy", "count", "material", "block_mask", "dims", "origin")


def _same(a, b):
    return same_bits(a, b, _FIELDS)


def _hanging():
    return procedural.fabric("hanging", n_warp=6, n_weft=6, plies=2, fibers_per_ply=5, points_per_spacing=6)


@pytest.mark.parametrize("kw", [dict(resolution=256, voxels_per_block=16, subdivisions=60),
                                dict(resolution=96, voxels_per_block=8),  # adaptive: wide fibers fill their disc
                                dict(resolution=128, voxels_per_block=8, orientation="normals")],
                         ids=["subdivisions", "adaptive-disc", "normals"])
def test_shards_give_the_one_pass_volume_bit_for_bit(kw):
    c = _hanging()
    one = pyvox.voxelize(c, progress=False, **kw)
    sh = pyvox.voxelize(c, progress=False, shard_spans=c.n_segments // 6, **kw)
    assert "shards" not in one.stats and sh.stats["shards"] >= 5
    # every shard holds fewer spans than the scene, and together more (spans crossing rows)
    assert max(sh.stats["shard_spans"]) < c.n_segments <= sum(sh.stats["shard_spans"])
    assert len(one.coords) > 1000 and _same(one, sh)
    assert one.stats["samples"] == sh.stats["samples"] and one.stats["records"] == sh.stats["records"]
    assert one.stats["blocks"] == sh.stats["blocks"] and one.orientation == sh.orientation


def test_spilled_shards_give_the_same_volume(monkeypatch):
    # finished shards' voxels in temporary files (memory-mapped back for the merge)
    c = _hanging()
    kw = dict(resolution=256, voxels_per_block=16, subdivisions=60)
    one = pyvox.voxelize(c, progress=False, **kw)
    monkeypatch.setattr(VC, "SHARD_SPILL_BYTES", 0)
    made = []
    real = VC._Spill._write
    monkeypatch.setattr(VC._Spill, "_write", lambda self, run: (made.append(self.dir), real(self, run))[1])
    sh = pyvox.voxelize(c, progress=False, shard_spans=c.n_segments // 6, **kw)
    assert sh.stats["shard_spilled_bytes"] > 0 and len(made) >= 5 and _same(one, sh)
    assert not isinstance(sh.coords, np.memmap) and not isinstance(sh.lobes.base, np.memmap)
    import os
    assert made[-1] is not None and not os.path.exists(made[-1].name)  # the files are gone


def test_shards_keep_materials_apart_and_closed_curves():
    rs = np.random.default_rng(3)
    fab = _hanging()
    n, k = 40, 24  # closed rings, two materials, per-point radius
    t = np.linspace(0, 2 * np.pi, k, endpoint=False)
    ring = np.stack([np.cos(t), np.sin(t), 0 * t], 1) * 0.4
    pts = np.concatenate([ring + rs.uniform([0, 0, -0.5], [6, 6, 0.5], 3) for _ in range(n)])
    rings = pyvox.Curves(pts, [k] * n, rs.uniform(0.005, 0.02, n * k), material_ids=rs.integers(0, 2, n),
                         closed=np.ones(n, bool))
    kw = dict(resolution=192, voxels_per_block=16, subdivisions=20)
    one = pyvox.voxelize([fab, rings], progress=False, **kw)
    sh = pyvox.voxelize([fab, rings], progress=False, shard_spans=(fab.n_segments + rings.n_segments) // 5, **kw)
    assert sh.stats["shards"] >= 4 and len(np.unique(one.material)) == int(fab.material_ids.max()) + 3 and _same(one, sh)


@pytest.mark.parametrize("offsets, res", [(((1e5, 0, 0), (1e5 + 2.7, 0.3, 0)), 256),
                                          (((0, 0, 0), (1e5, 0, 0)), 65536)], ids=["both-far", "near-and-far"])
def test_shards_keep_each_curve_sets_own_origin(offsets, res):
    # curve sets far from the world origin are stored from their own boxes' centres; a shard
    # took every set's points from the first set's origin, rounding them again in float32,
    # and differed from the one pass by counts, coverage and lobes up to 2.8e-2 (audit
    # helper-20 F2)
    rs = np.random.RandomState(3)

    def wavy(off):
        t = np.linspace(0, 1, 12)[:, None]
        pts = [a + (b - a) * t + 0.15 * np.sin(7 * t + rs.uniform(0, 6, 3))
               for a, b in ((rs.uniform(-1, 1, 3), rs.uniform(-1, 1, 3)) for _ in range(20))]
        return pyvox.Curves(np.concatenate(pts) + np.array(off), [12] * 20, 0.003)
    A, B = wavy(offsets[0]), wavy(offsets[1])
    assert not np.array_equal(A.origin, B.origin)
    kw = dict(resolution=res, voxels_per_block=16)
    one = pyvox.voxelize([A, B], progress=False, **kw)
    sh = pyvox.voxelize([A, B], progress=False, shard_spans=60, **kw)
    assert len(one.coords) > 10 and sh.stats["shards"] >= 1 and _same(one, sh)


def test_shards_count_each_skipped_span_once():
    # a zero-length span meeting two shards' rows is in both: it was counted twice (34 in one
    # pass, 38 in shards; review of session 24), in skipped_degenerate and the CLI's message
    rs = np.random.RandomState(5)
    pts = []
    for _ in range(40):
        a = rs.uniform(-1, 1, 3)
        b = a + rs.uniform(-0.3, 0.3, 3)
        pts.append(np.stack([a, a, a, b, b + 0.01]))  # a repeated point: zero-length spans
    c = pyvox.Curves(np.concatenate(pts), [5] * 40, 0.003)
    for sub in (None, 8):
        kw = dict(resolution=256, voxels_per_block=16, subdivisions=sub)
        one = pyvox.voxelize(c, progress=False, **kw)
        sh = pyvox.voxelize(c, progress=False, shard_spans=20, **kw)
        assert sh.stats["shards"] >= 4 and one.stats["skipped_degenerate"] > 20 and _same(one, sh)
        assert sh.stats["skipped_degenerate"] == one.stats["skipped_degenerate"]
        assert sh.stats["skipped_by_kind"] == one.stats["skipped_by_kind"]


def test_a_shard_holds_only_the_spans_its_rows_meet():
    from pyvox.voxelize import Grid
    c = _hanging()
    idx, cur = c.segments()
    g = Grid(VC._hull_bounds(c, (idx, cur)), 256, 16)  # the grid voxelize_shards makes
    V, NBY = g.V, int(g.nb[1])
    rows = VC._span_rows(c, idx, g)
    n_rows = NBY * int(g.nb[2])
    shards = VC.plan_row_shards([rows], n_rows, NBY, c.n_segments // 6)
    assert shards[0][0] == 0 and shards[-1][1] == n_rows and all(a[1] == b[0] for a, b in zip(shards, shards[1:]))
    # a span's samples lie in blocks of the shards that hold it: the rows of its points
    p = (c.points[idx[:, 1]] - g.origin) / g.h
    row = (p[:, 1] // V).astype(np.int64) + NBY * (p[:, 2] // V).astype(np.int64)
    held = np.zeros(len(idx), np.int64)
    for w0, w1 in shards:
        sel = VC._in_rows(rows, NBY, w0, w1)
        held[sel] += 1
        mine = (row >= w0) & (row < w1)
        assert np.all(np.isin(np.flatnonzero(mine), sel))
        assert len(sel) < c.n_segments  # not every span in every shard
    assert held.min() >= 1


def test_bad_shard_spans():
    c = _hanging()
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="shard_spans"):
            pyvox.voxelize(c, progress=False, resolution=64, voxels_per_block=8, shard_spans=bad)


def test_cli_shard_spans(tmp_path):
    from pyvox.cli import main
    c = _hanging()
    src, out = tmp_path / "fab.npz", tmp_path / "vol.npz"
    c.save(str(src))
    rc = main(["voxelize", str(src), "-o", str(out), "--resolution", "128", "--voxels-per-block", "16",
               "--subdivisions", "12", "--shard-spans", str(c.n_segments // 4), "--quiet"])
    sh = pyvox.load(str(out))
    one = pyvox.voxelize(c, progress=False, resolution=128, voxels_per_block=16, subdivisions=12)
    assert rc == 0 and sh.stats["shards"] >= 3 and _same(one, sh)
