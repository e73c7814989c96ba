"""Scale-out on a Dask cluster of OpenCL devices (issue 9): shards, tasks, merged results.

How the work divides. Stage 1 (the vertex map) lists the valid L1 blocks in block-key order
(``bx + NBX (by + NBY bz)``) with the samples each will draw (:func:`pyvox.voxelize.plan_blocks`,
run once, as a task on a worker, so the client needs no device). The ranks ``0..B-1`` are cut
into contiguous ranges balanced by those estimates (:func:`plan_shards`); each range is one
task, ``voxelize(blocks=(r0, r1))`` on the worker's own device (``device``: one spec for all,
a ``{worker name: spec}`` mapping, or ``None``: the worker's ``PYVOX_DEVICE``, else its GPU).
A sample belongs to exactly one block, so the shards' voxels are disjoint and their union,
sorted by linear index, is the single-process volume bit for bit.

How the data divides. The primitives are scattered to every worker once (``client.scatter``,
broadcast) and tasks carry only a reference, the rank range and the options; or, given a
path, each worker loads the file itself (once per process). A shard task returns its voxels.

Level of detail. Shards are whole L1 blocks and ``voxels_per_block >= 2**levels``, so every
coarsest LoD cell lies in one shard: a shard's pyramid is built on the worker that holds the
shard (the shard futures are kept alive for the volume's lifetime, and a LoD task depends on
one of them), and the levels merge by concatenation. Nothing crosses between shards.

Faults are Dask's: a task whose worker dies is rerun elsewhere from its inputs; results do
not depend on where or how often a task ran (counter-based randomness, no float atomics).
"""
import functools
import os
import pickle
import time
import uuid
import weakref

import numpy as np

from .errors import PyvoxError
from .volume import LodLevel, LodPyramid, SparseVolume, handed, linear_index

__all__ = ["ClusterError", "connect", "plan_shards", "balanced_ranges", "check_alignment", "voxelize", "build_lod",
           "merge_volumes", "split_volume", "add_cluster_args", "client_from_args"]

#: Curve file suffixes a worker loads with ``pyvox.Curves.load`` (others: ``pyvox.Mesh.load``;
#: OBJ polylines: pass a ``pyvox.Curves``).
CURVE_SUFFIXES = (".tfx", ".bcc", ".npz")
#: Seconds to wait for the first worker when a scheduler has none.
WORKER_WAIT_S = 30.0

# Shard results kept on the workers, per volume, for build_lod(client=...) (weak: they go
# with the volume).
_HELD = weakref.WeakKeyDictionary()


class ClusterError(PyvoxError, ConnectionError):
    """The Dask scheduler cannot be reached, or it has no workers."""


def _distributed():
    try:
        import distributed
    except ImportError as exc:  # the optional extra
        raise ImportError("pyvox on a cluster needs Dask: pip install 'pyvox[cluster]' "
                          "(dask[distributed])") from exc
    return distributed


def connect(address, timeout=10.0):
    """A :class:`distributed.Client` of the scheduler at ``address``, within ``timeout`` seconds.

    Parameters
    ----------
    address : str, e.g. ``"tcp://10.0.0.5:8786"`` (what ``dask scheduler`` prints)
    timeout : float > 0, seconds to keep trying

    Raises
    ------
    ClusterError
        When no scheduler answers at ``address`` within ``timeout``.
    """
    distributed = _distributed()
    if not isinstance(address, str) or not address.strip():
        raise ValueError("scheduler address must be a non-empty string like tcp://host:8786, got %r" % (address,))
    if not (np.isfinite(timeout) and timeout > 0):
        raise ValueError("timeout must be > 0 seconds, got %r" % (timeout,))
    t0 = time.perf_counter()
    try:
        _probe(address, timeout)
        return distributed.Client(address, timeout=timeout, set_as_default=False)
    except ValueError as exc:  # a malformed address
        raise ValueError("scheduler address %r: %s" % (address, exc)) from exc
    except Exception as exc:  # refused, timed out, or something that is not a scheduler answered
        if not isinstance(exc, (OSError, TimeoutError)):  # e.g. a banner read as a frame length: MemoryError
            raise ClusterError("what answers at %s is not a Dask scheduler (its reply gave %s: %.120s); check the "
                               "address and port (`dask scheduler` prints them)"
                               % (address, type(exc).__name__, exc)) from exc
        raise ClusterError("cannot reach the Dask scheduler at %s (gave up after %.1f s: %s: %s); start one with "
                           "`dask scheduler` and one `dask worker ADDRESS` per device"
                           % (address, time.perf_counter() - t0, type(exc).__name__, exc)) from exc


