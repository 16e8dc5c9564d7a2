// Binning of Gaussians into 16x16 pixel tiles (3DGS / gsplat style), shared by the forward and
// the backward: per-Gaussian preprocessing, a rank per Gaussian (for "alpha" its position in a
// stable sort on descending opacity; for "sum" its index, the CPU kernel's summation order),
// duplication into 64-bit (sample * tiles + tile, rank) keys, a CUB radix sort of those keys
// and the [start, end) range of every tile in the sorted list.
// CUDA runtime and CUB (behind rasterize_bev_gaussians_device_algorithms.cuh) only.
#include "rasterize_bev_gaussians_common.cuh"
#include "rasterize_bev_gaussians_device_algorithms.cuh"

namespace gaussian_lss {
namespace cuda {
namespace detail {
namespace {

constexpr int kThreads = 256;
// (Gaussian i, failed check) is encoded as kNumChecks * i + check.
constexpr unsigned long long kNumChecks = static_cast<unsigned long long>(BadValue::kNone);

// Unsigned key whose ascending order is descending opacity; -0 and +0 map to one key so they
// tie (the order is that of a stable sort on -o).
template <typename T>
struct OpacityKey;
template <>
struct OpacityKey<float> {
  using type = uint32_t;
  __device__ static uint32_t make(float o) {
    uint32_t u = o == 0.0f ? 0u : __float_as_uint(o);
    const uint32_t ascending = (u & 0x80000000u) ? ~u : (u | 0x80000000u);
    return ~ascending;
  }
};
template <>
struct OpacityKey<double> {
  using type = unsigned long long;
  __device__ static unsigned long long make(double o) {
    unsigned long long u =
        o == 0.0 ? 0ull : static_cast<unsigned long long>(__double_as_longlong(o));
    const unsigned long long ascending =
        (u & 0x8000000000000000ull) ? ~u : (u | 0x8000000000000000ull);
    return ~ascending;
  }
};

template <typename T>
__global__ void preprocess_kernel(int64_t n, const T* __restrict__ means,
                                  const T* __restrict__ covs, const T* __restrict__ opacities,
                                  const int64_t* __restrict__ batch_ids, int64_t batch_size,
                                  int height, int width, T* __restrict__ conic,
                                  T* __restrict__ radius, int4* __restrict__ tile_rect,
                                  int64_t* __restrict__ tiles_touched,
                                  typename OpacityKey<T>::type* __restrict__ opacity_keys,
                                  int32_t* __restrict__ order,
                                  unsigned long long* __restrict__ first_bad) {
  const int64_t i = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (i >= n) return;
  const T o = opacities[i];
  opacity_keys[i] = OpacityKey<T>::make(o);
  order[i] = static_cast<int32_t>(i);
  conic[3 * i + 0] = T(0);
  conic[3 * i + 1] = T(0);
  conic[3 * i + 2] = T(0);
  radius[i] = T(0);
  tile_rect[i] = make_int4(0, 0, -1, -1);
  tiles_touched[i] = 0;

  // The value contract (first_bad_value in ../rasterize_bev_gaussians_checks.h, same order):
  // the lowest (Gaussian, check) pair that fails, as 4 i + check, read back with the pair
  // count (the one synchronisation the binning has anyway). A bad Gaussian is not binned.
  const int64_t b = batch_ids[i];
  const T mx = means[2 * i + 0];
  const T my = means[2 * i + 1];
  const T sxx = covs[3 * i + 0], sxy = covs[3 * i + 1], syy = covs[3 * i + 2];
  BadValue bad = BadValue::kNone;
  if (b < 0 || b >= batch_size) {
    bad = BadValue::kBatchId;
  } else if (!(finite_(mx) && finite_(my))) {
    bad = BadValue::kMeans;
  } else if (!(finite_(sxx) && finite_(sxy) && finite_(syy))) {
    bad = BadValue::kCovs;
  } else if (!(finite_(o) && o >= T(0) && o <= T(1))) {
    bad = BadValue::kOpacities;
  }
  if (bad != BadValue::kNone) {
    atomicMin(first_bad, static_cast<unsigned long long>(i) * kNumChecks +
                             static_cast<unsigned long long>(bad));
    return;
  }
  Geometry<T> geo;
  if (!gaussian_geometry(mx, my, sxx, sxy, syy, o, &geo)) return;
  conic[3 * i + 0] = geo.conic_a;
  conic[3 * i + 1] = geo.conic_b;
  conic[3 * i + 2] = geo.conic_c;
  radius[i] = geo.radius;

  // Pixel columns c with |c + 0.5 - mx| <= r lie in [mx - r - 0.5, mx + r - 0.5]; floor / ceil
  // in double give a superset of the pixels the exact per-pixel test (in T) accepts, so the
  // tile rectangle is conservative. Clamping happens in double, before any int conversion,
  // so huge radii or far-away means cannot overflow.
  const double r = static_cast<double>(geo.radius);
  const double x_lo = floor(static_cast<double>(mx) - r - 0.5);
  const double x_hi = ceil(static_cast<double>(mx) + r - 0.5);
  const double y_lo = floor(static_cast<double>(my) - r - 0.5);
  const double y_hi = ceil(static_cast<double>(my) + r - 0.5);
  if (!(x_hi >= 0.0 && y_hi >= 0.0 && x_lo <= width - 1.0 && y_lo <= height - 1.0)) return;
  const int c0 = static_cast<int>(fmax(x_lo, 0.0));
  const int c1 = static_cast<int>(fmin(x_hi, width - 1.0));
  const int r0 = static_cast<int>(fmax(y_lo, 0.0));
  const int r1 = static_cast<int>(fmin(y_hi, height - 1.0));
  const int4 rect = make_int4(c0 / kTileSize, r0 / kTileSize, c1 / kTileSize, r1 / kTileSize);
  tile_rect[i] = rect;
  tiles_touched[i] =
      static_cast<int64_t>(rect.z - rect.x + 1) * static_cast<int64_t>(rect.w - rect.y + 1);
}

// rank[order[k]] = k: position of Gaussian order[k] in the (stable) descending-opacity order;
// without an order (nullptr), rank[i] = i.
__global__ void rank_kernel(int64_t n, const int32_t* __restrict__ sorted_order,
                            uint32_t* __restrict__ rank) {
  const int64_t k = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (k >= n) return;
  rank[sorted_order != nullptr ? sorted_order[k] : k] = static_cast<uint32_t>(k);
}

// One key per (Gaussian, touched tile): tile id (sample-major) in the high bits, the rank in
// the low `rank_bits` bits, so a sort by key groups by tile and orders by opacity within it.
__global__ void duplicate_kernel(int64_t n, const int64_t* __restrict__ batch_ids,
                                 const int4* __restrict__ tile_rect,
                                 const int64_t* __restrict__ offsets_inclusive,
                                 const int64_t* __restrict__ tiles_touched,
                                 const uint32_t* __restrict__ rank, int tiles_x,
                                 int64_t tiles_per_sample, int rank_bits,
                                 unsigned long long* __restrict__ keys,
                                 int32_t* __restrict__ values) {
  const int64_t i = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (i >= n) return;
  const int64_t count = tiles_touched[i];
  if (count == 0) return;
  int64_t pos = offsets_inclusive[i] - count;
  const int4 rect = tile_rect[i];
  const unsigned long long sample_base =
      static_cast<unsigned long long>(batch_ids[i]) * static_cast<unsigned long long>(tiles_per_sample);
  const unsigned long long low = rank[i];
  for (int ty = rect.y; ty <= rect.w; ++ty) {
    for (int tx = rect.x; tx <= rect.z; ++tx) {
      const unsigned long long tile =
          sample_base + static_cast<unsigned long long>(ty) * tiles_x + tx;
      keys[pos] = (tile << rank_bits) | low;
      values[pos] = static_cast<int32_t>(i);
      ++pos;
    }
  }
}

// ranges[tile] = [first, last + 1) of the tile's run in the sorted keys (ranges pre-zeroed, so
// tiles that no Gaussian touches stay empty).
__global__ void ranges_kernel(int64_t num_pairs, const unsigned long long* __restrict__ keys,
                              int rank_bits, int2* __restrict__ ranges) {
  const int64_t idx = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (idx >= num_pairs) return;
  const unsigned long long tile = keys[idx] >> rank_bits;
  if (idx == 0) {
    ranges[tile].x = 0;
  } else {
    const unsigned long long prev = keys[idx - 1] >> rank_bits;
    if (prev != tile) {
      ranges[prev].y = static_cast<int>(idx);
      ranges[tile].x = static_cast<int>(idx);
    }
  }
  if (idx == num_pairs - 1) ranges[tile].y = static_cast<int>(num_pairs);
}

template <typename T>
Result bin_gaussians_impl(const GaussianInputs<T>& in, ScratchAllocator scratch,
                          cudaStream_t stream, Binning<T>* out) {
  using OKey = typename OpacityKey<T>::type;
  const int64_t n = in.num_gaussians;
  const int height = static_cast<int>(in.height);
  const int width = static_cast<int>(in.width);
  const int tiles_x = (width + kTileSize - 1) / kTileSize;
  const int tiles_y = (height + kTileSize - 1) / kTileSize;
  const int64_t tiles_per_sample = static_cast<int64_t>(tiles_x) * tiles_y;
  const int64_t num_tiles = tiles_per_sample * in.batch_size;
  out->tiles_x = tiles_x;
  out->tiles_y = tiles_y;
  out->num_pairs = 0;

  const int rank_bits = bit_width(n > 0 ? static_cast<uint64_t>(n - 1) : 0);
  const int tile_bits = bit_width(num_tiles > 0 ? static_cast<uint64_t>(num_tiles - 1) : 0);
  if (rank_bits + tile_bits > 64) return failure(Status::kTooLarge, "sort key wider than 64 bits");

  int2* ranges = nullptr;
  GLSS_RESULT_TRY(take(scratch, static_cast<std::size_t>(num_tiles), &ranges, "tile ranges"));
  if (num_tiles > 0) {
    GLSS_CUDA_TRY(cudaMemsetAsync(ranges, 0, sizeof(int2) * num_tiles, stream),
                  "cudaMemsetAsync(tile ranges)");
  }
  out->ranges = ranges;

  T* conic = nullptr;
  T* radius = nullptr;
  GLSS_RESULT_TRY(take(scratch, static_cast<std::size_t>(3 * n), &conic, "conics"));
  GLSS_RESULT_TRY(take(scratch, static_cast<std::size_t>(n), &radius, "radii"));
  out->conic = conic;
  out->radius = radius;
  int32_t* point_list = nullptr;
  if (n == 0) {
    GLSS_RESULT_TRY(take(scratch, 1, &point_list, "point list"));
    out->point_list = point_list;
    return Result{};
  }

  int4* tile_rect = nullptr;
  int64_t* touched = nullptr;
  int64_t* offsets = nullptr;
  OKey* okeys_in = nullptr;
  OKey* okeys_out = nullptr;
  int32_t* order_in = nullptr;
  int32_t* order_out = nullptr;
  uint32_t* rank = nullptr;
  unsigned long long* first_bad = nullptr;
  const std::size_t un = static_cast<std::size_t>(n);
  GLSS_RESULT_TRY(take(scratch, un, &tile_rect, "tile rectangles"));
  GLSS_RESULT_TRY(take(scratch, un, &touched, "tile counts"));
  GLSS_RESULT_TRY(take(scratch, un, &offsets, "tile offsets"));
  GLSS_RESULT_TRY(take(scratch, un, &okeys_in, "opacity keys"));
  GLSS_RESULT_TRY(take(scratch, un, &okeys_out, "sorted opacity keys"));
  GLSS_RESULT_TRY(take(scratch, un, &order_in, "opacity order"));
  GLSS_RESULT_TRY(take(scratch, un, &order_out, "sorted opacity order"));
  GLSS_RESULT_TRY(take(scratch, un, &rank, "ranks"));
  GLSS_RESULT_TRY(take(scratch, 1, &first_bad, "error flag"));
  // All ones = no bad value (atomicMin lowers it to the first bad 4 i + check).
  GLSS_CUDA_TRY(cudaMemsetAsync(first_bad, 0xff, sizeof(unsigned long long), stream),
                "cudaMemsetAsync(error flag)");

  GLSS_CUDA_TRY(launch_kernel(preprocess_kernel<T>, blocks_for(n, kThreads), kThreads, 0, stream,
                              n, in.means, in.covs, in.opacities, in.batch_ids, in.batch_size,
                              height, width, conic, radius, tile_rect, touched, okeys_in,
                              order_in, first_bad),
                "preprocess_kernel launch");

  // Inclusive prefix sum of the per-Gaussian tile counts (int64: cannot overflow).
  std::size_t scan_bytes = 0;
  GLSS_CUDA_TRY(device::inclusive_sum(nullptr, scan_bytes, touched, offsets,
                                              static_cast<int>(n), stream),
                "device::inclusive_sum (size query)");
  char* scan_temp = nullptr;
  GLSS_RESULT_TRY(take(scratch, scan_bytes, &scan_temp, "scan temp"));
  GLSS_CUDA_TRY(device::inclusive_sum(scan_temp, scan_bytes, touched, offsets,
                                              static_cast<int>(n), stream),
                "device::inclusive_sum");

  const bool by_opacity = in.blend == Blend::kAlpha;
  if (by_opacity) {
    // Stable radix sort on the descending-opacity key; values start as 0..N-1, so ties keep
    // the lower index first, exactly a stable sort on -o.
    std::size_t osort_bytes = 0;
    GLSS_CUDA_TRY(device::sort_pairs(nullptr, osort_bytes, okeys_in, okeys_out,
                                                  order_in, order_out, static_cast<int>(n), 0,
                                                  static_cast<int>(8 * sizeof(OKey)), stream),
                  "device::sort_pairs(opacity) (size query)");
    char* osort_temp = nullptr;
    GLSS_RESULT_TRY(take(scratch, osort_bytes, &osort_temp, "opacity sort temp"));
    GLSS_CUDA_TRY(device::sort_pairs(osort_temp, osort_bytes, okeys_in, okeys_out,
                                                  order_in, order_out, static_cast<int>(n), 0,
                                                  static_cast<int>(8 * sizeof(OKey)), stream),
                  "device::sort_pairs(opacity)");
  }
  GLSS_CUDA_TRY(launch_kernel(rank_kernel, blocks_for(n, kThreads), kThreads, 0, stream, n,
                              by_opacity ? order_out : nullptr, rank),
                "rank_kernel launch");

  // The number of (Gaussian, tile) pairs sizes the key arrays: read it (and the value
  // check) back to the host. Pageable host memory makes the copy synchronous; the stream
  // synchronisation also surfaces errors of the kernels above.
  int64_t total = 0;
  unsigned long long bad = 0;
  GLSS_CUDA_TRY(cudaMemcpyAsync(&total, offsets + (n - 1), sizeof(int64_t),
                                cudaMemcpyDeviceToHost, stream),
                "cudaMemcpyAsync(pair count)");
  GLSS_CUDA_TRY(cudaMemcpyAsync(&bad, first_bad, sizeof(bad), cudaMemcpyDeviceToHost, stream),
                "cudaMemcpyAsync(error flag)");
  GLSS_CUDA_TRY(cudaStreamSynchronize(stream), "cudaStreamSynchronize(after preprocessing)");
  if (bad != ~0ull) {
    const BadValue check = static_cast<BadValue>(bad % kNumChecks);
    Result r = failure(check == BadValue::kBatchId ? Status::kBadBatchId : Status::kBadValue,
                       check == BadValue::kBatchId ? "batch_ids"
                       : check == BadValue::kMeans ? "means"
                       : check == BadValue::kCovs  ? "covs"
                                                   : "opacities");
    r.index = static_cast<int64_t>(bad / kNumChecks);
    r.bad_check = check;
    return r;
  }
  if (total >= (int64_t{1} << 31)) {
    return failure(Status::kTooLarge, "more than 2^31 - 1 Gaussian-tile pairs");
  }
  out->num_pairs = total;
  if (total == 0) {
    GLSS_RESULT_TRY(take(scratch, 1, &point_list, "point list"));
    out->point_list = point_list;
    return Result{};
  }

  const std::size_t ut = static_cast<std::size_t>(total);
  unsigned long long* keys_in = nullptr;
  unsigned long long* keys_out = nullptr;
  int32_t* values_in = nullptr;
  GLSS_RESULT_TRY(take(scratch, ut, &keys_in, "tile keys"));
  GLSS_RESULT_TRY(take(scratch, ut, &keys_out, "sorted tile keys"));
  GLSS_RESULT_TRY(take(scratch, ut, &values_in, "tile values"));
  GLSS_RESULT_TRY(take(scratch, ut, &point_list, "point list"));

  GLSS_CUDA_TRY(launch_kernel(duplicate_kernel, blocks_for(n, kThreads), kThreads, 0, stream, n,
                              in.batch_ids, tile_rect, offsets, touched, rank, tiles_x,
                              tiles_per_sample, rank_bits, keys_in, values_in),
                "duplicate_kernel launch");

  const int end_bit = rank_bits + tile_bits > 0 ? rank_bits + tile_bits : 1;
  std::size_t sort_bytes = 0;
  GLSS_CUDA_TRY(device::sort_pairs(nullptr, sort_bytes, keys_in, keys_out,
                                                values_in, point_list, static_cast<int>(total),
                                                0, end_bit, stream),
                "device::sort_pairs(tile keys) (size query)");
  char* sort_temp = nullptr;
  GLSS_RESULT_TRY(
      take(scratch, sort_bytes, &sort_temp, "tile sort temp"));
  GLSS_CUDA_TRY(device::sort_pairs(sort_temp, sort_bytes, keys_in, keys_out,
                                                values_in, point_list, static_cast<int>(total),
                                                0, end_bit, stream),
                "device::sort_pairs(tile keys)");

  GLSS_CUDA_TRY(launch_kernel(ranges_kernel, blocks_for(total, kThreads), kThreads, 0, stream,
                              total, keys_out, rank_bits, ranges),
                "ranges_kernel launch");
  out->point_list = point_list;
  return Result{};
}

}  // namespace

Result bin_gaussians(const GaussianInputs<float>& in, ScratchAllocator scratch,
                     cudaStream_t stream, Binning<float>* out) {
  return bin_gaussians_impl(in, scratch, stream, out);
}

Result bin_gaussians(const GaussianInputs<double>& in, ScratchAllocator scratch,
                     cudaStream_t stream, Binning<double>* out) {
  return bin_gaussians_impl(in, scratch, stream, out);
}

}  // namespace detail

const char* status_message(Status status) {
  switch (status) {
    case Status::kOk:
      return "ok";
    case Status::kCudaError:
      return "CUDA error";
    case Status::kAllocationFailed:
      return "scratch allocation failed";
    case Status::kBadBatchId:
      return "batch_ids must lie in [0, batch_size)";
    case Status::kBadValue:
      return "means and covs must be finite, opacities in [0, 1]";
    case Status::kTooLarge:
      return "problem too large for the CUDA kernels";
    case Status::kBadArgument:
      return "bad argument";
  }
  return "unknown status";
}

}  // namespace cuda
}  // namespace gaussian_lss
