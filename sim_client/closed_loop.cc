#include "sim_client/closed_loop.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <deque>
#include <limits>
#include <map>
#include <thread>
#include <utility>

#include "absl/algorithm/container.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "common/logging.h"
#include "common/status_macros.h"
#include "sim_client/eval_stats.h"
#include "sim_client/expert.h"

namespace mdf::sim {
namespace {

using Clock = std::chrono::steady_clock;

double Seconds(Clock::duration d) {
  return std::chrono::duration<double>(d).count();
}

void PackCloud(const pointcloud::PointMatrix& points,
               mdf::v1::PointCloud* out) {
  out->set_num_points(static_cast<uint32_t>(points.rows()));
  out->set_frame_id("base");
  std::string* bytes = out->mutable_xyz();
  bytes->resize(static_cast<size_t>(points.size()) * sizeof(float));
  // PointMatrix is row-major N×3 float: exactly the wire layout (x86 is LE).
  std::memcpy(bytes->data(), points.data(), bytes->size());
}

// FNV-1a, 64-bit.
void Digest(uint64_t& h, const void* data, size_t size) {
  const auto* p = static_cast<const unsigned char*>(data);
  for (size_t i = 0; i < size; ++i) {
    h ^= p[i];
    h *= 0x100000001b3ull;
  }
}

bool Corrupts(const CloudCorruption& c) {
  return c.translate_m > 0.0 || c.jitter_m > 0.0 || c.dropout > 0.0 ||
         c.episode_offset_m > 0.0;
}

pointcloud::PointMatrix Corrupt(const pointcloud::PointMatrix& in,
                                const CloudCorruption& c,
                                std::mt19937_64& rng) {
  pointcloud::PointMatrix out = in;
  const int n = static_cast<int>(in.rows());
  if (c.dropout > 0.0 && n > 1) {
    std::bernoulli_distribution drop(std::clamp(c.dropout, 0.0, 0.99));
    std::vector<int> kept;
    std::vector<int> dropped;
    for (int i = 0; i < n; ++i) (drop(rng) ? dropped : kept).push_back(i);
    if (kept.empty()) kept.push_back(0);
    std::uniform_int_distribution<size_t> pick(0, kept.size() - 1);
    for (int i : dropped) out.row(i) = in.row(kept[pick(rng)]);
  }
  if (c.jitter_m > 0.0) {
    std::normal_distribution<float> jitter(0.0f,
                                           static_cast<float>(c.jitter_m));
    for (int i = 0; i < n; ++i) {
      for (int k = 0; k < 3; ++k) out(i, k) += jitter(rng);
    }
  }
  if (c.translate_m > 0.0) {
    std::uniform_real_distribution<float> shift(
        -static_cast<float>(c.translate_m), static_cast<float>(c.translate_m));
    const Eigen::RowVector3f offset(shift(rng), shift(rng), shift(rng));
    out.rowwise() += offset;
  }
  if (c.episode_offset_m > 0.0) out.rowwise() += c.episode_offset;
  return out;
}

double Percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const double pos = q * static_cast<double>(v.size() - 1);
  const size_t lo = static_cast<size_t>(std::floor(pos));
  const size_t hi = std::min(lo + 1, v.size() - 1);
  return v[lo] + (pos - static_cast<double>(lo)) * (v[hi] - v[lo]);
}

}  // namespace

void PackRawCloud(const pointcloud::PointMatrix& camera_points,
                  const Eigen::Isometry3d& camera_to_base,
                  const std::string& frame_id, mdf::v1::PointCloud* out) {
  PackCloud(camera_points, out);
  out->set_frame_id(frame_id);
  mdf::v1::RigidTransform* t = out->mutable_camera_to_base();
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) t->add_rotation(camera_to_base.linear()(i, j));
  }
  for (int i = 0; i < 3; ++i) {
    t->add_translation(camera_to_base.translation()[i]);
  }
}

mdf::v1::Frame ToFrame(const Observation& obs, const Vector6d* last_action,
                       int64_t timestamp_ns, uint64_t frame_seq,
                       const CloudCorruption& corruption, std::mt19937_64& rng,
                       bool raw_cloud) {
  mdf::v1::Frame frame;
  frame.set_timestamp_ns(timestamp_ns);
  frame.set_frame_seq(frame_seq);
  if (raw_cloud) {
    if (obs.raw_camera_cloud.rows() > 0) {
      PackRawCloud(obs.raw_camera_cloud, obs.camera_to_base, kSimCameraFrame,
                   frame.mutable_pcd_partial());
    }
  } else if (obs.pcd_partial_valid) {
    const bool corrupt = Corrupts(corruption);
    PackCloud(
        corrupt ? Corrupt(obs.pcd_partial, corruption, rng) : obs.pcd_partial,
        frame.mutable_pcd_partial());
  }
  mdf::v1::Wrench* w = frame.mutable_wrench();
  w->set_fx(static_cast<float>(obs.wrench[0]));
  w->set_fy(static_cast<float>(obs.wrench[1]));
  w->set_fz(static_cast<float>(obs.wrench[2]));
  w->set_tx(static_cast<float>(obs.wrench[3]));
  w->set_ty(static_cast<float>(obs.wrench[4]));
  w->set_tz(static_cast<float>(obs.wrench[5]));
  w->set_frame_id("ft_sensor");
  for (int i = 0; i < obs.proprio.size(); ++i) {
    frame.mutable_proprio()->add_values(static_cast<float>(obs.proprio[i]));
  }
  if (last_action != nullptr) {
    for (int i = 0; i < 6; ++i) {
      frame.mutable_action()->add_values(static_cast<float>((*last_action)[i]));
    }
  }
  frame.set_reward(static_cast<float>(obs.reward));
  return frame;
}

const char* LatencyClockName(LatencyClock clock) {
  switch (clock) {
    case LatencyClock::kMeasured:
      return "measured";
    case LatencyClock::kInjected:
      return "injected";
    case LatencyClock::kPaused:
      break;
  }
  return "paused";
}

absl::StatusOr<LatencyClock> ParseLatencyClock(const std::string& name) {
  for (LatencyClock c : {LatencyClock::kPaused, LatencyClock::kMeasured,
                         LatencyClock::kInjected}) {
    if (name == LatencyClockName(c)) return c;
  }
  return absl::InvalidArgumentError(absl::StrCat(
      "clock must be paused, measured or injected, got '", name, "'"));
}