def _probe(address, timeout):
    """Connect and handshake with ``address`` within ``timeout`` seconds, or raise.

    ``Client(timeout=...)`` bounds the TCP connect but not the handshake: a port that accepts
    and never answers (a black-holed or foreign service) would hang it. The probe runs in its
    own thread and event loop, so it works under a running loop too (notebooks)."""
    import asyncio
    import threading
    from distributed.comm import connect as comm_connect
    from distributed.comm.addressing import parse_address
    from distributed.comm.registry import get_backend
    scheme, _ = parse_address(address)
    get_backend(scheme)  # ValueError for an unknown scheme
    if scheme != "tcp":
        return  # tls:// and others need the Client's security arguments: let it connect
    box = {}

    async def handshake():
        comm = await asyncio.wait_for(comm_connect(address, timeout=timeout), timeout)
        await comm.close()

    def run():
        try:
            asyncio.run(handshake())
        except BaseException as exc:  # handed to the caller's thread
            box["exc"] = exc

    t = threading.Thread(target=run, name="pyvox-scheduler-probe", daemon=True)
    t.start()
    t.join(timeout + 5.0)
    if t.is_alive():
        raise TimeoutError("nothing answered within %g s" % timeout)
    if "exc" in box:
        exc = box["exc"]
        raise TimeoutError("nothing answered within %g s" % timeout) if isinstance(exc, asyncio.TimeoutError) else exc


def _client(client, timeout=10.0):
    """(client, owned): a Client as given, or a new one for an address string."""
    if isinstance(client, str):
        return connect(client, timeout), True
    distributed = _distributed()
    if not isinstance(client, distributed.Client):
        raise TypeError("client must be a dask.distributed.Client or a scheduler address, got %s"
                        % type(client).__name__)
    return client, False


def _workers(client, resources=None):
    """Addresses of the workers that can run a task needing ``resources``, sorted by name
    (waits up to WORKER_WAIT_S for a first worker)."""
    if not client.nthreads():
        try:
            client.wait_for_workers(1, timeout=WORKER_WAIT_S)
        except (OSError, TimeoutError) as exc:
            raise ClusterError("the Dask scheduler at %s has no workers (waited %g s); start `dask worker %s`"
                               % (client.scheduler.address, WORKER_WAIT_S, client.scheduler.address)) from exc
    info = _scheduler_workers(client) if resources else {}
    out = []
    for addr in sorted(client.nthreads()):
        have = info.get(addr, {}).get("resources", {}) if resources else {}
        if all(have.get(k, 0) >= v for k, v in (resources or {}).items()):
            out.append((str(info.get(addr, {}).get("name", addr)), addr))
    return [a for _, a in sorted(out)]


# ---------------------------------------------------------------------------------------
# Shard planning
# ---------------------------------------------------------------------------------------

def check_alignment(voxels_per_block, levels):
    """Raise ``ValueError`` unless a block edge (``voxels_per_block``) holds whole coarsest LoD
    cells (``2**levels`` leaf voxels), so that no LoD cell straddles two shards."""
    if levels is None or voxels_per_block is None:
        return
    if int(voxels_per_block) < (1 << int(levels)):
        raise ValueError("voxels_per_block=%d is smaller than the coarsest LoD cell (2**levels = %d voxels): "
                         "shards of whole blocks would split LoD cells; use voxels_per_block >= %d or levels <= %d"
                         % (voxels_per_block, 1 << int(levels), 1 << int(levels),
                            int(voxels_per_block).bit_length() - 1))


