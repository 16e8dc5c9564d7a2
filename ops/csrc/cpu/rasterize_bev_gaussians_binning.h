// Shared pieces of the CPU forward and backward kernels: per-Gaussian preprocessing, the
// conservative "where can alpha >= 1/255 be" filter, and the tile binning.
//
// Traversal order of this backend: pixels are grouped in kTile x kTile tiles per sample; a
// tile's list holds the Gaussians whose (filtered) footprint touches it, in the sample's
// traversal order (descending opacity, ties by lower index for "alpha"; index order for
// "sum"). The lists are the op's tile_offsets / flatten_ids outputs
// (../rasterize_bev_gaussians.h); n_contrib[b, y, x] = 1 + (position in its tile's list of
// the last Gaussian that was composited at that pixel), 0 when none was.
//
// Everything here is deterministic and independent of the number of threads: the binning
// writes to precomputed offsets, and the backward reduces per-(tile, Gaussian) partial
// gradients in a fixed order.
#pragma once

#include <ATen/Parallel.h>
#include <ATen/ATen.h>
#include <ATen/core/Tensor.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <vector>

#include "../rasterize_bev_gaussians.h"

#include "rasterize_bev_gaussians_profile.h"

// Per-Gaussian helpers are forced inline so that the ISA variants of their callers (see the
// forward, backward and preparation files) compile them for that ISA (rounding instructions instead of libm floor/ceil).
#if defined(__GNUC__)
#define GLSS_HOT_INLINE inline __attribute__((always_inline))
#else
#define GLSS_HOT_INLINE inline
#endif

