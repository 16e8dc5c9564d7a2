// Test-only torch registration of the CUDA emulation (README.md): the ops
// gaussian_lss_emulated::rasterize_bev_gaussians_{forward,backward}, with the schemas of
// gaussian_lss, run the CUDA launchers (compiled from ops/csrc/cuda/*.cu against the
// emulation's include/) on CPU tensors, through the same torch side as the CUDA build
// (ops/csrc/cuda/rasterize_bev_gaussians_binding.h). set_schedule(order) picks the order in
// which each block's threads are scheduled (0 ascending, 1 descending).
#include <torch/library.h>

#include "cuda/rasterize_bev_gaussians_binding.h"

namespace gaussian_lss {
namespace {

struct EmulatedDevice {
  static constexpr const char* kForwardOp = "rasterize_bev_gaussians_forward (CUDA emulation)";
  static constexpr const char* kBackwardOp = "rasterize_bev_gaussians_backward (CUDA emulation)";
  struct Guard {
    explicit Guard(c10::Device) {}
  };
  static void check_device(const char* op, const at::Tensor& means) {
    TORCH_CHECK(means.device().is_cpu(), op,
                ": the CUDA emulation runs on CPU tensors, got ", means.device());
  }
  // The emulated device has one in-order queue that is always drained (cuda_emulation.h).
  static cudaStream_t stream(const at::Tensor&) { return nullptr; }
};

void set_schedule(int64_t order) {
  TORCH_CHECK_VALUE(order == 0 || order == 1,
                    "set_schedule: order must be 0 (ascending) or 1 (descending), got ", order);
  glss_emu::set_schedule(static_cast<int>(order));
}

}  // namespace

TORCH_LIBRARY(gaussian_lss_emulated, m) {
  m.def(kForwardSchema);
  m.def(kBackwardSchema);
  m.def("set_schedule(int order) -> ()", &set_schedule);
}

TORCH_LIBRARY_IMPL(gaussian_lss_emulated, CPU, m) {
  m.impl("rasterize_bev_gaussians_forward", TORCH_FN(cuda_binding::forward<EmulatedDevice>));
  m.impl("rasterize_bev_gaussians_backward", TORCH_FN(cuda_binding::backward<EmulatedDevice>));
}

}  // namespace gaussian_lss