def balanced_ranges(weights, n):
    """Cut ``len(weights)`` items into at most ``n`` contiguous non-empty ranges of nearly equal
    total weight (each item weighs at least 1, so empty blocks still count).

    Returns
    -------
    list of (r0, r1) int pairs covering ``0..len(weights)`` in order
    """
    w = np.maximum(np.asarray(weights, dtype=np.float64), 1.0)
    B = len(w)
    n = int(min(max(int(n), 1), B))
    if B == 0:
        return []
    cum = np.cumsum(w)
    cuts = [0]
    for i in range(1, n):
        target = cum[-1] * i / n
        c = int(np.searchsorted(cum, target))  # first item whose prefix reaches the target
        cut = c + 1 if (c < B and cum[c] - target < target - (cum[c - 1] if c else 0.0)) else c
        cuts.append(int(min(max(cut, cuts[-1] + 1), B - (n - i))))
    cuts.append(B)
    return [(cuts[i], cuts[i + 1]) for i in range(n)]


def plan_shards(samples, n_shards, voxels_per_block=None, levels=None):
    """Shards of a scene: contiguous ranges of valid-block ranks balanced by estimated samples.

    Parameters
    ----------
    samples : (B,) int, estimated samples per valid block, in block-key order (the
        ``samples`` of :func:`pyvox.voxelize.plan_blocks`)
    n_shards : int >= 1 (fewer when there are fewer blocks)
    voxels_per_block, levels : int or None; when both are given, check that every coarsest
        LoD cell lies inside one block (``voxels_per_block >= 2**levels``)

    Returns
    -------
    list of (r0, r1): shard ``i`` is ``voxelize(..., blocks=(r0, r1))``
    """
    if isinstance(n_shards, bool) or not isinstance(n_shards, (int, np.integer)) or n_shards < 1:
        raise ValueError("n_shards must be an integer >= 1, got %r" % (n_shards,))
    check_alignment(voxels_per_block, levels)
    return balanced_ranges(samples, n_shards)


# ---------------------------------------------------------------------------------------
# Worker side (module-level so Dask pickles them by reference)
# ---------------------------------------------------------------------------------------

class _FromPath:
    """A scene file each worker loads itself (the task carries only its path)."""

    def __init__(self, path):
        self.path = path


@functools.lru_cache(maxsize=4)
def _load_cached(path, mtime):
    if path.lower().endswith(CURVE_SUFFIXES):
        try:
            from .curves import Curves
        except ImportError:
            raise ValueError("%s is a curve file, but this pyvox has no curve support" % path) from None
        return Curves.load(path)
    from .mesh import Mesh
    return Mesh.load(path)


def _resolve(payload):
    if isinstance(payload, _FromPath):  # once per worker process and file version
        return _load_cached(payload.path, os.path.getmtime(payload.path))
    return payload


def _worker_info():
    from distributed import get_worker
    w = get_worker()
    return {"worker": w.address, "worker_name": str(w.name), "pid": os.getpid()}


def _scheduler_workers(client):
    try:
        return client.scheduler_info(n_workers=-1).get("workers", {})
    except TypeError:  # distributed before n_workers (it listed them all)
        return client.scheduler_info().get("workers", {})


def _device_map(client, device):
    """``device`` with a dict's keys as strings (LocalCluster names its workers 0, 1, ...),
    each checked to name a worker of ``client`` by name or address: a key that names none
    would leave its device unused and every worker on its default, silently."""
    if not isinstance(device, dict):
        return device
    out = {str(k): v for k, v in device.items()}
    info = _scheduler_workers(client)
    known = {str(w.get("name", a)) for a, w in info.items()} | set(info)
    unknown = sorted(k for k in out if k not in known)
    if unknown:
        raise ValueError("device map keys %s name no worker of the cluster; its workers are %s (names) at %s"
                         % (unknown, sorted(str(w.get("name", a)) for a, w in info.items()), sorted(info)))
    return out


def _worker_device(device):
    if isinstance(device, dict):
        info = _worker_info()
        return device.get(info["worker_name"], device.get(info["worker"]))
    return device


