// CPU kernels of gaussian_lss::rasterize_bev_gaussians_backward.
//
//
// Tile by tile, one band per task, like the forward: the tile's grad_out is gathered
// pixel-major (by its strides); the list is walked in reverse from final_T
// (T_i = T_{i+1} / (1 - a_i)) keeping the scalar s = S_i . grad_out per pixel, so each
// contribution costs one C-long dot product and one C-long axpy. Gradients go to a private
// slot per (tile, Gaussian) entry and are reduced per Gaussian in tile order: no atomics, no
// races, and the same bits whatever the thread count. The tile lists and row spans are the
// forward's (its tile_offsets / flatten_ids / row_spans outputs, handed back as arguments),
// or computed afresh when they are not given (the same ones: the preparation is a pure
// function of the inputs).
//
// The band function is compiled for AVX-512, AVX2 and baseline x86-64 and chosen at run time.
#include <ATen/ATen.h>
#include <torch/library.h>

#include <memory>
#include <string>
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
// Band gather: G[tx * P * C + (ly * 16 + lx) * C + ch] = src[ch * s1 + ly * s2 + tx * 16 + lx]
// (unit stride along x) for the tiles with need[tx]; lanes past the grid edge get 0.
GLSS_AVX512 void load_band_avx512(const float* src, int64_t s1, int64_t s2, int64_t C,
                                  float* G, int64_t W, int64_t th, int64_t tiles_x,
                                  const uint8_t* need) {
  const int64_t C16 = C / 16 * 16, tstride = int64_t(kTile) * kTile * C;
  for (int64_t cb = 0; cb < C16; cb += 16)
    for (int64_t ly = 0; ly < th; ++ly)
      for (int64_t tx = 0; tx < tiles_x; ++tx) {
        if (!need[tx]) continue;
        const int64_t x0 = tx * kTile, tw = std::min<int64_t>(kTile, W - x0);
        const __mmask16 m = static_cast<__mmask16>((1u << tw) - 1u);
        __m512 r[16];
        for (int c = 0; c < 16; ++c)
          r[c] = _mm512_maskz_loadu_ps(m, src + (cb + c) * s1 + ly * s2 + x0);
        transpose16(r);
        float* dst = G + tx * tstride + ly * kTile * C + cb;
        for (int px = 0; px < 16; ++px) _mm512_storeu_ps(dst + px * C, r[px]);
      }
  const __m512i idx = lane_offsets(C);
  for (int64_t ch = C16; ch < C; ++ch)
    for (int64_t ly = 0; ly < th; ++ly)
      for (int64_t tx = 0; tx < tiles_x; ++tx) {
        if (!need[tx]) continue;
        const int64_t x0 = tx * kTile, tw = std::min<int64_t>(kTile, W - x0);
        const __mmask16 m = static_cast<__mmask16>((1u << tw) - 1u);
        _mm512_i32scatter_ps(G + tx * tstride + ly * kTile * C + ch, idx,
                             _mm512_maskz_loadu_ps(m, src + ch * s1 + ly * s2 + x0), 4);
      }
}
GLSS_AVX2 void load_band_avx2(const float* src, int64_t s1, int64_t s2, int64_t C, float* G,
                              int64_t W, int64_t th, int64_t tiles_x, const uint8_t* need) {
  const int64_t C8 = C / 8 * 8, tstride = int64_t(kTile) * kTile * C;
  for (int64_t cb = 0; cb < C8; cb += 8)
    for (int64_t ly = 0; ly < th; ++ly)
      for (int64_t tx = 0; tx < tiles_x; ++tx) {
        if (!need[tx]) continue;
        const int64_t x0 = tx * kTile, tw = std::min<int64_t>(kTile, W - x0);
        for (int64_t px0 = 0; px0 < tw; px0 += 8) {
          const int64_t n = std::min<int64_t>(8, tw - px0);
          const float* row = src + cb * s1 + ly * s2 + x0 + px0;
          __m256 r[8];
          if (n == 8) {
            for (int c = 0; c < 8; ++c) r[c] = _mm256_loadu_ps(row + c * s1);
          } else {  // pixels past the grid edge read as 0 (never walked)
            const __m256i m = lane_mask8(n);
            for (int c = 0; c < 8; ++c) r[c] = _mm256_maskload_ps(row + c * s1, m);
          }
          transpose8(r);
          float* dst = G + tx * tstride + (ly * kTile + px0) * C + cb;
          for (int px = 0; px < 8; ++px) _mm256_storeu_ps(dst + px * C, r[px]);
        }
      }
  for (int64_t ch = C8; ch < C; ++ch)
    for (int64_t ly = 0; ly < th; ++ly)
      for (int64_t tx = 0; tx < tiles_x; ++tx) {
        if (!need[tx]) continue;
        const int64_t x0 = tx * kTile, tw = std::min<int64_t>(kTile, W - x0);
        float* dst = G + tx * tstride + ly * kTile * C + ch;
        for (int64_t lx = 0; lx < tw; ++lx) dst[lx * C] = src[ch * s1 + ly * s2 + x0 + lx];
      }
}
#endif


