#include "server/session.h"

#include <optional>
#include <utility>

#include "absl/strings/str_cat.h"
#include "common/echo.h"
#include "common/logging.h"
#include "common/status_macros.h"
#include "model/sampling_job.h"

namespace mdf::serving {

namespace {

// Modalities this session's frames never show the model: absent sensors
// and privileged ground truth.
std::vector<bool> Unobserved(const FrameRules& rules) {
  std::vector<bool> out = rules.forbidden;
  for (size_t m = 0; m < out.size() && m < rules.ignored.size(); ++m) {
    out[m] = out[m] || rules.ignored[m];
  }
  return out;
}

}  // namespace

absl::StatusOr<std::shared_ptr<ControlSession>> ControlSession::Open(
    ServingCore* core, const mdf::v1::SessionOptions& options, std::string id,
    std::shared_ptr<SessionSink> sink, absl::Duration default_idle_timeout) {
  MDF_ASSIGN_OR_RETURN(std::shared_ptr<const ServedModel> served,
                       core->Acquire());
  MDF_RETURN_IF_ERROR(CheckModelSpec(*served, options.model()));
  const ModelConfig& config = served->model->config();
  MDF_RETURN_IF_ERROR(CheckPolicyWindow(config, options.history(),
                                        options.horizon(), "open.history",
                                        "open.horizon"));
  if (!config.ModalityIndex("action").ok()) {
    return absl::FailedPreconditionError(
        "the served model has no 'action' modality");
  }
  if (!(options.idle_timeout_seconds() >= 0 &&
        options.idle_timeout_seconds() <= kMaxSessionIdleTimeoutSeconds)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "open.idle_timeout_seconds: must be in [0, ",
        kMaxSessionIdleTimeoutSeconds, "] (0 = the server's default), got ",
        options.idle_timeout_seconds()));
  }
  MDF_ASSIGN_OR_RETURN(
      ResolvedSampling sampling,
      ResolveSampling(*served->model, options.sampling(), "open.sampling"));
  FrameRules rules = DeployedFrameRules(*served);
  rules.forbidden.assign(config.num_modalities(), false);
  for (int i = 0; i < options.absent_modalities_size(); ++i) {
    absl::StatusOr<int> m = config.ModalityIndex(options.absent_modalities(i));
    if (!m.ok()) {
      return absl::InvalidArgumentError(
          absl::StrCat("open.absent_modalities[", i, "]: unknown modality '",
                       Echo(options.absent_modalities(i)), "'"));
    }
    if (config.modalities[*m].name == "action") {
      return absl::InvalidArgumentError(
          absl::StrCat("open.absent_modalities[", i,
                       "]: 'action' is what the session samples"));
    }
    rules.forbidden[*m] = true;
  }

  MDF_ASSIGN_OR_RETURN(
      std::vector<int32_t> condition_levels,
      ResolveConditionLevels(*served->model, options.condition_levels(),
                             "open.condition_levels"));
  for (int i = 0; i < options.condition_levels_size(); ++i) {
    const int m = *config.ModalityIndex(options.condition_levels(i).modality());
    if (rules.forbidden[m]) {
      return absl::InvalidArgumentError(absl::StrCat(
          "open.condition_levels[", i, "].modality: '",
          options.condition_levels(i).modality(),
          "' is in open.absent_modalities (an absent sensor has no cells to "
          "condition on)"));
    }
  }
  if (options.estimate_state() && !config.ModalityIndex("pcd_full").ok()) {
    return absl::InvalidArgumentError(
        "open.estimate_state: the served model has no 'pcd_full' modality");
  }
  std::optional<MonitorSettings> monitoring;
  if (options.has_monitoring()) {
    MDF_ASSIGN_OR_RETURN(
        monitoring, ResolveMonitoring(*served->model, options.monitoring(),
                                      options.history(), Unobserved(rules),
                                      core->max_batch_windows(),
                                      sampling.seed ^ 0x6D6F6E69746F72ull));
  }

  std::shared_ptr<ControlSession> session(new ControlSession(
      core, std::move(served), std::move(id), std::move(sink)));
  if (monitoring.has_value()) {
    std::weak_ptr<ControlSession> weak = session;
    session->monitor_ = std::make_shared<SessionMonitor>(
        core, session->served_, *std::move(monitoring),
        [weak] {
          std::shared_ptr<ControlSession> s = weak.lock();
          return s == nullptr || s->closed();
        },
        [weak](mdf::v1::FrameScores scores) {
          if (auto s = weak.lock()) s->EmitScores(std::move(scores));
        },
        [weak] {
          if (auto s = weak.lock()) s->EndIfDrained();
        });
  }
  session->window_.history = options.history();
  session->window_.horizon = options.horizon();
  session->window_.mode = options.mode() == mdf::v1::SAMPLE_MODE_WORLD_ACTION
                              ? mdf::v1::SAMPLE_MODE_WORLD_ACTION
                              : mdf::v1::SAMPLE_MODE_POLICY;
  session->window_.state_estimate = options.estimate_state();
  session->window_.condition_levels = std::move(condition_levels);
  {
    absl::MutexLock lock(&session->mu_);
    session->sampling_ = sampling;
  }
  session->rules_ = std::move(rules);
  session->idle_timeout_ = options.idle_timeout_seconds() > 0
                               ? absl::Seconds(options.idle_timeout_seconds())
                               : default_idle_timeout;
  session->control_period_s_ =
      config.control_rate_hz > 0 ? 1.0 / config.control_rate_hz : 0.1;
  session->robot_id_ = options.robot_id();
  if (core->metrics() != nullptr) core->metrics()->AddSessions(1);
  spdlog::info("session {} opened (robot '{}', model {} v{}, h={} H={}{})",
               session->id_, Echo(session->robot_id_), session->served_->name,
               session->served_->version, options.history(), options.horizon(),
               session->monitor_ == nullptr ? ""
               : session->monitor_->settings().status.calibrated()
                   ? ", monitored"
                   : ", monitored (uncalibrated: raw scores, no alerts)");
  return session;
}

