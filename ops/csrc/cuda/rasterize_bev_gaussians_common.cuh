// Device helpers and the binning step shared by the forward and backward kernels.
// CUDA runtime only: no torch / ATen header may be included here. The kernels use the CUDA
// runtime through <cuda_runtime.h> and CUB (rasterize_bev_gaussians_device_algorithms.cuh)
// alone, and launch through cudaLaunchKernel (launch_kernel below), so a build that puts
// other headers of those names first on its include path can compile the same sources with
// another compiler (the test suite's CUDA emulation, tests/ops/cuda_emulation/README.md).
#pragma once

#include <cuda_runtime.h>

#include <cstddef>
#include <cstdint>
#include <tuple>
#include <type_traits>
#include <utility>

#include "rasterize_bev_gaussians_cuda.h"

namespace gaussian_lss {
namespace cuda {
namespace detail {

// ---------------------------------------------------------------------------------------------
// Error handling on the host side of the launchers.

inline Result cuda_failure(cudaError_t err, const char* where) {
  Result r;
  r.status = Status::kCudaError;
  r.cuda_error = err;
  r.where = where;
  return r;
}

inline Result failure(Status status, const char* where) {
  Result r;
  r.status = status;
  r.where = where;
  return r;
}

// Returns from the enclosing function (which returns Result) when a CUDA call fails.
#define GLSS_CUDA_TRY(expr, where)                                        \
  do {                                                                    \
    const cudaError_t glss_err_ = (expr);                                 \
    if (glss_err_ != cudaSuccess) return detail::cuda_failure(glss_err_, where); \
  } while (0)

// Every kernel launch is launch_kernel(kernel, grid, block, shared_bytes, stream, args...):
// the arguments are converted to the kernel's parameter types and copied, as `<<<...>>>`
// does, and handed to the runtime's cudaLaunchKernel. Returns the launch's error, else what
// cudaGetLastError reports (and clears), as `<<<...>>>` followed by cudaGetLastError would.
template <typename... Params, std::size_t... I>
inline cudaError_t launch_with_params(void (*kernel)(Params...), dim3 grid, dim3 block,
                                      std::size_t shared_bytes, cudaStream_t stream,
                                      std::tuple<std::decay_t<Params>...>& params,
                                      std::index_sequence<I...>) {
  void* args[sizeof...(I) > 0 ? sizeof...(I) : 1] = {static_cast<void*>(&std::get<I>(params))...};
  const cudaError_t launched = cudaLaunchKernel(kernel, grid, block, args, shared_bytes, stream);
  const cudaError_t last = cudaGetLastError();
  return launched != cudaSuccess ? launched : last;
}

template <typename... Params, typename... Args>
inline cudaError_t launch_kernel(void (*kernel)(Params...), dim3 grid, dim3 block,
                                 std::size_t shared_bytes, cudaStream_t stream, Args&&... args) {
  static_assert(sizeof...(Params) == sizeof...(Args), "wrong number of kernel arguments");
  std::tuple<std::decay_t<Params>...> params(std::forward<Args>(args)...);
  return launch_with_params(kernel, grid, block, shared_bytes, stream, params,
                            std::index_sequence_for<Params...>());
}

// Variadic so that template argument lists with commas pass through.
#define GLSS_RESULT_TRY(...)                    \
  do {                                          \
    const Result glss_res_ = (__VA_ARGS__);     \
    if (!glss_res_.ok()) return glss_res_;      \
  } while (0)

// Typed scratch allocation; `count` elements of U (at least one byte is asked for, so that a
// zero-sized request still yields a valid, distinct pointer).
template <typename U>
inline Result take(ScratchAllocator scratch, std::size_t count, U** ptr, const char* where) {
  const std::size_t bytes = count * sizeof(U) > 0 ? count * sizeof(U) : 1;
  void* p = scratch.allocate(scratch.context, bytes);
  if (p == nullptr) return failure(Status::kAllocationFailed, where);
  *ptr = static_cast<U*>(p);
  return Result{};
}

inline unsigned int blocks_for(int64_t n, int threads) {
  return static_cast<unsigned int>((n + threads - 1) / threads);
}

// Number of bits needed to write x >= 0 (0 for x == 0).
inline int bit_width(uint64_t x) {
  int bits = 0;
  while (x != 0) {
    ++bits;
    x >>= 1;
  }
  return bits;
}

// ---------------------------------------------------------------------------------------------
// Correctly rounded arithmetic. setup.py compiles with --use_fast_math (approximate division
// and square root, FMA contraction); the discrete decisions of the op (validity via det > 0,
// the integer radius ceil(3 sqrt(lambda_max)), the 1/255 cut, the T < 1e-4 stop) must match the
// CPU kernel bit for bit on ordinary inputs, and the forward and backward must take the same
// decisions. The __*_rn intrinsics are IEEE round-to-nearest and never contracted into FMAs.

__device__ __forceinline__ float mul_rn(float a, float b) { return __fmul_rn(a, b); }
__device__ __forceinline__ double mul_rn(double a, double b) { return __dmul_rn(a, b); }
__device__ __forceinline__ float add_rn(float a, float b) { return __fadd_rn(a, b); }
__device__ __forceinline__ double add_rn(double a, double b) { return __dadd_rn(a, b); }
__device__ __forceinline__ float sub_rn(float a, float b) { return __fsub_rn(a, b); }
__device__ __forceinline__ double sub_rn(double a, double b) { return __dsub_rn(a, b); }
__device__ __forceinline__ float div_rn(float a, float b) { return __fdiv_rn(a, b); }
__device__ __forceinline__ double div_rn(double a, double b) { return __ddiv_rn(a, b); }
__device__ __forceinline__ float sqrt_rn(float a) { return __fsqrt_rn(a); }
__device__ __forceinline__ double sqrt_rn(double a) { return __dsqrt_rn(a); }
__device__ __forceinline__ float ceil_(float a) { return ceilf(a); }
__device__ __forceinline__ double ceil_(double a) { return ceil(a); }
__device__ __forceinline__ float abs_(float a) { return fabsf(a); }
__device__ __forceinline__ double abs_(double a) { return fabs(a); }
__device__ __forceinline__ float exp_(float a) { return expf(a); }
__device__ __forceinline__ double exp_(double a) { return exp(a); }

// Finite test on the bit pattern, immune to any fast-math assumption about NaN / Inf.
__device__ __forceinline__ bool finite_(float a) {
  return (__float_as_uint(a) & 0x7f800000u) != 0x7f800000u;
}
__device__ __forceinline__ bool finite_(double a) {
  return (static_cast<unsigned long long>(__double_as_longlong(a)) & 0x7ff0000000000000ull) !=
         0x7ff0000000000000ull;
}

// ---------------------------------------------------------------------------------------------
// Per-Gaussian geometry (op spec steps 1-3).

template <typename T>
struct Geometry {
  T conic_a, conic_b, conic_c;  // inverse covariance (A, B, Cc)
  T det;                        // s_xx s_yy - s_xy^2
  T radius;                     // ceil(3 sqrt(lambda_max)), an integer value
};

// Returns false for a Gaussian whose covariance is not positive definite in T (the CPU
// kernel's rule: s_xx, s_yy > 0, det > 0 and finite, conic finite), which is skipped
// everywhere. Non-finite means / covs and opacities outside [0, 1] never get here: the
// preprocessing reports them as errors (the value contract); the test stays as a guard.
template <typename T>
__device__ __forceinline__ bool gaussian_geometry(T mx, T my, T sxx, T sxy, T syy, T opacity,
                                                  Geometry<T>* g) {
  if (!(finite_(mx) && finite_(my) && finite_(sxx) && finite_(sxy) && finite_(syy) &&
        finite_(opacity))) {
    return false;
  }
  if (!(sxx > T(0) && syy > T(0))) return false;
  const T det = sub_rn(mul_rn(sxx, syy), mul_rn(sxy, sxy));
  if (!(det > T(0) && finite_(det))) return false;
  g->det = det;
  g->conic_a = div_rn(syy, det);
  g->conic_b = div_rn(-sxy, det);
  g->conic_c = div_rn(sxx, det);
  if (!(finite_(g->conic_a) && finite_(g->conic_b) && finite_(g->conic_c))) return false;
  const T mid = mul_rn(T(0.5), add_rn(sxx, syy));
  const T diff = sub_rn(sxx, syy);
  const T disc = add_rn(mul_rn(T(0.25), mul_rn(diff, diff)), mul_rn(sxy, sxy));
  const T lambda_max = add_rn(mid, sqrt_rn(disc));
  g->radius = ceil_(mul_rn(T(kFootprintSigmas), sqrt_rn(lambda_max)));
  return true;
}

// Opacity-weighted footprint value at a pixel (op spec step 4). Written with explicit rounding
// so the forward and the backward (separate kernels) compute identical alphas.
template <typename T>
struct PixelAlpha {
  T dx, dy;      // pixel centre minus mean
  T g;           // exp(power)
  T alpha;       // min(kMaxAlpha, o g)
  bool clamped;  // o g > kMaxAlpha: alpha is constant, no gradient to o or g
  bool hit;      // inside the footprint and alpha >= kMinAlpha
};

// With --use_fast_math, expf is the hardware approximation (a few ulp off, where the CPU's
// glibc expf is correctly rounded in nearly all cases); the power itself is computed bit for
// bit as on the CPU. Where o g lands so close to the 1/255 cut or the 0.99 clamp that those
// few ulp could flip the decision, g is recomputed from a double exp (correctly rounded to
// float but for ~1e-8 of the cases), so the CUDA and CPU kernels decide alike. The window is
// hit by ~1e-6 of the (pixel, Gaussian) pairs, so the slow path costs nothing on average.
__device__ __forceinline__ void refine_near_thresholds(float power, float opacity, float& g,
                                                       float& og) {
  constexpr float kCut = static_cast<float>(kMinAlpha);
  constexpr float kClamp = static_cast<float>(kMaxAlpha);
  constexpr float kWindow = 1e-5f;  // relative; __expf errs by < 1e-6 for |power| < 10
  if (fabsf(og - kCut) <= kWindow * kCut || fabsf(og - kClamp) <= kWindow * kClamp) {
    g = static_cast<float>(exp(static_cast<double>(power)));
    og = mul_rn(opacity, g);
  }
}
// double exp is not affected by --use_fast_math.
__device__ __forceinline__ void refine_near_thresholds(double, double, double&, double&) {}

template <typename T>
__device__ __forceinline__ PixelAlpha<T> pixel_alpha(T px, T py, T mx, T my, T a, T b, T c,
                                                     T opacity, T radius) {
  PixelAlpha<T> r;
  r.dx = sub_rn(px, mx);
  r.dy = sub_rn(py, my);
  r.g = T(0);
  r.alpha = T(0);
  r.clamped = false;
  r.hit = false;
  if (abs_(r.dx) <= radius && abs_(r.dy) <= radius) {
    // A dx^2 + 2 B dx dy + Cc dy^2, left to right as the CPU kernel writes it.
    const T q = add_rn(add_rn(mul_rn(mul_rn(a, r.dx), r.dx),
                              mul_rn(mul_rn(mul_rn(T(2), b), r.dx), r.dy)),
                       mul_rn(mul_rn(c, r.dy), r.dy));
    const T power = mul_rn(T(-0.5), q);
    r.g = exp_(power);
    T og = mul_rn(opacity, r.g);
    refine_near_thresholds(power, opacity, r.g, og);
    // min(kMaxAlpha, o g) written as the CPU kernel does (same result for a NaN o g too).
    r.alpha = og < T(kMaxAlpha) ? og : T(kMaxAlpha);
    r.clamped = og > T(kMaxAlpha);
    // og, not alpha: the same test (kMaxAlpha > kMinAlpha) but false for a NaN o g (an
    // overflowing power far from a thin Gaussian), which the CPU kernel skips too.
    r.hit = og >= T(kMinAlpha);
  }
  return r;
}

// ---------------------------------------------------------------------------------------------
// Binning: per-Gaussian preprocessing, duplication into (sample, tile, rank) keys, radix sort,
// tile offsets. The forward runs it and returns the lists; the backward walks those, or runs
// it identically when it is not given them, so their lists agree.

template <typename T>
struct Binning {
  const T* conic = nullptr;          // (N, 3) A, B, Cc (zeros for invalid Gaussians)
  const T* radius = nullptr;         // (N,)
  const int32_t* offsets = nullptr;  // (B * tiles_y * tiles_x,): list starts in point_list
  const int32_t* point_list = nullptr;  // (num_pairs,): Gaussian index, sorted by key
  int64_t num_pairs = 0;
  int tiles_x = 0;
  int tiles_y = 0;
};

// Where bin_gaussians puts the lists: offsets_out (num_tiles int32) and lists_out, or scratch
// memory where they are null. With given_offsets / given_ids (a forward's lists, num_pairs
// given_pairs) it only preprocesses (conics, radii, the value check) and checks those lists.
struct BinningTarget {
  int32_t* offsets_out = nullptr;
  const ListAllocator* lists_out = nullptr;
  const int32_t* given_offsets = nullptr;
  const int32_t* given_ids = nullptr;
  int64_t given_pairs = 0;
};

Result bin_gaussians(const GaussianInputs<float>& in, const BinningTarget& target,
                     ScratchAllocator scratch, cudaStream_t stream, Binning<float>* out);
Result bin_gaussians(const GaussianInputs<double>& in, const BinningTarget& target,
                     ScratchAllocator scratch, cudaStream_t stream, Binning<double>* out);

// Checks shared by the forward and backward launchers.
template <typename T>
inline Result check_inputs(const GaussianInputs<T>& in) {
  if (in.num_gaussians < 0 || in.channels < 0 || in.batch_size < 0 || in.height < 0 ||
      in.width < 0) {
    return failure(Status::kBadArgument, "negative size");
  }
  if (in.blend != Blend::kAlpha && in.blend != Blend::kSum) {
    return failure(Status::kBadArgument, "unknown blend");
  }
  if (in.num_gaussians > 0 && (in.means == nullptr || in.covs == nullptr ||
                               in.opacities == nullptr || in.batch_ids == nullptr ||
                               (in.channels > 0 && in.features == nullptr))) {
    return failure(Status::kBadArgument, "null input pointer");
  }
  // Gaussian indices and list positions are int32; pixel coordinates are int.
  if (in.num_gaussians >= (int64_t{1} << 31) || in.height >= (int64_t{1} << 30) ||
      in.width >= (int64_t{1} << 30)) {
    return failure(Status::kTooLarge, "N, height or width too large");
  }
  return Result{};
}

// Channel chunks: the render kernels are templated on a chunk width CH; a block handles
// channels [chunk * CH, min(C, (chunk + 1) * CH)). Shared memory per block is
//   kBlockSize * (7 * sizeof(T) + sizeof(int32_t) + CH * sizeof(T)),
// which stays under the 48 KiB static limit for CH <= 32 (float) and CH <= 16 (double).
template <typename T>
struct ChunkWidths;
template <>
struct ChunkWidths<float> {
  static constexpr int kMax = 32;
};
template <>
struct ChunkWidths<double> {
  static constexpr int kMax = 16;
};

// Smallest compiled width >= C, else the largest (then several chunks).
template <typename T>
inline int chunk_width(int64_t channels) {
  if (channels <= 1) return 1;
  if (channels <= 4) return 4;
  if (channels <= 16 || ChunkWidths<T>::kMax == 16) return 16;
  return 32;
}

// Parameters of the per-tile render kernels (forward and backward).
template <typename T>
struct RenderParams {
  const int32_t* offsets;     // (num_tiles,): list starts in point_list
  const int32_t* point_list;  // sorted Gaussian indices
  int64_t num_pairs;          // length of point_list
  int64_t num_tiles;          // B * tiles_per_sample
  const T* means;             // (N, 2)
  const T* conic;             // (N, 3)
  const T* opacities;         // (N,)
  const T* radius;            // (N,)
  const T* features;          // (N, C)
  int64_t channels;           // C
  int64_t tiles_per_sample;   // tiles_x * tiles_y
  int height;
  int width;
  int tiles_x;
  int num_chunks;             // ceil(C / CH), at least 1
};

// [start, end) of tile t's list in point_list.
template <typename T>
__device__ __forceinline__ int2 tile_range(const RenderParams<T>& p, int64_t t) {
  const int start = p.offsets[t];
  const int end = t + 1 < p.num_tiles ? p.offsets[t + 1] : static_cast<int>(p.num_pairs);
  return make_int2(start, end);
}

// Which (sample, tile, channel chunk) a block renders: blocks are numbered
// (sample * tiles_per_sample + tile) * num_chunks + chunk, so the chunks of one tile run side
// by side and share its list in L2. A 1D grid avoids the 65535 limit of grid.y / grid.z.
struct BlockTile {
  int64_t tile_global;  // sample * tiles_per_sample + tile
  int64_t sample;
  int chunk;
  int px, py;           // this thread's pixel
};

template <typename T>
__device__ __forceinline__ BlockTile block_tile(const RenderParams<T>& p) {
  BlockTile bt;
  const int64_t block = blockIdx.x;
  bt.chunk = static_cast<int>(block % p.num_chunks);
  bt.tile_global = block / p.num_chunks;
  bt.sample = bt.tile_global / p.tiles_per_sample;
  const int64_t tile = bt.tile_global % p.tiles_per_sample;
  bt.px = static_cast<int>(tile % p.tiles_x) * kTileSize + static_cast<int>(threadIdx.x) % kTileSize;
  bt.py = static_cast<int>(tile / p.tiles_x) * kTileSize + static_cast<int>(threadIdx.x) / kTileSize;
  return bt;
}

// One batch of up to kBlockSize Gaussians of a tile list in shared memory.
template <typename T, int CH>
struct SharedBatch {
  int32_t id[kBlockSize];
  T mx[kBlockSize];
  T my[kBlockSize];
  T a[kBlockSize];
  T b[kBlockSize];
  T c[kBlockSize];
  T o[kBlockSize];
  T r[kBlockSize];
  T f[kBlockSize * CH];  // f[slot * CH + k] = features[id, c0 + k] (0 beyond C)