constexpr int kScalarGrads = 6;  // d/d(mu_x, mu_y, A, B, Cc, o), accumulated in double

template <typename scalar_t>
struct BwdCtx {
  const Splat<scalar_t>* splats;
  const Binning* bn;
  const scalar_t* feats;
  int64_t C, H, W;
  const scalar_t* grad_out;
  int64_t gs0, gs1, gs2, gs3;  // grad_out strides
  const scalar_t* final_T;
  const int32_t* n_contrib;
  const uint8_t* keep;  // (N,): splats[i] is valid
  scalar_t* grad_f;   // (N, C) grad_features: written by each Gaussian's first entry
  scalar_t* part_f;   // (E, C) feature-gradient slots of the other entries (by list position)
  double* part_s;     // (E, kScalarGrads)
  uint8_t* touched;   // (E,)
};

// Per-thread scratch for one band of tiles: grad_out pixel-major (tiles_x * P * C) and the
// per-pixel walk state.
template <typename scalar_t>
struct BwdScratch {
  std::vector<scalar_t> G, T, S;
  std::vector<int32_t> nc, kmax;
  std::vector<uint8_t> need;
  BwdScratch(int64_t C, int64_t tiles_x)
      : G(tiles_x * kTile * kTile * C), T(tiles_x * kTile * kTile),
        S(tiles_x * kTile * kTile), nc(tiles_x * kTile * kTile), kmax(tiles_x),
        need(tiles_x) {}
};

// Reads the tile's final_T / n_contrib; returns how many list entries the walk must visit
// (entries past the last composited one of every pixel are marked untouched here).
template <typename scalar_t>
GLSS_INLINE int32_t backward_tile_setup(const BwdCtx<scalar_t>& ctx, int64_t tile,
                                        scalar_t* __restrict T, scalar_t* __restrict S,
                                        int32_t* __restrict nc) {
  const Binning& bn = *ctx.bn;
  const int64_t H = ctx.H, W = ctx.W, HW = H * W;
  const TileGeom g = tile_geom(bn, tile, H, W);
  const int64_t lb = bn.tile_begin[tile], le = bn.tile_begin[tile + 1];
  if (lb == le) return 0;
  int32_t kmax = 0;
  for (int64_t ly = 0; ly < g.th; ++ly) {
    const int64_t base = g.b * HW + (g.y0 + ly) * W + g.x0;
    for (int64_t lx = 0; lx < g.tw; ++lx) {
      const int64_t p = ly * kTile + lx;
      T[p] = ctx.final_T[base + lx];
      S[p] = scalar_t(0);
      nc[p] = ctx.n_contrib[base + lx];
      kmax = std::max(kmax, nc[p]);
    }
  }
  kmax = std::min<int32_t>(kmax, static_cast<int32_t>(le - lb));
  for (int64_t k = lb + kmax; k < le; ++k) ctx.touched[k] = 0;
  return kmax;
}

