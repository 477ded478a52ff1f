// Per-cell anomaly score of a window (DESIGN.md §1), as one batched round.
//
// Derivation. For a cell x⁰ noised to level i, x^i = √ᾱ_i x⁰ + √(1-ᾱ_i) ε,
// the forward posterior is q(x^{i-1}|x^i,x⁰) = N(μ̃, β̃_i I) with
// μ̃ = (1/√α_i)(x^i - β_i/√(1-ᾱ_i) ε) and β̃_i = β_i(1-ᾱ_{i-1})/(1-ᾱ_i)
// (Ho et al. 2020, "Denoising Diffusion Probabilistic Models", eqs. 6-7 and
// 10). The model's reverse step p_θ(x^{i-1}|x^i) = N(μ_θ, β̃_i I) uses the
// same form with ε̂ in place of ε. The KL of two Gaussians with equal
// covariance σ²I is ‖μ_1-μ_2‖²/(2σ²), and μ̃-μ_θ = β_i/(√α_i √(1-ᾱ_i))(ε̂-ε),
// so
//   KL_i = β_i² /(α_i (1-ᾱ_i)) · (1-ᾱ_i)/(2 β_i (1-ᾱ_{i-1})) ‖ε-ε̂‖²
//        = β_i / (2 α_i (1-ᾱ_{i-1})) · ‖ε-ε̂‖²
// (the weight of Ho et al.'s L_{t-1}, eq. 12). Defined for i >= 1.
//
// Score of cell (t, m) = mean over levels i ∈ I and draws d of
//   AnomalyKlWeight(i) · mean over the cell's dims of (ε-ε̂)²
// (mean, not sum, so modalities of different size compare). Optionally
// z-scored per modality: (score - nominal.mean) / nominal.std, from the
// model config's ModalityConfig::anomaly_nominal.
//
// Modes. kSweeping: one window per (cell, level, draw) with only that cell
// noised (others clean at level 0) — T·M·|I|·draws windows. kGlobal: one
// window per (level, draw) with every cell noised together; each cell is
// scored from that shared prediction. Either way every query is issued in a
// single PendingWindows() round (remaining_steps() is 1, then 0).
// Unavailable cells (spec.available) are held at level K-1 with a fixed
// N(0, I) draw in every window and get no score (NaN), never the argmax.
//
// Noise: NormalRng(spec.seed) draws ε as a [|I|, draws, T, D] block
// (level-major), then a [T, D] block for unavailable cells. Sweeping query
// (cell c, level l, draw d) uses ε[l][d] restricted to c. Parity hook:
// `eps`, when non-empty, replaces the first block.
//
// Thread-safety: EngineJob rules.
#ifndef MDF_MODEL_ANOMALY_JOB_H_
#define MDF_MODEL_ANOMALY_JOB_H_

#include <cstdint>
#include <memory>
#include <optional>
#include <span>
#include <vector>

#include "absl/status/statusor.h"
#include "model/engine_job.h"
#include "model/model.h"

namespace mdf {

enum class AnomalyMode { kSweeping, kGlobal };

struct AnomalySpec {
  int num_timesteps = 0;      // T, 1..t_max.
  std::vector<float> values;  // [T, D] clean normalized features x⁰.
  // [T, M] row-major, 1 = observed. Empty = all observed.
  std::vector<uint8_t> available;
  AnomalyMode mode = AnomalyMode::kSweeping;
  std::vector<int> levels;  // I, each in [1, K). Empty = config default.
  int draws = 0;            // >= 1. 0 = config default.
  uint64_t seed = 0;
  bool z_score = false;    // Needs anomaly_nominal on every scored modality.
  std::vector<float> eps;  // Optional [|I|, draws, T, D] (parity hook).
};

struct AnomalyResult {
  int num_timesteps = 0;
  int num_modalities = 0;
  std::vector<double> scores;  // [T, M]; NaN for unavailable cells.
  int argmax_t = -1;           // Cell with the highest score.
  int argmax_m = -1;
  bool z_scored = false;
};

class AnomalyJob : public EngineJob {
 public:
  // INVALID_ARGUMENT naming the spec field ("num_timesteps", "values",
  // "available", "levels[i]", "draws", "eps"); FAILED_PRECONDITION naming
  // the modality if z_score is requested without its nominal stats.
  static absl::StatusOr<std::unique_ptr<AnomalyJob>> Create(const Model& model,
                                                            AnomalySpec spec);

  bool done() const override { return done_; }
  std::span<const WindowRef> PendingWindows() const override {
    return windows_;
  }
  void Advance(std::span<const float* const> eps) override;
  int remaining_steps() const override { return done_ ? 0 : 1; }

  // Valid once done().
  const AnomalyResult& result() const { return result_; }
  int num_windows() const { return static_cast<int>(windows_.size()); }

 private:
  AnomalyJob() = default;

  int T_ = 0, D_ = 0, M_ = 0;
  AnomalyMode mode_ = AnomalyMode::kSweeping;
  std::vector<int> offsets_, dims_;
  std::vector<uint8_t> available_;
  std::vector<int> levels_;
  std::vector<double> weights_;  // AnomalyKlWeight per level.
  int draws_ = 0;
  std::vector<float> eps_;  // [|I|, draws, T, D].
  std::vector<std::optional<NominalScore>> nominal_;
  bool z_score_ = false;
  // Per window: cell index (sweeping; -1 for global), level index, draw.
  struct Query {
    int cell;
    int level;
    int draw;
  };
  std::vector<Query> queries_;
  std::vector<float> features_;      // [num_windows, T, D].
  std::vector<int32_t> levels_buf_;  // [num_windows, T, M].
  std::vector<WindowRef> windows_;
  AnomalyResult result_;
  bool done_ = false;
};

}  // namespace mdf

#endif  // MDF_MODEL_ANOMALY_JOB_H_
