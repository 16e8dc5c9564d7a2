// Scheduler and runtime of the CUDA emulation (cuda_emulation.h, README.md): each block of a
// launch runs its threads as fibers on the calling OS thread. A fiber runs until it reaches a
// barrier (__syncthreads*, a warp shuffle or vote), then yields; the scheduler resumes the
// runnable fibers round-robin in thread order (or its reverse, set_schedule), so a run is
// deterministic. When the last thread arrives at a barrier, every waiter becomes runnable.
//
// Under ThreadSanitizer (-fsanitize=thread) every fiber is a TSan fiber and every switch is
// declared as carrying no synchronisation; happens-before is added exactly where CUDA gives it:
// at a block barrier (among the block's threads), at a warp operation (among the warp's lanes)
// and at block / launch boundaries (with the host). An access to shared or global memory that
// only our deterministic schedule orders is then reported as a data race. The scheduler's own
// bookkeeping is hidden from TSan (ignore regions), as it is not part of the kernels.
#include "cuda_emulation.h"

#include <sys/mman.h>

#include <cstdio>
#include <cstdlib>
#include <mutex>
#include <string>
#include <vector>

#if defined(__SANITIZE_THREAD__)
#include <sanitizer/tsan_interface.h>
#define GLSS_EMU_TSAN 1
// Exported by libtsan (the annotations behind ANNOTATE_IGNORE_READS_AND_WRITES_*), not declared
// in its public header.
extern "C" void __tsan_ignore_thread_begin();
extern "C" void __tsan_ignore_thread_end();
#else
#define GLSS_EMU_TSAN 0
#endif

#if !defined(__x86_64__)
#include <ucontext.h>
#endif

