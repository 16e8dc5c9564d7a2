// Meta kernels of gaussian_lss::rasterize_bev_gaussians_{forward,backward}: the output shapes
// and dtypes without touching data, so that fake tensors (torch.compile, torch.export,
// FakeTensorMode, opcheck) can trace through the op. Sizes are symbolic-friendly (sym_size),
// so dynamic-shape tracing does not specialise on N or C.
#include <ATen/ATen.h>
#include <torch/library.h>

#include "../rasterize_bev_gaussians_checks.h"

namespace gaussian_lss {
namespace meta {
namespace {

constexpr const char* kForwardOp = "rasterize_bev_gaussians_forward (Meta)";
constexpr const char* kBackwardOp = "rasterize_bev_gaussians_backward (Meta)";

// The dtype/shape rules of check_gaussian_inputs, on symbolic sizes.
void check_inputs(const char* op, const at::Tensor& means, const at::Tensor& covs,
                  const at::Tensor& features, const at::Tensor& opacities,
                  const at::Tensor& batch_ids, int64_t B, int64_t H, int64_t W) {
  TORCH_CHECK(features.dim() == 2, op, ": features must be (N, C), got ", features.dim(),
              " dims");
  TORCH_CHECK(means.dim() == 2 && covs.dim() == 2 && opacities.dim() == 1 &&
                  batch_ids.dim() == 1,
              op, ": means (N, 2), covs (N, 3), opacities (N,) and batch_ids (N,) expected");
  const auto dt = features.scalar_type();
  TORCH_CHECK(dt == at::kFloat || dt == at::kDouble, op,
              ": features must be float32 or float64, got ", dt);
  TORCH_CHECK(means.scalar_type() == dt && covs.scalar_type() == dt &&
                  opacities.scalar_type() == dt,
              op, ": means, covs, opacities and features must share one dtype");
  TORCH_CHECK(batch_ids.scalar_type() == at::kLong, op, ": batch_ids must be int64, got ",
              batch_ids.scalar_type());
  TORCH_CHECK(B >= 1 && H >= 1 && W >= 1, op,
              ": batch_size, height and width must be >= 1, got ", B, ", ", H, ", ", W);
}

std::tuple<at::Tensor, at::Tensor, at::Tensor> forward_meta(
    const at::Tensor& means, const at::Tensor& covs, const at::Tensor& features,
    const at::Tensor& opacities, const at::Tensor& batch_ids, int64_t batch_size,
    int64_t height, int64_t width, c10::string_view blend) {
  parse_blend(blend, kForwardOp);
  check_inputs(kForwardOp, means, covs, features, opacities, batch_ids, batch_size, height,
               width);
  const auto opts = features.options();
  const c10::SymInt B(batch_size), H(height), W(width);
  return {at::empty_symint({B, features.sym_size(1), H, W}, opts),
          at::empty_symint({B, H, W}, opts), at::empty_symint({B, H, W}, opts.dtype(at::kInt))};
}

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> backward_meta(
    const at::Tensor& grad_out, const at::Tensor& means, const at::Tensor& covs,
    const at::Tensor& features, const at::Tensor& opacities, const at::Tensor& batch_ids,
    const at::Tensor& final_T, const at::Tensor& n_contrib, int64_t batch_size, int64_t height,
    int64_t width, c10::string_view blend) {
  parse_blend(blend, kBackwardOp);
  check_inputs(kBackwardOp, means, covs, features, opacities, batch_ids, batch_size, height,
               width);
  TORCH_CHECK(grad_out.dim() == 4 && final_T.dim() == 3 && n_contrib.dim() == 3, kBackwardOp,
              ": grad_out (B, C, H, W), final_T and n_contrib (B, H, W) expected");
  TORCH_CHECK(n_contrib.scalar_type() == at::kInt, kBackwardOp,
              ": n_contrib must be int32, got ", n_contrib.scalar_type());
  const auto opts = features.options();
  const c10::SymInt N = features.sym_size(0);
  return {at::empty_symint({N, 2}, opts), at::empty_symint({N, 3}, opts),
          at::empty_symint({N, features.sym_size(1)}, opts), at::empty_symint({N}, opts)};
}

}  // namespace

TORCH_LIBRARY_IMPL(gaussian_lss, Meta, m) {
  m.impl("rasterize_bev_gaussians_forward", TORCH_FN(forward_meta));
  m.impl("rasterize_bev_gaussians_backward", TORCH_FN(backward_meta));
}

}  // namespace meta
}  // namespace gaussian_lss