  // Slot s (s < count) receives the Gaussian at list position slot_pos(s). Contains the
  // barriers; every thread of the block must call it.
  template <typename SlotPos>
  __device__ __forceinline__ void load(const RenderParams<T>& p, int count, SlotPos slot_pos,
                                       int64_t c0, int nc) {
    const int t = static_cast<int>(threadIdx.x);
    if (t < count) {
      const int32_t g = p.point_list[slot_pos(t)];
      const int64_t gi = g;
      id[t] = g;
      mx[t] = p.means[2 * gi + 0];
      my[t] = p.means[2 * gi + 1];
      a[t] = p.conic[3 * gi + 0];
      b[t] = p.conic[3 * gi + 1];
      c[t] = p.conic[3 * gi + 2];
      o[t] = p.opacities[gi];
      r[t] = p.radius[gi];
    }
    __syncthreads();
    // Consecutive threads read consecutive channels of a row: coalesced where C allows.
    for (int e = t; e < count * CH; e += kBlockSize) {
      const int s = e / CH;
      const int k = e - s * CH;
      f[e] = k < nc ? p.features[static_cast<int64_t>(id[s]) * p.channels + c0 + k] : T(0);
    }
    __syncthreads();
  }
};

// Sum over the 32 lanes of a warp, the same result in every lane (butterfly). The summation
// tree is fixed, so within a warp the result does not depend on scheduling.
template <typename T>
__device__ __forceinline__ T warp_allsum(T v) {
#pragma unroll
  for (int mask = 16; mask > 0; mask >>= 1) {
    v += __shfl_xor_sync(0xffffffffu, v, mask);
  }
  return v;
}

}  // namespace detail
}  // namespace cuda
}  // namespace gaussian_lss
