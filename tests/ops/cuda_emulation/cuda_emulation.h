// CUDA execution model on the CPU, for the test suite's emulation build of the kernels in
// ops/csrc/cuda/*.cu (README.md here). include/cuda_runtime.h and include/cuda_runtime_api.h
// stand in for the CUDA runtime's headers with this one (the emulation build puts include/
// first on its include path): the same .cu files then compile as C++ with the host compiler,
// and every kernel launch (cudaLaunchKernel, which the kernels' launch_kernel calls) runs a
// grid of blocks on the calling OS thread, one block after another, each block's threads as
// cooperative fibers.
//
// Why fibers on one OS thread and not one OS thread per CUDA thread:
// - `__shared__` can simply be a function-local `static`: only one block runs at a time, and
//   all of its threads see the same object, as on the GPU;
// - a barrier (`__syncthreads`, a warp shuffle) is a yield to a deterministic round-robin
//   scheduler, a few nanoseconds, where 256 OS threads would need a kernel round trip each;
// - scheduling is reproducible, and can be reversed (set_schedule) to expose order-dependent
//   code (a missing barrier reads stale data in one order or the other);
// - ThreadSanitizer still sees every fiber as its own thread (its fiber API), with
//   happens-before only where CUDA guarantees it (barriers, shuffles, kernel boundaries), so a
//   missing barrier is reported as a data race (cuda_emulation.cpp, tsan_driver.cpp).
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <tuple>
#include <type_traits>
#include <utility>

// ---------------------------------------------------------------------------------------------
// Qualifiers. `__shared__` variables are declared inside kernels; as function-local statics they
// are one object per kernel instantiation, which the threads of the running block share. Blocks
// never run concurrently (the launcher holds a lock), so no block sees another's data mid-run.
#define __global__
#define __device__
#define __host__
#define __forceinline__ inline
#define __shared__ static
#define __launch_bounds__(...)

// ---------------------------------------------------------------------------------------------
// Vector types and the runtime API types the kernels and the launchers use.

struct dim3 {
  unsigned int x, y, z;
  constexpr dim3(unsigned int vx = 1, unsigned int vy = 1, unsigned int vz = 1)
      : x(vx), y(vy), z(vz) {}
};
struct uint3 {
  unsigned int x, y, z;
};
struct int2 {
  int x, y;
};
struct int4 {
  int x, y, z, w;
};
inline int4 make_int4(int x, int y, int z, int w) { return int4{x, y, z, w}; }
inline int2 make_int2(int x, int y) { return int2{x, y}; }

enum cudaError_t : int {
  cudaSuccess = 0,
  cudaErrorInvalidValue = 1,
  cudaErrorInvalidConfiguration = 9,
  cudaErrorLaunchFailure = 719,  // a fault inside an emulated kernel (see cudaGetErrorString)
};
enum cudaMemcpyKind : int {
  cudaMemcpyHostToHost = 0,
  cudaMemcpyHostToDevice = 1,
  cudaMemcpyDeviceToHost = 2,
  cudaMemcpyDeviceToDevice = 3,
  cudaMemcpyDefault = 4,
};
struct CUstream_st;
using cudaStream_t = CUstream_st*;
// Only named by TensorRT's headers (the TensorRT plugin's test build); never created here.
struct CUevent_st;
using cudaEvent_t = CUevent_st*;

// Host memory is device memory here, and every stream operation runs when it is queued (the
// emulated device has one in-order queue that is always drained): async copies and sets are
// memcpy / memset, synchronisation returns at once.
cudaError_t cudaMemcpyAsync(void* dst, const void* src, std::size_t bytes, cudaMemcpyKind kind,
                            cudaStream_t stream);
cudaError_t cudaMemsetAsync(void* dst, int value, std::size_t bytes, cudaStream_t stream);
cudaError_t cudaStreamSynchronize(cudaStream_t stream);
cudaError_t cudaDeviceSynchronize();
// Returns and clears the error of the last launch, as CUDA does for launch errors; a fault
// inside a kernel (a barrier that not all threads reach, an unsupported shuffle mask) is also
// reported here, with its description in cudaGetErrorString.
cudaError_t cudaGetLastError();
cudaError_t cudaPeekAtLastError();
const char* cudaGetErrorString(cudaError_t err);

// ---------------------------------------------------------------------------------------------
// Per-thread state. threadIdx is the running fiber's; blockIdx / blockDim / gridDim belong to
// the running block. Plain globals: launches hold a process-wide lock, so one block of one
// launch runs at a time. current_fiber is read with a relaxed atomic load (a plain mov), which
// keeps ThreadSanitizer from taking the scheduler's updates of it for a race.

