"""Scale-out on Dask (issue 9): shard planning, bit-identical cluster results, a killed worker,
an unreachable scheduler, the CLI. A LocalCluster of 2 worker processes on PoCL."""
import os
import signal
import socket
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

distributed = pytest.importorskip("distributed", reason="the cluster extra (dask[distributed]) is not installed")

import pyvox  # noqa: E402
from pyvox import cluster  # noqa: E402
from pyvox.voxelize import NODE_KINDS, plan_blocks  # noqa: E402

LEAF_FIELDS = ("coords", "lobes", "weights", "coverage", "occupancy", "material", "count")
LEVEL_FIELDS = ("coords", "lobes", "weights", "coverage", "occupancy", "material")
RES, V, LEVELS = 64, 8, 3


def assert_same_volume(a, b, block_mask=True):
    assert len(a) == len(b) and len(a) > 0
    for f in LEAF_FIELDS:
        x, y = getattr(a, f), getattr(b, f)
        assert x.dtype == y.dtype and x.shape == y.shape, f
        assert np.array_equal(x.view(np.uint8), y.view(np.uint8)), "%s differs (bitwise)" % f
    assert np.array_equal(a.dims, b.dims) and a.voxel_size == b.voxel_size and np.array_equal(a.origin, b.origin)
    if block_mask:
        assert np.array_equal(a.block_mask, b.block_mask)


def assert_same_pyramid(a, b, block_mask=True):
    assert len(a) == len(b)
    assert_same_volume(a.levels[0], b.levels[0], block_mask)
    for la, lb in zip(a.levels[1:], b.levels[1:]):
        assert len(la) == len(lb) > 0
        for f in LEVEL_FIELDS:
            assert np.array_equal(getattr(la, f).view(np.uint8), getattr(lb, f).view(np.uint8)), f
        assert la.voxel_size == lb.voxel_size and np.array_equal(la.dims, lb.dims)


@pytest.fixture(scope="module")
def client():
    lc = distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None,
                                  silence_logs=40)
    c = distributed.Client(lc, set_as_default=False)
    yield c
    c.close()
    lc.close()


@pytest.fixture(scope="module")
def mesh():
    """A torus and a sphere, two materials: a scene whose blocks vary in sample counts."""
    import trimesh
    t = trimesh.creation.torus(major_radius=1.0, minor_radius=0.3, major_sections=48, minor_sections=24)
    s = trimesh.creation.icosphere(subdivisions=3, radius=0.6)
    v = np.concatenate([t.vertices, s.vertices + [1.4, 0.3, 0.5]])
    f = np.concatenate([t.faces, s.faces + len(t.vertices)])
    mat = np.concatenate([np.zeros(len(t.faces), np.int64), np.ones(len(s.faces), np.int64)])
    return pyvox.Mesh(v, f, material_ids=mat)


@pytest.fixture(scope="module")
def single(mesh):
    vol = pyvox.voxelize(mesh, resolution=RES, voxels_per_block=V, progress=False)
    return vol, pyvox.build_lod(vol, levels=LEVELS, progress=False)


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ---- planning (no cluster) -------------------------------------------------------------

@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 10**6), min_size=1, max_size=300), st.integers(1, 12))
def test01_balanced_ranges_cover_once_and_balance(weights, n):
    ranges = cluster.balanced_ranges(weights, n)
    assert len(ranges) == min(n, len(weights))
    assert ranges[0][0] == 0 and ranges[-1][1] == len(weights)
    assert all(r0 < r1 for r0, r1 in ranges) and all(a[1] == b[0] for a, b in zip(ranges, ranges[1:]))
    w = np.maximum(np.asarray(weights, np.float64), 1.0)
    loads = [w[r0:r1].sum() for r0, r1 in ranges]
    if len(ranges) == n:  # no shard is heavier than its share plus one block
        assert max(loads) <= w.sum() / n + w.max() + 1e-6


def test02_plan_shards_aligns_with_the_coarsest_lod_cell(mesh):
    plan = plan_blocks(mesh, resolution=RES, voxels_per_block=V)
    r = cluster.plan_shards(plan["samples"], 3, voxels_per_block=V, levels=3)
    assert len(r) == 3 and r[-1][1] == len(plan["keys"])
    with pytest.raises(ValueError, match="coarsest LoD cell"):
        cluster.plan_shards(plan["samples"], 3, voxels_per_block=8, levels=4)
    with pytest.raises(ValueError, match="n_shards"):
        cluster.plan_shards(plan["samples"], 0)


