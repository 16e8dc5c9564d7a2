// Test-only stand-in for <cuda_runtime_api.h>: the CUDA emulation's runtime (../cuda_emulation.h);
// see cuda_runtime.h here.
#pragma once

#include "../cuda_emulation.h"
