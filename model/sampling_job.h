// DDIM sampling over a block spec (DESIGN.md §1 "Inference = choosing K"):
// every cell (t, m) of a [T, M] window is a condition, target or discard.
//   condition: the given clean normalized value at level 0; never updated, so
//              it is bit-identical in the result. With a condition level
//              k > 0 (SampleSpec::condition_levels) the model is shown
//              √ᾱ_k x + √(1-ᾱ_k) ε at level k instead, one fixed ε for the
//              whole sampling: a sensor the caller trusts less, between a
//              clean condition (0) and a discard (K-1) — the training's
//              noise-as-masking used at inference (Diffusion Forcing's
//              noised context). The result still holds the clean value;
//   discard:   level K-1 holding one fixed N(0, I) draw; never updated;
//   target:    starts N(0, I) and follows DDIM (model/ARCHITECTURE.md):
//              at step i (i = S-1 … 0) its level is τ_i and
//              x̂⁰ = (x - √(1-ᾱ_τ) ε̂) / √ᾱ_τ,
//              σ  = η √((1-ᾱ_prev)/(1-ᾱ_τ)) √(1-ᾱ_τ/ᾱ_prev),
//              x' = √ᾱ_prev x̂⁰ + √(1-ᾱ_prev-σ²) ε̂ + σ z,  ᾱ_prev = 1 at i=0.
// One window per step; S forward passes in all.
//
// Consensus sampling (SampleSpec::num_samples = N > 1): N independent chains
// over the same spec, N windows per forward pass (the scheduler batches
// them), and the result's target cells are the element-wise mean of the N
// final samples — an estimate of the model's conditional mean with 1/N of
// one sample's variance, for predictions that want the mean rather than a
// draw (a policy that searches by its samples' spread may do worse: SERVING.md
// "Consensus sampling"). Chain 0 uses `seed` and is bit-identical to the
// N = 1 job; chain j > 0 uses seed + j·0x9E3779B97F4A7C15 (mod 2⁶⁴) and draws
// its blocks in the same order. The parity hooks apply to chain 0 only.
//
// Noise (NormalRng, model/normal_rng.h, seeded with spec.seed), drawn in this
// order: a [T, D] block for target initialisation (only target dims used),
// a [T, D] block for discard cells (only discard dims used), then — only if
// some condition level is > 0 — a [T, D] block ε for the noised condition
// cells, then — only if eta > 0 — one [T, D] block z per step (only target
// dims used). Unused entries are drawn but not computed
// (NormalRng::FillWhere), so the stream is that of full blocks. Parity hooks:
// `initial_noise`, `discard_noise` and `condition_noise`, when non-empty,
// replace their blocks (the RNG draws them anyway so the η noise stream
// does not depend on the hooks).
//
// Thread-safety: EngineJob rules (one driving thread at a time).
#ifndef MDF_MODEL_SAMPLING_JOB_H_
#define MDF_MODEL_SAMPLING_JOB_H_

#include <cstdint>
#include <memory>
#include <span>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "model/engine_job.h"
#include "model/model.h"
#include "model/normal_rng.h"

namespace mdf {

enum class CellRole : uint8_t { kCondition = 0, kTarget = 1, kDiscard = 2 };

struct SampleSpec {
  int num_timesteps = 0;  // T, 1..t_max.
  // [T, D] normalized features; read only at condition cells (others may be
  // anything finite, e.g. 0).
  std::vector<float> values;
  std::vector<CellRole> roles;  // [T, M] row-major.
  int steps = 50;               // S, 1..K.
  float eta = 0.0f;             // >= 0; 0 = deterministic DDIM.
  uint64_t seed = 0;
  // Optional, [T, D] each (see header comment). Empty = drawn from the RNG.
  std::vector<float> initial_noise;
  std::vector<float> discard_noise;
  // Optional [T, M] row-major levels in [0, K-1] of the condition cells
  // (ignored at target and discard cells); empty = every condition clean.
  std::vector<int32_t> condition_levels;
  // Optional [T, D] parity hook for the noised condition cells' ε.
  std::vector<float> condition_noise;
  // Chains averaged into the result, 1..kMaxNumSamples (see header comment).
  int num_samples = 1;
};

inline constexpr int kMaxNumSamples = 64;

class DdimSampleJob : public EngineJob {
 public:
  // Validates spec against model.config(): INVALID_ARGUMENT naming the field
  // ("num_timesteps", "values", "roles", "steps", "eta", "initial_noise",
  // "discard_noise", "condition_levels", "condition_noise", "num_samples"),
  // including non-finite condition values. The job copies what it needs
  // from `model`; drive it only with a model of the same config (the server
  // keeps the shared_ptr alongside the job).
  static absl::StatusOr<std::unique_ptr<DdimSampleJob>> Create(
      const Model& model, SampleSpec spec);

  bool done() const override { return step_ >= num_steps(); }
  std::span<const WindowRef> PendingWindows() const override;
  void Advance(std::span<const float* const> eps) override;
  int remaining_steps() const override { return num_steps() - step_; }

  int num_steps() const { return static_cast<int>(timesteps_.size()); }
  // [T, D] normalized features. Final once done() (condition cells hold
  // their given clean values, noised ones too; targets the mean over the
  // chains); before that, chain 0's current iterate (targets at level τ of
  // the next step, noised condition cells at their level).
  std::span<const float> result() const;
  int num_timesteps() const { return T_; }
  int num_samples() const { return static_cast<int>(chains_.size()); }

 private:
  DdimSampleJob() = default;
  void SetLevels();

  int T_ = 0, D_ = 0, M_ = 0, K_ = 0;
  float eta_ = 0.0f;
  std::vector<int> offsets_, dims_;  // Per modality.
  std::vector<CellRole> roles_;
  std::vector<int32_t> condition_levels_;  // [T, M]; 0 where not noised.
  // (index into x_, clean value) of every noised condition dim, restored
  // when the last step is done.
  std::vector<std::pair<size_t, float>> noised_clean_;
  std::vector<uint8_t> target_dim_;  // [T, D]: 1 where the dim is a target.
  std::vector<int> timesteps_;       // Visiting order τ_{S-1} … τ_0.
  std::vector<double> alpha_bar_;    // ᾱ at timesteps_[i].
  struct Chain {
    std::vector<float> x;  // [T, D] current window.
    NormalRng rng{0};
  };
  std::vector<Chain> chains_;       // >= 1.
  std::vector<float> mean_;         // [T, D], set once done() if N > 1.
  std::vector<int32_t> levels_;     // [T, M], shared by every chain.
  std::vector<float> z_;            // [T, D] η noise scratch.
  std::vector<WindowRef> windows_;  // One per chain.
  int step_ = 0;
};

}  // namespace mdf

#endif  // MDF_MODEL_SAMPLING_JOB_H_
