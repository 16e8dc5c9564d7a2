#!/usr/bin/env bash
# The GPU check, for a machine with a GPU, torch and nvcc (no network needed): builds ops/_C*.so
# with the CUDA kernels in place, runs the op tests (CPU against CUDA, gradcheck on CUDA), the
# direct CUDA-vs-CPU comparison of tools/misc/cuda_check.py, the op benchmark when
# tools/analysis_tools/benchmark_rasterize.py exists, and, when mmcv / mmdet / mmdet3d import,
# the model benchmark (tools/analysis_tools/benchmark.py: GaussianLSS vs the LSS baseline, random
# inputs with the nuScenes cameras, on CUDA). Without them the model step is skipped with a line in
# summary.txt; the op steps need only torch.
#
#   bash tools/cuda_check.sh [OUT_DIR]     (default: $OUT if set, else work_dirs/cuda_check)
#
# Writes into OUT_DIR: env.txt, build.log, pytest.log, compare.txt, time.txt, benchmark.txt
# (the op and model benchmark logs), benchmark.md (their tables), summary.txt (8 files, what
# the device tool brings back at most). Exits non-zero when a step fails (the later steps
# still run). Environment: PYTHON (default python3), TORCH_CUDA_ARCH_LIST (default: the local
# GPU's), MAX_JOBS, MODEL_CONFIGS (the two configs compared; default the 224x480 vehicle
# GaussianLSS and LSS configs), MODEL_BATCH (default 1), MODEL_ITERS (default 30).
set -uo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
OUT_DIR="${1:-${OUT:-$ROOT/work_dirs/cuda_check}}"
PY="${PYTHON:-python3}"
mkdir -p "$OUT_DIR"
cd "$ROOT"
export PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
status=0
summary() { echo "$*" | tee -a "$OUT_DIR/summary.txt"; }
: >"$OUT_DIR/summary.txt"

step() {  # name log command...: runs command, output to the console and to log
  local name="$1" log="$2"
  shift 2
  local t0=$SECONDS
  "$@" 2>&1 | tee "$OUT_DIR/$log"
  local rc=${PIPESTATUS[0]}
  summary "$name: $([[ $rc == 0 ]] && echo ok || echo "FAILED (rc=$rc)") in $((SECONDS - t0)) s, log $log"
  [[ $rc == 0 ]] || status=1
  return "$rc"
}

step env env.txt "$PY" tools/misc/cuda_check.py env || exit 1
if [[ -z "${TORCH_CUDA_ARCH_LIST:-}" ]]; then
  TORCH_CUDA_ARCH_LIST="$("$PY" -c 'import torch; print("%d.%d" % torch.cuda.get_device_capability())')"
  export TORCH_CUDA_ARCH_LIST
fi
export MAX_JOBS="${MAX_JOBS:-$(nproc)}"
summary "TORCH_CUDA_ARCH_LIST=$TORCH_CUDA_ARCH_LIST MAX_JOBS=$MAX_JOBS"

rm -f ops/_C*.so
step build build.log env FORCE_CUDA=1 "$PY" setup.py build_ext --inplace || {
  summary "build failed: nothing else to check"
  exit 1
}
step pytest pytest.log "$PY" -m pytest tests/ops -q -rfEs -p no:cacheprovider
step compare compare.txt "$PY" tools/misc/cuda_check.py compare
step time time.txt "$PY" tools/misc/cuda_check.py time
if [[ -f tools/analysis_tools/benchmark_rasterize.py ]]; then
  step benchmark benchmark.txt "$PY" tools/analysis_tools/benchmark_rasterize.py --device cuda \
    --out "$OUT_DIR/benchmark.md"
else
  summary "benchmark: tools/analysis_tools/benchmark_rasterize.py not present, skipped"
fi
# the model benchmark needs the mmdet3d stack; the GPU machines may have torch alone
if deps_err="$("$PY" -c 'import mmcv, mmdet, mmdet3d' 2>&1)"; then
  read -r -a MODEL_CFGS <<<"${MODEL_CONFIGS:-configs/gaussianlss/gaussianlss_effb4_224x480_vehicle.py configs/gaussianlss/lss_effb4_224x480_vehicle.py}"
  compare=()
  [[ ${#MODEL_CFGS[@]} -ge 2 ]] && compare=(--compare "${MODEL_CFGS[1]}")
  model_md="$(mktemp)"
  t0=$SECONDS
  "$PY" tools/analysis_tools/benchmark.py "${MODEL_CFGS[0]}" "${compare[@]}" --device cuda --inputs random \
    --batch-size "${MODEL_BATCH:-1}" --iters "${MODEL_ITERS:-30}" --warmup 10 \
    --out-md "$model_md" 2>&1 | tee -a "$OUT_DIR/benchmark.txt"
  rc=${PIPESTATUS[0]}
  { echo; echo "## Model benchmark (tools/analysis_tools/benchmark.py)"; echo; cat "$model_md"; } \
    >>"$OUT_DIR/benchmark.md"
  rm -f "$model_md"
  summary "model benchmark: $([[ $rc == 0 ]] && echo ok || echo "FAILED (rc=$rc)") in $((SECONDS - t0)) s, log benchmark.txt, tables benchmark.md"
  [[ $rc == 0 ]] || status=1
else
  summary "model benchmark: skipped, mmcv/mmdet/mmdet3d not importable here ($(echo "$deps_err" | tail -n 1))"
fi
summary "cuda_check: $([[ $status == 0 ]] && echo 'all steps passed' || echo 'SOME STEPS FAILED')"
exit $status
