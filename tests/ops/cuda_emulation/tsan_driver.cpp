// Standalone driver of the emulated CUDA launchers, built with -fsanitize=thread by the race
// check (README.md, tests/ops/test_cuda_emulation.py). No torch: it calls the torch-free
// launchers of ops/csrc/cuda/rasterize_bev_gaussians_cuda.h on host arrays.
//
//   tsan_driver kernels        forward + backward, both blends, float and double, on a small
//                              scene with several tiles, shared batches and channel chunks
//   tsan_driver selftest-race  a kernel that reads its neighbour's shared-memory slot without
//                              a barrier: ThreadSanitizer must report it (the check's control)
//   tsan_driver selftest-ok    the same kernel with the barrier: no report
//   tsan_driver selftest-divergent  a kernel whose thread 0 exits before a __syncthreads: the
//                              launch must fail with the emulator's deadlock description
//
// Prints one checksum line per run and exits 0; ThreadSanitizer reports go to stderr.
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include "cuda/rasterize_bev_gaussians_common.cuh"

namespace {

using namespace gaussian_lss::cuda;

void* host_alloc(void* context, std::size_t bytes) {
  auto* blocks = static_cast<std::vector<void*>*>(context);
  void* p = std::aligned_alloc(256, (bytes + 255) / 256 * 256);
  blocks->push_back(p);
  return p;
}

// 40 Gaussians spread over a 40 x 24 grid (3 x 2 tiles, partial edge tiles) and two samples,
// plus `stacked` small faint ones on the first tile of sample 0, whose list then exceeds one
// shared batch of kBlockSize when stacked > 216 (the backward's shuffles make those costly
// under TSan, so only a one-channel run has them).
template <typename T>
int run_kernels(Blend blend, int channels, int stacked) {
  const int n = 40 + stacked, batch = 2, height = 24, width = 40;
  std::vector<T> means(2 * n), covs(3 * n), feats(static_cast<std::size_t>(n) * channels),
      opac(n);
  std::vector<int64_t> bids(n);
  unsigned state = 12345u;
  auto uniform = [&state]() {
    state = state * 1664525u + 1013904223u;
    return static_cast<double>(state >> 8) / static_cast<double>(1u << 24);
  };
  for (int i = 0; i < n; ++i) {
    const bool stacked = i >= 40;
    means[2 * i + 0] = static_cast<T>(stacked ? 4.0 + 8.0 * uniform() : -3.0 + 46.0 * uniform());
    means[2 * i + 1] = static_cast<T>(stacked ? 4.0 + 8.0 * uniform() : -3.0 + 30.0 * uniform());
    const double a = stacked ? 0.5 + uniform() : 0.5 + 8.0 * uniform();
    covs[3 * i + 0] = static_cast<T>(a);
    covs[3 * i + 1] = static_cast<T>(0.3 * uniform());
    covs[3 * i + 2] = static_cast<T>(a * (0.5 + uniform()));
    opac[i] = static_cast<T>(stacked ? 0.05 + 0.1 * uniform() : 0.1 + 0.9 * uniform());
    bids[i] = stacked ? 0 : i % batch;
    for (int c = 0; c < channels; ++c) feats[static_cast<std::size_t>(i) * channels + c] =
        static_cast<T>(uniform() - 0.5);
  }
  GaussianInputs<T> in;
  in.means = means.data();
  in.covs = covs.data();
  in.features = feats.data();
  in.opacities = opac.data();
  in.batch_ids = bids.data();
  in.num_gaussians = n;
  in.channels = channels;
  in.batch_size = batch;
  in.height = height;
  in.width = width;
  in.blend = blend;
  const std::size_t pixels = static_cast<std::size_t>(batch) * height * width;
  std::vector<T> out(pixels * channels), final_t(pixels);
  std::vector<int32_t> n_contrib(pixels);
  std::vector<void*> blocks;
  const ScratchAllocator scratch{&host_alloc, &blocks};
  // The forward's tile lists, handed to the backward (as the op does).
  std::vector<int32_t> tile_offsets(static_cast<std::size_t>(batch) * ((height + 15) / 16) *
                                    ((width + 15) / 16));
  std::vector<int32_t> flatten_ids;
  ForwardOutputs<T> fo{out.data(), final_t.data(), n_contrib.data()};
  fo.tile_offsets = tile_offsets.data();
  fo.flatten_ids = ListAllocator{[](void* context, int64_t num_pairs) -> int32_t* {
                                   auto* ids = static_cast<std::vector<int32_t>*>(context);
                                   ids->resize(static_cast<std::size_t>(num_pairs));
                                   return ids->data();
                                 },
                                 &flatten_ids};
  Result r = rasterize_forward(in, fo, scratch, nullptr);
  if (!r.ok()) {
    std::fprintf(stderr, "forward failed: %s (%s): %s\n", status_message(r.status), r.where,
                 cudaGetErrorString(r.cuda_error));
    return 1;
  }
  std::vector<T> gout(out.size()), gm(2 * n), gc(3 * n), gf(feats.size()), go(n);
  for (std::size_t i = 0; i < gout.size(); ++i) gout[i] = static_cast<T>(uniform() - 0.5);
  BackwardArgs<T> ba{gout.data(), final_t.data(), n_contrib.data(), gm.data(), gc.data(),
                     gf.data(), go.data()};
  ba.tile_offsets = tile_offsets.data();
  ba.flatten_ids = flatten_ids.data();
  ba.num_pairs = static_cast<int64_t>(flatten_ids.size());
  r = rasterize_backward(in, ba, scratch, nullptr);
  if (!r.ok()) {
    std::fprintf(stderr, "backward failed: %s (%s): %s\n", status_message(r.status), r.where,
                 cudaGetErrorString(r.cuda_error));
    return 1;
  }
  double sum_out = 0, sum_grad = 0;
  for (T v : out) sum_out += v;
  for (T v : gf) sum_grad += v;
  for (T v : gm) sum_grad += v;
  for (T v : gc) sum_grad += v;
  for (T v : go) sum_grad += v;
  std::printf("%s %s C=%d: out %.6g grads %.6g\n", sizeof(T) == 4 ? "float" : "double",
              blend == Blend::kAlpha ? "alpha" : "sum", channels, sum_out, sum_grad);
  for (void* p : blocks) std::free(p);
  return 0;
}

// Thread t writes slot t, then reads slot t + 1 (written by another thread, in another warp for
// t = 31): correct only with the barrier in between.
template <bool kBarrier>
__global__ void neighbour_kernel(int* out) {
  __shared__ int slots[64];
  const int t = static_cast<int>(threadIdx.x);
  slots[t] = 10 * t;
  if (kBarrier) __syncthreads();
  out[t] = slots[(t + 1) % 64];
}

template <bool kBarrier>
int run_selftest() {
  std::vector<int> out(64, -1);
  const cudaError_t err =
      detail::launch_kernel(neighbour_kernel<kBarrier>, 1, 64, 0, nullptr, out.data());
  if (err != cudaSuccess) {
    std::fprintf(stderr, "selftest launch failed: %s\n", cudaGetErrorString(err));
    return 1;
  }
  std::printf("selftest out[0] = %d\n", out[0]);
  return 0;
}

__global__ void divergent_kernel(int* out) {
  if (threadIdx.x == 0) return;
  __syncthreads();
  out[threadIdx.x] = 1;
}

// Prints the launch error; exits 0 only when the launch failed as it must.
int run_divergent() {
  std::vector<int> out(64, 0);
  const cudaError_t err = detail::launch_kernel(divergent_kernel, 1, 64, 0, nullptr, out.data());
  std::printf("divergent launch: %s\n", cudaGetErrorString(err));
  return err == cudaErrorLaunchFailure ? 0 : 1;
}

}  // namespace

int main(int argc, char** argv) {
  const std::string mode = argc > 1 ? argv[1] : "";
  if (mode == "selftest-race") return run_selftest<false>();
  if (mode == "selftest-ok") return run_selftest<true>();
  if (mode == "selftest-divergent") return run_divergent();
  if (mode != "kernels") {
    std::fprintf(stderr, "usage: %s kernels | selftest-race | selftest-ok | selftest-divergent\n",
                 argv[0]);
    return 2;
  }
  int rc = 0;
  // Channel counts: one full chunk, and several chunks with a partial last one.
  rc |= run_kernels<float>(Blend::kAlpha, 33, 0);
  rc |= run_kernels<float>(Blend::kAlpha, 1, 240);
  rc |= run_kernels<double>(Blend::kSum, 5, 0);
  return rc;
}
