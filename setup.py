"""Build the C extension and ship the OpenCL sources as package data.

`clkernels/` lives at the repository root (the design card's layout) and is installed as
the sub-package `pyvox.clkernels`, so kernels are found with importlib.resources.
"""
import glob

import numpy
from setuptools import Extension, setup

ext = Extension(
    "pyvox._ext",
    sources=sorted(glob.glob("bindings/*.c")),
    include_dirs=["clkernels/include", numpy.get_include()],
    depends=sorted(glob.glob("bindings/*.h") + glob.glob("clkernels/include/pv/*.h")),
    define_macros=[("NPY_NO_DEPRECATED_API", "NPY_1_7_API_VERSION")],
    extra_compile_args=["-O3", "-std=c99", "-fno-math-errno", "-ffp-contract=off", "-pthread"],
    extra_link_args=["-pthread"],
)

setup(
    packages=["pyvox", "pyvox.reference", "pyvox.clkernels"],
    package_dir={"pyvox.clkernels": "clkernels"},
    package_data={"pyvox.clkernels": ["*.cl", "include/pv/*.h"]},
    ext_modules=[ext],
)
