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
// Modes. kSweeping: one window per (scored cell, level, draw) with only that
// cell noised (others clean at level 0) — T·M·|I|·draws windows when every
// cell is scored. kGlobal: one window per (level, draw) with every available
// cell noised together; each scored cell is scored from that shared
// prediction. By default every query is issued in a single PendingWindows()
// round (remaining_steps() is 1, then 0); spec.max_windows_per_step splits
// the queries into rounds of at most that many windows (same scores: every
// window is independent of the others, and the engine is batch-invariant).
// Unavailable cells (spec.available) are held at level K-1 with a fixed
// N(0, I) draw in every window and get no score (NaN), never the argmax.
// Available cells outside spec.scored are clean conditions (sweeping) and get
// no score (NaN) either: live monitoring scores only the newest frame's cells.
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
  // [T, M] row-major, 1 = score this cell (it must be available). Empty =
  // every available cell.
  std::vector<uint8_t> scored;
  // Windows per PendingWindows() round, >= 0; 0 = all in one round. A
  // scheduler admits a job while its pending windows fit the batch, so a
  // sweep split this way shares forward passes with other jobs instead of
  // waiting for an empty batch.
  int max_windows_per_step = 0;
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
  // "available", "scored", "levels[i]", "draws", "eps",
  // "max_windows_per_step"); FAILED_PRECONDITION naming the modality if
  // z_score is requested without its nominal stats.
  static absl::StatusOr<std::unique_ptr<AnomalyJob>> Create(const Model& model,
                                                            AnomalySpec spec);

  bool done() const override { return done_; }
  // The next round: windows [next_, next_ + round size).
  std::span<const WindowRef> PendingWindows() const override;
  void Advance(std::span<const float* const> eps) override;
  int remaining_steps() const override;

  // Valid once done().
  const AnomalyResult& result() const { return result_; }
  int num_windows() const { return static_cast<int>(windows_.size()); }

 private:
  AnomalyJob() = default;

  int T_ = 0, D_ = 0, M_ = 0;
  AnomalyMode mode_ = AnomalyMode::kSweeping;
  std::vector<int> offsets_, dims_;
  std::vector<uint8_t> available_;
  std::vector<uint8_t> scored_;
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
  size_t next_ = 0;          // First window of the next round.
  size_t per_round_ = 0;     // Windows per round (>= 1).
  std::vector<double> sum_;  // [T, M] KL sums over the rounds so far.
  AnomalyResult result_;
  bool done_ = false;
};

}  // namespace mdf

#endif  // MDF_MODEL_ANOMALY_JOB_H_