def _plan_task(payload, kw, device):
    from .voxelize import plan_blocks
    t0 = time.perf_counter()
    plan = plan_blocks(_resolve(payload), device=_worker_device(device), **kw)
    plan["seconds"] = time.perf_counter() - t0
    return plan


def _shard_task(payload, r0, r1, kw, device):
    from .voxelize import voxelize as _voxelize
    t0 = time.perf_counter()
    vol = _voxelize(_resolve(payload), blocks=(r0, r1), device=_worker_device(device), progress=False, **kw)
    rec = dict(_worker_info(), blocks=[r0, r1], seconds=time.perf_counter() - t0, device=vol.stats.get("device"),
               samples=int(vol.stats.get("samples", 0)), voxels=len(vol))
    return vol, rec


def _empty_levels(vol, p):
    K = p["max_lobes"] if p["method"] == "sggxh" else 1
    out, dims, h = [], vol.dims.copy(), vol.voxel_size
    for _ in range(p["levels"]):
        dims, h = (dims + 1) // 2, h * 2.0
        out.append(LodLevel(np.zeros((0, 3), np.int32), np.zeros((0, K, 6), np.float32), np.zeros((0, K), np.float32),
                            np.zeros((0, 3), np.float32), voxel_size=h, origin=vol.origin, dims=dims,
                            orientation="normals" if vol.orientation == "mixed" else vol.orientation))
    return out


def _lod_task(source, kw):
    from .lod import build_lod as _build_lod
    t0 = time.perf_counter()
    vol = source[0] if isinstance(source, tuple) else source
    if len(vol):
        levels = _build_lod(vol, progress=False, **kw).levels[1:]
    else:  # a shard whose blocks drew no voxel
        levels = _empty_levels(vol, kw)
    rec = dict(_worker_info(), seconds=time.perf_counter() - t0, voxels=[len(l) for l in levels])
    if isinstance(source, tuple):
        rec["shard_worker"] = source[1]["worker"]
    return levels, rec


# ---------------------------------------------------------------------------------------
# Client side
# ---------------------------------------------------------------------------------------

def _pickled_bytes(obj):
    """Bytes ``obj`` takes on the wire (pickle protocol 5, out-of-band buffers counted)."""
    bufs = []
    head = pickle.dumps(obj, protocol=5, buffer_callback=bufs.append)
    return len(head) + sum(b.raw().nbytes for b in bufs)


def _volume_bytes(v):
    n = sum(getattr(v, k).nbytes for k in ("coords", "lobes", "weights", "coverage", "occupancy", "material"))
    return n + getattr(v, "count", np.zeros(0)).nbytes + (np.asarray(v.block_mask).nbytes if getattr(v, "block_mask", None) is not None else 0)


#: times the shards are submitted when the scattered primitives are lost with a dead worker
_SHARD_ATTEMPTS = 3


def _wait(client, futures, progress):
    if progress and futures:
        with client.as_current():  # Dask's bar finds its scheduler through the current client
            _distributed().progress(futures)
    return client.gather(futures)


def _merge_stats(parts, wall):
    stats = [v.stats for v in parts]
    first = stats[0] if stats else {}
    out = dict(first)
    for key in ("device_seconds", "host_seconds"):
        acc = {}
        for s in stats:
            for stage, sec in s.get(key, {}).items():
                acc[stage] = acc.get(stage, 0.0) + float(sec)
        out[key] = acc
    for key in ("samples", "candidates", "batches", "conservative_added"):
        out[key] = int(sum(int(s.get(key, 0)) for s in stats))
    out["peak_device_bytes"] = int(max([int(s.get("peak_device_bytes", 0)) for s in stats] or [0]))
    passes = []
    for s in stats:
        passes += [p for p in s.get("passes", []) if p not in passes]
    out["passes"] = passes
    out["device"] = sorted({s.get("device") for s in stats if s.get("device")})
    out["block_range"] = [0, int(first.get("blocks", 0))]
    out["seconds"] = wall
    return out


