// Argument checks of rasterize_bev_gaussians_{forward,backward}, shared by the CPU kernel and
// the CUDA binding so that both backends enforce one set of rules with one set of messages.
// Device placement is checked relative to `means`; each backend adds its own device and size
// limits.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Exception.h>
#include <c10/util/string_view.h>

#include <cstdint>
#include <string>
#include <utility>

namespace gaussian_lss {

// true for "alpha", false for "sum"; anything else is an error naming the value.
inline bool parse_blend(c10::string_view blend, const char* op) {
  const bool alpha = blend == c10::string_view("alpha");
  TORCH_CHECK(alpha || blend == c10::string_view("sum"), op,
              ": blend must be \"alpha\" or \"sum\", got \"",
              std::string(blend.data(), blend.size()), "\"");
  return alpha;
}

// Shapes and dtypes of the Gaussians, all tensors on the device of `means`, sizes >= 1.
inline void check_gaussian_inputs(const char* op, const at::Tensor& means, const at::Tensor& covs,
                                  const at::Tensor& features, const at::Tensor& opacities,
                                  const at::Tensor& batch_ids, int64_t B, int64_t H, int64_t W) {
  TORCH_CHECK(features.dim() == 2 && features.size(1) >= 1, op,
              ": features must be (N, C) with C >= 1, got ", features.sizes());
  const int64_t N = features.size(0);
  TORCH_CHECK(means.dim() == 2 && means.size(0) == N && means.size(1) == 2, op,
              ": means must be (N, 2) = (", N, ", 2), got ", means.sizes());
  TORCH_CHECK(covs.dim() == 2 && covs.size(0) == N && covs.size(1) == 3, op,
              ": covs must be (N, 3) = (", N, ", 3), got ", covs.sizes());
  TORCH_CHECK(opacities.dim() == 1 && opacities.size(0) == N, op,
              ": opacities must be (N,) = (", N, ",), got ", opacities.sizes());
  TORCH_CHECK(batch_ids.dim() == 1 && batch_ids.size(0) == N, op,
              ": batch_ids must be (N,) = (", N, ",), got ", batch_ids.sizes());
  const auto dt = features.scalar_type();
  TORCH_CHECK(dt == at::kFloat || dt == at::kDouble, op,
              ": features must be float32 or float64, got ", dt);
  TORCH_CHECK(means.scalar_type() == dt && covs.scalar_type() == dt &&
                  opacities.scalar_type() == dt,
              op, ": means, covs, opacities and features must share one dtype, got ",
              means.scalar_type(), ", ", covs.scalar_type(), ", ", opacities.scalar_type(), ", ",
              dt);
  TORCH_CHECK(batch_ids.scalar_type() == at::kLong, op, ": batch_ids must be int64, got ",
              batch_ids.scalar_type());
  const std::pair<const char*, const at::Tensor*> named[] = {
      {"covs", &covs}, {"features", &features}, {"opacities", &opacities},
      {"batch_ids", &batch_ids}};
  for (const auto& [name, t] : named) {
    TORCH_CHECK(t->device() == means.device(), op, ": ", name, " must be on ", means.device(),
                " like means, got ", t->device());
  }
  TORCH_CHECK(B >= 1 && H >= 1 && W >= 1, op,
              ": batch_size, height and width must be >= 1, got ", B, ", ", H, ", ", W);
}

// The backward's incoming gradient and the forward's per-pixel state.
inline void check_backward_state(const char* op, const at::Tensor& grad_out,
                                 const at::Tensor& final_T, const at::Tensor& n_contrib,
                                 const at::Tensor& features, int64_t B, int64_t H, int64_t W) {
  const int64_t C = features.size(1);
  const auto dt = features.scalar_type();
  const auto device = features.device();
  TORCH_CHECK(grad_out.dim() == 4 && grad_out.size(0) == B && grad_out.size(1) == C &&
                  grad_out.size(2) == H && grad_out.size(3) == W,
              op, ": grad_out must be (", B, ", ", C, ", ", H, ", ", W, "), got ",
              grad_out.sizes());
  TORCH_CHECK(grad_out.scalar_type() == dt && grad_out.device() == device, op,
              ": grad_out must be a ", dt, " tensor on ", device, ", got ",
              grad_out.scalar_type(), " on ", grad_out.device());
  TORCH_CHECK(final_T.sizes() == at::IntArrayRef({B, H, W}) && final_T.scalar_type() == dt &&
                  final_T.device() == device,
              op, ": final_T must be (B, H, W) = (", B, ", ", H, ", ", W, ") of dtype ", dt,
              " on ", device, ", got ", final_T.sizes(), " ", final_T.scalar_type(), " on ",
              final_T.device());
  TORCH_CHECK(n_contrib.sizes() == at::IntArrayRef({B, H, W}) &&
                  n_contrib.scalar_type() == at::kInt && n_contrib.device() == device,
              op, ": n_contrib must be (B, H, W) int32 = (", B, ", ", H, ", ", W, ") on ", device,
              ", got ", n_contrib.sizes(), " ", n_contrib.scalar_type(), " on ",
              n_contrib.device());
}

}  // namespace gaussian_lss
