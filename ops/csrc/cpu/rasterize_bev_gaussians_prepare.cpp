// The CPU kernels' preparation: input checks of the CPU backend, then per-Gaussian
// preprocessing, row spans and tile binning (rasterize_bev_gaussians_binning.h), with the
// ISA variants of the per-Gaussian loops.
#include <ATen/ATen.h>

#include <limits>
#include <memory>
#include <mutex>
#include <vector>

#include "../rasterize_bev_gaussians_checks.h"
#include "rasterize_bev_gaussians_prepare.h"
#include "rasterize_bev_gaussians_simd.h"

namespace gaussian_lss {
namespace cpu {

void check_inputs(const char* op, const at::Tensor& means, const at::Tensor& covs,
                  const at::Tensor& features, const at::Tensor& opacities,
                  const at::Tensor& batch_ids, int64_t B, int64_t H, int64_t W) {
  check_gaussian_inputs(op, means, covs, features, opacities, batch_ids, B, H, W);
  TORCH_CHECK(means.device().is_cpu(), op, ": all tensors must be on the CPU, got ",
              means.device());
  TORCH_CHECK(B * ((H + kTile - 1) / kTile) * ((W + kTile - 1) / kTile) <
                  std::numeric_limits<int32_t>::max(),
              op, ": output too large");
}

void check_gaussian_values(const char* op, const at::Tensor& means, const at::Tensor& covs,
                           const at::Tensor& opacities, const at::Tensor& batch_ids, int64_t B) {
  const int64_t N = batch_ids.size(0);
  AT_DISPATCH_FLOATING_TYPES(means.scalar_type(), "rasterize_bev_gaussians_check_values", [&] {
    const scalar_t* m = means.data_ptr<scalar_t>();
    const scalar_t* cv = covs.data_ptr<scalar_t>();
    const scalar_t* op_ = opacities.data_ptr<scalar_t>();
    const int64_t* bid = batch_ids.data_ptr<int64_t>();
    for (int64_t i = 0; i < N; ++i) {
      const BadValue bad = first_bad_value(m, cv, op_, bid, i, B);
      if (bad != BadValue::kNone)
        throw_bad_value(op, bad, i, means, covs, opacities, batch_ids, B);
    }
  });
}

namespace {

// ISA variants of the per-Gaussian preparation (preprocess, then the row spans): the same
// operations in the same order whatever the variant (no FMA contraction: -ffp-contract=off),
// so the same bits; the AVX variants get rounding instructions for floor/ceil.
template <typename scalar_t>
struct PrepRange {
  const scalar_t *m, *cv, *op;
  const int64_t* bid;
  int64_t H, W;
  std::vector<Splat<scalar_t>>* splats;
  std::vector<uint8_t>* keep;
};
template <typename scalar_t>
GLSS_INLINE void preprocess_range_impl(const PrepRange<scalar_t>& p, int64_t i0, int64_t i1) {
  Splat<scalar_t>* splats = p.splats->data();
  uint8_t* keep = p.keep->data();
  for (int64_t i = i0; i < i1; ++i)
    keep[i] = preprocess<scalar_t>(p.m, p.cv, p.op, p.bid, i, p.H, p.W, splats[i]) ? 1 : 0;
}
template <typename scalar_t>
void preprocess_range_base(const PrepRange<scalar_t>& p, int64_t i0, int64_t i1) {
  preprocess_range_impl(p, i0, i1);
}
template <typename scalar_t>
void spans_range_base(std::vector<Splat<scalar_t>>& sp, std::vector<uint8_t>& keep,
                      const int64_t* off, Binning& bn, int64_t i0, int64_t i1) {
  fill_row_spans_range(sp, keep, off, bn, i0, i1);
}
#ifdef GLSS_X86_DISPATCH
template <typename scalar_t>
GLSS_AVX2 void preprocess_range_avx2(const PrepRange<scalar_t>& p, int64_t i0, int64_t i1) {
  preprocess_range_impl(p, i0, i1);
}
template <typename scalar_t>
GLSS_AVX512 void preprocess_range_avx512(const PrepRange<scalar_t>& p, int64_t i0, int64_t i1) {
  preprocess_range_impl(p, i0, i1);
}
template <typename scalar_t>
GLSS_AVX2 void spans_range_avx2(std::vector<Splat<scalar_t>>& sp, std::vector<uint8_t>& keep,
                                const int64_t* off, Binning& bn, int64_t i0, int64_t i1) {
  fill_row_spans_range(sp, keep, off, bn, i0, i1);
}
// span_rows_scalar eight rows at a time: the same IEEE operations in the same order, the
// clamps as masked blends (NaN takes the same side), ceil / floor by roundscale, so the same
// spans.
GLSS_AVX512 void span_rows_avx512(const SpanRows& q, const double* __restrict ys, int32_t n,
                                  int32_t* __restrict lo_out, int32_t* __restrict hi_out) {
  const __m512d mx = _mm512_set1_pd(q.mx), slope = _mm512_set1_pd(q.slope);
  const __m512d h0 = _mm512_set1_pd(q.h0), h1 = _mm512_set1_pd(q.h1);
  const __m512d zero = _mm512_setzero_pd(), one = _mm512_set1_pd(1.0);
  const __m512d tiny = _mm512_set1_pd(1e-6), half = _mm512_set1_pd(0.5);
  const __m512d big = _mm512_set1_pd(1e9), nbig = _mm512_set1_pd(-1e9);
  const __m256i c0 = _mm256_set1_epi32(q.c0), c1 = _mm256_set1_epi32(q.c1);
  const __m256i ones = _mm256_set1_epi32(1);
  for (int32_t j = 0; j < n; j += 8) {
    const __mmask8 live = static_cast<__mmask8>(n - j >= 8 ? 0xff : (1u << (n - j)) - 1u);
    const __m512d y = _mm512_maskz_loadu_pd(live, ys + j);
    const __m512d hw2 = _mm512_sub_pd(h0, _mm512_mul_pd(_mm512_mul_pd(h1, y), y));
    const __mmask8 ok = _mm512_cmp_pd_mask(hw2, zero, _CMP_GE_OQ);
    const __m512d hw = _mm512_sqrt_pd(_mm512_maskz_mov_pd(ok, hw2));
    const __m512d xc = _mm512_mul_pd(slope, y);
    const __m512d pad =
        _mm512_mul_pd(tiny, _mm512_add_pd(_mm512_add_pd(one, _mm512_abs_pd(xc)), hw));
    __m512d a = _mm512_sub_pd(_mm512_add_pd(mx, _mm512_sub_pd(_mm512_sub_pd(xc, hw), pad)), half);
    __m512d b = _mm512_sub_pd(_mm512_add_pd(mx, _mm512_add_pd(_mm512_add_pd(xc, hw), pad)), half);
    // a > -1e9 ? (a < 1e9 ? a : 1e9) : -1e9, and b < 1e9 ? (b > -1e9 ? b : -1e9) : 1e9
    const __mmask8 a_gt = _mm512_cmp_pd_mask(a, nbig, _CMP_GT_OQ);
    const __mmask8 a_lt = _mm512_cmp_pd_mask(a, big, _CMP_LT_OQ);
    a = _mm512_mask_blend_pd(a_gt, nbig, _mm512_mask_blend_pd(a_lt, big, a));
    const __mmask8 b_lt = _mm512_cmp_pd_mask(b, big, _CMP_LT_OQ);
    const __mmask8 b_gt = _mm512_cmp_pd_mask(b, nbig, _CMP_GT_OQ);
    b = _mm512_mask_blend_pd(b_lt, big, _mm512_mask_blend_pd(b_gt, nbig, b));
    const __m256i ca = _mm512_cvttpd_epi32(
        _mm512_roundscale_pd(a, _MM_FROUND_TO_POS_INF | _MM_FROUND_NO_EXC));
    const __m256i fb = _mm512_cvttpd_epi32(
        _mm512_roundscale_pd(b, _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC));
    const __m256i lo = _mm256_max_epi32(c0, ca);
    const __m256i hi =
        _mm256_mask_blend_epi32(ok, _mm256_sub_epi32(lo, ones), _mm256_min_epi32(c1, fb));
    _mm256_mask_storeu_epi32(lo_out + j, live, lo);
    _mm256_mask_storeu_epi32(hi_out + j, live, hi);
  }
}
struct SpanRowsAvx512 {
  void operator()(const SpanRows& q, const double* ys, int32_t n, int32_t* lo,
                  int32_t* hi) const {
    if (n < 4)  // short boxes (the sharp case): a full 8-lane pass costs more (same bits)
      span_rows_scalar(q, ys, n, lo, hi);
    else
      span_rows_avx512(q, ys, n, lo, hi);
  }
};
template <typename scalar_t>
GLSS_AVX512 void spans_range_avx512(std::vector<Splat<scalar_t>>& sp, std::vector<uint8_t>& keep,
                                    const int64_t* off, Binning& bn, int64_t i0, int64_t i1) {
  fill_row_spans_range(sp, keep, off, bn, i0, i1, SpanRowsAvx512());
}
#endif

}  // namespace

template <typename scalar_t>
void prepare_splats(const at::Tensor& means, const at::Tensor& covs,
                    const at::Tensor& opacities, const at::Tensor& batch_ids, int64_t B,
                    int64_t H, int64_t W, Prepared<scalar_t>& prep) {
  const int64_t N = means.size(0);
  std::vector<Splat<scalar_t>>& splats = prep.splats;
  std::vector<uint8_t>& keep = prep.keep;
  Binning& bn = prep.bn;
  splats.resize(N);
  keep.resize(N);
  set_grid(bn, B, H, W);
  const scalar_t* m = means.data_ptr<scalar_t>();
  const scalar_t* cv = covs.data_ptr<scalar_t>();
  const scalar_t* op = opacities.data_ptr<scalar_t>();
  const int64_t* bid = batch_ids.data_ptr<int64_t>();
  GLSS_PROF_T(t_pre);
  auto pre = &preprocess_range_base<scalar_t>;
  auto spans = &spans_range_base<scalar_t>;
#ifdef GLSS_X86_DISPATCH
  switch (detect_isa()) {
    case kIsaAvx512:
      pre = &preprocess_range_avx512<scalar_t>;
      spans = &spans_range_avx512<scalar_t>;
      break;
    case kIsaAvx2:
      pre = &preprocess_range_avx2<scalar_t>;
      spans = &spans_range_avx2<scalar_t>;
      break;
    default: break;
  }
#endif
  const PrepRange<scalar_t> pr{m, cv, op, bid, H, W, &splats, &keep};
  at::parallel_for(0, N, 512, [&](int64_t i0, int64_t i1) { pre(pr, i0, i1); });
  fill_row_spans(splats, keep, bn, spans);
  GLSS_PROF_ADD(kPre, t_pre);
}

template <typename scalar_t>
void prepare_from_rows(const char* op, const at::Tensor& means, const at::Tensor& covs,
                       const at::Tensor& opacities, const at::Tensor& batch_ids, int64_t B,
                       int64_t H, int64_t W, const at::Tensor& rows, Prepared<scalar_t>& prep) {
  const int64_t N = means.size(0);
  const int64_t pairs = rows.numel() - 3 * N;
  TORCH_CHECK_VALUE(pairs >= 0 && pairs % 2 == 0, op, ": row_spans must hold 3 N + 2 R int32 (N = ",
                    N, "), got ", rows.numel());
  const int64_t R = pairs / 2;
  std::vector<Splat<scalar_t>>& splats = prep.splats;
  std::vector<uint8_t>& keep = prep.keep;
  Binning& bn = prep.bn;
  splats.resize(N);
  keep.resize(N);
  set_grid(bn, B, H, W);
  const scalar_t* m = means.data_ptr<scalar_t>();
  const scalar_t* cv = covs.data_ptr<scalar_t>();
  const scalar_t* o = opacities.data_ptr<scalar_t>();
  const int64_t* bid = batch_ids.data_ptr<int64_t>();
  const int32_t* header = rows.data_ptr<int32_t>();
  GLSS_PROF_T(t_pre);
  for (int64_t i = 0; i < N; ++i) {
    const int32_t r0 = header[3 * i], r1 = header[3 * i + 1], off = header[3 * i + 2];
    keep[i] = r0 <= r1 ? 1 : 0;
    if (!keep[i]) continue;
    TORCH_CHECK_VALUE(r0 >= 0 && r1 < H && off >= 0 && off + static_cast<int64_t>(r1 - r0) < R,
                      op, ": row_spans of Gaussian ", i, " (rows ", r0, " to ", r1,
                      ", span ", off, ") do not fit the grid (H = ", H, ") and its ", R,
                      " spans (a forward's row_spans of these inputs)");
    Splat<scalar_t>& s = splats[i];
    const scalar_t sxx = cv[3 * i], sxy = cv[3 * i + 1], syy = cv[3 * i + 2];
    s.mx = m[2 * i];
    s.my = m[2 * i + 1];
    set_conic(s, sxx, sxy, syy, sxx * syy - sxy * sxy);
    s.o = o[i];
    s.batch = static_cast<int32_t>(bid[i]);
    s.r0 = r0;
    s.r1 = r1;
    s.span_off = off;
  }
  bn.rows = rows;
  bn.spans = const_cast<int32_t*>(header) + 3 * N;  // only read
  GLSS_PROF_ADD(kPre, t_pre);
}

template <typename scalar_t>
void prepare(const at::Tensor& means, const at::Tensor& covs, const at::Tensor& opacities,
             const at::Tensor& batch_ids, int64_t B, int64_t H, int64_t W, bool alpha,
             Prepared<scalar_t>& prep) {
  prepare_splats(means, covs, opacities, batch_ids, B, H, W, prep);
  bin_gaussians(prep.splats, prep.keep, B, H, W, alpha, prep.bn);
}

namespace {

// Released preparations kept for reuse (at most kSpares per dtype).
template <typename scalar_t>
class SparePool {
 public:
  static constexpr size_t kSpares = 4;  // e.g. the three BEV scales of one step
  std::unique_ptr<Prepared<scalar_t>> take() {
    std::lock_guard<std::mutex> lock(mu_);
    if (spares_.empty()) return std::make_unique<Prepared<scalar_t>>();
    auto prep = std::move(spares_.back());
    spares_.pop_back();
    return prep;
  }
  void put(std::unique_ptr<Prepared<scalar_t>> prep) {
    prep->bn.flatten_ids = at::Tensor();  // outputs of the call, or tensors it was given
    prep->bn.ids = nullptr;
    prep->bn.rows = at::Tensor();
    prep->bn.spans = nullptr;
    std::lock_guard<std::mutex> lock(mu_);
    if (spares_.size() < kSpares) spares_.push_back(std::move(prep));
  }

