// Autocast of gaussian_lss::rasterize_bev_gaussians_forward (torchvision's pattern for its
// ops): inside torch.autocast the op runs in float32, whatever lower precision the region
// produced. The kernels take float32 / float64 only, and under autocast some of the inputs
// typically come out of matmuls / convs in bfloat16 or float16 while others stay float32,
// which the dtype check would reject. So float16 / bfloat16 inputs are cast to float32
// (cached_cast: differentiable, float64 left alone), the op runs below the autocast key, and
// the outputs stay float32, as for the ops in autocast's own float32 list; later autocast
// ops cast them down where they want. The backward op needs no entry: autograd saved the
// float32 tensors, and the casts' backward returns the gradients in the inputs' dtypes.
#include <ATen/autocast_mode.h>
#include <c10/core/impl/LocalDispatchKeySet.h>
#include <torch/library.h>

#include "../rasterize_bev_gaussians.h"

namespace gaussian_lss {
namespace {

template <c10::DispatchKey kKey, c10::DeviceType kDevice>
ForwardResult forward_autocast(
    const at::Tensor& means, const at::Tensor& covs, const at::Tensor& features,
    const at::Tensor& opacities, const at::Tensor& batch_ids, int64_t batch_size,
    int64_t height, int64_t width, c10::string_view blend) {
  c10::impl::ExcludeDispatchKeyGuard no_autocast(kKey);
  auto up = [](const at::Tensor& t) { return at::autocast::cached_cast(at::kFloat, t, kDevice); };
  return rasterize_bev_gaussians_forward(up(means), up(covs), up(features), up(opacities),
                                         batch_ids, batch_size, height, width, blend);
}

}  // namespace

TORCH_LIBRARY_IMPL(gaussian_lss, AutocastCPU, m) {
  m.impl("rasterize_bev_gaussians_forward",
         TORCH_FN((forward_autocast<c10::DispatchKey::AutocastCPU, c10::DeviceType::CPU>)));
}

TORCH_LIBRARY_IMPL(gaussian_lss, AutocastCUDA, m) {
  m.impl("rasterize_bev_gaussians_forward",
         TORCH_FN((forward_autocast<c10::DispatchKey::AutocastCUDA, c10::DeviceType::CUDA>)));
}

}  // namespace gaussian_lss
