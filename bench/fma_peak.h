// Single-core fp32 FMA throughput of the running CPU, measured: the ceiling
// the benchmarks quote their GFLOP/s against.
//
// Twelve independent accumulator chains of fused multiply-adds (enough to
// cover the FMA latency of every x86 core we run on: 4 cycles × 2 pipes on
// Zen 4, and Intel's), at 8 lanes (AVX2) and, where the CPU has it, 16 lanes
// (AVX-512F). A multiply-add counts 2 FLOPs, as Model::ForwardFlops does.
// Zen 4 runs AVX-512 FMAs as two 256-bit halves, so both widths give the
// same peak there; Zen 5 and Intel server cores with two 512-bit FMA units
// double it at 16 lanes.
//
// Thread-safety: free functions; call from the thread to be measured (the
// result is that core's, under whatever else the machine runs).
#ifndef MDF_BENCH_FMA_PEAK_H_
#define MDF_BENCH_FMA_PEAK_H_

namespace mdf::bench {

struct FmaPeak {
  double avx2_gflops = 0.0;    // 0 on a CPU without AVX2 + FMA.
  double avx512_gflops = 0.0;  // 0 on a CPU without AVX-512F.
  // The larger of the two: the CPU's fp32 ceiling for one core.
  double fp32_gflops() const {
    return avx512_gflops > avx2_gflops ? avx512_gflops : avx2_gflops;
  }
};

// Runs each width for about `seconds` of wall time (best of several
// repetitions, so a preemption does not lower the figure).
FmaPeak MeasureFmaPeak(double seconds);

}  // namespace mdf::bench

#endif  // MDF_BENCH_FMA_PEAK_H_
