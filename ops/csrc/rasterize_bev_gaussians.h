// C++ entry points of the Gaussian BEV splatting op; they call through the dispatcher, so the
// Autograd, CPU and CUDA registrations of `gaussian_lss::rasterize_bev_gaussians_*` apply.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Optional.h>
#include <c10/util/string_view.h>

#include <string>
#include <tuple>

namespace gaussian_lss {

// Constants shared by every kernel and by the PyTorch reference (ops/reference.py).
constexpr double kMaxAlpha = 0.99;           // a_i = min(kMaxAlpha, o_i g_i)
constexpr double kMinAlpha = 1.0 / 255.0;    // a_i below this contributes nothing
constexpr double kMinTransmittance = 1e-4;   // alpha blend stops before T would drop below
constexpr double kFootprintSigmas = 3.0;     // radius = ceil(3 sqrt(lambda_max))

// The schemas of the two ops, without their namespace: declared under gaussian_lss by
// rasterize_bev_gaussians.cpp (and under gaussian_lss_emulated by the test-only CUDA emulation,
// cuda/emulation/emulated_binding.cpp).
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

// Elements of the forward's `state` output (int64, the same static shape on every backend).
constexpr int64_t kStateSize = 8;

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
