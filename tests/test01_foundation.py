"""Foundation: devices, selection, program building, shared headers, the CLI."""
import json
import os
import subprocess
import sys
import uuid

import numpy as np
import pytest

import pyvox
from pyvox import cl as pcl
from pyvox import native, rng
from pyvox.errors import BuildError, DeviceError


def test01_devices_lists_a_cpu():
    devs = pyvox.devices()
    assert devs, "no OpenCL device"
    assert any("CPU" in d["type"] for d in devs)
    for d in devs:
        assert d["global_mem_bytes"] > 0 and d["max_alloc_bytes"] > 0 and d["compute_units"] >= 1
        assert d["opencl_version"].startswith("OpenCL")


def test02_missing_device_lists_available(monkeypatch):
    with pytest.raises(DeviceError) as e:
        pcl.select_device("no-such-device-xyz")
    msg = str(e.value)
    assert "no-such-device-xyz" in msg and "Available" in msg
    assert pyvox.devices()[0]["name"] in msg
    monkeypatch.setenv("PYVOX_DEVICE", "no-such-device-xyz")
    with pytest.raises(DeviceError, match="PYVOX_DEVICE"):
        pcl.select_device()


def test03_select_by_env_and_index(monkeypatch):
    monkeypatch.setenv("PYVOX_DEVICE", "cpu")
    import pyopencl as cl
    d = pcl.select_device()
    assert d.type & cl.device_type.CPU
    assert pcl.select_device(0) == pcl._all_devices()[0]


def test04_shared_header_kernel_matches_numpy_and_c(sggx_cl, rs):
    n = 4099  # not a multiple of any work-group size
    counter = rs.integers(0, 2**32, size=(n, 4), dtype=np.uint32)
    key = rs.integers(0, 2**32, size=(n, 2), dtype=np.uint32)
    ref = rng.philox4x32(counter, key)
    np.testing.assert_array_equal(sggx_cl.philox4x32(counter, key), ref)
    np.testing.assert_array_equal(native.philox4x32(counter, key), ref)


def test05_philox_known_answers():
    # Random123's kat_vectors for philox4x32_10.
    kat = [
        ([0, 0, 0, 0], [0, 0], [0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8]),
        ([0xFFFFFFFF] * 4, [0xFFFFFFFF] * 2, [0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD]),
        ([0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344], [0xA4093822, 0x299F31D0],
         [0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1]),
    ]
    for c, k, out in kat:
        assert [int(x) for x in rng.philox4x32(c, k)] == out
        assert [int(x) for x in native.philox4x32([c], [k])[0]] == out


def test06_build_error_names_file_and_log(ctx):
    with pytest.raises(BuildError) as e:
        pcl.build_source(ctx, "#include <pv/common.h>\n__kernel void f(__global float *a) { a[0] = undefined_symbol; }",
                         "broken.cl")
    assert "broken.cl" in str(e.value) and "undefined_symbol" in str(e.value)
    with pytest.raises(BuildError, match="not found"):
        pcl.build_program(ctx, "no_such_stage")


def test07_programs_are_memoized_with_sorted_options(ctx):
    a = pcl.build_program(ctx, "sggx_batch", ("-DB=2", "-DA=1"))
    b = pcl.build_program(ctx, "sggx_batch", ("-DA=1", "-DB=2"))
    assert a is b
    assert pcl.kernel(ctx, "sggx_batch", "philox4x32") is pcl.kernel(ctx, "sggx_batch", "philox4x32")


_BUILD_SNIPPET = """
import time, pyvox.cl as c
ctx = c.context()
t = time.perf_counter()
c.build_program(ctx, "sggx_batch", ("-DPV_CACHE_PROBE=%s",))
print(time.perf_counter() - t)
"""


def test08_second_build_in_fresh_process_hits_compiler_cache(tmp_path):
    """A program built in one process is found in the compiler cache by the next one.

    PoCL caches compiled programs itself (pyopencl defers to it: "assuming cached by
    ICD"); the cache entry is a program.bc per key. The second process must add none.
    """
    env = dict(os.environ, POCL_CACHE_DIR=str(tmp_path / "pocl"),
               XDG_CACHE_HOME=str(tmp_path / "xdg"))
    code = _BUILD_SNIPPET % uuid.uuid4().hex

    def run():
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
        entries = sorted(p for p in (tmp_path).rglob("*") if p.name in ("program.bc", "binary"))
        return float(out.stdout.split()[-1]), entries

    t1, e1 = run()
    t2, e2 = run()
    assert e1, "first build left no cache entry"
    assert e2 == e1, "second build compiled again instead of hitting the cache"
    print("first build %.3f s, cached build %.3f s" % (t1, t2))


def test09_cli_version_and_devices():
    out = subprocess.run([sys.executable, "-m", "pyvox", "--version"], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "pyvox " + pyvox.__version__
    out = subprocess.run([sys.executable, "-m", "pyvox", "devices", "--json"], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout)[0]["name"] == pyvox.devices()[0]["name"]


def test10_package_data_is_installed():
    """The kernels and headers come from the installed package, not the source tree."""
    kd = pcl.kernel_dir()
    assert os.path.isfile(os.path.join(kd, "sggx_batch.cl"))
    for h in ("common.h", "vec3.h", "rng.h", "sggx.h"):
        assert os.path.isfile(os.path.join(pcl.include_dir(), "pv", h))


def test_select_by_pocl_short_name(monkeypatch):
    from pyvox import cl
    monkeypatch.setenv("PYVOX_DEVICE", "pocl")
    d = cl.select_device()
    assert "portable computing language" in d.platform.name.lower()
