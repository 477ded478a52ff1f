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
  if (spec.num_samples < 1 || spec.num_samples > kMaxNumSamples) {
    return Invalid("num_samples",
                   absl::StrCat("must be in [1, ", kMaxNumSamples, "], got ",
                                spec.num_samples));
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
  job->condition_levels_ = spec.condition_levels.empty()
                               ? std::vector<int32_t>(size_t(T) * M, 0)
                               : std::move(spec.condition_levels);
  job->target_dim_.assign(td, 0);
  // Which dims each noise block is used at (NormalRng::FillWhere skips the
  // rest; the draws stay those of the header's order).
  std::vector<uint8_t> discard_dim(td, 0), noised_condition_dim(td, 0);
  for (int t = 0; t < T; ++t) {
    for (int m = 0; m < M; ++m) {
      const CellRole role = spec.roles[t * M + m];
      for (int j = 0; j < job->dims_[m]; ++j) {
        const size_t i = size_t(t) * D + job->offsets_[m] + j;
        if (role == CellRole::kTarget) job->target_dim_[i] = 1;
        if (role == CellRole::kDiscard) discard_dim[i] = 1;
        if (role != CellRole::kCondition) continue;
        noised_condition_dim[i] = job->condition_levels_[t * M + m] > 0;
        if (!std::isfinite(spec.values[i])) {
          return Invalid(absl::StrCat("values[", i, "]"),
                         absl::StrCat("condition cell (t=", t, ", m=",
                                      c.modalities[m].name, ") is not finite"));
        }
        if (noised_condition_dim[i]) {
          job->noised_clean_.emplace_back(i, spec.values[i]);
        }
      }
    }
  }
  constexpr uint64_t kChainSeedStep = 0x9E3779B97F4A7C15ull;
  job->chains_.resize(spec.num_samples);
  std::vector<float> init(td), discard(td), cond_noise;
  for (int n = 0; n < spec.num_samples; ++n) {
    Chain& chain = job->chains_[n];
    chain.rng = NormalRng(spec.seed + uint64_t(n) * kChainSeedStep);
    chain.rng.FillWhere(init, job->target_dim_);
    chain.rng.FillWhere(discard, discard_dim);
    if (any_noised_condition) {
      cond_noise.resize(td);
      chain.rng.FillWhere(cond_noise, noised_condition_dim);
      if (n == 0 && !spec.condition_noise.empty()) {
        cond_noise = spec.condition_noise;
      }
    }
    if (n == 0 && !spec.initial_noise.empty()) init = spec.initial_noise;
    if (n == 0 && !spec.discard_noise.empty()) discard = spec.discard_noise;
    chain.x.resize(td);
    for (int t = 0; t < T; ++t) {
      for (int m = 0; m < M; ++m) {
        const CellRole role = spec.roles[t * M + m];
        const int32_t k = job->condition_levels_[t * M + m];
        const double ab = k > 0 ? model.schedule().alpha_bar(k) : 1.0;
        for (int j = 0; j < job->dims_[m]; ++j) {
          const size_t i = size_t(t) * D + job->offsets_[m] + j;
          switch (role) {
            case CellRole::kCondition:
              chain.x[i] =
                  k > 0 ? static_cast<float>(std::sqrt(ab) * spec.values[i] +
                                             std::sqrt(1 - ab) * cond_noise[i])
                        : spec.values[i];
              break;
            case CellRole::kTarget:
              chain.x[i] = init[i];
              break;
            case CellRole::kDiscard:
              chain.x[i] = discard[i];
              break;
          }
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
  for (const Chain& chain : job->chains_) {
    job->windows_.push_back(WindowRef{T, chain.x.data(), job->levels_.data()});
  }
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
  return windows_;
}

std::span<const float> DdimSampleJob::result() const {
  if (done() && chains_.size() > 1) return mean_;
  return chains_[0].x;
}

void DdimSampleJob::Advance(std::span<const float* const> eps) {
  const double ab = alpha_bar_[step_];
  const double ab_prev = step_ + 1 < num_steps() ? alpha_bar_[step_ + 1] : 1.0;
  const double sigma =
      eta_ * std::sqrt((1 - ab_prev) / (1 - ab)) * std::sqrt(1 - ab / ab_prev);
  const double c_eps = std::sqrt(std::max(0.0, 1 - ab_prev - sigma * sigma));
  const double sqrt_ab = std::sqrt(ab), sqrt_1mab = std::sqrt(1 - ab);
  const double sqrt_ab_prev = std::sqrt(ab_prev);
  for (size_t n = 0; n < chains_.size(); ++n) {
    const float* e = eps[n];
    std::vector<float>& x = chains_[n].x;
    if (eta_ > 0) chains_[n].rng.FillWhere(z_, target_dim_);
    for (size_t i = 0; i < x.size(); ++i) {
      if (!target_dim_[i]) continue;  // Condition/discard: never touched.
      const double x0 = (x[i] - sqrt_1mab * e[i]) / sqrt_ab;
      double v = sqrt_ab_prev * x0 + c_eps * e[i];
      if (eta_ > 0) v += sigma * z_[i];
      x[i] = static_cast<float>(v);
    }
  }
  ++step_;
  if (done()) {
    for (Chain& chain : chains_) {
      for (const auto& [i, clean] : noised_clean_) chain.x[i] = clean;
    }
    if (chains_.size() > 1) {
      // Targets: the chains' mean; everything else as in chain 0.
      mean_ = chains_[0].x;
      const double inv_n = 1.0 / static_cast<double>(chains_.size());
      for (size_t i = 0; i < mean_.size(); ++i) {
        if (!target_dim_[i]) continue;
        double sum = 0.0;
        for (const Chain& chain : chains_) sum += chain.x[i];
        mean_[i] = static_cast<float>(sum * inv_n);
      }
    }
  }
  SetLevels();
}

}  // namespace mdf
