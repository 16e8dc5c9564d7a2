// CUDA kernels of gaussian_lss::rasterize_bev_gaussians_{forward,backward}: the thin torch
// side (rasterize_bev_gaussians_binding.h) on CUDA tensors and the current CUDA stream.
// Compiled only when setup.py builds with CUDA (WITH_CUDA).
#include <c10/cuda/CUDAGuard.h>
#include <c10/cuda/CUDAStream.h>
#include <torch/library.h>

#include "rasterize_bev_gaussians_binding.h"

namespace gaussian_lss {
namespace {

struct CudaDevice {
  static constexpr const char* kForwardOp = "rasterize_bev_gaussians_forward (CUDA)";
  static constexpr const char* kBackwardOp = "rasterize_bev_gaussians_backward (CUDA)";
  using Guard = c10::cuda::CUDAGuard;
  static void check_device(const char* op, const at::Tensor& means) {
    TORCH_CHECK(means.is_cuda(), op, ": means must be a CUDA tensor, got ", means.device());
  }
  static cudaStream_t stream(const at::Tensor& means) {
    return c10::cuda::getCurrentCUDAStream(means.device().index()).stream();
  }
};

}  // namespace

TORCH_LIBRARY_IMPL(gaussian_lss, CUDA, m) {
  m.impl("rasterize_bev_gaussians_forward", TORCH_FN(cuda_binding::forward<CudaDevice>));
  m.impl("rasterize_bev_gaussians_backward", TORCH_FN(cuda_binding::backward<CudaDevice>));
}

}  // namespace gaussian_lss
