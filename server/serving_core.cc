#include "server/serving_core.h"

#include <type_traits>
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
  {
    absl::MutexLock lock(&jobs_mu_);
    draining_ = true;
    stopping_ = true;
    // Stopped jobs end within an engine step; their continuations still need
    // the scheduler and the pool, so both outlive the last of them.
    auto idle = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(jobs_mu_) {
      return jobs_ == 0;
    };
    jobs_mu_.Await(absl::Condition(&idle));
  }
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
  absl::MutexLock lock(&jobs_mu_);
  draining_ = true;
  auto idle = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(jobs_mu_) {
    return jobs_ == 0;
  };
  if (jobs_mu_.AwaitWithDeadline(absl::Condition(&idle), deadline)) {
    return true;
  }
  // What is left is stopped at its next engine step, so the process can stop
  // at its deadline instead of waiting for the longest sample.
  stopping_ = true;
  return false;
}

int ServingCore::jobs_in_flight() const {
  absl::MutexLock lock(&jobs_mu_);
  return jobs_;
}

int ServingCore::max_batch_windows() const {
  return scheduler_->options().max_batch_windows;
}

void ServingCore::Post(absl::AnyInvocable<void() &&> fn) {
  pool_->Schedule(std::move(fn));
}

void ServingCore::Finish(EngineWork& work, absl::Status status,
                         const JobTiming& timing) {
  std::move(work.then)(std::move(status), timing);
  absl::MutexLock lock(&jobs_mu_);
  --jobs_;
}

namespace {

absl::Status ShuttingDown() {
  return absl::UnavailableError("server is shutting down; retry");
}

// Why work must not start on the engine, if it must not.
absl::Status CheckAlive(const EngineWork& work, bool stopping) {
  if (stopping) return ShuttingDown();
  if (work.is_cancelled && work.is_cancelled()) {
    return absl::CancelledError("request cancelled");
  }
  if (absl::Now() >= work.deadline) {
    return absl::DeadlineExceededError(
        "deadline exceeded before the engine started");
  }
  return absl::OkStatus();
}

}  // namespace

void ServingCore::RunJob(EngineWork work) {
  bool admitted = false;
  {
    // Under the lock Drain sets draining_ with: nothing is admitted after
    // Drain saw the count.
    absl::MutexLock lock(&jobs_mu_);
    if (!draining_.load()) {
      ++jobs_;
      admitted = true;
    }
  }
  if (!admitted) {
    std::move(work.then)(
        absl::UnavailableError("server is draining; retry elsewhere"),
        JobTiming{});
    return;
  }
  auto shared = std::make_shared<EngineWork>(std::move(work));
  if (shared->build_inline) {
    BuildAndSubmit(std::move(shared));
  } else {
    pool_->Schedule(
        [this, shared]() mutable { BuildAndSubmit(std::move(shared)); });
  }
}

void ServingCore::BuildAndSubmit(std::shared_ptr<EngineWork> work) {
  auto fail = [this, &work](absl::Status status) {
    Finish(*work, std::move(status), JobTiming{});
  };
  std::shared_ptr<const ServedModel> served = work->served;
  if (served == nullptr) served = manager_->current();
  if (served == nullptr) {
    fail(absl::UnavailableError("no model is loaded yet; retry later"));
    return;
  }
  if (absl::Status alive = CheckAlive(*work, stopping_.load()); !alive.ok()) {
    fail(std::move(alive));
    return;
  }
  absl::StatusOr<std::shared_ptr<EngineJob>> job =
      std::move(work->build)(served);
  if (!job.ok()) {
    fail(job.status());
    return;
  }
  JobControl control;
  control.deadline = work->deadline;
  control.is_cancelled = [this, is_cancelled = work->is_cancelled] {
    return stopping_.load() || (is_cancelled && is_cancelled());
  };
  absl::Status submitted = scheduler_->Submit(
      served->model, *std::move(job), std::move(control),
      [this, work](absl::Status status, const JobTiming& timing) {
        if (status.code() == absl::StatusCode::kCancelled && stopping_) {
          status = ShuttingDown();  // The core stopped it, not the caller.
        }
        if (work->continue_on == ContinueOn::kEngineThread) {
          Finish(*work, std::move(status), timing);
          return;
        }
        pool_->Schedule([this, work, status = std::move(status), timing] {
          Finish(*work, status, timing);
        });
      });
  if (!submitted.ok()) fail(std::move(submitted));
}

namespace {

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
  using Job =
      typename std::invoke_result_t<Build, const ServedModel&,
                                    const Request&>::value_type::element_type;
  // What the response needs of the build: the version and the concrete job.
  struct Built {
    std::shared_ptr<const ServedModel> served;
    std::shared_ptr<Job> job;
  };
  auto built = std::make_shared<Built>();
  EngineWork work;
  work.deadline = context.deadline;
  work.is_cancelled = std::move(context.is_cancelled);
  work.build_inline = BuildsInline(*request);
  // Denormalizing a few cells is microseconds: done right on the engine
  // thread, saving a thread hop. Decoding point clouds is engine work: off
  // the engine thread so the batch keeps moving.
  work.continue_on =
      WantsDecode(*request) ? ContinueOn::kPool : ContinueOn::kEngineThread;
  work.build = [request, built, build = std::move(build)](
                   const std::shared_ptr<const ServedModel>& served) mutable
      -> absl::StatusOr<std::shared_ptr<EngineJob>> {
    MDF_ASSIGN_OR_RETURN(std::unique_ptr<Job> job, build(*served, *request));
    built->served = served;
    built->job = std::move(job);
    return std::shared_ptr<EngineJob>(built->job);
  };
  work.then = [request, response, built, fill = std::move(fill),
               done = std::move(done)](absl::Status status,
                                       const JobTiming& timing) mutable {
    if (status.ok()) {
      status = fill(*built->served, *request, *built->job, response);
      if (status.ok()) SetTiming(response, timing);
    }
    std::move(done)(std::move(status));
  };
  RunJob(std::move(work));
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
