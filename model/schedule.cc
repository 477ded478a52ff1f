#include "model/schedule.h"

#include <algorithm>
#include <cmath>
#include <numbers>

#include "absl/strings/str_cat.h"

namespace mdf {
namespace {

double AlphaBarContinuous(double s) {
  const double c = std::cos((s + 0.008) / 1.008 * std::numbers::pi / 2.0);
  return c * c;
}

}  // namespace

absl::StatusOr<NoiseSchedule> NoiseSchedule::SquaredCosine(int num_train_steps,
                                                           double max_beta) {
  if (num_train_steps < 2) {
    return absl::InvalidArgumentError(
        absl::StrCat("num_train_steps must be >= 2, got ", num_train_steps));
  }
  if (!(max_beta > 0 && max_beta < 1)) {
    return absl::InvalidArgumentError(
        absl::StrCat("max_beta must be in (0, 1), got ", max_beta));
  }
  const int k_steps = num_train_steps;
  std::vector<double> beta(k_steps), alpha_bar(k_steps);
  double prod = 1.0;
  for (int k = 0; k < k_steps; ++k) {
    const double t1 = static_cast<double>(k) / k_steps;
    const double t2 = static_cast<double>(k + 1) / k_steps;
    beta[k] = std::min(1.0 - AlphaBarContinuous(t2) / AlphaBarContinuous(t1),
                       max_beta);
    prod *= 1.0 - beta[k];
    alpha_bar[k] = prod;
  }
  return NoiseSchedule(std::move(beta), std::move(alpha_bar));
}

absl::StatusOr<std::vector<int>> NoiseSchedule::DdimTimesteps(int steps) const {
  const int k_steps = num_train_steps();
  if (steps < 1 || steps > k_steps) {
    return absl::InvalidArgumentError(
        absl::StrCat("steps must be in [1, ", k_steps, "], got ", steps));
  }
  const int ratio = k_steps / steps;
  std::vector<int> out(steps);
  for (int i = 0; i < steps; ++i) out[i] = (steps - 1 - i) * ratio;
  return out;
}

NoiseSchedule::Posterior NoiseSchedule::posterior(int k) const {
  const double ab = alpha_bar_[k];
  const double ab_prev = alpha_bar_prev(k);
  const double b = beta_[k];
  return Posterior{b * std::sqrt(ab_prev) / (1.0 - ab),
                   (1.0 - ab_prev) * std::sqrt(1.0 - b) / (1.0 - ab),
                   b * (1.0 - ab_prev) / (1.0 - ab)};
}

double NoiseSchedule::AnomalyKlWeight(int k) const {
  return beta_[k] / (2.0 * alpha(k) * (1.0 - alpha_bar_prev(k)));
}

}  // namespace mdf
