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
