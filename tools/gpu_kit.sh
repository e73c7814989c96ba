#!/usr/bin/env bash
# Prepares .gpukit/ (git-ignored) for tools/gpu_check.sh, the one prepared check to run when a
# session is lent a GPU machine (../.library/device: NVIDIA H100/H200, Python 3.12 with numpy,
# scipy, pytest, pillow, tqdm; no pyopencl, no network). Run it here, where pip works:
#
#     bash tools/gpu_kit.sh                   # wheels for cp312 and a few shared meshes, ~13 MB
#
# then, through the device tool: run(command="bash tools/gpu_check.sh", carry=[".gpukit"],
# timeout_s=420); a rerun can skip the steps done: STEPS="mesh fabric" bash tools/gpu_check.sh. PYVER picks another Python (e.g. PYVER=3.11 to try the kit on this machine).
set -euo pipefail
cd "$(dirname "$0")/.."
KIT=.gpukit
PY=${PYVER:-3.12}
PIP=${PIP:-python3 -m pip}
DATA=${PYVOX_DATA:-../shared/data}
[ -d "$DATA" ] || { echo "gpu_kit: the shared data folder $DATA is missing (set PYVOX_DATA)"; exit 2; }
rm -rf "$KIT.tmp"
mkdir -p "$KIT.tmp/whl" "$KIT.tmp/data/meshes" "$KIT.tmp/data/helmet" "$KIT.tmp/data/plants" "$KIT.tmp/data/hair" \
    "$KIT.tmp/data/curves"
# pyvox's run-time needs that the machine's image lacks (pyopencl and its pure-Python needs,
# trimesh); --no-deps: each one named
$PIP download -q --no-deps --only-binary=:all: --python-version "$PY" --implementation cp \
    --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
    --platform manylinux2014_x86_64 -d "$KIT.tmp/whl" \
    "pyopencl>=2023.1" mako pytools platformdirs siphash24 "trimesh>=4"
cp "$DATA"/MANIFEST.md "$KIT.tmp/data/"
cp "$DATA"/meshes/stanford-bunny.obj "$DATA"/meshes/dragon_small.obj "$DATA"/meshes/spot.obj \
   "$DATA"/meshes/fandisk.obj "$KIT.tmp/data/meshes/"
cp "$DATA"/helmet/DamagedHelmet.glb "$KIT.tmp/data/helmet/"
cp "$DATA"/plants/polyhaven_potted_plant_01.glb "$DATA"/plants/polyhaven_potted_plant_02.glb "$KIT.tmp/data/plants/"
cp "$DATA"/hair/tfx3_tail.tfx "$KIT.tmp/data/hair/"  # the tests' real curve data
cp "$DATA"/curves/knittube.bcc "$KIT.tmp/data/curves/"
rm -rf "$KIT" && mv "$KIT.tmp" "$KIT"
du -sh "$KIT"
ls "$KIT/whl"