const char* InjectionKindName(InjectionKind kind) {
  switch (kind) {
    case InjectionKind::kPush:
      return "push";
    case InjectionKind::kDistractor:
      return "distractor";
    case InjectionKind::kNone:
      break;
  }
  return "none";
}

const char* AlertReactionName(AlertReaction reaction) {
  switch (reaction) {
    case AlertReaction::kStop:
      return "stop";
    case AlertReaction::kBackOff:
      return "back_off";
    case AlertReaction::kContinue:
      break;
  }
  return "continue";
}

std::string ExpectedModality(InjectionKind kind) {
  switch (kind) {
    case InjectionKind::kPush:
      return "wrench";
    case InjectionKind::kDistractor:
      return "pcd_partial";
    case InjectionKind::kNone:
      break;
  }
  return "";
}

bool ApplyInjection(const InjectionOptions& injection, uint64_t seed, int step,
                    Cell& cell) {
  if (injection.kind == InjectionKind::kNone) return false;
  // Its own stream: the disturbance does not depend on anything else drawn.
  std::mt19937_64 rng(seed * 0x9E3779B97F4A7C15ull + 0xD15EA5Eull);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  if (injection.kind == InjectionKind::kPush) {
    const double angle = 2 * M_PI * unit(rng);
    if (step == injection.step) {
      cell.world().SetExternalTcpForce(
          injection.force_n *
          Eigen::Vector3d(std::cos(angle), std::sin(angle), 0.0));
      return true;
    }
    if (step == injection.step + std::max(1, injection.duration_steps)) {
      cell.world().SetExternalTcpForce(Eigen::Vector3d::Zero());
      return true;
    }
    return false;
  }
  if (step != injection.step) return false;
  // Between the hole and the camera (which looks from -y, +x): bearing
  // -90°..0° from the hole, 8-11 cm away, standing on the table.
  const double bearing = -M_PI / 2 * unit(rng);
  const double distance = 0.08 + 0.03 * unit(rng);
  const double yaw = M_PI * unit(rng);
  Eigen::Isometry3d pose = Eigen::Isometry3d::Identity();
  const Eigen::Vector3d hole = cell.world().HoleFrame().translation();
  pose.translation() = Eigen::Vector3d(hole.x() + distance * std::cos(bearing),
                                       hole.y() + distance * std::sin(bearing),
                                       injection.distractor_half_extents.z());
  pose.linear() = Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()).matrix();
  cell.world().AddDistractorBox(injection.distractor_half_extents, pose);
  return true;
}

namespace {
// Leaves out what the server must not get: modalities the session declared
// absent (the robot has no such sensor) and modalities the served model does
// not have (e.g. wrench for a model trained without it).
mdf::v1::Frame ForServer(mdf::v1::Frame frame,
                         const std::vector<std::string>& left_out) {
  for (const std::string& m : left_out) {
    if (m == "wrench") frame.clear_wrench();
    if (m == "pcd_partial") frame.clear_pcd_partial();
    if (m == "proprio") frame.clear_proprio();
    if (m == "reward") frame.clear_reward();
  }
  return frame;
}

// Ground-truth progress after one executed step.
void RecordStep(const Cell& cell, const Vector6d& action, bool trace,
                EpisodeResult& result) {
  const PrivilegedState p = cell.privileged();
  result.hole_xy_m = p.hole_frame.translation().head<2>();
  result.final_lateral_error_m = p.lateral_error;
  result.final_depth_m = p.depth;
  result.max_depth_m = std::max(result.max_depth_m, p.depth);
  if (trace) {
    result.trace.push_back(
        {cell.step_count(), p.lateral_error, p.depth, action,
         (p.peg_tip.translation() - p.hole_frame.translation()).head<2>()});
  }
}
}  // namespace

namespace {

// Responses read by the measured clock's reader thread, with their arrival
// time, for the simulation thread to poll between control steps.
// Thread-safety: thread-safe.
class ResponseQueue {
 public:
  struct Entry {
    mdf::v1::ControlResponse response;
    Clock::time_point received;
  };

  void Push(mdf::v1::ControlResponse response) {
    const Clock::time_point now = Clock::now();
    absl::MutexLock lock(&mu_);
    queue_.push_back({std::move(response), now});
  }
  void End() {
    absl::MutexLock lock(&mu_);
    ended_ = true;
  }
  // The next response, waiting for one until `deadline`; nullopt once the
  // deadline passed or the stream ended with nothing queued (see ended()).
  std::optional<Entry> Pop(Clock::time_point deadline) {
    const absl::Time until =
        absl::Now() + absl::FromChrono(deadline - Clock::now());
    absl::MutexLock lock(&mu_);
    mu_.AwaitWithDeadline(absl::Condition(this, &ResponseQueue::Ready), until);
    if (queue_.empty()) return std::nullopt;
    Entry e = std::move(queue_.front());
    queue_.pop_front();
    return e;
  }
  bool ended() const {
    absl::MutexLock lock(&mu_);
    return ended_ && queue_.empty();
  }

 private:
  bool Ready() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    return ended_ || !queue_.empty();
  }

  mutable absl::Mutex mu_;
  std::deque<Entry> queue_ ABSL_GUARDED_BY(mu_);
  bool ended_ ABSL_GUARDED_BY(mu_) = false;
};

}  // namespace

ClosedLoopRunner::ClosedLoopRunner(client::MdfClient* client,
                                   ClosedLoopOptions options,
                                   CellConfig cell_config)
    : client_(client),
      options_(std::move(options)),
      cell_config_(std::move(cell_config)) {}

