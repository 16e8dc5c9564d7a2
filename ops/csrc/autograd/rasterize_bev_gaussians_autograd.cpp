// Autograd of gaussian_lss::rasterize_bev_gaussians_forward, written once for every backend:
// the forward saves the inputs it needs plus its non-differentiable outputs final_T,
// n_contrib, tile_offsets, flatten_ids and row_spans (plain tensors: the per-pixel state, the
// tile lists and the CPU kernel's row spans, rasterize_bev_gaussians.h), and the backward
// calls the backward op with them through the dispatcher, so each device's backward kernel
// walks the lists its forward composited.
// Double backward is rejected with an explicit error.
#include <torch/autograd.h>
#include <torch/library.h>

#include <string>

#include "../rasterize_bev_gaussians.h"

namespace gaussian_lss {
namespace {

using torch::autograd::AutogradContext;
using torch::autograd::Variable;
using torch::autograd::variable_list;

class RasterizeBackwardFunction
    : public torch::autograd::Function<RasterizeBackwardFunction> {
 public:
  static variable_list forward(AutogradContext* /*ctx*/, const Variable& grad_out,
                               const Variable& means, const Variable& covs,
                               const Variable& features, const Variable& opacities,
                               const Variable& batch_ids, const Variable& final_T,
                               const Variable& n_contrib, int64_t batch_size, int64_t height,
                               int64_t width, const std::string& blend,
                               const c10::optional<at::Tensor>& tile_offsets,
                               const c10::optional<at::Tensor>& flatten_ids,
                               const c10::optional<at::Tensor>& row_spans) {
    at::AutoDispatchBelowADInplaceOrView guard;
    auto grads = rasterize_bev_gaussians_backward(grad_out, means, covs, features, opacities,
                                                  batch_ids, final_T, n_contrib, batch_size,
                                                  height, width, blend, tile_offsets,
                                                  flatten_ids, row_spans);
    return {std::get<0>(grads), std::get<1>(grads), std::get<2>(grads), std::get<3>(grads)};
  }

  static variable_list backward(AutogradContext* /*ctx*/, const variable_list& /*grads*/) {
    TORCH_CHECK(false,
                "rasterize_bev_gaussians: double backward (a gradient of the gradient) is not "
                "supported; the backward op is differentiable only once");
  }
};

class RasterizeFunction : public torch::autograd::Function<RasterizeFunction> {
 public:
  static variable_list forward(AutogradContext* ctx, const Variable& means, const Variable& covs,
                               const Variable& features, const Variable& opacities,
                               const Variable& batch_ids, int64_t batch_size, int64_t height,
                               int64_t width, const std::string& blend) {
    ctx->saved_data["batch_size"] = batch_size;
    ctx->saved_data["height"] = height;
    ctx->saved_data["width"] = width;
    ctx->saved_data["blend"] = blend;
    at::AutoDispatchBelowADInplaceOrView guard;
    auto res = rasterize_bev_gaussians_forward(means, covs, features, opacities, batch_ids,
                                               batch_size, height, width, blend);
    const auto& final_T = std::get<1>(res);
    const auto& n_contrib = std::get<2>(res);
    const auto& tile_offsets = std::get<3>(res);
    const auto& flatten_ids = std::get<4>(res);
    const auto& row_spans = std::get<5>(res);
    ctx->save_for_backward({means, covs, features, opacities, batch_ids, final_T, n_contrib,
                            tile_offsets, flatten_ids, row_spans});
    ctx->mark_non_differentiable({final_T, n_contrib, tile_offsets, flatten_ids, row_spans});
    return {std::get<0>(res), final_T, n_contrib, tile_offsets, flatten_ids, row_spans};
  }

  static variable_list backward(AutogradContext* ctx, const variable_list& grad_outputs) {
    const auto saved = ctx->get_saved_variables();
    const Variable& grad_out = grad_outputs[0];
    variable_list result(9);  // one per forward input; non-tensor ones stay undefined
    if (!grad_out.defined()) return result;
    const auto grads = RasterizeBackwardFunction::apply(
        grad_out, saved[0], saved[1], saved[2], saved[3], saved[4], saved[5], saved[6],
        ctx->saved_data["batch_size"].toInt(), ctx->saved_data["height"].toInt(),
        ctx->saved_data["width"].toInt(), ctx->saved_data["blend"].toStringRef(),
        c10::optional<at::Tensor>(saved[7]), c10::optional<at::Tensor>(saved[8]),
        c10::optional<at::Tensor>(saved[9]));
    for (int i = 0; i < 4; ++i) result[i] = grads[i];
    return result;
  }
};

ForwardResult forward_autograd(
    const at::Tensor& means, const at::Tensor& covs, const at::Tensor& features,
    const at::Tensor& opacities, const at::Tensor& batch_ids, int64_t batch_size,
    int64_t height, int64_t width, c10::string_view blend) {
  auto res = RasterizeFunction::apply(means, covs, features, opacities, batch_ids, batch_size,
                                      height, width, std::string(blend));
  return {res[0], res[1], res[2], res[3], res[4], res[5]};
}

BackwardResult backward_autograd(
    const at::Tensor& grad_out, const at::Tensor& means, const at::Tensor& covs,
    const at::Tensor& features, const at::Tensor& opacities, const at::Tensor& batch_ids,
    const at::Tensor& final_T, const at::Tensor& n_contrib, int64_t batch_size, int64_t height,
    int64_t width, c10::string_view blend, const c10::optional<at::Tensor>& tile_offsets,
    const c10::optional<at::Tensor>& flatten_ids, const c10::optional<at::Tensor>& row_spans) {
  auto res = RasterizeBackwardFunction::apply(grad_out, means, covs, features, opacities,
                                              batch_ids, final_T, n_contrib, batch_size, height,
                                              width, std::string(blend), tile_offsets,
                                              flatten_ids, row_spans);
  return {res[0], res[1], res[2], res[3]};
}

}  // namespace

TORCH_LIBRARY_IMPL(gaussian_lss, Autograd, m) {
  m.impl("rasterize_bev_gaussians_forward", TORCH_FN(forward_autograd));
  m.impl("rasterize_bev_gaussians_backward", TORCH_FN(backward_autograd));
}

}  // namespace gaussian_lss
