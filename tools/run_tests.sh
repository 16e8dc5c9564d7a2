#!/usr/bin/env bash
# The test suite, from a fresh clone or an existing checkout:
#   bash tools/run_tests.sh [pytest arguments]
# 1. bootstraps .venv (tools/bootstrap.sh; seconds when nothing changed),
# 2. compiles the CUDA kernels of ops/ with nvcc from PyPI, which needs no GPU
#    (tools/misc/compile_cuda_kernels.sh; GLSS_SKIP_CUDA_COMPILE=1 skips it for quick local runs),
# 3. runs pytest on tests/ (CUDA tests skip without a GPU), one worker per core (at most 4).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${GLSS_VENV:-$ROOT/.venv}"

bash "$ROOT/tools/bootstrap.sh"
if [[ "${GLSS_SKIP_CUDA_COMPILE:-0}" != 1 ]]; then
  bash "$ROOT/tools/misc/compile_cuda_kernels.sh"
fi

cd "$ROOT"
export PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}"

# One pytest worker per core (pytest-xdist; at most 4: each holds the stack and its own tiny
# synthetic set in memory), each on one torch thread, so that two workers on two cores do not
# run four threads. GLSS_TEST_WORKERS=1 runs in one process; a -n of your own, -p no:xdist or
# --collect-only is left as you wrote it.
workers="${GLSS_TEST_WORKERS:-$(n=$(nproc 2>/dev/null || echo 1); echo $(( n < 4 ? n : 4 )))}"
xdist=()
if [[ "$workers" -gt 1 && ! " $* " =~ \ (-n|--numprocesses|--collect-only|--co|no:xdist)[\ =0-9] ]]; then
  xdist=(-n "$workers" --dist worksteal)
  export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
fi
set +e
"$VENV/bin/python" -m pytest "${xdist[@]}" "$@"
rc=$?
set -e
if [[ $rc == 5 ]]; then
  # pytest exits 5 when the arguments selected no test (e.g. a -k filter that matches
  # nothing); that is not a failure of the code, so say so and succeed.
  echo "[run_tests] pytest collected no tests for the arguments: $*" >&2
  exit 0
fi
exit $rc
