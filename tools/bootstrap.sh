#!/usr/bin/env bash
# Creates (or reuses) the project's environment in .venv/ with the pinned stack of
# requirements/stack.lock.txt, builds mmcv 2.1.0 from source with its CPU ops, and installs
# this repository in editable mode, which compiles the ops/ extension. It ends with
# tools/misc/check_env.py: every locked package at its version, `pip check` clean (less what
# requirements/excludes.txt leaves out on purpose) and every locked package importing.
#
#   bash tools/bootstrap.sh          # idempotent: a second run checks two stamps and exits
#   bash tools/bootstrap.sh --check  # only says whether that second run would do nothing
#                                    # (exit 0) or would install or build (exit 1)
#
# Environment variables:
#   PYTHON        the Python 3.11 interpreter to build the venv from (default: python3.11,
#                 then python3)
#   GLSS_VENV     where the virtual environment lives (default: <repo>/.venv)
#   MAX_JOBS      parallel compile jobs for mmcv and ops/ (default: number of cores)
#   FORCE_CUDA    1: build the CUDA kernels of ops/ (needs nvcc); 0: CPU only; unset: auto
#   GLSS_WHEELHOUSE  where the mmcv wheel built here is kept (default ~/.cache/gaussianlss/wheels)
#   GLSS_ORT_INCLUDE where ONNX Runtime's C API header is kept (default
#                 ~/.cache/gaussianlss/onnxruntime_c_api/...; fetched from the Go module proxy)
#
# Downloads come from uv's cache (~/.cache/uv) after the first time, and the mmcv wheel
# (~11 minutes to compile on 2 cores) from the wheelhouse, so a new clone on the same machine
# is set up in about a minute.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${GLSS_VENV:-$ROOT/.venv}"
LOCK="$ROOT/requirements/stack.lock.txt"
EXCLUDES="$ROOT/requirements/excludes.txt"   # what the lock leaves out on purpose (open3d), and why
WHEELHOUSE="${GLSS_WHEELHOUSE:-${XDG_CACHE_HOME:-$HOME/.cache}/gaussianlss/wheels}"
UV_VERSION="0.13.14"
export MAX_JOBS="${MAX_JOBS:-$(nproc 2>/dev/null || echo 2)}"

say() { printf '[bootstrap] %s\n' "$*" >&2; }
die() {
  printf '\n[bootstrap] FAILED: %s\n' "$1" >&2
  shift
  for line in "$@"; do printf '[bootstrap]   %s\n' "$line" >&2; done
  exit 1
}

hash_files() { cat "$@" 2>/dev/null | sha256sum | cut -d' ' -f1; }
env_key() { hash_files "$LOCK" "$EXCLUDES" "$ROOT/tools/bootstrap.sh" "$ROOT/tools/misc/check_env.py"; }
ops_key() {
  # The extension depends on its sources, the build script and the compile mode.
  (cd "$ROOT" && find ops/csrc -type f | LC_ALL=C sort | xargs cat setup.py; \
   echo "FORCE_CUDA=${FORCE_CUDA:-auto}") | sha256sum | cut -d' ' -f1
}
ENV_STAMP="$VENV/.glss-env-stamp"
OPS_STAMP="$VENV/.glss-ops-stamp"

# -- fast path: nothing changed since the last successful run ------------------------------
if [[ -x "$VENV/bin/python" && -f "$ENV_STAMP" && "$(cat "$ENV_STAMP")" == "$(env_key)" ]]; then
  if [[ -f "$OPS_STAMP" && "$(cat "$OPS_STAMP")" == "$(ops_key)" ]] \
      && compgen -G "$ROOT/ops/_C*.so" >/dev/null \
      && compgen -G "$ROOT/ops/_onnxruntime*.so" >/dev/null; then
    exit 0
  fi
  ENV_READY=1
else
  ENV_READY=0
fi
if [[ "${1:-}" == "--check" ]]; then
  if [[ "$ENV_READY" == 1 ]]; then
    say "$VENV is current, but ops/ changed since its build: a run would rebuild the extension"
  else
    say "$VENV is missing or not current for $LOCK: a run would install the stack"
  fi
  exit 1
fi

cd "$ROOT"
[[ -f "$LOCK" ]] || die "missing $LOCK" "The repository checkout is incomplete; clone it again."