namespace glss_emu {

struct FiberHeader {
  uint3 thread_idx;
};
struct BlockState {
  uint3 block_idx;
  dim3 block_dim;
  dim3 grid_dim;
};

extern FiberHeader* current_fiber;
extern BlockState current_block;

}  // namespace glss_emu

#define threadIdx (__atomic_load_n(&::glss_emu::current_fiber, __ATOMIC_RELAXED)->thread_idx)
#define blockIdx (::glss_emu::current_block.block_idx)
#define blockDim (::glss_emu::current_block.block_dim)
#define gridDim (::glss_emu::current_block.grid_dim)

static constexpr int warpSize = 32;

// ---------------------------------------------------------------------------------------------
// Synchronisation (implemented by the scheduler in cuda_emulation.cpp). Every thread of the
// block must reach the same block barrier, and all 32 lanes of a warp the same warp operation
// (the kernels only use full masks); anything else stops the launch with an error, where a GPU
// would hang or be undefined.

namespace glss_emu {
int block_barrier(int predicate, bool counting);
// Exchanges one 64-bit word among the lanes of the calling warp: returns what lane
// `source_of(lane)` contributed. `op` names the intrinsic for error messages.
uint64_t warp_exchange(unsigned int mask, uint64_t mine, int src_lane_xor, int src_lane,
                       const char* op);
int warp_vote(unsigned int mask, int predicate, bool all);
}  // namespace glss_emu

inline void __syncthreads() { glss_emu::block_barrier(1, false); }
inline int __syncthreads_count(int predicate) {
  return glss_emu::block_barrier(predicate != 0, true);
}
inline int __syncthreads_or(int predicate) {
  return glss_emu::block_barrier(predicate != 0, true) != 0;
}
inline int __any_sync(unsigned int mask, int predicate) {
  return glss_emu::warp_vote(mask, predicate != 0, false);
}
inline int __all_sync(unsigned int mask, int predicate) {
  return glss_emu::warp_vote(mask, predicate != 0, true);
}
inline void __syncwarp(unsigned int mask = 0xffffffffu) {
  glss_emu::warp_vote(mask, 1, true);
}

namespace glss_emu {
template <typename V>
inline uint64_t to_word(V v) {
  static_assert(sizeof(V) <= 8 && std::is_trivially_copyable<V>::value, "shuffle of a big type");
  uint64_t w = 0;
  std::memcpy(&w, &v, sizeof(V));
  return w;
}
template <typename V>
inline V from_word(uint64_t w) {
  V v;
  std::memcpy(&v, &w, sizeof(V));
  return v;
}
}  // namespace glss_emu

// `width` other than 32 (sub-warp segments) is not used by the kernels and is refused.
template <typename V>
inline V __shfl_xor_sync(unsigned int mask, V v, int lane_mask, int width = warpSize) {
  if (width != warpSize) lane_mask = -1;  // refused by warp_exchange
  return glss_emu::from_word<V>(
      glss_emu::warp_exchange(mask, glss_emu::to_word(v), lane_mask, -1, "__shfl_xor_sync"));
}
template <typename V>
inline V __shfl_sync(unsigned int mask, V v, int src_lane, int width = warpSize) {
  if (width != warpSize) src_lane = -1;
  return glss_emu::from_word<V>(
      glss_emu::warp_exchange(mask, glss_emu::to_word(v), -1, src_lane, "__shfl_sync"));
}

// ---------------------------------------------------------------------------------------------
// Atomics: real atomic instructions (not needed for correctness with one OS thread, but they
// tell ThreadSanitizer these accesses are atomic, as on the GPU).

namespace glss_emu {
template <typename V>
inline V atomic_update(V* address, V (*op)(V, V), V value) {
  V old;
  __atomic_load(address, &old, __ATOMIC_RELAXED);
  V desired = op(old, value);
  while (!__atomic_compare_exchange(address, &old, &desired, false, __ATOMIC_RELAXED,
                                    __ATOMIC_RELAXED)) {
    desired = op(old, value);
  }
  return old;
}
template <typename V>
inline V add_op(V a, V b) { return a + b; }
template <typename V>
inline V min_op(V a, V b) { return b < a ? b : a; }
template <typename V>
inline V max_op(V a, V b) { return b > a ? b : a; }
}  // namespace glss_emu

inline float atomicAdd(float* a, float v) { return glss_emu::atomic_update(a, &glss_emu::add_op<float>, v); }
inline double atomicAdd(double* a, double v) { return glss_emu::atomic_update(a, &glss_emu::add_op<double>, v); }
inline int atomicAdd(int* a, int v) { return __atomic_fetch_add(a, v, __ATOMIC_RELAXED); }
inline unsigned long long atomicAdd(unsigned long long* a, unsigned long long v) {
  return __atomic_fetch_add(a, v, __ATOMIC_RELAXED);
}
inline int atomicMax(int* a, int v) { return glss_emu::atomic_update(a, &glss_emu::max_op<int>, v); }
inline int atomicMin(int* a, int v) { return glss_emu::atomic_update(a, &glss_emu::min_op<int>, v); }
inline unsigned long long atomicMin(unsigned long long* a, unsigned long long v) {
  return glss_emu::atomic_update(a, &glss_emu::min_op<unsigned long long>, v);
}
inline unsigned long long atomicMax(unsigned long long* a, unsigned long long v) {
  return glss_emu::atomic_update(a, &glss_emu::max_op<unsigned long long>, v);
}

