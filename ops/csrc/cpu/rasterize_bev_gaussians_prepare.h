// The CPU kernels' preparation (shared by forward and backward): the CPU backend's input
// checks, and prepare(): per-Gaussian preprocessing, row spans and tile binning.
#pragma once

#include <ATen/core/Tensor.h>

#include <cstdint>
#include <vector>

#include "rasterize_bev_gaussians_binning.h"

namespace gaussian_lss {
namespace cpu {

// check_gaussian_inputs (the shared rules) plus the CPU backend's own: CPU tensors, tile ids
// that fit int32.
void check_inputs(const char* op, const at::Tensor& means, const at::Tensor& covs,
                  const at::Tensor& features, const at::Tensor& opacities,
                  const at::Tensor& batch_ids, int64_t B, int64_t H, int64_t W);

// The value contract (first_bad_value in ../rasterize_bev_gaussians_checks.h) on contiguous
// CPU inputs, one pass over the Gaussians: the first offending one is an error naming the
// tensor, the index and the value.
void check_gaussian_values(const char* op, const at::Tensor& means, const at::Tensor& covs,
                           const at::Tensor& opacities, const at::Tensor& batch_ids, int64_t B);

// Preprocessed Gaussians and their binning: a pure function of means, covs, opacities,
// batch_ids, (B, H, W) and the blend mode.
template <typename scalar_t>
struct Prepared {
  std::vector<Splat<scalar_t>> splats;
  Binning bn;
};


// Fills splats and bn for contiguous CPU inputs (instantiated for float and double).
template <typename scalar_t>
void prepare(const at::Tensor& means, const at::Tensor& covs, const at::Tensor& opacities,
             const at::Tensor& batch_ids, int64_t B, int64_t H, int64_t W, bool alpha,
             std::vector<Splat<scalar_t>>& splats, Binning& bn);

}  // namespace cpu
}  // namespace gaussian_lss
