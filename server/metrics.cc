#include "server/metrics.h"

#include <cmath>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"

namespace mdf::serving {

prometheus::Histogram::BucketBoundaries LatencyBuckets() {
  prometheus::Histogram::BucketBoundaries buckets;
  double edge = 0.001;
  for (int i = 0; i <= 10; ++i, edge *= 2) buckets.push_back(edge);
  return buckets;
}

namespace {

// 1e-5 .. 1e3 in half decades: raw anomaly KL spans orders of magnitude.
prometheus::Histogram::BucketBoundaries RawScoreBuckets() {
  prometheus::Histogram::BucketBoundaries buckets;
  for (int i = 0; i <= 16; ++i) buckets.push_back(std::pow(10.0, -5 + 0.5 * i));
  return buckets;
}

prometheus::Histogram::BucketBoundaries ZScoreBuckets() {
  return {-2, -1, 0, 1, 2, 3, 4, 5, 6, 8, 10, 15, 20, 50, 100};
}

prometheus::Histogram::BucketBoundaries PowersOfTwo(int max_exponent) {
  prometheus::Histogram::BucketBoundaries buckets;
  for (int i = 0; i <= max_exponent; ++i) buckets.push_back(1 << i);
  return buckets;
}

}  // namespace

ServerMetrics::ServerMetrics()
    : registry_(std::make_shared<prometheus::Registry>()) {
  request_duration_ =
      &prometheus::BuildHistogram()
           .Name("mdf_request_duration_seconds")
           .Help("Server-side duration of an RPC by method and status code")
           .Register(*registry_);
  queue_wait_ = &prometheus::BuildHistogram()
                     .Name("mdf_queue_wait_seconds")
                     .Help("Time from admission to a request's first forward")
                     .Register(*registry_)
                     .Add({}, LatencyBuckets());
  forward_duration_ = &prometheus::BuildHistogram()
                           .Name("mdf_forward_duration_seconds")
                           .Help("Duration of one batched engine forward pass")
                           .Register(*registry_)
                           .Add({}, LatencyBuckets());
  batch_windows_ = &prometheus::BuildHistogram()
                        .Name("mdf_batch_windows")
                        .Help("Windows per batched forward pass")
                        .Register(*registry_)
                        .Add({}, PowersOfTwo(10));
  batch_jobs_ = &prometheus::BuildHistogram()
                     .Name("mdf_batch_jobs")
                     .Help("Requests sharing one batched forward pass")
                     .Register(*registry_)
                     .Add({}, PowersOfTwo(8));
  split_forwards_ =
      &prometheus::BuildCounter()
           .Name("mdf_split_forwards_total")
           .Help("Forward passes split across idle engine threads")
           .Register(*registry_)
           .Add({});
  helper_slices_ =
      &prometheus::BuildCounter()
           .Name("mdf_helper_slices_total")
           .Help(
               "Slices of split forward passes run by an idle engine thread "
               "for another")
           .Register(*registry_)
           .Add({});
  inflight_ = &prometheus::BuildGauge()
                   .Name("mdf_inflight_requests")
                   .Help("Requests admitted to the engine and not finished")
                   .Register(*registry_)
                   .Add({});
  queue_depth_ = &prometheus::BuildGauge()
                      .Name("mdf_queue_depth")
                      .Help("Requests waiting for their first batch slot")
                      .Register(*registry_)
                      .Add({});
  sessions_ = &prometheus::BuildGauge()
                   .Name("mdf_stream_sessions")
                   .Help("Open StreamControl sessions")
                   .Register(*registry_)
                   .Add({});
  chunks_ = &prometheus::BuildCounter()
                 .Name("mdf_chunks_total")
                 .Help("Action chunks sent on StreamControl sessions")
                 .Register(*registry_)
                 .Add({});
  late_chunks_ =
      &prometheus::BuildCounter()
           .Name("mdf_late_chunks_total")
           .Help(
               "Chunks sent more than one control period after the frame "
               "they answer arrived")
           .Register(*registry_)
           .Add({});
  frames_skipped_ =
      &prometheus::BuildCounter()
           .Name("mdf_frames_skipped_total")
           .Help("Stream frames superseded by a newer one before sampling")
           .Register(*registry_)
           .Add({});
  session_ends_ = &prometheus::BuildCounter()
                       .Name("mdf_sessions_ended_total")
                       .Help("StreamControl sessions ended, by reason")
                       .Register(*registry_);
  model_loads_ = &prometheus::BuildCounter()
                      .Name("mdf_model_load_total")
                      .Help("Model version load attempts by result")
                      .Register(*registry_);
  model_load_failing_ =
      &prometheus::BuildGauge()
           .Name("mdf_model_load_failing")
           .Help(
               "1 while the newest version of a model fails to load (the "
               "reason is in the log and in MdfAdmin.ListModels)")
           .Register(*registry_);
  model_info_ = &prometheus::BuildGauge()
                     .Name("mdf_model_info")
                     .Help("The served model version (value is always 1)")
                     .Register(*registry_);
  engine_kernels_ =
      &prometheus::BuildGauge()
           .Name("mdf_engine_kernels")
           .Help(
               "The engine kernels the served model version runs on, and "
               "their weight precision (value is always 1)")
           .Register(*registry_);
  anomaly_raw_ =
      &prometheus::BuildHistogram()
           .Name("mdf_anomaly_raw_score")
           .Help(
               "Monitored sessions: anomaly KL (nats) of each scored frame, by "
               "modality")
           .Register(*registry_);
  anomaly_z_ =
      &prometheus::BuildHistogram()
           .Name("mdf_anomaly_z_score")
           .Help(
               "Monitored sessions: calibrated anomaly z-score of each scored "
               "frame, by modality")
           .Register(*registry_);
  alerts_ = &prometheus::BuildCounter()
                 .Name("mdf_anomaly_alerts_total")
                 .Help("Monitored sessions: anomaly alerts raised, by modality")
                 .Register(*registry_);
  frames_scored_ = &prometheus::BuildCounter()
                        .Name("mdf_frames_scored_total")
                        .Help("Monitored sessions: frames scored")
                        .Register(*registry_)
                        .Add({});
  frames_unscored_ =
      &prometheus::BuildCounter()
           .Name("mdf_frames_unscored_total")
           .Help(
               "Monitored sessions: frames dropped unscored because the "
               "scorer fell behind")
           .Register(*registry_)
           .Add({});
  scoring_latency_ =
      &prometheus::BuildHistogram()
           .Name("mdf_scoring_latency_seconds")
           .Help("Monitored sessions: frame arrival to its scores being sent")
           .Register(*registry_)
           .Add({}, LatencyBuckets());
  prometheus::BuildGauge()
      .Name("mdf_build_info")
      .Help("Build of the server (value is always 1)")
      .Register(*registry_)
      .Add({{"version", "0.1.0"}})
      .Set(1);
}

void ServerMetrics::ObserveRequest(const std::string& rpc,
                                   absl::StatusCode code, double seconds) {
  prometheus::Histogram* histogram = nullptr;
  {
    absl::MutexLock lock(&mu_);
    auto key = std::make_pair(rpc, static_cast<int>(code));
    auto it = request_cache_.find(key);
    if (it == request_cache_.end()) {
      histogram = &request_duration_->Add(
          {{"rpc", rpc}, {"code", absl::StatusCodeToString(code)}},
          LatencyBuckets());
      request_cache_.emplace(std::move(key), histogram);
    } else {
      histogram = it->second;
    }
  }
  histogram->Observe(seconds);
}

void ServerMetrics::ObserveQueueWait(double seconds) {
  queue_wait_->Observe(seconds);
}

void ServerMetrics::ObserveForward(double seconds, int windows, int jobs) {
  forward_duration_->Observe(seconds);
  batch_windows_->Observe(windows);
  batch_jobs_->Observe(jobs);
}

void ServerMetrics::CountSplitForward(int helper_slices) {
  split_forwards_->Increment();
  helper_slices_->Increment(helper_slices);
}

void ServerMetrics::CountSessionEnd(const std::string& reason) {
  prometheus::Counter* counter = nullptr;
  {
    absl::MutexLock lock(&mu_);
    auto it = session_end_cache_.find(reason);
    if (it == session_end_cache_.end()) {
      counter = &session_ends_->Add({{"reason", reason}});
      session_end_cache_.emplace(reason, counter);
    } else {
      counter = it->second;
    }
  }
  counter->Increment();
}

prometheus::Counter& ServerMetrics::LoadCounter(const std::string& model,
                                                bool success) {
  return model_loads_->Add(
      {{"model", model}, {"result", success ? "success" : "failure"}});
}

void ServerMetrics::CountModelLoad(const std::string& model, bool success) {
  absl::MutexLock lock(&mu_);
  LoadCounter(model, success).Increment();
  model_load_failing_->Add({{"model", model}}).Set(success ? 0 : 1);
}

void ServerMetrics::SetModelLoadFailing(const std::string& model,
                                        bool failing) {
  absl::MutexLock lock(&mu_);
  model_load_failing_->Add({{"model", model}}).Set(failing ? 1 : 0);
}

void ServerMetrics::SetServedModel(const std::string& model, int64_t version,
                                   const std::string& checksum) {
  absl::MutexLock lock(&mu_);
  if (served_info_ != nullptr) model_info_->Remove(served_info_);
  served_info_ = &model_info_->Add({{"model", model},
                                    {"version", absl::StrCat(version)},
                                    {"checksum", checksum}});
  served_info_->Set(1);
}

void ServerMetrics::SetEngineKernels(const std::string& kernels,
                                     const std::string& weight_precision) {
  absl::MutexLock lock(&mu_);
  if (served_kernels_ != nullptr) engine_kernels_->Remove(served_kernels_);
  served_kernels_ = &engine_kernels_->Add(
      {{"kernels", kernels}, {"weight_precision", weight_precision}});
  served_kernels_->Set(1);
}

ServerMetrics::ModalityMetrics& ServerMetrics::Modality(
    const std::string& name) {
  auto it = modality_cache_.find(name);
  if (it != modality_cache_.end()) return it->second;
  ModalityMetrics m;
  m.raw = &anomaly_raw_->Add({{"modality", name}}, RawScoreBuckets());
  m.z = &anomaly_z_->Add({{"modality", name}}, ZScoreBuckets());
  m.alerts = &alerts_->Add({{"modality", name}});
  return modality_cache_.emplace(name, m).first->second;
}

void ServerMetrics::ObserveAnomalyScore(const std::string& modality, double raw,
                                        std::optional<double> z) {
  ModalityMetrics m;
  {
    absl::MutexLock lock(&mu_);
    m = Modality(modality);
  }
  m.raw->Observe(raw);
  if (z.has_value()) m.z->Observe(*z);
}

void ServerMetrics::CountAlert(const std::string& modality) {
  ModalityMetrics m;
  {
    absl::MutexLock lock(&mu_);
    m = Modality(modality);
  }
  m.alerts->Increment();
}

void ServerMetrics::CountScoredFrame(double latency_seconds) {
  frames_scored_->Increment();
  scoring_latency_->Observe(latency_seconds);
}

}  // namespace mdf::serving
