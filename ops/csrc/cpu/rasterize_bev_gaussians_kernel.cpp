// CPU kernels of gaussian_lss::rasterize_bev_gaussians_{forward,backward}.
//
// Both passes work tile by tile (kTile x kTile pixels of one sample) on the intra-op threads:
//   forward:  for each Gaussian of the tile's list, in traversal order, and each pixel of its
//             filtered footprint inside the tile: alpha, the 1/255 cut, the T < 1e-4 stop,
//             and acc[pixel, :] += w f (a pixel-major accumulator that stays in L2), then one
//             transposed write into (B, C, H, W).
//   backward: the tile's grad_out is gathered pixel-major (by its strides); the list is
//             walked in reverse from final_T (T_i = T_{i+1} / (1 - a_i)) keeping the scalar
//             s = S_i . grad_out per pixel, so each contribution costs one C-long dot product
//             and one C-long axpy. Gradients go to a private slot per (tile, Gaussian) entry
//             and are reduced per Gaussian in entry order: no atomics, no races, and the same
//             bits whatever the thread count.
// The hot per-tile functions are compiled for AVX-512, AVX2 and baseline x86-64 and chosen at
// run time. The build passes -ffp-contract=off so that alpha is evaluated the same way here,
// in the backward and in the PyTorch reference (the cut and stop decisions agree bit for bit).
#include <ATen/ATen.h>
#include <torch/library.h>

#include <cstdlib>
#include <cstring>
#include <memory>
#include <mutex>
#include <type_traits>
#include <string>

#include "../rasterize_bev_gaussians_checks.h"
#include "rasterize_bev_gaussians_cpu.h"


#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__)
#include <immintrin.h>
#endif