ControlSession::ControlSession(ServingCore* core,
                               std::shared_ptr<const ServedModel> served,
                               std::string id,
                               std::shared_ptr<SessionSink> sink)
    : core_(core),
      served_(std::move(served)),
      id_(std::move(id)),
      sink_(std::move(sink)),
      last_frame_(absl::Now()) {}

ControlSession::~ControlSession() { Close("closed"); }

mdf::v1::SessionStarted ControlSession::started() const {
  mdf::v1::SessionStarted s;
  s.set_session_id(id_);
  *s.mutable_model_info() = served_->info;
  if (monitor_ != nullptr)
    *s.mutable_monitoring() = monitor_->settings().status;
  return s;
}

int64_t ControlSession::chunks_sent() const {
  absl::MutexLock lock(&mu_);
  return static_cast<int64_t>(sequence_);
}

void ControlSession::OnFrame(mdf::v1::Frame frame, absl::Time arrival,
                             bool wants_chunk) {
  bool start = false;
  {
    absl::MutexLock lock(&mu_);
    if (ended_) return;
    inbox_.push_back({std::move(frame), arrival, wants_chunk, sampling_});
    last_frame_ = arrival;
    ++frames_received_;
    if (!busy_) busy_ = start = true;
  }
  if (start) {
    core_->Post([self = shared_from_this()] { self->Process(); });
  }
}

absl::Status ControlSession::UpdateSampling(
    const mdf::v1::SamplingOptions& options) {
  MDF_ASSIGN_OR_RETURN(ResolvedSampling sampling,
                       ResolveSampling(*served_->model, options, "sampling"));
  absl::MutexLock lock(&mu_);
  sampling_ = sampling;
  return absl::OkStatus();
}

void ControlSession::FinishWhenIdle() {
  {
    absl::MutexLock lock(&mu_);
    half_closed_ = true;
    if (busy_) return;  // Process ends the session when it goes idle.
  }
  EndIfDrained();
}

void ControlSession::EndIfDrained() {
  {
    absl::MutexLock lock(&mu_);
    if (ended_ || !half_closed_ || busy_ || !inbox_.empty()) return;
  }
  // A busy monitor calls back here once its last scores are out.
  if (monitor_ != nullptr && !monitor_->idle()) return;
  End(absl::OkStatus(), "closed");
}

void ControlSession::EmitScores(mdf::v1::FrameScores scores) {
  absl::MutexLock sink(&sink_mu_);
  if (closed()) return;
  sink_->OnScores(std::move(scores));
}

void ControlSession::Close(const std::string& reason) {
  {
    absl::MutexLock lock(&mu_);
    if (ended_) return;
    ended_ = true;
    closed_ = true;
  }
  if (core_->metrics() != nullptr) {
    core_->metrics()->AddSessions(-1);
    core_->metrics()->CountSessionEnd(reason);
  }
  spdlog::info("session {} ended ({})", id_, reason);
}

void ControlSession::End(absl::Status status, const std::string& reason) {
  // The sink may drop the last external reference while OnEnd runs.
  const std::shared_ptr<ControlSession> keep = shared_from_this();
  {
    absl::MutexLock lock(&mu_);
    if (ended_) return;
    ended_ = true;
    closed_ = true;
  }
  if (core_->metrics() != nullptr) {
    core_->metrics()->AddSessions(-1);
    core_->metrics()->CountSessionEnd(reason);
  }
  spdlog::info("session {} ended ({}): {}", id_, reason, status.ToString());
  absl::MutexLock sink(&sink_mu_);
  sink_->OnEnd(std::move(status));
}

