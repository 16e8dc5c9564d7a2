#!/usr/bin/env bash
# Builds the TensorRT plugin library of the splatting op (ops/csrc/tensorrt/, run by the CUDA
# kernels of ops/csrc/cuda/; no torch), for a machine with nvcc and TensorRT:
#
#   bash tools/deployment/build_tensorrt_plugin.sh [OUT.so]   (default build/libgaussianlss_trt.so)
#
# then load it into TensorRT before parsing the ONNX file:
#   trtexec --onnx=model.onnx --dynamicPlugins=build/libgaussianlss_trt.so ...
#   python: tensorrt.get_plugin_registry().load_library('build/libgaussianlss_trt.so')
#
# Environment:
#   TRT_INCLUDE    TensorRT's include/ folder (default: the headers that
#                  tools/deployment/fetch_tensorrt_headers.py fetched, fetched now if absent;
#                  with TensorRT installed from NVIDIA, point it at that include/)
#   NVCC           nvcc (default: nvcc on PATH, else the one tools/misc/compile_cuda_kernels.sh
#                  installed under .cache/nvcc)
#   CUDA_ARCHS     space-separated SM numbers (default "75 80 86 89 90")
#   KERNEL_OBJECTS the kernels as prebuilt objects instead of compiling ops/csrc/cuda/*.cu
#                  (space-separated; the compile check passes its own)
#   STRICT=1       warnings are errors (the compile check)
# The CUDA runtime is linked statically (the library needs only the driver, libcuda, at run
# time) and every symbol must resolve at link time (-Wl,--no-undefined).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
OUT="${1:-$ROOT/build/libgaussianlss_trt.so}"
ARCHS="${CUDA_ARCHS:-75 80 86 89 90}"
die() { echo "build_tensorrt_plugin: ERROR: $*" >&2; exit 1; }

nvcc_bin="${NVCC:-$(command -v nvcc || true)}"
if [[ -z "$nvcc_bin" && -d "$ROOT/.cache/nvcc" ]]; then
  nvcc_bin="$(find "$ROOT/.cache/nvcc" -type f -path '*/bin/nvcc' | head -n 1)"
fi
[[ -n "$nvcc_bin" ]] || die "no nvcc (set NVCC, or run tools/misc/compile_cuda_kernels.sh, which installs one)"
CUDA_ROOT="$(dirname "$(dirname "$nvcc_bin")")"
py="$ROOT/.venv/bin/python"
[[ -x "$py" ]] || py="$(command -v python3)"
if [[ -z "${TRT_INCLUDE:-}" ]]; then
  TRT_INCLUDE="$("$py" "$ROOT/tools/deployment/fetch_tensorrt_headers.py" --print-dir)" \
    || die "TensorRT's headers are missing (set TRT_INCLUDE to TensorRT's include/)"
fi
[[ -f "$TRT_INCLUDE/NvInferRuntime.h" ]] || die "no NvInferRuntime.h in TRT_INCLUDE=$TRT_INCLUDE"

warn=(-Wall -Wextra)
nvwarn=()
if [[ "${STRICT:-0}" == 1 ]]; then warn+=(-Werror); nvwarn=(-Werror all-warnings); fi
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT
mkdir -p "$(dirname "$OUT")"

objects=()
if [[ -n "${KERNEL_OBJECTS:-}" ]]; then
  read -r -a objects <<<"$KERNEL_OBJECTS"
else
  gencode=()
  for a in $ARCHS; do gencode+=(-gencode "arch=compute_$a,code=sm_$a"); done
  for src in "$ROOT"/ops/csrc/cuda/*.cu; do
    obj="$TMP/$(basename "$src" .cu).o"
    "$nvcc_bin" -c "$src" -o "$obj" -std=c++17 -O3 --use_fast_math --expt-relaxed-constexpr \
      "${gencode[@]}" -I"$ROOT/ops/csrc" "${nvwarn[@]}" -Xcompiler -fPIC,-fvisibility=hidden \
      || die "nvcc failed on ${src#"$ROOT"/}"
    objects+=("$obj")
  done
fi
for src in "$ROOT"/ops/csrc/tensorrt/*.cpp; do
  obj="$TMP/$(basename "$src" .cpp).o"
  "${CXX:-g++}" -std=c++17 -O2 -fPIC -fvisibility=hidden "${warn[@]}" -isystem "$TRT_INCLUDE" \
    -isystem "$CUDA_ROOT/include" -I"$ROOT/ops/csrc" -c "$src" -o "$obj" \
    || die "compiling ${src#"$ROOT"/} failed"
  objects+=("$obj")
done
"${CXX:-g++}" -shared -o "$OUT" "${objects[@]}" -L"$CUDA_ROOT/lib64" -L"$CUDA_ROOT/lib" \
  -l:libcudart_static.a -lpthread -ldl -lrt -Wl,--no-undefined \
  || die "linking $OUT failed"
echo "build_tensorrt_plugin: $OUT (TensorRT headers: $TRT_INCLUDE)"
