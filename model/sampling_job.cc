#include "model/sampling_job.h"

#include <cmath>

#include "absl/strings/str_cat.h"
#include "common/status_macros.h"

namespace mdf {
namespace {

absl::Status Invalid(const std::string& field, const std::string& what) {
  return absl::InvalidArgumentError(absl::StrCat(field, ": ", what));
}

}  // namespace

absl::StatusOr<std::unique_ptr<DdimSampleJob>> DdimSampleJob::Create(
    const Model& model, SampleSpec spec) {
  const ModelConfig& c = model.config();
  const int T = spec.num_timesteps, D = c.feature_dim();
  const int M = c.num_modalities();
  if (T < 1 || T > c.transformer.t_max) {
    return Invalid(
        "num_timesteps",
        absl::StrCat("must be in [1, ", c.transformer.t_max, "], got ", T));
  }
  const size_t td = size_t(T) * D;
  if (spec.values.size() != td) {
    return Invalid("values", absl::StrCat("must hold T*D = ", td,
                                          " floats, got ", spec.values.size()));
  }
  if (spec.roles.size() != size_t(T) * M) {
    return Invalid("roles", absl::StrCat("must hold T*M = ", T * M,
                                         " entries, got ", spec.roles.size()));
  }
  for (size_t i = 0; i < spec.roles.size(); ++i) {
    if (static_cast<uint8_t>(spec.roles[i]) > 2) {
      return Invalid(absl::StrCat("roles[", i, "]"), "is not a CellRole");
    }
  }
  const int K = model.schedule().num_train_steps();
  if (spec.steps < 1 || spec.steps > K) {
    return Invalid("steps",
                   absl::StrCat("must be in [1, ", K, "], got ", spec.steps));
  }
  if (!(spec.eta >= 0.0f) || !std::isfinite(spec.eta)) {
    return Invalid("eta",
                   absl::StrCat("must be finite and >= 0, got ", spec.eta));
  }
  if (!spec.condition_levels.empty() &&
      spec.condition_levels.size() != size_t(T) * M) {
    return Invalid(
        "condition_levels",
        absl::StrCat("must be empty or hold T*M = ", T * M, " entries, got ",
                     spec.condition_levels.size()));
  }
  bool any_noised_condition = false;
  for (size_t i = 0; i < spec.condition_levels.size(); ++i) {
    const int32_t k = spec.condition_levels[i];
    if (k < 0 || k >= K) {
      return Invalid(absl::StrCat("condition_levels[", i, "]"),
                     absl::StrCat("must be in [0, ", K - 1, "], got ", k));
    }
    any_noised_condition |= k > 0 && spec.roles[i] == CellRole::kCondition;
  }
  const std::pair<const char*, const std::vector<float>*> hooks[] = {
      {"initial_noise", &spec.initial_noise},
      {"discard_noise", &spec.discard_noise},
      {"condition_noise", &spec.condition_noise}};
  for (const auto& [field, v] : hooks) {
    if (!v->empty() && v->size() != td) {
      return Invalid(field, absl::StrCat("must be empty or hold T*D = ", td,
                                         " floats, got ", v->size()));
    }
    for (float x : *v) {
      if (!std::isfinite(x)) return Invalid(field, "has a non-finite value");
    }
  }
  std::unique_ptr<DdimSampleJob> job(new DdimSampleJob());
  job->T_ = T;
  job->D_ = D;
  job->M_ = M;
  job->K_ = K;
  job->eta_ = spec.eta;
  for (int m = 0; m < M; ++m) {
    job->offsets_.push_back(c.feature_offset(m));
    job->dims_.push_back(c.modalities[m].feature_dim);
  }
  job->target_dim_.assign(td, 0);
  job->x_.resize(td);
  job->rng_ = NormalRng(spec.seed);
  std::vector<float> init(td), discard(td), cond_noise;
  job->rng_.Fill(init);
  job->rng_.Fill(discard);
  if (any_noised_condition) {
    cond_noise.resize(td);
    job->rng_.Fill(cond_noise);
    if (!spec.condition_noise.empty()) cond_noise = spec.condition_noise;
  }
  if (!spec.initial_noise.empty()) init = spec.initial_noise;
  if (!spec.discard_noise.empty()) discard = spec.discard_noise;
  job->condition_levels_ = spec.condition_levels.empty()
                               ? std::vector<int32_t>(size_t(T) * M, 0)
                               : std::move(spec.condition_levels);
  for (int t = 0; t < T; ++t) {
    for (int m = 0; m < M; ++m) {
      const CellRole role = spec.roles[t * M + m];
      for (int j = 0; j < job->dims_[m]; ++j) {
        const size_t i = size_t(t) * D + job->offsets_[m] + j;
        switch (role) {
          case CellRole::kCondition:
            if (!std::isfinite(spec.values[i])) {
              return Invalid(absl::StrCat("values[", i, "]"),
                             absl::StrCat("condition cell (t=", t,
                                          ", m=", c.modalities[m].name,
                                          ") is not finite"));
            }
            job->x_[i] = spec.values[i];
            if (const int32_t k = job->condition_levels_[t * M + m]; k > 0) {
              const double ab = model.schedule().alpha_bar(k);
              job->noised_clean_.emplace_back(i, spec.values[i]);
              job->x_[i] =
                  static_cast<float>(std::sqrt(ab) * spec.values[i] +
                                     std::sqrt(1 - ab) * cond_noise[i]);
            }
            break;
          case CellRole::kTarget:
            job->x_[i] = init[i];
            job->target_dim_[i] = 1;
            break;
          case CellRole::kDiscard:
            job->x_[i] = discard[i];
            break;
        }
      }
    }
  }
  job->roles_ = std::move(spec.roles);
  MDF_ASSIGN_OR_RETURN(job->timesteps_,
                       model.schedule().DdimTimesteps(spec.steps));
  for (int tau : job->timesteps_) {
    job->alpha_bar_.push_back(model.schedule().alpha_bar(tau));
  }
  job->levels_.resize(size_t(T) * M);
  job->z_.resize(td);
  job->window_ = WindowRef{T, job->x_.data(), job->levels_.data()};
  job->SetLevels();
  return job;
}

void DdimSampleJob::SetLevels() {
  const int tau = done() ? 0 : timesteps_[step_];
  for (size_t i = 0; i < roles_.size(); ++i) {
    switch (roles_[i]) {
      case CellRole::kCondition:
        levels_[i] = condition_levels_[i];
        break;
      case CellRole::kTarget:
        levels_[i] = tau;
        break;
      case CellRole::kDiscard:
        levels_[i] = K_ - 1;
        break;
    }
  }
}

std::span<const WindowRef> DdimSampleJob::PendingWindows() const {
  return {&window_, 1};
}

void DdimSampleJob::Advance(std::span<const float* const> eps) {
  const float* e = eps[0];
  const double ab = alpha_bar_[step_];
  const double ab_prev = step_ + 1 < num_steps() ? alpha_bar_[step_ + 1] : 1.0;
  const double sigma =
      eta_ * std::sqrt((1 - ab_prev) / (1 - ab)) * std::sqrt(1 - ab / ab_prev);
  const double c_eps = std::sqrt(std::max(0.0, 1 - ab_prev - sigma * sigma));
  const double sqrt_ab = std::sqrt(ab), sqrt_1mab = std::sqrt(1 - ab);
  const double sqrt_ab_prev = std::sqrt(ab_prev);
  if (eta_ > 0) rng_.Fill(z_);
  for (size_t i = 0; i < x_.size(); ++i) {
    if (!target_dim_[i]) continue;  // Condition/discard: never touched.
    const double x0 = (x_[i] - sqrt_1mab * e[i]) / sqrt_ab;
    double v = sqrt_ab_prev * x0 + c_eps * e[i];
    if (eta_ > 0) v += sigma * z_[i];
    x_[i] = static_cast<float>(v);
  }
  ++step_;
  if (done()) {
    for (const auto& [i, clean] : noised_clean_) x_[i] = clean;
  }
  SetLevels();
}

}  // namespace mdf