// Reverse walk of the first kmax entries of the tile's list over its pixel-major grad_out G.
// Entry k (a position in the lists) has its private slots part_f[k], part_s[k]; a
// Gaussian's first entry (its lowest position, i.e. its lowest tile) accumulates its feature
// gradient straight into grad_features[gi] instead (no other entry writes that row before
// the reduction).
template <typename scalar_t, bool kAlpha, int kIsa>
GLSS_INLINE void backward_tile_walk(const BwdCtx<scalar_t>& ctx, int64_t tile, int32_t kmax,
                                    const scalar_t* __restrict G, scalar_t* __restrict T,
                                    scalar_t* __restrict S, const int32_t* __restrict nc) {
  const Binning& bn = *ctx.bn;
  const int64_t C = ctx.C, H = ctx.H, W = ctx.W;
  const TileGeom g = tile_geom(bn, tile, H, W);
  const int64_t lb = bn.tile_begin[tile];
  const int32_t* spans = bn.spans;
  const scalar_t kMax = static_cast<scalar_t>(kMaxAlpha);
  const scalar_t kMin = static_cast<scalar_t>(kMinAlpha);
  const scalar_t half = static_cast<scalar_t>(0.5);
  for (int64_t k = lb + kmax - 1; k >= lb; --k) {
    if (k - 2 >= lb) prefetch_entry(ctx.splats, ctx.feats, C, bn.ids[k - 2]);
    const int64_t e = k;
    const int32_t gi = bn.ids[k];
    if (!ctx.keep[gi]) {  // reaches no pixel (only in lists not made by this backend)
      ctx.touched[e] = 0;
      continue;
    }
    const Splat<scalar_t>& s = ctx.splats[gi];
    const scalar_t* __restrict f = ctx.feats + static_cast<int64_t>(gi) * C;
    const bool first = bn.first_slot[gi] == e;
    scalar_t* __restrict pf = first ? ctx.grad_f + static_cast<int64_t>(gi) * C
                                    : ctx.part_f + e * C;
    const int32_t pos = static_cast<int32_t>(k - lb);
    bool any = false;
    double gmx = 0, gmy = 0, gA = 0, gB = 0, gC = 0, go = 0;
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
        if (pos >= nc[p]) continue;
        const scalar_t dx = static_cast<scalar_t>(c) + half - s.mx;
        const scalar_t gval = std::exp(gaussian_power(s, dx, dy));
        const scalar_t og = s.o * gval;
        const scalar_t alpha = og < kMax ? og : kMax;
        // og >= 1/255 is alpha >= 1/255 (0.99 > 1/255), and also skips a NaN o g (an
        // overflowing d^T conic d far from a thin Gaussian), as the reference does.
        if (!(og >= kMin)) continue;
        if (!any) {
          std::fill(pf, pf + C, scalar_t(0));
          any = true;
        }
        const scalar_t* __restrict gp = G + p * C;
        const scalar_t fg = dot_isa<kIsa>(f, gp, C);
        scalar_t w, ga;
        if (kAlpha) {
          const scalar_t one_minus = scalar_t(1) - alpha;
          const scalar_t Ti = T[p] / one_minus;  // T before this Gaussian
          T[p] = Ti;
          w = alpha * Ti;
          ga = Ti * fg - S[p] / one_minus;
          S[p] += fg * w;
        } else {
          w = alpha;
          ga = fg;
        }
        axpy(pf, gp, w, C);
        if (!(og > kMax)) {  // at the clamp alpha is constant: no gradient to o or g
          go += static_cast<double>(ga) * gval;
          const double gp_pow = static_cast<double>(ga) * s.o * gval;  // dL/dpower
          const double ddx = dx, ddy = dy;
          gmx += gp_pow * (s.dA * ddx + s.dB * ddy);
          gmy += gp_pow * (s.dB * ddx + s.dC * ddy);
          gA += gp_pow * (-0.5 * ddx * ddx);
          gB += gp_pow * (-ddx * ddy);
          gC += gp_pow * (-0.5 * ddy * ddy);
        }
      }
    }
    ctx.touched[e] = any ? 1 : 0;
    if (any) {
      double* ps = ctx.part_s + e * kScalarGrads;
      ps[0] = gmx;
      ps[1] = gmy;
      ps[2] = gA;
      ps[3] = gB;
      ps[4] = gC;
      ps[5] = go;
    }
  }
}