def merge_volumes(parts, stats=None):
    """One :class:`SparseVolume` from shard volumes of one grid (disjoint voxels).

    Raises
    ------
    ValueError
        When the shards disagree on the grid or overlap (a duplicated shard).
    """
    v0 = parts[0]
    for i, v in enumerate(parts[1:], start=1):
        same = (np.array_equal(v.dims, v0.dims) and v.voxel_size == v0.voxel_size and np.array_equal(v.origin, v0.origin)
                and v.orientation == v0.orientation and v.tangent_materials == v0.tangent_materials)
        if not same:
            raise ValueError("shard %d has another grid or orientation (dims %s, voxel size %r, %s, tangent materials "
                             "%s) than shard 0 (dims %s, voxel size %r, %s, %s): do all workers run the same pyvox?"
                             % (i, v.dims.tolist(), v.voxel_size, v.orientation, v.tangent_materials, v0.dims.tolist(),
                                v0.voxel_size, v0.orientation, v0.tangent_materials))
    cat = lambda name: handed(np.concatenate([getattr(v, name) for v in parts]))
    return SparseVolume(cat("coords"), cat("sggx"), cat("coverage"), cat("count"), cat("occupancy"), cat("material"),
                        voxel_size=v0.voxel_size, origin=v0.origin, dims=v0.dims, orientation=v0.orientation,
                        voxels_per_block=v0.voxels_per_block, block_mask=v0.block_mask, stats=stats,
                        tangent_materials=v0.tangent_materials)


def _merge_level(parts):
    l0 = parts[0]
    cat = lambda name: np.concatenate([getattr(l, name) for l in parts])
    coords = cat("coords")
    order = np.argsort(linear_index(coords, l0.dims), kind="stable")
    key = linear_index(coords[order], l0.dims)
    if len(key) > 1 and np.any(np.diff(key) <= 0):
        raise ValueError("LoD shards overlap: a coarse voxel came from two shards")
    sort = lambda a: handed(a[order])
    return LodLevel(sort(coords), sort(cat("lobes")), sort(cat("weights")), sort(cat("coverage")),
                    sort(cat("occupancy")), sort(cat("material")), l0.voxel_size, l0.origin, l0.dims,
                    l0.orientation)


class _Held:
    """Shard futures of a cluster-made volume, kept on the workers for build_lod."""

    def __init__(self, client, futures, ranges, voxels_per_block, n_voxels):
        self.client, self.futures, self.ranges = client, futures, ranges
        self.voxels_per_block, self.n_voxels = voxels_per_block, n_voxels

    def usable(self, client, volume):
        return (self.client is client and self.n_voxels == len(volume) and client.status == "running"
                and all(f.status in ("pending", "finished") for f in self.futures))