// The state of one episode: the cell, the stream and what came back.
class ClosedLoopRunner::Episode {
 public:
  Episode(const ClosedLoopOptions& options, const CellConfig& cell_config,
          uint64_t seed, std::unique_ptr<Cell> cell,
          std::unique_ptr<client::ControlStream> stream)
      : options_(options),
        cell_config_(cell_config),
        seed_(seed),
        cell_(std::move(cell)),
        stream_(std::move(stream)),
        rng_(seed ^ 0x9E3779B97F4A7C15ull),
        period_ns_(
            static_cast<int64_t>(std::llround(1e9 / cell_config.policy_hz))),
        monitored_(options.session.has_monitoring()) {
    result_.seed = seed;
    result_.monitored = monitored_;
    result_.injection = options.injection.kind;
    corruption_ = options.corruption;
    if (corruption_.episode_offset_m > 0.0) {
      std::uniform_real_distribution<float> shift(
          -static_cast<float>(corruption_.episode_offset_m),
          static_cast<float>(corruption_.episode_offset_m));
      corruption_.episode_offset << shift(rng_), shift(rng_), shift(rng_);
    }
    result_.model_sha256 = stream_->started().model_info().checksum();
    result_.weight_precision =
        stream_->started().model_info().weight_precision();
    left_out_.assign(options.session.absent_modalities().begin(),
                     options.session.absent_modalities().end());
    for (const char* m : {"wrench", "pcd_partial", "proprio", "reward"}) {
      bool in_model = false;
      for (const auto& info : stream_->started().model_info().modalities()) {
        in_model |= info.name() == m;
      }
      if (!in_model) left_out_.push_back(m);
    }
  }

  ~Episode() { StopReader(); }

  absl::StatusOr<EpisodeResult> Run();

 private:
  // LatencyClock::kPaused: the simulation waits for every chunk.
  absl::Status RunPaused();
  // kMeasured / kInjected: latency is charged to the robot.
  absl::Status RunCharged();
  // A request for a chunk (decision frame) and, once it came, its chunk.
  struct Request {
    uint64_t seq = 0;
    int observation_step = 0;
    Clock::time_point sent;
    bool received = false;
    mdf::v1::ActionChunk chunk;
    int arrival_step = 0;
    double latency_s = 0.0, wall_latency_s = 0.0;
    int steps_held = 0;
  };
  // kMeasured: reads every response on its own thread into queue_.
  void StartReader();
  // Cancels the stream and joins the reader (no-op without one).
  void StopReader();
  // kMeasured: handles the responses queued until `deadline`; the chunk of
  // `pending` arrives at the current step count.
  absl::Status Drain(Clock::time_point deadline,
                     std::optional<Request>& pending);
  // The status of a stream whose write failed (the server's, if it ended it).
  absl::Status Broken();

  // Observes and sends a frame; returns its frame_seq. `decision` frames ask
  // for a chunk; the others keep the server's history window complete.
  absl::StatusOr<uint64_t> SendFrame(bool decision);
  // Reads until the chunk for `seq` (if `chunk` is non-null) and, on a
  // monitored session, the scores of `seq` have arrived.
  absl::Status Await(uint64_t seq, mdf::v1::ActionChunk* chunk);
  void OnScores(const mdf::v1::FrameScores& scores);
  // Executes one action after applying the disturbance due at this step.
  absl::Status Step(const Vector6d& action);
  // Sends the frame after a step that is not a decision and waits for its
  // scores when monitored.
  absl::Status SendIntermediate();
  // Reacts to an alert raised since the last call; true if the policy's
  // current chunk must be abandoned.
  absl::StatusOr<bool> React();
  void Finish();

  const ClosedLoopOptions& options_;
  const CellConfig& cell_config_;
  const uint64_t seed_;
  std::unique_ptr<Cell> cell_;
  std::unique_ptr<client::ControlStream> stream_;
  std::mt19937_64 rng_;
  // options_.corruption with this episode's constant offset drawn.
  CloudCorruption corruption_;
  const int64_t period_ns_;
  const bool monitored_;
  // Modalities not sent: declared absent, or not in the served model.
  std::vector<std::string> left_out_;
  EpisodeResult result_;
  uint64_t frame_seq_ = 0;
  bool have_action_ = false;
  Vector6d last_action_ = Vector6d::Zero();
  std::map<uint64_t, Clock::time_point> sent_;
  uint64_t scored_through_ = 0;  // Highest frame_seq with scores received.
  bool have_scores_ = false;
  bool alert_pending_ = false;
  bool reacting_ = false;
  bool stopped_ = false;
  ResponseQueue queue_;
  std::thread reader_;
  // Contact detection for options_.contact_sampling (tared at frame 1).
  Eigen::Vector3d force_tare_ = Eigen::Vector3d::Zero();
  bool sampling_switched_ = false;
};

namespace {

// The status of a stream whose write failed: the server's, if it ended it.
absl::Status BrokenStreamStatus(client::ControlStream& stream) {
  const absl::Status closed = stream.Close();
  return closed.ok() ? absl::InternalError("stream closed while sending")
                     : closed;
}

}  // namespace

absl::Status ClosedLoopRunner::Episode::Broken() {
  if (reader_.joinable()) {
    // A failed write means the call is over: the reader's Read returns too.
    reader_.join();
  }
  return BrokenStreamStatus(*stream_);
}

void ClosedLoopRunner::Episode::StartReader() {
  reader_ = std::thread([this] {
    for (;;) {
      absl::StatusOr<mdf::v1::ControlResponse> next = stream_->ReadResponse();
      if (!next.ok()) break;
      queue_.Push(*std::move(next));
    }
    queue_.End();
  });
}

void ClosedLoopRunner::Episode::StopReader() {
  if (!reader_.joinable()) return;
  stream_->Cancel();
  reader_.join();
}

absl::Status ClosedLoopRunner::Episode::Drain(Clock::time_point deadline,
                                              std::optional<Request>& pending) {
  for (;;) {
    std::optional<ResponseQueue::Entry> e = queue_.Pop(deadline);
    if (!e.has_value()) {
      if (!queue_.ended()) return absl::OkStatus();  // Deadline.
      reader_.join();
      const absl::Status closed = stream_->Close();
      return closed.ok() ? absl::InternalError("stream ended mid-episode")
                         : closed;
    }
    if (!e->response.has_chunk()) continue;  // Not monitored: no scores.
    ++result_.chunks_received;
    result_.frames_skipped += e->response.chunk().frames_skipped();
    if (!pending.has_value() || pending->received ||
        e->response.chunk().observation_frame_seq() != pending->seq) {
      continue;  // A chunk given up on (rerequest_after_s).
    }
    pending->received = true;
    pending->chunk = std::move(*e->response.mutable_chunk());
    pending->wall_latency_s = pending->latency_s =
        Seconds(e->received - pending->sent);
    // Usable from the next control step boundary: the current step count.
    pending->arrival_step = cell_->step_count();
  }
}