// One band of tiles: per-tile setup, one gather of the band's grad_out (only tiles that
// have something to walk), then the walks.
template <typename scalar_t, bool kAlpha, int kIsa>
GLSS_INLINE void backward_band_impl(const BwdCtx<scalar_t>& ctx, int64_t band,
                                    BwdScratch<scalar_t>& sc) {
  const Binning& bn = *ctx.bn;
  const int64_t C = ctx.C, H = ctx.H, W = ctx.W;
  constexpr int64_t P = kTile * kTile;
  const int64_t tiles_x = bn.tiles_x;
  const int64_t b = band / bn.tiles_y, y0 = (band % bn.tiles_y) * kTile;
  const int64_t th = std::min<int64_t>(kTile, H - y0);
  bool any = false;
  for (int64_t tx = 0; tx < tiles_x; ++tx) {
    sc.kmax[tx] = backward_tile_setup(ctx, band * tiles_x + tx, sc.T.data() + tx * P,
                                      sc.S.data() + tx * P, sc.nc.data() + tx * P);
    sc.need[tx] = sc.kmax[tx] > 0;
    any = any || sc.need[tx];
  }
  if (!any) return;
  GLSS_PROF_T(t_load);
  // Gather grad_out pixel-major (by strides: it may be expanded or non-contiguous).
  scalar_t* G = sc.G.data();
  const scalar_t* src = ctx.grad_out + b * ctx.gs0 + y0 * ctx.gs2;
  bool loaded = false;
#ifdef GLSS_X86_DISPATCH
  if constexpr (kIsa == kIsaAvx512 && std::is_same_v<scalar_t, float>) {
    if (ctx.gs3 == 1) {
      load_band_avx512(src, ctx.gs1, ctx.gs2, C, G, W, th, tiles_x, sc.need.data());
      loaded = true;
    }
  }
  if constexpr (kIsa == kIsaAvx2 && std::is_same_v<scalar_t, float>) {
    if (ctx.gs3 == 1) {
      load_band_avx2(src, ctx.gs1, ctx.gs2, C, G, W, th, tiles_x, sc.need.data());
      loaded = true;
    }
  }
#endif
  if (!loaded) {
    for (int64_t ch = 0; ch < C; ++ch)
      for (int64_t ly = 0; ly < th; ++ly)
        for (int64_t tx = 0; tx < tiles_x; ++tx) {
          if (!sc.need[tx]) continue;
          const int64_t x0 = tx * kTile, tw = std::min<int64_t>(kTile, W - x0);
          const scalar_t* __restrict row = src + ch * ctx.gs1 + ly * ctx.gs2 + x0 * ctx.gs3;
          scalar_t* __restrict dst = G + tx * P * C + ly * kTile * C + ch;
          for (int64_t lx = 0; lx < tw; ++lx) dst[lx * C] = row[lx * ctx.gs3];
        }
  }
  GLSS_PROF_ADD(kStore, t_load);
  for (int64_t tx = 0; tx < tiles_x; ++tx)
    if (sc.need[tx])
      backward_tile_walk<scalar_t, kAlpha, kIsa>(ctx, band * tiles_x + tx, sc.kmax[tx],
                                                 G + tx * P * C, sc.T.data() + tx * P,
                                                 sc.S.data() + tx * P, sc.nc.data() + tx * P);
}

// ISA variants of the band function and the run-time choice between them.

template <typename scalar_t, bool kAlpha>
void backward_band_base(const BwdCtx<scalar_t>& c, int64_t t, BwdScratch<scalar_t>& s) {
  backward_band_impl<scalar_t, kAlpha, kIsaBase>(c, t, s);
}
#ifdef GLSS_X86_DISPATCH
template <typename scalar_t, bool kAlpha>
GLSS_AVX2 void backward_band_avx2(const BwdCtx<scalar_t>& c, int64_t t,
                                  BwdScratch<scalar_t>& s) {
  backward_band_impl<scalar_t, kAlpha, kIsaAvx2>(c, t, s);
}
template <typename scalar_t, bool kAlpha>
GLSS_AVX512 void backward_band_avx512(const BwdCtx<scalar_t>& c, int64_t t,
                                      BwdScratch<scalar_t>& s) {
  backward_band_impl<scalar_t, kAlpha, kIsaAvx512>(c, t, s);
}
#endif

