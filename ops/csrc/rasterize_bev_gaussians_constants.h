// The constants of the Gaussian BEV splatting op that every backend shares: the CPU kernel,
// the CUDA kernels (compiled by nvcc, so this header includes no torch / ATen and no CUDA
// header), the torch side and the Meta kernel. ops/reference.py has the same numbers.
#pragma once

#include <cstdint>

namespace gaussian_lss {

constexpr double kMaxAlpha = 0.99;           // a_i = min(kMaxAlpha, o_i g_i)
constexpr double kMinAlpha = 1.0 / 255.0;    // a_i below this contributes nothing
constexpr double kMinTransmittance = 1e-4;   // alpha blend stops before T would drop below
constexpr double kFootprintSigmas = 3.0;     // radius = ceil(3 sqrt(lambda_max))

// Edge in pixels of the square tiles every backend bins the Gaussians into: the forward's
// `tile_offsets` output has one element per tile, (B, ceil(H / kBinTile), ceil(W / kBinTile)).
constexpr int kBinTile = 16;

// The per-Gaussian value checks of the input contract (docs/ops.md, "Input contract"), in the
// order they are made: the first failing one of the lowest failing Gaussian is reported.
// kNone is also the number of checks (the CUDA kernels encode (Gaussian, check) as
// kNone * i + check).
enum class BadValue : int { kBatchId = 0, kMeans = 1, kCovs = 2, kOpacities = 3, kNone = 4 };

}  // namespace gaussian_lss