absl::StatusOr<uint64_t> ClosedLoopRunner::Episode::SendFrame(bool decision) {
  MDF_ASSIGN_OR_RETURN(const Observation obs, cell_->Observe());
  if (options_.contact_sampling.has_value() && !sampling_switched_) {
    const Eigen::Vector3d force = obs.wrench.head<3>();
    if (frame_seq_ == 0) {
      force_tare_ = force;
    } else if ((force - force_tare_).norm() > options_.contact_force_n) {
      result_.contact_step = cell_->step_count();
      sampling_switched_ = true;
      // Before this frame, so the chunk for it already uses the new options.
      if (!stream_->UpdateSampling(*options_.contact_sampling)) {
        return Broken();
      }
    }
  }
  const uint64_t seq = ++frame_seq_;
  // Timestamps are simulated time, so observation age is in sim time.
  const mdf::v1::Frame frame =
      ForServer(ToFrame(obs, have_action_ ? &last_action_ : nullptr,
                        static_cast<int64_t>(cell_->step_count()) * period_ns_,
                        seq, corruption_, rng_, options_.raw_clouds),
                left_out_);
  sent_[seq] = Clock::now();
  // Intermediate frames are history-only: the server samples no chunk.
  if (!(decision ? stream_->Send(frame) : stream_->SendHistoryOnly(frame))) {
    return Broken();
  }
  return seq;
}

void ClosedLoopRunner::Episode::OnScores(const mdf::v1::FrameScores& scores) {
  have_scores_ = true;
  scored_through_ = std::max(scored_through_, scores.frame_seq());
  result_.frames_unscored += static_cast<int>(scores.frames_unscored());
  double latency = 0.0;
  if (auto it = sent_.find(scores.frame_seq()); it != sent_.end()) {
    latency = Seconds(Clock::now() - it->second);
  }
  const int step = static_cast<int>(scores.timestamp_ns() / period_ns_);
  if (options_.monitor.record_scores) {
    ScoreRecord r;
    r.step = step;
    r.frame_seq = scores.frame_seq();
    r.window = scores.window_length();
    r.latency_s = latency;
    for (const mdf::v1::ModalityScore& s : scores.scores()) {
      r.modality.push_back(s.modality());
      r.raw.push_back(s.raw());
      r.z.push_back(s.has_z_score() ? s.z_score()
                                    : std::numeric_limits<double>::quiet_NaN());
    }
    result_.scores.push_back(std::move(r));
  }
  for (const mdf::v1::AnomalyAlert& a : scores.alerts()) {
    AlertRecord r;
    r.modality = a.modality();
    r.raised = a.transition() == mdf::v1::ALERT_TRANSITION_RAISED;
    r.step = step;
    r.frame_seq = a.frame_seq();
    r.onset_step = static_cast<int>(a.onset_timestamp_ns() / period_ns_);
    r.z_score = a.z_score();
    r.latency_s = latency;
    r.before_injection =
        result_.injection_step < 0 || step <= result_.injection_step;
    result_.alerts.push_back(r);
    if (r.raised && !reacting_) alert_pending_ = true;
  }
}

absl::Status ClosedLoopRunner::Episode::Await(uint64_t seq,
                                              mdf::v1::ActionChunk* chunk) {
  bool got_chunk = chunk == nullptr;
  const int limit = 4 * options_.max_wait_chunks;
  for (int i = 0; i < limit; ++i) {
    const bool got_scores =
        !monitored_ || (have_scores_ && scored_through_ >= seq);
    if (got_chunk && got_scores) return absl::OkStatus();
    absl::StatusOr<mdf::v1::ControlResponse> next = stream_->ReadResponse();
    if (!next.ok()) break;
    if (next->has_scores()) {
      OnScores(next->scores());
    } else if (next->has_chunk()) {
      ++result_.chunks_received;
      result_.frames_skipped += next->chunk().frames_skipped();
      if (chunk != nullptr && next->chunk().observation_frame_seq() == seq) {
        *chunk = std::move(*next->mutable_chunk());
        got_chunk = true;
      }
    }
  }
  const absl::Status closed = stream_->Close();
  return closed.ok() ? absl::InternalError(absl::StrCat(
                           "stream ended before the ",
                           got_chunk ? "scores" : "chunk", " for frame ", seq))
                     : closed;
}

absl::Status ClosedLoopRunner::Episode::Step(const Vector6d& action) {
  if (ApplyInjection(options_.injection, seed_, cell_->step_count(), *cell_) &&
      result_.injection_step < 0) {
    result_.injection_step = cell_->step_count();
  }
  MDF_RETURN_IF_ERROR(cell_->Step(action));
  last_action_ = cell_->last_action();  // as executed (clipped)
  have_action_ = true;
  RecordStep(*cell_, last_action_, options_.trace, result_);
  return absl::OkStatus();
}

absl::Status ClosedLoopRunner::Episode::SendIntermediate() {
  MDF_ASSIGN_OR_RETURN(const uint64_t seq, SendFrame(/*decision=*/false));
  if (monitored_) MDF_RETURN_IF_ERROR(Await(seq, nullptr));
  return absl::OkStatus();
}

absl::StatusOr<bool> ClosedLoopRunner::Episode::React() {
  if (!alert_pending_) return false;
  alert_pending_ = false;
  switch (options_.monitor.on_alert) {
    case AlertReaction::kContinue:
      return false;
    case AlertReaction::kStop:
      stopped_ = true;
      result_.reaction = "stopped";
      result_.reaction_step = cell_->step_count();
      return true;
    case AlertReaction::kBackOff: {
      const bool first = result_.reaction.empty();
      if (first) {
        result_.reaction = "backed_off";
        result_.reaction_step = cell_->step_count();
      }
      const double z0 = cell_->world().TcpPose().translation().z();
      // Straight up, one max-size step per period; the frames keep the
      // window complete and are scored, but alerts do not re-trigger.
      reacting_ = true;
      Vector6d up = Vector6d::Zero();
      up[2] = cell_config_.max_dpos;
      const int n = options_.monitor.back_off_steps;
      for (int i = 0; i < n && !cell_->done(); ++i) {
        MDF_RETURN_IF_ERROR(Step(up));
        // The last retreat step's frame is the next decision frame.
        if (i + 1 < n && !cell_->done()) {
          MDF_RETURN_IF_ERROR(SendIntermediate());
        }
      }
      reacting_ = false;
      alert_pending_ = false;
      if (first) {
        result_.back_off_rise_m =
            cell_->world().TcpPose().translation().z() - z0;
      }
      return true;
    }
  }
  return false;
}

