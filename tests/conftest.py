"""Shared fixtures: the PoCL/OpenCL device, seeded generators, the data folder."""
import os

import numpy as np
import pytest

DATA = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "..", "shared", "data")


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


def data_path(*parts):
    """Path under ../shared/data; skips the test when the folder is absent."""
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
