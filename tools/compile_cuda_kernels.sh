#!/usr/bin/env bash
# Compile check of the CUDA kernels (ops/csrc/cuda/*.cu) on a machine with no GPU and no
# system CUDA toolkit: CI runs this script directly.
#
# It installs nvcc 13 from PyPI into a git-ignored folder of the repo (default .cache/nvcc,
# reused on later runs), then runs `nvcc -c` on every .cu file for each architecture in
# CUDA_CHECK_ARCHS (default "70 80 90") with warnings turned into errors. The kernels include
# no torch/ATen header, so no CUDA build of torch is needed. Exits non-zero, naming the file
# and the architecture, on the first failure.
#
# Environment:
#   NVCC_PREFIX       install folder (default <repo>/.cache/nvcc)
#   CUDA_CHECK_ARCHS  space-separated SM numbers (default "70 80 90")
#   CUDA_PIP_VERSION  version spec of the nvidia-* wheels (default "==13.0.*")
#   NVCC_EXTRA_FLAGS  more nvcc flags (e.g. "-Xptxas -v" for register / spill counts)
#   PYTHON            python with pip for the install (default <repo>/.venv/bin/python, else python3)
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PREFIX="${NVCC_PREFIX:-$ROOT/.cache/nvcc}"
ARCHS="${CUDA_CHECK_ARCHS:-70 80 90}"
EXTRA_FLAGS="${NVCC_EXTRA_FLAGS:-}"
VERSION="${CUDA_PIP_VERSION:-==13.0.*}"
PACKAGES=(nvidia-cuda-nvcc nvidia-cuda-runtime nvidia-cuda-crt nvidia-nvvm nvidia-cuda-cccl)

die() { echo "compile_cuda_kernels: ERROR: $*" >&2; exit 1; }

find_nvcc() { find "$PREFIX" -type f -path '*/bin/nvcc' 2>/dev/null | head -n 1; }

NVCC="$(find_nvcc)"
if [[ -z "$NVCC" || ! -f "$PREFIX/.complete" ]]; then
  if [[ -n "${PYTHON:-}" ]]; then
    py="$PYTHON"
  elif [[ -x "$ROOT/.venv/bin/python" ]]; then
    py="$ROOT/.venv/bin/python"
  else
    py="$(command -v python3 || true)"
  fi
  [[ -n "$py" ]] || die "no python found to install nvcc (set PYTHON)"
  specs=()
  for p in "${PACKAGES[@]}"; do specs+=("$p$VERSION"); done
  echo "compile_cuda_kernels: installing ${specs[*]} into $PREFIX"
  rm -rf "$PREFIX"
  mkdir -p "$PREFIX"
  # uv (beside the venv's python) is much faster than pip; both only write into $PREFIX.
  uv="$(dirname "$py")/uv"
  if [[ -x "$uv" ]]; then
    "$uv" pip install --quiet --python "$py" --target "$PREFIX" "${specs[@]}" \
      || die "installing the nvcc wheels with uv failed"
  else
    "$py" -m pip install --quiet --no-deps --target "$PREFIX" "${specs[@]}" \
      || die "installing the nvcc wheels with pip failed"
  fi
  NVCC="$(find_nvcc)"
  [[ -n "$NVCC" ]] || die "no bin/nvcc found under $PREFIX after the install"
  touch "$PREFIX/.complete"
fi

# The wheels unpack into one toolkit root (nvidia/cu13) whose bin/nvcc.profile already points
# at nvvm (cicc, libdevice), include/ and include/cccl; the executables may lose their mode
# bits in some pip versions.
CUDA_ROOT="$(dirname "$(dirname "$NVCC")")"
chmod +x "$CUDA_ROOT"/bin/* "$CUDA_ROOT"/nvvm/bin/* 2>/dev/null || true
[[ -x "$CUDA_ROOT/nvvm/bin/cicc" ]] || die "cicc (package nvidia-nvvm) not found under $CUDA_ROOT/nvvm"
export PATH="$CUDA_ROOT/bin:$PATH"

echo "compile_cuda_kernels: $("$NVCC" --version | tail -n 2 | head -n 1)"
shopt -s nullglob
SOURCES=("$ROOT"/ops/csrc/cuda/*.cu)
[[ ${#SOURCES[@]} -gt 0 ]] || die "no .cu files under ops/csrc/cuda"
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT

failed=()
for arch in $ARCHS; do
  for src in "${SOURCES[@]}"; do
    rel="${src#"$ROOT"/}"
    obj="$TMP/$(basename "$src" .cu).sm_$arch.o"
    # The flags of setup.py's nvcc step (-O3 --use_fast_math, C++17) plus strictness:
    # every nvcc / cudafe / ptxas warning and every host-compiler warning is an error.
    if ! "$NVCC" -c "$src" -o "$obj" -std=c++17 -O3 --use_fast_math \
        -gencode "arch=compute_$arch,code=sm_$arch" -I"$ROOT/ops/csrc" \
        -Werror all-warnings -Xcompiler -Wall,-Wextra,-Werror \
        $EXTRA_FLAGS; then
      echo "compile_cuda_kernels: FAILED: $rel for sm_$arch" >&2
      failed+=("$rel (sm_$arch)")
      continue
    fi
    echo "compile_cuda_kernels: ok  $rel  sm_$arch  ($(stat -c %s "$obj") bytes)"
  done
done
[[ ${#failed[@]} -eq 0 ]] || die "CUDA kernels do not compile: ${failed[*]} (nvcc output above)"
echo "compile_cuda_kernels: all ${#SOURCES[@]} CUDA sources compile for sm_${ARCHS// /, sm_}"
