// Torch-free interface of the CUDA Gaussian BEV splatting kernels.
//
// The kernels (the .cu files beside this header) include only the CUDA runtime and CUB, so
// they compile with any nvcc; the torch side (rasterize_bev_gaussians_binding.cpp) checks the
// tensors, makes them contiguous, allocates the outputs and hands raw pointers, sizes, the
// current stream and a scratch allocator to the launchers below.
//
// Semantics are those of ops/csrc/rasterize_bev_gaussians.h and the op spec: Gaussian i has a
// BEV mean (x = column, y = row) in pixels, a covariance (s_xx, s_xy, s_yy) in pixel^2, C
// features, an opacity and a sample index; pixel (r, c) has its centre at (c + 0.5, r + 0.5).
// All pointers are device pointers to contiguous row-major arrays.
#pragma once

#include <cuda_runtime_api.h>

#include <cstddef>
#include <cstdint>

// kMaxAlpha, kMinAlpha, kMinTransmittance, kFootprintSigmas, BadValue (torch-free).
#include "../rasterize_bev_gaussians_constants.h"

namespace gaussian_lss {
namespace cuda {

// Square tiles of kTileSize x kTileSize pixels, one thread per pixel (the op's kBinTile: the
// tile_offsets output has one element per tile).
constexpr int kTileSize = kBinTile;
constexpr int kBlockSize = kTileSize * kTileSize;

enum class Blend : int { kAlpha = 0, kSum = 1 };

// Scratch memory for temporaries (per-Gaussian state, sort keys, CUB temp storage). The
// launchers call `allocate(context, bytes)` several times per call and never free: the caller
// owns every block until the launcher returns and the work queued on `stream` no longer
// needs it (with torch's stream-ordered caching allocator: until the end of the binding
// function). A block must be device memory aligned to at least 256 bytes, usable on `stream`.
// Returning nullptr makes the launcher stop with Status::kAllocationFailed.
struct ScratchAllocator {
  void* (*allocate)(void* context, std::size_t bytes);
  void* context;
};

// Where the forward writes its tile lists (the op's flatten_ids output): `allocate(context,
// num_pairs)` is called once, after the binning has counted the (Gaussian, tile) pairs, and
// returns device memory for num_pairs int32 (nullptr for num_pairs > 0 makes the launcher
// stop with Status::kAllocationFailed; for num_pairs = 0 any pointer, null included).
struct ListAllocator {
  int32_t* (*allocate)(void* context, int64_t num_pairs);
  void* context;
};

enum class Status : int {
  kOk = 0,
  kCudaError,          // a CUDA runtime call or kernel launch failed: see cuda_error / where
  kAllocationFailed,   // ScratchAllocator::allocate returned nullptr
  kBadBatchId,         // some batch_ids[i] outside [0, batch_size)
  kBadValue,           // non-finite means[i] / covs[i], or opacities[i] outside [0, 1]
  kTooLarge,           // sizes beyond what the 32-bit list positions / 64-bit keys can hold
  kBadArgument,        // negative size, null pointer for a non-empty array, unknown blend
  kBadLists,           // the backward's tile_offsets / flatten_ids are not a binning of N
};

struct Result {
  Status status = Status::kOk;
  cudaError_t cuda_error = cudaSuccess;
  const char* where = "";  // static string naming the step that failed
  int64_t index = -1;      // kBadBatchId / kBadValue: the offending Gaussian (see bad_check)
  BadValue bad_check = BadValue::kNone;  // which check of the input contract it failed

  bool ok() const { return status == Status::kOk; }
};

// Human-readable name of a status (static string).
const char* status_message(Status status);

// The inputs shared by the forward and the backward.
template <typename T>
struct GaussianInputs {
  const T* means = nullptr;           // (N, 2)
  const T* covs = nullptr;            // (N, 3): s_xx, s_xy, s_yy
  const T* features = nullptr;        // (N, C)
  const T* opacities = nullptr;       // (N,)
  const int64_t* batch_ids = nullptr; // (N,)
  int64_t num_gaussians = 0;          // N, < 2^31
  int64_t channels = 0;               // C >= 0
  int64_t batch_size = 0;             // B (batch_ids are checked against it)
  int64_t height = 0;                 // H
  int64_t width = 0;                  // W
  Blend blend = Blend::kAlpha;
};

// The tile lists (../rasterize_bev_gaussians.h): tiles numbered (sample * tiles_y + tile row)
// * tiles_x + tile column; tile t's list is flatten_ids[tile_offsets[t] .. tile_offsets[t + 1])
// (num_pairs for the last tile), the Gaussian indices in compositing order.
template <typename T>
struct ForwardOutputs {
  T* out = nullptr;              // (B, C, H, W), every element written
  T* final_T = nullptr;          // (B, H, W), every element written (ones for "sum")
  int32_t* n_contrib = nullptr;  // (B, H, W): 1 + position, in the pixel's tile list, of the
                                 // last composited Gaussian (0 if none)
  int32_t* tile_offsets = nullptr;  // (B * tiles_y * tiles_x), every element written
  ListAllocator flatten_ids{};      // the lists' storage (num_pairs int32), written
};

template <typename T>
struct BackwardArgs {
  const T* grad_out = nullptr;         // (B, C, H, W)
  const T* final_T = nullptr;          // (B, H, W) from the forward
  const int32_t* n_contrib = nullptr;  // (B, H, W) from the forward
  T* grad_means = nullptr;             // (N, 2), overwritten (the launcher zeroes it)
  T* grad_covs = nullptr;              // (N, 3), overwritten
  T* grad_features = nullptr;          // (N, C), overwritten
  T* grad_opacities = nullptr;         // (N,), overwritten
  // The forward's lists (both, or both null: the backward bins again, the same lists).
  // They are checked on the device (offsets non-decreasing in [0, num_pairs], ids in
  // [0, N): Status::kBadLists), read back with the value check's flag.
  const int32_t* tile_offsets = nullptr;  // (B * tiles_y * tiles_x)
  const int32_t* flatten_ids = nullptr;   // (num_pairs)
  int64_t num_pairs = 0;
};

// Forward: out, final_T, n_contrib and the tile lists. Queues work on `stream` and
// synchronises it once (to read the number of Gaussian-tile pairs back to the host before the
// sort and the lists are sized).
Result rasterize_forward(const GaussianInputs<float>& in, const ForwardOutputs<float>& out,
                         ScratchAllocator scratch, cudaStream_t stream);
Result rasterize_forward(const GaussianInputs<double>& in, const ForwardOutputs<double>& out,
                         ScratchAllocator scratch, cudaStream_t stream);

// Backward: walks each pixel's list (the forward's, handed on in args, or rebuilt the same
// way when none is given) in reverse from final_T / n_contrib and accumulates the input
// gradients with atomics (so their last bits depend on the scheduling). Synchronises `stream`
// once (to read the value check back; with the lists given there is no sort).
Result rasterize_backward(const GaussianInputs<float>& in, const BackwardArgs<float>& args,
                          ScratchAllocator scratch, cudaStream_t stream);
Result rasterize_backward(const GaussianInputs<double>& in, const BackwardArgs<double>& args,
                          ScratchAllocator scratch, cudaStream_t stream);

}  // namespace cuda
}  // namespace gaussian_lss
