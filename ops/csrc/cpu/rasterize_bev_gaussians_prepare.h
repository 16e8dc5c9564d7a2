// The CPU kernels' preparation (shared by forward and backward): the CPU backend's input
// checks, and prepare(): per-Gaussian preprocessing, row spans and tile binning, in
// workspaces reused from call to call.
#pragma once

#include <ATen/core/Tensor.h>

#include <cstdint>
#include <memory>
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
  std::vector<uint8_t> keep;  // per Gaussian: 1 when splats[i] is valid (it reaches a pixel)
  Binning bn;
};

// Fills splats, keep, the row spans (bn.rows, bn.spans, bn.gauss_tiles) and the tile grid of bn
// for contiguous CPU inputs: everything but the lists (instantiated for float and double).
template <typename scalar_t>
void prepare_splats(const at::Tensor& means, const at::Tensor& covs,
                    const at::Tensor& opacities, const at::Tensor& batch_ids, int64_t B,
                    int64_t H, int64_t W, Prepared<scalar_t>& prep);

// What the backward's tile walk needs of prepare_splats, from a forward's row_spans output
// (`rows`, contiguous int32): keep and each kept Gaussian's trimmed box from the header, the
// conic from covs (set_conic: the same bits), bn.spans pointing into rows; no preprocessing,
// no span evaluation. The header is checked for what memory safety needs (boxes inside the
// grid, spans inside rows): a ValueError naming `op` otherwise.
template <typename scalar_t>
void prepare_from_rows(const char* op, const at::Tensor& means, const at::Tensor& covs,
                       const at::Tensor& opacities, const at::Tensor& batch_ids, int64_t B,
                       int64_t H, int64_t W, const at::Tensor& rows, Prepared<scalar_t>& prep);

// prepare_splats, then the tile lists (bn.tile_begin, bn.flatten_ids, bn.ids).
template <typename scalar_t>
void prepare(const at::Tensor& means, const at::Tensor& covs, const at::Tensor& opacities,
             const at::Tensor& batch_ids, int64_t B, int64_t H, int64_t W, bool alpha,
             Prepared<scalar_t>& prep);

// A preparation's buffers for the duration of one kernel call. They run to several MB, and
// fresh vectors would page-fault on every call, so released ones are kept (a few per dtype)
// and handed to later calls, contents to be overwritten. Nothing in them outlives the call:
// what the forward hands to the backward is its own output tensors (tile_offsets,
// flatten_ids), so the pool is only buffer reuse.
template <typename scalar_t>
class Workspace {
 public:
  Workspace();
  ~Workspace();
  Workspace(const Workspace&) = delete;
  Workspace& operator=(const Workspace&) = delete;
  Prepared<scalar_t>& operator*() { return *prep_; }
  Prepared<scalar_t>* operator->() { return prep_.get(); }

 private:
  std::unique_ptr<Prepared<scalar_t>> prep_;
};

}  // namespace cpu
}  // namespace gaussian_lss