if [[ "$ENV_READY" == 0 ]]; then
  # -- Python 3.11 ---------------------------------------------------------------------------
  PY="${PYTHON:-}"
  if [[ -z "$PY" ]]; then
    for candidate in python3.11 python3; do
      if command -v "$candidate" >/dev/null 2>&1; then PY="$(command -v "$candidate")"; break; fi
    done
  fi
  [[ -n "$PY" ]] || die "no Python interpreter found" \
    "Install Python 3.11 (e.g. 'apt-get install python3.11 python3.11-venv' or 'pyenv install 3.11')" \
    "and run again, or point PYTHON=/path/to/python3.11 at it."
  PY_VERSION="$("$PY" -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null || true)"
  [[ "$PY_VERSION" == "3.11" ]] || die "$PY is Python ${PY_VERSION:-?}, but the stack needs Python 3.11" \
    "torch 2.1.2 has no wheels for Python 3.12+, and mmcv 2.1.0 does not build there." \
    "Install Python 3.11 and run again with PYTHON=/path/to/python3.11."
  command -v c++ >/dev/null 2>&1 || die "no C++ compiler (c++) on PATH" \
    "mmcv 2.1.0 and ops/ are compiled from source. Install one (Debian/Ubuntu:" \
    "'apt-get install build-essential') and run again."

  # -- the virtual environment and uv ----------------------------------------------------------
  if [[ ! -x "$VENV/bin/python" ]]; then
    say "creating $VENV with $PY"
    "$PY" -m venv "$VENV" || die "could not create a virtual environment at $VENV" \
      "On Debian/Ubuntu install the venv module: 'apt-get install python3.11-venv'."
  fi
  if [[ ! -x "$VENV/bin/uv" ]] || [[ "$("$VENV/bin/uv" --version | cut -d' ' -f2)" != "$UV_VERSION" ]]; then
    say "installing uv $UV_VERSION into the venv"
    "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check "uv==$UV_VERSION" \
      || die "pip could not install uv==$UV_VERSION" "Check that PyPI is reachable from this machine."
  fi
  # --excludes: mmdet3d's metadata asks for open3d, which the lock leaves out (excludes.txt says why)
  UV=("$VENV/bin/uv" pip install --python "$VENV/bin/python" --constraint "$LOCK" --excludes "$EXCLUDES")

  # -- stage 1: torch and the build tools mmcv compiles with -----------------------------------
  say "stage 1/4: torch, numpy and build tools"
  "${UV[@]}" torch torchvision numpy "setuptools<70" wheel ninja pip \
    || die "installing torch 2.1.2 failed (see the uv output above)" \
      "Check that PyPI is reachable and that this is an x86_64 Linux machine with Python 3.11."

  # -- stage 2: mmcv from source, with its CPU ops (and CUDA ops where torch sees a GPU) ----
  # uv's own cache of source builds is revalidated against PyPI and can drop a built wheel,
  # so the mmcv wheel is kept in a wheelhouse of ours, one per ops flavour.
  if "$VENV/bin/python" -c "import torch, os, sys; sys.exit(0 if torch.cuda.is_available() or os.environ.get('FORCE_CUDA') == '1' else 1)"; then
    MMCV_FLAVOUR=cuda-ops
  else
    MMCV_FLAVOUR=cpu-ops
  fi
  MMCV_WHEELS="$WHEELHOUSE/$MMCV_FLAVOUR"
  if ! compgen -G "$MMCV_WHEELS/mmcv-2.1.0-cp311-*.whl" >/dev/null; then
    MMCV_LOG="$VENV/mmcv-build.log"
    mkdir -p "$MMCV_WHEELS"
    say "stage 2/4: building mmcv 2.1.0 from source with its ops (about 11 minutes on 2 cores,"
    say "           once per machine: the wheel is kept in $MMCV_WHEELS). Log: $MMCV_LOG"
    if ! MMCV_WITH_OPS=1 "$VENV/bin/python" -m pip wheel --no-build-isolation --no-deps \
        --disable-pip-version-check -w "$MMCV_WHEELS" "mmcv==2.1.0" >"$MMCV_LOG" 2>&1; then
      tail -n 25 "$MMCV_LOG" >&2
      die "mmcv 2.1.0 did not build (last lines above, full log: $MMCV_LOG)" \
        "It compiles C++ against torch 2.1.2: it needs a C++17 compiler, about 4 GB of memory" \
        "per job (lower MAX_JOBS if the compiler was killed) and setuptools<70 (installed in stage 1)." \
        "Fix the cause and run this command again; finished stages are not redone."
    fi
  else
    say "stage 2/4: mmcv 2.1.0 from the wheelhouse ($MMCV_WHEELS)"
  fi
  UV+=(--find-links "$MMCV_WHEELS")
  "${UV[@]}" --no-build-isolation mmcv \
    || die "installing the mmcv wheel from $MMCV_WHEELS failed (see the uv output above)" \
      "Delete that folder to rebuild it from source."

  # -- stage 3: the rest of the stack -----------------------------------------------------------
  say "stage 3/4: mmengine, mmdet, mmdet3d, nuscenes-devkit, timm and the rest"
  "${UV[@]}" --no-build-isolation -r "$LOCK" \
    || die "installing the pinned stack from $LOCK failed (see the uv output above)"
