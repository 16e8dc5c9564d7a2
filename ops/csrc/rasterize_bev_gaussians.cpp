// The schema of the Gaussian BEV splatting op, declared once.
//
// Kernels register under their dispatch keys elsewhere:
//   cpu/rasterize_bev_gaussians_forward.cpp      -> CPU (forward)
//   cpu/rasterize_bev_gaussians_backward.cpp     -> CPU (backward)
//   cuda/rasterize_bev_gaussians_binding.cpp     -> CUDA (thin torch side of the .cu kernels)
//   autograd/rasterize_bev_gaussians_autograd.cpp -> Autograd (written once for all devices)
//   autocast/rasterize_bev_gaussians_autocast.cpp -> AutocastCPU, AutocastCUDA (float32 inside
//                                                   torch.autocast)
//   meta/rasterize_bev_gaussians_meta.cpp        -> Meta (shapes for fake tensors)
//
// The forward returns, besides the BEV image, two per-pixel buffers that the backward of the
// same backend needs to walk the compositing order in reverse:
//   final_T   (B, H, W) float: transmittance left after the last composited Gaussian
//             ("alpha" blend; all ones for "sum");
//   n_contrib (B, H, W) int32: how far the pixel's traversal went, as a position in the
//             backend's own traversal order. Only the same backend's backward reads it.
// and `state`, a (kStateSize,) int64 tensor through which a backend hands the backward
// whatever else it kept from the forward: the CPU kernel's state owns its preprocessing and
// tile binning (cpu/rasterize_bev_gaussians_state.h); the CUDA kernels keep nothing (zeros).
// The backward's `state` is optional: without it (or with one the backend does not
// recognise) the backend recomputes what it needs from the inputs, with the same result.
#include <ATen/core/dispatch/Dispatcher.h>
#include <torch/library.h>

#include "rasterize_bev_gaussians.h"

TORCH_LIBRARY(gaussian_lss, m) {
  m.def(gaussian_lss::kForwardSchema);
  m.def(gaussian_lss::kBackwardSchema);
}

namespace gaussian_lss {

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> rasterize_bev_gaussians_forward(
    const at::Tensor& means, const at::Tensor& covs, const at::Tensor& features,
    const at::Tensor& opacities, const at::Tensor& batch_ids, int64_t batch_size,
    int64_t height, int64_t width, c10::string_view blend) {
  static auto op = c10::Dispatcher::singleton()
                       .findSchemaOrThrow("gaussian_lss::rasterize_bev_gaussians_forward", "")
                       .typed<decltype(rasterize_bev_gaussians_forward)>();
  return op.call(means, covs, features, opacities, batch_ids, batch_size, height, width, blend);
}

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> rasterize_bev_gaussians_backward(
    const at::Tensor& grad_out, const at::Tensor& means, const at::Tensor& covs,
    const at::Tensor& features, const at::Tensor& opacities, const at::Tensor& batch_ids,
    const at::Tensor& final_T, const at::Tensor& n_contrib, int64_t batch_size, int64_t height,
    int64_t width, c10::string_view blend, const c10::optional<at::Tensor>& state) {
  static auto op = c10::Dispatcher::singleton()
                       .findSchemaOrThrow("gaussian_lss::rasterize_bev_gaussians_backward", "")
                       .typed<decltype(rasterize_bev_gaussians_backward)>();
  return op.call(grad_out, means, covs, features, opacities, batch_ids, final_T, n_contrib,
                 batch_size, height, width, blend, state);
}

}  // namespace gaussian_lss
