// C++ entry points of the Gaussian BEV splatting op; they call through the dispatcher, so the
// Autograd, CPU and CUDA registrations of `gaussian_lss::rasterize_bev_gaussians_*` apply.
#pragma once

#include <ATen/core/Tensor.h>

#include <string>
#include <tuple>

namespace gaussian_lss {

// Constants shared by every kernel and by the PyTorch reference (ops/reference.py).
constexpr double kMaxAlpha = 0.99;           // a_i = min(kMaxAlpha, o_i g_i)
constexpr double kMinAlpha = 1.0 / 255.0;    // a_i below this contributes nothing
constexpr double kMinTransmittance = 1e-4;   // alpha blend stops before T would drop below
constexpr double kFootprintSigmas = 3.0;     // radius = ceil(3 sqrt(lambda_max))

}  // namespace gaussian_lss
