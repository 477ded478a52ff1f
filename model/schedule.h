// The square-cosine noise schedule (Nichol & Dhariwal 2021; diffusers
// `squaredcos_cap_v2`), computed in double, plus the DDIM timestep rule and
// DDPM posterior coefficients. Conventions (model/ARCHITECTURE.md):
//   ᾱ(s) = cos²(((s + 0.008) / 1.008)·π/2),
//   β_k = min(1 - ᾱ((k+1)/K) / ᾱ(k/K), max_beta), α_k = 1 - β_k,
//   ᾱ_k = Π_{j<=k} α_j,  ᾱ_{-1} := 1,  levels k ∈ {0..K-1}.
//
// Thread-safety: immutable after construction.
#ifndef MDF_MODEL_SCHEDULE_H_
#define MDF_MODEL_SCHEDULE_H_

#include <vector>

#include "absl/status/statusor.h"

namespace mdf {

class NoiseSchedule {
 public:
  // INVALID_ARGUMENT unless num_train_steps >= 2 and 0 < max_beta < 1.
  static absl::StatusOr<NoiseSchedule> SquaredCosine(int num_train_steps,
                                                     double max_beta = 0.999);

  int num_train_steps() const { return static_cast<int>(beta_.size()); }

  // REQUIRES: 0 <= k < K (alpha_bar_prev: ᾱ_{k-1}, 1 at k = 0).
  double beta(int k) const { return beta_[k]; }
  double alpha(int k) const { return 1.0 - beta_[k]; }
  double alpha_bar(int k) const { return alpha_bar_[k]; }
  double alpha_bar_prev(int k) const {
    return k == 0 ? 1.0 : alpha_bar_[k - 1];
  }

  // DDIM timesteps τ_i = i·(K / S) (integer division, diffusers "leading"),
  // returned in visiting order τ_{S-1}, …, τ_0 (= 0).
  // INVALID_ARGUMENT unless 1 <= steps <= K.
  absl::StatusOr<std::vector<int>> DdimTimesteps(int steps) const;

  // q(x^{k-1} | x^k, x⁰) = N(c0·x⁰ + ck·x^k, var·I) (Ho et al. 2020, eq. 7):
  // c0 = β_k √ᾱ_{k-1} / (1-ᾱ_k), ck = (1-ᾱ_{k-1}) √α_k / (1-ᾱ_k),
  // var = β_k (1-ᾱ_{k-1}) / (1-ᾱ_k). REQUIRES: 0 <= k < K.
  struct Posterior {
    double coef_x0;
    double coef_xk;
    double variance;
  };
  Posterior posterior(int k) const;

  // Weight of the anomaly KL in ε space: β_k / (2 α_k (1 - ᾱ_{k-1})); see
  // model/anomaly_job.h. REQUIRES: 1 <= k < K.
  double AnomalyKlWeight(int k) const;

 private:
  NoiseSchedule(std::vector<double> beta, std::vector<double> alpha_bar)
      : beta_(std::move(beta)), alpha_bar_(std::move(alpha_bar)) {}

  std::vector<double> beta_;
  std::vector<double> alpha_bar_;
};

}  // namespace mdf

#endif  // MDF_MODEL_SCHEDULE_H_
