#!/usr/bin/env bash
# Compile check of the CUDA kernels (ops/csrc/cuda/*.cu) on a machine with no GPU and no
# system CUDA toolkit: CI runs this script directly.
#
# It installs nvcc 13 from PyPI into a git-ignored folder of the repo (default .cache/nvcc,
# reused on later runs), then runs `nvcc -c` on every .cu file for each architecture in
# CUDA_CHECK_ARCHS (default "75 80 90") with the flags setup.py and torch use and warnings
# turned into errors. The kernels include no torch/ATen header, so no CUDA build of torch is
# needed. Finally the torch binding gets a `g++ -fsyntax-only` check against torch's headers
# (with a CUDA build of torch, as pinned: compiled, linked with the kernels and loaded, which
# checks the registration), skipped when torch is not importable. Then the TensorRT plugin
# (ops/csrc/tensorrt/): TensorRT's headers are fetched from crates.io
# (tools/deployment/fetch_tensorrt_headers.py), the plugin is compiled against them and the CUDA
# headers with warnings as errors, linked with the sm_<first arch> kernel objects into its
# library (tools/deployment/build_tensorrt_plugin.sh, -Wl,--no-undefined) and loaded, and its
# entry point must hand out the one creator. A run whose inputs equal those of the last
# successful one returns at once. Exits non-zero, naming each file and architecture that
# failed.
#
# Environment:
#   NVCC_PREFIX       install folder (default <repo>/.cache/nvcc)
#   CUDA_CHECK_ARCHS  space-separated SM numbers (default "75 80 90"; nvcc 13 dropped sm_70)
#   CUDA_PIP_VERSION  version spec of the nvidia-* wheels (default "==13.0.*")
#   NVCC_EXTRA_FLAGS  more nvcc flags (e.g. "-Xptxas -v" for register / spill counts)
#   PYTHON            python with pip (and torch, for the binding check); default
#                     <repo>/.venv/bin/python, else python3
#   SKIP_BINDING_CHECK=1  skip the binding check
#   FORCE_RECOMPILE=1     check even when nothing changed since the last successful run
#   COMPILE_JOBS      parallel nvcc jobs (default: nproc)
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
PREFIX="${NVCC_PREFIX:-$ROOT/.cache/nvcc}"
ARCHS="${CUDA_CHECK_ARCHS:-75 80 90}"
EXTRA_FLAGS="${NVCC_EXTRA_FLAGS:-}"
VERSION="${CUDA_PIP_VERSION:-==13.0.*}"
PACKAGES=(nvidia-cuda-nvcc nvidia-cuda-runtime nvidia-cuda-crt nvidia-nvvm nvidia-cuda-cccl)

die() { echo "compile_cuda_kernels: ERROR: $*" >&2; exit 1; }

find_nvcc() { [[ -d "$PREFIX" ]] || return 0; find "$PREFIX" -type f -path '*/bin/nvcc' 2>/dev/null | head -n 1; }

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

