// A fixed-size pool of worker threads running queued closures in FIFO order.
//
// The serving core uses it for the CPU work around the engine (validation,
// point-cloud encoding, decoding, response building) so that none of it runs
// on gRPC's threads. Thread-safe. The destructor runs every closure already
// queued, then joins the workers.
#ifndef MDF_SERVER_THREAD_POOL_H_
#define MDF_SERVER_THREAD_POOL_H_

#include <deque>
#include <thread>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/functional/any_invocable.h"
#include "absl/synchronization/mutex.h"

namespace mdf::serving {

class ThreadPool {
 public:
  // REQUIRES: num_threads >= 1.
  explicit ThreadPool(int num_threads);
  ~ThreadPool();

  ThreadPool(const ThreadPool&) = delete;
  ThreadPool& operator=(const ThreadPool&) = delete;

  // Queues `fn` to run on a worker thread.
  void Schedule(absl::AnyInvocable<void() &&> fn);

  int num_threads() const { return static_cast<int>(workers_.size()); }

 private:
  void WorkerLoop();
  bool HasWorkOrStopping() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);

  absl::Mutex mu_;
  std::deque<absl::AnyInvocable<void() &&>> queue_ ABSL_GUARDED_BY(mu_);
  bool stopping_ ABSL_GUARDED_BY(mu_) = false;
  std::vector<std::thread> workers_;
};

}  // namespace mdf::serving

#endif  // MDF_SERVER_THREAD_POOL_H_
