// Binning of Gaussians into 16x16 pixel tiles (3DGS / gsplat style), shared by the forward and
// the backward: per-Gaussian preprocessing, a rank per Gaussian (for "alpha" its position in a
// stable sort on descending opacity; for "sum" its index, the CPU kernel's summation order),
// duplication into 64-bit (sample * tiles + tile, rank) keys, a CUB radix sort of those keys
// and the start of every tile's run in the sorted list (the op's tile_offsets / flatten_ids).
// Given a forward's lists instead, only the preprocessing runs, and a check of those lists.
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

// offsets[t] = the first sorted position whose tile is >= t (num_pairs when none): where tile
// t's run starts, gsplat's isect_offsets. Each boundary between runs (and both ends) fills the
// offsets of the tiles in between, so every tile is written once (num_pairs > 0).
__global__ void offsets_kernel(int64_t num_pairs, const unsigned long long* __restrict__ keys,
                               int rank_bits, int64_t num_tiles, int32_t* __restrict__ offsets) {
  const int64_t idx = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (idx >= num_pairs) return;
  const int64_t tile = static_cast<int64_t>(keys[idx] >> rank_bits);
  if (idx == 0) {
    for (int64_t t = 0; t <= tile; ++t) offsets[t] = 0;
  } else {
    const int64_t prev = static_cast<int64_t>(keys[idx - 1] >> rank_bits);
    for (int64_t t = prev + 1; t <= tile; ++t) offsets[t] = static_cast<int32_t>(idx);
  }
  if (idx == num_pairs - 1) {
    for (int64_t t = tile + 1; t < num_tiles; ++t) offsets[t] = static_cast<int32_t>(num_pairs);
  }
}

// Sets *bad when the handed-on lists could make the render kernels read out of bounds:
// offsets not non-decreasing in [0, num_pairs], or an id outside [0, n).
__global__ void check_lists_kernel(int64_t num_tiles, const int32_t* __restrict__ offsets,
                                   int64_t num_pairs, const int32_t* __restrict__ ids, int64_t n,
                                   int* __restrict__ bad) {
  const int64_t idx = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  bool wrong = false;
  if (idx < num_tiles) {
    const int64_t o = offsets[idx];
    wrong = o < 0 || o > num_pairs || (idx > 0 && offsets[idx - 1] > o);
  }
  if (idx < num_pairs) wrong = wrong || ids[idx] < 0 || ids[idx] >= n;
  if (wrong) atomicMax(bad, 1);
}