NVCC_VERSION="$("$NVCC" --version | tail -n 2 | head -n 1)"
echo "compile_cuda_kernels: $NVCC_VERSION"
shopt -s nullglob
SOURCES=("$ROOT"/ops/csrc/cuda/*.cu)
[[ ${#SOURCES[@]} -gt 0 ]] || die "no .cu files under ops/csrc/cuda"
BINDING="$ROOT/ops/csrc/cuda/rasterize_bev_gaussians_binding.cpp"
SCHEMA="$ROOT/ops/csrc/rasterize_bev_gaussians.cpp"

# Nothing to do when the sources, this script and the settings are those of the last run that
# passed (FORCE_RECOMPILE=1 checks anyway).
STAMP="$PREFIX.stamp"
stamp="$(cat "$0" "$ROOT"/ops/csrc/cuda/*.* "$ROOT"/ops/csrc/*.h "$SCHEMA" \
  "$ROOT"/ops/csrc/tensorrt/* "$ROOT"/tools/deployment/build_tensorrt_plugin.sh 2>/dev/null | sha256sum |
  cut -d' ' -f1) $ARCHS $EXTRA_FLAGS ${SKIP_BINDING_CHECK:-0} $NVCC_VERSION"
if [[ "${FORCE_RECOMPILE:-0}" != 1 && -f "$STAMP" && "$(cat "$STAMP")" == "$stamp" ]]; then
  echo "compile_cuda_kernels: up to date (nothing changed since the last successful check)"
  exit 0
fi
rm -f "$STAMP"

TMP="$(mktemp -d)"
first_arch="${ARCHS%% *}"  # the kernel objects the binding and the plugin link with
trap 'rm -rf "$TMP"' EXIT

# What torch.utils.cpp_extension adds to every nvcc call (COMMON_NVCC_FLAGS, -fPIC).
TORCH_NVCC_FLAGS=(-D__CUDA_NO_HALF_OPERATORS__ -D__CUDA_NO_HALF_CONVERSIONS__
  -D__CUDA_NO_BFLOAT16_CONVERSIONS__ -D__CUDA_NO_HALF2_OPERATORS__ --expt-relaxed-constexpr
  -Xcompiler -fPIC)
JOBS="${COMPILE_JOBS:-$(nproc 2>/dev/null || echo 2)}"

compile_one() {  # src arch obj log
  # The flags of setup.py's nvcc step (-O3 --use_fast_math, C++17) plus strictness: every
  # nvcc / cudafe / ptxas warning and every host-compiler warning is an error.
  # shellcheck disable=SC2086
  "$NVCC" -c "$1" -o "$3" -std=c++17 -O3 --use_fast_math "${TORCH_NVCC_FLAGS[@]}" \
    -gencode "arch=compute_$2,code=sm_$2" -I"$ROOT/ops/csrc" \
    -Werror all-warnings -Xcompiler -Wall,-Wextra,-Werror $EXTRA_FLAGS >"$4" 2>&1
}

jobs_meta=()
running=0
for arch in $ARCHS; do
  for src in "${SOURCES[@]}"; do
    name="$(basename "$src" .cu).sm_$arch"
    compile_one "$src" "$arch" "$TMP/$name.o" "$TMP/$name.log" &
    jobs_meta+=("$!:$src:$arch:$name")
    running=$((running + 1))
    if [[ $running -ge $JOBS ]]; then wait -n || true; running=$((running - 1)); fi
  done
done

failed=()
for meta in "${jobs_meta[@]}"; do
  IFS=: read -r pid src arch name <<<"$meta"
  rel="${src#"$ROOT"/}"
  if wait "$pid" && [[ -f "$TMP/$name.o" ]]; then
    cat "$TMP/$name.log"
    echo "compile_cuda_kernels: ok  $rel  sm_$arch  ($(stat -c %s "$TMP/$name.o") bytes)"
  else
    cat "$TMP/$name.log" >&2
    echo "compile_cuda_kernels: FAILED: $rel for sm_$arch" >&2
    failed+=("$rel (sm_$arch)")
  fi
done

# The torch side. With a CUDA build of torch in the environment (the pinned wheel is one) the
# binding and the schema are compiled, linked with the sm_<first arch> kernel objects into a
# test library with --no-undefined, and loaded, which checks the link and that the CUDA
# kernels register against the schema. Otherwise the binding gets a syntax check only.
if [[ -f "$BINDING" && "${SKIP_BINDING_CHECK:-0}" != 1 ]]; then
  tpy="${PYTHON:-$ROOT/.venv/bin/python}"
  [[ -x "$tpy" ]] || tpy="$(command -v python3 || true)"
  if tinfo="$("$tpy" -c 'import os, torch, torch.utils.cpp_extension as c
print(torch.__version__); print(int(torch._C._GLIBCXX_USE_CXX11_ABI))
print(os.path.join(os.path.dirname(torch.__file__), "lib"))
print("\n".join(c.include_paths()))' 2>/dev/null)"; then
    mapfile -t tlines <<<"$tinfo"
    tver="${tlines[0]}"; tabi="${tlines[1]}"; tlib="${tlines[2]}"
    sys_inc=()
    for dir in "${tlines[@]:3}"; do sys_inc+=(-isystem "$dir"); done
    cxx=("${CXX:-g++}" -std=c++17 -Wall -Wextra -Werror -DWITH_CUDA
      "-D_GLIBCXX_USE_CXX11_ABI=$tabi" "${sys_inc[@]}" -isystem "$CUDA_ROOT/include"
      -I"$ROOT/ops/csrc")
    rel="${BINDING#"$ROOT"/}"
    if [[ -f "$tlib/libtorch_cuda.so" && -f "$tlib/libc10_cuda.so" && ${#failed[@]} -eq 0 ]]; then
      if "${cxx[@]}" -O0 -fPIC -c "$BINDING" -o "$TMP/binding.o" &&
         "${cxx[@]}" -O0 -fPIC -c "$SCHEMA" -o "$TMP/schema.o" &&
         "${CXX:-g++}" -shared -o "$TMP/libglss_cuda_check.so" "$TMP/binding.o" "$TMP/schema.o" \
           "$TMP"/*.sm_"$first_arch".o -L"$tlib" -lc10 -lc10_cuda -ltorch_cpu -ltorch_cuda -ltorch \
           -L"$CUDA_ROOT/lib" -l:libcudart_static.a -lpthread -ldl -lrt -Wl,--no-undefined &&
         "$tpy" -c 'import sys, torch
torch.ops.load_library(sys.argv[1])
for op in ("forward", "backward"):
    dump = torch._C._dispatch_dump(f"gaussian_lss::rasterize_bev_gaussians_{op}")
    assert "\nCUDA: registered" in dump, dump' "$TMP/libglss_cuda_check.so"; then
        echo "compile_cuda_kernels: ok  $rel  (compiled, linked with the kernels, loaded and" \
          "registered under CUDA with torch $tver)"
      else
        failed+=("$rel (compile / link / registration with torch $tver)")
      fi
    elif "${cxx[@]}" -fsyntax-only "$BINDING"; then
      echo "compile_cuda_kernels: ok  $rel  (syntax check against torch $tver headers)"
    else
      failed+=("$rel (syntax check)")
    fi
  else
    echo "compile_cuda_kernels: torch not importable with $tpy: binding check skipped"
  fi
fi

# The TensorRT plugin: compiled, linked with the kernels, loaded, its creator handed out.
if [[ ${#failed[@]} -eq 0 ]]; then
  ppy="${PYTHON:-$ROOT/.venv/bin/python}"
  [[ -x "$ppy" ]] || ppy="$(command -v python3)"
  TRT_LIB="$TMP/libgaussianlss_trt.so"
  if NVCC="$NVCC" STRICT=1 PATH="$(dirname "$ppy"):$PATH" \
     KERNEL_OBJECTS="$(echo "$TMP"/*.sm_"$first_arch".o)" \
     bash "$ROOT/tools/deployment/build_tensorrt_plugin.sh" "$TRT_LIB" &&
     "$ppy" -c 'import ctypes, sys
lib = ctypes.CDLL(sys.argv[1])
n = ctypes.c_int32(0)
lib.getCreators.restype = ctypes.c_void_p
assert lib.getCreators(ctypes.byref(n)) and n.value == 1, n.value
lib.setLoggerFinder(None)' "$TRT_LIB"; then
    echo "compile_cuda_kernels: ok  ops/csrc/tensorrt  (TensorRT plugin compiled, linked with" \
      "the sm_$first_arch kernels, loaded; one creator)"
  else
    failed+=("ops/csrc/tensorrt (TensorRT plugin: compile / link / load)")
  fi
fi

[[ ${#failed[@]} -eq 0 ]] || die "CUDA sources do not compile: ${failed[*]} (compiler output above)"
echo "$stamp" >"$STAMP"
echo "compile_cuda_kernels: all ${#SOURCES[@]} CUDA sources compile for sm_${ARCHS// /, sm_}"
