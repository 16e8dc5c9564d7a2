// The argument checks of rasterize_bev_gaussians_{forward,backward}, written once: the CPU
// kernel, the CUDA binding and the Meta kernel call them, and the Python wrapper leaves all
// value checks to them (it only checks that tensors are tensors and ints are ints). Sizes are
// read as SymInts, so the same code runs on real tensors and on fake / symbolic ones
// (torch.compile, torch.export) without specialising on N or C.
//
// Error types as Python sees them: a wrong shape, size or value is a ValueError, a wrong
// dtype a TypeError (TORCH_CHECK_VALUE / TORCH_CHECK_TYPE). Messages start with the op and
// backend ("rasterize_bev_gaussians_forward (CPU): ...") and name the argument, what it must
// be and what it was, with shapes and dtypes spelled as Python spells them ((10, 2),
// torch.float32). Device placement is checked relative to `means`; each backend adds its own
// device and size limits, and the value checks (batch-id range, finite means and covs,
// opacities in [0, 1]: first_bad_value below) are made by the kernels as they read the
// values, so no check forces a device sync.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/core/SymInt.h>
#include <c10/util/Exception.h>
#include <c10/util/string_view.h>

#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <sstream>
#include <string>
#include <utility>

#include "rasterize_bev_gaussians_constants.h"

