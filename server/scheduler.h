// Continuous-batching scheduler over EngineJobs (DESIGN.md §4).
//
// Requests become EngineJobs (a DDIM sample, an anomaly sweep). Each engine
// thread runs one loop: admit queued jobs while the batch has room, drop jobs
// whose deadline passed or whose caller cancelled, gather the PendingWindows
// of every active job into one Model::PredictNoise call per served model, and
// Advance each job. Jobs join and leave the batch at any step, so requests at
// different denoising steps share a forward pass. With more than one engine
// thread each thread owns its own active set and batch (2 cores here: see
// SERVING.md for when that pays).
//
// Idle threads help busy ones (SchedulerOptions::split_across_idle_threads):
// a thread about to run a forward pass of several windows while other engine
// threads have nothing to do (no job of their own, nothing queued) splits
// the windows into contiguous slices and hands one to each idle thread,
// running the first itself. A lone request's consensus chains (one window
// each) or anomaly windows then use every idle core. Results are
// bit-identical to the unsplit pass: Model::PredictNoise is batch-invariant,
// and every job is still advanced by its own thread, so each chain's RNG
// stream does not depend on the split. A thread with a job of its own is
// never borrowed: under load nothing is split and batching is as without it.
// A slice no idle thread has claimed by the time the owner finishes its own
// is run by the owner, so a helper that was late costs nothing but the
// split's bookkeeping.
//
// Thread-safety: Submit, Drain and the accessors are thread-safe. Each job is
// driven by exactly one engine thread; its completion callback runs on that
// thread after the job's last Advance, so the caller may read the job's
// result from the callback (keep it cheap: it holds up the batch).
#ifndef MDF_SERVER_SCHEDULER_H_
#define MDF_SERVER_SCHEDULER_H_

#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <span>
#include <thread>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/functional/any_invocable.h"
#include "absl/status/status.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "model/engine_job.h"
#include "model/model.h"
#include "server/metrics.h"

namespace mdf::serving {

struct SchedulerOptions {
  // Windows per forward pass. A job is admitted while the batch has room for
  // its pending windows; a job larger than this runs alone.
  int max_batch_windows = 64;
  // When the engine is idle and a job arrives, wait this long for more jobs
  // before the first forward pass (Triton's max_queue_delay). 0 = none.
  absl::Duration max_queue_wait = absl::ZeroDuration();
  // Jobs waiting for admission; Submit rejects beyond this.
  int max_queue = 256;
  // Engine threads, each with its own batch. >= 1.
  int num_engine_threads = 1;
  // Split a forward pass's windows across idle engine threads (header
  // comment). No effect with one engine thread.
  bool split_across_idle_threads = true;
  // Smallest slice worth handing to another thread, in FLOPs
  // (Model::ForwardFlops): waking a thread costs tens of microseconds, so
  // tiny passes stay whole. 0 = split any pass of two or more windows.
  double min_slice_flops = 4e6;
};

// How long a job waited and ran, for responses and metrics.
struct JobTiming {
  double queue_seconds = 0.0;    // Submit to its first forward pass.
  double compute_seconds = 0.0;  // First forward to completion.
  int forwards = 0;              // Forward passes this job took part in.
};

struct JobControl {
  // Checked between steps; past it the job ends with DEADLINE_EXCEEDED.
  absl::Time deadline = absl::InfiniteFuture();
  // Checked between steps; true ends the job with CANCELLED. May be empty.
  // Called on an engine thread until the job completes, never after.
  std::function<bool()> is_cancelled;
};

// Called exactly once per accepted job, on an engine thread: OK when the job
// is done(); DEADLINE_EXCEEDED, CANCELLED, UNAVAILABLE (shutdown) or the
// engine's error otherwise.
using JobCallback = absl::AnyInvocable<void(absl::Status, const JobTiming&) &&>;

class Scheduler {
 public:
  // `metrics` may be null; otherwise it must outlive the scheduler.
  Scheduler(SchedulerOptions options, ServerMetrics* metrics);
  // Fails jobs still queued or running with UNAVAILABLE, joins the threads.
  ~Scheduler();

  Scheduler(const Scheduler&) = delete;
  Scheduler& operator=(const Scheduler&) = delete;

  // Queues `job` to run on `model` (the model the job was created for; it is
  // kept alive until the job completes). On OK, `done` will be called exactly
  // once; on error it is not called: RESOURCE_EXHAUSTED when max_queue jobs
  // are waiting, UNAVAILABLE once draining, INVALID_ARGUMENT for a null or
  // already-done job.
  absl::Status Submit(std::shared_ptr<const Model> model,
                      std::shared_ptr<EngineJob> job, JobControl control,
                      JobCallback done);

  // Stops accepting jobs (Submit → UNAVAILABLE) and waits until every
  // accepted job has completed or `deadline` passes. Returns whether all
  // completed. Jobs left at the deadline are failed by the destructor.
  bool Drain(absl::Time deadline);

  // Jobs accepted and not yet completed (queued + running).
  int in_flight() const;
  // Batched forward passes run so far (all engine threads); a split pass
  // counts once.
  int64_t forward_passes() const;
  // Forward passes split across engine threads, and the slices of them that
  // idle threads ran (the rest their owners ran: no helper came in time).
  int64_t split_forward_passes() const;
  int64_t helper_slices() const;
  const SchedulerOptions& options() const { return options_; }

 private:
  struct Entry;
  struct Slice;
  void EngineLoop();
  // Model::PredictNoise over `windows`, split across idle engine threads when
  // the options allow and some are idle. `slices` is the caller's reused
  // scratch.
  absl::Status Forward(const Model& model, std::span<const WindowRef> windows,
                       std::span<float* const> eps, ForwardWorkspace* workspace,
                       std::vector<Slice>* slices);
  // Runs a slice claimed from slices_ and marks it done.
  void RunSlice(Slice* slice, ForwardWorkspace* workspace);
  bool HasWork() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  bool HasWorkOrSlice() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  bool IsIdle() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void Finish(std::unique_ptr<Entry> entry, absl::Status status);

  const SchedulerOptions options_;
  ServerMetrics* const metrics_;

  mutable absl::Mutex mu_;
  std::deque<std::unique_ptr<Entry>> queue_ ABSL_GUARDED_BY(mu_);
  int in_flight_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t forward_passes_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t split_forward_passes_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t helper_slices_ ABSL_GUARDED_BY(mu_) = 0;
  // Engine threads waiting with no job of their own (helpers available).
  int idle_threads_ ABSL_GUARDED_BY(mu_) = 0;
  // Slices posted by owners and not yet claimed; the owner keeps each alive
  // until it is done.
  std::deque<Slice*> slices_ ABSL_GUARDED_BY(mu_);
  bool accepting_ ABSL_GUARDED_BY(mu_) = true;
  bool stopping_ ABSL_GUARDED_BY(mu_) = false;
  std::vector<std::thread> threads_;
};

}  // namespace mdf::serving

#endif  // MDF_SERVER_SCHEDULER_H_