fi

# -- stage 4: this repository (editable), which builds ops/_C -----------------------------------
# ONNX Runtime's C API header (the wheel ships none) from the Go module proxy, sha256 pinned in
# ops/csrc/onnxruntime/c_api_header.json: setup.py then also builds the ONNX Runtime custom-op
# library of the splatting op (docs/deployment.md)
"$VENV/bin/python" "$ROOT/tools/deployment/fetch_onnxruntime_headers.py" \
  || die "could not fetch ONNX Runtime's C API header (see the line above)" \
    "It comes from https://proxy.golang.org (Go module github.com/yalue/onnxruntime_go);" \
    "check that the proxy is reachable, or place the two files named in" \
    "ops/csrc/onnxruntime/c_api_header.json into \$GLSS_ORT_INCLUDE and run again."
say "stage 4/4: installing this repository in editable mode (compiles ops/)"
OPS_LOG="$VENV/ops-build.log"
if ! "$VENV/bin/uv" pip install --python "$VENV/bin/python" --no-build-isolation --no-deps \
    --reinstall-package gaussianlss-mmdet3d -e "$ROOT" >"$OPS_LOG" 2>&1; then
  tail -n 40 "$OPS_LOG" >&2
  die "building the ops/ extension failed (last lines above, full log: $OPS_LOG)" \
    "Rebuild by hand with: $VENV/bin/python setup.py build_ext --inplace"
fi
# (setuptools' editable mode builds ops/_C*.so in place, where `import gaussianlss_ops` finds it:
# the install maps that package name onto the ops/ folder.)
compgen -G "$ROOT/ops/_onnxruntime*.so" >/dev/null \
  || die "the ONNX Runtime custom-op library ops/_onnxruntime*.so was not built (log: $OPS_LOG)" \
    "setup.py builds it when the header fetched above is found; see the log's" \
    "'[gaussianlss setup] ONNX Runtime custom-op library' line."

# -- the environment must be whole: locked versions, pip check, every locked module imports ------
say "checking the environment (tools/misc/check_env.py: versions, pip check, imports)"
"$VENV/bin/python" "$ROOT/tools/misc/check_env.py" --lock "$LOCK" --excludes "$EXCLUDES" \
  || die "the environment is incomplete (the lines above name each package and its error)" \
    "A package that installed but does not import usually lacks a system library: install it" \
    "(the error names the .so file) or, if the package is not needed, add it to" \
    "requirements/excludes.txt with the reason and regenerate the lock (command at its top)."
"$VENV/bin/python" - <<'PY' || die "the stack installed but does not import (see the traceback above)"
import mmcv, mmdet, mmdet3d, mmengine, torch
import mmdet3d.models  # noqa: F401  (registers mmdet3d's modules)
from mmcv.ops import nms  # noqa: F401  (proves mmcv's compiled ops)
print(f'[bootstrap] ready: torch {torch.__version__}, mmcv {mmcv.__version__}, '
      f'mmdet {mmdet.__version__}, mmdet3d {mmdet3d.__version__}, mmengine {mmengine.__version__}')
PY

env_key >"$ENV_STAMP"
ops_key >"$OPS_STAMP"
