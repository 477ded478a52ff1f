// ServingCore: the request lifecycle of every MdfService RPC, without gRPC
// (STYLE.md §1). A call is: pick the served model version, validate and
// encode the request (request_builder.h), create the engine job, submit it to
// the continuous-batching Scheduler, and build the response when it finishes.
// Engine work (point-cloud encoding, denoising, decoding) runs on the core's
// worker pool and engine threads, never on the caller's (gRPC) thread. A
// request without point clouds is validated and submitted on the caller's
// thread (microseconds; it saves a pool hop), so `done` may run there before
// the method returns when such a request is rejected; otherwise every method
// returns at once. `done` runs exactly once.
//
// Every engine job of the server (unary calls, StreamControl chunks, live
// monitor scores) goes through RunJob: the one place that admits work,
// submits it, continues on the worker pool and counts it, so Drain waits for
// all of it and a stop reaches all of it.
//
// Thread-safety: all methods are thread-safe. `request` and `response` must
// stay valid until `done` runs (gRPC keeps them until Finish).
#ifndef MDF_SERVER_SERVING_CORE_H_
#define MDF_SERVER_SERVING_CORE_H_

#include <atomic>
#include <functional>
#include <memory>

#include "absl/base/thread_annotations.h"
#include "absl/functional/any_invocable.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "mdf/v1/service.pb.h"
#include "model/engine_job.h"
#include "server/metrics.h"
#include "server/model_manager.h"
#include "server/scheduler.h"
#include "server/thread_pool.h"

namespace mdf::serving {

// What the RPC layer knows about a call.
struct CallContext {
  // Absolute deadline (the client's, or the server default).
  absl::Time deadline = absl::InfiniteFuture();
  // True once the client cancelled; may be empty. Thread-safe to call until
  // `done` runs.
  std::function<bool()> is_cancelled;
};

using DoneCallback = absl::AnyInvocable<void(absl::Status) &&>;

// Where a job's continuation (EngineWork::then) runs once the engine is done.
enum class ContinueOn {
  // A worker-pool thread: for anything beyond microseconds (decoding clouds,
  // building and sending a chunk, starting the next job).
  kPool,
  // The engine thread that finished the job: saves a thread hop, but holds up
  // the whole batch while it runs, so microseconds only.
  kEngineThread,
};

// The outcome of an engine job: OK once the job is done(); otherwise why not
// (see RunJob). `timing` is zero for work that never reached the engine.
using JobDone = absl::AnyInvocable<void(absl::Status, const JobTiming&) &&>;

// One engine job for ServingCore::RunJob: how to make it, what bounds it and
// what happens after.
struct EngineWork {
  // The version the job runs on: a session's pinned version, or null for the
  // version being served when the job is built (a unary call).
  std::shared_ptr<const ServedModel> served;
  // Makes the job for `served`; an error ends the work with that status.
  // Not called for work refused before it (draining, cancelled, expired).
  absl::AnyInvocable<absl::StatusOr<std::shared_ptr<EngineJob>>(
                         const std::shared_ptr<const ServedModel>& served) &&>
      build;
  // true: `build` runs on the caller's thread (validation only, no point
  // cloud to encode); false: on the worker pool.
  bool build_inline = false;
  // Past it the job ends DEADLINE_EXCEEDED (checked before the build and
  // between engine steps).
  absl::Time deadline = absl::InfiniteFuture();
  // true ends the job CANCELLED (checked like the deadline). May be empty.
  // Called on pool and engine threads until the job completes.
  std::function<bool()> is_cancelled;
  ContinueOn continue_on = ContinueOn::kPool;
  JobDone then;
};

struct ServingCoreOptions {
  SchedulerOptions scheduler;
  // Worker threads for validation, point-cloud encoding and decoding.
  int worker_threads = 2;
};

class ServingCore {
 public:
  // `manager` and `metrics` (nullable) must outlive the core.
  ServingCore(ServingCoreOptions options, ModelManager* manager,
              ServerMetrics* metrics);
  // Stops every admitted job (UNAVAILABLE), waits for their continuations
  // and joins the threads.
  ~ServingCore();

  ServingCore(const ServingCore&) = delete;
  ServingCore& operator=(const ServingCore&) = delete;