namespace glss_emu {

FiberHeader* current_fiber = nullptr;
BlockState current_block{};

namespace {

// ---------------------------------------------------------------------------------------------
// Context switching. On x86-64 a hand-written switch (callee-saved registers and the stack
// pointer, System V ABI): glibc's swapcontext also saves the signal mask with a system call,
// which would dominate the run time (the backward does ~200 warp shuffles per Gaussian and
// warp, each a switch per lane). Elsewhere ucontext, correct but slower. MXCSR / x87 control
// words are not switched: nothing in the kernels changes them.

#if defined(__x86_64__)
extern "C" void glss_emu_switch(void** save_sp, void* load_sp);
asm(R"(
  .text
  .globl glss_emu_switch
  .hidden glss_emu_switch
  .type glss_emu_switch, @function
glss_emu_switch:
  pushq %rbp
  pushq %rbx
  pushq %r12
  pushq %r13
  pushq %r14
  pushq %r15
  movq %rsp, (%rdi)
  movq %rsi, %rsp
  popq %r15
  popq %r14
  popq %r13
  popq %r12
  popq %rbx
  popq %rbp
  ret
  .size glss_emu_switch, .-glss_emu_switch
)");

struct Context {
  void* sp = nullptr;
};

void prepare_context(Context* ctx, char* stack, std::size_t size, void (*entry)()) {
  // The first switch pops six zero registers and "returns" into entry with the stack aligned
  // as after a call (rsp + 8 a multiple of 16); entry never returns.
  auto top = reinterpret_cast<uintptr_t>(stack + size) & ~uintptr_t{15};
  auto* sp = reinterpret_cast<void**>(top);
  *--sp = nullptr;  // fake return address of entry
  *--sp = reinterpret_cast<void*>(entry);
  for (int i = 0; i < 6; ++i) *--sp = nullptr;
  ctx->sp = sp;
}

void switch_context(Context* from, Context* to) { glss_emu_switch(&from->sp, to->sp); }
#else
struct Context {
  ucontext_t uc;
};

void prepare_context(Context* ctx, char* stack, std::size_t size, void (*entry)()) {
  getcontext(&ctx->uc);
  ctx->uc.uc_stack.ss_sp = stack;
  ctx->uc.uc_stack.ss_size = size;
  ctx->uc.uc_link = nullptr;
  makecontext(&ctx->uc, entry, 0);
}

void switch_context(Context* from, Context* to) { swapcontext(&from->uc, &to->uc); }
#endif

#if GLSS_EMU_TSAN
constexpr std::size_t kStackSize = 512 * 1024;
void tsan_ignore_begin() { __tsan_ignore_thread_begin(); }
void tsan_ignore_end() { __tsan_ignore_thread_end(); }
void tsan_release(void* addr) { __tsan_release(addr); }
void tsan_acquire(void* addr) { __tsan_acquire(addr); }
#else
constexpr std::size_t kStackSize = 128 * 1024;
void tsan_ignore_begin() {}
void tsan_ignore_end() {}
void tsan_release(void*) {}
void tsan_acquire(void*) {}
#endif
constexpr std::size_t kGuard = 4096;  // PROT_NONE page below each stack: overflow faults
constexpr int kMaxThreads = 1024;
constexpr std::size_t kMaxStaticShared = 48 * 1024;

enum class Wait { kRunnable, kBlockBarrier, kWarp, kDone };

struct Fiber : FiberHeader {
  Context ctx;
  char* stack = nullptr;  // kStackSize bytes above a guard page
  Wait wait = Wait::kRunnable;
  int linear = 0;
#if GLSS_EMU_TSAN
  void* tsan = nullptr;
#endif
};

struct WarpState {
  int size = 0;       // lanes (32, fewer in a partial last warp)
  int arrived = 0;
  unsigned gen = 0;   // generations alternate between two slot arrays
  const char* op = nullptr;
  uint64_t slots[2][32] = {};
  char sync[2] = {};  // TSan synchronisation addresses, one per generation parity
};

struct Run {
  std::vector<Fiber> fibers;  // grows to the largest block seen; stacks are kept
  int nthreads = 0;
  int finished = 0;
  BodyFn body = nullptr;
  void* closure = nullptr;
  Context scheduler;
#if GLSS_EMU_TSAN
  void* scheduler_tsan = nullptr;
#endif
  // Block barrier.
  int arrived = 0;
  bool counting = false;
  int count_acc = 0;
  unsigned gen = 0;
  int result[2] = {0, 0};
  char block_sync[2] = {};
  // Host -> block and block -> host edges. Two addresses: a thread that starts after another
  // one of its block has finished must not inherit that thread's history.
  char start_sync = 0;
  char end_sync = 0;
  std::vector<WarpState> warps;
  bool aborted = false;
  std::string error;
};

std::mutex launch_mutex;  // one launch at a time: __shared__ statics and the globals above
// Never destroyed: fibers (and their stacks) live for the process, and freeing them at exit
// would race, in TSan's eyes, with the fibers of a launch that faulted.
Run& run = *new Run;
cudaError_t last_error = cudaSuccess;
std::string last_error_detail;
int schedule_order = 0;

Fiber* this_fiber() { return static_cast<Fiber*>(current_fiber); }

// From a fiber, in an ignore region: back to the scheduler until made runnable again.
void yield_to_scheduler(Fiber* f) {
#if GLSS_EMU_TSAN
  __tsan_switch_to_fiber(run.scheduler_tsan, __tsan_switch_to_fiber_no_sync);
#endif
  switch_context(&f->ctx, &run.scheduler);
}

// A fault inside the kernel: stops the launch (the fiber is never resumed).
[[noreturn]] void fault(Fiber* f, const std::string& what) {
  if (!run.aborted) {
    run.aborted = true;
    run.error = what + " (thread " + std::to_string(f->linear) + " of block (" +
                std::to_string(current_block.block_idx.x) + ", " +
                std::to_string(current_block.block_idx.y) + ", " +
                std::to_string(current_block.block_idx.z) + "))";
  }
  for (;;) yield_to_scheduler(f);
}

Fiber* kernel_fiber(const char* op) {
  Fiber* f = this_fiber();
  if (f == nullptr) {
    std::fprintf(stderr, "glss_emu: %s called outside a kernel\n", op);
    std::abort();
  }
  return f;
}

void fiber_entry() {
  Fiber* f = this_fiber();
  tsan_acquire(&run.start_sync);
  run.body(run.closure);
  tsan_release(&run.end_sync);
  tsan_ignore_begin();
  f->wait = Wait::kDone;
  ++run.finished;
  tsan_ignore_end();
  for (;;) yield_to_scheduler(f);  // a finished fiber is never resumed
}

void wake(Wait what, int first, int last) {
  for (int i = first; i < last; ++i) {
    if (run.fibers[i].wait == what) run.fibers[i].wait = Wait::kRunnable;
  }
}

// Lanes of the calling warp meet; returns the generation's slot array, valid until the warp's
// next-but-one operation (which no lane can reach before every lane has read this one).
const uint64_t* warp_meet(Fiber* f, unsigned int mask, uint64_t mine, const char* op,
                          WarpState** warp_out) {
  WarpState& w = run.warps[f->linear / warpSize];
  const int lane = f->linear % warpSize;
  const unsigned int full = w.size == 32 ? 0xffffffffu : ((1u << w.size) - 1u);
  if (mask != full) {
    char buf[160];
    std::snprintf(buf, sizeof(buf),
                  "%s with mask 0x%x: the emulation supports only the full mask of the warp "
                  "(0x%x)", op, mask, full);
    fault(f, buf);
  }
  if (w.arrived == 0) {
    w.op = op;
  } else if (w.op != op) {
    fault(f, std::string("lanes of one warp are at different warp operations (") + w.op +
                 ", " + op + ")");
  }
  const unsigned gen = w.gen;
  w.slots[gen & 1][lane] = mine;
  tsan_release(&w.sync[gen & 1]);
  if (++w.arrived == w.size) {
    w.arrived = 0;
    ++w.gen;
    const int first = f->linear - lane;
    wake(Wait::kWarp, first, first + w.size);
  } else {
    f->wait = Wait::kWarp;
    yield_to_scheduler(f);
  }
  tsan_acquire(&w.sync[gen & 1]);
  *warp_out = &w;
  return w.slots[gen & 1];
}

std::string describe_deadlock() {
  int at_block = 0, at_warp = 0, done = 0;
  const char* warp_op = "";
  for (int i = 0; i < run.nthreads; ++i) {
    const Wait w = run.fibers[i].wait;
    at_block += w == Wait::kBlockBarrier;
    done += w == Wait::kDone;
    if (w == Wait::kWarp) {
      ++at_warp;
      warp_op = run.warps[i / warpSize].op;
    }
  }
  std::string s = "deadlock: " + std::to_string(at_block) + " threads wait at a block barrier, " +
                  std::to_string(at_warp) + " at a warp operation";
  if (at_warp > 0) s += std::string(" (") + warp_op + ")";
  s += ", " + std::to_string(done) + " have exited (every thread of the block must reach each "
       "__syncthreads, every lane of the warp each full-mask warp operation)";
  return s;
}

void set_error(cudaError_t err, const std::string& detail) {
  if (last_error == cudaSuccess) {
    last_error = err;
    last_error_detail = detail;
  }
}

void ensure_fibers(int nthreads) {
  const int have = static_cast<int>(run.fibers.size());
  if (have >= nthreads) return;
  run.fibers.resize(nthreads);
  for (int i = have; i < nthreads; ++i) {
    void* mem = mmap(nullptr, kStackSize + kGuard, PROT_READ | PROT_WRITE,
                     MAP_PRIVATE | MAP_ANONYMOUS | MAP_NORESERVE, -1, 0);
    if (mem == MAP_FAILED) {
      std::fprintf(stderr, "glss_emu: cannot map a fiber stack\n");
      std::abort();
    }
    mprotect(mem, kGuard, PROT_NONE);
    run.fibers[i].stack = static_cast<char*>(mem) + kGuard;
#if GLSS_EMU_TSAN
    run.fibers[i].tsan = __tsan_create_fiber(0);
#endif
  }
}

// Runs one block to completion (or to a fault); false on a fault.
bool run_block() {
  for (int i = 0; i < run.nthreads; ++i) {
    Fiber& f = run.fibers[i];
    const unsigned bx = current_block.block_dim.x, by = current_block.block_dim.y;
    f.thread_idx = uint3{static_cast<unsigned>(i) % bx, (static_cast<unsigned>(i) / bx) % by,
                         static_cast<unsigned>(i) / (bx * by)};
    f.linear = i;
    f.wait = Wait::kRunnable;
    prepare_context(&f.ctx, f.stack, kStackSize, &fiber_entry);
  }
  const int nwarps = (run.nthreads + warpSize - 1) / warpSize;
  run.warps.assign(nwarps, WarpState{});
  for (int w = 0; w < nwarps; ++w) {
    run.warps[w].size = run.nthreads - w * warpSize < warpSize ? run.nthreads - w * warpSize
                                                                : warpSize;
  }
  run.arrived = 0;
  run.gen = 0;
  run.finished = 0;
  tsan_release(&run.start_sync);
  while (run.finished < run.nthreads) {
    bool progressed = false;
    for (int k = 0; k < run.nthreads && !run.aborted; ++k) {
      Fiber& f = run.fibers[schedule_order == 1 ? run.nthreads - 1 - k : k];
      if (f.wait != Wait::kRunnable) continue;
      __atomic_store_n(&current_fiber, static_cast<FiberHeader*>(&f), __ATOMIC_RELAXED);
#if GLSS_EMU_TSAN
      __tsan_switch_to_fiber(f.tsan, __tsan_switch_to_fiber_no_sync);
#endif
      switch_context(&run.scheduler, &f.ctx);
      progressed = true;
    }
    if (run.aborted) break;
    if (!progressed) {
      run.aborted = true;
      run.error = describe_deadlock() + " in block (" +
                  std::to_string(current_block.block_idx.x) + ", " +
                  std::to_string(current_block.block_idx.y) + ", " +
                  std::to_string(current_block.block_idx.z) + ")";
    }
  }
  __atomic_store_n(&current_fiber, static_cast<FiberHeader*>(nullptr), __ATOMIC_RELAXED);
  tsan_acquire(&run.end_sync);
  return !run.aborted;
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Barriers and warp operations, called from kernels (fibers).

int block_barrier(int predicate, bool counting) {
  Fiber* f = kernel_fiber("__syncthreads");
  tsan_ignore_begin();
  if (run.arrived == 0) {
    run.counting = counting;
    run.count_acc = 0;
  } else if (run.counting != counting) {
    fault(f, "threads of one block are at different barriers (__syncthreads and "
             "__syncthreads_count)");
  }
  run.count_acc += predicate;
  const unsigned gen = run.gen;
  tsan_release(&run.block_sync[gen & 1]);
  if (++run.arrived == run.nthreads) {
    run.result[gen & 1] = run.count_acc;
    run.arrived = 0;
    ++run.gen;
    wake(Wait::kBlockBarrier, 0, run.nthreads);
  } else {
    f->wait = Wait::kBlockBarrier;
    yield_to_scheduler(f);
  }
  const int result = run.result[gen & 1];
  tsan_acquire(&run.block_sync[gen & 1]);
  tsan_ignore_end();
  return result;
}

uint64_t warp_exchange(unsigned int mask, uint64_t mine, int src_lane_xor, int src_lane,
                       const char* op) {
  Fiber* f = kernel_fiber(op);
  tsan_ignore_begin();
  if (src_lane_xor < -1 || src_lane_xor >= warpSize || (src_lane_xor < 0 && src_lane < 0)) {
    fault(f, std::string(op) + ": only width 32 and lane masks in [0, 32) are supported");
  }
  WarpState* w = nullptr;
  const uint64_t* slots = warp_meet(f, mask, mine, op, &w);
  const int lane = f->linear % warpSize;
  const int from = src_lane_xor >= 0 ? (lane ^ src_lane_xor) : (src_lane % warpSize);
  if (from >= w->size) fault(f, std::string(op) + " reads a lane past the end of the block");
  const uint64_t v = slots[from];
  tsan_ignore_end();
  return v;
}

int warp_vote(unsigned int mask, int predicate, bool all) {
  Fiber* f = kernel_fiber(all ? "__all_sync" : "__any_sync");
  tsan_ignore_begin();
  WarpState* w = nullptr;
  const uint64_t* slots = warp_meet(f, mask, predicate != 0, all ? "__all_sync" : "__any_sync", &w);
  int any = 0, every = 1;
  for (int i = 0; i < w->size; ++i) {
    any |= slots[i] != 0;
    every &= slots[i] != 0;
  }
  tsan_ignore_end();
  return all ? every : any;
}

// ---------------------------------------------------------------------------------------------
// Launch.

cudaError_t run_grid(dim3 grid, dim3 block, std::size_t dynamic_shared,
                     cudaStream_t /*stream*/, BodyFn body, void* closure) {
  std::lock_guard<std::mutex> lock(launch_mutex);
  const uint64_t threads = uint64_t{block.x} * block.y * block.z;
  if (threads == 0 || threads > kMaxThreads || block.z > 64 || grid.x == 0 || grid.y == 0 ||
      grid.z == 0 || grid.y > 65535 || grid.z > 65535 || dynamic_shared > kMaxStaticShared) {
    set_error(cudaErrorInvalidConfiguration,
              "invalid configuration argument (grid " + std::to_string(grid.x) + "x" +
                  std::to_string(grid.y) + "x" + std::to_string(grid.z) + ", block " +
                  std::to_string(block.x) + "x" + std::to_string(block.y) + "x" +
                  std::to_string(block.z) + ")");
    return cudaErrorInvalidConfiguration;
  }
  if (current_fiber != nullptr) {
    set_error(cudaErrorLaunchFailure, "kernel launch from inside a kernel is not emulated");
    return cudaErrorLaunchFailure;
  }
  tsan_ignore_begin();
#if GLSS_EMU_TSAN
  if (run.scheduler_tsan == nullptr) run.scheduler_tsan = __tsan_get_current_fiber();
#endif
  ensure_fibers(static_cast<int>(threads));
  run.nthreads = static_cast<int>(threads);
  run.body = body;
  run.closure = closure;
  run.aborted = false;
  run.error.clear();
  current_block.block_dim = block;
  current_block.grid_dim = grid;
  bool ok = true;
  for (unsigned z = 0; ok && z < grid.z; ++z) {
    for (unsigned y = 0; ok && y < grid.y; ++y) {
      for (unsigned x = 0; ok && x < grid.x; ++x) {
        current_block.block_idx = uint3{x, y, z};
        ok = run_block();
      }
    }
  }
  if (!ok) {
    set_error(cudaErrorLaunchFailure, "emulated kernel fault: " + run.error);
#if GLSS_EMU_TSAN
    // Abandoned fibers may be inside an ignore region: give the next launch fresh TSan
    // fibers. The old ones are never destroyed (TSan would report their open ignore region);
    // a fault ends the run of a test driver anyway.
    for (Fiber& f : run.fibers) f.tsan = __tsan_create_fiber(0);
#endif
  }
  tsan_ignore_end();
  return ok ? cudaSuccess : cudaErrorLaunchFailure;
}

void set_schedule(int order) {
  std::lock_guard<std::mutex> lock(launch_mutex);
  schedule_order = order == 1 ? 1 : 0;
}

int schedule() { return schedule_order; }

}  // namespace glss_emu

// ---------------------------------------------------------------------------------------------
// Runtime API on the host.

cudaError_t cudaMemcpyAsync(void* dst, const void* src, std::size_t bytes, cudaMemcpyKind kind,
                            cudaStream_t) {
  if (kind < cudaMemcpyHostToHost || kind > cudaMemcpyDefault) return cudaErrorInvalidValue;
  if (bytes > 0 && (dst == nullptr || src == nullptr)) return cudaErrorInvalidValue;
  if (bytes > 0) std::memmove(dst, src, bytes);
  return cudaSuccess;
}

cudaError_t cudaMemsetAsync(void* dst, int value, std::size_t bytes, cudaStream_t) {
  if (bytes > 0 && dst == nullptr) return cudaErrorInvalidValue;
  if (bytes > 0) std::memset(dst, value, bytes);
  return cudaSuccess;
}

// Every operation has finished when it returns; a kernel fault is reported here too, as a GPU
// reports it at the next synchronisation.
cudaError_t cudaStreamSynchronize(cudaStream_t) { return cudaPeekAtLastError(); }
cudaError_t cudaDeviceSynchronize() { return cudaPeekAtLastError(); }

cudaError_t cudaGetLastError() {
  std::lock_guard<std::mutex> lock(glss_emu::launch_mutex);
  const cudaError_t err = glss_emu::last_error;
  glss_emu::last_error = cudaSuccess;
  return err;
}

cudaError_t cudaPeekAtLastError() {
  std::lock_guard<std::mutex> lock(glss_emu::launch_mutex);
  return glss_emu::last_error;
}

const char* cudaGetErrorString(cudaError_t err) {
  switch (err) {
    case cudaSuccess:
      return "no error";
    case cudaErrorInvalidValue:
      return "invalid argument";
    case cudaErrorInvalidConfiguration:
    case cudaErrorLaunchFailure:
      // The description of the last fault (kept until the next one).
      return glss_emu::last_error_detail.c_str();
  }
  return "unknown error";
}