template <typename scalar_t, bool kAlpha>
auto backward_band_fn() -> void (*)(const BwdCtx<scalar_t>&, int64_t, BwdScratch<scalar_t>&) {
#ifdef GLSS_X86_DISPATCH
  switch (detect_isa()) {
    case kIsaAvx512: return &backward_band_avx512<scalar_t, kAlpha>;
    case kIsaAvx2: return &backward_band_avx2<scalar_t, kAlpha>;
    default: break;
  }
#endif
  return &backward_band_base<scalar_t, kAlpha>;
}

constexpr const char* kBackwardOp = "rasterize_bev_gaussians_backward (CPU)";

// The handed-on lists as a Binning (bn's grid set): tile_begin from tile_offsets and E, ids
// pointing into flatten_ids. Checked for what memory safety needs: offsets non-decreasing in
// [0, E], ids in [0, N).
void use_lists(const at::Tensor& tile_offsets, const at::Tensor& flatten_ids, int64_t N,
               Binning& bn) {
  const int64_t E = flatten_ids.numel();
  const int32_t* off = tile_offsets.data_ptr<int32_t>();
  const int32_t* ids = flatten_ids.data_ptr<int32_t>();
  bn.tile_begin.resize(bn.num_tiles + 1);
  int64_t prev = 0;
  for (int64_t t = 0; t < bn.num_tiles; ++t) {
    TORCH_CHECK_VALUE(off[t] >= prev && off[t] <= E, kBackwardOp,
                      ": tile_offsets must be non-decreasing in [0, E = ", E,
                      "] (a forward's binning), got tile_offsets.flatten()[", t, "] = ", off[t],
                      t ? " after " : "", t ? std::to_string(prev) : std::string());
    bn.tile_begin[t] = prev = off[t];
  }
  bn.tile_begin[bn.num_tiles] = E;
  for (int64_t k = 0; k < E; ++k)
    TORCH_CHECK_VALUE(ids[k] >= 0 && ids[k] < N, kBackwardOp,
                      ": flatten_ids must lie in [0, N = ", N, "), got flatten_ids[", k,
                      "] = ", ids[k]);
  bn.flatten_ids = flatten_ids;
  bn.ids = ids;
}

// bn.slot_begin / slots / first_slot: every Gaussian's list positions in increasing order.
void invert_lists(int64_t N, Binning& bn) {
  const int64_t E = bn.tile_begin[bn.num_tiles];
  const int32_t* ids = bn.ids;
  bn.slot_begin.assign(N + 1, 0);
  for (int64_t k = 0; k < E; ++k) ++bn.slot_begin[ids[k] + 1];
  for (int64_t i = 0; i < N; ++i) bn.slot_begin[i + 1] += bn.slot_begin[i];
  bn.slots.resize(E);
  bn.first_slot.assign(N, -1);
  std::vector<int64_t> fill(bn.slot_begin.begin(), bn.slot_begin.end() - 1);
  for (int64_t k = 0; k < E; ++k) {
    const int32_t g = ids[k];
    if (fill[g] == bn.slot_begin[g]) bn.first_slot[g] = static_cast<int32_t>(k);
    bn.slots[fill[g]++] = static_cast<int32_t>(k);
  }
}

