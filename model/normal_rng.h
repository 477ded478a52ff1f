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

 private:
  std::mt19937_64 engine_;
  bool has_spare_ = false;
  double spare_ = 0.0;
};

}  // namespace mdf

#endif  // MDF_MODEL_NORMAL_RNG_H_
