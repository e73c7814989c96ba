#!/usr/bin/env bash
# The device check of a session lent a GPU machine, in one call (tools/gpu_kit.sh prepares
# .gpukit/ first; ../.library/device's README has the tool):
#
#     run(command="bash tools/gpu_check.sh", carry=[".gpukit"], timeout_s=420)
#
# 1. probes the machine (nvidia-smi, kernel, Python) and installs the kit's wheels into /tmp/site;
# 2. builds pyvox's C extension in place;
# 3. finds an OpenCL platform: the registered ICDs, else NVIDIA's libnvidia-opencl (from
#    ldconfig or the driver's folders, through OCL_ICD_FILENAMES); stops with the loader's
#    debug output and the libraries it found when none answers;
# 4. on PYVOX_DEVICE (default gpu), the STEPS (default all, in this order; a rerun names the
#    ones left): "tests" (the kernel-against-reference and determinism tests of the mesh and
#    curve pipelines), "mesh" (the mesh table without peers, mapped helmet first), "upload"
#    (held against dropped upload events), "fabric" (Table 3 flat at 32 x 32 and 32 x 64).
#    Each step runs under its own limit (SIGINT first: pytest still prints its summary) and
#    is skipped once the script has run past BUDGET seconds (default 360).
# Logs and JSON go to $OUT (what the device tool brings back; at most 8 files), else
# /tmp/gpu_check. The last line says what ran.
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-/tmp/gpu_check}
BUDGET=${BUDGET:-360}
DONE=""
STEPS=${STEPS:-tests mesh upload fabric}
mkdir -p "$OUT"
exec > >(tee "$OUT/check.log") 2>&1
TEE=$!
finish() { echo; echo "gpu_check: $1 (after ${SECONDS}s; steps done:${DONE:-})"; exec >&- 2>&-; wait "$TEE" 2>/dev/null; exit "$2"; }
step() { echo; echo "== $* (${SECONDS}s)"; }
want() { case " $STEPS " in *" $1 "*) [ "$SECONDS" -lt "$BUDGET" ] || { echo "skipped $1: past ${BUDGET}s"; return 1; } ;; *) return 1 ;; esac; }
lim() { timeout -s INT -k 10 "$@"; }
step machine
nvidia-smi -L 2>&1 || echo "no nvidia-smi"
uname -r
command -v python3 && python3 --version
nproc
KIT=${KIT:-.gpukit}
if [ -d "$KIT/whl" ]; then
    step wheels
    python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site "$KIT"/whl/*.whl \
        || finish "the wheels did not install" 2
    export PYTHONPATH=/tmp/site:$PWD${PYTHONPATH:+:$PYTHONPATH}
else
    export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH}
fi
[ -d "$KIT/data" ] && export PYVOX_DATA=$PWD/$KIT/data
export PYTHONUNBUFFERED=1
step build
python3 -c "import sysconfig, numpy; print('include', sysconfig.get_paths()['include'], 'numpy', numpy.__version__)"
export CC=${CC:-gcc}
command -v "$CC" || echo "no $CC"
python3 setup.py -q build_ext --inplace -j "$(nproc)" 2>&1 | grep -v "^$" | tail -5
python3 -c "import pyvox._ext" || finish "the C extension did not build" 2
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
    lib=$( (ldconfig -p 2>/dev/null | awk '/libnvidia-opencl\.so/ {print $NF}';
            ls /usr/local/nvidia/lib64/libnvidia-opencl.so* /usr/local/nvidia/lib/libnvidia-opencl.so* \
               /usr/lib/x86_64-linux-gnu/libnvidia-opencl.so* 2>/dev/null) | head -1)
    if [ -n "$lib" ]; then
        export OCL_ICD_FILENAMES=$lib LD_LIBRARY_PATH=$(dirname "$lib")${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}
        echo "OCL_ICD_FILENAMES=$lib"
    fi
    if ! probe; then
        echo "no OpenCL platform answers; the loader says:"
        OCL_ICD_DEBUG=7 probe 2>&1 | tail -30
        echo "OpenCL libraries and ICD files here:"
        ldconfig -p 2>/dev/null | grep -i opencl
        find /usr/local/nvidia /usr/lib /etc/OpenCL /opt \( -name "libnvidia-opencl*" -o -name "*.icd" -o -name "libOpenCL*" \) \
            2>/dev/null | head -20
        finish "no OpenCL platform" 3
    fi
fi
export PYVOX_DEVICE=${PYVOX_DEVICE:-gpu}
python3 -c "import pyvox; print('pyvox device:', pyvox.select_device().name)" || finish "PYVOX_DEVICE=$PYVOX_DEVICE matches no device" 4
if want tests; then
    step tests
    lim 150 python3 -m pytest -q -p no:cacheprovider --junitxml="$OUT/tests.xml" tests/test04_records.py \
        tests/test04_mesh_voxelize.py tests/test04_buffer_cache.py tests/test05_curves_voxelize.py > "$OUT/tests.log" 2>&1
    echo "pytest exit $?"; tail -25 "$OUT/tests.log"; DONE="$DONE tests"
fi
if want mesh; then
    step mesh table
    lim 80 python3 benchmarks/bench_voxelize_mesh.py --no-peers --rounds 3 \
        --scenes helmet helmet_no_map potted_plant potted_plant_no_map bunny dragon --resolutions 256 512 \
        --json "$OUT/voxelize_mesh.json"; DONE="$DONE mesh"
fi
if want upload; then
    step upload wait
    lim 40 python3 benchmarks/bench_upload_wait.py --rounds 3 --json "$OUT/upload_wait.json"; DONE="$DONE upload"
fi
if want fabric; then
    step fabric
    lim 60 python3 benchmarks/bench_voxelize_fabric.py --scenes flat --res 32 64 --json "$OUT/voxelize_fabric.json"
    DONE="$DONE fabric"
fi
finish "done" 0
