// Host implementations of the two CUB algorithms the binning uses, with CUB's signatures and
// results (../rasterize_bev_gaussians_device_algorithms.cuh). Emulation build only.
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstring>
#include <type_traits>

#include "cuda_emulation.h"

namespace glss_emu {
namespace device {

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

}  // namespace device
}  // namespace glss_emu
