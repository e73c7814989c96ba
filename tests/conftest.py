"""Shared fixtures: the PoCL/OpenCL device, seeded generators, the data folder."""
import os

import numpy as np
import pytest

#: the shared data: $PYVOX_DATA (as pyvox.scenes and the benchmarks read it), else <repo>/../shared/data
DATA = os.environ.get("PYVOX_DATA") or os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "..",
                                                   "shared", "data")


@pytest.fixture
def rs():
    """A seeded numpy generator (each test gets the same stream)."""
    return np.random.default_rng(20261212)


@pytest.fixture(scope="session")
def ctx():
    from pyvox import cl
    return cl.context()


@pytest.fixture(scope="session")
def sggx_cl():
    from pyvox.clsggx import SGGXKernels
    return SGGXKernels()


VOLUME_FIELDS = ("coords", "sggx", "coverage", "occupancy", "count", "material")


def same_bits(a, b, fields=VOLUME_FIELDS, grid=True):
    """Volumes ``a`` and ``b`` bit for bit: each field's dtype, shape and bytes (so -0.0 is
    not 0.0, nor one NaN another), and (``grid``) the same voxel size, origin and dims."""
    for f in fields:
        x, y = getattr(a, f), getattr(b, f)
        if x is None or y is None:
            if x is not y:
                return False
            continue
        x, y = np.asarray(x), np.asarray(y)
        if x.dtype != y.dtype or x.shape != y.shape or x.tobytes() != y.tobytes():
            return False
    return not grid or (a.voxel_size == b.voxel_size and np.array_equal(a.origin, b.origin)
                        and np.array_equal(a.dims, b.dims))


def benchmark_module(name):
    """A script of benchmarks/ as a module (its folder on sys.path while it imports)."""
    import importlib
    import sys
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks"))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.pop(0)


def data_path(*parts):
    """Path under the shared data (DATA); skips the test when it is absent."""
    p = os.path.normpath(os.path.join(DATA, *parts))
    if not os.path.exists(p):
        pytest.skip("shared data not present: %s" % p)
    return p


def mapped_grid(n=20, float_map=False, seed=5, materials=False):
    """A wavy n x n quad grid whose UVs repeat twice (the wrap), with a random normal map:
    8-bit values (every value k / 255: the packed path) or arbitrary floats; with
    ``materials``, two material ids alternating by face."""
    from pyvox.mesh import Mesh
    rs = np.random.default_rng(seed)
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    V = np.stack([u, v, 0.15 * np.sin(6 * u) * np.cos(4 * v)], -1).reshape(-1, 3)
    i = np.arange(n - 1)
    a = (i[:, None] * n + i[None, :]).ravel()
    F = np.concatenate([np.stack([a, a + 1, a + n + 1], 1), np.stack([a, a + n + 1, a + n], 1)])
    if float_map:
        nm = rs.random((13, 11, 3))
        nm[..., 2] = 0.4 + 0.6 * nm[..., 2]
    else:
        k = rs.integers(0, 256, (13, 11, 3))
        k[..., 2] = rs.integers(102, 256, (13, 11))
        nm = k / 255.0
    mat = (np.arange(len(F)) % 2).astype(np.uint32) if materials else None
    return Mesh(V, F, uvs=2.0 * np.stack([u, v], -1).reshape(-1, 2), normal_map=nm, material_ids=mat)
