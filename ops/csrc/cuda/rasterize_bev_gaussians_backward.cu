// Backward of the Gaussian BEV splatting op on CUDA.
//
// The forward's tile lists are handed on (the op's tile_offsets / flatten_ids; without them
// the binning is rebuilt, deterministically, so the lists and the positions in n_contrib
// agree), then one block per (sample, tile, channel chunk) walks each pixel's list in reverse
// from n_contrib - 1 down to 0, 3DGS style:
//   T_i = T_{i+1} / (1 - a_i)                         (starting from final_T)
//   dL/df_i  = a_i T_i gout
//   dL/da_i  = T_i (f_i . gout) - (S_i . gout) / (1 - a_i),   S_i = sum_{j after i} f_j a_j T_j
// ("sum" blend: T_i = 1, dL/df_i = a_i gout, dL/da_i = f_i . gout). dL/da_i is linear in the
// channels, so every chunk block pushes its partial dL/da_i through the rest of the chain:
//   unclamped (o g <= 0.99): dL/do = dL/da g,  dL/dpower = dL/da o g,
//   power = -0.5 (A dx^2 + 2 B dx dy + Cc dy^2), d = p - mu,
//   dL/dA = -0.5 dx^2 dL/dpower, dL/dB = -dx dy dL/dpower, dL/dCc = -0.5 dy^2 dL/dpower,
//   dL/dmu = (A dx + B dy, B dx + Cc dy) dL/dpower.
// Per Gaussian and warp the 32 pixel contributions are summed with shuffles, then one atomic
// per value goes to global memory: features straight into grad_features (dtype T), the six
// scalars (mu_x, mu_y, A, B, Cc, o) into a double scratch, as the CPU kernel accumulates them
// in double. A last per-Gaussian kernel writes grad_means / grad_opacities and maps
// dL/d(A, B, Cc) to dL/d(s_xx, s_xy, s_yy). CUDA runtime only.
#include "rasterize_bev_gaussians_common.cuh"