 private:
  std::mutex mu_;
  std::vector<std::unique_ptr<Prepared<scalar_t>>> spares_;
};

// Never destroyed: a kernel may still run during static destruction.
template <typename scalar_t>
SparePool<scalar_t>& spare_pool() {
  static auto* pool = new SparePool<scalar_t>();
  return *pool;
}

}  // namespace

template <typename scalar_t>
Workspace<scalar_t>::Workspace() : prep_(spare_pool<scalar_t>().take()) {}

template <typename scalar_t>
Workspace<scalar_t>::~Workspace() {
  spare_pool<scalar_t>().put(std::move(prep_));
}

#define GLSS_INSTANTIATE(T)                                                                  \
  template void prepare_splats<T>(const at::Tensor&, const at::Tensor&, const at::Tensor&,  \
                                  const at::Tensor&, int64_t, int64_t, int64_t,             \
                                  Prepared<T>&);                                            \
  template void prepare<T>(const at::Tensor&, const at::Tensor&, const at::Tensor&,         \
                           const at::Tensor&, int64_t, int64_t, int64_t, bool, Prepared<T>&); \
  template void prepare_from_rows<T>(const char*, const at::Tensor&, const at::Tensor&,     \
                                     const at::Tensor&, const at::Tensor&, int64_t, int64_t, \
                                     int64_t, const at::Tensor&, Prepared<T>&);              \
  template class Workspace<T>;
GLSS_INSTANTIATE(float)
GLSS_INSTANTIATE(double)
#undef GLSS_INSTANTIATE

}  // namespace cpu
}  // namespace gaussian_lss
