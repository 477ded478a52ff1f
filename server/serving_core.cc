#include "server/serving_core.h"

#include <utility>

#include "absl/strings/str_cat.h"
#include "common/status_macros.h"
#include "model/anomaly_job.h"
#include "model/sampling_job.h"
#include "server/request_builder.h"

namespace mdf::serving {

ServingCore::ServingCore(ServingCoreOptions options, ModelManager* manager,
                         ServerMetrics* metrics)
    : manager_(manager),
      metrics_(metrics),
      pool_(std::make_unique<ThreadPool>(std::max(1, options.worker_threads))),
      scheduler_(std::make_unique<Scheduler>(options.scheduler, metrics)) {}

ServingCore::~ServingCore() {
  draining_ = true;
  scheduler_.reset();
  pool_.reset();
}

absl::StatusOr<std::shared_ptr<const ServedModel>> ServingCore::Acquire()
    const {
  if (draining_) {
    return absl::UnavailableError("server is draining; retry elsewhere");
  }
  std::shared_ptr<const ServedModel> served = manager_->current();
  if (served == nullptr) {
    return absl::UnavailableError("no model is loaded yet; retry later");
  }
  return served;
}

absl::Status ServingCore::GetModelInfo(
    const mdf::v1::GetModelInfoRequest& request,
    mdf::v1::ModelInfo* info) const {
  MDF_ASSIGN_OR_RETURN(std::shared_ptr<const ServedModel> served, Acquire());
  MDF_RETURN_IF_ERROR(CheckModelSpec(*served, request.model()));
  *info = served->info;
  return absl::OkStatus();
}

bool ServingCore::Drain(absl::Time deadline) {
  draining_ = true;
  absl::MutexLock lock(&calls_mu_);
  auto idle = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(calls_mu_) {
    return active_calls_ == 0;
  };
  return calls_mu_.AwaitWithDeadline(absl::Condition(&idle), deadline);
}

namespace {

absl::Status CheckAlive(const CallContext& context) {
  if (context.is_cancelled && context.is_cancelled()) {
    return absl::CancelledError("request cancelled");
  }
  if (absl::Now() >= context.deadline) {
    return absl::DeadlineExceededError(
        "deadline exceeded before the engine "
        "started");
  }
  return absl::OkStatus();
}

bool WantsDecode(const mdf::v1::PredictFutureRequest& r) {
  return r.decode_clouds();
}
bool WantsDecode(const mdf::v1::EstimateStateRequest& r) {
  return r.decode_cloud();
}
bool WantsDecode(const mdf::v1::SampleRequest& r) { return r.decode_clouds(); }
template <typename Request>
bool WantsDecode(const Request&) {
  return false;
}

// Whether building the request's job is only validation and normalization
// (no point cloud to encode), so it may run on the gRPC thread that received
// the request: that saves a hop through the worker pool, about 0.1-0.3 ms of
// wake-up on two shared cores (SERVING.md "Benchmarks"). Point-cloud encoding
// is engine work and stays off gRPC's threads; so does ScoreAnomaly, whose job
// draws all of its ε up front.
bool CarriesClouds(
    const google::protobuf::RepeatedPtrField<mdf::v1::Frame>& f) {
  for (const mdf::v1::Frame& frame : f) {
    if (frame.has_pcd_partial() || frame.has_pcd_full()) return true;
  }
  return false;
}
bool BuildsInline(const mdf::v1::SampleActionsRequest& r) {
  return !CarriesClouds(r.history());
}
bool BuildsInline(const mdf::v1::PredictFutureRequest& r) {
  return !CarriesClouds(r.history());
}
bool BuildsInline(const mdf::v1::EstimateStateRequest& r) {
  return !CarriesClouds(r.frames());
}
bool BuildsInline(const mdf::v1::SampleRequest& r) {
  return !CarriesClouds(r.frames());
}
template <typename Request>
bool BuildsInline(const Request&) {
  return false;
}

template <typename Response>
void SetTiming(Response* response, const JobTiming& timing) {
  response->set_queue_seconds(timing.queue_seconds);
  response->set_compute_seconds(timing.compute_seconds);
}

}  // namespace

// The shared path of every engine RPC. `build` turns the request into a job
// (and whatever `fill` needs later); `fill` writes the response.
template <typename Request, typename Response, typename Build, typename Fill>
void ServingCore::RunSample(const Request* request, Response* response,
                            CallContext context, DoneCallback done, Build build,
                            Fill fill) {
  {
    absl::MutexLock lock(&calls_mu_);
    ++active_calls_;
  }
  // Wraps `done` so the call is counted out exactly when it reports.
  auto finish = std::make_shared<DoneCallback>(
      [this, done = std::move(done)](absl::Status status) mutable {
        std::move(done)(std::move(status));
        absl::MutexLock lock(&calls_mu_);
        --active_calls_;
      });
  auto submit = [this, request, response, context = std::move(context),
                 build = std::move(build), fill = std::move(fill),
                 finish]() mutable {
    absl::StatusOr<std::shared_ptr<const ServedModel>> served = Acquire();
    absl::Status status = served.ok() ? CheckAlive(context) : served.status();
    if (!status.ok()) {
      std::move (*finish)(status);
      return;
    }
    auto job = build(**served, *request);
    if (!job.ok()) {
      std::move (*finish)(job.status());
      return;
    }
    std::shared_ptr<typename decltype(job)::value_type::element_type> shared =
        std::move(*job);
    JobControl control;
    control.deadline = context.deadline;
    control.is_cancelled = context.is_cancelled;
    std::shared_ptr<const ServedModel> model = *served;
    status = scheduler_->Submit(
        model->model, shared, std::move(control),
        [this, model, shared, request, response, fill = std::move(fill),
         finish](absl::Status status, const JobTiming& timing) mutable {
          if (!status.ok()) {
            std::move (*finish)(std::move(status));
            return;
          }
          auto respond = [model, shared, request, response,
                          fill = std::move(fill), finish, timing]() mutable {
            absl::Status s = fill(*model, *request, *shared, response);
            if (s.ok()) SetTiming(response, timing);
            std::move (*finish)(std::move(s));
          };
          // Denormalizing a few cells is microseconds: done right here,
          // saving a thread hop. Decoding point clouds is engine work: off
          // the engine thread so the batch keeps moving.
          if (WantsDecode(*request)) {
            pool_->Schedule(std::move(respond));
          } else {
            respond();
          }
        });
    if (!status.ok()) std::move (*finish)(std::move(status));
  };
  if (BuildsInline(*request)) {
    submit();
  } else {
    pool_->Schedule(std::move(submit));
  }
}

namespace {

// A DDIM job together with the spec it was built from (the response needs
// the roles, steps and seed), shared by the scheduler and the response.
class OwnedSampleJob : public EngineJob {
 public:
  OwnedSampleJob(SampleSpec spec, std::unique_ptr<DdimSampleJob> job)
      : spec_(std::move(spec)), job_(std::move(job)) {}
  bool done() const override { return job_->done(); }
  std::span<const WindowRef> PendingWindows() const override {
    return job_->PendingWindows();
  }
  void Advance(std::span<const float* const> eps) override {
    job_->Advance(eps);
  }
  int remaining_steps() const override { return job_->remaining_steps(); }
  const SampleSpec& spec() const { return spec_; }
  std::span<const float> result() const { return job_->result(); }

