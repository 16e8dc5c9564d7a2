// C++ entry points of the Gaussian BEV splatting op; they call through the dispatcher, so the
// Autograd, CPU and CUDA registrations of `gaussian_lss::rasterize_bev_gaussians_*` apply.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Optional.h>
#include <c10/util/string_view.h>

#include <string>
#include <tuple>

#include "rasterize_bev_gaussians_constants.h"

namespace gaussian_lss {

// The schemas of the two ops, without their namespace: declared under gaussian_lss by
// rasterize_bev_gaussians.cpp (the test suite's CUDA emulation declares them under a namespace
// of its own).
constexpr const char* kForwardSchema =
    "rasterize_bev_gaussians_forward(Tensor means, Tensor covs, Tensor features, "
    "Tensor opacities, Tensor batch_ids, int batch_size, int height, int width, "
    "str blend) -> (Tensor out, Tensor final_T, Tensor n_contrib, Tensor state)";
constexpr const char* kBackwardSchema =
    "rasterize_bev_gaussians_backward(Tensor grad_out, Tensor means, Tensor covs, "
    "Tensor features, Tensor opacities, Tensor batch_ids, Tensor final_T, "
    "Tensor n_contrib, int batch_size, int height, int width, str blend, "
    "Tensor? state=None) "
    "-> (Tensor grad_means, Tensor grad_covs, Tensor grad_features, Tensor grad_opacities)";

// Calls gaussian_lss::rasterize_bev_gaussians_forward through the dispatcher.
// Returns (out (B, C, H, W), final_T (B, H, W), n_contrib (B, H, W) int32,
// state (kStateSize,) int64).
std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> rasterize_bev_gaussians_forward(
    const at::Tensor& means, const at::Tensor& covs, const at::Tensor& features,
    const at::Tensor& opacities, const at::Tensor& batch_ids, int64_t batch_size,
    int64_t height, int64_t width, c10::string_view blend);

// Calls gaussian_lss::rasterize_bev_gaussians_backward through the dispatcher.
// Returns (grad_means, grad_covs, grad_features, grad_opacities).
std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> rasterize_bev_gaussians_backward(
    const at::Tensor& grad_out, const at::Tensor& means, const at::Tensor& covs,
    const at::Tensor& features, const at::Tensor& opacities, const at::Tensor& batch_ids,
    const at::Tensor& final_T, const at::Tensor& n_contrib, int64_t batch_size, int64_t height,
    int64_t width, c10::string_view blend, const c10::optional<at::Tensor>& state);

}  // namespace gaussian_lss
