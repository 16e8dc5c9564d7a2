// Test-only stand-in for <cuda_runtime.h>: the CUDA emulation's runtime (../cuda_emulation.h).
// The emulation build puts tests/ops/cuda_emulation/include first on its include path, so the
// unchanged CUDA sources of ops/csrc/cuda/ compile against it with the host compiler.
#pragma once

#include "../cuda_emulation.h"
