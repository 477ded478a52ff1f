// StreamControl sessions without gRPC (server/session.h): a real ServingCore
// (model manager, scheduler, worker pool) and a recording sink. Frame
// handling (chunks, history-only frames, newest frame wins), chunk
// bookkeeping (sequence, observation tags, frames_skipped), the error paths
// (options, invalid frames, overload, drain) and the registry's reaper.
#include "server/session.h"

#include <algorithm>
#include <cmath>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "absl/synchronization/mutex.h"
#include "absl/time/clock.h"
#include "common/status_matchers.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "tests/server/test_model.h"

namespace mdf::serving {
namespace {

using ::mdf::testing::IsOk;
using ::mdf::testing::StatusIs;
using ::testing::HasSubstr;

constexpr absl::Duration kWait = absl::Seconds(20);

// Records what a session sends; flags any call after OnEnd.
class RecordingSink : public SessionSink {
 public:
  void OnChunk(mdf::v1::ActionChunk chunk) override {
    absl::MutexLock lock(&mu_);
    if (end_.has_value()) ++after_end_;
    chunks_.push_back(std::move(chunk));
  }
  void OnScores(mdf::v1::FrameScores scores) override {
    absl::MutexLock lock(&mu_);
    if (end_.has_value()) ++after_end_;
    scores_.push_back(std::move(scores));
  }
  void OnEnd(absl::Status status) override {
    absl::MutexLock lock(&mu_);
    if (end_.has_value()) ++after_end_;
    end_ = std::move(status);
  }

  // Waits for `n` chunks; returns all chunks so far.
  std::vector<mdf::v1::ActionChunk> WaitForChunks(size_t n) {
    absl::MutexLock lock(&mu_);
    auto enough = [&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
      return chunks_.size() >= n || end_.has_value();
    };
    mu_.AwaitWithTimeout(absl::Condition(&enough), kWait);
    return chunks_;
  }
  // Waits for OnEnd; nullopt if it did not come in time.
  std::optional<absl::Status> WaitForEnd(absl::Duration timeout = kWait) {
    absl::MutexLock lock(&mu_);
    auto ended = [&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
      return end_.has_value();
    };
    mu_.AwaitWithTimeout(absl::Condition(&ended), timeout);
    return end_;
  }
  std::vector<mdf::v1::ActionChunk> chunks() const {
    absl::MutexLock lock(&mu_);
    return chunks_;
  }
  std::vector<mdf::v1::FrameScores> scores() const {
    absl::MutexLock lock(&mu_);
    return scores_;
  }
  std::optional<absl::Status> end() const {
    absl::MutexLock lock(&mu_);
    return end_;
  }
  int calls_after_end() const {
    absl::MutexLock lock(&mu_);
    return after_end_;
  }

 private:
  mutable absl::Mutex mu_;
  std::vector<mdf::v1::ActionChunk> chunks_ ABSL_GUARDED_BY(mu_);
  std::vector<mdf::v1::FrameScores> scores_ ABSL_GUARDED_BY(mu_);
  std::optional<absl::Status> end_ ABSL_GUARDED_BY(mu_);
  int after_end_ ABSL_GUARDED_BY(mu_) = 0;
};

mdf::v1::SessionOptions Options(int history, int horizon, int steps = 4) {
  mdf::v1::SessionOptions o;
  o.set_history(history);
  o.set_horizon(horizon);
  o.mutable_sampling()->set_steps(steps);
  o.mutable_sampling()->set_seed(7);
  o.set_robot_id("test-arm");
  return o;
}

class SessionTest : public ::testing::Test {
 protected:
  // Serves `config` (the tiny test model unless told otherwise).
  void Serve(const ModelConfig& config = testing::ServingTestConfig(),
             ServingCoreOptions core_options = {}) {
    testing::WriteTestModel(repo_.path(), "tiny", 1, 1, config);
    ModelManagerOptions options;
    options.repository = repo_.path();
    manager_ = std::make_unique<ModelManager>(options, nullptr);
    ASSERT_THAT(manager_->LoadInitial(), IsOk());
    core_ =
        std::make_unique<ServingCore>(core_options, manager_.get(), nullptr);
  }