  void SampleActions(const mdf::v1::SampleActionsRequest* request,
                     mdf::v1::SampleActionsResponse* response,
                     CallContext context, DoneCallback done);
  void PredictFuture(const mdf::v1::PredictFutureRequest* request,
                     mdf::v1::PredictFutureResponse* response,
                     CallContext context, DoneCallback done);
  void EstimateState(const mdf::v1::EstimateStateRequest* request,
                     mdf::v1::EstimateStateResponse* response,
                     CallContext context, DoneCallback done);
  void Sample(const mdf::v1::SampleRequest* request,
              mdf::v1::SampleResponse* response, CallContext context,
              DoneCallback done);
  void ScoreAnomaly(const mdf::v1::ScoreAnomalyRequest* request,
                    mdf::v1::ScoreAnomalyResponse* response,
                    CallContext context, DoneCallback done);

  // Cheap, synchronous: the served model's description. UNAVAILABLE without
  // a model, NOT_FOUND for another model/version.
  absl::Status GetModelInfo(const mdf::v1::GetModelInfoRequest& request,
                            mdf::v1::ModelInfo* info) const;

  // The served version for a new call: UNAVAILABLE when none is loaded or
  // the core is draining.
  absl::StatusOr<std::shared_ptr<const ServedModel>> Acquire() const;

  // Runs one engine job: admits it (counted until `then` returns), builds it
  // (on the caller's thread or the pool, work.build_inline), submits it to
  // the continuous batch and hands the outcome to `work.then`, which runs
  // exactly once:
  //   - UNAVAILABLE "server is draining": refused at admission, on the
  //     caller's thread before RunJob returns;
  //   - on the building thread: UNAVAILABLE "no model is loaded yet",
  //     CANCELLED or DEADLINE_EXCEEDED before the engine started, the
  //     build's error, or the scheduler's refusal (RESOURCE_EXHAUSTED when
  //     its queue is full);
  //   - per work.continue_on: OK, CANCELLED or DEADLINE_EXCEEDED between
  //     engine steps, or the engine's error;
  //   - UNAVAILABLE "server is shutting down": stopped by Drain's deadline
  //     or the destructor.
  // `then` may call RunJob again (a session's next chunk) but must not wait
  // for the core (Drain, destruction): they wait for it.
  void RunJob(EngineWork work);

  // Runs `fn` on the worker pool: CPU work around the engine that is not an
  // engine job itself (a session's frame encoding, a model load). Not counted
  // by Drain.
  void Post(absl::AnyInvocable<void() &&> fn);

  // Stops admitting work (new calls, sessions and engine jobs get
  // UNAVAILABLE "server is draining") and waits until every admitted job —
  // unary calls, stream chunks, monitor scores, continuations included — has
  // finished, or `deadline` passes; at the deadline the jobs still running
  // are stopped between engine steps (UNAVAILABLE "server is shutting
  // down"). Returns whether everything finished in time.
  bool Drain(absl::Time deadline);
  bool draining() const { return draining_.load(); }

  // Admitted engine jobs not yet finished (their continuations included).
  int jobs_in_flight() const;
  // Windows of one batched forward pass (SchedulerOptions).
  int max_batch_windows() const;
  ServerMetrics* metrics() const { return metrics_; }

 private:
  template <typename Request, typename Response, typename Build, typename Fill>
  void RunSample(const Request* request, Response* response,
                 CallContext context, DoneCallback done, Build build,
                 Fill fill);
  // RunJob after admission: resolve the version, build, submit.
  void BuildAndSubmit(std::shared_ptr<EngineWork> work);
  // Hands the outcome to the work's continuation, then counts it out.
  void Finish(EngineWork& work, absl::Status status, const JobTiming& timing);

  ModelManager* const manager_;
  ServerMetrics* const metrics_;
  std::atomic<bool> draining_{false};
  // Set at Drain's deadline and in the destructor: every admitted job reads
  // it as cancelled at its next check.
  std::atomic<bool> stopping_{false};
  // Admitted jobs; Drain waits for zero.
  mutable absl::Mutex jobs_mu_;
  int jobs_ ABSL_GUARDED_BY(jobs_mu_) = 0;
  // Destroyed in reverse order: the scheduler's completions post to the pool.
  std::unique_ptr<ThreadPool> pool_;
  std::unique_ptr<Scheduler> scheduler_;
};

}  // namespace mdf::serving

#endif  // MDF_SERVER_SERVING_CORE_H_