namespace gaussian_lss {
namespace cpu {

constexpr int kTile = kBinTile;  // tile edge in pixels (a 16x16x128 float accumulator is 128 KiB)

// One preprocessed Gaussian, in the kernel dtype except for the filter terms (double).
template <typename scalar_t>
struct Splat {
  scalar_t mx, my;       // mean, pixels
  scalar_t A, B, Cc;     // conic (inverse covariance)
  scalar_t o;            // opacity
  double qcut;           // alpha >= 1/255 implies d^T conic d <= qcut (with a safety margin)
  double dA, dB, dC;     // conic in double
  // Row filter: on the row with offset dy the cut ellipse d^T conic d <= qcut spans
  // dx in slope dy +- sqrt(h0 - h1 dy^2) (slope = -B/A, h0 = qcut/A, h1 = det(conic)/A^2).
  double slope, h0, h1;
  int32_t c0, c1, r0, r1;  // inclusive pixel box: exact footprint ∩ cut-ellipse box ∩ grid
  int32_t batch;
  int32_t span_off;  // Binning::spans[2 (span_off + (r - r0)) + {0, 1}] is row r's column span
};

// Columns (or rows) whose centre p = i + 0.5 satisfies |p - m| <= rad exactly as the kernels
// and the reference evaluate it in scalar_t; clipped to [0, n - 1]. Empty: lo > hi.
template <typename scalar_t>
GLSS_HOT_INLINE void footprint_range(scalar_t m, scalar_t rad, int64_t n, int32_t& lo,
                                     int32_t& hi) {
  const double lo_d = std::ceil(static_cast<double>(m) - rad - 0.5) - 1.0;
  const double hi_d = std::floor(static_cast<double>(m) + rad - 0.5) + 1.0;
  if (!(hi_d >= 0.0) || !(lo_d <= static_cast<double>(n - 1))) {
    lo = 1;
    hi = 0;
    return;
  }
  lo = static_cast<int32_t>(std::max(lo_d, 0.0));
  hi = static_cast<int32_t>(std::min(hi_d, static_cast<double>(n - 1)));
  auto inside = [&](int32_t i) {
    return std::abs(static_cast<scalar_t>(i) + static_cast<scalar_t>(0.5) - m) <= rad;
  };
  while (lo <= hi && !inside(lo)) ++lo;
  while (hi >= lo && !inside(hi)) --hi;
}

// floor/ceil through integer truncation: baseline x86-64 has no rounding instruction and
// std::floor/ceil would be library calls in the hottest loops. x is clamped to +-1e9 first
// (NaN goes to the side that leaves an interval unchanged).
GLSS_HOT_INLINE int64_t fast_floor_hi(double x) {  // floor(x), NaN -> +1e9
  x = x < 1e9 ? (x > -1e9 ? x : -1e9) : 1e9;
  const int64_t i = static_cast<int64_t>(x);
  return i - (static_cast<double>(i) > x);
}
GLSS_HOT_INLINE int64_t fast_ceil_lo(double x) {  // ceil(x), NaN -> -1e9
  x = x > -1e9 ? (x < 1e9 ? x : 1e9) : -1e9;
  const int64_t i = static_cast<int64_t>(x);
  return i + (static_cast<double>(i) < x);
}

// Intersects [lo, hi] (pixel indices) with the pixels whose centre offset x = i + 0.5 - m
// lies in [xlo, xhi] (a conservative real interval).
GLSS_HOT_INLINE void clip_by_interval(double m, double xlo, double xhi, int32_t& lo, int32_t& hi) {
  const int64_t a = fast_ceil_lo(m + xlo - 0.5);
  const int64_t b = fast_floor_hi(m + xhi - 0.5);
  if (a > lo) lo = static_cast<int32_t>(std::min<int64_t>(a, static_cast<int64_t>(hi) + 1));
  if (b < hi) hi = static_cast<int32_t>(std::max<int64_t>(b, static_cast<int64_t>(lo) - 1));
}

// The conic (inverse covariance) of a Gaussian, in scalar_t and in double: what the tile
// loops evaluate. preprocess() and the backward's prepare_from_rows() both use it (the same
// bits).
template <typename scalar_t>
GLSS_HOT_INLINE void set_conic(Splat<scalar_t>& s, scalar_t sxx, scalar_t sxy, scalar_t syy,
                               scalar_t det) {
  s.A = syy / det;
  s.B = -sxy / det;
  s.Cc = sxx / det;
  s.dA = s.A;
  s.dB = s.B;
  s.dC = s.Cc;
}

// Preprocesses Gaussian i. Returns false when it can contribute nowhere (covariance not
// positive definite in scalar_t, opacity 0, footprint off the grid). The inputs have passed
// check_gaussian_values (finite means and covs, opacity in [0, 1]).
template <typename scalar_t>
GLSS_HOT_INLINE bool preprocess(const scalar_t* means, const scalar_t* covs, const scalar_t* opac,
                       const int64_t* bids, int64_t i, int64_t H, int64_t W,
                       Splat<scalar_t>& s) {
  const scalar_t mx = means[2 * i], my = means[2 * i + 1];
  const scalar_t sxx = covs[3 * i], sxy = covs[3 * i + 1], syy = covs[3 * i + 2];
  const scalar_t o = opac[i];
  const scalar_t det = sxx * syy - sxy * sxy;
  // det must also be finite and the conic representable: a det that overflows (variances
  // beyond ~1e19 px^2 in float32) or a conic entry that does (det near the underflow) has
  // no usable inverse in scalar_t, so the Gaussian is "not positive definite" (docs/ops.md).
  if (!(sxx > 0 && syy > 0 && det > 0 && std::isfinite(det))) return false;
  if (!(o > 0)) return false;  // alpha <= o * g <= 0 < 1/255 everywhere
  s.mx = mx;
  s.my = my;
  set_conic(s, sxx, sxy, syy, det);
  if (!(std::isfinite(s.A) && std::isfinite(s.B) && std::isfinite(s.Cc))) return false;
  s.o = o;
  s.batch = static_cast<int32_t>(bids[i]);

  // Footprint box, exactly as specified (radius an integer number of pixels).
  const scalar_t half = static_cast<scalar_t>(0.5);
  const scalar_t dd = sxx - syy;
  const scalar_t lam =
      half * (sxx + syy) + std::sqrt(static_cast<scalar_t>(0.25) * (dd * dd) + sxy * sxy);
  const scalar_t radius = std::ceil(static_cast<scalar_t>(kFootprintSigmas) * std::sqrt(lam));
  footprint_range<scalar_t>(mx, radius, W, s.c0, s.c1);
  footprint_range<scalar_t>(my, radius, H, s.r0, s.r1);
  if (s.c0 > s.c1 || s.r0 > s.r1) return false;

  // alpha = min(0.99, o g) >= 1/255 needs g >= 1/(255 o), i.e. q = d^T conic d <= 2 ln(255 o).
  // The filter uses that bound widened by more than the rounding error of q in scalar_t
  // (|err| <~ 4 eps (|A| dx^2 + 2|B dx dy| + |Cc| dy^2) <= 8 eps kappa q, kappa the condition
  // number), so it never drops a pixel that the exact per-pixel test would keep.
  const double q = 2.0 * std::log(255.0 * static_cast<double>(o));
  const double eps = std::numeric_limits<scalar_t>::epsilon();
  const double lmax = lam;
  const double lmin = static_cast<double>(det) / std::max(lmax, 1e-300);
  const double kappa = lmax / std::max(lmin, 1e-300);
  const double qcut =
      q + std::abs(q) * 8.0 * eps * (1.0 + 2.0 * kappa) + 1e-3 * (1.0 + std::abs(q));
  if (!(qcut > 0)) return false;
  s.qcut = qcut;
  const double cdet = s.dA * s.dC - s.dB * s.dB;
  s.slope = -s.dB / s.dA;
  s.h0 = qcut / s.dA;
  s.h1 = cdet / (s.dA * s.dA);
  if (!(cdet > 0 && std::isfinite(cdet) && std::isfinite(s.slope) && std::isfinite(s.h0))) {
    // Numerically degenerate conic: no row filter (every footprint column is tested).
    s.slope = 0.0;
    s.h0 = std::numeric_limits<double>::infinity();
    s.h1 = 0.0;
  }
  if (cdet > 0 && std::isfinite(cdet)) {
    // Extent of the ellipse d^T conic d <= qcut: |dx| <= sqrt(qcut (conic^-1)_xx).
    const double ex = std::sqrt(qcut * s.dC / cdet) * (1.0 + 1e-6) + 1e-6;
    const double ey = std::sqrt(qcut * s.dA / cdet) * (1.0 + 1e-6) + 1e-6;
    clip_by_interval(mx, -ex, ex, s.c0, s.c1);
    clip_by_interval(my, -ey, ey, s.r0, s.r1);
    if (s.c0 > s.c1 || s.r0 > s.r1) return false;
  }
  return true;
}

// Tile binning of the preprocessed Gaussians. Entries are (Gaussian, tile) pairs; the
// tile-major lists (flatten_ids) are what the forward returns and the backward walks.
struct Binning {
  int64_t tiles_x = 0, tiles_y = 0, num_tiles = 0;
  // Work buffers of bin_gaussians (entry = (Gaussian, tile) pair in traversal order).
  std::vector<int64_t> order;        // kept Gaussian indices in traversal order
  std::vector<int64_t> entry_begin;  // per order position: first entry (size order + 1)
  std::vector<int32_t> entry_tile;   // per entry: tile id b * tiles_y * tiles_x + ty * tiles_x + tx
  std::vector<int32_t> entry_gauss;  // per entry: Gaussian index
  // The lists: tile t's Gaussians are ids[tile_begin[t] .. tile_begin[t + 1]) in traversal
  // order (tile_begin has num_tiles + 1 elements; ids points into flatten_ids, an int32
  // tensor of E elements made by bin_gaussians, or into the tensor a backward was given).
  std::vector<int64_t> tile_begin;
  at::Tensor flatten_ids;
  const int32_t* ids = nullptr;
  // The backward's inverse of the lists: Gaussian i's positions k in ids (its entries, in
  // increasing tile order) are slots[slot_begin[i] .. slot_begin[i + 1]).
  std::vector<int64_t> slot_begin;
  std::vector<int32_t> slots, first_slot;  // first_slot[i]: its lowest position, or -1
  // Per kept Gaussian and row of its box, the columns [lo, hi] that can pass the 1/255 cut
  // (span_rows_scalar; lo > hi: none), two int32 per row from Splat::span_off. Computed once per
  // call, so neither the binning nor the tile loops of forward and backward evaluate the
  // ellipse again; every pass visits exactly these pixels.
  // They are the op's row_spans output (rows): per Gaussian i three int32 at 3 i, (r0, r1,
  // span_off) of its trimmed box ((1, 0, 0) when it reaches no pixel), then the span pairs;
  // spans points at the pairs (into rows, or into the tensor a backward was given, which is
  // only read).
  at::Tensor rows;
  int32_t* spans = nullptr;
  std::vector<int32_t> gauss_tiles;  // per Gaussian index: how many tiles its spans touch
};

// The row kernel of the span table. On the row with centre offset y = dy (rounded to scalar_t
// as the tile loops compute it) the widened cut ellipse spans dx in slope y +- sqrt(h0 -
// h1 y^2); the columns whose centres lie in that interval, padded by 1e-6 (1 + |xc| + hw)
// for the rounding of this double evaluation, clipped to [c0, c1]; lo > hi where the row
// misses the ellipse. Non-finite values fall to the side that keeps the box (the clamps to
// +-1e9). Every ISA version must perform these operations in this order (same spans).
struct SpanRows {
  double mx, slope, h0, h1;
  int32_t c0, c1;
};
GLSS_HOT_INLINE void span_rows_scalar(const SpanRows& q, const double* __restrict ys, int32_t n,
                                      int32_t* __restrict lo_out, int32_t* __restrict hi_out) {
  for (int32_t j = 0; j < n; ++j) {
    const double y = ys[j];
    const double hw2 = q.h0 - q.h1 * y * y;
    const bool ok = hw2 >= 0;
    const double hw = std::sqrt(ok ? hw2 : 0.0);
    const double xc = q.slope * y;
    const double pad = 1e-6 * (1.0 + std::abs(xc) + hw);
    double a = q.mx + (xc - hw - pad) - 0.5, b = q.mx + (xc + hw + pad) - 0.5;
    a = a > -1e9 ? (a < 1e9 ? a : 1e9) : -1e9;  // NaN -> -1e9
    b = b < 1e9 ? (b > -1e9 ? b : -1e9) : 1e9;  // NaN -> +1e9
    const int32_t lo = std::max(q.c0, static_cast<int32_t>(std::ceil(a)));
    const int32_t hi = std::min(q.c1, static_cast<int32_t>(std::floor(b)));
    lo_out[j] = lo;
    hi_out[j] = ok ? hi : lo - 1;
  }
}
struct SpanRowsScalar {
  void operator()(const SpanRows& q, const double* ys, int32_t n, int32_t* lo,
                  int32_t* hi) const {
    span_rows_scalar(q, ys, n, lo, hi);
  }
};

// The work of fill_row_spans for Gaussians [i0, i1); off[i] is Gaussian i's first row slot;
// rows(q, ys, n, lo, hi) is span_rows_scalar or an ISA version of it.
template <typename scalar_t, typename Rows = SpanRowsScalar>
GLSS_HOT_INLINE void fill_row_spans_range(std::vector<Splat<scalar_t>>& splats,
                                          std::vector<uint8_t>& keep, const int64_t* off,
                                          Binning& bn, int64_t i0, int64_t i1,
                                          Rows rows = Rows()) {
  const scalar_t half = static_cast<scalar_t>(0.5);
  std::vector<int32_t> los, his;
  std::vector<double> dys;
  for (int64_t i = i0; i < i1; ++i) {
    if (!keep[i]) continue;
    Splat<scalar_t>& s = splats[i];
    const int32_t nr = s.r1 - s.r0 + 1;
    if (static_cast<int32_t>(los.size()) < nr) los.resize(nr), his.resize(nr), dys.resize(nr);
    // The dy of the tile loops (in scalar_t), so the spans are the pixels they would test.
    for (int32_t j = 0; j < nr; ++j) dys[j] = static_cast<scalar_t>(s.r0 + j) + half - s.my;
    rows(SpanRows{static_cast<double>(s.mx), s.slope, s.h0, s.h1, s.c0, s.c1}, dys.data(), nr,
         los.data(), his.data());
    int32_t* sp = bn.spans + 2 * off[i];
    int32_t first = -1, last = -1, tiles = 0;
    int32_t cmin = std::numeric_limits<int32_t>::max(), cmax = -1;  // of the current band
    for (int32_t r = s.r0; r <= s.r1; ++r, sp += 2) {
      const int32_t lo = los[r - s.r0], hi = his[r - s.r0];
      sp[0] = lo;
      sp[1] = hi;
      if (lo <= hi) {
        if (first < 0) first = r;
        last = r;
        cmin = std::min(cmin, lo);
        cmax = std::max(cmax, hi);
      }
      if ((r % kTile == kTile - 1 || r == s.r1) && cmin <= cmax) {
        tiles += cmax / kTile - cmin / kTile + 1;
        cmin = std::numeric_limits<int32_t>::max();
        cmax = -1;
      }
    }
    bn.gauss_tiles[i] = tiles;
    if (first < 0) {
      keep[i] = 0;
      continue;
    }
    s.span_off = static_cast<int32_t>(off[i] + (first - s.r0));
    s.r0 = first;
    s.r1 = last;
  }
}

// Fills bn.rows (bn.spans) and bn.gauss_tiles for the kept Gaussians and trims each box to its
// first and last row with a non-empty span; a Gaussian without any is dropped (keep = 0): it
// reaches no pixel. The tile count is the one for_each_tile visits (same bands, same spans).
// range_fn(splats, keep, off, bn, i0, i1) runs fill_row_spans_range (an ISA variant of it).
template <typename scalar_t, typename RangeFn>
void fill_row_spans(std::vector<Splat<scalar_t>>& splats, std::vector<uint8_t>& keep,
                    Binning& bn, RangeFn&& range_fn) {
  const int64_t N = static_cast<int64_t>(splats.size());
  std::vector<int64_t> off(N + 1, 0);
  for (int64_t i = 0; i < N; ++i)
    off[i + 1] = off[i] + (keep[i] ? splats[i].r1 - splats[i].r0 + 1 : 0);
  TORCH_CHECK(2 * off[N] < std::numeric_limits<int32_t>::max(),
              "rasterize_bev_gaussians: too many (Gaussian, row) spans: ", off[N]);
  bn.rows = at::empty({3 * N + 2 * off[N]}, at::TensorOptions().dtype(at::kInt));
  int32_t* header = bn.rows.data_ptr<int32_t>();
  bn.spans = header + 3 * N;
  bn.gauss_tiles.assign(N, 0);
  at::parallel_for(0, N, 256,
                   [&](int64_t i0, int64_t i1) { range_fn(splats, keep, off.data(), bn, i0, i1); });
  for (int64_t i = 0; i < N; ++i) {
    const bool k = keep[i] != 0;
    header[3 * i] = k ? splats[i].r0 : 1;
    header[3 * i + 1] = k ? splats[i].r1 : 0;
    header[3 * i + 2] = k ? splats[i].span_off : 0;
  }
}

// Visits the tiles that s's row spans touch, band of tile rows by band (exactly the tiles
// where the tile loops visit at least one pixel).
template <typename scalar_t, typename F>
inline void for_each_tile(const Splat<scalar_t>& s, const int32_t* row_spans, int64_t tiles_x,
                          F&& f) {
  const int32_t* sp = row_spans + 2 * static_cast<int64_t>(s.span_off);
  for (int32_t ty = s.r0 / kTile; ty <= s.r1 / kTile; ++ty) {
    const int32_t ra = std::max(s.r0, ty * kTile), rb = std::min(s.r1, ty * kTile + kTile - 1);
    int32_t cmin = std::numeric_limits<int32_t>::max(), cmax = -1;
    for (int32_t r = ra; r <= rb; ++r) {
      const int32_t lo = sp[2 * (r - s.r0)], hi = sp[2 * (r - s.r0) + 1];
      if (lo > hi) continue;
      cmin = std::min(cmin, lo);
      cmax = std::max(cmax, hi);
    }
    if (cmin > cmax) continue;
    for (int32_t tx = cmin / kTile; tx <= cmax / kTile; ++tx) f(ty * tiles_x + tx);
  }
}

// A key that orders positive finite opacities descending (IEEE bits of positive numbers
// increase with the value, and preprocess() keeps only 0 < o < inf).
inline uint64_t descending_key(float o) {
  uint32_t u;
  std::memcpy(&u, &o, sizeof(u));
  return ~static_cast<uint64_t>(u) & 0xffffffffull;
}
inline uint64_t descending_key(double o) {
  uint64_t u;
  std::memcpy(&u, &o, sizeof(u));
  return ~u;
}

// Stable LSD radix sort of val by key (8-bit digits; digits equal for all elements are
// skipped), so equal keys keep their relative order.
inline void radix_sort_by_key(std::vector<uint64_t>& key, std::vector<int64_t>& val) {
  const size_t n = key.size();
  if (n < 2) return;
  uint64_t all_or = 0, all_and = ~0ull;
  for (uint64_t k : key) all_or |= k, all_and &= k;
  std::vector<uint64_t> key2(n);
  std::vector<int64_t> val2(n);
  for (int shift = 0; shift < 64; shift += 8) {
    if ((((all_or ^ all_and) >> shift) & 0xff) == 0) continue;  // the same digit everywhere
    size_t count[257] = {};
    for (uint64_t k : key) ++count[((k >> shift) & 0xff) + 1];
    for (int d = 0; d < 256; ++d) count[d + 1] += count[d];
    for (size_t i = 0; i < n; ++i) {
      const size_t dst = count[(key[i] >> shift) & 0xff]++;
      key2[dst] = key[i];
      val2[dst] = val[i];
    }
    key.swap(key2);
    val.swap(val2);
  }
}

// The tile grid of (B, H, W).
inline void set_grid(Binning& bn, int64_t B, int64_t H, int64_t W) {
  bn.tiles_x = (W + kTile - 1) / kTile;
  bn.tiles_y = (H + kTile - 1) / kTile;
  bn.num_tiles = B * bn.tiles_x * bn.tiles_y;
}

template <typename scalar_t>
void bin_gaussians(const std::vector<Splat<scalar_t>>& splats, const std::vector<uint8_t>& keep,
                   int64_t B, int64_t H, int64_t W, bool sort_by_opacity, Binning& bn) {
  const int64_t N = static_cast<int64_t>(splats.size());
  set_grid(bn, B, H, W);
  const int64_t per_image = bn.tiles_x * bn.tiles_y;

  GLSS_PROF_T(t_sort);
  bn.order.clear();
  for (int64_t i = 0; i < N; ++i)
    if (keep[i]) bn.order.push_back(i);
  // Order (batch asc, opacity desc, index asc), i.e. a stable sort on -opacity within each
  // sample: stable LSD radix passes over the opacity key, then over the sample.
  if (sort_by_opacity) {
    std::vector<uint64_t> key(bn.order.size());
    for (size_t k = 0; k < bn.order.size(); ++k)
      key[k] = descending_key(splats[bn.order[k]].o);
    radix_sort_by_key(key, bn.order);
  }
  if (B > 1) {
    std::vector<uint64_t> key(bn.order.size());
    for (size_t k = 0; k < bn.order.size(); ++k)
      key[k] = static_cast<uint64_t>(splats[bn.order[k]].batch);
    radix_sort_by_key(key, bn.order);
  }
  GLSS_PROF_ADD(kSort, t_sort);
  GLSS_PROF_T(t_count);
  const int64_t M = static_cast<int64_t>(bn.order.size());
  const int32_t* spans = bn.spans;
  bn.entry_begin.assign(M + 1, 0);
  for (int64_t k = 0; k < M; ++k)
    bn.entry_begin[k + 1] = bn.entry_begin[k] + bn.gauss_tiles[bn.order[k]];
  const int64_t E = bn.entry_begin[M];
  TORCH_CHECK(E < std::numeric_limits<int32_t>::max(),
              "rasterize_bev_gaussians: too many (tile, Gaussian) pairs: ", E);
  GLSS_PROF_ADD(kCount, t_count);
  GLSS_PROF_T(t_fill);
  bn.entry_tile.resize(E);
  bn.entry_gauss.resize(E);
  at::parallel_for(0, M, 256, [&](int64_t b0, int64_t b1) {
    for (int64_t k = b0; k < b1; ++k) {
      const auto& s = splats[bn.order[k]];
      int64_t e = bn.entry_begin[k];
      const int32_t base = static_cast<int32_t>(s.batch * per_image);
      const int32_t gi = static_cast<int32_t>(bn.order[k]);
      for_each_tile(s, spans, bn.tiles_x, [&](int64_t t) {
        bn.entry_gauss[e] = gi;
        bn.entry_tile[e++] = base + static_cast<int32_t>(t);
      });
    }
  });
  GLSS_PROF_ADD(kFill, t_fill);
  GLSS_PROF_SCOPE(p_lists, kLists);
  bn.tile_begin.assign(bn.num_tiles + 1, 0);
  for (int64_t e = 0; e < E; ++e) ++bn.tile_begin[bn.entry_tile[e] + 1];
  for (int64_t t = 0; t < bn.num_tiles; ++t) bn.tile_begin[t + 1] += bn.tile_begin[t];
  bn.flatten_ids = at::empty({E}, at::TensorOptions().dtype(at::kInt));
  int32_t* ids = bn.flatten_ids.data_ptr<int32_t>();
  std::vector<int64_t> fill(bn.tile_begin.begin(), bn.tile_begin.end() - 1);
  // Entries are in traversal order, so each tile list comes out in traversal order.
  for (int64_t e = 0; e < E; ++e) ids[fill[bn.entry_tile[e]]++] = bn.entry_gauss[e];
  bn.ids = ids;
}

// Runs worker(tile) for every tile on the intra-op threads, handing tiles out dynamically
// (tiles differ a lot in work). make_worker() builds one worker (with its scratch buffers)
// per thread. Results do not depend on which thread ran which tile.
template <typename MakeWorker>
inline void parallel_tiles(int64_t num_tiles, MakeWorker&& make_worker) {
  std::atomic<int64_t> next{0};
  const int64_t workers =
      std::max<int64_t>(1, std::min<int64_t>(at::get_num_threads(), num_tiles));
  at::parallel_for(0, workers, 1, [&](int64_t w0, int64_t w1) {
    for (int64_t w = w0; w < w1; ++w) {
      auto worker = make_worker();
      for (int64_t t = next.fetch_add(1); t < num_tiles; t = next.fetch_add(1)) worker(t);
    }
  });
}

// d = pixel centre - mean; the spec's power and alpha in the spec's evaluation order.
template <typename scalar_t>
GLSS_HOT_INLINE scalar_t gaussian_power(const Splat<scalar_t>& s, scalar_t dx, scalar_t dy) {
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

}  // namespace cpu
}  // namespace gaussian_lss