  absl::StatusOr<std::shared_ptr<ControlSession>> Open(
      const mdf::v1::SessionOptions& options,
      const std::shared_ptr<RecordingSink>& sink,
      absl::Duration idle_timeout = absl::Seconds(10)) {
    return ControlSession::Open(core_.get(), options,
                                absl::StrCat("s", next_id_++), sink,
                                idle_timeout);
  }

  // Waits until the core has `n` engine jobs in flight.
  bool WaitForJobs(int n) {
    const absl::Time until = absl::Now() + kWait;
    while (core_->jobs_in_flight() != n) {
      if (absl::Now() > until) return false;
      absl::SleepFor(absl::Milliseconds(1));
    }
    return true;
  }

  void TearDown() override {
    for (const auto& sink : sinks_) EXPECT_EQ(sink->calls_after_end(), 0);
  }

  std::shared_ptr<RecordingSink> NewSink() {
    sinks_.push_back(std::make_shared<RecordingSink>());
    return sinks_.back();
  }

  testing::TempDir repo_;
  std::unique_ptr<ModelManager> manager_;
  std::unique_ptr<ServingCore> core_;
  std::vector<std::shared_ptr<RecordingSink>> sinks_;
  int next_id_ = 1;
};

// ---- Open -------------------------------------------------------------------

TEST_F(SessionTest, OpenRejectsBadOptionsNamingTheField) {
  Serve();
  struct Case {
    std::string field;
    std::function<void(mdf::v1::SessionOptions*)> edit;
  };
  const std::vector<Case> cases = {
      {"open.history", [](auto* o) { o->set_history(0); }},
      {"open.horizon", [](auto* o) { o->set_horizon(0); }},
      {"open.idle_timeout_seconds",
       [](auto* o) { o->set_idle_timeout_seconds(-1); }},
      {"open.idle_timeout_seconds",
       [](auto* o) {
         o->set_idle_timeout_seconds(kMaxSessionIdleTimeoutSeconds + 1);
       }},
      {"open.absent_modalities[0]",
       [](auto* o) { o->add_absent_modalities("sonar"); }},
      {"open.absent_modalities[0]",
       [](auto* o) { o->add_absent_modalities("action"); }},
      {"open.sampling.steps",
       [](auto* o) { o->mutable_sampling()->set_steps(-1); }},
      {"open.condition_levels[0].modality",
       [](auto* o) {
         o->add_absent_modalities("wrench");
         auto* level = o->add_condition_levels();
         level->set_modality("wrench");
         level->set_level(10);
       }},
  };
  for (const Case& c : cases) {
    mdf::v1::SessionOptions options = Options(2, 2);
    c.edit(&options);
    EXPECT_THAT(
        Open(options, NewSink()),
        StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr(c.field)))
        << c.field;
  }
}

TEST_F(SessionTest, OpenIsUnavailableWithoutAModelAndWhileDraining) {
  ModelManagerOptions options;
  options.repository = repo_.path();  // Empty: nothing loads.
  manager_ = std::make_unique<ModelManager>(options, nullptr);
  core_ = std::make_unique<ServingCore>(ServingCoreOptions{}, manager_.get(),
                                        nullptr);
  EXPECT_THAT(Open(Options(2, 2), NewSink()),
              StatusIs(absl::StatusCode::kUnavailable, HasSubstr("no model")));

  core_.reset();
  Serve();
  ASSERT_TRUE(core_->Drain(absl::Now() + absl::Seconds(1)));
  EXPECT_THAT(Open(Options(2, 2), NewSink()),
              StatusIs(absl::StatusCode::kUnavailable, HasSubstr("draining")));
}

// ---- Frames and chunks ------------------------------------------------------

TEST_F(SessionTest, FrameGetsOneChunkTaggedWithItsObservation) {
  Serve();
  auto sink = NewSink();
  auto session = Open(Options(2, 3), sink);
  ASSERT_THAT(session, IsOk());
  const mdf::v1::SessionStarted started = (*session)->started();
  EXPECT_EQ(started.session_id(), (*session)->id());
  EXPECT_EQ(started.model_info().model().name(), "tiny");
  EXPECT_FALSE(started.has_monitoring());

  (*session)->OnFrame(testing::TestFrame(5));
  const std::vector<mdf::v1::ActionChunk> chunks = sink->WaitForChunks(1);
  ASSERT_EQ(chunks.size(), 1u);
  const mdf::v1::ActionChunk& chunk = chunks[0];
  EXPECT_EQ(chunk.sequence(), 1u);
  EXPECT_EQ(chunk.observation_frame_seq(), 5u);
  EXPECT_EQ(chunk.observation_timestamp_ns(),
            testing::TestFrame(5).timestamp_ns());
  EXPECT_EQ(chunk.frames_skipped(), 0u);
  EXPECT_EQ(chunk.actions_size(), 3);
  EXPECT_EQ(chunk.model().name(), "tiny");
  EXPECT_EQ(chunk.model().version(), 1);
  EXPECT_GE(chunk.server_latency_seconds(), 0.0);
  EXPECT_EQ((*session)->chunks_sent(), 1);
  EXPECT_FALSE(sink->end().has_value());
}

TEST_F(SessionTest, FramesQueuedWhileSamplingAreAnsweredByTheNewest) {
  Serve(testing::SlowTestConfig());
  auto sink = NewSink();
  auto session = Open(Options(3, 2, /*steps=*/200), sink);
  ASSERT_THAT(session, IsOk());
  (*session)->OnFrame(testing::TestFrame(0));
  ASSERT_TRUE(WaitForJobs(1));  // Frame 0's chunk is on the engine.
  for (int t = 1; t <= 4; ++t) (*session)->OnFrame(testing::TestFrame(t));
  const std::vector<mdf::v1::ActionChunk> chunks = sink->WaitForChunks(2);
  ASSERT_EQ(chunks.size(), 2u);
  EXPECT_EQ(chunks[0].sequence(), 1u);
  EXPECT_EQ(chunks[0].observation_frame_seq(), 0u);
  EXPECT_EQ(chunks[0].frames_skipped(), 0u);
  // One chunk for frames 1-4: the newest, the other three counted.
  EXPECT_EQ(chunks[1].sequence(), 2u);
  EXPECT_EQ(chunks[1].observation_frame_seq(), 4u);
  EXPECT_EQ(chunks[1].frames_skipped(), 3u);
  ASSERT_TRUE(WaitForJobs(0));
  EXPECT_EQ(sink->chunks().size(), 2u);
  EXPECT_EQ((*session)->chunks_sent(), 2);
}

TEST_F(SessionTest, HistoryFramesEnterTheWindowWithoutAChunk) {
  Serve();
  // Two seeded sessions that differ only in their history-only frames.
  auto run = [&](int first_history_frame) {
    auto sink = NewSink();
    auto session = Open(Options(3, 2), sink);
    EXPECT_THAT(session, IsOk());
    (*session)->OnFrame(testing::TestFrame(first_history_frame), absl::Now(),
                        /*wants_chunk=*/false);
    (*session)->OnFrame(testing::TestFrame(first_history_frame + 1),
                        absl::Now(), /*wants_chunk=*/false);
    (*session)->OnFrame(testing::TestFrame(9));
    std::vector<mdf::v1::ActionChunk> chunks = sink->WaitForChunks(1);
    EXPECT_TRUE(WaitForJobs(0));
    (*session)->FinishWhenIdle();
    EXPECT_THAT(sink->WaitForEnd(), ::testing::Optional(IsOk()));
    return sink->chunks();
  };
  const std::vector<mdf::v1::ActionChunk> a = run(0);
  const std::vector<mdf::v1::ActionChunk> b = run(3);
  // One chunk each: history frames ask for none and are not "skipped".
  ASSERT_EQ(a.size(), 1u);
  ASSERT_EQ(b.size(), 1u);
  EXPECT_EQ(a[0].observation_frame_seq(), 9u);
  EXPECT_EQ(a[0].frames_skipped(), 0u);
  // The history frames were in the window the chunk was sampled from.
  float diff = 0.0f;
  for (int i = 0; i < a[0].actions_size(); ++i) {
    for (int d = 0; d < a[0].actions(i).values_size(); ++d) {
      diff = std::max(diff, std::abs(a[0].actions(i).values(d) -
                                     b[0].actions(i).values(d)));
    }
  }
  EXPECT_GT(diff, 1e-6f);
}

// ---- Sampling updates -------------------------------------------------------

TEST_F(SessionTest, InvalidSamplingUpdateIsRefusedAndTheOptionsStay) {
  Serve();
  auto sampled = [&](bool update) {
    auto sink = NewSink();
    auto session = Open(Options(2, 2), sink);
    EXPECT_THAT(session, IsOk());
    if (update) {
      mdf::v1::SamplingOptions bad;
      bad.set_steps(-3);
      EXPECT_THAT((*session)->UpdateSampling(bad),
                  StatusIs(absl::StatusCode::kInvalidArgument,
                           HasSubstr("sampling.steps")));
    }
    (*session)->OnFrame(testing::TestFrame(0));
    return sink->WaitForChunks(1);
  };
  const auto plain = sampled(false);
  const auto after_bad_update = sampled(true);
  ASSERT_EQ(plain.size(), 1u);
  ASSERT_EQ(after_bad_update.size(), 1u);
  // Same seed and steps as before the refused update: the same chunk.
  EXPECT_EQ(plain[0].actions(0).values(0),
            after_bad_update[0].actions(0).values(0));
}

// ---- Ends -------------------------------------------------------------------

TEST_F(SessionTest, InvalidFrameEndsTheSessionNamingTheFrame) {
  Serve();
  auto sink = NewSink();
  auto session = Open(Options(2, 2), sink);
  ASSERT_THAT(session, IsOk());
  (*session)->OnFrame(testing::TestFrame(0));
  ASSERT_EQ(sink->WaitForChunks(1).size(), 1u);
  mdf::v1::Frame bad = testing::TestFrame(1);
  bad.mutable_pcd_partial()->set_num_points(3);
  (*session)->OnFrame(bad);
  EXPECT_THAT(sink->WaitForEnd(),
              ::testing::Optional(StatusIs(absl::StatusCode::kInvalidArgument,
                                           HasSubstr("frame[1]"))));
  EXPECT_TRUE((*session)->closed());
  (*session)->OnFrame(testing::TestFrame(2));  // Ignored: the session ended.
  ASSERT_TRUE(WaitForJobs(0));
  EXPECT_EQ(sink->chunks().size(), 1u);
}

TEST_F(SessionTest, FinishWhenIdleEndsOkOnceTheChunkInProgressIsOut) {
  Serve(testing::SlowTestConfig());
  auto sink = NewSink();
  auto session = Open(Options(2, 2, /*steps=*/200), sink);
  ASSERT_THAT(session, IsOk());
  (*session)->OnFrame(testing::TestFrame(0));
  ASSERT_TRUE(WaitForJobs(1));
  (*session)->FinishWhenIdle();
  EXPECT_THAT(sink->WaitForEnd(), ::testing::Optional(IsOk()));
  EXPECT_EQ(sink->chunks().size(), 1u);  // Delivered before the end.
}

TEST_F(SessionTest, FinishWhenIdleWithNothingInProgressEndsAtOnce) {
  Serve();
  auto sink = NewSink();
  auto session = Open(Options(2, 2), sink);
  ASSERT_THAT(session, IsOk());
  (*session)->FinishWhenIdle();
  EXPECT_THAT(sink->end(), ::testing::Optional(IsOk()));
  EXPECT_TRUE(sink->chunks().empty());
}

TEST_F(SessionTest, CloseStopsTheChunkInProgressAndTellsTheSinkNothing) {
  Serve(testing::SlowTestConfig());
  auto sink = NewSink();
  mdf::v1::SessionOptions options = Options(2, 2, /*steps=*/1000);
  options.mutable_sampling()->set_num_samples(8);  // Many seconds of work.
  auto session = Open(options, sink);
  ASSERT_THAT(session, IsOk());
  (*session)->OnFrame(testing::TestFrame(0));
  ASSERT_TRUE(WaitForJobs(1));
  const absl::Time closed = absl::Now();
  (*session)->Close("disconnect");
  EXPECT_TRUE((*session)->closed());
  ASSERT_TRUE(WaitForJobs(0));
  EXPECT_LT(absl::Now() - closed, absl::Seconds(2));  // Between steps.
  EXPECT_TRUE(sink->chunks().empty());
  EXPECT_FALSE(sink->end().has_value());
}

TEST_F(SessionTest, ReapIfIdleEndsAnIdleSessionWithDeadlineExceeded) {
  Serve();
  auto sink = NewSink();
  mdf::v1::SessionOptions options = Options(2, 2);
  options.set_idle_timeout_seconds(1);
  auto session = Open(options, sink);
  ASSERT_THAT(session, IsOk());
  EXPECT_FALSE((*session)->ReapIfIdle(absl::Now()));
  EXPECT_FALSE(sink->end().has_value());
  EXPECT_TRUE((*session)->ReapIfIdle(absl::Now() + absl::Seconds(2)));
  EXPECT_THAT(sink->end(),
              ::testing::Optional(StatusIs(absl::StatusCode::kDeadlineExceeded,
                                           HasSubstr("reaped"))));
  EXPECT_FALSE((*session)->ReapIfIdle(absl::Now() + absl::Seconds(4)));
}

TEST_F(SessionTest, BusySessionIsNotReaped) {
  Serve(testing::SlowTestConfig());
  auto sink = NewSink();
  mdf::v1::SessionOptions options = Options(2, 2, /*steps=*/200);
  options.set_idle_timeout_seconds(1);
  auto session = Open(options, sink);
  ASSERT_THAT(session, IsOk());
  (*session)->OnFrame(testing::TestFrame(0));
  ASSERT_TRUE(WaitForJobs(1));
  EXPECT_FALSE((*session)->ReapIfIdle(absl::Now() + absl::Seconds(2)));
  EXPECT_EQ(sink->WaitForChunks(1).size(), 1u);
  EXPECT_FALSE(sink->end().has_value());
}

TEST_F(SessionTest, OverloadedEngineDropsTheFrameAndKeepsTheSession) {
  ServingCoreOptions core_options;
  core_options.scheduler.max_queue = 0;  // Every job is refused.
  Serve(testing::ServingTestConfig(), core_options);
  auto sink = NewSink();
  auto session = Open(Options(2, 2), sink);
  ASSERT_THAT(session, IsOk());
  (*session)->OnFrame(testing::TestFrame(0));
  (*session)->OnFrame(testing::TestFrame(1));
  // Ends OK once idle: overload did not end it, and no chunk came.
  (*session)->FinishWhenIdle();
  EXPECT_THAT(sink->WaitForEnd(), ::testing::Optional(IsOk()));
  EXPECT_TRUE(sink->chunks().empty());
}

// ---- Drain ------------------------------------------------------------------

TEST_F(SessionTest, DrainDeliversTheChunkInProgressThenRefusesTheNext) {
  Serve(testing::SlowTestConfig());
  auto sink = NewSink();
  mdf::v1::SessionOptions options = Options(2, 2, /*steps=*/1000);
  options.mutable_sampling()->set_num_samples(4);  // Long enough to drain.
  auto session = Open(options, sink);
  ASSERT_THAT(session, IsOk());
  (*session)->OnFrame(testing::TestFrame(0));
  ASSERT_TRUE(WaitForJobs(1));
  bool drained = false;
  std::thread drain(
      [&] { drained = core_->Drain(absl::Now() + absl::Seconds(30)); });
  while (!core_->draining()) absl::SleepFor(absl::Milliseconds(1));
  (*session)->OnFrame(testing::TestFrame(1));  // Would start another chunk.
  EXPECT_TRUE(sink->chunks().empty()) << "the chunk was out before the drain";
  drain.join();
  EXPECT_TRUE(drained);
  // Drain returned once the chunk in progress was delivered, not before.
  const std::vector<mdf::v1::ActionChunk> chunks = sink->chunks();
  ASSERT_EQ(chunks.size(), 1u);
  EXPECT_EQ(chunks[0].observation_frame_seq(), 0u);
  EXPECT_THAT(sink->WaitForEnd(),
              ::testing::Optional(StatusIs(absl::StatusCode::kUnavailable,
                                           HasSubstr("draining"))));
}

TEST_F(SessionTest, DrainDeadlineStopsTheChunkInProgress) {
  Serve(testing::SlowTestConfig());
  auto sink = NewSink();
  mdf::v1::SessionOptions options = Options(2, 2, /*steps=*/1000);
  options.mutable_sampling()->set_num_samples(8);  // Many seconds of work.
  auto session = Open(options, sink);
  ASSERT_THAT(session, IsOk());
  (*session)->OnFrame(testing::TestFrame(0));
  ASSERT_TRUE(WaitForJobs(1));
  const absl::Time start = absl::Now();
  EXPECT_FALSE(core_->Drain(absl::Now() + absl::Milliseconds(50)));
  EXPECT_THAT(sink->WaitForEnd(),
              ::testing::Optional(StatusIs(absl::StatusCode::kUnavailable,
                                           HasSubstr("shutting down"))));
  EXPECT_LT(absl::Now() - start, absl::Seconds(2));
  EXPECT_TRUE(sink->chunks().empty());
  EXPECT_TRUE(WaitForJobs(0));
}

// ---- Monitoring -------------------------------------------------------------

TEST_F(SessionTest, MonitoredSessionScoresEveryFrameAndEndsAfterTheScores) {
  Serve();
  auto sink = NewSink();
  mdf::v1::SessionOptions options = Options(2, 2);
  options.mutable_monitoring();  // Defaults: every observed modality.
  auto session = Open(options, sink);
  ASSERT_THAT(session, IsOk());
  ASSERT_TRUE((*session)->started().has_monitoring());
  (*session)->OnFrame(testing::TestFrame(0), absl::Now(),
                      /*wants_chunk=*/false);
  (*session)->OnFrame(testing::TestFrame(1));
  (*session)->FinishWhenIdle();
  EXPECT_THAT(sink->WaitForEnd(), ::testing::Optional(IsOk()));
  EXPECT_EQ(sink->chunks().size(), 1u);
  const std::vector<mdf::v1::FrameScores> scores = sink->scores();
  ASSERT_EQ(scores.size(), 2u);  // One per frame, history-only included.
  EXPECT_EQ(scores[0].frame_seq(), 0u);
  EXPECT_EQ(scores[1].frame_seq(), 1u);
  EXPECT_FALSE(scores[1].scores().empty());
}

// ---- Registry ---------------------------------------------------------------

TEST_F(SessionTest, RegistryEndAllSendsTheStatusToEverySession) {
  Serve();
  SessionRegistry registry(nullptr, absl::Seconds(10));
  std::vector<std::shared_ptr<ControlSession>> sessions;
  for (int i = 0; i < 3; ++i) {
    auto session = Open(Options(2, 2), NewSink());
    ASSERT_THAT(session, IsOk());
    registry.Add(*session);
    sessions.push_back(*session);
  }
  EXPECT_EQ(registry.size(), 3);
  registry.Remove(sessions[2]->id());
  EXPECT_EQ(registry.size(), 2);
  registry.EndAll(absl::UnavailableError("server is shutting down"),
                  "shutdown");
  for (int i = 0; i < 2; ++i) {
    EXPECT_THAT(sinks_[i]->end(),
                ::testing::Optional(StatusIs(absl::StatusCode::kUnavailable,
                                             HasSubstr("shutting down"))));
  }
  EXPECT_FALSE(sinks_[2]->end().has_value());  // Removed: not ended.
}

TEST_F(SessionTest, ReaperEndsIdleSessionsAndForgetsThem) {
  Serve();
  SessionRegistry registry(nullptr, absl::Milliseconds(10));
  auto sink = NewSink();
  auto session = Open(Options(2, 2), sink, absl::Milliseconds(50));
  ASSERT_THAT(session, IsOk());
  registry.Add(*session);
  EXPECT_THAT(
      sink->WaitForEnd(),
      ::testing::Optional(StatusIs(absl::StatusCode::kDeadlineExceeded)));
  const absl::Time until = absl::Now() + kWait;
  while (registry.size() > 0 && absl::Now() < until) {
    absl::SleepFor(absl::Milliseconds(5));
  }
  EXPECT_EQ(registry.size(), 0);
}

}  // namespace
}  // namespace mdf::serving