BackwardResult backward_cpu(const at::Tensor& grad_out, const at::Tensor& means_in,
                            const at::Tensor& covs_in, const at::Tensor& features_in,
                            const at::Tensor& opacities_in, const at::Tensor& batch_ids_in,
                            const at::Tensor& final_T_in, const at::Tensor& n_contrib_in,
                            int64_t batch_size, int64_t height, int64_t width,
                            c10::string_view blend,
                            const c10::optional<at::Tensor>& tile_offsets_in,
                            const c10::optional<at::Tensor>& flatten_ids_in,
                            const c10::optional<at::Tensor>& row_spans_in) {
  GLSS_PROF_T(t_all);
  const bool alpha = parse_blend(blend, kBackwardOp);
  check_inputs(kBackwardOp, means_in, covs_in, features_in, opacities_in, batch_ids_in,
               batch_size, height, width);
  check_backward_state(kBackwardOp, grad_out, final_T_in, n_contrib_in, features_in, batch_size,
                       height, width);
  const bool given = check_binning(kBackwardOp, tile_offsets_in, flatten_ids_in, row_spans_in,
                                   features_in, batch_size, height, width);
  // The forward's row spans are used with its lists (an empty one, e.g. CUDA's: recomputed).
  const bool given_rows = given && row_spans_in.has_value() && row_spans_in->defined() &&
                          row_spans_in->numel() > 0;
  const int64_t N = features_in.size(0), C = features_in.size(1);
  const auto means = means_in.contiguous(), covs = covs_in.contiguous();
  const auto features = features_in.contiguous(), opacities = opacities_in.contiguous();
  const auto batch_ids = batch_ids_in.contiguous();
  const auto final_T = final_T_in.contiguous();
  const auto n_contrib = n_contrib_in.contiguous();
  const auto tile_offsets = given ? tile_offsets_in->contiguous() : at::Tensor();
  const auto flatten_ids = given ? flatten_ids_in->contiguous() : at::Tensor();
  const auto row_spans = given_rows ? row_spans_in->contiguous() : at::Tensor();
  const auto fopts = features.options();
  auto grad_means = at::empty({N, 2}, fopts);
  auto grad_covs = at::empty({N, 3}, fopts);
  auto grad_features = at::empty({N, C}, fopts);
  auto grad_opac = at::empty({N}, fopts);
  if (N == 0) {
    TORCH_CHECK_VALUE(!given || flatten_ids.numel() == 0, kBackwardOp,
                      ": flatten_ids must be empty for N = 0, got ", flatten_ids.numel(),
                      " ids");
    return {grad_means, grad_covs, grad_features, grad_opac};
  }
  check_gaussian_values(kBackwardOp, means, covs, opacities, batch_ids, batch_size);

  AT_DISPATCH_FLOATING_TYPES(features.scalar_type(), "rasterize_bev_gaussians_backward_cpu", [&] {
    Workspace<scalar_t> prep;
    Binning& bn = prep->bn;
    if (given) {  // the forward's lists, and its row spans (or those from the inputs)
      if (given_rows)
        prepare_from_rows<scalar_t>(kBackwardOp, means, covs, opacities, batch_ids, batch_size,
                                    height, width, row_spans, *prep);
      else
        prepare_splats<scalar_t>(means, covs, opacities, batch_ids, batch_size, height, width,
                                 *prep);
      use_lists(tile_offsets, flatten_ids, N, bn);
    } else {  // bins afresh: the forward's lists again
      prepare<scalar_t>(means, covs, opacities, batch_ids, batch_size, height, width, alpha,
                        *prep);
    }
    GLSS_PROF_T(t_inv);
    invert_lists(N, bn);
    GLSS_PROF_ADD(kInvert, t_inv);
    const std::vector<Splat<scalar_t>>& splats = prep->splats;
    const std::vector<uint8_t>& keep = prep->keep;
    const int64_t E = bn.tile_begin[bn.num_tiles];
    // Left uninitialised: only touched entries are written and read (no E x C memset, and
    // pages of never-touched entries are never faulted in).
    std::unique_ptr<scalar_t[]> part_f(new scalar_t[std::max<int64_t>(E * C, 1)]);
    std::unique_ptr<double[]> part_s(new double[std::max<int64_t>(E * kScalarGrads, 1)]);
    std::vector<uint8_t> touched(E, 0);
    BwdCtx<scalar_t> ctx{splats.data(),
                         &bn,
                         features.data_ptr<scalar_t>(),
                         C,
                         height,
                         width,
                         grad_out.data_ptr<scalar_t>(),
                         grad_out.stride(0),
                         grad_out.stride(1),
                         grad_out.stride(2),
                         grad_out.stride(3),
                         final_T.data_ptr<scalar_t>(),
                         n_contrib.data_ptr<int32_t>(),
                         keep.data(),
                         grad_features.data_ptr<scalar_t>(),
                         part_f.get(),
                         part_s.get(),
                         touched.data()};
    const auto fn =
        alpha ? backward_band_fn<scalar_t, true>() : backward_band_fn<scalar_t, false>();
    GLSS_PROF_T(t_bt);
    const int64_t tiles_x = bn.tiles_x;
    parallel_tiles(bn.num_tiles / tiles_x, [&] {
      return [&ctx, fn, sc = std::make_shared<BwdScratch<scalar_t>>(C, tiles_x)](int64_t t) {
        fn(ctx, t, *sc);
      };
    });

    GLSS_PROF_ADD(kTileLoop, t_bt);
    GLSS_PROF_T(t_red);
    // Fixed-order reduction of the per-entry partials, one Gaussian per iteration, its
    // entries in increasing tile order.
    const scalar_t* cv = covs.data_ptr<scalar_t>();
    scalar_t* gm = grad_means.data_ptr<scalar_t>();
    scalar_t* gc = grad_covs.data_ptr<scalar_t>();
    scalar_t* gf = grad_features.data_ptr<scalar_t>();
    scalar_t* go = grad_opac.data_ptr<scalar_t>();
    const int64_t* sb = bn.slot_begin.data();
    const int32_t* slots = bn.slots.data();
    at::parallel_for(0, N, 64, [&](int64_t i0, int64_t i1) {
      for (int64_t i = i0; i < i1; ++i) {
        scalar_t* gfi = gf + i * C;
        double acc[kScalarGrads] = {0, 0, 0, 0, 0, 0};
        const int64_t j0 = sb[i], j1 = keep[i] ? sb[i + 1] : j0;  // its entries
        // The first entry's feature gradient is already in gfi when it was touched.
        if (j0 == j1 || !touched[slots[j0]]) std::fill(gfi, gfi + C, scalar_t(0));
        for (int64_t j = j0; j < j1; ++j) {
          const int64_t e = slots[j];
          if (!touched[e]) continue;
          if (j != j0) axpy(gfi, part_f.get() + e * C, scalar_t(1), C);
          for (int q = 0; q < kScalarGrads; ++q) acc[q] += part_s[e * kScalarGrads + q];
        }
        gm[2 * i] = static_cast<scalar_t>(acc[0]);
        gm[2 * i + 1] = static_cast<scalar_t>(acc[1]);
        go[i] = static_cast<scalar_t>(acc[5]);
        if (j0 == j1) {  // in no list (or reaches no pixel)
          gc[3 * i] = gc[3 * i + 1] = gc[3 * i + 2] = scalar_t(0);
          continue;
        }
        // Conic (A, B, Cc) = (s_yy, -s_xy, s_xx) / det, det = s_xx s_yy - s_xy^2.
        const double sxx = cv[3 * i], sxy = cv[3 * i + 1], syy = cv[3 * i + 2];
        const double inv = 1.0 / (sxx * syy - sxy * sxy), inv2 = inv * inv;
        const double gA = acc[2], gB = acc[3], gC = acc[4];
        gc[3 * i] = static_cast<scalar_t>(-gA * syy * syy * inv2 + gB * sxy * syy * inv2 +
                                          gC * (inv - sxx * syy * inv2));
        gc[3 * i + 1] = static_cast<scalar_t>(2.0 * gA * syy * sxy * inv2 -
                                              gB * (inv + 2.0 * sxy * sxy * inv2) +
                                              2.0 * gC * sxx * sxy * inv2);
        gc[3 * i + 2] = static_cast<scalar_t>(gA * (inv - sxx * syy * inv2) +
                                              gB * sxy * sxx * inv2 - gC * sxx * sxx * inv2);
      }
    });
    GLSS_PROF_ADD(kReduce, t_red);
  });
  GLSS_PROF_ADD(kAll, t_all);
  GLSS_PROF_DUMP("bwd");
  return {grad_means, grad_covs, grad_features, grad_opac};
}
}  // namespace

TORCH_LIBRARY_IMPL(gaussian_lss, CPU, m) {
  m.impl("rasterize_bev_gaussians_backward", TORCH_FN(backward_cpu));
}

}  // namespace cpu
}  // namespace gaussian_lss
