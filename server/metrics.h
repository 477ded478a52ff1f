// Prometheus metrics of the serving system (DESIGN.md §4).
//
// One ServerMetrics per server, owning its prometheus::Registry. Every name
// has the `mdf_` prefix and base units (seconds); latency histograms use
// buckets from 1 ms to ~1 s. Label sets are bounded (rpc names, status codes,
// load results); session and robot ids are never labels.
//
// Thread-safety: every method is thread-safe. Metric handles are created once
// (prometheus-cpp's Family::Add is slow) and cached.
#ifndef MDF_SERVER_METRICS_H_
#define MDF_SERVER_METRICS_H_

#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <utility>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/synchronization/mutex.h"
#include "prometheus/counter.h"
#include "prometheus/family.h"
#include "prometheus/gauge.h"
#include "prometheus/histogram.h"
#include "prometheus/registry.h"

namespace mdf::serving {

// Bucket boundaries in seconds: 1 ms · 2^i, i = 0..10 (1 ms .. 1.024 s).
prometheus::Histogram::BucketBoundaries LatencyBuckets();

class ServerMetrics {
 public:
  ServerMetrics();

  ServerMetrics(const ServerMetrics&) = delete;
  ServerMetrics& operator=(const ServerMetrics&) = delete;

  // The registry to expose (prometheus::Exposer::RegisterCollectable).
  std::shared_ptr<prometheus::Registry> registry() const { return registry_; }

  // mdf_request_duration_seconds{rpc,code}: server-side end-to-end duration
  // of one RPC (for streams: of the whole session).
  void ObserveRequest(const std::string& rpc, absl::StatusCode code,
                      double seconds);
  // mdf_queue_wait_seconds: submission to first forward pass.
  void ObserveQueueWait(double seconds);
  // mdf_forward_duration_seconds and mdf_batch_windows: one batched
  // Model::PredictNoise call over `windows` windows from `jobs` jobs.
  void ObserveForward(double seconds, int windows, int jobs);
  // mdf_split_forwards_total and mdf_helper_slices_total: one forward pass
  // split across idle engine threads (server/scheduler.h), of whose slices
  // `helper_slices` ran on a thread other than the pass's own.
  void CountSplitForward(int helper_slices);
  // mdf_inflight_requests: requests admitted and not yet finished.
  void AddInflight(double delta) { inflight_->Increment(delta); }
  // mdf_queue_depth: jobs waiting for their first batch slot.
  void SetQueueDepth(double value) { queue_depth_->Set(value); }
  // mdf_stream_sessions: open StreamControl sessions.
  void AddSessions(double delta) { sessions_->Increment(delta); }
  // mdf_chunks_total / mdf_late_chunks_total / mdf_frames_skipped_total.
  void CountChunk(bool late) {
    chunks_->Increment();
    if (late) late_chunks_->Increment();
  }
  void CountFramesSkipped(uint64_t n) {
    frames_skipped_->Increment(static_cast<double>(n));
  }
  // mdf_sessions_reaped_total{reason="idle"|"disconnect"|"closed"}.
  void CountSessionEnd(const std::string& reason);
  // mdf_model_load_total{model,result="success"|"failure"} and
  // mdf_model_load_failing{model} (1 while the newest version fails to load).
  void CountModelLoad(const std::string& model, bool success);
  // mdf_model_load_failing{model} alone (the failing version was removed).
  void SetModelLoadFailing(const std::string& model, bool failing);
  // mdf_model_info{model,version,checksum} = 1 for the served version only.
  void SetServedModel(const std::string& model, int64_t version,
                      const std::string& checksum);
  // mdf_engine_kernels{kernels,weight_precision} = 1 for the kernels the
  // served version runs on (e.g. kernels="int8-avx512vnni",
  // weight_precision="int8"; model/weight_precision.h).
  void SetEngineKernels(const std::string& kernels,
                        const std::string& weight_precision);

  // Live monitoring. mdf_anomaly_raw_score{modality} (nats, log
  // buckets 1e-5..1e3) and, when calibrated, mdf_anomaly_z_score{modality}
  // (buckets -2..100): one observation per scored frame and modality.
  void ObserveAnomalyScore(const std::string& modality, double raw,
                           std::optional<double> z);
  // mdf_anomaly_alerts_total{modality}: alerts raised.
  void CountAlert(const std::string& modality);
  // mdf_frames_scored_total / mdf_frames_unscored_total (dropped by a
  // scorer that fell behind), and mdf_scoring_latency_seconds (frame arrival
  // to its FrameScores being sent).
  void CountScoredFrame(double latency_seconds);
  void CountUnscoredFrames(uint64_t n) {
    frames_unscored_->Increment(static_cast<double>(n));
  }

 private:
  prometheus::Counter& LoadCounter(const std::string& model, bool success)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);

  std::shared_ptr<prometheus::Registry> registry_;
  prometheus::Family<prometheus::Histogram>* request_duration_;
  prometheus::Histogram* queue_wait_;
  prometheus::Histogram* forward_duration_;
  prometheus::Histogram* batch_windows_;
  prometheus::Histogram* batch_jobs_;
  prometheus::Counter* split_forwards_;
  prometheus::Counter* helper_slices_;
  prometheus::Gauge* inflight_;
  prometheus::Gauge* queue_depth_;
  prometheus::Gauge* sessions_;
  prometheus::Counter* chunks_;
  prometheus::Counter* late_chunks_;
  prometheus::Counter* frames_skipped_;
  prometheus::Family<prometheus::Counter>* session_ends_;
  prometheus::Family<prometheus::Counter>* model_loads_;
  prometheus::Family<prometheus::Gauge>* model_load_failing_;
  prometheus::Family<prometheus::Gauge>* model_info_;
  prometheus::Family<prometheus::Gauge>* engine_kernels_;
  prometheus::Family<prometheus::Histogram>* anomaly_raw_;
  prometheus::Family<prometheus::Histogram>* anomaly_z_;
  prometheus::Family<prometheus::Counter>* alerts_;
  prometheus::Counter* frames_scored_;
  prometheus::Counter* frames_unscored_;
  prometheus::Histogram* scoring_latency_;

  absl::Mutex mu_;
  std::map<std::pair<std::string, int>, prometheus::Histogram*> request_cache_
      ABSL_GUARDED_BY(mu_);
  std::map<std::string, prometheus::Counter*> session_end_cache_
      ABSL_GUARDED_BY(mu_);
  prometheus::Gauge* served_info_ ABSL_GUARDED_BY(mu_) = nullptr;
  prometheus::Gauge* served_kernels_ ABSL_GUARDED_BY(mu_) = nullptr;
  struct ModalityMetrics {
    prometheus::Histogram* raw = nullptr;
    prometheus::Histogram* z = nullptr;
    prometheus::Counter* alerts = nullptr;
  };
  ModalityMetrics& Modality(const std::string& name)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  std::map<std::string, ModalityMetrics> modality_cache_ ABSL_GUARDED_BY(mu_);
};

}  // namespace mdf::serving

#endif  // MDF_SERVER_METRICS_H_