def test03_split_volume_keeps_coarse_cells_whole(single):
    vol, _ = single
    pieces = cluster.split_volume(vol, 3, LEVELS)
    assert len(pieces) == 3 and sum(len(p) for p in pieces) == len(vol)
    owner = [set(map(tuple, (p.coords // (1 << LEVELS)).tolist())) for p in pieces]
    for i in range(3):
        for j in range(i + 1, 3):
            assert not owner[i] & owner[j], "a coarsest cell is split between pieces %d and %d" % (i, j)
    assert_same_volume(cluster.merge_volumes(pieces), pyvox.SparseVolume(
        vol.coords, vol.sggx, vol.coverage, vol.count, vol.occupancy, vol.material, vol.voxel_size, vol.origin,
        vol.dims))  # pieces carry no block mask: the LoD builder does not read it


# ---- on the cluster ----------------------------------------------------------------------

def test04_mesh_volume_and_pyramid_bit_identical(client, mesh, single):
    vol1, pyr1 = single
    vol = pyvox.voxelize(mesh, resolution=RES, voxels_per_block=V, progress=False, client=client)
    assert_same_volume(vol, vol1)
    cs = vol.stats["cluster"]
    assert cs["transport"] == "scatter" and len(cs["shards"]) == 2
    assert [s["blocks"] for s in cs["shards"]] == [[0, cs["shards"][0]["blocks"][1]],
                                                   [cs["shards"][0]["blocks"][1], vol1.stats["blocks"]]]
    assert len({s["worker"] for s in cs["shards"]}) == 2, "both workers got a shard"
    assert sum(s["samples"] for s in cs["shards"]) == vol1.stats["samples"] == vol.stats["samples"]
    # tasks carry a reference to the scattered primitives, not the primitives
    assert all(s["bytes_sent"] < 1024 < cs["payload_bytes"] for s in cs["shards"])
    assert set(vol.stats["device_seconds"]) == set(vol1.stats["device_seconds"])
    pyr = pyvox.build_lod(vol, levels=LEVELS, progress=False, client=client)
    assert_same_pyramid(pyr, pyr1)
    ls = pyr.cluster_stats
    assert ls["transport"] == "kept"
    assert all(s["worker"] == s["shard_worker"] for s in ls["shards"]), "a pyramid was built away from its shard"
    # a volume without kept shards is cut into whole coarse cells and sent
    pyr2 = pyvox.build_lod(vol1, levels=LEVELS, progress=False, client=client)
    assert pyr2.cluster_stats["transport"] == "scatter"
    assert_same_pyramid(pyr2, pyr1)


def test05_conservative_from_a_path_in_three_shards(client, mesh, tmp_path):
    import trimesh
    path = str(tmp_path / "scene.obj")
    trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).export(path)
    loaded = pyvox.Mesh.load(path)
    ref = pyvox.voxelize(loaded, resolution=RES, voxels_per_block=V, conservative=True, progress=False)
    vol = cluster.voxelize(path, client, resolution=RES, voxels_per_block=V, conservative=True, progress=True,
                           shards=3)  # progress: Dask's own bar
    assert_same_volume(vol, ref)
    cs = vol.stats["cluster"]
    assert cs["transport"] == "path" and len(cs["shards"]) == 3
    assert vol.stats["conservative_added"] == ref.stats["conservative_added"] > 0


def test06_curves_bit_identical(client):
    try:
        from pyvox.curves import Curves
    except ImportError:
        Curves = None
    if Curves is None or Curves not in NODE_KINDS:
        pytest.skip("pyvox.Curves is not importable or not registered with the voxelizer on this branch "
                    "(it lands from branch 'curves'); the mesh tests cover the shared path")
    rs = np.random.default_rng(5)
    pts = np.cumsum(rs.normal(size=(40 * 12, 3)) * 0.05, axis=0).reshape(40, 12, 3) + rs.normal(size=(40, 1, 3))
    curves = Curves(pts.reshape(-1, 3), np.full(40, 12), 0.01)
    ref = pyvox.voxelize(curves, resolution=RES, voxels_per_block=V, progress=False)
    vol = pyvox.voxelize(curves, resolution=RES, voxels_per_block=V, progress=False, client=client)
    assert_same_volume(vol, ref)
    assert_same_pyramid(pyvox.build_lod(vol, levels=LEVELS, progress=False, client=client),
                        pyvox.build_lod(ref, levels=LEVELS, progress=False))
    # the mass rule reaches the workers
    counted = pyvox.build_lod(vol, levels=LEVELS, progress=False, client=client, mass="count")
    assert_same_pyramid(counted, pyvox.build_lod(ref, levels=LEVELS, progress=False, mass="count"))
    assert counted.params["mass"] == "count"
    # fixed subdivisions go to the workers too (they were refused), weight divisor and all: a
    # long straight span makes it > 1
    long = Curves(np.concatenate([pts.reshape(-1, 3), [[-3.0, -3, -3], [3, 3, 3]]]), np.r_[np.full(40, 12), 2], 0.01)
    ref = pyvox.voxelize(long, resolution=RES, voxels_per_block=V, progress=False, subdivisions=6)
    assert ref.stats["curve_weight_divisor"] > 1
    vol = pyvox.voxelize(long, resolution=RES, voxels_per_block=V, progress=False, subdivisions=6, client=client)
    assert_same_volume(vol, ref)


def test07_killed_worker_is_rerun_bit_identical(client, mesh, single, tmp_path):
    marker = str(tmp_path / "killed")

    class KillOnce(distributed.WorkerPlugin):
        """Kills its worker process the first time any worker starts a shard task."""
        name = "pyvox-test-kill-once"

        def __init__(self, marker):
            self.marker = marker

        def transition(self, key, start, finish, **kwargs):
            if finish == "executing" and str(key).startswith("pyvox-shard-") and not os.path.exists(self.marker):
                with open(self.marker, "w") as f:
                    f.write("%s %d" % (key, os.getpid()))
                os.kill(os.getpid(), signal.SIGKILL)

    client.register_plugin(KillOnce(marker))
    try:
        vol = cluster.voxelize(mesh, client, resolution=RES, voxels_per_block=V, progress=False, shards=4)
    finally:
        client.unregister_worker_plugin(KillOnce.name)
    assert os.path.exists(marker), "no worker was killed"
    with open(marker) as f:
        key, pid = f.read().split()
    assert_same_volume(vol, single[0])
    recs = vol.stats["cluster"]["shards"]
    assert len(recs) == 4 and [r["shard"] for r in recs] == [0, 1, 2, 3]
    killed = [r for r in recs if key.startswith("pyvox-shard-%d-" % r["shard"])]
    assert len(killed) == 1 and killed[0]["pid"] != int(pid), "the killed shard was not rerun elsewhere"
    # when the dead worker held the primitives' last copy, the shards that needed them were
    # submitted again (with the primitives scattered again); either way the volume is the same
    assert 0 <= vol.stats["cluster"]["shards_resubmitted"] <= 4
    client.wait_for_workers(2, timeout=60)  # the nanny restarts the worker


def test07b_lost_primitives_are_sent_again(client, mesh, single, monkeypatch):
    # when a dead worker held the scattered primitives' last copy, the scheduler forgets the
    # shards that need them (CancelledError on gather, seen in CI about one run in five of
    # test07): the primitives are scattered again and the unfinished shards resubmitted
    real, calls = cluster._wait, []

    def wait_once_cancelled(client_, futures, progress):
        calls.append(len(futures))
        if len(calls) == 1:
            futures[-1].cancel()  # as the scheduler does with a task whose data is gone
            client_.gather(futures[:-1])
        return real(client_, futures, progress)

    monkeypatch.setattr(cluster, "_wait", wait_once_cancelled)
    vol = cluster.voxelize(mesh, client, resolution=RES, voxels_per_block=V, progress=False, shards=4)
    assert len(calls) == 2 and vol.stats["cluster"]["shards_resubmitted"] == 1
    assert_same_volume(vol, single[0])


def test08_unreachable_scheduler_fails_fast_and_clearly(mesh):
    addr = "tcp://127.0.0.1:%d" % free_port()
    t0 = time.perf_counter()
    with pytest.raises(cluster.ClusterError, match="cannot reach the Dask scheduler at " + addr):
        cluster.voxelize(mesh, addr, resolution=16, voxels_per_block=8, progress=False, timeout=2)
    assert time.perf_counter() - t0 < 2 + 8
    with socket.socket() as silent:  # something listens but never speaks Dask
        silent.bind(("127.0.0.1", 0))
        silent.listen(4)
        addr = "tcp://127.0.0.1:%d" % silent.getsockname()[1]
        t0 = time.perf_counter()
        with pytest.raises(cluster.ClusterError, match="gave up after"):
            cluster.connect(addr, timeout=1.5)
        assert time.perf_counter() - t0 < 1.5 + 8
    with socket.socket() as banner:  # something speaks another protocol (audit helper-21 F7)
        banner.bind(("127.0.0.1", 0))
        banner.listen(4)
        addr = "tcp://127.0.0.1:%d" % banner.getsockname()[1]

        def speak():
            c, _ = banner.accept()
            with c:
                c.sendall(b"SSH-2.0-OpenSSH_9.6\r\n" + b"\xff" * 64)
                time.sleep(3)
        threading.Thread(target=speak, daemon=True).start()
        with pytest.raises(cluster.ClusterError, match="is not a Dask scheduler"):
            cluster.connect(addr, timeout=3)
    with pytest.raises(ValueError, match="scheduler address"):
        cluster.connect("nonsense://x", timeout=1)


def test09_cli_voxelize_and_lod_scheduler(client, mesh, single, tmp_path, capsys):
    import trimesh
    from pyvox import cli
    obj, src, dst = str(tmp_path / "m.obj"), str(tmp_path / "v.npz"), str(tmp_path / "p.npz")
    trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).export(obj)
    rc = cli.main(["voxelize", obj, "-o", src, "--resolution", str(RES), "--voxels-per-block", str(V), "--quiet",
                   "--scheduler", client.scheduler.address])
    assert rc == 0
    ref = pyvox.voxelize(pyvox.Mesh.load(obj), resolution=RES, voxels_per_block=V, progress=False)
    vol1 = pyvox.load(src)
    assert_same_volume(vol1, ref)
    pyr1 = pyvox.build_lod(vol1, levels=LEVELS, progress=False)
    rc = cli.main(["lod", src, "-o", dst, "--levels", str(LEVELS), "--quiet", "--scheduler", client.scheduler.address])
    assert rc == 0
    assert_same_pyramid(pyvox.load(dst), pyr1, block_mask=False)  # pyramid files keep no block mask
    rc = cli.main(["lod", src, "-o", str(tmp_path / "q.npz"), "--quiet", "--scheduler",
                   "tcp://127.0.0.1:%d" % free_port(), "--scheduler-timeout", "1"])
    assert rc == 2 and "cannot reach the Dask scheduler" in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "q.npz")
    rc = cli.main(["voxelize", obj, "-o", str(tmp_path / "w.npz"), "--quiet", "--scheduler",
                   "tcp://127.0.0.1:%d" % free_port(), "--scheduler-timeout", "1"])
    assert rc == 2 and "cannot reach the Dask scheduler" in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "w.npz")


