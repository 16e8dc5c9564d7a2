// Test-only stand-in for CUB's <cub/device/device_radix_sort.cuh> (the CUDA emulation,
// ../../../README.md): a host DeviceRadixSort::SortPairs with CUB's signature and result, for
// ops/csrc/cuda/rasterize_bev_gaussians_device_algorithms.cuh. The emulation build puts
// tests/ops/cuda_emulation/include first on its include path.
#pragma once

#include <cuda_runtime.h>

#include <cstddef>
#include <cstdint>
#include <cstring>
#include <type_traits>

namespace cub {

struct DeviceRadixSort {
  // LSD radix sort with 8-bit digits over bits [begin_bit, end_bit), each pass a stable
  // counting sort: the result is the stable sort by those bits that CUB's SortPairs produces
  // (CUB also keeps the full keys and ignores the other bits). The temporary storage holds the
  // ping-pong copies of keys and values, as CUB's does; too small a buffer is an error.
  template <typename Key, typename Value>
  static cudaError_t SortPairs(void* temp, std::size_t& temp_bytes, const Key* keys_in,
                               Key* keys_out, const Value* values_in, Value* values_out, int n,
                               int begin_bit, int end_bit, cudaStream_t) {
    static_assert(std::is_unsigned<Key>::value, "radix sort of unsigned keys only");
    const std::size_t count = n > 0 ? static_cast<std::size_t>(n) : 0;
    const std::size_t need = count * (sizeof(Key) + sizeof(Value));
    if (temp == nullptr) {
      temp_bytes = need > 0 ? need : 1;
      return cudaSuccess;
    }
    if (n < 0 || begin_bit < 0 || end_bit > static_cast<int>(8 * sizeof(Key)) ||
        begin_bit > end_bit || temp_bytes < need) {
      return cudaErrorInvalidValue;
    }
    std::memmove(keys_out, keys_in, count * sizeof(Key));
    std::memmove(values_out, values_in, count * sizeof(Value));
    Key* tk = static_cast<Key*>(temp);
    Value* tv = reinterpret_cast<Value*>(static_cast<char*>(temp) + count * sizeof(Key));
    Key* src_k = keys_out;
    Value* src_v = values_out;
    Key* dst_k = tk;
    Value* dst_v = tv;
    for (int bit = begin_bit; bit < end_bit; bit += 8) {
      const int width = end_bit - bit < 8 ? end_bit - bit : 8;
      const Key digit_mask = static_cast<Key>((Key(1) << width) - 1);
      std::size_t offset[257] = {};
      for (std::size_t i = 0; i < count; ++i) ++offset[((src_k[i] >> bit) & digit_mask) + 1];
      for (int d = 0; d < 256; ++d) offset[d + 1] += offset[d];
      for (std::size_t i = 0; i < count; ++i) {
        const std::size_t pos = offset[(src_k[i] >> bit) & digit_mask]++;
        dst_k[pos] = src_k[i];
        dst_v[pos] = src_v[i];
      }
      Key* k = src_k; src_k = dst_k; dst_k = k;
      Value* v = src_v; src_v = dst_v; dst_v = v;
    }
    if (src_k != keys_out) {
      std::memcpy(keys_out, src_k, count * sizeof(Key));
      std::memcpy(values_out, src_v, count * sizeof(Value));
    }
    return cudaSuccess;
  }
};

}  // namespace cub
