// C++ entry points of the Gaussian BEV splatting op; they call through the dispatcher, so the
// Autograd, CPU and CUDA registrations of `gaussian_lss::rasterize_bev_gaussians_*` apply.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/util/Optional.h>
#include <c10/util/string_view.h>

#include <string>
#include <tuple>

#include "rasterize_bev_gaussians_constants.h"

namespace gaussian_lss {

// The schemas of the two ops, without their namespace: declared under gaussian_lss by
// rasterize_bev_gaussians.cpp (the test suite's CUDA emulation declares them under a namespace
// of its own).
//
// The forward returns, besides the BEV image `out` (B, C, H, W), what the backward needs to
// walk each pixel's compositing order in reverse, all of it plain tensors that every backend
// produces with the same meaning:
//   final_T      (B, H, W) float: transmittance left after the last composited Gaussian
//                ("alpha" blend; all ones for "sum");
//   n_contrib    (B, H, W) int32: 1 + the position, in the list of the pixel's tile, of the
//                last Gaussian composited at the pixel (0 when none was);
//   tile_offsets (B, TY, TX) int32, TY = ceil(H / kBinTile), TX = ceil(W / kBinTile): where
//                each tile's list starts in flatten_ids. Tiles are numbered row-major over
//                (sample, tile row, tile column); tile t's list is flatten_ids[tile_offsets
//                .flatten()[t] : tile_offsets.flatten()[t + 1]] (E for the last tile), so the
//                offsets start at 0 and never decrease (a tile without Gaussians has an
//                empty list);
//   flatten_ids  (E,) int32: the tiles' lists one after the other, each the indices (into
//                the N input Gaussians) of the Gaussians that may reach a pixel of the tile,
//                in the traversal order (sample's Gaussians by descending opacity, ties lower
//                index first, for "alpha"; by index for "sum"). E depends on the data
//                (tile_offsets / flatten_ids are gsplat's isect_offsets / flatten_ids);
//   row_spans    (3 N + 2 R,) int32: the CPU kernel's candidate pixels per Gaussian, so that
//                its backward need not redo the per-Gaussian preprocessing: elements
//                3 i .. 3 i + 2 are (r0, r1, s) for Gaussian i, the first and last pixel row
//                where its 1/255 cut can pass (r0 > r1: it reaches no pixel) and the index
//                of row r0's span; row r's span is the pair at 3 N + 2 (s + r - r0), the
//                first and last column that can pass on that row (first > last: none). R
//                depends on the data. The CUDA kernels test the footprint per pixel and
//                return it empty.
// Which Gaussians a list holds is the backend's
// binning: the CPU kernel drops those whose 1/255 cut misses the tile, the CUDA kernels keep
// every tile of the footprint's bounding rectangle; so E, the lists and the positions in
// n_contrib differ between backends, but each backend's backward walks whatever lists it is
// given. The backward's tile_offsets / flatten_ids are optional (both or neither): without
// them the backend bins again from the inputs, the same lists as its forward, so the same
// gradients; with them, they must be a forward's on the same inputs (the kernels check
// only what memory safety needs: shapes, dtypes, offsets monotone in [0, E], ids in [0, N),
// row boxes and spans inside the grid and the tensor). row_spans is optional too: the CPU
// backward uses a non-empty one with the lists, and recomputes it otherwise.
constexpr const char* kForwardSchema =
    "rasterize_bev_gaussians_forward(Tensor means, Tensor covs, Tensor features, "
    "Tensor opacities, Tensor batch_ids, int batch_size, int height, int width, "
    "str blend) -> (Tensor out, Tensor final_T, Tensor n_contrib, Tensor tile_offsets, "
    "Tensor flatten_ids, Tensor row_spans)";
constexpr const char* kBackwardSchema =
    "rasterize_bev_gaussians_backward(Tensor grad_out, Tensor means, Tensor covs, "
    "Tensor features, Tensor opacities, Tensor batch_ids, Tensor final_T, "
    "Tensor n_contrib, int batch_size, int height, int width, str blend, "
    "Tensor? tile_offsets=None, Tensor? flatten_ids=None, Tensor? row_spans=None) "
    "-> (Tensor grad_means, Tensor grad_covs, Tensor grad_features, Tensor grad_opacities)";

// (out, final_T, n_contrib, tile_offsets, flatten_ids, row_spans): see kForwardSchema.
using ForwardResult =
    std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor>;
// (grad_means, grad_covs, grad_features, grad_opacities).
using BackwardResult = std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor>;

// Calls gaussian_lss::rasterize_bev_gaussians_forward through the dispatcher.
ForwardResult rasterize_bev_gaussians_forward(
    const at::Tensor& means, const at::Tensor& covs, const at::Tensor& features,
    const at::Tensor& opacities, const at::Tensor& batch_ids, int64_t batch_size,
    int64_t height, int64_t width, c10::string_view blend);

// Calls gaussian_lss::rasterize_bev_gaussians_backward through the dispatcher.
BackwardResult rasterize_bev_gaussians_backward(
    const at::Tensor& grad_out, const at::Tensor& means, const at::Tensor& covs,
    const at::Tensor& features, const at::Tensor& opacities, const at::Tensor& batch_ids,
    const at::Tensor& final_T, const at::Tensor& n_contrib, int64_t batch_size, int64_t height,
    int64_t width, c10::string_view blend, const c10::optional<at::Tensor>& tile_offsets,
    const c10::optional<at::Tensor>& flatten_ids, const c10::optional<at::Tensor>& row_spans);

}  // namespace gaussian_lss