def test10_bad_arguments(client, mesh, single):
    with pytest.raises(ValueError, match="blocks and client"):
        pyvox.voxelize(mesh, resolution=RES, voxels_per_block=V, blocks=(0, 1), client=client)
    with pytest.raises(TypeError, match="client must be"):
        pyvox.voxelize(mesh, resolution=RES, voxels_per_block=V, client=42)
    with pytest.raises(ValueError, match="coarsest LoD cell"):
        pyvox.cluster.voxelize(mesh, client, resolution=RES, voxels_per_block=V, levels=4)
    with pytest.raises(ValueError, match="resolution"):
        pyvox.voxelize(mesh, resolution=0, client=client)
    with pytest.raises(ValueError, match="levels"):
        pyvox.build_lod(single[0], levels=40, client=client)
    vol = pyvox.voxelize(mesh, resolution=RES, voxels_per_block=V, progress=False, client=client)
    with pytest.raises(ValueError, match="coarsest LoD cell"):  # kept shards of 8-voxel blocks, 16-voxel cells
        pyvox.build_lod(vol, levels=4, progress=False, client=client)


def test11_device_per_worker(client, mesh, single):
    from pyvox.errors import DeviceError
    vol = cluster.voxelize(mesh, client, resolution=RES, voxels_per_block=V, progress=False,
                           device={"0": "cpu", "1": 0})
    assert_same_volume(vol, single[0])
    with pytest.raises(DeviceError, match="no-such-device"):  # worker "1" gets a device that does not exist
        cluster.voxelize(mesh, client, resolution=RES, voxels_per_block=V, progress=False, shards=2,
                         device={"0": "cpu", "1": "no-such-device"})
    # LocalCluster names its workers 0 and 1: int keys are those names (they were ignored)
    with pytest.raises(DeviceError, match="no-such-device"):
        cluster.voxelize(mesh, client, resolution=RES, voxels_per_block=V, progress=False, shards=2,
                         device={0: "cpu", 1: "no-such-device"})
    # a key that names no worker is refused by name, before any task (audit helper-21 F3)
    with pytest.raises(ValueError, match=r"\['gpu_0'\] name no worker"):
        cluster.voxelize(mesh, client, resolution=RES, voxels_per_block=V, progress=False,
                         device={"gpu_0": "no-such-device", "0": "cpu"})
