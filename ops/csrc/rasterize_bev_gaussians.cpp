// The schema of the Gaussian BEV splatting op, declared once (the outputs and the binning
// tensors the forward hands to the backward: rasterize_bev_gaussians.h).
//
// Kernels register under their dispatch keys elsewhere:
//   cpu/rasterize_bev_gaussians_forward.cpp      -> CPU (forward)
//   cpu/rasterize_bev_gaussians_backward.cpp     -> CPU (backward)
//   cuda/rasterize_bev_gaussians_binding.cpp     -> CUDA (thin torch side of the .cu kernels)
//   autograd/rasterize_bev_gaussians_autograd.cpp -> Autograd (written once for all devices)
//   autocast/rasterize_bev_gaussians_autocast.cpp -> AutocastCPU, AutocastCUDA (float32 inside
//                                                   torch.autocast)
//   meta/rasterize_bev_gaussians_meta.cpp        -> Meta of the backward (shapes for fake
//                                                   tensors); the forward's flatten_ids has a
//                                                   data-dependent length, so its abstract
//                                                   implementation is Python's (ops/_meta.py)
#include <ATen/core/dispatch/Dispatcher.h>
#include <torch/library.h>

#include "rasterize_bev_gaussians.h"

TORCH_LIBRARY(gaussian_lss, m) {
  m.def(gaussian_lss::kForwardSchema);
  m.def(gaussian_lss::kBackwardSchema);
}

namespace gaussian_lss {

ForwardResult rasterize_bev_gaussians_forward(
    const at::Tensor& means, const at::Tensor& covs, const at::Tensor& features,
    const at::Tensor& opacities, const at::Tensor& batch_ids, int64_t batch_size,
    int64_t height, int64_t width, c10::string_view blend) {
  static auto op = c10::Dispatcher::singleton()
                       .findSchemaOrThrow("gaussian_lss::rasterize_bev_gaussians_forward", "")
                       .typed<decltype(rasterize_bev_gaussians_forward)>();
  return op.call(means, covs, features, opacities, batch_ids, batch_size, height, width, blend);
}

BackwardResult rasterize_bev_gaussians_backward(
    const at::Tensor& grad_out, const at::Tensor& means, const at::Tensor& covs,
    const at::Tensor& features, const at::Tensor& opacities, const at::Tensor& batch_ids,
    const at::Tensor& final_T, const at::Tensor& n_contrib, int64_t batch_size, int64_t height,
    int64_t width, c10::string_view blend, const c10::optional<at::Tensor>& tile_offsets,
    const c10::optional<at::Tensor>& flatten_ids, const c10::optional<at::Tensor>& row_spans) {
  static auto op = c10::Dispatcher::singleton()
                       .findSchemaOrThrow("gaussian_lss::rasterize_bev_gaussians_backward", "")
                       .typed<decltype(rasterize_bev_gaussians_backward)>();
  return op.call(grad_out, means, covs, features, opacities, batch_ids, final_T, n_contrib,
                 batch_size, height, width, blend, tile_offsets, flatten_ids, row_spans);
}

}  // namespace gaussian_lss
