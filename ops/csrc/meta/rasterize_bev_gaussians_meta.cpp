// Meta kernel of gaussian_lss::rasterize_bev_gaussians_backward: the gradients' shapes and
// dtypes without touching data, so that fake tensors (torch.compile, torch.export,
// FakeTensorMode, opcheck) can trace through the op. The argument checks are the kernels' own
// (rasterize_bev_gaussians_checks.h, written on SymInts), so a call that fails on a device
// fails the same way while tracing; sizes stay symbolic (no specialisation on N, C or E).
//
// The forward has no C++ Meta kernel: its flatten_ids and row_spans outputs have data-dependent
// lengths, which a C++ Meta kernel cannot create in torch 2.1. Its abstract implementation is
// registered from Python (ops/_meta.py, torch._custom_ops.impl_abstract), which makes E an
// unbacked SymInts of the fake mode's shape environment.
#include <ATen/ATen.h>
#include <torch/library.h>

#include "../rasterize_bev_gaussians.h"
#include "../rasterize_bev_gaussians_checks.h"

namespace gaussian_lss {
namespace meta {
namespace {

constexpr const char* kBackwardOp = "rasterize_bev_gaussians_backward (Meta)";

BackwardResult backward_meta(const at::Tensor& grad_out, const at::Tensor& means,
                             const at::Tensor& covs, const at::Tensor& features,
                             const at::Tensor& opacities, const at::Tensor& batch_ids,
                             const at::Tensor& final_T, const at::Tensor& n_contrib,
                             int64_t batch_size, int64_t height, int64_t width,
                             c10::string_view blend,
                             const c10::optional<at::Tensor>& tile_offsets,
                             const c10::optional<at::Tensor>& flatten_ids,
                             const c10::optional<at::Tensor>& row_spans) {
  parse_blend(blend, kBackwardOp);
  check_gaussian_inputs(kBackwardOp, means, covs, features, opacities, batch_ids, batch_size,
                        height, width);
  check_backward_state(kBackwardOp, grad_out, final_T, n_contrib, features, batch_size, height,
                       width);
  check_binning(kBackwardOp, tile_offsets, flatten_ids, row_spans, features, batch_size, height,
                width);
  const auto opts = features.options();
  const c10::SymInt N = features.sym_size(0);
  return {at::empty_symint({N, 2}, opts), at::empty_symint({N, 3}, opts),
          at::empty_symint({N, features.sym_size(1)}, opts), at::empty_symint({N}, opts)};
}

}  // namespace

TORCH_LIBRARY_IMPL(gaussian_lss, Meta, m) {
  m.impl("rasterize_bev_gaussians_backward", TORCH_FN(backward_meta));
}

}  // namespace meta
}  // namespace gaussian_lss