def voxelize(prims, client, resolution=512, voxels_per_block=64, sampling_rate=1.0, orientation="auto",
             conservative=False, device=None, memory_budget=None, progress=True, seed=0, blocks=None,
             shards=None, levels=None, keep_shards=True, resources=None, retries=0, timeout=10.0,
             subdivisions=None):
    """:func:`pyvox.voxelize` on a Dask cluster: one task per shard of valid blocks.

    Parameters
    ----------
    prims : Mesh, list of primitives, or a path (str / os.PathLike) every worker can read
        (loaded there: ``.tfx``/``.bcc``/``.npz`` as curves, others as meshes)
    client : distributed.Client, or a scheduler address (a connection for this call)
    resolution, voxels_per_block, sampling_rate, orientation, conservative, memory_budget, seed :
        as :func:`pyvox.voxelize` (``memory_budget`` applies per worker device)
    device : None, a device spec for every worker, or a dict ``{worker name or address: spec}``;
        None lets each worker pick (its ``PYVOX_DEVICE``, else a GPU, else a CPU)
    progress : bool, Dask's progress bar over the shard tasks
    blocks : must be None (the cluster chooses the shards)
    shards : int, number of shards (default: the number of workers)
    levels : int or None, LoD levels the shards must align with (checked: ``voxels_per_block >= 2**levels``)
    keep_shards : bool, keep the shard volumes on the workers while the returned volume lives,
        so :func:`build_lod` builds each shard's pyramid where it is
    resources : dict or None, Dask resources each task needs (``{"GPU": 1}`` with workers
        started as ``dask worker --resources GPU=1``)
    retries : int, Dask retries of a task that raised (a dead worker's tasks are rerun anyway)
    timeout : float, seconds to reach the scheduler when ``client`` is an address
    subdivisions : int or None, fixed samples a curve span (as :func:`pyvox.voxelize`); every
        worker's grid and weight divisor come from the whole scene, so shards are the local bits

    Returns
    -------
    SparseVolume
        Bit-identical to the single-process volume; ``stats`` merges the shards' per-stage
        seconds and adds ``stats["cluster"]``: ``shards`` (per shard: block range, estimated
        and drawn samples, voxels, worker, device, seconds, ``bytes_sent`` (the task
        message), ``bytes_returned``), ``payload_bytes`` (sent once per worker), ``plan_seconds``,
        ``merge_seconds``.
    """
    if blocks is not None:
        raise ValueError("blocks and client exclude each other: the cluster chooses the shards")
    client, owned = _client(client, timeout)
    try:
        return _voxelize(prims, client, owned, resolution, voxels_per_block, sampling_rate, orientation, conservative,
                         device, memory_budget, progress, seed, shards, levels, keep_shards, resources, retries,
                         subdivisions)
    finally:
        if owned:
            client.close()


def _voxelize(prims, client, owned, resolution, voxels_per_block, sampling_rate, orientation, conservative, device,
              memory_budget, progress, seed, shards, levels, keep_shards, resources, retries, subdivisions=None):
    from .voxelize import _check_subdivisions, _validate
    _validate(resolution, voxels_per_block, sampling_rate, orientation, memory_budget, seed)
    _check_subdivisions(subdivisions)
    check_alignment(voxels_per_block, levels)
    t_all = time.perf_counter()
    workers = _workers(client, resources)
    n_workers = max(len(workers), 1)
    device = _device_map(client, device)
    token = uuid.uuid4().hex[:10]

    # ---- the primitives travel once: a path, or scattered to every worker ----------------
    t0 = time.perf_counter()
    if isinstance(prims, (str, os.PathLike)):
        path = os.path.abspath(os.fspath(prims))
        payload, transport, payload_bytes = _FromPath(path), "path", _pickled_bytes(_FromPath(path))
    else:
        from .voxelize import _kinds_of
        _kinds_of(prims, orientation)  # bad input fails here, not in a worker
        payload = client.scatter([prims], broadcast=True, hash=False)[0]
        transport, payload_bytes = "scatter", _pickled_bytes(prims)
    scatter_s = time.perf_counter() - t0

    # ---- plan on a worker (the client may have no device) --------------------------------
    kw = dict(resolution=int(resolution), voxels_per_block=int(voxels_per_block), sampling_rate=float(sampling_rate),
              orientation=orientation, memory_budget=memory_budget, seed=int(seed),
              subdivisions=None if subdivisions is None else int(subdivisions))
    sub = dict(pure=False, resources=resources, retries=retries)
    plan = client.submit(_plan_task, payload, kw, device, key="pyvox-plan-" + token, **sub).result()
    ranges = plan_shards(plan["samples"], shards if shards is not None else n_workers, voxels_per_block, levels)
    if not ranges:  # no valid block: the single-process run returns an empty volume too
        ranges = [(0, 0)]

    # ---- one task per shard ---------------------------------------------------------------
    kw_shard = dict(kw, conservative=bool(conservative))
    # Spread explicitly (round robin, loose, so a dead worker's shard goes elsewhere): the
    # scheduler would otherwise follow the scattered data, which Dask's memory manager may
    # keep on one worker only.
    def shard(i, payload, attempt):
        r0, r1 = ranges[i]
        return client.submit(_shard_task, payload, r0, r1, kw_shard, device,
                             key="pyvox-shard-%d-%s%s" % (i, token, "-%d" % attempt if attempt else ""),
                             workers=[workers[i % len(workers)]] if workers else None, allow_other_workers=True, **sub)
    futures = [shard(i, payload, 0) for i in range(len(ranges))]
    resubmitted = 0
    for attempt in range(1, _SHARD_ATTEMPTS + 1):
        try:
            results = _wait(client, futures, progress)
            break
        except _distributed().CancelledError:
            # a worker died holding the last copy of the scattered primitives (Dask's memory
            # manager may drop the broadcast's other replicas), so the scheduler forgot the
            # shards that needed them: send the primitives again and rerun those shards
            if attempt == _SHARD_ATTEMPTS or transport != "scatter":
                raise
            payload = client.scatter([prims], broadcast=True, hash=False)[0]
            resubmitted += sum(f.status != "finished" for f in futures)
            futures = [f if f.status == "finished" else shard(i, payload, attempt) for i, f in enumerate(futures)]
    t0 = time.perf_counter()
    parts = [r[0] for r in results]
    records = []
    for i, ((r0, r1), (v, rec)) in enumerate(zip(ranges, results)):
        records.append(dict(rec, shard=i, estimated_samples=int(np.sum(plan["samples"][r0:r1])),
                            bytes_sent=_pickled_bytes((futures[i].key, r0, r1, kw_shard, device)),
                            bytes_returned=_volume_bytes(v)))
    stats = _merge_stats(parts, 0.0)
    vol = merge_volumes(parts, stats)
    merge_s = time.perf_counter() - t0
    vol.stats["seconds"] = time.perf_counter() - t_all
    vol.stats["cluster"] = {"scheduler": client.scheduler.address, "workers": n_workers, "transport": transport,
                            "payload_bytes": payload_bytes, "payload_seconds": scatter_s,
                            "plan_seconds": float(plan["seconds"]), "merge_seconds": merge_s, "shards": records,
                            "shards_resubmitted": resubmitted}
    if keep_shards and not owned:
        _HELD[vol] = _Held(client, futures, ranges, int(voxels_per_block), len(vol))
    return vol