absl::StatusOr<EpisodeResult> ClosedLoopRunner::Episode::Run() {
  const auto wall_start = Clock::now();
  MDF_RETURN_IF_ERROR(options_.latency.clock == LatencyClock::kPaused
                          ? RunPaused()
                          : RunCharged());
  stream_->Cancel();  // Ends the session now; the server reaps it.
  StopReader();
  result_.success = cell_->success();
  result_.steps = cell_->step_count();
  result_.sim_seconds = cell_->step_count() / cell_config_.policy_hz;
  result_.wall_seconds = Seconds(Clock::now() - wall_start);
  Finish();
  return std::move(result_);
}

absl::Status ClosedLoopRunner::Episode::RunCharged() {
  const LatencyOptions& lo = options_.latency;
  const bool measured = lo.clock == LatencyClock::kMeasured;
  const double period_s = 1.0 / cell_config_.policy_hz;
  const auto period = std::chrono::duration_cast<Clock::duration>(
      std::chrono::duration<double>(period_s));
  const auto rerequest_after = std::chrono::duration_cast<Clock::duration>(
      std::chrono::duration<double>(lo.rerequest_after_s));
  // Its own stream: the latency draws depend on nothing else drawn.
  std::mt19937_64 latency_rng(seed_ * 0xD1B54A32D192ED03ull ^
                              (lo.seed + 0x1A7E5EEDull));
  std::uniform_real_distribution<double> jitter(-lo.jitter_ms, lo.jitter_ms);
  if (measured) StartReader();

  struct Current {
    mdf::v1::ActionChunk chunk;
    int observation_step = 0;
    size_t record = 0;  // index in result_.chunk_records
  };
  std::optional<Current> current;
  std::optional<Request> pending;
  auto install = [&] {
    const int c = cell_->step_count();
    ChunkRecord r;
    r.frame_seq = pending->seq;
    r.observation_step = pending->observation_step;
    r.arrival_step = c;
    r.latency_s = pending->latency_s;
    r.wall_latency_s = pending->wall_latency_s;
    r.actions_skipped =
        std::min(c - pending->observation_step, pending->chunk.actions_size());
    r.steps_held = pending->steps_held;
    result_.chunk_latency_s.push_back(pending->wall_latency_s);
    result_.model_name = pending->chunk.model().name();
    result_.model_version = pending->chunk.model().version();
    result_.chunk_records.push_back(r);
    current = Current{std::move(pending->chunk), pending->observation_step,
                      result_.chunk_records.size() - 1};
    pending.reset();
  };

  Clock::time_point boundary = Clock::now();  // kMeasured: this step's start
  while (!cell_->done()) {
    const int c = cell_->step_count();
    if (measured) MDF_RETURN_IF_ERROR(Drain(Clock::now(), pending));
    if (pending.has_value() && pending->received &&
        pending->arrival_step <= c) {
      install();
    }
    if (measured && pending.has_value() && !pending->received &&
        Clock::now() - pending->sent > rerequest_after) {
      spdlog::warn("no chunk for frame {} after {} s; asking again",
                   pending->seq, lo.rerequest_after_s);
      ++result_.rerequests;
      pending.reset();
    }
    // Ask for a chunk once execute_actions of the current one are due.
    const int due =
        current.has_value()
            ? std::min(options_.execute_actions, current->chunk.actions_size())
            : 0;
    const bool decide =
        !pending.has_value() &&
        (!current.has_value() || c - current->observation_step >= due);
    MDF_ASSIGN_OR_RETURN(const uint64_t seq, SendFrame(decide));
    if (decide) {
      pending = Request{};
      pending->seq = seq;
      pending->observation_step = c;
      pending->sent = sent_[seq];
      if (!measured) {
        // The simulation waits for the call; the chunk counts as arriving
        // the drawn latency after its observation, in simulated time.
        MDF_RETURN_IF_ERROR(Await(seq, &pending->chunk));
        pending->received = true;
        pending->wall_latency_s = Seconds(Clock::now() - pending->sent);
        const double ms = std::max(
            0.0, lo.latency_ms + (lo.jitter_ms > 0 ? jitter(latency_rng) : 0));
        pending->latency_s = 1e-3 * ms;
        // Usable at the first control step boundary at or after arrival.
        pending->arrival_step =
            c +
            static_cast<int>(std::ceil(pending->latency_s / period_s - 1e-9));
        if (pending->arrival_step <= c) install();
      }
    }

    Vector6d action = Vector6d::Zero();  // Hold: target = achieved pose.
    const int index = current.has_value() ? c - current->observation_step : -1;
    if (current.has_value() && index < current->chunk.actions_size()) {
      const auto& values = current->chunk.actions(index).values();
      if (values.size() != 6) {
        return absl::InternalError(absl::StrCat(
            "chunk action has ", values.size(), " values, expected 6"));
      }
      for (int k = 0; k < 6; ++k) action[k] = values[k];
      Digest(result_.action_digest, values.data(), 6 * sizeof(float));
      ++result_.chunk_records[current->record].actions_executed;
    } else {
      ++result_.steps_held;
      if (pending.has_value()) ++pending->steps_held;
    }
    MDF_RETURN_IF_ERROR(Step(action));
    if (measured) {
      // Real time: the next observation is due one period after this one.
      boundary += period;
      if (Clock::now() > boundary) {
        ++result_.realtime_overruns;
        boundary = Clock::now();  // Fell behind; resynchronise.
      }
      MDF_RETURN_IF_ERROR(Drain(boundary, pending));
    }
  }
  return absl::OkStatus();
}

