// The torch side of the CUDA launchers (rasterize_bev_gaussians_cuda.h), written once for the
// CUDA build (rasterize_bev_gaussians_binding.cpp) and the CPU emulation of the same kernels
// (emulation/emulated_binding.cpp, tests only): it checks the tensors (the same rules and
// messages as the CPU kernel), makes them contiguous, allocates outputs and scratch memory
// through torch's allocator and calls the launchers. What differs per device is a policy:
//   struct Device {
//     static constexpr const char* kForwardOp, kBackwardOp;  // names in error messages
//     static void check_device(const char* op, const at::Tensor& means);
//     using Guard = ...;                                        // constructible from a device
//     static cudaStream_t stream(const at::Tensor& means);
//   };
#pragma once

#include <ATen/ATen.h>

#include <cstddef>
#include <exception>
#include <string>
#include <tuple>
#include <vector>

#include "../rasterize_bev_gaussians.h"
#include "../rasterize_bev_gaussians_checks.h"
#include "rasterize_bev_gaussians_cuda.h"

namespace gaussian_lss {
namespace cuda_binding {

// Scratch blocks are byte tensors on the op's device, allocated by the caching allocator on
// the current stream and held until the op returns (stream-ordered reuse makes that safe).
struct TorchScratch {
  at::TensorOptions options;
  std::vector<at::Tensor> blocks;
  std::exception_ptr error;
};

inline void* allocate_scratch(void* context, std::size_t bytes) {
  auto* scratch = static_cast<TorchScratch*>(context);
  try {
    at::Tensor block = at::empty({static_cast<int64_t>(bytes)}, scratch->options);
    scratch->blocks.push_back(block);
    return block.data_ptr();
  } catch (...) {
    // Kept and rethrown by check_result, so an out-of-memory error keeps its type.
    scratch->error = std::current_exception();
    return nullptr;
  }
}

inline cuda::ScratchAllocator make_allocator(TorchScratch& scratch) {
  return cuda::ScratchAllocator{&allocate_scratch, &scratch};
}

// The forward's flatten_ids output, allocated once the binning knows its length.
struct TorchLists {
  at::TensorOptions options;  // int32 on the op's device
  TorchScratch* scratch;      // where an allocation error is kept
  at::Tensor ids;
};

inline int32_t* allocate_lists(void* context, int64_t num_pairs) {
  auto* lists = static_cast<TorchLists*>(context);
  try {
    lists->ids = at::empty({num_pairs}, lists->options);
    return lists->ids.data_ptr<int32_t>();
  } catch (...) {
    lists->scratch->error = std::current_exception();
    return nullptr;
  }
}

inline void check_result(const cuda::Result& r, const char* op, const TorchScratch& scratch,
                         const at::Tensor& means, const at::Tensor& covs,
                         const at::Tensor& opacities, const at::Tensor& batch_ids,
                         int64_t batch_size) {
  if (r.ok()) return;
  switch (r.status) {
    case cuda::Status::kCudaError:
      TORCH_CHECK(false, op, ": ", r.where, " failed: ", cudaGetErrorString(r.cuda_error));
    case cuda::Status::kAllocationFailed:
      if (scratch.error) std::rethrow_exception(scratch.error);
      TORCH_CHECK(false, op, ": allocating scratch memory (", r.where, ") failed");
    case cuda::Status::kBadLists:
      TORCH_CHECK_VALUE(false, op, ": ", r.where, " (a forward's binning of these inputs)");
    case cuda::Status::kBadBatchId:  // the offending row is read back, on the error path only
    case cuda::Status::kBadValue:
      throw_bad_value(op, r.bad_check, r.index, means, covs, opacities, batch_ids,
                      batch_size);
    default:
      TORCH_CHECK(false, op, ": ", cuda::status_message(r.status), " (", r.where, ")");
  }
}

inline cuda::Blend parse_cuda_blend(c10::string_view blend, const char* op) {
  return parse_blend(blend, op) ? cuda::Blend::kAlpha : cuda::Blend::kSum;
}

template <typename Device>
void check_inputs(const char* op, const at::Tensor& means, const at::Tensor& covs,
                  const at::Tensor& features, const at::Tensor& opacities,
                  const at::Tensor& batch_ids, int64_t B, int64_t H, int64_t W) {
  check_gaussian_inputs(op, means, covs, features, opacities, batch_ids, B, H, W);
  Device::check_device(op, means);
  // The kernels index Gaussians with 32-bit ints and pixels with 30-bit coordinates.
  TORCH_CHECK(features.size(0) < (int64_t{1} << 31), op,
              ": at most 2^31 - 1 Gaussians, got N = ", features.size(0));
  TORCH_CHECK(H < (int64_t{1} << 30) && W < (int64_t{1} << 30), op,
              ": height and width must be < 2^30, got ", H, ", ", W);
}

template <typename scalar_t>
inline cuda::GaussianInputs<scalar_t> gaussian_inputs(const at::Tensor& means, const at::Tensor& covs,
                                               const at::Tensor& features,
                                               const at::Tensor& opacities,
                                               const at::Tensor& batch_ids, int64_t B,
                                               int64_t H, int64_t W, cuda::Blend blend) {
  cuda::GaussianInputs<scalar_t> in;
  in.means = means.data_ptr<scalar_t>();
  in.covs = covs.data_ptr<scalar_t>();
  in.features = features.data_ptr<scalar_t>();
  in.opacities = opacities.data_ptr<scalar_t>();
  in.batch_ids = batch_ids.data_ptr<int64_t>();
  in.num_gaussians = features.size(0);
  in.channels = features.size(1);
  in.batch_size = B;
  in.height = H;
  in.width = W;
  in.blend = blend;
  return in;
}

template <typename Device>
ForwardResult forward(const at::Tensor& means_in, const at::Tensor& covs_in,
                      const at::Tensor& features_in, const at::Tensor& opacities_in,
                      const at::Tensor& batch_ids_in, int64_t batch_size, int64_t height,
                      int64_t width, c10::string_view blend) {
  const cuda::Blend mode = parse_cuda_blend(blend, Device::kForwardOp);
  check_inputs<Device>(Device::kForwardOp, means_in, covs_in, features_in, opacities_in,
                       batch_ids_in, batch_size, height, width);
  const typename Device::Guard guard(means_in.device());
  const auto means = means_in.contiguous();
  const auto covs = covs_in.contiguous();
  const auto features = features_in.contiguous();
  const auto opacities = opacities_in.contiguous();
  const auto batch_ids = batch_ids_in.contiguous();
  const int64_t C = features.size(1);
  const auto fopts = features.options();
  const auto iopts = fopts.dtype(at::kInt);
  // The kernels write every element, the empty-input case included.
  auto out = at::empty({batch_size, C, height, width}, fopts);
  auto final_T = at::empty({batch_size, height, width}, fopts);
  auto n_contrib = at::empty({batch_size, height, width}, iopts);
  auto tile_offsets = at::empty({batch_size, (height + cuda::kTileSize - 1) / cuda::kTileSize,
                                 (width + cuda::kTileSize - 1) / cuda::kTileSize},
                                iopts);
  TorchScratch scratch{fopts.dtype(at::kByte), {}, nullptr};
  TorchLists lists{iopts, &scratch, at::empty({0}, iopts)};
  const cudaStream_t stream = Device::stream(means);
  AT_DISPATCH_FLOATING_TYPES(features.scalar_type(), "rasterize_bev_gaussians_forward_cuda", [&] {
    const auto in = gaussian_inputs<scalar_t>(means, covs, features, opacities, batch_ids,
                                              batch_size, height, width, mode);
    cuda::ForwardOutputs<scalar_t> o;
    o.out = out.data_ptr<scalar_t>();
    o.final_T = final_T.data_ptr<scalar_t>();
    o.n_contrib = n_contrib.data_ptr<int32_t>();
    o.tile_offsets = tile_offsets.data_ptr<int32_t>();
    o.flatten_ids = cuda::ListAllocator{&allocate_lists, &lists};
    const cuda::Result r = cuda::rasterize_forward(in, o, make_allocator(scratch), stream);
    check_result(r, Device::kForwardOp, scratch, means, covs, opacities, batch_ids,
                 batch_size);
  });
  // row_spans is the CPU kernel's (these kernels test the footprint per pixel): empty.
  return {out, final_T, n_contrib, tile_offsets, lists.ids, at::empty({0}, iopts)};
}

template <typename Device>
BackwardResult backward(const at::Tensor& grad_out_in, const at::Tensor& means_in,
                        const at::Tensor& covs_in, const at::Tensor& features_in,
                        const at::Tensor& opacities_in, const at::Tensor& batch_ids_in,
                        const at::Tensor& final_T_in, const at::Tensor& n_contrib_in,
                        int64_t batch_size, int64_t height, int64_t width,
                        c10::string_view blend, const c10::optional<at::Tensor>& tile_offsets_in,
                        const c10::optional<at::Tensor>& flatten_ids_in,
                        const c10::optional<at::Tensor>& row_spans_in) {
  const cuda::Blend mode = parse_cuda_blend(blend, Device::kBackwardOp);
  check_inputs<Device>(Device::kBackwardOp, means_in, covs_in, features_in, opacities_in,
                       batch_ids_in, batch_size, height, width);
  check_backward_state(Device::kBackwardOp, grad_out_in, final_T_in, n_contrib_in, features_in,
                       batch_size, height, width);
  // row_spans (the CPU kernel's) is checked, not needed.
  const bool given = check_binning(Device::kBackwardOp, tile_offsets_in, flatten_ids_in,
                                   row_spans_in, features_in, batch_size, height, width);
  TORCH_CHECK_VALUE(!given || flatten_ids_in->numel() < (int64_t{1} << 31), Device::kBackwardOp,
                    ": flatten_ids must have fewer than 2^31 elements, got ",
                    flatten_ids_in->numel());
  const int64_t N = features_in.size(0);
  const int64_t C = features_in.size(1);
  const typename Device::Guard guard(means_in.device());
  const auto means = means_in.contiguous();
  const auto covs = covs_in.contiguous();
  const auto features = features_in.contiguous();
  const auto opacities = opacities_in.contiguous();
  const auto batch_ids = batch_ids_in.contiguous();
  // grad_out is often expanded (e.g. from a sum); the kernel reads it densely.
  const auto grad_out = grad_out_in.contiguous();
  const auto final_T = final_T_in.contiguous();
  const auto n_contrib = n_contrib_in.contiguous();
  const auto tile_offsets = given ? tile_offsets_in->contiguous() : at::Tensor();
  const auto flatten_ids = given ? flatten_ids_in->contiguous() : at::Tensor();
  const auto fopts = features.options();
  auto grad_means = at::empty({N, 2}, fopts);
  auto grad_covs = at::empty({N, 3}, fopts);
  auto grad_features = at::empty({N, C}, fopts);
  auto grad_opacities = at::empty({N}, fopts);
  TorchScratch scratch{fopts.dtype(at::kByte), {}, nullptr};
  const cudaStream_t stream = Device::stream(means);
  AT_DISPATCH_FLOATING_TYPES(features.scalar_type(), "rasterize_bev_gaussians_backward_cuda", [&] {
    const auto in = gaussian_inputs<scalar_t>(means, covs, features, opacities, batch_ids,
                                              batch_size, height, width, mode);
    cuda::BackwardArgs<scalar_t> a;
    a.grad_out = grad_out.data_ptr<scalar_t>();
    a.final_T = final_T.data_ptr<scalar_t>();
    a.n_contrib = n_contrib.data_ptr<int32_t>();
    if (given) {  // the forward's lists: no binning again
      a.tile_offsets = tile_offsets.data_ptr<int32_t>();
      a.num_pairs = flatten_ids.numel();
      a.flatten_ids = a.num_pairs > 0 ? flatten_ids.data_ptr<int32_t>() : nullptr;
    }
    a.grad_means = grad_means.data_ptr<scalar_t>();
    a.grad_covs = grad_covs.data_ptr<scalar_t>();
    a.grad_features = grad_features.data_ptr<scalar_t>();
    a.grad_opacities = grad_opacities.data_ptr<scalar_t>();
    const cuda::Result r = cuda::rasterize_backward(in, a, make_allocator(scratch), stream);
    check_result(r, Device::kBackwardOp, scratch, means, covs, opacities, batch_ids,
                 batch_size);
  });
  return {grad_means, grad_covs, grad_features, grad_opacities};
}

}  // namespace cuda_binding
}  // namespace gaussian_lss