def split_volume(volume, n, levels):
    """Cut a volume into at most ``n`` shards of whole cells (``max(voxels_per_block, 2**levels)``
    voxels an edge, cells in key order), balanced by voxel count.

    Returns
    -------
    list of SparseVolume, each sorted by linear index, together holding every voxel once
    """
    cell = 1 << int(levels)
    if volume.voxels_per_block and int(volume.voxels_per_block) >= cell:
        cell = int(volume.voxels_per_block)
    nc = (volume.dims + cell - 1) // cell
    cc = volume.coords.astype(np.int64) // cell
    ckey = cc[:, 0] + nc[0] * (cc[:, 1] + nc[1] * cc[:, 2])
    order = np.argsort(ckey, kind="stable")
    uk, start, cnt = np.unique(ckey[order], return_index=True, return_counts=True)
    pieces = []
    for c0, c1 in balanced_ranges(cnt, n):
        a, b = int(start[c0]), int(start[c1 - 1] + cnt[c1 - 1])
        idx = np.sort(order[a:b])
        take = lambda a: handed(a[idx])
        pieces.append(SparseVolume(take(volume.coords), take(volume.sggx), take(volume.coverage), take(volume.count),
                                   take(volume.occupancy), take(volume.material), voxel_size=volume.voxel_size,
                                   origin=volume.origin, dims=volume.dims, orientation=volume.orientation,
                                   voxels_per_block=volume.voxels_per_block,
                                   tangent_materials=volume.tangent_materials))
    return pieces


