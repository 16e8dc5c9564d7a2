// The exact CUDA source ../rasterize_bev_gaussians_forward.cu, compiled as C++ by the host
// compiler against the emulation layer (README.md). No code of its own.
#include "../rasterize_bev_gaussians_forward.cu"
