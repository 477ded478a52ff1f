#include "model/anomaly_job.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "absl/strings/str_cat.h"
#include "model/normal_rng.h"

namespace mdf {
namespace {

absl::Status Invalid(const std::string& field, const std::string& what) {
  return absl::InvalidArgumentError(absl::StrCat(field, ": ", what));
}

}  // namespace

absl::StatusOr<std::unique_ptr<AnomalyJob>> AnomalyJob::Create(
    const Model& model, AnomalySpec spec) {
  const ModelConfig& c = model.config();
  const NoiseSchedule& sched = model.schedule();
  const int T = spec.num_timesteps, D = c.feature_dim();
  const int M = c.num_modalities(), K = sched.num_train_steps();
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
  for (size_t i = 0; i < td; ++i) {
    if (!std::isfinite(spec.values[i])) {
      return Invalid(absl::StrCat("values[", i, "]"), "is not finite");
    }
  }
  if (spec.available.empty()) spec.available.assign(size_t(T) * M, 1);
  if (spec.available.size() != size_t(T) * M) {
    return Invalid("available",
                   absl::StrCat("must be empty or hold T*M = ", T * M,
                                " entries, got ", spec.available.size()));
  }
  if (spec.scored.empty()) spec.scored = spec.available;
  if (spec.scored.size() != size_t(T) * M) {
    return Invalid("scored",
                   absl::StrCat("must be empty or hold T*M = ", T * M,
                                " entries, got ", spec.scored.size()));
  }
  for (size_t i = 0; i < spec.scored.size(); ++i) {
    if (spec.scored[i] && !spec.available[i]) {
      return Invalid(absl::StrCat("scored[", i, "]"),
                     "cell is not available, so it cannot be scored");
    }
  }
  if (spec.max_windows_per_step < 0) {
    return Invalid(
        "max_windows_per_step",
        absl::StrCat("must be >= 0, got ", spec.max_windows_per_step));
  }
  if (spec.levels.empty()) spec.levels = c.anomaly.levels;
  for (size_t i = 0; i < spec.levels.size(); ++i) {
    if (spec.levels[i] < 1 || spec.levels[i] >= K) {
      return Invalid(
          absl::StrCat("levels[", i, "]"),
          absl::StrCat("must be in [1, ", K, "), got ", spec.levels[i]));
    }
  }
  if (spec.draws == 0) spec.draws = c.anomaly.draws;
  if (spec.draws < 1) {
    return Invalid("draws", absl::StrCat("must be >= 1, got ", spec.draws));
  }
  const int L = static_cast<int>(spec.levels.size());
  const size_t eps_size = size_t(L) * spec.draws * td;
  if (!spec.eps.empty() && spec.eps.size() != eps_size) {
    return Invalid(
        "eps", absl::StrCat("must be empty or hold |I|*draws*T*D = ", eps_size,
                            " floats, got ", spec.eps.size()));
  }
  for (float v : spec.eps) {
    if (!std::isfinite(v)) return Invalid("eps", "has a non-finite value");
  }
  std::unique_ptr<AnomalyJob> job(new AnomalyJob());
  job->T_ = T;
  job->D_ = D;
  job->M_ = M;
  job->mode_ = spec.mode;
  for (int m = 0; m < M; ++m) {
    job->offsets_.push_back(c.feature_offset(m));
    job->dims_.push_back(c.modalities[m].feature_dim);
    job->nominal_.push_back(c.modalities[m].anomaly_nominal);
  }
  if (spec.z_score) {
    for (int m = 0; m < M; ++m) {
      bool scored = false;
      for (int t = 0; t < T; ++t) scored |= spec.scored[t * M + m] != 0;
      if (scored && !job->nominal_[m].has_value()) {
        return absl::FailedPreconditionError(
            absl::StrCat("z_score requested but the model has no "
                         "anomaly_nominal stats for modality '",
                         c.modalities[m].name, "'"));
      }
    }
  }
  job->z_score_ = spec.z_score;
  job->available_ = spec.available;
  job->scored_ = spec.scored;
  job->levels_ = spec.levels;
  for (int l : job->levels_) job->weights_.push_back(sched.AnomalyKlWeight(l));
  job->draws_ = spec.draws;
  NormalRng rng(spec.seed);
  job->eps_.resize(eps_size);
  rng.Fill(job->eps_);
  if (!spec.eps.empty()) job->eps_ = std::move(spec.eps);
  std::vector<float> unavailable_noise(td);
  rng.Fill(unavailable_noise);

  // Base window: clean x⁰ at level 0, unavailable cells at K-1 with noise.
  std::vector<float> base = spec.values;
  std::vector<int32_t> base_levels(size_t(T) * M, 0);
  for (int t = 0; t < T; ++t) {
    for (int m = 0; m < M; ++m) {
      if (job->available_[t * M + m]) continue;
      base_levels[t * M + m] = K - 1;
      for (int j = 0; j < job->dims_[m]; ++j) {
        const size_t i = size_t(t) * D + job->offsets_[m] + j;
        base[i] = unavailable_noise[i];
      }
    }
  }
  for (int l = 0; l < L; ++l) {
    for (int d = 0; d < spec.draws; ++d) {
      if (spec.mode == AnomalyMode::kGlobal) {
        job->queries_.push_back({-1, l, d});
      } else {
        for (int cell = 0; cell < T * M; ++cell) {
          if (job->scored_[cell]) job->queries_.push_back({cell, l, d});
        }
      }
    }
  }
  const size_t nw = job->queries_.size();
  job->features_.resize(nw * td);
  job->levels_buf_.resize(nw * size_t(T) * M);
  job->windows_.resize(nw);
  for (size_t w = 0; w < nw; ++w) {
    const Query& q = job->queries_[w];
    float* f = &job->features_[w * td];
    int32_t* lv = &job->levels_buf_[w * size_t(T) * M];
    std::copy(base.begin(), base.end(), f);
    std::copy(base_levels.begin(), base_levels.end(), lv);
    const int k = job->levels_[q.level];
    const float a = static_cast<float>(std::sqrt(sched.alpha_bar(k)));
    const float s = static_cast<float>(std::sqrt(1 - sched.alpha_bar(k)));
    const float* e = &job->eps_[(size_t(q.level) * spec.draws + q.draw) * td];
    for (int cell = 0; cell < T * M; ++cell) {
      if (!job->available_[cell] || (q.cell >= 0 && cell != q.cell)) continue;
      const int t = cell / M, m = cell % M;
      lv[cell] = k;
      for (int j = 0; j < job->dims_[m]; ++j) {
        const size_t i = size_t(t) * D + job->offsets_[m] + j;
        f[i] = a * spec.values[i] + s * e[i];
      }
    }
    job->windows_[w] = WindowRef{T, f, lv};
  }
  job->per_round_ = spec.max_windows_per_step > 0
                        ? static_cast<size_t>(spec.max_windows_per_step)
                        : std::max<size_t>(nw, 1);
  job->sum_.assign(size_t(T) * M, 0.0);
  return job;
}

std::span<const WindowRef> AnomalyJob::PendingWindows() const {
  const size_t n = std::min(per_round_, windows_.size() - next_);
  return std::span<const WindowRef>(windows_).subspan(next_, n);
}

int AnomalyJob::remaining_steps() const {
  if (done_) return 0;
  const size_t left = windows_.size() - next_;
  return std::max(1, static_cast<int>((left + per_round_ - 1) / per_round_));
}

void AnomalyJob::Advance(std::span<const float* const> eps_hat) {
  const size_t td = size_t(T_) * D_;
  const size_t round = PendingWindows().size();
  for (size_t r = 0; r < round; ++r) {
    const size_t w = next_ + r;
    const Query& q = queries_[w];
    const float* e = &eps_[(size_t(q.level) * draws_ + q.draw) * td];
    const float* eh = eps_hat[r];
    for (int cell = 0; cell < T_ * M_; ++cell) {
      if (!scored_[cell] || (q.cell >= 0 && cell != q.cell)) continue;
      const int t = cell / M_, m = cell % M_;
      double sq = 0.0;
      for (int j = 0; j < dims_[m]; ++j) {
        const size_t i = size_t(t) * D_ + offsets_[m] + j;
        const double diff = double(e[i]) - double(eh[i]);
        sq += diff * diff;
      }
      sum_[cell] += weights_[q.level] * sq / dims_[m];
    }
  }
  next_ += round;
  if (next_ < windows_.size()) return;
  result_.num_timesteps = T_;
  result_.num_modalities = M_;
  result_.z_scored = z_score_;
  result_.scores.assign(sum_.size(), std::numeric_limits<double>::quiet_NaN());
  const double n = double(levels_.size()) * draws_;
  double best = -std::numeric_limits<double>::infinity();
  for (int cell = 0; cell < T_ * M_; ++cell) {
    if (!scored_[cell]) continue;
    double s = sum_[cell] / n;
    const int m = cell % M_;
    if (z_score_ && nominal_[m].has_value()) {
      s = (s - nominal_[m]->mean) / nominal_[m]->std;
    }
    result_.scores[cell] = s;
    if (s > best) {
      best = s;
      result_.argmax_t = cell / M_;
      result_.argmax_m = m;
    }
  }
  done_ = true;
}

}  // namespace mdf