absl::Status ClosedLoopRunner::Episode::RunPaused() {
  while (!cell_->done() && !stopped_) {
    const int observation_step = cell_->step_count();
    const auto sent = Clock::now();
    MDF_ASSIGN_OR_RETURN(const uint64_t decision_seq,
                         SendFrame(/*decision=*/true));
    mdf::v1::ActionChunk chunk;
    // Chunks for earlier (intermediate) frames may still arrive first.
    MDF_RETURN_IF_ERROR(Await(decision_seq, &chunk));
    result_.chunk_latency_s.push_back(Seconds(Clock::now() - sent));
    result_.model_name = chunk.model().name();
    result_.model_version = chunk.model().version();
    ChunkRecord& record = result_.chunk_records.emplace_back();
    record.frame_seq = decision_seq;
    record.observation_step = record.arrival_step = observation_step;
    record.latency_s = record.wall_latency_s = result_.chunk_latency_s.back();
    MDF_ASSIGN_OR_RETURN(bool abandon, React());
    if (abandon) continue;

    const int n = std::min<int>(options_.execute_actions, chunk.actions_size());
    for (int i = 0; i < n && !cell_->done(); ++i) {
      const auto& values = chunk.actions(i).values();
      if (values.size() != 6) {
        return absl::InternalError(absl::StrCat(
            "chunk action has ", values.size(), " values, expected 6"));
      }
      Vector6d action;
      for (int k = 0; k < 6; ++k) action[k] = values[k];
      Digest(result_.action_digest, values.data(), 6 * sizeof(float));
      ++result_.chunk_records.back().actions_executed;
      MDF_RETURN_IF_ERROR(Step(action));
      if (i + 1 < n && !cell_->done()) {
        MDF_RETURN_IF_ERROR(SendIntermediate());
        MDF_ASSIGN_OR_RETURN(abandon, React());
        if (abandon) break;
      }
    }
  }
  return absl::OkStatus();
}

void ClosedLoopRunner::Episode::Finish() {
  const int inj = result_.injection_step;
  double best_z = 0.0;
  for (const AlertRecord& a : result_.alerts) {
    if (!a.raised) continue;
    if (a.before_injection) {
      ++result_.false_alerts;
    } else if (a.step - inj <= options_.monitor.detect_window_steps) {
      if (!result_.detected) {
        result_.detected = true;
        best_z = a.z_score;
        result_.detection_modality = a.modality;
        result_.detection_delay_steps = a.step - inj;
        result_.detection_delay_s =
            result_.detection_delay_steps / cell_config_.policy_hz;
      } else if (a.step - inj == result_.detection_delay_steps &&
                 a.z_score > best_z) {
        best_z = a.z_score;  // Same frame: the most anomalous modality.
        result_.detection_modality = a.modality;
      }
    } else {
      ++result_.late_alerts;
    }
  }
}

absl::StatusOr<EpisodeResult> ClosedLoopRunner::RunEpisode(uint64_t seed) {
  if (options_.execute_actions < 1) {
    return absl::InvalidArgumentError("execute_actions must be >= 1");
  }
  if (options_.contact_sampling.has_value()) {
    if (!(options_.contact_force_n > 0.0)) {
      return absl::InvalidArgumentError("contact_force_n must be > 0");
    }
    // Contact is sensed with the wrist F/T sensor, which this robot lacks.
    if (absl::c_linear_search(options_.session.absent_modalities(), "wrench")) {
      return absl::InvalidArgumentError(
          "contact sampling senses contact with the wrist F/T sensor; the "
          "session declares 'wrench' absent");
    }
  }
  const LatencyOptions& latency = options_.latency;
  if (!(latency.latency_ms >= 0.0) || !(latency.jitter_ms >= 0.0)) {
    return absl::InvalidArgumentError("latency_ms and jitter_ms must be >= 0");
  }
  if (latency.clock != LatencyClock::kInjected &&
      (latency.latency_ms > 0.0 || latency.jitter_ms > 0.0)) {
    return absl::InvalidArgumentError(
        "an injected latency needs the injected clock");
  }
  if (latency.clock != LatencyClock::kPaused &&
      options_.session.has_monitoring()) {
    return absl::InvalidArgumentError(
        "monitored sessions need the paused clock: the runner waits for each "
        "frame's scores");
  }
  if (!(cell_config_.policy_hz > 0.0)) {
    return absl::InvalidArgumentError("policy_hz must be > 0");
  }
  if (options_.raw_clouds && Corrupts(options_.corruption)) {
    return absl::InvalidArgumentError(
        "cloud corruption applies to locally preprocessed clouds; it cannot "
        "be combined with raw_clouds");
  }
  MDF_ASSIGN_OR_RETURN(std::unique_ptr<Cell> cell, Cell::Create(cell_config_));
  MDF_RETURN_IF_ERROR(cell->Reset(seed));
  MDF_ASSIGN_OR_RETURN(std::unique_ptr<client::ControlStream> stream,
                       client_->OpenControlStream(options_.session));
  // The cell's period paces the robot; a model trained at another rate
  // would see its history at the wrong speed.
  if (const double hz = stream->started().model_info().control_rate_hz();
      hz > 0.0 && std::abs(hz - cell_config_.policy_hz) > 1e-6) {
    spdlog::warn("served model was trained at {} Hz, the cell runs at {} Hz",
                 hz, cell_config_.policy_hz);
  }
  Episode episode(options_, cell_config_, seed, std::move(cell),
                  std::move(stream));
  return episode.Run();
}

absl::StatusOr<EpisodeResult> RunExpertEpisode(uint64_t seed,
                                               const CellConfig& cell_config,
                                               bool trace) {
  EpisodeResult result;
  MDF_ASSIGN_OR_RETURN(std::unique_ptr<Cell> cell, Cell::Create(cell_config));
  MDF_RETURN_IF_ERROR(cell->Reset(seed));
  Expert expert;
  expert.Reset(*cell, seed);
  const auto wall_start = Clock::now();
  while (!cell->done()) {
    MDF_ASSIGN_OR_RETURN(const Observation obs, cell->Observe());
    (void)obs;  // The expert reads privileged state; observe as the robot.
    MDF_RETURN_IF_ERROR(cell->Step(expert.Act(*cell)));
    RecordStep(*cell, cell->last_action(), trace, result);
  }
  result.seed = seed;
  result.success = cell->success();
  result.steps = cell->step_count();
  result.sim_seconds = cell->step_count() / cell_config.policy_hz;
  result.wall_seconds = Seconds(Clock::now() - wall_start);
  result.model_name = "expert";
  return result;
}

