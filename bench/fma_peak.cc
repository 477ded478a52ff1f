#include "bench/fma_peak.h"

#include <algorithm>
#include <chrono>
#include <cstdint>

#if defined(__x86_64__)
#include <immintrin.h>
#endif

namespace mdf::bench {
namespace {

// Multiply-adds per call of a kernel: kIters × 12 chains × lanes.
constexpr int64_t kIters = 1 << 18;

// acc = acc · m + a converges to a / (1 - m): no overflow, no denormals.
#if defined(__x86_64__)
__attribute__((target("avx2,fma"))) float Avx2Kernel(float seed) {
  const __m256 m = _mm256_set1_ps(0.999f), a = _mm256_set1_ps(1e-3f);
  __m256 c0 = _mm256_set1_ps(seed), c1 = c0, c2 = c0, c3 = c0, c4 = c0, c5 = c0,
         c6 = c0, c7 = c0, c8 = c0, c9 = c0, c10 = c0, c11 = c0;
  for (int64_t i = 0; i < kIters; ++i) {
    c0 = _mm256_fmadd_ps(c0, m, a);
    c1 = _mm256_fmadd_ps(c1, m, a);
    c2 = _mm256_fmadd_ps(c2, m, a);
    c3 = _mm256_fmadd_ps(c3, m, a);
    c4 = _mm256_fmadd_ps(c4, m, a);
    c5 = _mm256_fmadd_ps(c5, m, a);
    c6 = _mm256_fmadd_ps(c6, m, a);
    c7 = _mm256_fmadd_ps(c7, m, a);
    c8 = _mm256_fmadd_ps(c8, m, a);
    c9 = _mm256_fmadd_ps(c9, m, a);
    c10 = _mm256_fmadd_ps(c10, m, a);
    c11 = _mm256_fmadd_ps(c11, m, a);
  }
  const __m256 s = _mm256_add_ps(
      _mm256_add_ps(_mm256_add_ps(c0, c1), _mm256_add_ps(c2, c3)),
      _mm256_add_ps(
          _mm256_add_ps(_mm256_add_ps(c4, c5), _mm256_add_ps(c6, c7)),
          _mm256_add_ps(_mm256_add_ps(c8, c9), _mm256_add_ps(c10, c11))));
  alignas(32) float lanes[8];
  _mm256_store_ps(lanes, s);
  float sum = 0.0f;
  for (float v : lanes) sum += v;
  return sum;
}

__attribute__((target("avx512f"))) float Avx512Kernel(float seed) {
  const __m512 m = _mm512_set1_ps(0.999f), a = _mm512_set1_ps(1e-3f);
  __m512 c0 = _mm512_set1_ps(seed), c1 = c0, c2 = c0, c3 = c0, c4 = c0, c5 = c0,
         c6 = c0, c7 = c0, c8 = c0, c9 = c0, c10 = c0, c11 = c0;
  for (int64_t i = 0; i < kIters; ++i) {
    c0 = _mm512_fmadd_ps(c0, m, a);
    c1 = _mm512_fmadd_ps(c1, m, a);
    c2 = _mm512_fmadd_ps(c2, m, a);
    c3 = _mm512_fmadd_ps(c3, m, a);
    c4 = _mm512_fmadd_ps(c4, m, a);
    c5 = _mm512_fmadd_ps(c5, m, a);
    c6 = _mm512_fmadd_ps(c6, m, a);
    c7 = _mm512_fmadd_ps(c7, m, a);
    c8 = _mm512_fmadd_ps(c8, m, a);
    c9 = _mm512_fmadd_ps(c9, m, a);
    c10 = _mm512_fmadd_ps(c10, m, a);
    c11 = _mm512_fmadd_ps(c11, m, a);
  }
  const __m512 s = _mm512_add_ps(
      _mm512_add_ps(_mm512_add_ps(c0, c1), _mm512_add_ps(c2, c3)),
      _mm512_add_ps(
          _mm512_add_ps(_mm512_add_ps(c4, c5), _mm512_add_ps(c6, c7)),
          _mm512_add_ps(_mm512_add_ps(c8, c9), _mm512_add_ps(c10, c11))));
  // Stored and summed in scalar (GCC 12's _mm512_reduce_add_ps trips
  // -Werror=uninitialized inside its own header).
  alignas(64) float lanes[16];
  _mm512_store_ps(lanes, s);
  float sum = 0.0f;
  for (float v : lanes) sum += v;
  return sum;
}
#endif

// Best GFLOP/s of `kernel` (lanes wide) over about `seconds`.
template <typename Kernel>
double Best(Kernel kernel, int lanes, double seconds) {
  using Clock = std::chrono::steady_clock;
  const double flops = 2.0 * kIters * 12 * lanes;
  double best = 0.0;
  volatile float sink = 0.0f;
  const Clock::time_point end =
      Clock::now() + std::chrono::duration_cast<Clock::duration>(
                         std::chrono::duration<double>(seconds));
  int runs = 0;
  while (runs < 3 || Clock::now() < end) {
    const Clock::time_point start = Clock::now();
    sink = sink + kernel(1.0f + 1e-3f * runs);
    const double s =
        std::chrono::duration<double>(Clock::now() - start).count();
    best = std::max(best, flops / s * 1e-9);
    ++runs;
  }
  return best;
}

}  // namespace

FmaPeak MeasureFmaPeak(double seconds) {
  FmaPeak peak;
#if defined(__x86_64__)
  __builtin_cpu_init();
  if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")) {
    peak.avx2_gflops = Best(Avx2Kernel, 8, seconds);
  }
  if (__builtin_cpu_supports("avx512f")) {
    peak.avx512_gflops = Best(Avx512Kernel, 16, seconds);
  }
#else
  (void)seconds;
#endif
  return peak;
}

}  // namespace mdf::bench
