// The exact CUDA source ops/csrc/cuda/rasterize_bev_gaussians_backward.cu, compiled as C++ by the
// host compiler against the emulation's include/ (README.md). No code of its own.
#include "cuda/rasterize_bev_gaussians_backward.cu"