namespace gaussian_lss {
namespace cpu {
namespace {

#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__)
#define GLSS_X86_DISPATCH 1
#define GLSS_INLINE inline __attribute__((always_inline))
#else
#define GLSS_INLINE inline
#endif

enum Isa : int { kIsaBase = 0, kIsaAvx2 = 1, kIsaAvx512 = 2 };

#ifdef GLSS_X86_DISPATCH
#define GLSS_AVX2 __attribute__((target("avx2,fma")))
#define GLSS_AVX512 __attribute__((target("avx512f,avx512vl,avx512bw,avx512dq,avx2,fma")))

// Tile transposes for full-width (16-pixel) float tiles: one 16-lane gather or scatter per
// (channel, tile row) instead of 16 scalar moves.
GLSS_AVX512 GLSS_INLINE __m512i lane_offsets(int64_t C) {
  return _mm512_mullo_epi32(
      _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15),
      _mm512_set1_epi32(static_cast<int32_t>(C)));
}
// In-register transpose of a 16 x 16 float block (r[i][j] -> r[j][i]).
GLSS_AVX512 GLSS_INLINE void transpose16(__m512 r[16]) {
  __m512 t[16];
  for (int i = 0; i < 8; ++i) {
    t[2 * i] = _mm512_unpacklo_ps(r[2 * i], r[2 * i + 1]);
    t[2 * i + 1] = _mm512_unpackhi_ps(r[2 * i], r[2 * i + 1]);
  }
  // r[4i + j], 128-bit lane l, now holds rows 4i..4i+3 of column 4l + j.
  for (int i = 0; i < 4; ++i) {
    const __m512d a0 = _mm512_castps_pd(t[4 * i]), a1 = _mm512_castps_pd(t[4 * i + 1]);
    const __m512d a2 = _mm512_castps_pd(t[4 * i + 2]), a3 = _mm512_castps_pd(t[4 * i + 3]);
    r[4 * i] = _mm512_castpd_ps(_mm512_unpacklo_pd(a0, a2));
    r[4 * i + 1] = _mm512_castpd_ps(_mm512_unpackhi_pd(a0, a2));
    r[4 * i + 2] = _mm512_castpd_ps(_mm512_unpacklo_pd(a1, a3));
    r[4 * i + 3] = _mm512_castpd_ps(_mm512_unpackhi_pd(a1, a3));
  }
  for (int j = 0; j < 4; ++j) {
    const __m512 u0 = _mm512_shuffle_f32x4(r[j], r[4 + j], 0x44);
    const __m512 u1 = _mm512_shuffle_f32x4(r[j], r[4 + j], 0xEE);
    const __m512 u2 = _mm512_shuffle_f32x4(r[8 + j], r[12 + j], 0x44);
    const __m512 u3 = _mm512_shuffle_f32x4(r[8 + j], r[12 + j], 0xEE);
    t[j] = _mm512_shuffle_f32x4(u0, u2, 0x88);       // column j
    t[4 + j] = _mm512_shuffle_f32x4(u0, u2, 0xDD);   // column 4 + j
    t[8 + j] = _mm512_shuffle_f32x4(u1, u3, 0x88);   // column 8 + j
    t[12 + j] = _mm512_shuffle_f32x4(u1, u3, 0xDD);  // column 12 + j
  }
  for (int i = 0; i < 16; ++i) r[i] = t[i];
}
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

// The AVX2 versions of the band write-out and gather: the same loops over 8-channel blocks
// and 8-pixel halves of a tile row, with 8 x 8 in-register transposes; channels past the last
// multiple of 8 go element by element. (The generic element-by-element copy of the whole band
// was 5-7x slower: 16-float pieces scattered over the channel planes, one float at a time.)
GLSS_AVX2 GLSS_INLINE void transpose8(__m256 r[8]) {
  __m256 t[8];
  for (int i = 0; i < 4; ++i) {
    t[2 * i] = _mm256_unpacklo_ps(r[2 * i], r[2 * i + 1]);
    t[2 * i + 1] = _mm256_unpackhi_ps(r[2 * i], r[2 * i + 1]);
  }
  __m256 u[8];
  for (int h = 0; h < 2; ++h) {  // rows 0-3, then rows 4-7
    const __m256 a0 = t[4 * h], a1 = t[4 * h + 1], a2 = t[4 * h + 2], a3 = t[4 * h + 3];
    u[4 * h] = _mm256_shuffle_ps(a0, a2, _MM_SHUFFLE(1, 0, 1, 0));
    u[4 * h + 1] = _mm256_shuffle_ps(a0, a2, _MM_SHUFFLE(3, 2, 3, 2));
    u[4 * h + 2] = _mm256_shuffle_ps(a1, a3, _MM_SHUFFLE(1, 0, 1, 0));
    u[4 * h + 3] = _mm256_shuffle_ps(a1, a3, _MM_SHUFFLE(3, 2, 3, 2));
  }
  for (int j = 0; j < 4; ++j) {
    r[j] = _mm256_permute2f128_ps(u[j], u[4 + j], 0x20);
    r[4 + j] = _mm256_permute2f128_ps(u[j], u[4 + j], 0x31);
  }
}
GLSS_AVX2 GLSS_INLINE __m256i lane_mask8(int64_t n) {  // lanes < n set
  return _mm256_cmpgt_epi32(_mm256_set1_epi32(static_cast<int32_t>(n)),
                            _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7));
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

// Prefetches the splat and feature row of the list entry `ahead` positions further on (the
// list order is the traversal order, not memory order, so these loads would miss).
template <typename scalar_t>
GLSS_INLINE void prefetch_entry(const Splat<scalar_t>* splats, const scalar_t* feats,
                                int64_t C, int32_t gi) {
  const char* sp = reinterpret_cast<const char*>(splats + gi);
  for (size_t o = 0; o < sizeof(Splat<scalar_t>); o += 64) __builtin_prefetch(sp + o);
  const char* fp = reinterpret_cast<const char*>(feats + static_cast<int64_t>(gi) * C);
  for (int64_t o = 0; o < C * static_cast<int64_t>(sizeof(scalar_t)); o += 64)
    __builtin_prefetch(fp + o);
}

template <typename T>
GLSS_INLINE void axpy(T* __restrict y, const T* __restrict x, T a, int64_t n) {
  for (int64_t i = 0; i < n; ++i) y[i] += a * x[i];
}

// Dot product with a fixed number of partial sums (vectorisable without reassociation, and
// the summation order is fixed, so results are reproducible).
template <typename T>
GLSS_INLINE T dot(const T* __restrict x, const T* __restrict y, int64_t n) {
  constexpr int kLanes = 64 / sizeof(T) * 2;
  T part[kLanes] = {};
  int64_t i = 0;
  for (; i + kLanes <= n; i += kLanes)
    for (int j = 0; j < kLanes; ++j) part[j] += x[i + j] * y[i + j];
  T tail = 0;
  for (; i < n; ++i) tail += x[i] * y[i];
  for (int w = kLanes / 2; w >= 1; w /= 2)
    for (int j = 0; j < w; ++j) part[j] += part[j + w];
  return part[0] + tail;
}

#ifdef GLSS_X86_DISPATCH
// dot() for float with AVX-512, the same operations in the same order (two 16-lane partial
// sums, the same halving tree, the tail added last), so the same bits; GCC spilled the
// generic version's partial sums to the stack for the tree. Not always_inline (see Bits).
GLSS_AVX512 inline float dot_avx512(const float* __restrict x, const float* __restrict y,
                                    int64_t n) {
  __m512 p0 = _mm512_setzero_ps(), p1 = _mm512_setzero_ps();
  int64_t i = 0;
  for (; i + 32 <= n; i += 32) {
    p0 = _mm512_add_ps(p0, _mm512_mul_ps(_mm512_loadu_ps(x + i), _mm512_loadu_ps(y + i)));
    p1 = _mm512_add_ps(p1,
                       _mm512_mul_ps(_mm512_loadu_ps(x + i + 16), _mm512_loadu_ps(y + i + 16)));
  }
  float tail = 0;
  for (; i < n; ++i) tail += x[i] * y[i];
  const __m512 q = _mm512_add_ps(p0, p1);                                         // w = 16
  const __m256 h = _mm256_add_ps(_mm512_castps512_ps256(q), _mm512_extractf32x8_ps(q, 1));
  const __m128 h2 = _mm_add_ps(_mm256_castps256_ps128(h), _mm256_extractf128_ps(h, 1));
  const __m128 h3 = _mm_add_ps(h2, _mm_movehl_ps(h2, h2));                         // w = 2
  return (_mm_cvtss_f32(h3) + _mm_cvtss_f32(_mm_shuffle_ps(h3, h3, 1))) + tail;
}
#endif

#ifdef GLSS_X86_DISPATCH
// dot() for float with AVX2: dot()'s 32 partial sums as four 8-lane accumulators, the same
// halving tree (w = 16: a0 + a2, a1 + a3; w = 8: their sum; then within the vector) and the
// tail added last, so the same bits as dot() and dot_avx512.
GLSS_AVX2 inline float dot_avx2(const float* __restrict x, const float* __restrict y,
                                int64_t n) {
  __m256 a0 = _mm256_setzero_ps(), a1 = a0, a2 = a0, a3 = a0;
  int64_t i = 0;
  for (; i + 32 <= n; i += 32) {
    a0 = _mm256_add_ps(a0, _mm256_mul_ps(_mm256_loadu_ps(x + i), _mm256_loadu_ps(y + i)));
    a1 = _mm256_add_ps(a1,
                       _mm256_mul_ps(_mm256_loadu_ps(x + i + 8), _mm256_loadu_ps(y + i + 8)));
    a2 = _mm256_add_ps(a2,
                       _mm256_mul_ps(_mm256_loadu_ps(x + i + 16), _mm256_loadu_ps(y + i + 16)));
    a3 = _mm256_add_ps(a3,
                       _mm256_mul_ps(_mm256_loadu_ps(x + i + 24), _mm256_loadu_ps(y + i + 24)));
  }
  float tail = 0;
  for (; i < n; ++i) tail += x[i] * y[i];
  const __m256 h = _mm256_add_ps(_mm256_add_ps(a0, a2), _mm256_add_ps(a1, a3));   // w = 8
  const __m128 h2 = _mm_add_ps(_mm256_castps256_ps128(h), _mm256_extractf128_ps(h, 1));
  const __m128 h3 = _mm_add_ps(h2, _mm_movehl_ps(h2, h2));                         // w = 2
  return (_mm_cvtss_f32(h3) + _mm_cvtss_f32(_mm_shuffle_ps(h3, h3, 1))) + tail;
}
#endif

template <int kIsa, typename T>
GLSS_INLINE T dot_isa(const T* __restrict x, const T* __restrict y, int64_t n) {
#ifdef GLSS_X86_DISPATCH
  if constexpr (kIsa == kIsaAvx512 && std::is_same_v<T, float>) return dot_avx512(x, y, n);
  if constexpr (kIsa == kIsaAvx2 && std::is_same_v<T, float>) return dot_avx2(x, y, n);
#endif
  return dot(x, y, n);
}

// d = pixel centre - mean; the spec's power and alpha in the spec's evaluation order.
template <typename scalar_t>
GLSS_INLINE scalar_t gaussian_power(const Splat<scalar_t>& s, scalar_t dx, scalar_t dy) {
  return static_cast<scalar_t>(-0.5) *
         (s.A * dx * dx + static_cast<scalar_t>(2) * s.B * dx * dy + s.Cc * dy * dy);
}

struct TileGeom {
  int64_t b, y0, x0, th, tw;
};

inline TileGeom tile_geom(const Binning& bn, int64_t tile, int64_t H, int64_t W) {
  const int64_t per_image = bn.tiles_x * bn.tiles_y;
  TileGeom g;
  g.b = tile / per_image;
  const int64_t t = tile % per_image;
  g.y0 = (t / bn.tiles_x) * kTile;
  g.x0 = (t % bn.tiles_x) * kTile;
  g.th = std::min<int64_t>(kTile, H - g.y0);
  g.tw = std::min<int64_t>(kTile, W - g.x0);
  return g;
}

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
  const int32_t* spans = bn.row_spans.data();
  GLSS_PROF_T(t_loop);
  for (int64_t k = lb; k < le; ++k) {
    if (kAlpha && remaining == 0) break;
    if (k + 2 < le)
      prefetch_entry(ctx.splats, ctx.feats, C, bn.entry_gauss[bn.tile_entries[k + 2]]);
    const int32_t gi = bn.entry_gauss[bn.tile_entries[k]];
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
        if (alpha < kMin) continue;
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

// ------------------------------------------------------------------------------------------
// Backward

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
  scalar_t* grad_f;   // (N, C) grad_features: written by each Gaussian's first entry
  scalar_t* part_f;   // (E, C) feature-gradient slots of the other entries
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
  for (int64_t k = lb + kmax; k < le; ++k) ctx.touched[bn.tile_entries[k]] = 0;
  return kmax;
}

// Reverse walk of the first kmax entries of the tile's list over its pixel-major grad_out G.
// The first entry of a Gaussian (entries of one Gaussian are consecutive) accumulates its
// feature gradient straight into grad_features[gi] (no other entry writes that row before
// the reduction); later entries use their private slot in part_f.
template <typename scalar_t, bool kAlpha, int kIsa>
GLSS_INLINE void backward_tile_walk(const BwdCtx<scalar_t>& ctx, int64_t tile, int32_t kmax,
                                    const scalar_t* __restrict G, scalar_t* __restrict T,
                                    scalar_t* __restrict S, const int32_t* __restrict nc) {
  const Binning& bn = *ctx.bn;
  const int64_t C = ctx.C, H = ctx.H, W = ctx.W;
  const TileGeom g = tile_geom(bn, tile, H, W);
  const int64_t lb = bn.tile_begin[tile];
  const int32_t* spans = bn.row_spans.data();
  const scalar_t kMax = static_cast<scalar_t>(kMaxAlpha);
  const scalar_t kMin = static_cast<scalar_t>(kMinAlpha);
  const scalar_t half = static_cast<scalar_t>(0.5);
  for (int64_t k = lb + kmax - 1; k >= lb; --k) {
    if (k - 2 >= lb)
      prefetch_entry(ctx.splats, ctx.feats, C, bn.entry_gauss[bn.tile_entries[k - 2]]);
    const int32_t e = bn.tile_entries[k];
    const int32_t gi = bn.entry_gauss[e];
    const Splat<scalar_t>& s = ctx.splats[gi];
    const scalar_t* __restrict f = ctx.feats + static_cast<int64_t>(gi) * C;
    const bool first = e == 0 || bn.entry_gauss[e - 1] != gi;
    scalar_t* __restrict pf = first ? ctx.grad_f + static_cast<int64_t>(gi) * C
                                    : ctx.part_f + static_cast<int64_t>(e) * C;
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
        if (alpha < kMin) continue;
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
      double* ps = ctx.part_s + static_cast<int64_t>(e) * kScalarGrads;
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

// ------------------------------------------------------------------------------------------
// ISA variants of the per-tile functions and the run-time choice between them.

template <typename scalar_t, bool kAlpha>
void forward_band_base(const FwdCtx<scalar_t>& c, int64_t t, FwdScratch<scalar_t>& s) {
  forward_band_impl<scalar_t, kAlpha, kIsaBase>(c, t, s);
}
template <typename scalar_t, bool kAlpha>
void backward_band_base(const BwdCtx<scalar_t>& c, int64_t t, BwdScratch<scalar_t>& s) {
  backward_band_impl<scalar_t, kAlpha, kIsaBase>(c, t, s);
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

// The widest variant the CPU runs, lowered by the environment variable
// GAUSSIAN_LSS_CPU_ISA=avx512|avx2|base (read once per process): every variant gives the same
// bits, and the override lets one machine test the variants it would not pick itself.
Isa detect_isa() {
  static const Isa isa = [] {
    Isa best = kIsaBase;
#ifdef GLSS_X86_DISPATCH
    __builtin_cpu_init();
    if (__builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512vl") &&
        __builtin_cpu_supports("avx512bw") && __builtin_cpu_supports("avx512dq"))
      best = kIsaAvx512;
    else if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma"))
      best = kIsaAvx2;
#endif
    const char* env = std::getenv("GAUSSIAN_LSS_CPU_ISA");
    if (env == nullptr || *env == '\0') return best;
    const std::string want(env);
    TORCH_CHECK(want == "avx512" || want == "avx2" || want == "base",
                "GAUSSIAN_LSS_CPU_ISA must be avx512, avx2 or base, got \"", want, "\"");
    const Isa asked = want == "avx512" ? kIsaAvx512 : want == "avx2" ? kIsaAvx2 : kIsaBase;
    return std::min(asked, best);
  }();
  return isa;
}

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

// ------------------------------------------------------------------------------------------
// Checks, preprocessing, and the two ops.

constexpr const char* kForwardOp = "rasterize_bev_gaussians_forward (CPU)";
constexpr const char* kBackwardOp = "rasterize_bev_gaussians_backward (CPU)";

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

void check_batch_ids(const int64_t* bids, int64_t N, int64_t B) {
  int64_t bad = -1;
  for (int64_t i = 0; i < N; ++i)
    if (bids[i] < 0 || bids[i] >= B) {
      bad = i;
      break;
    }
  TORCH_CHECK(bad < 0, "rasterize_bev_gaussians (CPU): batch_ids must lie in [0, batch_size = ",
              B, "), got batch_ids[", bad, "] = ", bad >= 0 ? bids[bad] : 0);
}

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

template <typename scalar_t>
void prepare(const at::Tensor& means, const at::Tensor& covs, const at::Tensor& opacities,
             const at::Tensor& batch_ids, int64_t B, int64_t H, int64_t W, bool alpha,
             std::vector<Splat<scalar_t>>& splats, Binning& bn) {
  const int64_t N = means.size(0);
  splats.resize(N);
  std::vector<uint8_t> keep(N);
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
  bin_gaussians(splats, keep, B, H, W, alpha, bn);
}

// Preprocessed Gaussians and their binning: a pure function of means, covs, opacities,
// batch_ids, (B, H, W) and the blend mode.
template <typename scalar_t>
struct Prepared {
  std::vector<Splat<scalar_t>> splats;
  Binning bn;
};

// The forward keeps its last few preparations, each with a byte copy of the inputs it is a
// function of; the backward reuses one when its inputs are byte-identical (as they are when
// it is called through autograd) instead of redoing the preprocessing, sort and binning
// (2-5 ms at N = 10k). A byte comparison, not pointers or version counters, so a hit is
// always the preparation of exactly these inputs.
class PrepCache {
 public:
  static constexpr size_t kEntries = 4;  // e.g. the three BEV scales of one step
  std::shared_ptr<const void> find(const std::vector<uint8_t>& key) {
    std::lock_guard<std::mutex> lock(mu_);
    for (size_t i = 0; i < entries_.size(); ++i) {
      if (entries_[i].key != key) continue;
      std::shared_ptr<const void> value = entries_[i].value;
      std::rotate(entries_.begin(), entries_.begin() + i, entries_.begin() + i + 1);
      return value;
    }
    return nullptr;
  }
  void insert(std::vector<uint8_t> key, std::shared_ptr<const void> value,
              at::ScalarType dtype) {
    std::lock_guard<std::mutex> lock(mu_);
    entries_.insert(entries_.begin(), Entry{std::move(key), std::move(value), dtype});
    if (entries_.size() > kEntries) {
      Entry& old = entries_.back();
      // Keep the evicted preparation's buffers for the next forward when nobody else holds
      // it: fresh multi-MB vectors would page-fault on every call.
      if (old.value.use_count() == 1) {
        spare_ = std::const_pointer_cast<void>(old.value);
        spare_dtype_ = old.dtype;
      }
      entries_.pop_back();
    }
  }
  // A recycled preparation of this dtype (its contents are to be overwritten), or null.
  std::shared_ptr<void> take_spare(at::ScalarType dtype) {
    std::lock_guard<std::mutex> lock(mu_);
    if (!spare_ || spare_dtype_ != dtype) return nullptr;
    return std::move(spare_);
  }

 private:
  struct Entry {
    std::vector<uint8_t> key;
    std::shared_ptr<const void> value;
    at::ScalarType dtype;
  };
  std::mutex mu_;
  std::vector<Entry> entries_;  // most recently used first
  std::shared_ptr<void> spare_;
  at::ScalarType spare_dtype_ = at::kFloat;
};

PrepCache& prep_cache() {
  static PrepCache cache;
  return cache;
}

// (dtype, N, B, H, W, blend) followed by the bytes of the contiguous inputs.
std::vector<uint8_t> prep_key(const at::Tensor& means, const at::Tensor& covs,
                              const at::Tensor& opacities, const at::Tensor& batch_ids,
                              int64_t B, int64_t H, int64_t W, bool alpha) {
  const int64_t head[6] = {static_cast<int64_t>(means.scalar_type()), means.size(0), B, H, W,
                           alpha ? 1 : 0};
  const at::Tensor* parts[4] = {&means, &covs, &opacities, &batch_ids};
  size_t bytes = sizeof(head);
  for (const at::Tensor* t : parts) bytes += t->nbytes();
  std::vector<uint8_t> key(bytes);
  std::memcpy(key.data(), head, sizeof(head));
  size_t at = sizeof(head);
  for (const at::Tensor* t : parts) {
    if (t->nbytes() > 0) std::memcpy(key.data() + at, t->data_ptr(), t->nbytes());
    at += t->nbytes();
  }
  return key;
}

std::tuple<at::Tensor, at::Tensor, at::Tensor> forward_cpu(
    const at::Tensor& means_in, const at::Tensor& covs_in, const at::Tensor& features_in,
    const at::Tensor& opacities_in, const at::Tensor& batch_ids_in, int64_t batch_size,
    int64_t height, int64_t width, c10::string_view blend) {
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
    return {at::zeros({batch_size, C, height, width}, fopts),
            at::ones({batch_size, height, width}, fopts),
            at::zeros({batch_size, height, width}, fopts.dtype(at::kInt))};
  }
  check_batch_ids(batch_ids.data_ptr<int64_t>(), N, batch_size);
  GLSS_PROF_ADD(kCheck, t_check);
  GLSS_PROF_T(t_alloc);
  auto out = at::empty({batch_size, C, height, width}, fopts);
  auto final_T = at::empty({batch_size, height, width}, fopts);
  auto n_contrib = at::empty({batch_size, height, width}, fopts.dtype(at::kInt));
  GLSS_PROF_ADD(kAlloc, t_alloc);
  AT_DISPATCH_FLOATING_TYPES(features.scalar_type(), "rasterize_bev_gaussians_forward_cpu", [&] {
    const auto dtype = features.scalar_type();
    auto prep = std::static_pointer_cast<Prepared<scalar_t>>(prep_cache().take_spare(dtype));
    if (!prep) prep = std::make_shared<Prepared<scalar_t>>();
    prepare<scalar_t>(means, covs, opacities, batch_ids, batch_size, height, width, alpha,
                      prep->splats, prep->bn);
    prep_cache().insert(
        prep_key(means, covs, opacities, batch_ids, batch_size, height, width, alpha), prep,
        dtype);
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
  });
  GLSS_PROF_ADD(kAll, t_all);
  GLSS_PROF_DUMP("fwd");
  return {out, final_T, n_contrib};
}

std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> backward_cpu(
    const at::Tensor& grad_out, const at::Tensor& means_in, const at::Tensor& covs_in,
    const at::Tensor& features_in, const at::Tensor& opacities_in, const at::Tensor& batch_ids_in,
    const at::Tensor& final_T_in, const at::Tensor& n_contrib_in, int64_t batch_size,
    int64_t height, int64_t width, c10::string_view blend) {
  GLSS_PROF_T(t_all);
  const bool alpha = parse_blend(blend, kBackwardOp);
  check_inputs(kBackwardOp, means_in, covs_in, features_in, opacities_in, batch_ids_in,
               batch_size, height, width);
  check_backward_state(kBackwardOp, grad_out, final_T_in, n_contrib_in, features_in, batch_size,
                       height, width);
  const int64_t N = features_in.size(0), C = features_in.size(1);
  const auto means = means_in.contiguous(), covs = covs_in.contiguous();
  const auto features = features_in.contiguous(), opacities = opacities_in.contiguous();
  const auto batch_ids = batch_ids_in.contiguous();
  const auto final_T = final_T_in.contiguous();
  const auto n_contrib = n_contrib_in.contiguous();
  const auto fopts = features.options();
  auto grad_means = at::empty({N, 2}, fopts);
  auto grad_covs = at::empty({N, 3}, fopts);
  auto grad_features = at::empty({N, C}, fopts);
  auto grad_opac = at::empty({N}, fopts);
  if (N == 0) return {grad_means, grad_covs, grad_features, grad_opac};
  check_batch_ids(batch_ids.data_ptr<int64_t>(), N, batch_size);

  AT_DISPATCH_FLOATING_TYPES(features.scalar_type(), "rasterize_bev_gaussians_backward_cpu", [&] {
    GLSS_PROF_T(t_find);
    auto prep = std::static_pointer_cast<const Prepared<scalar_t>>(prep_cache().find(
        prep_key(means, covs, opacities, batch_ids, batch_size, height, width, alpha)));
    GLSS_PROF_ADD(kCheck, t_find);
    if (!prep) {
      auto fresh = std::make_shared<Prepared<scalar_t>>();
      prepare<scalar_t>(means, covs, opacities, batch_ids, batch_size, height, width, alpha,
                        fresh->splats, fresh->bn);
      prep = fresh;
    }
    const std::vector<Splat<scalar_t>>& splats = prep->splats;
    const Binning& bn = prep->bn;
    const int64_t E = static_cast<int64_t>(bn.entry_gauss.size());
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
    // Fixed-order reduction of the per-entry partials, one Gaussian per iteration.
    std::vector<int64_t> pos_of(N, -1);
    for (int64_t k = 0; k < static_cast<int64_t>(bn.order.size()); ++k) pos_of[bn.order[k]] = k;
    const scalar_t* cv = covs.data_ptr<scalar_t>();
    scalar_t* gm = grad_means.data_ptr<scalar_t>();
    scalar_t* gc = grad_covs.data_ptr<scalar_t>();
    scalar_t* gf = grad_features.data_ptr<scalar_t>();
    scalar_t* go = grad_opac.data_ptr<scalar_t>();
    at::parallel_for(0, N, 64, [&](int64_t i0, int64_t i1) {
      for (int64_t i = i0; i < i1; ++i) {
        scalar_t* gfi = gf + i * C;
        double acc[kScalarGrads] = {0, 0, 0, 0, 0, 0};
        const int64_t k = pos_of[i];
        // The first entry's feature gradient is already in gfi when it was touched.
        const int64_t e0 = k >= 0 ? bn.entry_begin[k] : 0;
        if (k < 0 || e0 == bn.entry_begin[k + 1] || !touched[e0])
          std::fill(gfi, gfi + C, scalar_t(0));
        if (k >= 0) {
          for (int64_t e = e0; e < bn.entry_begin[k + 1]; ++e) {
            if (!touched[e]) continue;
            if (e != e0) axpy(gfi, part_f.get() + e * C, scalar_t(1), C);
            for (int j = 0; j < kScalarGrads; ++j) acc[j] += part_s[e * kScalarGrads + j];
          }
        }
        gm[2 * i] = static_cast<scalar_t>(acc[0]);
        gm[2 * i + 1] = static_cast<scalar_t>(acc[1]);
        go[i] = static_cast<scalar_t>(acc[5]);
        if (k < 0) {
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
  m.impl("rasterize_bev_gaussians_forward", TORCH_FN(forward_cpu));
  m.impl("rasterize_bev_gaussians_backward", TORCH_FN(backward_cpu));
}

// Diagnostic: which ISA variant this process's CPU kernels run ("avx512", "avx2" or "base",
// after GAUSSIAN_LSS_CPU_ISA), so tests and benchmarks can say what they measured.
TORCH_LIBRARY_FRAGMENT(gaussian_lss, m) {
  m.def("_cpu_kernel_isa() -> str", []() -> std::string {
    switch (detect_isa()) {
      case kIsaAvx512: return "avx512";
      case kIsaAvx2: return "avx2";
      default: return "base";
    }
  });
}

}  // namespace cpu
}  // namespace gaussian_lss
