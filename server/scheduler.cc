#include "server/scheduler.h"

#include <algorithm>
#include <utility>

#include "absl/strings/str_cat.h"
#include "common/logging.h"

namespace mdf::serving {

struct Scheduler::Entry {
  std::shared_ptr<const Model> model;
  std::shared_ptr<EngineJob> job;
  JobControl control;
  JobCallback done;
  absl::Time submitted;
  absl::Time first_forward = absl::InfinitePast();
  int forwards = 0;
};

// A contiguous run of one forward pass's windows. The owner builds it,
// posts it to slices_ and keeps it alive until state is kDone; whoever
// claims it (a helper, or the owner taking it back) runs it.
struct Scheduler::Slice {
  enum class State { kPosted, kClaimed, kDone };
  const Model* model = nullptr;
  std::span<const WindowRef> windows;
  std::span<float* const> eps;
  State state = State::kPosted;
  absl::Status status;
};

Scheduler::Scheduler(SchedulerOptions options, ServerMetrics* metrics)
    : options_(options), metrics_(metrics) {
  const int n = std::max(1, options_.num_engine_threads);
  threads_.reserve(n);
  for (int i = 0; i < n; ++i) threads_.emplace_back([this] { EngineLoop(); });
}

Scheduler::~Scheduler() {
  {
    absl::MutexLock lock(&mu_);
    accepting_ = false;
    stopping_ = true;
  }
  for (std::thread& thread : threads_) thread.join();
  // Engine threads fail their own active jobs on the way out; what is still
  // queued never started.
  std::deque<std::unique_ptr<Entry>> left;
  {
    absl::MutexLock lock(&mu_);
    left.swap(queue_);
  }
  for (std::unique_ptr<Entry>& entry : left) {
    Finish(std::move(entry),
           absl::UnavailableError("server is shutting down; retry"));
  }
}

absl::Status Scheduler::Submit(std::shared_ptr<const Model> model,
                               std::shared_ptr<EngineJob> job,
                               JobControl control, JobCallback done) {
  if (model == nullptr || job == nullptr || job->done()) {
    return absl::InvalidArgumentError(
        "Submit needs a model and a job that is not done");
  }
  auto entry = std::make_unique<Entry>();
  entry->model = std::move(model);
  entry->job = std::move(job);
  entry->control = std::move(control);
  entry->done = std::move(done);
  entry->submitted = absl::Now();
  absl::MutexLock lock(&mu_);
  if (!accepting_) {
    return absl::UnavailableError("server is draining; retry elsewhere");
  }
  if (static_cast<int>(queue_.size()) >= options_.max_queue) {
    return absl::ResourceExhaustedError(
        absl::StrCat("server queue is full (", options_.max_queue,
                     " requests waiting, --max_queue); retry later"));
  }
  queue_.push_back(std::move(entry));
  ++in_flight_;
  if (metrics_ != nullptr) {
    metrics_->SetQueueDepth(static_cast<double>(queue_.size()));
    metrics_->AddInflight(1);
  }
  return absl::OkStatus();
}

bool Scheduler::Drain(absl::Time deadline) {
  absl::MutexLock lock(&mu_);
  accepting_ = false;
  return mu_.AwaitWithDeadline(absl::Condition(this, &Scheduler::IsIdle),
                               deadline);
}

int Scheduler::in_flight() const {
  absl::MutexLock lock(&mu_);
  return in_flight_;
}

int64_t Scheduler::forward_passes() const {
  absl::MutexLock lock(&mu_);
  return forward_passes_;
}

int64_t Scheduler::split_forward_passes() const {
  absl::MutexLock lock(&mu_);
  return split_forward_passes_;
}

int64_t Scheduler::helper_slices() const {
  absl::MutexLock lock(&mu_);
  return helper_slices_;
}

bool Scheduler::HasWork() const { return stopping_ || !queue_.empty(); }
bool Scheduler::HasWorkOrSlice() const { return HasWork() || !slices_.empty(); }
bool Scheduler::IsIdle() const { return in_flight_ == 0; }

void Scheduler::Finish(std::unique_ptr<Entry> entry, absl::Status status) {
  JobTiming timing;
  const absl::Time now = absl::Now();
  if (entry->forwards > 0) {
    timing.queue_seconds =
        absl::ToDoubleSeconds(entry->first_forward - entry->submitted);
    timing.compute_seconds = absl::ToDoubleSeconds(now - entry->first_forward);
  } else {
    timing.queue_seconds = absl::ToDoubleSeconds(now - entry->submitted);
  }
  timing.forwards = entry->forwards;
  // The job is released before the count drops, so a drained scheduler holds
  // no job or model references.
  JobCallback done = std::move(entry->done);
  entry.reset();
  // The gauge drops before the response goes out, so a client that has its
  // answer never scrapes its own call as in flight.
  if (metrics_ != nullptr) metrics_->AddInflight(-1);
  std::move(done)(std::move(status), timing);
  absl::MutexLock lock(&mu_);
  --in_flight_;
}

namespace {

int WindowCount(const EngineJob& job) {
  return static_cast<int>(job.PendingWindows().size());
}

}  // namespace

void Scheduler::RunSlice(Slice* slice, ForwardWorkspace* workspace) {
  absl::Status status =
      slice->model->PredictNoise(slice->windows, slice->eps, workspace);
  absl::MutexLock lock(&mu_);
  slice->status = std::move(status);
  slice->state = Slice::State::kDone;
}

absl::Status Scheduler::Forward(const Model& model,
                                std::span<const WindowRef> windows,
                                std::span<float* const> eps,
                                ForwardWorkspace* workspace,
                                std::vector<Slice>* slices) {
  const int n = static_cast<int>(windows.size());
  int parts = 1;
  double flops = 0.0;
  if (options_.split_across_idle_threads && n > 1 && threads_.size() > 1) {
    absl::MutexLock lock(&mu_);
    // Threads already owed a slice by another owner are not free; nor are
    // any while jobs are queued (an idle thread wakes to admit them).
    const int helpers =
        queue_.empty() ? idle_threads_ - static_cast<int>(slices_.size()) : 0;
    if (helpers > 0) {
      for (const WindowRef& w : windows) {
        flops += model.ForwardFlops(w.num_timesteps);
      }
      const int by_cost =
          options_.min_slice_flops > 0.0
              ? static_cast<int>(flops / options_.min_slice_flops)
              : n;
      parts = std::clamp(std::min(helpers + 1, by_cost), 1, n);
    }
  }
  if (parts == 1) return model.PredictNoise(windows, eps, workspace);

  // Contiguous slices of about equal cost: slice p ends at the first window
  // whose cumulative cost reaches (p + 1) / parts of the total, leaving at
  // least one window for each later slice.
  slices->assign(parts, Slice{});
  double cumulative = 0.0;
  int begin = 0;
  for (int p = 0; p < parts; ++p) {
    int end = begin + 1;
    cumulative += model.ForwardFlops(windows[begin].num_timesteps);
    const double goal = flops * (p + 1) / parts;
    while (end < n - (parts - 1 - p) && cumulative < goal) {
      cumulative += model.ForwardFlops(windows[end].num_timesteps);
      ++end;
    }
    if (p == parts - 1) end = n;
    Slice& s = (*slices)[p];
    s.model = &model;
    s.windows = windows.subspan(begin, end - begin);
    s.eps = eps.subspan(begin, end - begin);
    begin = end;
  }
  {
    absl::MutexLock lock(&mu_);
    ++split_forward_passes_;
    for (int p = 1; p < parts; ++p) slices_.push_back(&(*slices)[p]);
  }
  absl::Status status =
      model.PredictNoise((*slices)[0].windows, (*slices)[0].eps, workspace);
  // Take back what no helper claimed, run it here, then wait for the rest.
  std::vector<Slice*> unclaimed;
  int helped = 0;
  {
    absl::MutexLock lock(&mu_);
    for (int p = 1; p < parts; ++p) {
      Slice* s = &(*slices)[p];
      if (s->state == Slice::State::kPosted) {
        std::erase(slices_, s);
        s->state = Slice::State::kClaimed;
        unclaimed.push_back(s);
      } else {
        ++helped;
      }
    }
    helper_slices_ += helped;
  }
  for (Slice* s : unclaimed) RunSlice(s, workspace);
  {
    absl::MutexLock lock(&mu_);
    auto all_done = [slices] {
      return std::all_of(
          slices->begin() + 1, slices->end(),
          [](const Slice& s) { return s.state == Slice::State::kDone; });
    };
    mu_.Await(absl::Condition(&all_done));
  }
  if (metrics_ != nullptr) metrics_->CountSplitForward(helped);
  for (const Slice& s : *slices) {
    if (!s.status.ok()) return s.status;
  }
  return status;
}

void Scheduler::EngineLoop() {
  std::vector<std::unique_ptr<Entry>> active;
  ForwardWorkspace workspace;
  std::vector<float> eps_storage;
  std::vector<WindowRef> windows;
  std::vector<float*> eps;
  std::vector<size_t> eps_offsets;
  std::vector<const float*> job_eps;
  std::vector<Slice> slices;

  while (true) {
    // 1. Admit queued jobs while the batch has room; with no job of our own
    // and none queued, help another thread with a slice of its pass.
    Slice* help = nullptr;
    {
      absl::MutexLock lock(&mu_);
      if (active.empty()) {
        ++idle_threads_;
        mu_.Await(absl::Condition(this, &Scheduler::HasWorkOrSlice));
        --idle_threads_;
        if (stopping_) break;
        if (queue_.empty()) {
          help = slices_.front();
          slices_.pop_front();
          help->state = Slice::State::kClaimed;
        } else if (options_.max_queue_wait > absl::ZeroDuration()) {
          // Idle engine: give a burst a moment to gather into one batch.
          const absl::Time until =
              queue_.front()->submitted + options_.max_queue_wait;
          auto full = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
            int w = 0;
            for (const auto& e : queue_) w += WindowCount(*e->job);
            return stopping_ || w >= options_.max_batch_windows;
          };
          mu_.AwaitWithDeadline(absl::Condition(&full), until);
          if (stopping_) break;
        }
      } else if (stopping_) {
        break;
      }
      int batch_windows = 0;
      for (const auto& e : active) batch_windows += WindowCount(*e->job);
      while (help == nullptr && !queue_.empty()) {
        const int w = WindowCount(*queue_.front()->job);
        if (!active.empty() && batch_windows + w > options_.max_batch_windows) {
          break;
        }
        batch_windows += w;
        active.push_back(std::move(queue_.front()));
        queue_.pop_front();
      }
      if (metrics_ != nullptr && help == nullptr) {
        metrics_->SetQueueDepth(static_cast<double>(queue_.size()));
      }
    }
    if (help != nullptr) {
      RunSlice(help, &workspace);
      continue;
    }

    // 2. Drop expired and cancelled work between steps.
    const absl::Time now = absl::Now();
    for (auto& entry : active) {
      if (entry->control.is_cancelled && entry->control.is_cancelled()) {
        Finish(std::move(entry), absl::CancelledError("request cancelled"));
      } else if (now >= entry->control.deadline) {
        // The message reads `entry`, so it is built before `entry` is moved
        // into Finish (argument order is unspecified: clang moves first).
        absl::Status expired = absl::DeadlineExceededError(absl::StrCat(
            "deadline exceeded after ", entry->forwards, " denoising steps; ",
            entry->job->remaining_steps(), " steps were left"));
        Finish(std::move(entry), std::move(expired));
      }
    }
    std::erase(active, nullptr);
    if (active.empty()) continue;

    // 3. One batched forward per distinct model (two only during a swap).
    std::vector<const Model*> models;
    for (const auto& e : active) {
      if (std::find(models.begin(), models.end(), e->model.get()) ==
          models.end()) {
        models.push_back(e->model.get());
      }
    }
    for (const Model* model : models) {
      const int d = model->config().feature_dim();
      windows.clear();
      eps_offsets.clear();
      size_t total = 0;
      int jobs = 0;
      for (const auto& e : active) {
        if (e == nullptr || e->model.get() != model) continue;
        ++jobs;
        for (const WindowRef& w : e->job->PendingWindows()) {
          windows.push_back(w);
          eps_offsets.push_back(total);
          total += static_cast<size_t>(w.num_timesteps) * d;
        }
      }
      if (eps_storage.size() < total) eps_storage.resize(total);
      eps.resize(windows.size());
      for (size_t i = 0; i < windows.size(); ++i) {
        eps[i] = eps_storage.data() + eps_offsets[i];
      }
      const absl::Time start = absl::Now();
      const absl::Status status =
          Forward(*model, windows, eps, &workspace, &slices);
      const absl::Time end = absl::Now();
      {
        absl::MutexLock lock(&mu_);
        ++forward_passes_;
      }
      if (metrics_ != nullptr) {
        metrics_->ObserveForward(absl::ToDoubleSeconds(end - start),
                                 static_cast<int>(windows.size()), jobs);
      }
      // 4. Hand each job its slice of ε̂, in window order.
      size_t next = 0;
      for (auto& e : active) {
        if (e == nullptr || e->model.get() != model) continue;
        const size_t n = e->job->PendingWindows().size();
        if (!status.ok()) {
          spdlog::error("forward pass failed: {}", status.ToString());
          Finish(std::move(e),
                 absl::InternalError(absl::StrCat("engine forward failed: ",
                                                  status.message())));
          next += n;
          continue;
        }
        if (e->forwards++ == 0) {
          e->first_forward = start;
          if (metrics_ != nullptr) {
            metrics_->ObserveQueueWait(
                absl::ToDoubleSeconds(start - e->submitted));
          }
        }
        job_eps.assign(eps.begin() + next, eps.begin() + next + n);
        next += n;
        e->job->Advance(job_eps);
        if (e->job->done()) Finish(std::move(e), absl::OkStatus());
      }
    }
    std::erase(active, nullptr);
  }

  for (auto& entry : active) {
    Finish(std::move(entry),
           absl::UnavailableError("server is shutting down; retry"));
  }
}

}  // namespace mdf::serving
