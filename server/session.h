// StreamControl sessions, without gRPC.
//
// A ControlSession keeps one robot's history window: each frame is validated
// and encoded once (point-cloud latents cached in the history), so a chunk
// costs one DDIM sample and no re-encoding. While a sample runs, frames
// queue; when it finishes, the queued frames enter the history and only the
// newest is sampled for (newest observation wins; the others are counted in
// ActionChunk.frames_skipped). Queued frames that newer queued frames push
// out of the history window are dropped unencoded (and unvalidated): no
// sample could ever see them. The session pins the model version it was
// opened on: cached latents belong to that version's encoder.
//
// Monitored sessions (SessionOptions.monitoring) also hand every
// frame that enters the history to a SessionMonitor (server/monitor.h),
// which scores it in the same continuous batch and sends FrameScores; a
// half-closed session ends once both its chunk and its scores are out.
//
// Every chunk and score is one engine job through ServingCore::RunJob, so a
// drain (ServingCore::Drain) waits for the chunk in progress and delivers
// it; a frame that would start another chunk ends the session UNAVAILABLE
// ("server is draining"). An overloaded engine (RESOURCE_EXHAUSTED) drops
// that frame's chunk and keeps the session.
//
// Output goes to a SessionSink. Sink calls are serialized per session (at
// most one at a time) and never made while the session's lock is held; no
// sink call starts after Close() returns... except that one already started
// may still be running, so a sink must tolerate calls after its owner is done
// (server/grpc_service.cc drops them).
//
// Thread-safety: all methods are thread-safe. Encoding and sampling run on
// the ServingCore's pool and engine threads.
#ifndef MDF_SERVER_SESSION_H_
#define MDF_SERVER_SESSION_H_

#include <atomic>
#include <cstdint>
#include <deque>
#include <map>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "mdf/v1/service.pb.h"
#include "server/monitor.h"
#include "server/request_builder.h"
#include "server/serving_core.h"

namespace mdf::serving {

// Longest idle timeout a session may ask for (SessionOptions
// .idle_timeout_seconds): an hour. Longer (or non-finite) is INVALID_ARGUMENT,
// so no session can pin its resources beyond the reaper.
inline constexpr double kMaxSessionIdleTimeoutSeconds = 3600.0;

class SessionSink {
 public:
  virtual ~SessionSink() = default;
  virtual void OnChunk(mdf::v1::ActionChunk chunk) = 0;
  // Monitored sessions: the scores of one frame, in frame order.
  virtual void OnScores(mdf::v1::FrameScores scores) = 0;
  // The session ended (error, idle reap, or the robot closed its side and
  // the last chunk went out). Called at most once, last.
  virtual void OnEnd(absl::Status status) = 0;
};

class ControlSession : public std::enable_shared_from_this<ControlSession> {
 public:
  // Validates `options` against the served model: INVALID_ARGUMENT naming
  // "open.history", "open.horizon", "open.idle_timeout_seconds",
  // "open.absent_modalities[i]",
  // "open.sampling.steps", "open.monitoring.*" (server/monitor.h
  // ResolveMonitoring)...; UNAVAILABLE without a model. `core` must outlive
  // the session's work.
  static absl::StatusOr<std::shared_ptr<ControlSession>> Open(
      ServingCore* core, const mdf::v1::SessionOptions& options, std::string id,
      std::shared_ptr<SessionSink> sink, absl::Duration default_idle_timeout);

  ~ControlSession();

  const std::string& id() const { return id_; }
  // SessionStarted reply (id, ModelInfo of the pinned version, monitoring
  // settings when monitored).
  mdf::v1::SessionStarted started() const;

  // Queues a frame received at `arrival`. Cheap; never blocks on the engine.
  // `wants_chunk` false: the frame only enters the history (no sample for it;
  // ControlRequest.history_frame).
  void OnFrame(mdf::v1::Frame frame, absl::Time arrival = absl::Now(),
               bool wants_chunk = true);
  // ControlRequest.sampling: frames queued after this call are sampled with
  // `options` (resolved against the pinned model like open.sampling). On
  // INVALID_ARGUMENT (naming "sampling.<field>") the session keeps its
  // options; the caller ends the stream.
  absl::Status UpdateSampling(const mdf::v1::SamplingOptions& options);
  // The robot will send no more frames: end with OK once the chunk in
  // progress (if any) has been delivered.
  void FinishWhenIdle();
  // Ends the session now (disconnect, shutdown); stops its engine work at the
  // next step. `reason` labels mdf_sessions_ended_total. Idempotent.
  void Close(const std::string& reason);
  // Ends the session with DEADLINE_EXCEEDED if no frame arrived for longer
  // than its idle timeout and nothing is in progress. Returns whether it did.
  bool ReapIfIdle(absl::Time now);
  // Ends the session with `status` delivered to the sink (drain).
  void EndWith(absl::Status status, const std::string& reason) {
    End(std::move(status), reason);
  }

