#!/usr/bin/env bash
# The device check of a session lent a GPU machine, in one call (tools/gpu_kit.sh prepares
# .gpukit/ first; ../.library/device's README has the tool):
#
#     run(command="bash tools/gpu_check.sh", carry=[".gpukit"], timeout_s=600)
#
# 1. probes the machine (nvidia-smi, Python) and installs the kit's wheels into /tmp/site;
# 2. builds pyvox's C extension in place;
# 3. finds an OpenCL platform: the registered ICDs, else NVIDIA's libnvidia-opencl where the
#    driver's folder holds it (an ICD file of our own, OCL_ICD_VENDORS); stops with the
#    libraries it found when none answers;
# 4. on PYVOX_DEVICE (default gpu): the kernel-against-reference and determinism tests of the
#    mesh and curve pipelines, then the mesh table without peers, the upload-wait comparison
#    and the Table 3 flat and folded fabric rows, each step under its own time limit.
# Logs and JSON go to $OUT (what the device tool brings back), else /tmp/gpu_check.
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-/tmp/gpu_check}
mkdir -p "$OUT"
exec > >(tee "$OUT/check.log") 2>&1
step() { echo; echo "== $* ($(date +%T))"; }
step machine
nvidia-smi -L 2>&1 || echo "no nvidia-smi"
python3 --version
nproc
KIT=${KIT:-.gpukit}
if [ -d "$KIT/whl" ]; then
    step wheels
    python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site "$KIT"/whl/*.whl \
        || { echo "gpu_check: the wheels did not install"; exit 2; }
    export PYTHONPATH=/tmp/site:$PWD
else
    export PYTHONPATH=$PWD
fi
[ -d "$KIT/data" ] && export PYVOX_DATA=$PWD/$KIT/data
export PYTHONUNBUFFERED=1
step build
python3 setup.py -q build_ext --inplace 2>&1 | grep -v "^$" | tail -5
python3 -c "import pyvox._ext" || { echo "gpu_check: the C extension did not build"; exit 2; }
step opencl
probe() { python3 - <<'PY'
import pyopencl as cl
n = 0
for p in cl.get_platforms():
    for d in p.get_devices():
        n += 1
        print("%s | %s | %s | %s | %d CUs | %.1f GiB" % (p.name, p.version, d.name, d.driver_version, d.max_compute_units,
                                                         d.global_mem_size / 2**30))
raise SystemExit(0 if n else 1)
PY
}
if ! probe; then
    lib=$(ls /usr/local/nvidia/lib64/libnvidia-opencl.so* /usr/local/nvidia/lib/libnvidia-opencl.so* \
              /usr/lib/x86_64-linux-gnu/libnvidia-opencl.so* 2>/dev/null | head -1)
    if [ -n "$lib" ]; then
        mkdir -p /tmp/icd && echo "$lib" > /tmp/icd/nvidia.icd && export OCL_ICD_VENDORS=/tmp/icd
        echo "registered $lib"
    fi
    probe || { echo "gpu_check: no OpenCL platform answers; OpenCL libraries on this machine:";
               find / -xdev \( -name "libnvidia-opencl*" -o -name "*.icd" -o -name "libOpenCL*" \) 2>/dev/null | head -20;
               exit 3; }
fi
export PYVOX_DEVICE=${PYVOX_DEVICE:-gpu}
python3 -c "import pyvox; print('pyvox device:', pyvox.select_device().name)"
step tests
timeout 240 python3 -m pytest -q --maxfail=20 -p no:cacheprovider tests/test04_records.py tests/test04_mesh_voxelize.py \
    tests/test04_buffer_cache.py tests/test05_curves_voxelize.py 2>&1 | tail -40
step mesh table
timeout 150 python3 benchmarks/bench_voxelize_mesh.py --no-peers --rounds 3 \
    --scenes bunny dragon potted_plant potted_plant_no_map helmet helmet_no_map --resolutions 256 512 1024 \
    --json "$OUT/voxelize_mesh.json"
step upload wait
timeout 60 python3 benchmarks/bench_upload_wait.py --rounds 3 --json "$OUT/upload_wait.json"
step fabric
timeout 100 python3 benchmarks/bench_voxelize_fabric.py --scenes flat folded --res 32 64 --json "$OUT/voxelize_fabric.json"
step done
