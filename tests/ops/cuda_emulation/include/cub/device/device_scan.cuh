// Test-only stand-in for CUB's <cub/device/device_scan.cuh> (the CUDA emulation,
// ../../../README.md): a host DeviceScan::InclusiveSum with CUB's signature and result, for
// ops/csrc/cuda/rasterize_bev_gaussians_device_algorithms.cuh. The emulation build puts
// tests/ops/cuda_emulation/include first on its include path.
#pragma once

#include <cuda_runtime.h>

#include <cstddef>

namespace cub {

struct DeviceScan {
  // Needs no temporary storage; asks for one byte so the caller's allocation path runs.
  template <typename V>
  static cudaError_t InclusiveSum(void* temp, std::size_t& temp_bytes, const V* in, V* out,
                                  int n, cudaStream_t) {
    if (temp == nullptr) {
      temp_bytes = 1;
      return cudaSuccess;
    }
    if (n < 0) return cudaErrorInvalidValue;
    V acc = V(0);
    for (int i = 0; i < n; ++i) {
      acc += in[i];
      out[i] = acc;
    }
    return cudaSuccess;
  }
};

}  // namespace cub