Summary Summarize(const std::vector<EpisodeResult>& results) {
  Summary s;
  s.episodes = static_cast<int>(results.size());
  std::vector<double> latencies;
  double insertion = 0.0;
  for (const EpisodeResult& r : results) {
    if (r.success) {
      ++s.successes;
      insertion += r.sim_seconds;
    }
    latencies.insert(latencies.end(), r.chunk_latency_s.begin(),
                     r.chunk_latency_s.end());
  }
  if (s.episodes > 0) {
    const Interval ci = WilsonInterval(s.successes, s.episodes);
    s.success_rate = static_cast<double>(s.successes) / s.episodes;
    s.ci95_low = ci.low;
    s.ci95_high = ci.high;
  }
  if (s.successes > 0) s.mean_insertion_s = insertion / s.successes;
  std::vector<double> charged;
  for (const EpisodeResult& r : results) {
    s.steps_held += r.steps_held;
    for (const ChunkRecord& c : r.chunk_records) {
      ++s.chunks;
      s.actions_skipped += c.actions_skipped;
      charged.push_back(c.latency_s);
    }
  }
  s.charged_latency_p50_s = Percentile(charged, 0.5);
  s.charged_latency_max_s = Percentile(charged, 1.0);
  s.latency_p50_s = Percentile(latencies, 0.50);
  s.latency_p99_s = Percentile(latencies, 0.99);
  s.latency_max_s = Percentile(latencies, 1.0);

  std::vector<double> delays, delays_s, score_latencies;
  for (const EpisodeResult& r : results) {
    if (!r.monitored) continue;
    ++s.monitored;
    s.false_alerts += r.false_alerts;
    for (const AlertRecord& a : r.alerts) {
      if (a.raised) ++s.alerts_by_modality[a.modality];
    }
    for (const ScoreRecord& sc : r.scores) {
      score_latencies.push_back(sc.latency_s);
    }
    if (r.injection == InjectionKind::kNone || r.injection_step < 0) continue;
    ++s.injected;
    if (!r.detected) continue;
    ++s.detected;
    ++s.detections_by_modality[r.detection_modality];
    if (r.detection_modality == ExpectedModality(r.injection)) ++s.attributed;
    delays.push_back(r.detection_delay_steps);
    delays_s.push_back(r.detection_delay_s);
  }
  if (s.injected > 0) s.detection_rate = double(s.detected) / s.injected;
  if (s.detected > 0)
    s.attribution_accuracy = double(s.attributed) / s.detected;
  if (s.monitored > 0) {
    s.false_alerts_per_episode = double(s.false_alerts) / s.monitored;
  }
  s.median_delay_steps = Percentile(delays, 0.5);
  s.median_delay_s = Percentile(delays_s, 0.5);
  s.score_latency_p50_s = Percentile(score_latencies, 0.5);
  s.score_latency_p99_s = Percentile(score_latencies, 0.99);
  return s;
}

namespace {

nlohmann::json MonitoringJson(const EpisodeResult& r, bool with_scores) {
  nlohmann::json alerts = nlohmann::json::array();
  for (const AlertRecord& a : r.alerts) {
    alerts.push_back(
        {{"modality", a.modality},
         {"transition", a.raised ? "raised" : "cleared"},
         {"step", a.step},
         {"frame_seq", a.frame_seq},
         {"onset_step", a.onset_step},
         {"z_score", a.z_score},
         {"latency_s", a.latency_s},
         {"before_injection", a.before_injection},
         {"steps_after_injection",
          r.injection_step >= 0 ? nlohmann::json(a.step - r.injection_step)
                                : nlohmann::json(nullptr)}});
  }
  nlohmann::json j = {{"injection", InjectionKindName(r.injection)},
                      {"injection_step", r.injection_step >= 0
                                             ? nlohmann::json(r.injection_step)
                                             : nlohmann::json(nullptr)},
                      {"alerts", alerts},
                      {"detected", r.detected},
                      {"detection_modality", r.detection_modality},
                      {"detection_delay_steps", r.detection_delay_steps},
                      {"detection_delay_s", r.detection_delay_s},
                      {"false_alerts", r.false_alerts},
                      {"late_alerts", r.late_alerts},
                      {"frames_scored", r.scores.size()},
                      {"frames_unscored", r.frames_unscored},
                      {"reaction", r.reaction},
                      {"reaction_step", r.reaction_step},
                      {"back_off_rise_m", r.back_off_rise_m}};
  if (with_scores) {
    nlohmann::json scores = nlohmann::json::array();
    auto finite = [](double v) {
      return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr);
    };
    for (const ScoreRecord& sc : r.scores) {
      nlohmann::json z = nlohmann::json::object(), raw = z;
      for (size_t i = 0; i < sc.modality.size(); ++i) {
        z[sc.modality[i]] = finite(sc.z[i]);
        raw[sc.modality[i]] = finite(sc.raw[i]);
      }
      scores.push_back({{"step", sc.step},
                        {"frame_seq", sc.frame_seq},
                        {"window", sc.window},
                        {"latency_s", sc.latency_s},
                        {"z", z},
                        {"raw", raw}});
    }
    j["scores"] = std::move(scores);
  }
  return j;
}