namespace gaussian_lss {
namespace cuda {
namespace detail {
namespace {

constexpr int kThreads = 256;
constexpr int kScalarGrads = 6;  // per Gaussian: d/d(mu_x, mu_y, A, B, Cc, o), in double

template <typename T, int CH, bool kAlphaBlend>
__global__ void __launch_bounds__(kBlockSize)
    render_backward_kernel(RenderParams<T> p, const T* __restrict__ grad_out,
                           const T* __restrict__ final_T, const int32_t* __restrict__ n_contrib,
                           T* __restrict__ grad_features, double* __restrict__ grad_scalars) {
  static_assert(sizeof(SharedBatch<T, CH>) + sizeof(int) <= 48 * 1024,
                "static shared memory over 48 KiB");
  __shared__ SharedBatch<T, CH> sh;
  __shared__ int s_max_last;

  const BlockTile bt = block_tile(p);
  const bool inside = bt.px < p.width && bt.py < p.height;
  const T pcx = static_cast<T>(bt.px) + T(0.5);
  const T pcy = static_cast<T>(bt.py) + T(0.5);
  const int2 range = tile_range(p, bt.tile_global);
  const int list_len = range.y - range.x;
  const int64_t c0 = static_cast<int64_t>(bt.chunk) * CH;
  const int nc = static_cast<int>(p.channels - c0 < CH ? p.channels - c0 : CH);
  const int lane = static_cast<int>(threadIdx.x) & 31;

  const int64_t hw = static_cast<int64_t>(p.height) * p.width;
  const int64_t pix = static_cast<int64_t>(bt.py) * p.width + bt.px;
  int last = 0;
  T trans = T(1);  // transmittance after the Gaussian visited last (in reverse)
  T gout[CH];
  T acc_s[CH];     // S: what the Gaussians after the current one composited
#pragma unroll
  for (int k = 0; k < CH; ++k) {
    gout[k] = T(0);
    acc_s[k] = T(0);
  }
  if (inside) {
    last = n_contrib[bt.sample * hw + pix];
    // Guards against a foreign n_contrib (e.g. from another backend): never read past the list.
    last = last < 0 ? 0 : (last > list_len ? list_len : last);
    if constexpr (kAlphaBlend) trans = final_T[bt.sample * hw + pix];
    const int64_t g_base = (bt.sample * p.channels + c0) * hw + pix;
#pragma unroll
    for (int k = 0; k < CH; ++k) {
      if (k < nc) gout[k] = grad_out[g_base + k * hw];
    }
  }

  if (threadIdx.x == 0) s_max_last = 0;
  __syncthreads();
  if (last > 0) atomicMax(&s_max_last, last);
  __syncthreads();
  const int max_last = s_max_last;

  for (int end = max_last; end > 0; end -= kBlockSize) {
    const int count = end < kBlockSize ? end : kBlockSize;
    __syncthreads();  // the previous batch is no longer read
    // Slot s holds list position end - 1 - s, so slots run in reverse compositing order.
    const int top = range.x + end - 1;
    sh.load(p, count, [top](int s) { return top - s; }, c0, nc);

    for (int j = 0; j < count; ++j) {
      const int pos = end - 1 - j;
      // Uniform control flow up to the shuffles: every lane of the warp reaches them.
      bool active = pos < last;
      PixelAlpha<T> pa{};
      if (active) {
        pa = pixel_alpha(pcx, pcy, sh.mx[j], sh.my[j], sh.a[j], sh.b[j], sh.c[j], sh.o[j],
                         sh.r[j]);
        active = pa.hit;
      }
      T w = T(0);  // a_i T_i: the weight of f_i in this pixel
      T g_mx = T(0), g_my = T(0), g_a = T(0), g_b = T(0), g_c = T(0), g_o = T(0);
      if (active) {
        const T* f = &sh.f[j * CH];
        T dot_f = T(0);
#pragma unroll
        for (int k = 0; k < CH; ++k) dot_f += f[k] * gout[k];
        T dl_da;
        if constexpr (kAlphaBlend) {
          const T one_minus = sub_rn(T(1), pa.alpha);
          const T t_i = trans / one_minus;
          T dot_s = T(0);
#pragma unroll
          for (int k = 0; k < CH; ++k) dot_s += acc_s[k] * gout[k];
          w = pa.alpha * t_i;
          dl_da = t_i * dot_f - dot_s / one_minus;
#pragma unroll
          for (int k = 0; k < CH; ++k) acc_s[k] += f[k] * w;
          trans = t_i;
        } else {
          w = pa.alpha;
          dl_da = dot_f;
        }
        if (!pa.clamped) {
          g_o = dl_da * pa.g;
          const T dl_dpow = dl_da * pa.alpha;  // dL/da * o * g
          const T dx = pa.dx;
          const T dy = pa.dy;
          g_a = T(-0.5) * dl_dpow * dx * dx;
          g_b = -dl_dpow * dx * dy;
          g_c = T(-0.5) * dl_dpow * dy * dy;
          g_mx = dl_dpow * (sh.a[j] * dx + sh.b[j] * dy);
          g_my = dl_dpow * (sh.b[j] * dx + sh.c[j] * dy);
        }
      }
      if (!__any_sync(0xffffffffu, active)) continue;  // warp-uniform

      // Lane k ends up holding the warp's sum for channel k, lanes 0-5 those of the scalars,
      // so each warp issues at most two atomic instructions per Gaussian.
      T mine_f = T(0);
#pragma unroll
      for (int k = 0; k < CH; ++k) {
        if (k < nc) {  // uniform
          // Selected, not multiplied: a lane this Gaussian does not reach may hold an Inf
          // grad_out, and 0 * Inf would make the warp's sum NaN (the CPU kernel skips it).
          const T v = warp_allsum(active ? w * gout[k] : T(0));
          if (lane == k) mine_f = v;
        }
      }
      const T s0 = warp_allsum(g_mx);
      const T s1 = warp_allsum(g_my);
      const T s2 = warp_allsum(g_a);
      const T s3 = warp_allsum(g_b);
      const T s4 = warp_allsum(g_c);
      const T s5 = warp_allsum(g_o);
      const T mine_s = lane == 0 ? s0 : lane == 1 ? s1 : lane == 2 ? s2
                     : lane == 3 ? s3 : lane == 4 ? s4 : s5;
      const int64_t gid = sh.id[j];
      if (lane < nc) atomicAdd(&grad_features[gid * p.channels + c0 + lane], mine_f);
      if (lane < kScalarGrads) {
        atomicAdd(&grad_scalars[gid * kScalarGrads + lane], static_cast<double>(mine_s));
      }
    }
  }
}

// Writes grad_means and grad_opacities and maps dL/d(A, B, Cc) to dL/d(s_xx, s_xy, s_yy),
// in double, with (A, B, Cc) = (s_yy, -s_xy, s_xx) / det:
//   dL/ds_xx = -(gA s_yy^2 - gB s_xy s_yy + gC s_xy^2) / det^2
//   dL/ds_yy = -(gA s_xy^2 - gB s_xy s_xx + gC s_xx^2) / det^2
//   dL/ds_xy = (2 gA s_xy s_yy - gB (s_xx s_yy + s_xy^2) + 2 gC s_xx s_xy) / det^2
// (s_xy is one parameter in both off-diagonal entries). Invalid Gaussians were never binned,
// so their scalars are 0; their covariance gradient is set to 0 explicitly (det may be 0).
template <typename T>
__global__ void finalize_kernel(int64_t n, const T* __restrict__ means,
                                const T* __restrict__ covs, const T* __restrict__ opacities,
                                const double* __restrict__ grad_scalars,
                                T* __restrict__ grad_means, T* __restrict__ grad_covs,
                                T* __restrict__ grad_opacities) {
  const int64_t i = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (i >= n) return;
  const double* gs = grad_scalars + kScalarGrads * i;
  grad_means[2 * i + 0] = static_cast<T>(gs[0]);
  grad_means[2 * i + 1] = static_cast<T>(gs[1]);
  grad_opacities[i] = static_cast<T>(gs[5]);
  Geometry<T> geo;
  if (!gaussian_geometry(means[2 * i + 0], means[2 * i + 1], covs[3 * i + 0], covs[3 * i + 1],
                         covs[3 * i + 2], opacities[i], &geo)) {
    grad_covs[3 * i + 0] = T(0);
    grad_covs[3 * i + 1] = T(0);
    grad_covs[3 * i + 2] = T(0);
    return;
  }
  const double sxx = covs[3 * i + 0];
  const double sxy = covs[3 * i + 1];
  const double syy = covs[3 * i + 2];
  const double ga = gs[2];
  const double gb = gs[3];
  const double gc = gs[4];
  const double det = sxx * syy - sxy * sxy;
  const double inv_det2 = 1.0 / (det * det);
  grad_covs[3 * i + 0] =
      static_cast<T>(-(ga * syy * syy - gb * sxy * syy + gc * sxy * sxy) * inv_det2);
  grad_covs[3 * i + 1] = static_cast<T>(
      (2.0 * ga * sxy * syy - gb * (sxx * syy + sxy * sxy) + 2.0 * gc * sxx * sxy) * inv_det2);
  grad_covs[3 * i + 2] =
      static_cast<T>(-(ga * sxy * sxy - gb * sxy * sxx + gc * sxx * sxx) * inv_det2);
}

template <typename T, int CH, bool kAlphaBlend>
Result launch_backward(const RenderParams<T>& p, int64_t num_blocks, const BackwardArgs<T>& a,
                       double* grad_scalars, cudaStream_t stream) {
  GLSS_CUDA_TRY(launch_kernel(render_backward_kernel<T, CH, kAlphaBlend>,
                              static_cast<unsigned int>(num_blocks), kBlockSize, 0, stream, p,
                              a.grad_out, a.final_T, a.n_contrib, a.grad_features, grad_scalars),
                "render_backward_kernel launch");
  return Result{};
}

template <typename T, bool kAlphaBlend>
Result dispatch_backward(int width_ch, const RenderParams<T>& p, int64_t num_blocks,
                         const BackwardArgs<T>& a, double* grad_scalars, cudaStream_t stream) {
  switch (width_ch) {
    case 1:
      return launch_backward<T, 1, kAlphaBlend>(p, num_blocks, a, grad_scalars, stream);
    case 4:
      return launch_backward<T, 4, kAlphaBlend>(p, num_blocks, a, grad_scalars, stream);
    case 16:
      return launch_backward<T, 16, kAlphaBlend>(p, num_blocks, a, grad_scalars, stream);
    case 32:
      if constexpr (ChunkWidths<T>::kMax >= 32) {
        return launch_backward<T, 32, kAlphaBlend>(p, num_blocks, a, grad_scalars, stream);
      }
      break;
    default:
      break;
  }
  return failure(Status::kBadArgument, "no kernel for this channel chunk width");
}

template <typename T>
Result backward_impl(const GaussianInputs<T>& in, const BackwardArgs<T>& a,
                     ScratchAllocator scratch, cudaStream_t stream) {
  GLSS_RESULT_TRY(check_inputs(in));
  const int64_t n = in.num_gaussians;
  if (n == 0) return Result{};  // every gradient is empty
  if (a.grad_means == nullptr || a.grad_covs == nullptr || a.grad_opacities == nullptr ||
      (in.channels > 0 && a.grad_features == nullptr)) {
    return failure(Status::kBadArgument, "null gradient output");
  }
  GLSS_CUDA_TRY(cudaMemsetAsync(a.grad_means, 0, sizeof(T) * 2 * n, stream),
                "cudaMemsetAsync(grad_means)");
  GLSS_CUDA_TRY(cudaMemsetAsync(a.grad_covs, 0, sizeof(T) * 3 * n, stream),
                "cudaMemsetAsync(grad_covs)");
  GLSS_CUDA_TRY(cudaMemsetAsync(a.grad_opacities, 0, sizeof(T) * n, stream),
                "cudaMemsetAsync(grad_opacities)");
  if (in.channels > 0) {
    GLSS_CUDA_TRY(cudaMemsetAsync(a.grad_features, 0, sizeof(T) * n * in.channels, stream),
                  "cudaMemsetAsync(grad_features)");
  }
  const int64_t num_pixels = in.batch_size * in.height * in.width;
  if (num_pixels == 0) return Result{};
  if ((a.grad_out == nullptr && in.channels > 0) || a.final_T == nullptr ||
      a.n_contrib == nullptr) {
    return failure(Status::kBadArgument, "null grad_out / final_T / n_contrib");
  }

  if (a.tile_offsets == nullptr && (a.flatten_ids != nullptr || a.num_pairs != 0)) {
    return failure(Status::kBadArgument, "flatten_ids without tile_offsets");
  }
  // The forward's lists when given (only the per-Gaussian preprocessing and a check of the
  // lists run), else the same binning again.
  BinningTarget target;
  target.given_offsets = a.tile_offsets;
  target.given_ids = a.flatten_ids;
  target.given_pairs = a.num_pairs;
  Binning<T> bins;
  GLSS_RESULT_TRY(bin_gaussians(in, target, scratch, stream, &bins));
  if (bins.num_pairs == 0) return Result{};  // no Gaussian reaches any pixel

  double* grad_scalars = nullptr;
  GLSS_RESULT_TRY(take(scratch, static_cast<std::size_t>(kScalarGrads * n), &grad_scalars,
                       "scalar gradients"));
  GLSS_CUDA_TRY(cudaMemsetAsync(grad_scalars, 0, sizeof(double) * kScalarGrads * n, stream),
                "cudaMemsetAsync(scalar gradients)");

  const int width_ch = chunk_width<T>(in.channels);
  const int64_t chunks = in.channels > 0 ? (in.channels + width_ch - 1) / width_ch : 1;
  const int64_t tiles_per_sample = static_cast<int64_t>(bins.tiles_x) * bins.tiles_y;
  const int64_t num_blocks = in.batch_size * tiles_per_sample * chunks;
  if (num_blocks >= (int64_t{1} << 31)) return failure(Status::kTooLarge, "grid too large");

  RenderParams<T> p;
  p.offsets = bins.offsets;
  p.point_list = bins.point_list;
  p.num_pairs = bins.num_pairs;
  p.num_tiles = in.batch_size * tiles_per_sample;
  p.means = in.means;
  p.conic = bins.conic;
  p.opacities = in.opacities;
  p.radius = bins.radius;
  p.features = in.features;
  p.channels = in.channels;
  p.tiles_per_sample = tiles_per_sample;
  p.height = static_cast<int>(in.height);
  p.width = static_cast<int>(in.width);
  p.tiles_x = bins.tiles_x;
  p.num_chunks = static_cast<int>(chunks);
  if (in.blend == Blend::kAlpha) {
    GLSS_RESULT_TRY(dispatch_backward<T, true>(width_ch, p, num_blocks, a, grad_scalars, stream));
  } else {
    GLSS_RESULT_TRY(dispatch_backward<T, false>(width_ch, p, num_blocks, a, grad_scalars, stream));
  }

  GLSS_CUDA_TRY(launch_kernel(finalize_kernel<T>, blocks_for(n, kThreads), kThreads, 0, stream, n,
                              in.means, in.covs, in.opacities, grad_scalars, a.grad_means,
                              a.grad_covs, a.grad_opacities),
                "finalize_kernel launch");
  return Result{};
}

}  // namespace
}  // namespace detail

Result rasterize_backward(const GaussianInputs<float>& in, const BackwardArgs<float>& args,
                          ScratchAllocator scratch, cudaStream_t stream) {
  return detail::backward_impl(in, args, scratch, stream);
}

Result rasterize_backward(const GaussianInputs<double>& in, const BackwardArgs<double>& args,
                          ScratchAllocator scratch, cudaStream_t stream) {
  return detail::backward_impl(in, args, scratch, stream);
}

}  // namespace cuda
}  // namespace gaussian_lss