def build_lod(volume, client, levels=3, method="sggxh", max_lobes=3, samples=32, bins=16, distance="histogram",
              tolerance=None, density="projection", threads=None, progress=True, seed=0, shards=None,
              resources=None, retries=0, timeout=10.0, mass="count_coverage"):
    """:func:`pyvox.build_lod` on a Dask cluster, one task per shard of whole coarsest cells.

    A volume made by :func:`voxelize` with ``keep_shards=True`` on this client has its shards
    on the workers: each shard's pyramid is built there (a task depending on that shard), and
    only the coarse levels come back. Any other volume is cut by :func:`split_volume` and each
    piece is sent to one worker.

    Parameters
    ----------
    volume : SparseVolume
    client : distributed.Client, or a scheduler address
    levels, method, max_lobes, samples, bins, distance, tolerance, density, threads, seed, mass :
        as :func:`pyvox.build_lod` (``threads`` per worker)
    progress : bool, Dask's progress bar
    shards : int, pieces of a volume that has no kept shards (default: the number of workers)
    resources, retries, timeout : as :func:`voxelize`

    Returns
    -------
    LodPyramid
        Bit-identical to the single-process pyramid; ``pyramid.cluster_stats`` holds per-shard
        records (worker, the worker that held the shard, seconds, voxels per level, bytes).
    """
    from .lod import check_params
    p = check_params(volume, levels, method, max_lobes, samples, bins, distance, tolerance, density, seed, mass)
    client, owned = _client(client, timeout)
    try:
        held = _HELD.get(volume)
        if held is not None and held.usable(client, volume):
            check_alignment(held.voxels_per_block, p["levels"])
            try:
                return _build_lod(volume, client, p, threads, progress, held.futures, "kept", resources, retries)
            except _distributed().CancelledError:
                pass  # the shards' inputs are gone (scattered data lost): send the volume instead
        t0 = time.perf_counter()
        workers = _workers(client, resources)
        pieces = split_volume(volume, shards if shards is not None else max(len(workers), 1), p["levels"])
        sources = [client.scatter(v, workers=[workers[i % len(workers)]] if workers else None, hash=False)
                   for i, v in enumerate(pieces)]
        return _build_lod(volume, client, p, threads, progress, sources, "scatter", resources, retries,
                          sent=[_volume_bytes(v) for v in pieces], scatter_s=time.perf_counter() - t0)
    finally:
        if owned:
            client.close()


def _build_lod(volume, client, p, threads, progress, sources, transport, resources, retries, sent=None, scatter_s=0.0):
    t_all = time.perf_counter()
    kw = {k: p[k] for k in ("levels", "method", "max_lobes", "samples", "bins", "distance", "tolerance", "density",
                            "seed", "mass")}
    kw["threads"] = threads
    token = uuid.uuid4().hex[:10]
    futures = [client.submit(_lod_task, s, kw, key="pyvox-lod-%d-%s" % (i, token), pure=False, resources=resources,
                             retries=retries) for i, s in enumerate(sources)]
    results = _wait(client, futures, progress)
    t0 = time.perf_counter()
    out = [volume] + [_merge_level([r[0][k] for r in results]) for k in range(p["levels"])]
    pyr = LodPyramid(out, p)
    records = []
    for i, (levels_i, rec) in enumerate(results):
        records.append(dict(rec, shard=i, bytes_sent=(sent[i] if sent else 0) + _pickled_bytes((futures[i].key, kw)),
                            bytes_returned=int(sum(_volume_bytes(l) for l in levels_i))))
    pyr.cluster_stats = {"scheduler": client.scheduler.address, "transport": transport, "scatter_seconds": scatter_s,
                         "merge_seconds": time.perf_counter() - t0, "seconds": time.perf_counter() - t_all + scatter_s,
                         "shards": records}
    return pyr


# ---------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------

def add_cluster_args(parser):
    """Add ``--scheduler ADDRESS`` and ``--scheduler-timeout S`` to an argparse parser (or subparser)."""
    g = parser.add_argument_group("cluster (Dask)")
    g.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="run on the Dask cluster of this scheduler (tcp://host:8786), one task per shard")
    g.add_argument("--scheduler-timeout", metavar="S", type=float, default=10.0,
                   help="seconds to reach the scheduler (default 10)")
    return parser


def client_from_args(args):
    """The Client for ``args.scheduler`` (None when not given); raises :class:`ClusterError`."""
    address = getattr(args, "scheduler", None)
    if not address:
        return None
    return connect(address, timeout=getattr(args, "scheduler_timeout", 10.0))