// ---------------------------------------------------------------------------------------------
// Arithmetic intrinsics: IEEE binary32 / binary64 round-to-nearest on the host (the build uses
// -ffp-contract=off, so nothing is fused). Where CUDA differs (README.md, "Arithmetic"):
// - with --use_fast_math the f32 `_rn` intrinsics and f32 comparisons flush subnormal inputs and
//   results to zero (.ftz); here subnormals are kept, as on the CPU kernel;
// - expf under --use_fast_math is the approximate ex2.approx-based __expf (a few ulp); here
//   expf is glibc's, so the emulation takes the CPU kernel's side of every threshold decision;
// - single-precision `/` (div.approx under fast math) is IEEE division here.

inline float __fmul_rn(float a, float b) { return a * b; }
inline float __fadd_rn(float a, float b) { return a + b; }
inline float __fsub_rn(float a, float b) { return a - b; }
inline float __fdiv_rn(float a, float b) { return a / b; }
inline float __fsqrt_rn(float a) { return std::sqrt(a); }
inline double __dmul_rn(double a, double b) { return a * b; }
inline double __dadd_rn(double a, double b) { return a + b; }
inline double __dsub_rn(double a, double b) { return a - b; }
inline double __ddiv_rn(double a, double b) { return a / b; }
inline double __dsqrt_rn(double a) { return std::sqrt(a); }
inline float __expf(float a) { return std::exp(a); }
inline unsigned int __float_as_uint(float a) {
  unsigned int u;
  std::memcpy(&u, &a, sizeof(u));
  return u;
}
inline float __uint_as_float(unsigned int u) {
  float a;
  std::memcpy(&a, &u, sizeof(a));
  return a;
}
inline long long __double_as_longlong(double a) {
  long long u;
  std::memcpy(&u, &a, sizeof(u));
  return u;
}
// expf, exp, ceilf, fabsf, floor, fmax, fmin... are <cmath>'s.

// ---------------------------------------------------------------------------------------------
// Kernel launch: cudaLaunchKernel(kernel, grid, block, args, shmem, stream) runs `kernel` on the
// whole grid before it returns. args[i] points to the value of the kernel's i-th parameter (the
// runtime API's convention); the values are copied once, as CUDA copies them into the launch's
// parameter buffer. Returns the launch's error (also kept for cudaGetLastError).

namespace glss_emu {

using BodyFn = void (*)(void* closure);
// Runs `body(closure)` for every thread of every block; records launch errors for
// cudaGetLastError and returns them. Holds the launch lock while the grid runs.
cudaError_t run_grid(dim3 grid, dim3 block, std::size_t dynamic_shared, cudaStream_t stream,
                     BodyFn body, void* closure);

template <typename... Params>
struct Closure {
  void (*kernel)(Params...);
  std::tuple<std::decay_t<Params>...> params;
  static void invoke(void* self) {
    auto* c = static_cast<Closure*>(self);
    std::apply(c->kernel, c->params);
  }
};

template <typename... Params, std::size_t... I>
cudaError_t launch(void (*kernel)(Params...), dim3 grid, dim3 block, void** args,
                   std::size_t shmem, cudaStream_t stream, std::index_sequence<I...>) {
  Closure<Params...> closure{
      kernel, std::tuple<std::decay_t<Params>...>(
                  *static_cast<const std::decay_t<Params>*>(args[I])...)};
  return run_grid(grid, block, shmem, stream, &Closure<Params...>::invoke, &closure);
}

}  // namespace glss_emu

// The runtime's typed overload (cuda_runtime.h has `template <class T> cudaLaunchKernel(const T*
// func, ...)`): the kernel's parameter types come from its type.
template <typename... Params>
cudaError_t cudaLaunchKernel(void (*kernel)(Params...), dim3 grid, dim3 block, void** args,
                             std::size_t shmem = 0, cudaStream_t stream = nullptr) {
  return glss_emu::launch(kernel, grid, block, args, shmem, stream,
                          std::index_sequence_for<Params...>());
}

namespace glss_emu {

// Order in which the scheduler runs the runnable threads of a block: 0 ascending thread index
// (the default), 1 descending. Results of correct kernels do not depend on it.
void set_schedule(int order);
int schedule();

}  // namespace glss_emu
