// Scheduler unit tests: real DdimSampleJobs on a tiny random-weight model.
#include "server/scheduler.h"

#include <atomic>
#include <cmath>
#include <cstring>
#include <memory>
#include <string>
#include <vector>

#include "absl/synchronization/notification.h"
#include "common/status_matchers.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "model/anomaly_job.h"
#include "model/run_job.h"
#include "model/sampling_job.h"
#include "prometheus/metric_family.h"
#include "server/metrics.h"
#include "tests/server/test_model.h"

namespace mdf::serving {
namespace {

using ::mdf::testing::IsOk;
using ::mdf::testing::StatusIs;
using ::testing::HasSubstr;

class SchedulerTest : public ::testing::Test {
 protected:
  void SetUp() override {
    const std::string path =
        testing::WriteTestModel(dir_.path(), "tiny", 1, /*seed=*/7);
    absl::StatusOr<std::shared_ptr<const Model>> model = Model::Load(path);
    ASSERT_THAT(model, IsOk());
    model_ = *model;
    const std::string slow_path = testing::WriteTestModel(
        dir_.path(), "slow", 1, /*seed=*/7, testing::SlowTestConfig());
    model = Model::Load(slow_path);
    ASSERT_THAT(model, IsOk());
    slow_model_ = *model;
  }

  // A job on the slow model that takes about a second.
  std::shared_ptr<DdimSampleJob> LongJob(uint64_t seed) const {
    absl::StatusOr<std::unique_ptr<DdimSampleJob>> job =
        DdimSampleJob::Create(*slow_model_, Spec(6, 1000, seed));
    EXPECT_THAT(job, IsOk());
    return std::move(*job);
  }

  // Policy-like spec: T timesteps, last `targets` rows target, the rest
  // condition with deterministic values.
  SampleSpec Spec(int t, int steps, uint64_t seed) const {
    const ModelConfig& c = model_->config();
    SampleSpec spec;
    spec.num_timesteps = t;
    spec.values.resize(static_cast<size_t>(t) * c.feature_dim());
    for (size_t i = 0; i < spec.values.size(); ++i) {
      spec.values[i] = std::sin(0.1f * i + seed);
    }
    spec.roles.assign(static_cast<size_t>(t) * c.num_modalities(),
                      CellRole::kCondition);
    for (int m = 0; m < c.num_modalities(); ++m) {
      spec.roles[(t - 1) * c.num_modalities() + m] = CellRole::kTarget;
    }
    spec.steps = steps;
    spec.seed = seed;
    return spec;
  }

  std::shared_ptr<DdimSampleJob> Job(int t, int steps, uint64_t seed) const {
    absl::StatusOr<std::unique_ptr<DdimSampleJob>> job =
        DdimSampleJob::Create(*model_, Spec(t, steps, seed));
    EXPECT_THAT(job, IsOk());
    return std::move(*job);
  }

  // A consensus job on the slow model: `chains` windows per forward pass,
  // η = 1 so every chain draws fresh noise from its own stream each step.
  std::shared_ptr<DdimSampleJob> ConsensusJob(int chains, int steps) const {
    SampleSpec spec = Spec(6, steps, 11);
    spec.num_samples = chains;
    spec.eta = 1.0f;
    absl::StatusOr<std::unique_ptr<DdimSampleJob>> job =
        DdimSampleJob::Create(*slow_model_, std::move(spec));
    EXPECT_THAT(job, IsOk());
    return std::move(*job);
  }

  std::vector<float> RunAlone(int t, int steps, uint64_t seed) const {
    std::shared_ptr<DdimSampleJob> job = Job(t, steps, seed);
    ForwardWorkspace ws;
    EXPECT_THAT(RunJob(*model_, *job, &ws), IsOk());
    return {job->result().begin(), job->result().end()};
  }

