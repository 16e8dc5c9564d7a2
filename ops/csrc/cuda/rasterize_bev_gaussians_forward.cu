// Forward of the Gaussian BEV splatting op on CUDA: binning (binning.cu, its lists written to
// the op's tile_offsets / flatten_ids outputs), then one block per (sample, 16x16 tile,
// channel chunk) that walks the tile's opacity-sorted list in batches of kBlockSize Gaussians
// staged in shared memory, one thread per pixel.
// CUDA runtime only.
#include "rasterize_bev_gaussians_common.cuh"

namespace gaussian_lss {
namespace cuda {
namespace detail {
namespace {

template <typename T, int CH, bool kAlphaBlend>
__global__ void __launch_bounds__(kBlockSize)
    render_forward_kernel(RenderParams<T> p, T* __restrict__ out, T* __restrict__ final_T,
                          int32_t* __restrict__ n_contrib) {
  static_assert(sizeof(SharedBatch<T, CH>) <= 48 * 1024, "static shared memory over 48 KiB");
  __shared__ SharedBatch<T, CH> sh;

  const BlockTile bt = block_tile(p);
  const bool inside = bt.px < p.width && bt.py < p.height;
  const T pcx = static_cast<T>(bt.px) + T(0.5);
  const T pcy = static_cast<T>(bt.py) + T(0.5);
  const int2 range = tile_range(p, bt.tile_global);
  const int list_len = range.y - range.x;
  const int64_t c0 = static_cast<int64_t>(bt.chunk) * CH;
  const int nc = static_cast<int>(p.channels - c0 < CH ? p.channels - c0 : CH);

  T acc[CH];
#pragma unroll
  for (int k = 0; k < CH; ++k) acc[k] = T(0);
  T trans = T(1);
  int last = 0;         // 1 + list position of the last composited Gaussian
  bool done = !inside;  // pixels past the image edge only help loading

  for (int base = 0; base < list_len; base += kBlockSize) {
    // Also the barrier that protects the shared batch of the previous round.
    if (__syncthreads_count(done) == kBlockSize) break;
    const int count = list_len - base < kBlockSize ? list_len - base : kBlockSize;
    const int first = range.x + base;
    sh.load(p, count, [first](int s) { return first + s; }, c0, nc);

    for (int j = 0; !done && j < count; ++j) {
      const PixelAlpha<T> pa =
          pixel_alpha(pcx, pcy, sh.mx[j], sh.my[j], sh.a[j], sh.b[j], sh.c[j], sh.o[j], sh.r[j]);
      if (!pa.hit) continue;
      const T* f = &sh.f[j * CH];
      if constexpr (kAlphaBlend) {
        const T test_T = mul_rn(trans, sub_rn(T(1), pa.alpha));
        if (test_T < T(kMinTransmittance)) {
          done = true;  // this Gaussian and all later ones are not composited
          continue;
        }
        const T w = mul_rn(pa.alpha, trans);
#pragma unroll
        for (int k = 0; k < CH; ++k) acc[k] += f[k] * w;
        trans = test_T;
      } else {
#pragma unroll
        for (int k = 0; k < CH; ++k) acc[k] += f[k] * pa.alpha;
      }
      last = base + j + 1;
    }
  }

  if (!inside) return;
  const int64_t hw = static_cast<int64_t>(p.height) * p.width;
  const int64_t pix = static_cast<int64_t>(bt.py) * p.width + bt.px;
  const int64_t out_base = (bt.sample * p.channels + c0) * hw + pix;
#pragma unroll
  for (int k = 0; k < CH; ++k) {
    if (k < nc) out[out_base + k * hw] = acc[k];
  }
  if (bt.chunk == 0) {
    // All chunks take the same decisions (they depend on alphas only); one writes them.
    final_T[bt.sample * hw + pix] = kAlphaBlend ? trans : T(1);
    n_contrib[bt.sample * hw + pix] = last;
  }
}

template <typename T, int CH, bool kAlphaBlend>
Result launch_forward(const RenderParams<T>& p, int64_t num_blocks, const ForwardOutputs<T>& o,
                      cudaStream_t stream) {
  GLSS_CUDA_TRY(launch_kernel(render_forward_kernel<T, CH, kAlphaBlend>,
                              static_cast<unsigned int>(num_blocks), kBlockSize, 0, stream, p,
                              o.out, o.final_T, o.n_contrib),
                "render_forward_kernel launch");
  return Result{};
}

template <typename T, bool kAlphaBlend>
Result dispatch_forward(int width_ch, const RenderParams<T>& p, int64_t num_blocks,
                        const ForwardOutputs<T>& o, cudaStream_t stream) {
  switch (width_ch) {
    case 1:
      return launch_forward<T, 1, kAlphaBlend>(p, num_blocks, o, stream);
    case 4:
      return launch_forward<T, 4, kAlphaBlend>(p, num_blocks, o, stream);
    case 16:
      return launch_forward<T, 16, kAlphaBlend>(p, num_blocks, o, stream);
    case 32:
      if constexpr (ChunkWidths<T>::kMax >= 32) {
        return launch_forward<T, 32, kAlphaBlend>(p, num_blocks, o, stream);
      }
      break;
    default:
      break;
  }
  return failure(Status::kBadArgument, "no kernel for this channel chunk width");
}

template <typename T>
Result forward_impl(const GaussianInputs<T>& in, const ForwardOutputs<T>& o,
                    ScratchAllocator scratch, cudaStream_t stream) {
  GLSS_RESULT_TRY(check_inputs(in));
  const int64_t num_pixels = in.batch_size * in.height * in.width;
  if (num_pixels == 0) return Result{};  // every output is empty
  if (o.out == nullptr && in.channels > 0) return failure(Status::kBadArgument, "null out");
  if (o.final_T == nullptr || o.n_contrib == nullptr || o.tile_offsets == nullptr ||
      o.flatten_ids.allocate == nullptr) {
    return failure(Status::kBadArgument, "null final_T / n_contrib / tile_offsets / flatten_ids");
  }

  // The lists go straight to the op's outputs: tile_offsets, and flatten_ids from its allocator.
  BinningTarget target;
  target.offsets_out = o.tile_offsets;
  target.lists_out = &o.flatten_ids;
  Binning<T> bins;
  GLSS_RESULT_TRY(bin_gaussians(in, target, scratch, stream, &bins));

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
    return dispatch_forward<T, true>(width_ch, p, num_blocks, o, stream);
  }
  return dispatch_forward<T, false>(width_ch, p, num_blocks, o, stream);
}

}  // namespace
}  // namespace detail

Result rasterize_forward(const GaussianInputs<float>& in, const ForwardOutputs<float>& out,
                         ScratchAllocator scratch, cudaStream_t stream) {
  return detail::forward_impl(in, out, scratch, stream);
}

Result rasterize_forward(const GaussianInputs<double>& in, const ForwardOutputs<double>& out,
                         ScratchAllocator scratch, cudaStream_t stream) {
  return detail::forward_impl(in, out, scratch, stream);
}

}  // namespace cuda
}  // namespace gaussian_lss