template <typename T>
Result bin_gaussians_impl(const GaussianInputs<T>& in, const BinningTarget& target,
                          ScratchAllocator scratch, cudaStream_t stream, Binning<T>* out) {
  using OKey = typename OpacityKey<T>::type;
  const int64_t n = in.num_gaussians;
  const int height = static_cast<int>(in.height);
  const int width = static_cast<int>(in.width);
  const int tiles_x = (width + kTileSize - 1) / kTileSize;
  const int tiles_y = (height + kTileSize - 1) / kTileSize;
  const int64_t tiles_per_sample = static_cast<int64_t>(tiles_x) * tiles_y;
  const int64_t num_tiles = tiles_per_sample * in.batch_size;
  const bool given = target.given_offsets != nullptr;
  out->tiles_x = tiles_x;
  out->tiles_y = tiles_y;
  out->num_pairs = 0;

  const int rank_bits = bit_width(n > 0 ? static_cast<uint64_t>(n - 1) : 0);
  const int tile_bits = bit_width(num_tiles > 0 ? static_cast<uint64_t>(num_tiles - 1) : 0);
  if (rank_bits + tile_bits > 64) return failure(Status::kTooLarge, "sort key wider than 64 bits");
  if (given &&
      (target.given_pairs < 0 || (target.given_pairs > 0 && target.given_ids == nullptr))) {
    return failure(Status::kBadArgument, "null flatten_ids");
  }

  int32_t* offsets_out = nullptr;
  if (!given) {
    offsets_out = target.offsets_out;
    if (offsets_out == nullptr) {
      GLSS_RESULT_TRY(take(scratch, static_cast<std::size_t>(num_tiles), &offsets_out,
                           "tile offsets"));
    }
    if (num_tiles > 0) {  // stays so when there is no pair (offsets_kernel fills the rest)
      GLSS_CUDA_TRY(cudaMemsetAsync(offsets_out, 0, sizeof(int32_t) * num_tiles, stream),
                    "cudaMemsetAsync(tile offsets)");
    }
  }
  out->offsets = given ? target.given_offsets : offsets_out;
  // The lists' storage, once their length is known (from the allocator when there is one).
  auto list_storage = [&](int64_t count, int32_t** ptr) -> Result {
    if (target.lists_out != nullptr) {
      *ptr = target.lists_out->allocate(target.lists_out->context, count);
      if (*ptr == nullptr && count > 0) return failure(Status::kAllocationFailed, "flatten_ids");
      return Result{};
    }
    return take(scratch, static_cast<std::size_t>(count > 0 ? count : 1), ptr, "point list");
  };

  T* conic = nullptr;
  T* radius = nullptr;
  GLSS_RESULT_TRY(take(scratch, static_cast<std::size_t>(3 * n), &conic, "conics"));
  GLSS_RESULT_TRY(take(scratch, static_cast<std::size_t>(n), &radius, "radii"));
  out->conic = conic;
  out->radius = radius;
  int32_t* point_list = nullptr;
  if (n == 0 && !given) {
    GLSS_RESULT_TRY(list_storage(0, &point_list));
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
  int* lists_bad = nullptr;
  const std::size_t un = static_cast<std::size_t>(n > 0 ? n : 1);
  GLSS_RESULT_TRY(take(scratch, un, &tile_rect, "tile rectangles"));
  GLSS_RESULT_TRY(take(scratch, un, &touched, "tile counts"));
  GLSS_RESULT_TRY(take(scratch, un, &offsets, "tile offsets"));
  GLSS_RESULT_TRY(take(scratch, un, &okeys_in, "opacity keys"));
  GLSS_RESULT_TRY(take(scratch, un, &okeys_out, "sorted opacity keys"));
  GLSS_RESULT_TRY(take(scratch, un, &order_in, "opacity order"));
  GLSS_RESULT_TRY(take(scratch, un, &order_out, "sorted opacity order"));
  GLSS_RESULT_TRY(take(scratch, un, &rank, "ranks"));
  GLSS_RESULT_TRY(take(scratch, 1, &first_bad, "error flag"));
  GLSS_RESULT_TRY(take(scratch, 1, &lists_bad, "list check flag"));
  // All ones = no bad value (atomicMin lowers it to the first bad 4 i + check).
  GLSS_CUDA_TRY(cudaMemsetAsync(first_bad, 0xff, sizeof(unsigned long long), stream),
                "cudaMemsetAsync(error flag)");
  GLSS_CUDA_TRY(cudaMemsetAsync(lists_bad, 0, sizeof(int), stream),
                "cudaMemsetAsync(list check flag)");

  if (n > 0) {
    GLSS_CUDA_TRY(launch_kernel(preprocess_kernel<T>, blocks_for(n, kThreads), kThreads, 0,
                                stream, n, in.means, in.covs, in.opacities, in.batch_ids,
                                in.batch_size, height, width, conic, radius, tile_rect, touched,
                                okeys_in, order_in, first_bad),
                  "preprocess_kernel launch");
  }

  const bool by_opacity = in.blend == Blend::kAlpha;
  if (given) {
    const int64_t checks = num_tiles > target.given_pairs ? num_tiles : target.given_pairs;
    if (checks > 0) {
      GLSS_CUDA_TRY(launch_kernel(check_lists_kernel, blocks_for(checks, kThreads), kThreads, 0,
                                  stream, num_tiles, target.given_offsets, target.given_pairs,
                                  target.given_ids, n, lists_bad),
                    "check_lists_kernel launch");
    }
  } else {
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

    if (by_opacity) {
      // Stable radix sort on the descending-opacity key; values start as 0..N-1, so ties keep
      // the lower index first, exactly a stable sort on -o.
      std::size_t osort_bytes = 0;
      GLSS_CUDA_TRY(device::sort_pairs(nullptr, osort_bytes, okeys_in, okeys_out, order_in,
                                       order_out, static_cast<int>(n), 0,
                                       static_cast<int>(8 * sizeof(OKey)), stream),
                    "device::sort_pairs(opacity) (size query)");
      char* osort_temp = nullptr;
      GLSS_RESULT_TRY(take(scratch, osort_bytes, &osort_temp, "opacity sort temp"));
      GLSS_CUDA_TRY(device::sort_pairs(osort_temp, osort_bytes, okeys_in, okeys_out, order_in,
                                       order_out, static_cast<int>(n), 0,
                                       static_cast<int>(8 * sizeof(OKey)), stream),
                    "device::sort_pairs(opacity)");
    }
    GLSS_CUDA_TRY(launch_kernel(rank_kernel, blocks_for(n, kThreads), kThreads, 0, stream, n,
                                by_opacity ? order_out : nullptr, rank),
                  "rank_kernel launch");
  }

  // The number of (Gaussian, tile) pairs sizes the key arrays: read it (and the value
  // check, and the check of given lists) back to the host. Pageable host memory makes the
  // copies synchronous; the stream synchronisation also surfaces errors of the kernels above.
  int64_t total = 0;
  unsigned long long bad = 0;
  int lists_wrong = 0;
  if (!given) {
    GLSS_CUDA_TRY(cudaMemcpyAsync(&total, offsets + (n - 1), sizeof(int64_t),
                                  cudaMemcpyDeviceToHost, stream),
                  "cudaMemcpyAsync(pair count)");
  }
  GLSS_CUDA_TRY(cudaMemcpyAsync(&bad, first_bad, sizeof(bad), cudaMemcpyDeviceToHost, stream),
                "cudaMemcpyAsync(error flag)");
  GLSS_CUDA_TRY(cudaMemcpyAsync(&lists_wrong, lists_bad, sizeof(lists_wrong),
                                cudaMemcpyDeviceToHost, stream),
                "cudaMemcpyAsync(list check flag)");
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
  if (given) {
    if (lists_wrong != 0) {
      return failure(Status::kBadLists,
                     "tile_offsets must be non-decreasing in [0, E] and flatten_ids in [0, N)");
    }
    out->num_pairs = target.given_pairs;
    out->point_list = target.given_ids;
    return Result{};
  }
  if (total >= (int64_t{1} << 31)) {
    return failure(Status::kTooLarge, "more than 2^31 - 1 Gaussian-tile pairs");
  }
  out->num_pairs = total;
  GLSS_RESULT_TRY(list_storage(total, &point_list));
  out->point_list = point_list;
  if (total == 0) return Result{};

  const std::size_t ut = static_cast<std::size_t>(total);
  unsigned long long* keys_in = nullptr;
  unsigned long long* keys_out = nullptr;
  int32_t* values_in = nullptr;
  GLSS_RESULT_TRY(take(scratch, ut, &keys_in, "tile keys"));
  GLSS_RESULT_TRY(take(scratch, ut, &keys_out, "sorted tile keys"));
  GLSS_RESULT_TRY(take(scratch, ut, &values_in, "tile values"));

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

  GLSS_CUDA_TRY(launch_kernel(offsets_kernel, blocks_for(total, kThreads), kThreads, 0, stream,
                              total, keys_out, rank_bits, num_tiles, offsets_out),
                "offsets_kernel launch");
  return Result{};
}

}  // namespace

Result bin_gaussians(const GaussianInputs<float>& in, const BinningTarget& target,
                     ScratchAllocator scratch, cudaStream_t stream, Binning<float>* out) {
  return bin_gaussians_impl(in, target, scratch, stream, out);
}

Result bin_gaussians(const GaussianInputs<double>& in, const BinningTarget& target,
                     ScratchAllocator scratch, cudaStream_t stream, Binning<double>* out) {
  return bin_gaussians_impl(in, target, scratch, stream, out);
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
    case Status::kBadLists:
      return "tile_offsets / flatten_ids are not a binning of these Gaussians";
  }
  return "unknown status";
}

}  // namespace cuda
}  // namespace gaussian_lss
