#include "server/monitor.h"

#include <cmath>
#include <limits>
#include <set>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "common/echo.h"
#include "common/logging.h"
#include "model/monitor_calibration.h"

namespace mdf::serving {
namespace {

constexpr char kField[] = "open.monitoring";
constexpr int kMaxRunFrames = 1000;

absl::Status Invalid(const std::string& field, const std::string& what) {
  return absl::InvalidArgumentError(
      absl::StrCat(kField, ".", field, ": ", what));
}

std::string WindowList(const ModelConfig& config) {
  std::vector<int> w;
  for (const MonitorCalibration& c : config.monitor_calibration) {
    w.push_back(c.window);
  }
  return w.empty() ? "none" : absl::StrJoin(w, ", ");
}

}  // namespace

absl::StatusOr<MonitorSettings> ResolveMonitoring(
    const Model& model, const mdf::v1::MonitoringOptions& options, int history,
    const std::vector<bool>& absent, int max_batch_windows, uint64_t seed) {
  const ModelConfig& config = model.config();
  const int M = config.num_modalities();
  MonitorSettings s;
  for (const ModalityConfig& mc : config.modalities) s.names.push_back(mc.name);
  s.score.assign(M, false);
  if (options.modalities_size() == 0) {
    for (int m = 0; m < M; ++m) {
      s.score[m] = config.modalities[m].name != "action" &&
                   !(m < static_cast<int>(absent.size()) && absent[m]);
    }
  }
  for (int i = 0; i < options.modalities_size(); ++i) {
    const std::string field = absl::StrCat("modalities[", i, "]");
    absl::StatusOr<int> m = config.ModalityIndex(options.modalities(i));
    if (!m.ok()) {
      return Invalid(
          field,
          absl::StrCat("unknown modality '", Echo(options.modalities(i)),
                       "' (modalities: ", absl::StrJoin(s.names, ", "), ")"));
    }
    if (s.score[*m]) {
      return Invalid(
          field, absl::StrCat("'", options.modalities(i), "' is listed twice"));
    }
    if (*m < static_cast<int>(absent.size()) && absent[*m]) {
      return Invalid(field, absl::StrCat("'", options.modalities(i),
                                         "' is never observed in this session "
                                         "(open.absent_modalities, or "
                                         "privileged in the model)"));
    }
    s.score[*m] = true;
  }
  if (options.has_alert_threshold() &&
      !std::isfinite(options.alert_threshold())) {
    return Invalid("alert_threshold", "must be finite");
  }
  if (options.has_clear_threshold() &&
      !std::isfinite(options.clear_threshold())) {
    return Invalid("clear_threshold", "must be finite");
  }
  s.alert_threshold = options.has_alert_threshold() ? options.alert_threshold()
                                                    : kDefaultAlertThreshold;
  s.clear_threshold =
      options.has_clear_threshold()
          ? options.clear_threshold()
          : std::min(kDefaultClearThreshold, s.alert_threshold - 1.0);
  if (!(s.clear_threshold < s.alert_threshold)) {
    return Invalid("clear_threshold",
                   absl::StrCat("must be < alert_threshold ", s.alert_threshold,
                                " (hysteresis), got ", s.clear_threshold));
  }
  if (options.raise_frames() < 0 || options.raise_frames() > kMaxRunFrames) {
    return Invalid(
        "raise_frames",
        absl::StrCat("must be in [0, ", kMaxRunFrames, "] (0 = default ",
                     kDefaultRaiseFrames, "), got ", options.raise_frames()));
  }
  if (options.clear_frames() < 0 || options.clear_frames() > kMaxRunFrames) {
    return Invalid(
        "clear_frames",
        absl::StrCat("must be in [0, ", kMaxRunFrames, "] (0 = default ",
                     kDefaultClearFrames, "), got ", options.clear_frames()));
  }
  s.raise_frames =
      options.raise_frames() > 0 ? options.raise_frames() : kDefaultRaiseFrames;
  s.clear_frames =
      options.clear_frames() > 0 ? options.clear_frames() : kDefaultClearFrames;

  // The calibration for full windows fixes levels and draws; shorter
  // windows (the first frames of a session) use theirs only if they match.
  const MonitorCalibration* full = config.FindMonitorCalibration(history);
  if (full == nullptr &&
      (options.has_alert_threshold() || options.has_clear_threshold())) {
    return absl::FailedPreconditionError(absl::StrCat(
        kField,
        ".alert_threshold: the model has no monitor calibration for "
        "history ",
        history, " (calibrated windows: ", WindowList(config),
        "); run `mdf_train calibrate --history ", history,
        "` or leave the thresholds unset for raw scores"));
  }
  s.levels = full != nullptr ? full->levels : config.anomaly.levels;
  s.draws = full != nullptr ? full->draws : config.anomaly.draws;
  s.calibration.resize(history + 1);
  for (int w = 1; w <= history; ++w) {
    s.calibration[w].resize(M);
    const MonitorCalibration* c = config.FindMonitorCalibration(w);
    if (c == nullptr || c->levels != s.levels || c->draws != s.draws) continue;
    for (int m = 0; m < M; ++m) {
      auto it = c->modalities.find(config.modalities[m].name);
      if (it != c->modalities.end()) s.calibration[w][m] = it->second;
    }
  }
  s.seed = options.has_seed() ? options.seed() : seed;
  s.max_windows_per_step = std::max(1, max_batch_windows / 2);

  mdf::v1::MonitoringStatus& st = s.status;
  for (int m = 0; m < M; ++m) {
    if (s.score[m]) st.add_modalities(config.modalities[m].name);
  }
  for (int l : s.levels) st.add_levels(l);
  st.set_draws(s.draws);
  st.set_calibrated(full != nullptr);
  st.set_alert_threshold(s.alert_threshold);
  st.set_clear_threshold(s.clear_threshold);
  st.set_raise_frames(s.raise_frames);
  st.set_clear_frames(s.clear_frames);
  if (full != nullptr) {
    for (const std::string& u : full->unobserved) {
      st.add_calibration_unobserved(u);
    }
  }
  return s;
}

// ---------------------------------------------------------------------------

AlertTracker::AlertTracker(double alert_threshold, double clear_threshold,
                           int raise_frames, int clear_frames)
    : alert_(alert_threshold),
      clear_(clear_threshold),
      raise_frames_(std::max(1, raise_frames)),
      clear_frames_(std::max(1, clear_frames)) {}

std::optional<AlertTracker::Transition> AlertTracker::Update(
    double z, uint64_t frame_seq, int64_t timestamp_ns) {
  if (std::isnan(z)) return std::nullopt;
  const bool towards = alerting_ ? z < clear_ : z >= alert_;
  if (!towards) {
    run_ = 0;
    return std::nullopt;
  }
  if (run_++ == 0) {
    onset_seq_ = frame_seq;
    onset_ts_ = timestamp_ns;
  }
  if (run_ < (alerting_ ? clear_frames_ : raise_frames_)) return std::nullopt;
  alerting_ = !alerting_;
  run_ = 0;
  return Transition{alerting_, onset_seq_, onset_ts_};
}

// ---------------------------------------------------------------------------

FrameScoreBuilder::FrameScoreBuilder(const MonitorSettings& settings)
    : settings_(settings) {
  trackers_.reserve(settings.names.size());
  for (size_t m = 0; m < settings.names.size(); ++m) {
    trackers_.emplace_back(settings.alert_threshold, settings.clear_threshold,
                           settings.raise_frames, settings.clear_frames);
  }
}

mdf::v1::FrameScores FrameScoreBuilder::Build(const AnomalyResult& result,
                                              int window_length,
                                              uint64_t frame_seq,
                                              int64_t timestamp_ns) {
  mdf::v1::FrameScores out;
  out.set_frame_seq(frame_seq);
  out.set_timestamp_ns(timestamp_ns);
  out.set_window_length(window_length);
  const int M = static_cast<int>(settings_.names.size());
  const int t = window_length - 1;
  const bool have_cal =
      window_length >= 1 &&
      window_length < static_cast<int>(settings_.calibration.size());
  double best = -std::numeric_limits<double>::infinity();
  for (int m = 0; m < M; ++m) {
    const size_t cell = static_cast<size_t>(t) * M + m;
    if (!settings_.score[m] || cell >= result.scores.size() ||
        !std::isfinite(result.scores[cell])) {
      continue;
    }
    const double raw = result.scores[cell];
    mdf::v1::ModalityScore* s = out.add_scores();
    s->set_modality(settings_.names[m]);
    s->set_raw(static_cast<float>(raw));
    double z = std::numeric_limits<double>::quiet_NaN();
    if (have_cal && settings_.calibration[window_length][m].has_value()) {
      const ScoreCalibration& c = *settings_.calibration[window_length][m];
      z = c.ZScore(raw);
      s->set_z_score(static_cast<float>(z));
      s->set_exceedance(static_cast<float>(c.Exceedance(raw)));
    }
    const double rank = std::isnan(z) ? raw : z;
    if (rank > best) {
      best = rank;
      out.set_argmax_modality(settings_.names[m]);
    }
    std::optional<AlertTracker::Transition> tr =
        trackers_[m].Update(z, frame_seq, timestamp_ns);
    s->set_alerting(trackers_[m].alerting());
    if (tr.has_value()) {
      mdf::v1::AnomalyAlert* a = out.add_alerts();
      a->set_modality(settings_.names[m]);
      a->set_transition(tr->raised ? mdf::v1::ALERT_TRANSITION_RAISED
                                   : mdf::v1::ALERT_TRANSITION_CLEARED);
      a->set_frame_seq(frame_seq);
      a->set_timestamp_ns(timestamp_ns);
      a->set_onset_frame_seq(tr->onset_frame_seq);
      a->set_onset_timestamp_ns(tr->onset_timestamp_ns);
      a->set_z_score(static_cast<float>(z));
      a->set_raw(static_cast<float>(raw));
    }
  }
  return out;
}

// ---------------------------------------------------------------------------

SessionMonitor::SessionMonitor(ServingCore* core,
                               std::shared_ptr<const ServedModel> served,
                               MonitorSettings settings,
                               std::function<bool()> closed, EmitFn emit,
                               std::function<void()> on_idle)
    : core_(core),
      served_(std::move(served)),
      settings_(std::move(settings)),
      closed_(std::move(closed)),
      emit_(std::move(emit)),
      on_idle_(std::move(on_idle)),
      builder_(settings_) {}

bool SessionMonitor::idle() const {
  absl::MutexLock lock(&mu_);
  return !running_ && queue_.empty();
}

void SessionMonitor::CountUnscored(uint64_t n) {
  unscored_ += n;
  if (core_->metrics() != nullptr) core_->metrics()->CountUnscoredFrames(n);
}

void SessionMonitor::Enqueue(std::vector<EncodedFrame> window,
                             uint64_t frame_index, absl::Time arrival) {
  bool start = false;
  {
    absl::MutexLock lock(&mu_);
    queue_.push_back({std::move(window), frame_index, arrival});
    if (static_cast<int>(queue_.size()) > kMaxScoringBacklog) {
      queue_.pop_front();  // The newest waiting frames win.
      CountUnscored(1);
    }
    if (!running_) running_ = start = true;
  }
  if (start) StartNext();
}

void SessionMonitor::StartNext() {
  while (true) {
    Pending next;
    {
      absl::MutexLock lock(&mu_);
      if (queue_.empty() || closed_()) {
        queue_.clear();
        running_ = false;
        break;
      }
      next = std::move(queue_.front());
      queue_.pop_front();
    }
    const Model& model = *served_->model;
    const ModelConfig& config = model.config();
    const int T = static_cast<int>(next.window.size());
    const int D = config.feature_dim(), M = config.num_modalities();
    std::vector<float> values(static_cast<size_t>(T) * D, 0.0f);
    std::vector<uint8_t> available(static_cast<size_t>(T) * M, 0);
    for (int t = 0; t < T; ++t) {
      for (int m = 0; m < M; ++m) {
        if (!next.window[t].observed(m)) continue;
        const std::vector<float>& f = next.window[t].features[m];
        std::copy(f.begin(), f.end(),
                  values.begin() + static_cast<size_t>(t) * D +
                      config.feature_offset(m));
        available[static_cast<size_t>(t) * M + m] = 1;
      }
    }
    AnomalySpec spec = NewestFrameSpec(
        config, T, std::move(values), std::move(available), settings_.score,
        settings_.levels, settings_.draws, settings_.seed + next.frame_index);
    spec.max_windows_per_step = settings_.max_windows_per_step;
    absl::StatusOr<std::unique_ptr<AnomalyJob>> job =
        AnomalyJob::Create(model, std::move(spec));
    if (!job.ok()) {  // Cannot happen for validated frames; never fatal.
      spdlog::error("monitor: cannot score frame {}: {}", next.frame_index,
                    job.status().ToString());
      absl::MutexLock lock(&mu_);
      CountUnscored(1);
      continue;
    }
    if ((*job)->num_windows() == 0) {
      // Nothing monitored in this frame (e.g. only the action): empty scores
      // keep the robot's one-message-per-frame contract.
      OnScored(absl::OkStatus(), nullptr, next);
      return;
    }
    std::shared_ptr<AnomalyJob> shared = std::move(*job);
    EngineWork work;
    work.served = served_;
    work.build = [shared](const std::shared_ptr<const ServedModel>&)
        -> absl::StatusOr<std::shared_ptr<EngineJob>> { return shared; };
    work.build_inline = true;  // Built above.
    work.is_cancelled = closed_;
    work.continue_on = ContinueOn::kPool;  // Like a session's chunks.
    work.then = [self = shared_from_this(), shared, pending = std::move(next)](
                    absl::Status status, const JobTiming&) {
      self->OnScored(std::move(status), shared, pending);
    };
    // OnScored continues the pipeline (also when the job is refused).
    core_->RunJob(std::move(work));
    return;
  }
  if (on_idle_) on_idle_();
}

void SessionMonitor::OnScored(absl::Status status,
                              std::shared_ptr<AnomalyJob> job,
                              const Pending& pending) {
  if (status.code() == absl::StatusCode::kResourceExhausted) {
    {
      absl::MutexLock lock(&mu_);
      CountUnscored(1);  // Overload: this frame goes unscored.
    }
    StartNext();
    return;
  }
  if (!status.ok() || closed_()) {
    {
      absl::MutexLock lock(&mu_);
      queue_.clear();
      running_ = false;
    }
    if (status.code() == absl::StatusCode::kUnavailable) {
      absl::MutexLock lock(&mu_);
      CountUnscored(1);  // Draining or stopping: the pipeline ends here.
    } else if (!status.ok() && status.code() != absl::StatusCode::kCancelled) {
      spdlog::warn("monitor: scoring failed: {}", status.ToString());
    }
    if (on_idle_) on_idle_();
    return;
  }
  const EncodedFrame& newest = pending.window.back();
  const int T = static_cast<int>(pending.window.size());
  mdf::v1::FrameScores scores;
  {
    absl::MutexLock lock(&mu_);
    AnomalyResult empty;
    scores = builder_.Build(job != nullptr ? job->result() : empty, T,
                            newest.frame_seq, newest.timestamp_ns);
    scores.set_frames_unscored(unscored_);
    unscored_ = 0;
  }
  const double latency = absl::ToDoubleSeconds(absl::Now() - pending.arrival);
  scores.set_server_latency_seconds(latency);
  if (ServerMetrics* metrics = core_->metrics(); metrics != nullptr) {
    metrics->CountScoredFrame(latency);
    for (const mdf::v1::ModalityScore& s : scores.scores()) {
      metrics->ObserveAnomalyScore(
          s.modality(), s.raw(),
          s.has_z_score() ? std::optional<double>(s.z_score()) : std::nullopt);
    }
    for (const mdf::v1::AnomalyAlert& a : scores.alerts()) {
      if (a.transition() == mdf::v1::ALERT_TRANSITION_RAISED) {
        metrics->CountAlert(a.modality());
      }
    }
  }
  emit_(std::move(scores));
  StartNext();
}

}  // namespace mdf::serving
