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
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "mdf/v1/service.pb.h"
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
  // Fails anything still running with UNAVAILABLE and joins the threads.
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

  // Stops accepting calls (UNAVAILABLE) and waits for accepted ones up to
  // `deadline`. Returns whether everything finished.
  bool Drain(absl::Time deadline);
  bool draining() const { return draining_.load(); }

  Scheduler& scheduler() { return *scheduler_; }
  ThreadPool& pool() { return *pool_; }
  ServerMetrics* metrics() const { return metrics_; }

 private:
  template <typename Request, typename Response, typename Build, typename Fill>
  void RunSample(const Request* request, Response* response,
                 CallContext context, DoneCallback done, Build build,
                 Fill fill);

  ModelManager* const manager_;
  ServerMetrics* const metrics_;
  std::atomic<bool> draining_{false};
  // Calls between entry and `done`; Drain waits for zero.
  mutable absl::Mutex calls_mu_;
  int active_calls_ ABSL_GUARDED_BY(calls_mu_) = 0;
  // Destroyed in reverse order: the scheduler's completions post to the pool.
  std::unique_ptr<ThreadPool> pool_;
  std::unique_ptr<Scheduler> scheduler_;
};

}  // namespace mdf::serving

#endif  // MDF_SERVER_SERVING_CORE_H_
