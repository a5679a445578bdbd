#!/usr/bin/env bash
# The GPU check of the training pipeline, in at most ~8 minutes on a CUDA machine.
#
#   bash benchmarks/device_check.sh OUT            # on a CUDA machine
#   bash benchmarks/device_check.sh --dry-run OUT  # anywhere, CPU, a few seconds (CI)
#
# Installs nothing: a GPU machine may reach no package registry. It needs only the
# python on PATH with torch, numpy and pytest (wheels carried along with the
# repository copy are put on PYTHONPATH first if .whl/ holds any). It runs
#   1. the CUDA tests (tests/models/test_cuda.py),
#   2. a bf16 throughput benchmark of both layers' training steps at the paper's
#      batch size (512), fast (auto precision) vs the fp32 reference,
#   3. a 5-minute U4-N80 upper-layer training run from the shipped model,
# and writes env.txt, tests.log, train_speed.jsonl, the run's curve and its
# checkpoint to OUT. The dry run does the same on the CPU with tiny sizes.
set -euo pipefail

dry=0
if [[ "${1:-}" == "--dry-run" ]]; then
    dry=1
    shift
fi
if [[ $# -ne 1 ]]; then
    echo "usage: bash benchmarks/device_check.sh [--dry-run] OUT" >&2
    exit 2
fi
out=$1
here=$(cd "$(dirname "$0")/.." && pwd)
cd "$here"
mkdir -p "$out"
py=${PYTHON:-python}
if ls .whl/*.whl >/dev/null 2>&1; then
    "$py" -m pip install -q --no-index --no-deps --no-compile --target /tmp/dldrl-site .whl/*.whl
    export PYTHONPATH=/tmp/dldrl-site${PYTHONPATH:+:$PYTHONPATH}
fi
export PYTHONUNBUFFERED=1

if [[ $dry == 1 ]]; then
    device=cpu
    speed_args=(--device cpu --tasks 10 --uavs 4 --batch 8 --steps 1)
    train_args=(--device cpu --minutes 0.02 --tasks 10 --batch 8 --epoch-size 16 --val 8)
else
    device=cuda
    "$py" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)" || {
        echo "device_check: no CUDA device here (use --dry-run on a CPU)" >&2
        exit 2
    }
    speed_args=(--device cuda --tasks 80 --uavs 4 --batch 512 --steps 5)
    train_args=(--device cuda --minutes 5 --tasks 80 --batch 512)
fi

echo "== environment"
"$py" - <<'PY' | tee "$out/env.txt"
import platform, torch
print("python", platform.python_version(), "torch", torch.__version__)
if torch.cuda.is_available():
    print("cuda", torch.version.cuda, torch.cuda.get_device_name(), "bf16", torch.cuda.is_bf16_supported())
else:
    print("cpu only,", torch.get_num_threads(), "threads")
PY

echo "== 1. CUDA tests"
# Collected and skipped without CUDA (the dry run); run on a GPU.
"$py" -m pytest -q -p no:cacheprovider tests/models/test_cuda.py 2>&1 | tee "$out/tests.log"

echo "== 2. training-step throughput on $device"
"$py" -m benchmarks.train_speed "${speed_args[@]}" | tee "$out/train_speed.jsonl"

echo "== 3. budgeted U4-N80 upper training on $device"
"$py" -m benchmarks.device_train "$out" "${train_args[@]}"
echo "device_check: done, results in $out"
