// Device-wide algorithms of the binning (an inclusive scan and a stable radix sort of key /
// value pairs), from CUB: the sort is stable and orders by key bits [begin_bit, end_bit)
// only, the scan is an exact integer prefix sum. The test suite's CUDA emulation provides
// host versions with CUB's signatures and results (tests/ops/cuda_emulation/include/cub/).
#pragma once

#include <cub/device/device_radix_sort.cuh>
#include <cub/device/device_scan.cuh>

#include <cstddef>
#include <cstdint>

namespace gaussian_lss {
namespace cuda {
namespace detail {
namespace device {

// out[i] = in[0] + ... + in[i].
inline cudaError_t inclusive_sum(void* temp, std::size_t& temp_bytes, const int64_t* in,
                                 int64_t* out, int n, cudaStream_t stream) {
  return ::cub::DeviceScan::InclusiveSum(temp, temp_bytes, in, out, n, stream);
}

// keys_out / values_out: the pairs sorted stably by bits [begin_bit, end_bit) of the key.
template <typename Key>
inline cudaError_t sort_pairs(void* temp, std::size_t& temp_bytes, const Key* keys_in,
                              Key* keys_out, const int32_t* values_in, int32_t* values_out, int n,
                              int begin_bit, int end_bit, cudaStream_t stream) {
  return ::cub::DeviceRadixSort::SortPairs(temp, temp_bytes, keys_in, keys_out, values_in,
                                          values_out, n, begin_bit, end_bit, stream);
}

}  // namespace device
}  // namespace detail
}  // namespace cuda
}  // namespace gaussian_lss