bool ControlSession::ReapIfIdle(absl::Time now) {
  {
    absl::MutexLock lock(&mu_);
    if (ended_ || busy_ || now - last_frame_ < idle_timeout_) return false;
  }
  End(absl::DeadlineExceededError(
          absl::StrCat("session ", id_, " reaped: no frame for more than ",
                       absl::FormatDuration(idle_timeout_))),
      "idle");
  return true;
}

void ControlSession::Process() {
  std::vector<Pending> batch;
  uint64_t first_index = 0;  // Session-wide index of batch[0], for errors.
  {
    absl::MutexLock lock(&mu_);
    first_index = frames_received_ - inbox_.size();
    if (ended_ || inbox_.empty()) {
      busy_ = false;
      if (!half_closed_ || ended_) return;
    } else {
      batch.swap(inbox_);
    }
  }
  if (batch.empty()) {  // Idle after the robot closed its side.
    EndIfDrained();
    return;
  }
  // Frames enter the history in order, each encoded once, here; only the
  // newest is sampled for. Frames that the newer ones in this batch push out
  // of the history window before any sample sees them are not encoded at all
  // (at 64 robots x 10 Hz that is most of the point-cloud encoder's work).
  const Model& model = *served_->model;
  std::vector<EncodedFrame> encoded;
  // A monitored session scores every frame, so it encodes every frame.
  const size_t first_kept =
      monitor_ == nullptr && batch.size() > static_cast<size_t>(window_.history)
          ? batch.size() - static_cast<size_t>(window_.history)
          : 0;
  encoded.reserve(batch.size() - first_kept);
  for (size_t i = first_kept; i < batch.size(); ++i) {
    absl::StatusOr<EncodedFrame> f =
        EncodeFrame(model, batch[i].frame,
                    absl::StrCat("frame[", first_index + i, "]"), rules_);
    if (!f.ok()) {
      End(f.status(), "invalid_frame");
      return;
    }
    encoded.push_back(std::move(*f));
  }
  // A chunk request is answered with the newest observation the session
  // has when it samples: history-only frames that arrived after the request
  // (a robot keeps sending its frames while it waits) join the window and
  // tag the chunk, rather than cancelling the request. Requests answered by
  // that one chunk beyond the first are superseded.
  uint64_t requests = 0;
  absl::Time arrival;  // Of the newest request: server_latency_seconds.
  for (const auto& pending : batch) {
    if (!pending.wants_chunk) continue;
    ++requests;
    arrival = pending.arrival;
  }
  const uint64_t skipped = requests > 0 ? requests - 1 : 0;
  std::vector<EncodedFrame> window;
  std::vector<std::vector<EncodedFrame>> scored;  // Window ending at each.
  {
    absl::MutexLock lock(&mu_);
    for (EncodedFrame& f : encoded) {
      history_.push_back(std::move(f));
      if (static_cast<int>(history_.size()) > window_.history) {
        history_.pop_front();
      }
      if (monitor_ != nullptr)
        scored.emplace_back(history_.begin(), history_.end());
    }
    window.assign(history_.begin(), history_.end());
  }
  for (size_t i = 0; i < scored.size(); ++i) {
    const size_t b = first_kept + i;  // == i: monitored sessions keep all.
    monitor_->Enqueue(std::move(scored[i]), first_index + b, batch[b].arrival);
  }
  if (requests == 0) {
    // History frames only: nothing to sample.
    Process();  // Goes idle (or ends after CloseSend) unless more arrived.
    return;
  }
  PolicyWindow w = window_;
  w.history = static_cast<int>(window.size());  // Fewer until it fills.
  ResolvedSampling sampling = batch.back().sampling;
  sampling.seed += first_index + batch.size();  // A fresh draw per chunk.
  absl::StatusOr<SampleSpec> spec = BuildPolicySpec(model, window, w, sampling);
  absl::StatusOr<std::unique_ptr<DdimSampleJob>> job =
      spec.ok() ? DdimSampleJob::Create(model, std::move(*spec))
                : absl::StatusOr<std::unique_ptr<DdimSampleJob>>(spec.status());
  if (!job.ok()) {
    End(job.status(), "invalid_frame");
    return;
  }
  std::shared_ptr<DdimSampleJob> shared = std::move(*job);
  EngineWork work;
  work.served = served_;
  work.build = [shared](const std::shared_ptr<const ServedModel>&)
      -> absl::StatusOr<std::shared_ptr<EngineJob>> { return shared; };
  work.build_inline = true;  // Built above, on this pool thread.
  work.is_cancelled = [self = weak_from_this()] {
    std::shared_ptr<ControlSession> s = self.lock();
    return s == nullptr || s->closed();
  };
  // Building and sending the chunk happen off the engine thread.
  work.continue_on = ContinueOn::kPool;
  work.then = [self = shared_from_this(), shared,
               newest = std::move(window.back()), arrival,
               skipped](absl::Status status, const JobTiming&) mutable {
    self->OnSampled(std::move(status), std::move(shared), newest, arrival,
                    skipped);
  };
  core_->RunJob(std::move(work));
}

