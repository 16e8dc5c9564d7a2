#!/usr/bin/env bash
# The test suite, from a fresh clone or an existing checkout:
#   bash tools/run_tests.sh [pytest arguments]
# 1. bootstraps .venv (tools/bootstrap.sh; seconds when nothing changed),
# 2. compiles the CUDA kernels of ops/ with nvcc from PyPI, which needs no GPU
#    (tools/misc/compile_cuda_kernels.sh; GLSS_SKIP_CUDA_COMPILE=1 skips it for quick local runs),
# 3. runs pytest on tests/ (CUDA tests skip without a GPU).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${GLSS_VENV:-$ROOT/.venv}"

bash "$ROOT/tools/bootstrap.sh"
if [[ "${GLSS_SKIP_CUDA_COMPILE:-0}" != 1 ]]; then
  bash "$ROOT/tools/misc/compile_cuda_kernels.sh"
fi

cd "$ROOT"
export PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}"
set +e
"$VENV/bin/python" -m pytest "$@"
rc=$?
set -e
if [[ $rc == 5 ]]; then
  # pytest exits 5 when the arguments selected no test (e.g. a -k filter that matches
  # nothing); that is not a failure of the code, so say so and succeed.
  echo "[run_tests] pytest collected no tests for the arguments: $*" >&2
  exit 0
fi
exit $rc
