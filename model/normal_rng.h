// Seeded standard-normal generator: std::mt19937_64 + Box-Muller (our own, not
// std::normal_distribution, whose algorithm is implementation-defined), so a
// seed gives the same draws with any standard library. Every noise draw in the
// engine (DDIM init/η noise, discard cells, anomaly ε, decoder) uses it.
//
// Thread-safety: not thread-safe; one per job.
#ifndef MDF_MODEL_NORMAL_RNG_H_
#define MDF_MODEL_NORMAL_RNG_H_

#include <cstdint>
#include <random>
#include <span>

namespace mdf {

class NormalRng {
 public:
  explicit NormalRng(uint64_t seed) : engine_(seed) {}

  // Next N(0, 1) draw. Draws come in Box-Muller pairs (cos then sin).
  float Next();
  // Fills `out` with consecutive draws.
  void Fill(std::span<float> out);
  // Same draws as Fill(out), and the same generator state afterwards, but
  // only the entries where keep[i] != 0 are computed and written; the others
  // are left as they are. Bit-identical to Fill at the kept entries. Why: a
  // DDIM step draws a [T, D] block of η noise of which only the few target
  // dims are used, and Box-Muller's log/sin/cos is the costly part (≈ 10 %
  // of an engine thread at η = 1), while advancing the engine is cheap.
  // keep.size() must equal out.size().
  void FillWhere(std::span<float> out, std::span<const uint8_t> keep);

 private:
  // The next draw; when !needed, the generator advances exactly as if it
  // were computed but the transcendental work is skipped (returns 0).
  float Draw(bool needed);

  std::mt19937_64 engine_;
  // The sin half of the current Box-Muller pair, still owed. Its value is
  // spare_ when spare_ready_, else computed from spare_u1_, spare_u2_.
  bool has_spare_ = false;
  bool spare_ready_ = false;
  double spare_ = 0.0;
  double spare_u1_ = 0.0;
  double spare_u2_ = 0.0;
};

}  // namespace mdf

#endif  // MDF_MODEL_NORMAL_RNG_H_
