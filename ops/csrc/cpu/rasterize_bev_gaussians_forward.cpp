// CPU kernels of gaussian_lss::rasterize_bev_gaussians_forward.
//
//
// The pass works tile by tile (kTile x kTile pixels of one sample) on the intra-op threads,
// one band (a row of tiles) per task: for each Gaussian of the tile's list, in traversal
// order, and each pixel of its filtered footprint inside the tile: alpha, the 1/255 cut, the
// T < 1e-4 stop, and acc[pixel, :] += w f (a pixel-major accumulator that stays in L2), then
// one transposed write of the band into (B, C, H, W). The tile lists it walks and its row
// spans are returned as the op's tile_offsets / flatten_ids / row_spans outputs, for the
// backward.
//
// The band function is compiled for AVX-512, AVX2 and baseline x86-64 and chosen at run
// time. The build passes -ffp-contract=off so that alpha is evaluated the same way here, in
// the backward and in the PyTorch reference (the cut and stop decisions agree bit for bit).
#include <ATen/ATen.h>
#include <torch/library.h>

#include <memory>
#include <type_traits>
#include <vector>

#include "../rasterize_bev_gaussians_checks.h"
#include "rasterize_bev_gaussians_binning.h"
#include "rasterize_bev_gaussians_prepare.h"
#include "rasterize_bev_gaussians_simd.h"

