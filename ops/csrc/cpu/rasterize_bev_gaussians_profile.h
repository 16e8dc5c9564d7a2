// Per-stage timing of the CPU kernels, compiled out unless built with -DGLSS_CPU_PROFILE.
#pragma once

// Compile-time timing switch for performance work: build with -DGLSS_CPU_PROFILE and every
// forward/backward call prints its per-stage wall times (ms) to stderr. Meant for one
// intra-op thread (the accumulators are plain globals); compiled out otherwise.
#ifdef GLSS_CPU_PROFILE
#include <chrono>
#include <cstdio>
namespace gaussian_lss {
namespace cpu {
namespace prof {
enum { kCheck, kAlloc, kPre, kSort, kCount, kFill, kLists, kTileLoop, kZero, kStore, kInvert,
       kReduce, kAll, kN };
inline const char* const names[kN] = {"check", "alloc", "prep", "sort", "count", "fill", "lists",
                                      "tileloop", "zero", "store", "invert", "reduce", "all"};
inline double acc[kN];
inline double now() {
  return std::chrono::duration<double, std::milli>(
             std::chrono::steady_clock::now().time_since_epoch())
      .count();
}
inline void dump(const char* what) {
  std::fprintf(stderr, "[prof %s]", what);
  for (int i = 0; i < kN; ++i) {
    if (acc[i] > 0) std::fprintf(stderr, " %s=%.3f", names[i], acc[i]);
    acc[i] = 0;
  }
  std::fprintf(stderr, "\n");
}
struct Scope {
  int k;
  double t0;
  explicit Scope(int k_) : k(k_), t0(now()) {}
  ~Scope() { acc[k] += now() - t0; }
};
}  // namespace prof
}  // namespace cpu
}  // namespace gaussian_lss
#define GLSS_PROF_SCOPE(name, k) ::gaussian_lss::cpu::prof::Scope name(::gaussian_lss::cpu::prof::k)
#define GLSS_PROF_T(var) const double var = ::gaussian_lss::cpu::prof::now()
#define GLSS_PROF_ADD(k, t0) \
  (::gaussian_lss::cpu::prof::acc[::gaussian_lss::cpu::prof::k] += \
   ::gaussian_lss::cpu::prof::now() - (t0))
#define GLSS_PROF_DUMP(w) ::gaussian_lss::cpu::prof::dump(w)
#else
#define GLSS_PROF_SCOPE(name, k)
#define GLSS_PROF_T(var)
#define GLSS_PROF_ADD(k, t0)
#define GLSS_PROF_DUMP(w)
#endif
