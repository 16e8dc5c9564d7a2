// The schema of the Gaussian BEV splatting op, declared once.
//
// Kernels register under their dispatch keys elsewhere:
//   cpu/rasterize_bev_gaussians_kernel.cpp       -> CPU
//   cuda/rasterize_bev_gaussians_binding.cpp     -> CUDA (thin torch side of the .cu kernels)
//   autograd/rasterize_bev_gaussians_autograd.cpp -> Autograd (written once for all devices)
//
// The forward returns, besides the BEV image, two per-pixel buffers that the backward of the
// same backend needs to walk the compositing order in reverse:
//   final_T   (B, H, W) float: transmittance left after the last composited Gaussian
//             ("alpha" blend; all ones for "sum");
//   n_contrib (B, H, W) int32: how far the pixel's traversal went, as a position in the
//             backend's own traversal order. Only the same backend's backward reads it.
#include <torch/library.h>

#include "rasterize_bev_gaussians.h"

TORCH_LIBRARY(gaussian_lss, m) {
  m.def(
      "rasterize_bev_gaussians_forward(Tensor means, Tensor covs, Tensor features, "
      "Tensor opacities, Tensor batch_ids, int batch_size, int height, int width, "
      "str blend) -> (Tensor out, Tensor final_T, Tensor n_contrib)");
  m.def(
      "rasterize_bev_gaussians_backward(Tensor grad_out, Tensor means, Tensor covs, "
      "Tensor features, Tensor opacities, Tensor batch_ids, Tensor final_T, "
      "Tensor n_contrib, int batch_size, int height, int width, str blend) "
      "-> (Tensor grad_means, Tensor grad_covs, Tensor grad_features, Tensor grad_opacities)");
}