 private:
  SampleSpec spec_;
  std::unique_ptr<DdimSampleJob> job_;
};

template <typename Request, typename BuildSpec>
auto MakeSampleBuilder(BuildSpec build_spec) {
  return [build_spec](const ServedModel& served, const Request& request)
             -> absl::StatusOr<std::unique_ptr<OwnedSampleJob>> {
    MDF_ASSIGN_OR_RETURN(SampleSpec spec, build_spec(served, request));
    MDF_ASSIGN_OR_RETURN(std::unique_ptr<DdimSampleJob> job,
                         DdimSampleJob::Create(*served.model, spec));
    return std::make_unique<OwnedSampleJob>(std::move(spec), std::move(job));
  };
}

template <typename Request, typename Response, typename FillFn>
auto MakeSampleFiller(FillFn fill_fn) {
  return [fill_fn](const ServedModel& served, const Request& request,
                   const OwnedSampleJob& job, Response* response) {
    return fill_fn(served, request, job.spec(), job.result(), response);
  };
}

}  // namespace

void ServingCore::SampleActions(const mdf::v1::SampleActionsRequest* request,
                                mdf::v1::SampleActionsResponse* response,
                                CallContext context, DoneCallback done) {
  using Req = mdf::v1::SampleActionsRequest;
  using Resp = mdf::v1::SampleActionsResponse;
  RunSample(request, response, std::move(context), std::move(done),
            MakeSampleBuilder<Req>(&BuildSampleActions),
            MakeSampleFiller<Req, Resp>(&FillSampleActionsResponse));
}

void ServingCore::PredictFuture(const mdf::v1::PredictFutureRequest* request,
                                mdf::v1::PredictFutureResponse* response,
                                CallContext context, DoneCallback done) {
  using Req = mdf::v1::PredictFutureRequest;
  using Resp = mdf::v1::PredictFutureResponse;
  RunSample(request, response, std::move(context), std::move(done),
            MakeSampleBuilder<Req>(&BuildPredictFuture),
            MakeSampleFiller<Req, Resp>(&FillPredictFutureResponse));
}

void ServingCore::EstimateState(const mdf::v1::EstimateStateRequest* request,
                                mdf::v1::EstimateStateResponse* response,
                                CallContext context, DoneCallback done) {
  using Req = mdf::v1::EstimateStateRequest;
  using Resp = mdf::v1::EstimateStateResponse;
  RunSample(request, response, std::move(context), std::move(done),
            MakeSampleBuilder<Req>(&BuildEstimateState),
            MakeSampleFiller<Req, Resp>(&FillEstimateStateResponse));
}

void ServingCore::Sample(const mdf::v1::SampleRequest* request,
                         mdf::v1::SampleResponse* response, CallContext context,
                         DoneCallback done) {
  using Req = mdf::v1::SampleRequest;
  using Resp = mdf::v1::SampleResponse;
  RunSample(request, response, std::move(context), std::move(done),
            MakeSampleBuilder<Req>(&BuildSample),
            MakeSampleFiller<Req, Resp>(&FillSampleResponse));
}

void ServingCore::ScoreAnomaly(const mdf::v1::ScoreAnomalyRequest* request,
                               mdf::v1::ScoreAnomalyResponse* response,
                               CallContext context, DoneCallback done) {
  using Req = mdf::v1::ScoreAnomalyRequest;
  using Resp = mdf::v1::ScoreAnomalyResponse;
  auto build =
      [](const ServedModel& served,
         const Req& req) -> absl::StatusOr<std::unique_ptr<AnomalyJob>> {
    MDF_ASSIGN_OR_RETURN(AnomalySpec spec, BuildScoreAnomaly(served, req));
    return AnomalyJob::Create(*served.model, std::move(spec));
  };
  auto fill = [](const ServedModel& served, const Req&, const AnomalyJob& job,
                 Resp* resp) {
    FillScoreAnomalyResponse(served, job.result(), resp);
    return absl::OkStatus();
  };
  RunSample(request, response, std::move(context), std::move(done), build,
            fill);
}

}  // namespace mdf::serving