void ControlSession::OnSampled(absl::Status status,
                               std::shared_ptr<DdimSampleJob> job,
                               const EncodedFrame& newest, absl::Time arrival,
                               uint64_t skipped) {
  if (closed()) return;
  if (status.code() == absl::StatusCode::kResourceExhausted) {
    // Overload: drop this frame; the next one retries.
    spdlog::warn("session {}: {}", id_, std::string(status.message()));
    Process();
    return;
  }
  if (status.code() == absl::StatusCode::kUnavailable) {
    // Draining or stopping: the chunk before this one was the last.
    End(std::move(status), "shutdown");
    return;
  }
  if (!status.ok()) {
    End(std::move(status), "error");
    return;
  }
  mdf::v1::ActionChunk chunk;
  absl::Status filled = FillActions(
      *served_->model, static_cast<int>(job->num_timesteps()) - window_.horizon,
      window_.horizon, job->result(), chunk.mutable_actions());
  if (!filled.ok()) {
    End(std::move(filled), "error");
    return;
  }
  {
    absl::MutexLock lock(&mu_);
    if (ended_) return;
    chunk.set_sequence(++sequence_);
  }
  chunk.set_observation_timestamp_ns(newest.timestamp_ns);
  chunk.set_observation_frame_seq(newest.frame_seq);
  *chunk.mutable_model() = served_->spec();
  chunk.set_frames_skipped(skipped);
  const double latency = absl::ToDoubleSeconds(absl::Now() - arrival);
  chunk.set_server_latency_seconds(latency);
  if (core_->metrics() != nullptr) {
    core_->metrics()->CountChunk(latency > control_period_s_);
    if (skipped > 0) core_->metrics()->CountFramesSkipped(skipped);
  }
  {
    absl::MutexLock sink(&sink_mu_);
    if (closed()) return;
    sink_->OnChunk(std::move(chunk));
  }
  Process();  // Next: whatever arrived meanwhile.
}

SessionRegistry::SessionRegistry(ServerMetrics* metrics,
                                 absl::Duration reap_period)
    : metrics_(metrics), reap_period_(reap_period) {
  reaper_ = std::thread([this] { ReapLoop(); });
}

SessionRegistry::~SessionRegistry() {
  {
    absl::MutexLock lock(&mu_);
    stop_ = true;
  }
  reaper_.join();
  CloseAll("shutdown");
}

void SessionRegistry::Add(const std::shared_ptr<ControlSession>& session) {
  absl::MutexLock lock(&mu_);
  sessions_[session->id()] = session;
}

void SessionRegistry::Remove(const std::string& id) {
  absl::MutexLock lock(&mu_);
  sessions_.erase(id);
}

int SessionRegistry::size() const {
  absl::MutexLock lock(&mu_);
  return static_cast<int>(sessions_.size());
}

std::vector<std::shared_ptr<ControlSession>> SessionRegistry::Snapshot() const {
  std::vector<std::shared_ptr<ControlSession>> all;
  absl::MutexLock lock(&mu_);
  for (const auto& [id, weak] : sessions_) {
    if (auto s = weak.lock()) all.push_back(std::move(s));
  }
  return all;
}

void SessionRegistry::CloseAll(const std::string& reason) {
  for (auto& s : Snapshot()) s->Close(reason);
}

void SessionRegistry::EndAll(const absl::Status& status,
                             const std::string& reason) {
  for (auto& s : Snapshot()) s->EndWith(status, reason);
}

void SessionRegistry::ReapLoop() {
  while (true) {
    std::vector<std::shared_ptr<ControlSession>> all;
    {
      absl::MutexLock lock(&mu_);
      if (mu_.AwaitWithTimeout(absl::Condition(&stop_), reap_period_)) return;
      for (auto it = sessions_.begin(); it != sessions_.end();) {
        if (auto s = it->second.lock(); s != nullptr && !s->closed()) {
          all.push_back(std::move(s));
          ++it;
        } else {
          it = sessions_.erase(it);  // Ended or gone: its state is freed.
        }
      }
    }
    const absl::Time now = absl::Now();
    for (auto& s : all) s->ReapIfIdle(now);
  }
}

}  // namespace mdf::serving