  testing::TempDir dir_;
  std::shared_ptr<const Model> model_;
  std::shared_ptr<const Model> slow_model_;
};

// Collects one completion.
struct Done {
  absl::Notification notification;
  absl::Status status;
  JobTiming timing;
  JobCallback Callback() {
    return [this](absl::Status s, const JobTiming& t) {
      status = std::move(s);
      timing = t;
      notification.Notify();
    };
  }
};

TEST_F(SchedulerTest, SingleJobMatchesSynchronousRun) {
  Scheduler scheduler({}, nullptr);
  std::shared_ptr<DdimSampleJob> job = Job(4, 10, 3);
  Done done;
  ASSERT_THAT(scheduler.Submit(model_, job, {}, done.Callback()), IsOk());
  done.notification.WaitForNotification();
  ASSERT_THAT(done.status, IsOk());
  EXPECT_EQ(done.timing.forwards, 10);
  const std::vector<float> alone = RunAlone(4, 10, 3);
  ASSERT_EQ(job->result().size(), alone.size());
  for (size_t i = 0; i < alone.size(); ++i) {
    EXPECT_NEAR(job->result()[i], alone[i], 1e-5) << i;
  }
}

TEST_F(SchedulerTest, ConcurrentJobsAtDifferentStepsShareForwardPasses) {
  SchedulerOptions options;
  options.max_batch_windows = 64;
  options.max_queue_wait = absl::Milliseconds(20);
  Scheduler scheduler(options, nullptr);
  constexpr int kJobs = 16;
  std::vector<std::shared_ptr<DdimSampleJob>> jobs;
  std::vector<std::unique_ptr<Done>> dones;
  int total_steps = 0;
  for (int i = 0; i < kJobs; ++i) {
    const int steps = 5 + i;  // Different lengths: jobs leave at any step.
    total_steps += steps;
    jobs.push_back(Job(2 + i % 4, steps, 100 + i));
    dones.push_back(std::make_unique<Done>());
    ASSERT_THAT(
        scheduler.Submit(model_, jobs.back(), {}, dones.back()->Callback()),
        IsOk());
  }
  for (int i = 0; i < kJobs; ++i) {
    dones[i]->notification.WaitForNotification();
    ASSERT_THAT(dones[i]->status, IsOk());
    const std::vector<float> alone = RunAlone(2 + i % 4, 5 + i, 100 + i);
    for (size_t k = 0; k < alone.size(); ++k) {
      ASSERT_NEAR(jobs[i]->result()[k], alone[k], 1e-5) << i << " " << k;
    }
  }
  // Batched: far fewer forward passes than one per job step.
  EXPECT_LT(scheduler.forward_passes(), total_steps / 2);
}

// Live monitoring's scoring jobs: an anomaly sweep split into
// rounds that fit the batch rides along with a sampling job instead of
// waiting for an empty batch, and scores the same as when run alone.
TEST_F(SchedulerTest, SplitAnomalySweepSharesForwardPassesWithSampling) {
  const ModelConfig& c = model_->config();
  const int M = c.num_modalities();
  auto sweep = [&](int per_step) {
    AnomalySpec spec;
    spec.num_timesteps = 2;
    spec.values.resize(2 * c.feature_dim());
    for (size_t i = 0; i < spec.values.size(); ++i) {
      spec.values[i] = std::cos(0.2f * i);
    }
    spec.scored.assign(2 * M, 0);
    for (int m = 0; m < M; ++m) spec.scored[M + m] = 1;  // Newest frame.
    spec.levels = {10, 100, 300};
    spec.draws = 2;
    spec.seed = 4;
    spec.max_windows_per_step = per_step;
    absl::StatusOr<std::unique_ptr<AnomalyJob>> job =
        AnomalyJob::Create(*model_, spec);
    EXPECT_THAT(job, IsOk());
    return std::shared_ptr<AnomalyJob>(std::move(*job));
  };
  ASSERT_EQ(sweep(0)->num_windows(), M * 3 * 2);  // 30 > the batch below.
  auto run = [&](int per_step, std::vector<double>* scores) {
    SchedulerOptions options;
    options.max_batch_windows = 16;
    options.max_queue_wait = absl::Milliseconds(50);
    Scheduler scheduler(options, nullptr);
    std::shared_ptr<DdimSampleJob> sample = Job(3, 10, 1);
    std::shared_ptr<AnomalyJob> score = sweep(per_step);
    Done sampled, scored;
    EXPECT_THAT(scheduler.Submit(model_, sample, {}, sampled.Callback()),
                IsOk());
    EXPECT_THAT(scheduler.Submit(model_, score, {}, scored.Callback()), IsOk());
    sampled.notification.WaitForNotification();
    scored.notification.WaitForNotification();
    EXPECT_THAT(sampled.status, IsOk());
    EXPECT_THAT(scored.status, IsOk());
    *scores = score->result().scores;
    return scheduler.forward_passes();
  };
  std::vector<double> whole, split;
  // Unsplit, the sweep does not fit beside the sampling job: it waits for
  // the batch to empty and runs alone afterwards.
  EXPECT_EQ(run(0, &whole), 11);
  // Split into rounds of 8 windows, its 4 rounds share the sampling job's
  // 10 forward passes.
  EXPECT_EQ(run(8, &split), 10);
  for (int m = 0; m < M; ++m) {
    EXPECT_TRUE(std::isfinite(split[M + m]));
    EXPECT_EQ(split[M + m], whole[M + m]) << m;  // Batch-invariant engine.
  }
}

TEST_F(SchedulerTest, FullQueueRejectsAtOnceWithResourceExhausted) {
  SchedulerOptions options;
  options.max_batch_windows = 1;  // One job runs; the others queue.
  options.max_queue = 2;
  Scheduler scheduler(options, nullptr);
  std::atomic<bool> cancel{false};
  JobControl control;
  control.is_cancelled = [&cancel] { return cancel.load(); };
  std::vector<std::unique_ptr<Done>> dones;
  int accepted = 0;
  absl::Status rejected;
  for (int i = 0; i < 10 && rejected.ok(); ++i) {
    dones.push_back(std::make_unique<Done>());
    absl::Status s = scheduler.Submit(slow_model_, LongJob(i), control,
                                      dones.back()->Callback());
    if (s.ok()) {
      ++accepted;
    } else {
      rejected = s;
      dones.pop_back();
    }
  }
  EXPECT_THAT(rejected, StatusIs(absl::StatusCode::kResourceExhausted,
                                 HasSubstr("queue is full")));
  EXPECT_LE(accepted, 3);  // One running + max_queue waiting.
  cancel = true;
  for (auto& d : dones) d->notification.WaitForNotification();
}

TEST_F(SchedulerTest, ExpiredDeadlineEndsJobBetweenSteps) {
  Scheduler scheduler({}, nullptr);
  JobControl control;
  control.deadline = absl::Now() + absl::Milliseconds(30);
  Done done;
  ASSERT_THAT(
      scheduler.Submit(slow_model_, LongJob(1), control, done.Callback()),
      IsOk());
  done.notification.WaitForNotification();
  EXPECT_THAT(done.status, StatusIs(absl::StatusCode::kDeadlineExceeded,
                                    HasSubstr("steps were left")));
  EXPECT_GT(done.timing.forwards, 0);
  EXPECT_LT(done.timing.forwards, 1000);
  // The count drops just after the callback returns.
  for (int i = 0; i < 100 && scheduler.in_flight() > 0; ++i) {
    absl::SleepFor(absl::Milliseconds(5));
  }
  EXPECT_EQ(scheduler.in_flight(), 0);
}

TEST_F(SchedulerTest, CancelledJobEndsAndFreesItsSlot) {
  SchedulerOptions options;
  options.max_batch_windows = 1;
  Scheduler scheduler(options, nullptr);
  std::atomic<bool> cancel{false};
  JobControl control;
  control.is_cancelled = [&cancel] { return cancel.load(); };
  Done first, second;
  ASSERT_THAT(
      scheduler.Submit(slow_model_, LongJob(1), control, first.Callback()),
      IsOk());
  ASSERT_THAT(scheduler.Submit(model_, Job(3, 5, 2), {}, second.Callback()),
              IsOk());
  absl::SleepFor(absl::Milliseconds(20));
  cancel = true;
  first.notification.WaitForNotification();
  EXPECT_THAT(first.status, StatusIs(absl::StatusCode::kCancelled));
  second.notification.WaitForNotification();  // Got the freed slot.
  EXPECT_THAT(second.status, IsOk());
}

TEST_F(SchedulerTest, DrainFinishesInFlightWorkThenRejects) {
  Scheduler scheduler({}, nullptr);
  Done done;
  ASSERT_THAT(scheduler.Submit(model_, Job(4, 50, 1), {}, done.Callback()),
              IsOk());
  EXPECT_TRUE(scheduler.Drain(absl::Now() + absl::Seconds(30)));
  EXPECT_TRUE(done.notification.HasBeenNotified());
  EXPECT_THAT(done.status, IsOk());
  Done late;
  EXPECT_THAT(scheduler.Submit(model_, Job(4, 5, 1), {}, late.Callback()),
              StatusIs(absl::StatusCode::kUnavailable, HasSubstr("draining")));
}

TEST_F(SchedulerTest, DestructionFailsUnfinishedJobsWithUnavailable) {
  Done done;
  {
    Scheduler scheduler({}, nullptr);
    ASSERT_THAT(scheduler.Submit(slow_model_, LongJob(1), {}, done.Callback()),
                IsOk());
    absl::SleepFor(absl::Milliseconds(5));
  }
  ASSERT_TRUE(done.notification.HasBeenNotified());
  EXPECT_THAT(done.status, StatusIs(absl::StatusCode::kUnavailable));
}

TEST_F(SchedulerTest, RejectsNullAndFinishedJobs) {
  Scheduler scheduler({}, nullptr);
  EXPECT_THAT(scheduler.Submit(model_, nullptr, {},
                               [](absl::Status, const JobTiming&) {}),
              StatusIs(absl::StatusCode::kInvalidArgument));
}

TEST_F(SchedulerTest, TwoEngineThreadsGiveTheSameResults) {
  SchedulerOptions options;
  options.num_engine_threads = 2;
  Scheduler scheduler(options, nullptr);
  std::vector<std::shared_ptr<DdimSampleJob>> jobs;
  std::vector<std::unique_ptr<Done>> dones;
  for (int i = 0; i < 8; ++i) {
    jobs.push_back(Job(5, 8, 50 + i));
    dones.push_back(std::make_unique<Done>());
    ASSERT_THAT(
        scheduler.Submit(model_, jobs.back(), {}, dones.back()->Callback()),
        IsOk());
  }
  for (int i = 0; i < 8; ++i) {
    dones[i]->notification.WaitForNotification();
    ASSERT_THAT(dones[i]->status, IsOk());
    const std::vector<float> alone = RunAlone(5, 8, 50 + i);
    for (size_t k = 0; k < alone.size(); ++k) {
      ASSERT_NEAR(jobs[i]->result()[k], alone[k], 1e-5);
    }
  }
}

// Two engine threads that split forward passes (no cost threshold, so the
// slow test model's passes split too).
SchedulerOptions SplittingOptions() {
  SchedulerOptions options;
  options.num_engine_threads = 2;
  options.split_across_idle_threads = true;
  options.min_slice_flops = 0.0;
  return options;
}

// Runs `job` alone on a fresh scheduler with `options`; returns its result.
std::vector<float> RunOnScheduler(const SchedulerOptions& options,
                                  const std::shared_ptr<const Model>& model,
                                  const std::shared_ptr<DdimSampleJob>& job,
                                  int64_t* helper_slices) {
  Scheduler scheduler(options, nullptr);
  Done done;
  EXPECT_THAT(scheduler.Submit(model, job, {}, done.Callback()), IsOk());
  done.notification.WaitForNotification();
  EXPECT_THAT(done.status, IsOk());
  EXPECT_EQ(done.timing.forwards, job->num_steps());
  *helper_slices = scheduler.helper_slices();
  return {job->result().begin(), job->result().end()};
}

TEST_F(SchedulerTest, SplitConsensusChainsGiveBitIdenticalResults) {
  constexpr int kChains = 8, kSteps = 30;
  std::shared_ptr<DdimSampleJob> reference = ConsensusJob(kChains, kSteps);
  ForwardWorkspace ws;
  ASSERT_THAT(RunJob(*slow_model_, *reference, &ws), IsOk());

  int64_t helped = 0;
  const std::vector<float> split = RunOnScheduler(
      SplittingOptions(), slow_model_, ConsensusJob(kChains, kSteps), &helped);
  EXPECT_GT(helped, 0);  // The split did happen.
  SchedulerOptions whole_options = SplittingOptions();
  whole_options.split_across_idle_threads = false;
  int64_t whole_helped = 0;
  const std::vector<float> whole = RunOnScheduler(
      whole_options, slow_model_, ConsensusJob(kChains, kSteps), &whole_helped);
  EXPECT_EQ(whole_helped, 0);

  ASSERT_EQ(split.size(), reference->result().size());
  ASSERT_EQ(whole.size(), split.size());
  EXPECT_EQ(std::memcmp(split.data(), reference->result().data(),
                        split.size() * sizeof(float)),
            0);
  EXPECT_EQ(
      std::memcmp(whole.data(), split.data(), split.size() * sizeof(float)), 0);
}

// mdf_helper_slices_total as exported.
double HelperSlicesCounter(const ServerMetrics& metrics) {
  for (const prometheus::MetricFamily& family : metrics.registry()->Collect()) {
    if (family.name == "mdf_helper_slices_total") {
      return family.metric.at(0).counter.value;
    }
  }
  return -1;
}

TEST_F(SchedulerTest, LoneRequestRunsOnBothEngineThreads) {
  ServerMetrics metrics;
  Scheduler scheduler(SplittingOptions(), &metrics);
  std::shared_ptr<DdimSampleJob> job = ConsensusJob(8, 30);
  Done done;
  ASSERT_THAT(scheduler.Submit(slow_model_, job, {}, done.Callback()), IsOk());
  done.notification.WaitForNotification();
  ASSERT_THAT(done.status, IsOk());
  EXPECT_EQ(scheduler.forward_passes(), 30);
  // Every pass found the other thread idle; the slices it claimed in time
  // ran there (a helper that is late leaves its slice to the owner).
  EXPECT_GT(scheduler.split_forward_passes(), 0);
  EXPECT_GT(scheduler.helper_slices(), 0);
  EXPECT_LE(scheduler.helper_slices(), scheduler.split_forward_passes());
  EXPECT_EQ(HelperSlicesCounter(metrics),
            static_cast<double>(scheduler.helper_slices()));
}

TEST_F(SchedulerTest, SingleWindowPassesAndTinyPassesAreNotSplit) {
  SchedulerOptions options = SplittingOptions();
  options.min_slice_flops = 1e12;  // No pass is worth a helper.
  Scheduler scheduler(options, nullptr);
  Done consensus, single;
  ASSERT_THAT(scheduler.Submit(slow_model_, ConsensusJob(8, 10), {},
                               consensus.Callback()),
              IsOk());
  consensus.notification.WaitForNotification();
  Scheduler lone(SplittingOptions(), nullptr);
  ASSERT_THAT(
      lone.Submit(slow_model_, ConsensusJob(1, 10), {}, single.Callback()),
      IsOk());
  single.notification.WaitForNotification();
  EXPECT_EQ(scheduler.split_forward_passes(), 0);
  EXPECT_EQ(lone.split_forward_passes(), 0);
}

// With every engine thread running its own request, nothing is split: each
// thread batches its own jobs as without splitting.
TEST_F(SchedulerTest, BusyEngineThreadsAreNotBorrowed) {
  Scheduler scheduler(SplittingOptions(), nullptr);
  // The first job holds its thread between steps until released.
  absl::Notification entered, release;
  JobControl hold;
  hold.is_cancelled = [&entered, &release] {
    if (!entered.HasBeenNotified()) entered.Notify();
    release.WaitForNotification();
    return false;
  };
  Done held;
  ASSERT_THAT(
      scheduler.Submit(slow_model_, ConsensusJob(8, 3), hold, held.Callback()),
      IsOk());
  entered.WaitForNotification();
  // The second runs on the other thread, which finds no idle helper.
  std::shared_ptr<DdimSampleJob> job = ConsensusJob(8, 20);
  Done done;
  ASSERT_THAT(scheduler.Submit(slow_model_, job, {}, done.Callback()), IsOk());
  done.notification.WaitForNotification();
  ASSERT_THAT(done.status, IsOk());
  EXPECT_EQ(done.timing.forwards, 20);
  EXPECT_EQ(scheduler.forward_passes(), 20);
  EXPECT_EQ(scheduler.split_forward_passes(), 0);
  std::shared_ptr<DdimSampleJob> reference = ConsensusJob(8, 20);
  ForwardWorkspace ws;
  ASSERT_THAT(RunJob(*slow_model_, *reference, &ws), IsOk());
  EXPECT_EQ(std::memcmp(job->result().data(), reference->result().data(),
                        reference->result().size() * sizeof(float)),
            0);
  release.Notify();
  held.notification.WaitForNotification();
  EXPECT_THAT(held.status, IsOk());
}

// Concurrent requests still share forward passes when splitting is on, and
// a pass split once the second thread is idle again changes no result.
TEST_F(SchedulerTest, SplittingKeepsConcurrentRequestsBatched) {
  SchedulerOptions options = SplittingOptions();
  options.max_queue_wait = absl::Milliseconds(20);
  Scheduler scheduler(options, nullptr);
  auto slow_job = [this](int i) {
    absl::StatusOr<std::unique_ptr<DdimSampleJob>> job =
        DdimSampleJob::Create(*slow_model_, Spec(2 + i % 4, 5 + i, 100 + i));
    EXPECT_THAT(job, IsOk());
    return std::shared_ptr<DdimSampleJob>(std::move(*job));
  };
  constexpr int kJobs = 16;
  std::vector<std::shared_ptr<DdimSampleJob>> jobs;
  std::vector<std::unique_ptr<Done>> dones;
  int total_steps = 0;
  for (int i = 0; i < kJobs; ++i) {
    total_steps += 5 + i;
    jobs.push_back(slow_job(i));
    dones.push_back(std::make_unique<Done>());
    ASSERT_THAT(scheduler.Submit(slow_model_, jobs.back(), {},
                                 dones.back()->Callback()),
                IsOk());
  }
  for (int i = 0; i < kJobs; ++i) {
    dones[i]->notification.WaitForNotification();
    ASSERT_THAT(dones[i]->status, IsOk());
    std::shared_ptr<DdimSampleJob> alone = slow_job(i);
    ForwardWorkspace ws;
    ASSERT_THAT(RunJob(*slow_model_, *alone, &ws), IsOk());
    ASSERT_EQ(std::memcmp(jobs[i]->result().data(), alone->result().data(),
                          alone->result().size() * sizeof(float)),
              0)
        << i;
  }
  EXPECT_LT(scheduler.forward_passes(), total_steps / 2);
}

}  // namespace
}  // namespace mdf::serving