namespace gaussian_lss {
namespace cpu {
namespace {

#ifdef GLSS_X86_DISPATCH
// Band write-out: out[ch * HW + ly * W + tx * 16 + lx] = acc[tx * P * C + (ly * 16 + lx) * C
// + ch] for the th rows of one band of tiles (out points at channel 0, row y0, column 0).
// Loops run channel block -> row -> tile, so each channel plane is written as one
// contiguous, sequential block of th * W floats (full cache lines, few pages at a time);
// the right-edge tile is written with a lane mask.
GLSS_AVX512 void store_band_avx512(const float* acc, int64_t C, float* out, int64_t W,
                                   int64_t HW, int64_t th, int64_t tiles_x) {
  static_assert(kTile == 16, "the AVX-512 transposes assume 16-pixel tile rows");
  const int64_t C16 = C / 16 * 16, tstride = int64_t(kTile) * kTile * C;
  for (int64_t cb = 0; cb < C16; cb += 16)
    for (int64_t ly = 0; ly < th; ++ly)
      for (int64_t tx = 0; tx < tiles_x; ++tx) {
        const int64_t x0 = tx * kTile, tw = std::min<int64_t>(kTile, W - x0);
        const __mmask16 m = static_cast<__mmask16>((1u << tw) - 1u);
        const float* src = acc + tx * tstride + ly * kTile * C + cb;
        __m512 r[16];
        // Lanes past tw of a partial tile are never written (their acc rows are garbage).
        for (int px = 0; px < 16; ++px) r[px] = _mm512_loadu_ps(src + px * C);
        transpose16(r);
        float* dst = out + cb * HW + ly * W + x0;
        for (int c = 0; c < 16; ++c) _mm512_mask_storeu_ps(dst + c * HW, m, r[c]);
      }
  const __m512i idx = lane_offsets(C);
  for (int64_t ch = C16; ch < C; ++ch)
    for (int64_t ly = 0; ly < th; ++ly)
      for (int64_t tx = 0; tx < tiles_x; ++tx) {
        const int64_t x0 = tx * kTile, tw = std::min<int64_t>(kTile, W - x0);
        const __mmask16 m = static_cast<__mmask16>((1u << tw) - 1u);
        _mm512_mask_storeu_ps(
            out + ch * HW + ly * W + x0, m,
            _mm512_i32gather_ps(idx, acc + tx * tstride + ly * kTile * C + ch, 4));
      }
}
GLSS_AVX2 void store_band_avx2(const float* acc, int64_t C, float* out, int64_t W, int64_t HW,
                               int64_t th, int64_t tiles_x) {
  const int64_t C8 = C / 8 * 8, tstride = int64_t(kTile) * kTile * C;
  for (int64_t cb = 0; cb < C8; cb += 8)
    for (int64_t ly = 0; ly < th; ++ly)
      for (int64_t tx = 0; tx < tiles_x; ++tx) {
        const int64_t x0 = tx * kTile, tw = std::min<int64_t>(kTile, W - x0);
        for (int64_t px0 = 0; px0 < tw; px0 += 8) {
          const int64_t n = std::min<int64_t>(8, tw - px0);
          // Rows past tw are read (inside the tile's accumulator) but never stored.
          const float* src = acc + tx * tstride + (ly * kTile + px0) * C + cb;
          __m256 r[8];
          for (int px = 0; px < 8; ++px) r[px] = _mm256_loadu_ps(src + px * C);
          transpose8(r);
          float* dst = out + cb * HW + ly * W + x0 + px0;
          if (n == 8) {
            for (int c = 0; c < 8; ++c) _mm256_storeu_ps(dst + c * HW, r[c]);
          } else {
            const __m256i m = lane_mask8(n);
            for (int c = 0; c < 8; ++c) _mm256_maskstore_ps(dst + c * HW, m, r[c]);
          }
        }
      }
  for (int64_t ch = C8; ch < C; ++ch)
    for (int64_t ly = 0; ly < th; ++ly)
      for (int64_t tx = 0; tx < tiles_x; ++tx) {
        const int64_t x0 = tx * kTile, tw = std::min<int64_t>(kTile, W - x0);
        const float* a = acc + tx * tstride + ly * kTile * C + ch;
        for (int64_t lx = 0; lx < tw; ++lx) out[ch * HW + ly * W + x0 + lx] = a[lx * C];
      }
}
#endif

// ------------------------------------------------------------------------------------------
// Forward

template <typename scalar_t>
struct FwdCtx {
  const Splat<scalar_t>* splats;
  const Binning* bn;
  const scalar_t* feats;
  int64_t C, H, W;
  scalar_t* out;
  scalar_t* final_T;
  int32_t* n_contrib;
};

// Per-thread scratch: the pixel-major accumulators of one band of tiles (tiles_x * P * C)
// and one tile's transmittance / stop / last-position state.
template <typename scalar_t>
struct FwdScratch {
  std::vector<scalar_t> acc, T;
  std::vector<uint8_t> done;
  std::vector<int32_t> last;
  FwdScratch(int64_t C, int64_t tiles_x)
      : acc(tiles_x * kTile * kTile * C), T(kTile * kTile), done(kTile * kTile),
        last(kTile * kTile) {}
};

// Composites one tile into its pixel-major accumulator acc (P x C) and writes the tile's
// final_T and n_contrib; the band driver writes acc out.
template <typename scalar_t, bool kAlpha, int kIsa>
GLSS_INLINE void forward_tile_impl(const FwdCtx<scalar_t>& ctx, int64_t tile,
                                   scalar_t* __restrict acc, FwdScratch<scalar_t>& sc) {
  const Binning& bn = *ctx.bn;
  const int64_t C = ctx.C, H = ctx.H, W = ctx.W;
  const TileGeom g = tile_geom(bn, tile, H, W);
  constexpr int64_t P = kTile * kTile;
  scalar_t* __restrict T = sc.T.data();
  uint8_t* __restrict done = sc.done.data();
  int32_t* __restrict last = sc.last.data();
  // acc is not cleared: a pixel's first contribution stores w f (= 0 + w f), and pixels
  // that got none are zeroed before the write-out (saves a 128 KiB memset per tile).
  std::fill(T, T + P, scalar_t(1));
  std::fill(done, done + P, uint8_t(0));
  std::fill(last, last + P, int32_t(0));

  const scalar_t kMax = static_cast<scalar_t>(kMaxAlpha);
  const scalar_t kMin = static_cast<scalar_t>(kMinAlpha);
  const scalar_t kMinT = static_cast<scalar_t>(kMinTransmittance);
  const scalar_t half = static_cast<scalar_t>(0.5);
  int64_t remaining = g.th * g.tw;
  const int64_t lb = bn.tile_begin[tile], le = bn.tile_begin[tile + 1];
  const int32_t* spans = bn.spans;
  GLSS_PROF_T(t_loop);
  for (int64_t k = lb; k < le; ++k) {
    if (kAlpha && remaining == 0) break;
    if (k + 2 < le)
      prefetch_entry(ctx.splats, ctx.feats, C, bn.ids[k + 2]);
    const int32_t gi = bn.ids[k];
    const Splat<scalar_t>& s = ctx.splats[gi];
    const scalar_t* __restrict f = ctx.feats + static_cast<int64_t>(gi) * C;
    const int32_t pos1 = static_cast<int32_t>(k - lb + 1);
    const int32_t xa = static_cast<int32_t>(g.x0), xb = static_cast<int32_t>(g.x0 + g.tw - 1);
    const int32_t ra = std::max<int32_t>(s.r0, g.y0);
    const int32_t rb = std::min<int32_t>(s.r1, g.y0 + g.th - 1);
    const int32_t* __restrict sp = spans + 2 * (static_cast<int64_t>(s.span_off) + (ra - s.r0));
    for (int32_t r = ra; r <= rb; ++r, sp += 2) {
      const int32_t lo = std::max(sp[0], xa), hi = std::min(sp[1], xb);
      if (lo > hi) continue;
      const scalar_t dy = static_cast<scalar_t>(r) + half - s.my;
      const int64_t prow = (r - g.y0) * kTile - g.x0;
      for (int32_t c = lo; c <= hi; ++c) {
        const int64_t p = prow + c;
        if (kAlpha && done[p]) continue;
        const scalar_t dx = static_cast<scalar_t>(c) + half - s.mx;
        const scalar_t og = s.o * std::exp(gaussian_power(s, dx, dy));
        const scalar_t alpha = og < kMax ? og : kMax;
        // og >= 1/255 is alpha >= 1/255 (0.99 > 1/255), and also skips a NaN o g (an
        // overflowing d^T conic d far from a thin Gaussian), as the reference does.
        if (!(og >= kMin)) continue;
        scalar_t w;
        if (kAlpha) {
          const scalar_t test_T = T[p] * (scalar_t(1) - alpha);
          if (test_T < kMinT) {
            done[p] = 1;
            --remaining;
            continue;
          }
          w = alpha * T[p];
          T[p] = test_T;
        } else {
          w = alpha;
        }
        if (last[p] == 0) {
          scalar_t* __restrict y = acc + p * C;
          for (int64_t ch = 0; ch < C; ++ch) y[ch] = w * f[ch];
        } else {
          axpy(acc + p * C, f, w, C);
        }
        last[p] = pos1;
      }
    }
  }

  GLSS_PROF_ADD(kTileLoop, t_loop);
  GLSS_PROF_T(t_zero);
  for (int64_t ly = 0; ly < g.th; ++ly)
    for (int64_t lx = 0; lx < g.tw; ++lx)
      if (last[ly * kTile + lx] == 0)
        std::fill(acc + (ly * kTile + lx) * C, acc + (ly * kTile + lx + 1) * C, scalar_t(0));
  GLSS_PROF_ADD(kZero, t_zero);
  const int64_t HW = H * W;
  for (int64_t ly = 0; ly < g.th; ++ly) {
    const int64_t base = g.b * HW + (g.y0 + ly) * W + g.x0;
    for (int64_t lx = 0; lx < g.tw; ++lx) {
      ctx.final_T[base + lx] = kAlpha ? T[ly * kTile + lx] : scalar_t(1);
      ctx.n_contrib[base + lx] = last[ly * kTile + lx];
    }
  }
}

// One band (a row of tiles of one sample): its tiles, then one write-out of the band, so
// that every channel plane receives one contiguous block (see store_band_avx512).
template <typename scalar_t, bool kAlpha, int kIsa>
GLSS_INLINE void forward_band_impl(const FwdCtx<scalar_t>& ctx, int64_t band,
                                   FwdScratch<scalar_t>& sc) {
  const Binning& bn = *ctx.bn;
  const int64_t C = ctx.C, H = ctx.H, W = ctx.W, HW = H * W;
  constexpr int64_t P = kTile * kTile;
  const int64_t b = band / bn.tiles_y, y0 = (band % bn.tiles_y) * kTile;
  const int64_t th = std::min<int64_t>(kTile, H - y0);
  scalar_t* acc = sc.acc.data();
  for (int64_t tx = 0; tx < bn.tiles_x; ++tx)
    forward_tile_impl<scalar_t, kAlpha, kIsa>(ctx, band * bn.tiles_x + tx, acc + tx * P * C, sc);
  GLSS_PROF_T(t_store);
  scalar_t* out = ctx.out + b * C * HW + y0 * W;
#ifdef GLSS_X86_DISPATCH
  if constexpr (kIsa == kIsaAvx512 && std::is_same_v<scalar_t, float>) {
    store_band_avx512(acc, C, out, W, HW, th, bn.tiles_x);
    GLSS_PROF_ADD(kStore, t_store);
    return;
  }
  if constexpr (kIsa == kIsaAvx2 && std::is_same_v<scalar_t, float>) {
    store_band_avx2(acc, C, out, W, HW, th, bn.tiles_x);
    GLSS_PROF_ADD(kStore, t_store);
    return;
  }
#endif
  for (int64_t ch = 0; ch < C; ++ch) {
    scalar_t* __restrict o = out + ch * HW;
    for (int64_t ly = 0; ly < th; ++ly)
      for (int64_t tx = 0; tx < bn.tiles_x; ++tx) {
        const int64_t x0 = tx * kTile, tw = std::min<int64_t>(kTile, W - x0);
        const scalar_t* __restrict a = acc + tx * P * C + ly * kTile * C + ch;
        for (int64_t lx = 0; lx < tw; ++lx) o[ly * W + x0 + lx] = a[lx * C];
      }
  }
  GLSS_PROF_ADD(kStore, t_store);
}

// ISA variants of the band function and the run-time choice between them.

template <typename scalar_t, bool kAlpha>
void forward_band_base(const FwdCtx<scalar_t>& c, int64_t t, FwdScratch<scalar_t>& s) {
  forward_band_impl<scalar_t, kAlpha, kIsaBase>(c, t, s);
}
#ifdef GLSS_X86_DISPATCH
template <typename scalar_t, bool kAlpha>
GLSS_AVX2 void forward_band_avx2(const FwdCtx<scalar_t>& c, int64_t t, FwdScratch<scalar_t>& s) {
  forward_band_impl<scalar_t, kAlpha, kIsaAvx2>(c, t, s);
}
template <typename scalar_t, bool kAlpha>
GLSS_AVX512 void forward_band_avx512(const FwdCtx<scalar_t>& c, int64_t t,
                                     FwdScratch<scalar_t>& s) {
  forward_band_impl<scalar_t, kAlpha, kIsaAvx512>(c, t, s);
}
#endif

template <typename scalar_t, bool kAlpha>
auto forward_band_fn() -> void (*)(const FwdCtx<scalar_t>&, int64_t, FwdScratch<scalar_t>&) {
#ifdef GLSS_X86_DISPATCH
  switch (detect_isa()) {
    case kIsaAvx512: return &forward_band_avx512<scalar_t, kAlpha>;
    case kIsaAvx2: return &forward_band_avx2<scalar_t, kAlpha>;
    default: break;
  }
#endif
  return &forward_band_base<scalar_t, kAlpha>;
}

constexpr const char* kForwardOp = "rasterize_bev_gaussians_forward (CPU)";

// tile_offsets (B, tiles_y, tiles_x) int32: where each tile's list starts in flatten_ids.
at::Tensor tile_offsets_tensor(const Binning& bn, int64_t B) {
  auto off = at::empty({B, bn.tiles_y, bn.tiles_x}, at::TensorOptions().dtype(at::kInt));
  int32_t* o = off.data_ptr<int32_t>();
  for (int64_t t = 0; t < bn.num_tiles; ++t) o[t] = static_cast<int32_t>(bn.tile_begin[t]);
  return off;
}

ForwardResult forward_cpu(const at::Tensor& means_in, const at::Tensor& covs_in,
                          const at::Tensor& features_in, const at::Tensor& opacities_in,
                          const at::Tensor& batch_ids_in, int64_t batch_size, int64_t height,
                          int64_t width, c10::string_view blend) {
  GLSS_PROF_T(t_all);
  GLSS_PROF_T(t_check);
  const bool alpha = parse_blend(blend, kForwardOp);
  check_inputs(kForwardOp, means_in, covs_in, features_in, opacities_in, batch_ids_in,
               batch_size, height, width);
  const auto means = means_in.contiguous(), covs = covs_in.contiguous();
  const auto features = features_in.contiguous(), opacities = opacities_in.contiguous();
  const auto batch_ids = batch_ids_in.contiguous();
  const int64_t N = features.size(0), C = features.size(1);
  const auto fopts = features.options();
  if (N == 0) {
    const int64_t ty = (height + kTile - 1) / kTile, tx = (width + kTile - 1) / kTile;
    return {at::zeros({batch_size, C, height, width}, fopts),
            at::ones({batch_size, height, width}, fopts),
            at::zeros({batch_size, height, width}, fopts.dtype(at::kInt)),
            at::zeros({batch_size, ty, tx}, fopts.dtype(at::kInt)),
            at::empty({0}, fopts.dtype(at::kInt)), at::empty({0}, fopts.dtype(at::kInt))};
  }
  check_gaussian_values(kForwardOp, means, covs, opacities, batch_ids, batch_size);
  GLSS_PROF_ADD(kCheck, t_check);
  GLSS_PROF_T(t_alloc);
  auto out = at::empty({batch_size, C, height, width}, fopts);
  auto final_T = at::empty({batch_size, height, width}, fopts);
  auto n_contrib = at::empty({batch_size, height, width}, fopts.dtype(at::kInt));
  GLSS_PROF_ADD(kAlloc, t_alloc);
  at::Tensor tile_offsets, flatten_ids, row_spans;
  AT_DISPATCH_FLOATING_TYPES(features.scalar_type(), "rasterize_bev_gaussians_forward_cpu", [&] {
    Workspace<scalar_t> prep;
    prepare<scalar_t>(means, covs, opacities, batch_ids, batch_size, height, width, alpha,
                      *prep);
    const std::vector<Splat<scalar_t>>& splats = prep->splats;
    const Binning& bn = prep->bn;
    FwdCtx<scalar_t> ctx{splats.data(),
                         &bn,
                         features.data_ptr<scalar_t>(),
                         C,
                         height,
                         width,
                         out.data_ptr<scalar_t>(),
                         final_T.data_ptr<scalar_t>(),
                         n_contrib.data_ptr<int32_t>()};
    const auto fn = alpha ? forward_band_fn<scalar_t, true>() : forward_band_fn<scalar_t, false>();
    const int64_t tiles_x = bn.tiles_x;
    parallel_tiles(bn.num_tiles / tiles_x, [&] {
      return [&ctx, fn, sc = std::make_shared<FwdScratch<scalar_t>>(C, tiles_x)](int64_t t) {
        fn(ctx, t, *sc);
      };
    });
    tile_offsets = tile_offsets_tensor(bn, batch_size);
    flatten_ids = bn.flatten_ids;
    row_spans = bn.rows;
  });
  GLSS_PROF_ADD(kAll, t_all);
  GLSS_PROF_DUMP("fwd");
  return {out, final_T, n_contrib, tile_offsets, flatten_ids, row_spans};
}
}  // namespace

TORCH_LIBRARY_IMPL(gaussian_lss, CPU, m) {
  m.impl("rasterize_bev_gaussians_forward", TORCH_FN(forward_cpu));
}

}  // namespace cpu
}  // namespace gaussian_lss