namespace gaussian_lss {

namespace checks_detail {

// "(10, 2)", "(10,)": a shape as Python prints it.
inline std::string shape_str(const at::Tensor& t) {
  std::ostringstream s;
  s << '(';
  const auto sizes = t.sym_sizes();
  for (size_t i = 0; i < sizes.size(); ++i) s << (i ? ", " : "") << sizes[i];
  s << (sizes.size() == 1 ? ",)" : ")");
  return s.str();
}

// "torch.float32": a dtype as Python prints it.
inline std::string dtype_name(at::ScalarType t) {
  switch (t) {
    case at::kFloat: return "torch.float32";
    case at::kDouble: return "torch.float64";
    case at::kHalf: return "torch.float16";
    case at::kBFloat16: return "torch.bfloat16";
    case at::kInt: return "torch.int32";
    case at::kLong: return "torch.int64";
    case at::kShort: return "torch.int16";
    case at::kChar: return "torch.int8";
    case at::kByte: return "torch.uint8";
    case at::kBool: return "torch.bool";
    default: return std::string("torch.") + c10::toString(t);
  }
}

// true when t is exactly (d0, d1) (or (d0,) with d1 < 0); sizes compared as SymInts.
inline bool has_shape(const at::Tensor& t, const c10::SymInt& d0, int64_t d1) {
  if (t.dim() != (d1 < 0 ? 1 : 2) || t.sym_size(0) != d0) return false;
  return d1 < 0 || t.sym_size(1) == d1;
}

}  // namespace checks_detail

// true for "alpha", false for "sum"; anything else is an error naming the value.
inline bool parse_blend(c10::string_view blend, const char* op) {
  const bool alpha = blend == c10::string_view("alpha");
  TORCH_CHECK_VALUE(alpha || blend == c10::string_view("sum"), op,
                    ": blend must be \"alpha\" or \"sum\", got \"",
                    std::string(blend.data(), blend.size()), "\"");
  return alpha;
}

// Shapes and dtypes of the Gaussians, all tensors on the device of `means`, sizes >= 1.
inline void check_gaussian_inputs(const char* op, const at::Tensor& means, const at::Tensor& covs,
                                  const at::Tensor& features, const at::Tensor& opacities,
                                  const at::Tensor& batch_ids, int64_t B, int64_t H, int64_t W) {
  using checks_detail::dtype_name;
  using checks_detail::has_shape;
  using checks_detail::shape_str;
  TORCH_CHECK_VALUE(features.dim() == 2 && features.sym_size(1) >= 1, op,
                    ": features must have shape (N, C) with C >= 1, got ", shape_str(features));
  const c10::SymInt N = features.sym_size(0);
  const std::pair<const char*, const at::Tensor*> rows[] = {
      {"means", &means}, {"covs", &covs}, {"opacities", &opacities}, {"batch_ids", &batch_ids}};
  const int64_t cols[] = {2, 3, -1, -1};
  for (int k = 0; k < 4; ++k) {
    TORCH_CHECK_VALUE(has_shape(*rows[k].second, N, cols[k]), op, ": ", rows[k].first,
                      " must have shape (", N, cols[k] < 0 ? "," : ", ",
                      cols[k] < 0 ? "" : std::to_string(cols[k]), ") (N = ", N,
                      " from features), got ", shape_str(*rows[k].second));
  }
  const auto dt = features.scalar_type();
  TORCH_CHECK_TYPE(dt == at::kFloat || dt == at::kDouble, op,
                   ": features must be float32 or float64, got ", dtype_name(dt));
  for (int k = 0; k < 3; ++k) {
    const at::Tensor& t = *rows[k].second;
    TORCH_CHECK_TYPE(t.scalar_type() == dt, op, ": ", rows[k].first,
                     " must have the dtype of features (", dtype_name(dt), "), got ",
                     dtype_name(t.scalar_type()));
  }
  TORCH_CHECK_TYPE(batch_ids.scalar_type() == at::kLong, op, ": batch_ids must be int64, got ",
                   dtype_name(batch_ids.scalar_type()));
  const std::pair<const char*, const at::Tensor*> named[] = {
      {"covs", &covs}, {"features", &features}, {"opacities", &opacities},
      {"batch_ids", &batch_ids}};
  for (const auto& [name, t] : named) {
    TORCH_CHECK_VALUE(t->device() == means.device(), op, ": ", name,
                      " must be on the device of means (", means.device(), "), got ",
                      t->device());
  }
  const std::pair<const char*, int64_t> dims[] = {
      {"batch_size", B}, {"height", H}, {"width", W}};
  for (const auto& [name, v] : dims)
    TORCH_CHECK_VALUE(v >= 1, op, ": ", name, " must be >= 1, got ", v);
}

// The backward's incoming gradient and the forward's per-pixel state.
inline void check_backward_state(const char* op, const at::Tensor& grad_out,
                                 const at::Tensor& final_T, const at::Tensor& n_contrib,
                                 const at::Tensor& features, int64_t B, int64_t H, int64_t W) {
  using checks_detail::dtype_name;
  using checks_detail::shape_str;
  const c10::SymInt C = features.sym_size(1);
  const auto dt = features.scalar_type();
  const auto device = features.device();
  TORCH_CHECK_VALUE(grad_out.dim() == 4 && grad_out.sym_size(0) == B &&
                        grad_out.sym_size(1) == C && grad_out.sym_size(2) == H &&
                        grad_out.sym_size(3) == W,
                    op, ": grad_out must have shape (", B, ", ", C, ", ", H, ", ", W, "), got ",
                    shape_str(grad_out));
  const std::pair<const char*, const at::Tensor*> maps[] = {{"final_T", &final_T},
                                                            {"n_contrib", &n_contrib}};
  for (const auto& [name, t] : maps)
    TORCH_CHECK_VALUE(t->dim() == 3 && t->sym_size(0) == B && t->sym_size(1) == H &&
                          t->sym_size(2) == W,
                      op, ": ", name, " must have shape (B, H, W) = (", B, ", ", H, ", ", W,
                      "), got ", shape_str(*t));
  TORCH_CHECK_TYPE(grad_out.scalar_type() == dt && final_T.scalar_type() == dt, op,
                   ": grad_out and final_T must have the dtype of features (", dtype_name(dt),
                   "), got ", dtype_name(grad_out.scalar_type()), " and ",
                   dtype_name(final_T.scalar_type()));
  TORCH_CHECK_TYPE(n_contrib.scalar_type() == at::kInt, op, ": n_contrib must be int32, got ",
                   dtype_name(n_contrib.scalar_type()));
  const std::pair<const char*, const at::Tensor*> named[] = {
      {"grad_out", &grad_out}, {"final_T", &final_T}, {"n_contrib", &n_contrib}};
  for (const auto& [name, t] : named)
    TORCH_CHECK_VALUE(t->device() == device, op, ": ", name,
                      " must be on the device of the inputs (", device, "), got ", t->device());
}

// The backward's optional binning (tile_offsets, flatten_ids, row_spans;
// rasterize_bev_gaussians.h): tile_offsets and flatten_ids both or neither, all int32,
// tile_offsets of shape (B, ceil(H / kBinTile), ceil(W / kBinTile)), flatten_ids and row_spans
// 1-D, on the device of the inputs. Returns whether the lists were given. Their values
// (offsets monotone in [0, E], ids in [0, N), the row boxes) are the backend's to check where
// it reads them.
inline bool check_binning(const char* op, const c10::optional<at::Tensor>& tile_offsets,
                          const c10::optional<at::Tensor>& flatten_ids,
                          const c10::optional<at::Tensor>& row_spans,
                          const at::Tensor& features, int64_t B, int64_t H, int64_t W) {
  using checks_detail::dtype_name;
  using checks_detail::shape_str;
  const bool has_offsets = tile_offsets.has_value() && tile_offsets->defined();
  const bool has_ids = flatten_ids.has_value() && flatten_ids->defined();
  TORCH_CHECK_VALUE(has_offsets == has_ids, op,
                    ": tile_offsets and flatten_ids must be given together (a forward's "
                    "binning) or not at all, got only ",
                    has_offsets ? "tile_offsets" : "flatten_ids");
  if (row_spans.has_value() && row_spans->defined()) {
    const at::Tensor& rows = *row_spans;
    TORCH_CHECK_VALUE(rows.dim() == 1, op, ": row_spans must be 1-D, got shape ",
                      shape_str(rows));
    TORCH_CHECK_TYPE(rows.scalar_type() == at::kInt, op, ": row_spans must be int32, got ",
                     dtype_name(rows.scalar_type()));
    TORCH_CHECK_VALUE(rows.device() == features.device(), op,
                      ": row_spans must be on the device of the inputs (", features.device(),
                      "), got ", rows.device());
  }
  if (!has_offsets) return false;
  const at::Tensor& off = *tile_offsets;
  const at::Tensor& ids = *flatten_ids;
  const int64_t ty = (H + kBinTile - 1) / kBinTile, tx = (W + kBinTile - 1) / kBinTile;
  TORCH_CHECK_VALUE(off.dim() == 3 && off.sym_size(0) == B && off.sym_size(1) == ty &&
                        off.sym_size(2) == tx,
                    op, ": tile_offsets must have shape (B, ceil(H / ", kBinTile, "), ceil(W / ",
                    kBinTile, ")) = (", B, ", ", ty, ", ", tx, "), got ", shape_str(off));
  TORCH_CHECK_VALUE(ids.dim() == 1, op, ": flatten_ids must be 1-D, got shape ",
                    shape_str(ids));
  TORCH_CHECK_TYPE(off.scalar_type() == at::kInt && ids.scalar_type() == at::kInt, op,
                   ": tile_offsets and flatten_ids must be int32, got ",
                   dtype_name(off.scalar_type()), " and ", dtype_name(ids.scalar_type()));
  const std::pair<const char*, const at::Tensor*> named[] = {{"tile_offsets", &off},
                                                             {"flatten_ids", &ids}};
  for (const auto& [name, t] : named)
    TORCH_CHECK_VALUE(t->device() == features.device(), op, ": ", name,
                      " must be on the device of the inputs (", features.device(), "), got ",
                      t->device());
  return true;
}

// The error for a batch id outside [0, B), raised by the kernels (which read the ids anyway)
// instead of a value check in Python that would wait for the device.
[[noreturn]] inline void throw_bad_batch_id(const char* op, int64_t B, int64_t index,
                                            int64_t value) {
  TORCH_CHECK_VALUE(false, op, ": batch_ids must lie in [0, batch_size = ", B,
                    "), got batch_ids[", index, "] = ", value);
  std::abort();  // not reached
}

// The value contract of the Gaussians (docs/ops.md, "Input contract"): per Gaussian i, in
// this order, batch_ids[i] in [0, B), means[i] and covs[i] finite, opacities[i] in [0, 1]
// (NaN is not in it). The first offending Gaussian (lowest i, then this order) is reported.
// Each kernel tests it where it reads the values anyway (the CPU kernel in one pass before
// its preparation, the CUDA kernels in their preprocessing, read back with the pair count),
// so the check costs no device synchronisation. Features and grad_out may hold anything:
// NaN / Inf there propagate through the arithmetic like in any linear op. The checks and
// their order are BadValue (rasterize_bev_gaussians_constants.h).

// What is wrong with Gaussian i, kNone when nothing (the contract above).
template <typename T>
inline BadValue first_bad_value(const T* means, const T* covs, const T* opacities,
                                const int64_t* batch_ids, int64_t i, int64_t B) {
  if (batch_ids[i] < 0 || batch_ids[i] >= B) return BadValue::kBatchId;
  if (!(std::isfinite(means[2 * i]) && std::isfinite(means[2 * i + 1])))
    return BadValue::kMeans;
  if (!(std::isfinite(covs[3 * i]) && std::isfinite(covs[3 * i + 1]) &&
        std::isfinite(covs[3 * i + 2])))
    return BadValue::kCovs;
  const T o = opacities[i];
  if (!(o >= T(0) && o <= T(1))) return BadValue::kOpacities;
  return BadValue::kNone;
}

// The error for Gaussian `index` breaking the value contract in the way `what` says; the
// tensors may live on any device (their row is read here, on the error path only).
[[noreturn]] inline void throw_bad_value(const char* op, BadValue what, int64_t index,
                                         const at::Tensor& means, const at::Tensor& covs,
                                         const at::Tensor& opacities,
                                         const at::Tensor& batch_ids, int64_t B) {
  auto row = [&](const at::Tensor& t) {
    const at::Tensor r = t[index].to(at::kCPU, at::kDouble).contiguous().reshape({-1});
    const double* v = r.data_ptr<double>();
    std::ostringstream s;
    s.precision(9);
    s << (r.numel() > 1 ? "(" : "");
    for (int64_t k = 0; k < r.numel(); ++k) s << (k ? ", " : "") << v[k];
    s << (r.numel() > 1 ? ")" : "");
    return s.str();
  };
  switch (what) {
    case BadValue::kBatchId:
      throw_bad_batch_id(op, B, index, batch_ids[index].item<int64_t>());
    case BadValue::kMeans:
      TORCH_CHECK_VALUE(false, op, ": means must be finite, got means[", index, "] = ",
                        row(means));
    case BadValue::kCovs:
      TORCH_CHECK_VALUE(false, op, ": covs must be finite, got covs[", index, "] = ",
                        row(covs));
    case BadValue::kOpacities:
      TORCH_CHECK_VALUE(false, op, ": opacities must lie in [0, 1], got opacities[", index,
                        "] = ", row(opacities));
    case BadValue::kNone:
      break;
  }
  TORCH_CHECK(false, op, ": internal error: no bad value at Gaussian ", index);
}

}  // namespace gaussian_lss