nlohmann::json BaseReportJson(const ClosedLoopOptions& options,
                              const std::vector<EpisodeResult>& results,
                              const Summary& summary) {
  nlohmann::json episodes = nlohmann::json::array();
  for (const EpisodeResult& r : results) {
    nlohmann::json trace = nlohmann::json::array();
    for (const StepTrace& t : r.trace) {
      trace.push_back({{"step", t.step},
                       {"lateral_error_m", t.lateral_error_m},
                       {"depth_m", t.depth_m},
                       {"tip_minus_hole_xy_m",
                        {t.tip_minus_hole_xy_m.x(), t.tip_minus_hole_xy_m.y()}},
                       {"action", std::vector<double>(t.action.data(),
                                                      t.action.data() + 6)}});
    }
    nlohmann::json records = nlohmann::json::array();
    for (const ChunkRecord& c : r.chunk_records) {
      records.push_back({{"frame_seq", c.frame_seq},
                         {"observation_step", c.observation_step},
                         {"arrival_step", c.arrival_step},
                         {"latency_s", c.latency_s},
                         {"wall_latency_s", c.wall_latency_s},
                         {"actions_skipped", c.actions_skipped},
                         {"actions_executed", c.actions_executed},
                         {"steps_held", c.steps_held}});
    }
    episodes.push_back(
        {{"seed", r.seed},
         {"success", r.success},
         {"steps", r.steps},
         {"sim_seconds", r.sim_seconds},
         {"wall_seconds", r.wall_seconds},
         {"chunks", r.chunks_received},
         {"frames_skipped", r.frames_skipped},
         {"latency_p50_s", Percentile(r.chunk_latency_s, 0.5)},
         {"latency_p99_s", Percentile(r.chunk_latency_s, 0.99)},
         {"chunk_latency_s", r.chunk_latency_s},
         {"chunk_records", records},
         {"steps_held", r.steps_held},
         {"realtime_overruns", r.realtime_overruns},
         {"rerequests", r.rerequests},
         {"model_sha256", r.model_sha256},
         {"hole_xy_m", {r.hole_xy_m.x(), r.hole_xy_m.y()}},
         {"contact_step", r.contact_step},
         {"final_lateral_error_m", r.final_lateral_error_m},
         {"final_depth_m", r.final_depth_m},
         {"max_depth_m", r.max_depth_m},
         {"model", r.model_name},
         {"model_version", r.model_version},
         {"action_digest", absl::StrFormat("%016x", r.action_digest)},
         {"trace", trace}});
    if (r.monitored) {
      episodes.back()["monitoring"] =
          MonitoringJson(r, options.monitor.record_scores);
    }
  }
  const auto& so = options.session;
  std::vector<std::string> absent(so.absent_modalities().begin(),
                                  so.absent_modalities().end());
  nlohmann::json condition_levels = nlohmann::json::object();
  for (const mdf::v1::ConditionLevel& l : so.condition_levels()) {
    condition_levels[l.modality()] = l.level();
  }
  // null: the served model's default (ModelInfo.default_eta).
  const nlohmann::json eta = so.sampling().has_eta()
                                 ? nlohmann::json(so.sampling().eta())
                                 : nlohmann::json(nullptr);
  return {{"options",
           {{"history", so.history()},
            {"horizon", so.horizon()},
            {"mode", mdf::v1::SampleMode_Name(so.mode())},
            {"steps", so.sampling().steps()},
            {"eta", eta},
            {"num_samples", so.sampling().num_samples()},
            // null: no switch at contact.
            {"contact_num_samples",
             options.contact_sampling.has_value()
                 ? nlohmann::json(options.contact_sampling->num_samples())
                 : nlohmann::json(nullptr)},
            {"contact_force_n", options.contact_force_n},
            {"estimate_state", so.estimate_state()},
            {"absent_modalities", absent},
            {"condition_levels", condition_levels},
            {"execute_actions", options.execute_actions},
            {"raw_clouds", options.raw_clouds},
            {"sampling_seed", so.sampling().has_seed()
                                  ? nlohmann::json(so.sampling().seed())
                                  : nlohmann::json(nullptr)},
            {"pcd_translate_m", options.corruption.translate_m},
            {"pcd_jitter_m", options.corruption.jitter_m},
            {"pcd_dropout", options.corruption.dropout},
            {"pcd_episode_offset_m", options.corruption.episode_offset_m},
            {"clock", LatencyClockName(options.latency.clock)},
            {"latency_ms", options.latency.latency_ms},
            {"latency_jitter_ms", options.latency.jitter_ms},
            {"latency_seed", options.latency.seed}}},
          {"summary",
           {{"episodes", summary.episodes},
            {"successes", summary.successes},
            {"success_rate", summary.success_rate},
            {"ci95", {summary.ci95_low, summary.ci95_high}},
            {"mean_insertion_s", summary.mean_insertion_s},
            {"chunk_latency_p50_s", summary.latency_p50_s},
            {"chunk_latency_p99_s", summary.latency_p99_s},
            {"chunk_latency_max_s", summary.latency_max_s},
            {"chunks_used", summary.chunks},
            {"actions_skipped", summary.actions_skipped},
            {"steps_held", summary.steps_held},
            {"charged_latency_p50_s", summary.charged_latency_p50_s},
            {"charged_latency_max_s", summary.charged_latency_max_s}}},
          {"episodes", episodes}};
}

}  // namespace

nlohmann::json ReportJson(const ClosedLoopOptions& options,
                          const std::vector<EpisodeResult>& results,
                          const Summary& summary) {
  nlohmann::json report = BaseReportJson(options, results, summary);
  const auto& so = options.session;
  if (so.has_monitoring()) {
    const mdf::v1::MonitoringOptions& mo = so.monitoring();
    const InjectionOptions& inj = options.injection;
    report["options"]["monitoring"] = {
        {"modalities", std::vector<std::string>(mo.modalities().begin(),
                                                mo.modalities().end())},
        {"alert_threshold", mo.has_alert_threshold()
                                ? nlohmann::json(mo.alert_threshold())
                                : nlohmann::json(nullptr)},
        {"clear_threshold", mo.has_clear_threshold()
                                ? nlohmann::json(mo.clear_threshold())
                                : nlohmann::json(nullptr)},
        {"raise_frames", mo.raise_frames()},
        {"clear_frames", mo.clear_frames()},
        {"on_alert", AlertReactionName(options.monitor.on_alert)},
        {"back_off_steps", options.monitor.back_off_steps},
        {"detect_window_steps", options.monitor.detect_window_steps},
        {"injection", InjectionKindName(inj.kind)},
        {"inject_step", inj.step},
        {"inject_force_n", inj.force_n},
        {"inject_duration_steps", inj.duration_steps},
        {"distractor_half_extents_m",
         {inj.distractor_half_extents.x(), inj.distractor_half_extents.y(),
          inj.distractor_half_extents.z()}},
        {"expected_modality", ExpectedModality(inj.kind)}};
    nlohmann::json by_modality = summary.detections_by_modality;
    nlohmann::json alerts_by = summary.alerts_by_modality;
    report["summary"]["monitoring"] = {
        {"episodes", summary.monitored},
        {"injected", summary.injected},
        {"detected", summary.detected},
        {"detection_rate", summary.detection_rate},
        {"attributed", summary.attributed},
        {"attribution_accuracy", summary.attribution_accuracy},
        {"false_alerts", summary.false_alerts},
        {"false_alerts_per_episode", summary.false_alerts_per_episode},
        {"median_delay_steps", summary.median_delay_steps},
        {"median_delay_s", summary.median_delay_s},
        {"score_latency_p50_s", summary.score_latency_p50_s},
        {"score_latency_p99_s", summary.score_latency_p99_s},
        {"detections_by_modality", by_modality},
        {"alerts_by_modality", alerts_by}};
  }
  return report;
}

}  // namespace mdf::sim