  bool closed() const { return closed_.load(); }
  int64_t chunks_sent() const;

 private:
  ControlSession(ServingCore* core, std::shared_ptr<const ServedModel> served,
                 std::string id, std::shared_ptr<SessionSink> sink);
  // Encodes queued frames and samples for the newest; runs on the pool.
  void Process();
  void OnSampled(absl::Status status, std::shared_ptr<DdimSampleJob> job,
                 const EncodedFrame& newest, absl::Time arrival,
                 uint64_t skipped);
  // Ends with `status` (sink->OnEnd) unless already closed.
  void End(absl::Status status, const std::string& reason);
  // After the robot half-closed: ends with OK once no frame waits, no chunk
  // is in progress and the monitor (if any) has sent its last scores.
  void EndIfDrained();
  // The monitor's output, serialized with the other sink calls.
  void EmitScores(mdf::v1::FrameScores scores);

  ServingCore* const core_;
  const std::shared_ptr<const ServedModel> served_;
  const std::string id_;
  const std::shared_ptr<SessionSink> sink_;

  // Fixed at Open.
  PolicyWindow window_;
  FrameRules rules_;
  absl::Duration idle_timeout_;
  double control_period_s_ = 0.1;
  std::string robot_id_;

  std::shared_ptr<SessionMonitor> monitor_;  // Null unless monitored.

  std::atomic<bool> closed_{false};
  // Serializes sink calls (never held with mu_ by the same thread first).
  absl::Mutex sink_mu_;
  mutable absl::Mutex mu_;
  struct Pending {
    mdf::v1::Frame frame;
    absl::Time arrival;
    bool wants_chunk = true;
    ResolvedSampling sampling;  // In effect when the frame arrived.
  };
  // Open's options until the robot sends new ones (UpdateSampling).
  ResolvedSampling sampling_ ABSL_GUARDED_BY(mu_);
  std::vector<Pending> inbox_ ABSL_GUARDED_BY(mu_);
  std::deque<EncodedFrame> history_ ABSL_GUARDED_BY(mu_);
  bool busy_ ABSL_GUARDED_BY(mu_) = false;
  bool half_closed_ ABSL_GUARDED_BY(mu_) = false;
  uint64_t sequence_ ABSL_GUARDED_BY(mu_) = 0;
  uint64_t frames_received_ ABSL_GUARDED_BY(mu_) = 0;
  absl::Time last_frame_ ABSL_GUARDED_BY(mu_);
  bool ended_ ABSL_GUARDED_BY(mu_) = false;
};

// Open sessions, and the reaper that ends idle ones.
class SessionRegistry {
 public:
  // Checks for idle sessions every `reap_period`. `metrics` may be null.
  SessionRegistry(ServerMetrics* metrics, absl::Duration reap_period);
  // Closes every session ("shutdown") and stops the reaper.
  ~SessionRegistry();

  void Add(const std::shared_ptr<ControlSession>& session);
  void Remove(const std::string& id);
  int size() const;
  // Closes all sessions without telling their sinks.
  void CloseAll(const std::string& reason);
  // Ends all sessions with `status` sent to their sinks (drain).
  void EndAll(const absl::Status& status, const std::string& reason);

 private:
  void ReapLoop();
  std::vector<std::shared_ptr<ControlSession>> Snapshot() const;

  ServerMetrics* const metrics_;
  const absl::Duration reap_period_;
  mutable absl::Mutex mu_;
  std::map<std::string, std::weak_ptr<ControlSession>> sessions_
      ABSL_GUARDED_BY(mu_);
  bool stop_ ABSL_GUARDED_BY(mu_) = false;
  std::thread reaper_;
};

}  // namespace mdf::serving

#endif  // MDF_SERVER_SESSION_H_
