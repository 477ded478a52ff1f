// MdfService / MdfAdmin over a real loopback gRPC channel, on an in-process
// MdfServer serving a tiny random-weight model file from a temp repository.
#include <atomic>
#include <cmath>
#include <cstring>
#include <functional>
#include <map>
#include <optional>
#include <thread>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_split.h"
#include "absl/synchronization/notification.h"
#include "client/health_client.h"
#include "gmock/gmock.h"
#include "grpc/health/v1/health.grpc.pb.h"
#include "grpcpp/generic/generic_stub.h"
#include "gtest/gtest.h"
#include "model/safetensors.h"
#include "tests/server/grpc_test_util.h"

namespace mdf::serving {
namespace {

using testing::Ctx;
using ::testing::HasSubstr;
using testing::TestFrame;
using testing::TestServer;

constexpr int kPcd = 0, kFull = 1, kWrench = 2, kAction = 3, kReward = 4;

class GrpcServiceTest : public ::testing::Test {
 protected:
  void SetUp() override {
    testing::WriteTestModel(repo_.path(), "tiny", 1, /*seed=*/11);
    server_ =
        std::make_unique<TestServer>(testing::LoopbackOptions(repo_.path()));
  }

  static mdf::v1::SampleActionsRequest PolicyRequest(int h, int horizon,
                                                     uint64_t seed) {
    mdf::v1::SampleActionsRequest r;
    for (int t = 0; t < h; ++t) *r.add_history() = TestFrame(t);
    r.set_horizon(horizon);
    r.mutable_sampling()->set_steps(8);
    r.mutable_sampling()->set_seed(seed);
    return r;
  }

  testing::TempDir repo_;
  std::unique_ptr<TestServer> server_;
};

TEST_F(GrpcServiceTest, GetModelInfoDescribesTheServedModel) {
  mdf::v1::GetModelInfoRequest request;
  mdf::v1::ModelInfo info;
  ASSERT_TRUE(server_->stub->GetModelInfo(Ctx().get(), request, &info).ok());
  EXPECT_EQ(info.model().name(), "tiny");
  EXPECT_EQ(info.model().version(), 1);
  EXPECT_EQ(info.t_max(), 6);
  ASSERT_EQ(info.modalities_size(), 5);
  EXPECT_EQ(info.modalities(kPcd).name(), "pcd_partial");
  EXPECT_EQ(info.modalities(kPcd).kind(), mdf::v1::MODALITY_KIND_POINT_CLOUD);
  EXPECT_EQ(info.modalities(kPcd).num_points(), 16);
  EXPECT_EQ(info.modalities(kWrench).raw_dim(), 6);
  EXPECT_EQ(info.checksum().size(), 64u);
  EXPECT_EQ(info.weight_precision(), "fp32");  // The default.
  EXPECT_THAT(info.engine_kernels(), ::testing::StartsWith("fp32-"));
  request.mutable_model()->set_name("other");
  EXPECT_EQ(
      server_->stub->GetModelInfo(Ctx().get(), request, &info).error_code(),
      grpc::StatusCode::NOT_FOUND);
}

TEST_F(GrpcServiceTest, SampleActionsReturnsHorizonActionsInRawUnits) {
  mdf::v1::SampleActionsRequest request = PolicyRequest(3, 2, 5);
  mdf::v1::SampleActionsResponse response;
  const grpc::Status status =
      server_->stub->SampleActions(Ctx().get(), request, &response);
  ASSERT_TRUE(status.ok()) << status.error_message();
  EXPECT_EQ(response.model().version(), 1);
  ASSERT_EQ(response.actions_size(), 2);
  EXPECT_EQ(response.actions(0).values_size(), 2);
  EXPECT_EQ(response.predicted_size(), 0);  // Policy: future obs discarded.
  EXPECT_GE(response.compute_seconds(), 0.0);
  // Same seed → same actions (deterministic DDIM).
  mdf::v1::SampleActionsResponse again;
  ASSERT_TRUE(server_->stub->SampleActions(Ctx().get(), request, &again).ok());
  EXPECT_EQ(again.actions(1).values(0), response.actions(1).values(0));
}

TEST_F(GrpcServiceTest, ConsensusSamplingReturnsTheMeanOfItsSamples) {
  constexpr uint64_t kStep = 0x9E3779B97F4A7C15ull;  // sampling_job.h's rule.
  mdf::v1::SampleActionsRequest request = PolicyRequest(2, 3, 77);
  request.mutable_sampling()->set_num_samples(3);
  mdf::v1::SampleActionsResponse consensus;
  grpc::Status status =
      server_->stub->SampleActions(Ctx().get(), request, &consensus);
  ASSERT_TRUE(status.ok()) << status.error_message();
  std::vector<mdf::v1::SampleActionsResponse> singles(3);
  for (uint64_t n = 0; n < 3; ++n) {
    mdf::v1::SampleActionsRequest one = PolicyRequest(2, 3, 77 + n * kStep);
    status = server_->stub->SampleActions(Ctx().get(), one, &singles[n]);
    ASSERT_TRUE(status.ok()) << status.error_message();
  }
  ASSERT_EQ(consensus.actions_size(), 3);
  for (int a = 0; a < 3; ++a) {
    for (int d = 0; d < consensus.actions(a).values_size(); ++d) {
      const double mean =
          (double(singles[0].actions(a).values(d)) +
           singles[1].actions(a).values(d) + singles[2].actions(a).values(d)) /
          3;
      EXPECT_NEAR(consensus.actions(a).values(d), mean, 1e-5) << a << d;
    }
  }
  EXPECT_NE(singles[0].actions(0).values(0), singles[1].actions(0).values(0));
}

TEST_F(GrpcServiceTest, WorldActionModeAndStateEstimateReturnExtraCells) {
  mdf::v1::SampleActionsRequest request = PolicyRequest(2, 3, 9);
  request.set_mode(mdf::v1::SAMPLE_MODE_WORLD_ACTION);
  request.set_return_state_estimate(true);
  mdf::v1::SampleActionsResponse response;
  ASSERT_TRUE(
      server_->stub->SampleActions(Ctx().get(), request, &response).ok());
  EXPECT_EQ(response.actions_size(), 3);
  // Future pcd_partial, pcd_full, wrench, reward for t = 2..4.
  EXPECT_EQ(response.predicted_size(), 3 * 4);
  for (const auto& cell : response.predicted()) EXPECT_GE(cell.t(), 2);
  ASSERT_EQ(response.state_estimate_size(), 2);  // History pcd_full.
  EXPECT_EQ(response.state_estimate(0).modality(), "pcd_full");
  EXPECT_EQ(response.state_estimate(0).space(), mdf::v1::VALUE_SPACE_LATENT);
  EXPECT_EQ(response.state_estimate(0).values_size(), 4);
}

TEST_F(GrpcServiceTest, PredictFutureReturnsFutureObservationsAndClouds) {
  mdf::v1::PredictFutureRequest request;
  for (int t = 0; t < 2; ++t) *request.add_history() = TestFrame(t);
  for (int i = 0; i < 2; ++i) {
    auto* a = request.add_future_actions();
    a->add_values(0.01f);
    a->add_values(0.0f);
  }
  request.mutable_sampling()->set_steps(5);
  request.set_decode_clouds(true);
  mdf::v1::PredictFutureResponse response;
  const grpc::Status status =
      server_->stub->PredictFuture(Ctx().get(), request, &response);
  ASSERT_TRUE(status.ok()) << status.error_message();
  EXPECT_EQ(response.predicted_size(), 2 * 4);  // pcd x2, wrench, reward.
  bool saw_cloud = false;
  for (const auto& cell : response.predicted()) {
    EXPECT_GE(cell.t(), 2);
    EXPECT_NE(cell.modality(), "action");
    if (cell.modality() == "pcd_partial") {
      saw_cloud = true;
      EXPECT_EQ(cell.decoded_cloud().num_points(), 16u);
      EXPECT_EQ(cell.decoded_cloud().xyz().size(), 16u * 12);
    }
    if (cell.modality() == "wrench") {
      EXPECT_EQ(cell.values_size(), 6);
    }
  }
  EXPECT_TRUE(saw_cloud);
}

TEST_F(GrpcServiceTest, EstimateStateReturnsLatentAndDecodedCloud) {
  mdf::v1::EstimateStateRequest request;
  for (int t = 0; t < 3; ++t) *request.add_frames() = TestFrame(t, true);
  request.add_timesteps(0);
  request.add_timesteps(2);
  request.set_decode_cloud(true);
  request.mutable_sampling()->set_steps(4);
  mdf::v1::EstimateStateResponse response;
  const grpc::Status status =
      server_->stub->EstimateState(Ctx().get(), request, &response);
  ASSERT_TRUE(status.ok()) << status.error_message();
  ASSERT_EQ(response.estimates_size(), 2);
  EXPECT_EQ(response.estimates(0).t(), 0);
  EXPECT_EQ(response.estimates(1).t(), 2);
  EXPECT_EQ(response.estimates(1).modality(), "pcd_full");
  EXPECT_EQ(response.estimates(1).decoded_cloud().num_points(), 16u);
  float xyz[3];
  std::memcpy(xyz, response.estimates(1).decoded_cloud().xyz().data(), 12);
  EXPECT_TRUE(std::isfinite(xyz[0]) && std::isfinite(xyz[2]));
}

TEST_F(GrpcServiceTest, ScoreAnomalyReturnsTheTimesModalitiesMapAndArgmax) {
  mdf::v1::ScoreAnomalyRequest request;
  for (int t = 0; t < 4; ++t) *request.add_frames() = TestFrame(t, true);
  request.set_seed(3);
  mdf::v1::ScoreAnomalyResponse response;
  const grpc::Status status =
      server_->stub->ScoreAnomaly(Ctx().get(), request, &response);
  ASSERT_TRUE(status.ok()) << status.error_message();
  const mdf::v1::AnomalyMap& map = response.map();
  EXPECT_EQ(map.num_timesteps(), 4);
  EXPECT_EQ(map.modalities_size(), 5);
  EXPECT_EQ(map.scores_size(), 20);
  EXPECT_EQ(map.per_modality_size(), 5);
  // Frame 0 has no action: that cell is unavailable (NaN), never the argmax.
  EXPECT_TRUE(std::isnan(map.scores(0 * 5 + kAction)));
  ASSERT_GE(map.argmax_t(), 0);
  EXPECT_EQ(map.argmax_modality(), map.modalities(map.argmax_modality_index()));
  float best = -1e30f;
  for (float s : map.scores()) {
    if (!std::isnan(s)) best = std::max(best, s);
  }
  EXPECT_EQ(map.scores(map.argmax_t() * 5 + map.argmax_modality_index()), best);
  request.set_method(mdf::v1::ANOMALY_METHOD_GLOBAL);
  ASSERT_TRUE(
      server_->stub->ScoreAnomaly(Ctx().get(), request, &response).ok());
  EXPECT_EQ(response.map().scores_size(), 20);
}

TEST_F(GrpcServiceTest, SampleHonoursAnExplicitBlockSpec) {
  mdf::v1::SampleRequest request;
  for (int t = 0; t < 3; ++t) *request.add_frames() = TestFrame(t);
  const char* names[] = {"pcd_partial", "pcd_full", "wrench", "action",
                         "reward"};
  for (int m = 0; m < 5; ++m) {
    auto* block = request.add_blocks();
    block->set_modality(names[m]);
    for (int t = 0; t < 3; ++t) {
      mdf::v1::CellRole role = mdf::v1::CELL_ROLE_CONDITION;
      if (m == kFull) role = mdf::v1::CELL_ROLE_DISCARD;
      if (m == kAction && t == 0) role = mdf::v1::CELL_ROLE_DISCARD;
      if (m == kWrench && t == 2) role = mdf::v1::CELL_ROLE_TARGET;
      if (m == kReward && t >= 1) role = mdf::v1::CELL_ROLE_TARGET;
      block->add_roles(role);
    }
  }
  request.mutable_sampling()->set_steps(6);
  mdf::v1::SampleResponse response;
  const grpc::Status status =
      server_->stub->Sample(Ctx().get(), request, &response);
  ASSERT_TRUE(status.ok()) << status.error_message();
  ASSERT_EQ(response.targets_size(), 3);  // Ordered by (t, modality).
  EXPECT_EQ(response.targets(0).t(), 1);
  EXPECT_EQ(response.targets(0).modality(), "reward");
  EXPECT_EQ(response.targets(1).t(), 2);
  EXPECT_EQ(response.targets(1).modality(), "wrench");
  EXPECT_EQ(response.targets(1).space(), mdf::v1::VALUE_SPACE_RAW);
  EXPECT_EQ(response.targets(2).modality(), "reward");

  // The same spec and seed with the clouds shown at level 300: other
  // targets (the context changed), same layout.
  request.mutable_sampling()->set_seed(3);
  mdf::v1::SampleResponse clean;
  ASSERT_TRUE(server_->stub->Sample(Ctx().get(), request, &clean).ok());
  request.mutable_blocks(kPcd)->set_condition_level(300);
  mdf::v1::SampleResponse noised;
  ASSERT_TRUE(server_->stub->Sample(Ctx().get(), request, &noised).ok());
  ASSERT_EQ(noised.targets_size(), 3);
  float diff = 0.0f;
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < clean.targets(i).values_size(); ++j) {
      diff = std::max(diff, std::abs(clean.targets(i).values(j) -
                                     noised.targets(i).values(j)));
    }
  }
  EXPECT_GT(diff, 1e-6f);
}

struct BadInput {
  std::string name;
  std::function<void(mdf::v1::SampleActionsRequest*)> mutate;
  grpc::StatusCode code;
  std::string message;
};

TEST_F(GrpcServiceTest, BadInputsAreRejectedNamingTheFieldAndExpectedValue) {
  const float nan = std::nanf("");
  const std::vector<BadInput> cases = {
      {"wrong action dims",
       [](auto* r) { r->mutable_history(1)->mutable_action()->add_values(1); },
       grpc::StatusCode::INVALID_ARGUMENT,
       "history[1].action: expected 2 values for 'action', got 3"},
      {"NaN in a vector",
       [nan](auto* r) { r->mutable_history(0)->mutable_wrench()->set_fz(nan); },
       grpc::StatusCode::INVALID_ARGUMENT,
       "history[0].wrench: value [2] is not finite"},
      {"Inf in a point cloud",
       [](auto* r) {
         std::string* xyz =
             r->mutable_history(2)->mutable_pcd_partial()->mutable_xyz();
         const float inf = INFINITY;
         std::memcpy(xyz->data() + 4, &inf, 4);
       },
       grpc::StatusCode::INVALID_ARGUMENT,
       "history[2].pcd_partial.xyz: value [1] is not finite"},
      {"wrong point count",
       [](auto* r) {
         *r->mutable_history(0)->mutable_pcd_partial() =
             testing::TestCloud(20, 1);
       },
       grpc::StatusCode::INVALID_ARGUMENT,
       "history[0].pcd_partial: num_points must be 16 for 'pcd_partial', "
       "got 20"},
      {"xyz bytes disagree with num_points",
       [](auto* r) {
         r->mutable_history(0)->mutable_pcd_partial()->mutable_xyz()->resize(
             100);
       },
       grpc::StatusCode::INVALID_ARGUMENT, "xyz must hold 12 * num_points"},
      {"empty point cloud",
       [](auto* r) { r->mutable_history(0)->mutable_pcd_partial()->Clear(); },
       grpc::StatusCode::INVALID_ARGUMENT, "point cloud has no points"},
      {"condition level out of range",
       [](auto* r) {
         mdf::v1::ConditionLevel* l = r->add_condition_levels();
         l->set_modality("pcd_partial");
         l->set_level(1000);
       },
       grpc::StatusCode::INVALID_ARGUMENT,
       "condition_levels[0].level: must be in [0, 999], got 1000"},
      {"empty frame", [](auto* r) { r->mutable_history(1)->Clear(); },
       grpc::StatusCode::INVALID_ARGUMENT, "history[1]: frame is empty"},
      {"unknown extra modality",
       [](auto* r) {
         auto* e = r->mutable_history(0)->add_extra();
         e->set_modality("lidar");
         e->add_values(1);
       },
       grpc::StatusCode::INVALID_ARGUMENT,
       "history[0].extra[0].modality: unknown modality 'lidar'"},
      {"standard field the model lacks",
       [](auto* r) {
         r->mutable_history(0)->mutable_proprio()->add_values(0.1f);
       },
       grpc::StatusCode::INVALID_ARGUMENT,
       "history[0].proprio: unknown modality: the model has no 'proprio'"},
      {"history + horizon > t_max", [](auto* r) { r->set_horizon(4); },
       grpc::StatusCode::INVALID_ARGUMENT,
       "horizon: history + horizon must be <= t_max = 6, got 3 + 4 = 7"},
      {"zero horizon", [](auto* r) { r->set_horizon(0); },
       grpc::StatusCode::INVALID_ARGUMENT, "horizon: must be >= 1, got 0"},
      {"no history", [](auto* r) { r->clear_history(); },
       grpc::StatusCode::INVALID_ARGUMENT,
       "history: at least 1 frame is required"},
      {"steps out of range",
       [](auto* r) { r->mutable_sampling()->set_steps(5000); },
       grpc::StatusCode::INVALID_ARGUMENT,
       "sampling.steps: must be in [1, 1000] (0 = model default 10), got "
       "5000"},
      {"eta out of range",
       [](auto* r) { r->mutable_sampling()->set_eta(2.0f); },
       grpc::StatusCode::INVALID_ARGUMENT, "sampling.eta: must be in [0, 1]"},
      {"too many consensus samples",
       [](auto* r) { r->mutable_sampling()->set_num_samples(65); },
       grpc::StatusCode::INVALID_ARGUMENT,
       "sampling.num_samples: must be in [0, 64] (0 = one sample), got 65"},
      {"negative consensus samples",
       [](auto* r) { r->mutable_sampling()->set_num_samples(-2); },
       grpc::StatusCode::INVALID_ARGUMENT,
       "sampling.num_samples: must be in [0, 64] (0 = one sample), got -2"},
      {"point cloud not in base frame",
       [](auto* r) {
         r->mutable_history(0)->mutable_pcd_partial()->set_frame_id("camera");
       },
       grpc::StatusCode::INVALID_ARGUMENT, "frame_id must be \"base\""},
      {"unknown model", [](auto* r) { r->mutable_model()->set_name("x"); },
       grpc::StatusCode::NOT_FOUND, "model 'x' is not served"},
      {"unknown version", [](auto* r) { r->mutable_model()->set_version(7); },
       grpc::StatusCode::NOT_FOUND, "version 7 of model 'tiny'"},
  };
  for (const BadInput& c : cases) {
    mdf::v1::SampleActionsRequest request = PolicyRequest(3, 2, 1);
    c.mutate(&request);
    mdf::v1::SampleActionsResponse response;
    const grpc::Status status =
        server_->stub->SampleActions(Ctx().get(), request, &response);
    EXPECT_EQ(status.error_code(), c.code)
        << c.name << ": " << status.error_message();
    EXPECT_THAT(status.error_message(), HasSubstr(c.message)) << c.name;
  }
  // Other RPCs' own fields.
  mdf::v1::EstimateStateRequest estimate;
  *estimate.add_frames() = TestFrame(0);
  estimate.add_timesteps(3);
  mdf::v1::EstimateStateResponse er;
  grpc::Status s = server_->stub->EstimateState(Ctx().get(), estimate, &er);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(s.error_message(),
              HasSubstr("timesteps[0]: must be in [0, 1), got 3"));
  mdf::v1::ScoreAnomalyRequest anomaly;
  *anomaly.add_frames() = TestFrame(0);
  anomaly.add_levels(1000);
  mdf::v1::ScoreAnomalyResponse ar;
  s = server_->stub->ScoreAnomaly(Ctx().get(), anomaly, &ar);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(s.error_message(), HasSubstr("levels[0]: must be in [1, 1000)"));
  anomaly.clear_levels();
  for (int i = 1; i < 60; ++i) anomaly.add_levels(i);
  anomaly.set_num_draws(64);
  s = server_->stub->ScoreAnomaly(Ctx().get(), anomaly, &ar);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
  EXPECT_THAT(s.error_message(), HasSubstr("engine windows"));
  mdf::v1::SampleRequest sample;
  *sample.add_frames() = TestFrame(0);
  sample.add_blocks()->set_modality("pcd_partial");
  mdf::v1::SampleResponse sr;
  s = server_->stub->Sample(Ctx().get(), sample, &sr);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(s.error_message(),
              HasSubstr("blocks[0].roles: expected one role per frame (1)"));
  sample.mutable_blocks(0)->add_roles(mdf::v1::CELL_ROLE_CONDITION);
  sample.mutable_blocks(0)->set_condition_level(-3);
  s = server_->stub->Sample(Ctx().get(), sample, &sr);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(s.error_message(),
              HasSubstr("blocks[0].condition_level: must be in [0, 999], "
                        "got -3"));
  // The server is still healthy after all of that.
  mdf::v1::SampleActionsResponse ok;
  EXPECT_TRUE(
      server_->stub->SampleActions(Ctx().get(), PolicyRequest(3, 2, 1), &ok)
          .ok());
}

TEST_F(GrpcServiceTest, OversizeMessageIsResourceExhausted) {
  MdfServerOptions options = testing::LoopbackOptions(repo_.path());
  options.max_message_bytes = 4096;
  TestServer small(options);
  mdf::v1::SampleActionsRequest request = PolicyRequest(3, 2, 1);
  auto* extra = request.mutable_history(0)->add_extra();
  extra->set_modality("reward");
  for (int i = 0; i < 2000; ++i) extra->add_values(0.0f);
  mdf::v1::SampleActionsResponse response;
  const grpc::Status status =
      small.stub->SampleActions(Ctx().get(), request, &response);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED)
      << status.error_message();
}

TEST_F(GrpcServiceTest, DeadlineAndCancellationEndWorkBetweenSteps) {
  testing::WriteTestModel(repo_.path(), "slow", 1, 3,
                          testing::SlowTestConfig());
  MdfServerOptions options = testing::LoopbackOptions(repo_.path());
  options.models.model_name = "slow";
  TestServer slow(options);
  mdf::v1::SampleActionsRequest request = PolicyRequest(3, 2, 1);
  request.mutable_sampling()->set_steps(1000);  // About a second.
  mdf::v1::SampleActionsResponse response;
  grpc::Status status =
      slow.stub->SampleActions(Ctx(50).get(), request, &response);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::DEADLINE_EXCEEDED);

  grpc::ClientContext ctx;
  std::thread canceller([&ctx] {
    absl::SleepFor(absl::Milliseconds(50));
    ctx.TryCancel();
  });
  const absl::Time start = absl::Now();
  status = slow.stub->SampleActions(&ctx, request, &response);
  canceller.join();
  EXPECT_EQ(status.error_code(), grpc::StatusCode::CANCELLED);
  // The server dropped both jobs between steps, well before 1000 steps.
  for (int i = 0; i < 100 && slow.server->core().jobs_in_flight() > 0; ++i) {
    absl::SleepFor(absl::Milliseconds(10));
  }
  EXPECT_EQ(slow.server->core().jobs_in_flight(), 0);
  EXPECT_LT(absl::Now() - start, absl::Milliseconds(900));
}

TEST_F(GrpcServiceTest, OverloadRejectsAtOnceWithResourceExhausted) {
  testing::WriteTestModel(repo_.path(), "slow", 1, 3,
                          testing::SlowTestConfig());
  MdfServerOptions options = testing::LoopbackOptions(repo_.path());
  options.models.model_name = "slow";
  options.core.scheduler.max_batch_windows = 1;
  options.core.scheduler.max_queue = 2;
  TestServer slow(options);
  mdf::v1::SampleActionsRequest request = PolicyRequest(3, 2, 1);
  request.mutable_sampling()->set_steps(300);
  constexpr int kCalls = 12;
  std::vector<std::thread> threads;
  std::vector<grpc::StatusCode> codes(kCalls);
  std::vector<absl::Duration> took(kCalls);
  for (int i = 0; i < kCalls; ++i) {
    threads.emplace_back([&, i] {
      mdf::v1::SampleActionsResponse response;
      const absl::Time t0 = absl::Now();
      codes[i] = slow.stub->SampleActions(Ctx(20000).get(), request, &response)
                     .error_code();
      took[i] = absl::Now() - t0;
    });
  }
  for (auto& t : threads) t.join();
  int exhausted = 0, ok = 0;
  for (int i = 0; i < kCalls; ++i) {
    if (codes[i] == grpc::StatusCode::RESOURCE_EXHAUSTED) {
      ++exhausted;
      EXPECT_LT(took[i], absl::Milliseconds(200));  // At once, not queued.
    }
    if (codes[i] == grpc::StatusCode::OK) ++ok;
  }
  EXPECT_GT(exhausted, 0);
  EXPECT_GT(ok, 0);
  EXPECT_EQ(exhausted + ok, kCalls);
}

TEST_F(GrpcServiceTest, ResultAloneEqualsResultAmong32ConcurrentRequests) {
  const mdf::v1::SampleActionsRequest probe = PolicyRequest(3, 3, 42);
  mdf::v1::SampleActionsResponse alone;
  ASSERT_TRUE(server_->stub->SampleActions(Ctx().get(), probe, &alone).ok());
  std::vector<std::thread> threads;
  std::vector<mdf::v1::SampleActionsResponse> responses(32);
  std::vector<grpc::Status> statuses(32);
  for (int i = 0; i < 32; ++i) {
    threads.emplace_back([&, i] {
      // Different windows and seeds around the probe (i == 0).
      mdf::v1::SampleActionsRequest r =
          i == 0 ? probe : PolicyRequest(1 + i % 3, 1 + i % 3, 1000 + i);
      statuses[i] = server_->stub->SampleActions(Ctx().get(), r, &responses[i]);
    });
  }
  for (auto& t : threads) t.join();
  for (int i = 0; i < 32; ++i) ASSERT_TRUE(statuses[i].ok()) << i;
  const auto& batched = responses[0];
  ASSERT_EQ(batched.actions_size(), alone.actions_size());
  for (int a = 0; a < alone.actions_size(); ++a) {
    for (int d = 0; d < alone.actions(a).values_size(); ++d) {
      EXPECT_NEAR(batched.actions(a).values(d), alone.actions(a).values(d),
                  1e-5);
    }
  }
}

// ---- StreamControl --------------------------------------------------------

using Stream =
    grpc::ClientReaderWriter<mdf::v1::ControlRequest, mdf::v1::ControlResponse>;

mdf::v1::ControlRequest OpenRequest(int history, int horizon,
                                    double idle_s = 0) {
  mdf::v1::ControlRequest r;
  r.mutable_open()->set_history(history);
  r.mutable_open()->set_horizon(horizon);
  r.mutable_open()->mutable_sampling()->set_steps(20);
  r.mutable_open()->set_idle_timeout_seconds(idle_s);
  r.mutable_open()->set_robot_id("test-arm");
  return r;
}

mdf::v1::ControlRequest FrameRequest(int t) {
  mdf::v1::ControlRequest r;
  *r.mutable_frame() = TestFrame(t);
  return r;
}

TEST_F(GrpcServiceTest, StreamSessionSendsChunksNewestFrameWins) {
  grpc::ClientContext ctx;
  std::unique_ptr<Stream> stream = server_->stub->StreamControl(&ctx);
  ASSERT_TRUE(stream->Write(OpenRequest(3, 2)));
  mdf::v1::ControlResponse response;
  ASSERT_TRUE(stream->Read(&response));
  ASSERT_TRUE(response.has_started());
  EXPECT_FALSE(response.started().session_id().empty());
  EXPECT_EQ(response.started().model_info().model().name(), "tiny");
  EXPECT_EQ(server_->server->sessions().size(), 1);
  // Frames much faster than the model: 30 at once.
  constexpr int kFrames = 30;
  for (int t = 0; t < kFrames; ++t) ASSERT_TRUE(stream->Write(FrameRequest(t)));
  stream->WritesDone();
  uint64_t last_sequence = 0, skipped = 0;
  int chunks = 0;
  int64_t last_ts = 0;
  while (stream->Read(&response)) {
    ASSERT_TRUE(response.has_chunk());
    const mdf::v1::ActionChunk& chunk = response.chunk();
    EXPECT_EQ(chunk.sequence(), last_sequence + 1);
    last_sequence = chunk.sequence();
    EXPECT_EQ(chunk.actions_size(), 2);
    EXPECT_EQ(chunk.model().version(), 1);
    EXPECT_GT(chunk.observation_timestamp_ns(), last_ts);
    last_ts = chunk.observation_timestamp_ns();
    skipped += chunk.frames_skipped();
    ++chunks;
  }
  EXPECT_TRUE(stream->Finish().ok());
  // The newest frame is always answered; the others were skipped.
  EXPECT_EQ(last_ts, TestFrame(kFrames - 1).timestamp_ns());
  EXPECT_EQ(chunks + static_cast<int>(skipped), kFrames);
  EXPECT_LT(chunks, kFrames);
}

mdf::v1::ControlRequest HistoryFrameRequest(int t) {
  mdf::v1::ControlRequest r;
  *r.mutable_history_frame() = TestFrame(t);
  return r;
}

// Reads chunks until the server ends the stream; returns them.
std::vector<mdf::v1::ActionChunk> DrainChunks(Stream& stream) {
  std::vector<mdf::v1::ActionChunk> chunks;
  mdf::v1::ControlResponse response;
  while (stream.Read(&response)) {
    if (response.has_chunk()) chunks.push_back(response.chunk());
  }
  return chunks;
}

// Max |a - b| over two chunks' actions.
float MaxActionDiff(const mdf::v1::ActionChunk& a,
                    const mdf::v1::ActionChunk& b) {
  float diff = 0;
  for (int i = 0; i < a.actions_size(); ++i) {
    for (int d = 0; d < a.actions(i).values_size(); ++d) {
      diff = std::max(
          diff, std::abs(a.actions(i).values(d) - b.actions(i).values(d)));
    }
  }
  return diff;
}

TEST_F(GrpcServiceTest, StreamHistoryFramesEnterTheWindowWithoutChunks) {
  // One seeded h=3 session per frame script: (frame t, history only?).
  auto run = [&](const std::vector<std::pair<int, bool>>& script) {
    grpc::ClientContext ctx;
    std::unique_ptr<Stream> stream = server_->stub->StreamControl(&ctx);
    mdf::v1::ControlRequest open = OpenRequest(3, 2);
    open.mutable_open()->mutable_sampling()->set_seed(7);
    EXPECT_TRUE(stream->Write(open));
    mdf::v1::ControlResponse response;
    EXPECT_TRUE(stream->Read(&response));
    for (const auto& [t, history_only] : script) {
      EXPECT_TRUE(stream->Write(history_only ? HistoryFrameRequest(t)
                                             : FrameRequest(t)));
    }
    stream->WritesDone();
    std::vector<mdf::v1::ActionChunk> chunks = DrainChunks(*stream);
    EXPECT_TRUE(stream->Finish().ok());
    return chunks;
  };
  const auto a = run({{0, false}, {1, true}, {2, true}, {3, false}});
  // Frame 0's request is answered by the newest frame the session has when
  // it samples (0, 1 or 2, or superseded by frame 3); frame 3's is last.
  ASSERT_GE(a.size(), 1u);
  ASSERT_LE(a.size(), 2u);
  EXPECT_EQ(a.back().observation_timestamp_ns(), TestFrame(3).timestamp_ns());
  // Same window {1, 2, 3} reached with frame 0 history-only too: same chunk.
  const auto b = run({{0, true}, {1, true}, {2, true}, {3, false}});
  ASSERT_EQ(b.size(), 1u);
  EXPECT_EQ(b[0].frames_skipped(), 0u);
  EXPECT_EQ(MaxActionDiff(a.back(), b[0]), 0.0f);
  // Other history frames, same decision frame: the history was used.
  const auto c = run({{0, true}, {10, true}, {11, true}, {3, false}});
  ASSERT_EQ(c.size(), 1u);
  EXPECT_GT(MaxActionDiff(b[0], c[0]), 1e-6f);
}

TEST_F(GrpcServiceTest, StreamRequestFollowedByHistoryFramesIsAnswered) {
  // A robot that keeps sending its observations while it waits: the frames
  // queued behind a request while the engine is busy must not cancel it.
  testing::WriteTestModel(repo_.path(), "tiny", 2, /*seed=*/3,
                          testing::SlowTestConfig());
  server_ =
      std::make_unique<TestServer>(testing::LoopbackOptions(repo_.path()));
  grpc::ClientContext ctx;
  std::unique_ptr<Stream> stream = server_->stub->StreamControl(&ctx);
  mdf::v1::ControlRequest open = OpenRequest(2, 2);
  open.mutable_open()->mutable_sampling()->set_steps(50);
  ASSERT_TRUE(stream->Write(open));
  mdf::v1::ControlResponse response;
  ASSERT_TRUE(stream->Read(&response));
  ASSERT_TRUE(stream->Write(FrameRequest(0)));  // Busy for ~50 steps.
  ASSERT_TRUE(stream->Write(FrameRequest(1)));  // Waits behind frame 0.
  for (int t = 2; t < 5; ++t) {
    ASSERT_TRUE(stream->Write(HistoryFrameRequest(t)));
  }
  stream->WritesDone();
  const std::vector<mdf::v1::ActionChunk> chunks = DrainChunks(*stream);
  EXPECT_TRUE(stream->Finish().ok());
  ASSERT_FALSE(chunks.empty());
  // The last request is answered, with the newest observation.
  EXPECT_EQ(chunks.back().observation_timestamp_ns(),
            TestFrame(4).timestamp_ns());
}

// The chunks of a seeded session (h = 2, H = 2) over one frame, its options
// changed by `edit`.
std::vector<mdf::v1::ActionChunk> OneFrameSession(
    mdf::v1::MdfService::Stub& stub,
    const std::function<void(mdf::v1::SessionOptions*)>& edit) {
  grpc::ClientContext ctx;
  std::unique_ptr<Stream> stream = stub.StreamControl(&ctx);
  mdf::v1::ControlRequest open = OpenRequest(2, 2);
  open.mutable_open()->mutable_sampling()->set_seed(7);
  edit(open.mutable_open());
  EXPECT_TRUE(stream->Write(open));
  mdf::v1::ControlResponse response;
  EXPECT_TRUE(stream->Read(&response));
  EXPECT_TRUE(stream->Write(FrameRequest(0)));
  stream->WritesDone();
  std::vector<mdf::v1::ActionChunk> chunks = DrainChunks(*stream);
  EXPECT_TRUE(stream->Finish().ok());
  return chunks;
}

TEST_F(GrpcServiceTest, StreamEstimateStateSamplesTheHistoryFullCloud) {
  // Same frames and seed; only the role of the history pcd_full cells
  // differs (discard vs target), which must change the sampled actions.
  auto run = [&](bool estimate) {
    return OneFrameSession(*server_->stub, [&](mdf::v1::SessionOptions* o) {
      o->set_estimate_state(estimate);
    });
  };
  const std::vector<mdf::v1::ActionChunk> with = run(true);
  const std::vector<mdf::v1::ActionChunk> without = run(false);
  const std::vector<mdf::v1::ActionChunk> again = run(true);
  ASSERT_EQ(with.size(), 1u);
  ASSERT_EQ(without.size(), 1u);
  ASSERT_EQ(again.size(), 1u);
  EXPECT_GT(MaxActionDiff(with[0], without[0]), 1e-6f);
  // Seeded: the difference is the roles, not noise.
  EXPECT_EQ(MaxActionDiff(with[0], again[0]), 0.0f);
}

TEST_F(GrpcServiceTest, StreamConditionLevelShowsTheCloudNoised) {
  // Same frames and seed; only the level at which the history pcd_partial
  // is shown differs, which must change the sampled actions.
  auto run = [&](int level) {
    return OneFrameSession(*server_->stub, [&](mdf::v1::SessionOptions* o) {
      if (level == 0) return;
      mdf::v1::ConditionLevel* l = o->add_condition_levels();
      l->set_modality("pcd_partial");
      l->set_level(level);
    });
  };
  const std::vector<mdf::v1::ActionChunk> noised = run(400);
  const std::vector<mdf::v1::ActionChunk> clean = run(0);
  const std::vector<mdf::v1::ActionChunk> again = run(400);
  ASSERT_EQ(noised.size(), 1u);
  ASSERT_EQ(clean.size(), 1u);
  ASSERT_EQ(again.size(), 1u);
  EXPECT_GT(MaxActionDiff(noised[0], clean[0]), 1e-6f);
  EXPECT_EQ(MaxActionDiff(noised[0], again[0]), 0.0f);
}

TEST_F(GrpcServiceTest, StreamSamplingUpdateAppliesToLaterFrames) {
  // Seeded h = 2 sessions over frames 0 and 1, each chunk awaited before the
  // next frame; `update` (if set) is sent between the two frames.
  auto run = [&](int open_samples, std::optional<int> update) {
    grpc::ClientContext ctx;
    std::unique_ptr<Stream> stream = server_->stub->StreamControl(&ctx);
    mdf::v1::ControlRequest open = OpenRequest(2, 2);
    open.mutable_open()->mutable_sampling()->set_seed(7);
    open.mutable_open()->mutable_sampling()->set_num_samples(open_samples);
    EXPECT_TRUE(stream->Write(open));
    std::vector<mdf::v1::ActionChunk> chunks;
    mdf::v1::ControlResponse response;
    EXPECT_TRUE(stream->Read(&response));
    EXPECT_TRUE(stream->Write(FrameRequest(0)));
    EXPECT_TRUE(stream->Read(&response));
    chunks.push_back(response.chunk());
    if (update.has_value()) {
      mdf::v1::ControlRequest u;
      *u.mutable_sampling() = open.open().sampling();
      u.mutable_sampling()->set_num_samples(*update);
      EXPECT_TRUE(stream->Write(u));
    }
    EXPECT_TRUE(stream->Write(FrameRequest(1)));
    stream->WritesDone();
    for (auto& c : DrainChunks(*stream)) chunks.push_back(std::move(c));
    EXPECT_TRUE(stream->Finish().ok());
    return chunks;
  };
  const auto single = run(0, std::nullopt);
  const auto consensus = run(3, std::nullopt);
  const auto switched = run(0, 3);
  const auto back = run(3, 0);
  ASSERT_EQ(single.size(), 2u);
  ASSERT_EQ(consensus.size(), 2u);
  ASSERT_EQ(switched.size(), 2u);
  ASSERT_EQ(back.size(), 2u);
  EXPECT_GT(MaxActionDiff(single[1], consensus[1]), 1e-6f);
  // The chunk before the update keeps the open options, the one after it
  // takes the new ones, with the same seeds as a session opened with them.
  EXPECT_EQ(MaxActionDiff(switched[0], single[0]), 0.0f);
  EXPECT_EQ(MaxActionDiff(switched[1], consensus[1]), 0.0f);
  EXPECT_EQ(MaxActionDiff(back[0], consensus[0]), 0.0f);
  EXPECT_EQ(MaxActionDiff(back[1], single[1]), 0.0f);

  // An invalid update ends the session, naming the field.
  grpc::ClientContext ctx;
  std::unique_ptr<Stream> stream = server_->stub->StreamControl(&ctx);
  ASSERT_TRUE(stream->Write(OpenRequest(2, 2)));
  mdf::v1::ControlResponse response;
  ASSERT_TRUE(stream->Read(&response));
  mdf::v1::ControlRequest u;
  u.mutable_sampling()->set_num_samples(65);
  ASSERT_TRUE(stream->Write(u));
  while (stream->Read(&response)) {
  }
  const grpc::Status s = stream->Finish();
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(s.error_message(),
              HasSubstr("sampling.num_samples: must be in [0, 64] (0 = one "
                        "sample), got 65"));
}

TEST_F(GrpcServiceTest, StreamDisconnectAndIdleTimeoutReapTheSession) {
  {
    grpc::ClientContext ctx;
    std::unique_ptr<Stream> stream = server_->stub->StreamControl(&ctx);
    ASSERT_TRUE(stream->Write(OpenRequest(2, 2)));
    mdf::v1::ControlResponse response;
    ASSERT_TRUE(stream->Read(&response));
    ASSERT_TRUE(stream->Write(FrameRequest(0)));
    ASSERT_TRUE(stream->Read(&response));
    EXPECT_EQ(server_->server->sessions().size(), 1);
    ctx.TryCancel();  // The robot drops off.
    stream->Finish().IgnoreError();
  }
  for (int i = 0; i < 100 && server_->server->sessions().size() > 0; ++i) {
    absl::SleepFor(absl::Milliseconds(10));
  }
  EXPECT_EQ(server_->server->sessions().size(), 0);

  grpc::ClientContext ctx;
  std::unique_ptr<Stream> stream = server_->stub->StreamControl(&ctx);
  ASSERT_TRUE(stream->Write(OpenRequest(2, 2, /*idle_s=*/0.3)));
  mdf::v1::ControlResponse response;
  ASSERT_TRUE(stream->Read(&response));
  ASSERT_TRUE(stream->Write(FrameRequest(0)));
  ASSERT_TRUE(stream->Read(&response));
  EXPECT_TRUE(response.has_chunk());
  const absl::Time start = absl::Now();
  EXPECT_FALSE(stream->Read(&response));  // Ends when reaped.
  const grpc::Status status = stream->Finish();
  EXPECT_EQ(status.error_code(), grpc::StatusCode::DEADLINE_EXCEEDED);
  EXPECT_THAT(status.error_message(), HasSubstr("reaped"));
  EXPECT_LT(absl::Now() - start, absl::Seconds(2));
  for (int i = 0; i < 100 && server_->server->sessions().size() > 0; ++i) {
    absl::SleepFor(absl::Milliseconds(10));
  }
  EXPECT_EQ(server_->server->sessions().size(), 0);
}

TEST_F(GrpcServiceTest, StreamRejectsBadOptionsAndBadFrames) {
  {
    grpc::ClientContext ctx;
    std::unique_ptr<Stream> stream = server_->stub->StreamControl(&ctx);
    mdf::v1::ControlRequest open = OpenRequest(4, 4);
    ASSERT_TRUE(stream->Write(open));
    mdf::v1::ControlResponse response;
    EXPECT_FALSE(stream->Read(&response));
    const grpc::Status s = stream->Finish();
    EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
    EXPECT_THAT(s.error_message(), HasSubstr("open.horizon"));
  }
  {
    grpc::ClientContext ctx;
    std::unique_ptr<Stream> stream = server_->stub->StreamControl(&ctx);
    mdf::v1::ControlRequest open = OpenRequest(2, 2);
    open.mutable_open()->add_absent_modalities("wrench");
    mdf::v1::ConditionLevel* l = open.mutable_open()->add_condition_levels();
    l->set_modality("wrench");
    l->set_level(100);
    ASSERT_TRUE(stream->Write(open));
    mdf::v1::ControlResponse response;
    EXPECT_FALSE(stream->Read(&response));
    const grpc::Status s = stream->Finish();
    EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
    EXPECT_THAT(s.error_message(),
                HasSubstr("open.condition_levels[0].modality: 'wrench' is in "
                          "open.absent_modalities"));
  }
  grpc::ClientContext ctx;
  std::unique_ptr<Stream> stream = server_->stub->StreamControl(&ctx);
  mdf::v1::ControlRequest open = OpenRequest(2, 2);
  open.mutable_open()->add_absent_modalities("wrench");
  ASSERT_TRUE(stream->Write(open));
  mdf::v1::ControlResponse response;
  ASSERT_TRUE(stream->Read(&response));
  ASSERT_TRUE(stream->Write(FrameRequest(0)));  // Carries a wrench.
  while (stream->Read(&response)) {
  }
  const grpc::Status s = stream->Finish();
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(s.error_message(), HasSubstr("declared absent"));
}

// ---- Model lifecycle ------------------------------------------------------

TEST_F(GrpcServiceTest, HotReloadUnderLoadFailsNoRequest) {
  std::atomic<bool> stop{false};
  std::atomic<int> failures{0}, calls{0}, on_v2{0};
  std::vector<std::thread> clients;
  for (int c = 0; c < 4; ++c) {
    clients.emplace_back([&, c] {
      while (!stop) {
        mdf::v1::SampleActionsResponse response;
        const grpc::Status s = server_->stub->SampleActions(
            Ctx().get(), PolicyRequest(2, 2, c), &response);
        ++calls;
        if (!s.ok()) ++failures;
        if (response.model().version() == 2) ++on_v2;
      }
    });
  }
  absl::SleepFor(absl::Milliseconds(100));
  testing::WriteTestModel(repo_.path(), "tiny", 2, /*seed=*/12);
  mdf::v1::ReloadModelsResponse reload;
  ASSERT_TRUE(server_->admin
                  ->ReloadModels(testing::AdminCtx().get(),
                                 mdf::v1::ReloadModelsRequest(), &reload)
                  .ok());
  ASSERT_EQ(reload.models_size(), 1);
  EXPECT_EQ(reload.models(0).serving().version(), 2);
  EXPECT_EQ(reload.models(0).last_error(), "");
  absl::SleepFor(absl::Milliseconds(100));
  stop = true;
  for (auto& t : clients) t.join();
  EXPECT_GT(calls.load(), 10);
  EXPECT_EQ(failures.load(), 0);
  EXPECT_GT(on_v2.load(), 0);
}

TEST_F(GrpcServiceTest, CorruptNewVersionKeepsTheOldOneServing) {
  MdfServerOptions options = testing::LoopbackOptions(repo_.path());
  options.metrics_address = "127.0.0.1:0";
  server_ = std::make_unique<TestServer>(options);
  const std::string good = testing::WriteTestModel(repo_.path(), "tiny", 2);
  std::string bytes = *ReadFileBytes(good);
  bytes.resize(bytes.size() / 2);  // Truncated tensor data.
  const std::string dir = repo_.path() + "/tiny/3";
  std::filesystem::create_directories(dir);
  ASSERT_TRUE(WriteFileBytes(dir + "/model.safetensors", bytes).ok());
  mdf::v1::ReloadModelsResponse reload;
  ASSERT_TRUE(server_->admin
                  ->ReloadModels(testing::AdminCtx().get(),
                                 mdf::v1::ReloadModelsRequest(), &reload)
                  .ok());
  EXPECT_EQ(reload.models(0).serving().version(), 1);
  EXPECT_EQ(reload.models(0).last_attempted_version(), 3);
  EXPECT_FALSE(reload.models(0).last_error().empty());
  mdf::v1::SampleActionsResponse response;
  ASSERT_TRUE(
      server_->stub
          ->SampleActions(Ctx().get(), PolicyRequest(2, 2, 1), &response)
          .ok());
  EXPECT_EQ(response.model().version(), 1);
  mdf::v1::ListModelsResponse list;
  ASSERT_TRUE(server_->admin
                  ->ListModels(testing::AdminCtx().get(),
                               mdf::v1::ListModelsRequest(), &list)
                  .ok());
  EXPECT_FALSE(list.models(0).last_error().empty());
  const std::string metrics =
      testing::HttpGet(server_->server->metrics_port(), "/metrics");
  EXPECT_THAT(metrics, HasSubstr("mdf_model_load_failing{model=\"tiny\"} 1"));
}

// Parses Prometheus text into name{labels} -> value.
std::map<std::string, double> ParseMetrics(const std::string& text) {
  std::map<std::string, double> out;
  for (absl::string_view line : absl::StrSplit(text, '\n')) {
    if (line.empty() || line[0] == '#') continue;
    const size_t space = line.rfind(' ');
    if (space == absl::string_view::npos) continue;
    double v = 0;
    if (absl::SimpleAtod(line.substr(space + 1), &v)) {
      out[std::string(line.substr(0, space))] = v;
    }
  }
  return out;
}

TEST_F(GrpcServiceTest, MetricsAreScrapedOverHttpAndParse) {
  MdfServerOptions options = testing::LoopbackOptions(repo_.path());
  options.metrics_address = "127.0.0.1:0";
  server_ = std::make_unique<TestServer>(options);
  mdf::v1::SampleActionsResponse response;
  ASSERT_TRUE(
      server_->stub
          ->SampleActions(Ctx().get(), PolicyRequest(2, 2, 1), &response)
          .ok());
  mdf::v1::SampleActionsRequest bad = PolicyRequest(2, 2, 1);
  bad.set_horizon(0);
  server_->stub->SampleActions(Ctx().get(), bad, &response).error_code();
  const std::string text =
      testing::HttpGet(server_->server->metrics_port(), "/metrics");
  ASSERT_FALSE(text.empty());
  const std::map<std::string, double> m = ParseMetrics(text);
  EXPECT_EQ(m.at("mdf_request_duration_seconds_count{code=\"OK\",rpc="
                 "\"SampleActions\"}"),
            1);
  EXPECT_EQ(m.at("mdf_request_duration_seconds_count{code=\"INVALID_ARGUMENT\","
                 "rpc=\"SampleActions\"}"),
            1);
  EXPECT_EQ(m.at("mdf_request_duration_seconds_bucket{code=\"OK\",rpc="
                 "\"SampleActions\",le=\"+Inf\"}"),
            1);
  EXPECT_GE(m.at("mdf_forward_duration_seconds_count"), 8);
  EXPECT_GE(m.at("mdf_batch_windows_count"), 8);
  EXPECT_EQ(m.at("mdf_inflight_requests"), 0);
  EXPECT_EQ(m.at("mdf_stream_sessions"), 0);
  EXPECT_EQ(m.at("mdf_model_load_total{model=\"tiny\",result=\"success\"}"), 1);
  bool info = false;
  for (const auto& [k, v] : m) {
    if (k.rfind("mdf_model_info{", 0) == 0) {
      info = true;
      EXPECT_THAT(k, HasSubstr("version=\"1\""));
    }
  }
  EXPECT_TRUE(info);
  // The test server runs the default fp32 weights.
  bool kernels = false;
  for (const auto& [k, v] : m) {
    if (k.rfind("mdf_engine_kernels{", 0) == 0) {
      kernels = true;
      EXPECT_THAT(k, HasSubstr("weight_precision=\"fp32\""));
      EXPECT_THAT(k, HasSubstr("kernels=\"fp32-"));
      EXPECT_EQ(v, 1);
    }
  }
  EXPECT_TRUE(kernels);
  EXPECT_TRUE(m.count("mdf_queue_wait_seconds_bucket{le=\"0.001\"}"));
}

TEST_F(GrpcServiceTest, HealthIsNotServingUntilAModelLoadsAndWhileDraining) {
  using client::ServingStatus;
  testing::TempDir empty;
  MdfServerOptions options = testing::LoopbackOptions(empty.path());
  options.models.model_name = "late";
  TestServer server(options);
  const auto check = [&](const std::string& service) {
    absl::StatusOr<ServingStatus> s =
        client::CheckHealth(server.channel, service, absl::Seconds(5));
    return s.ok() ? *s : ServingStatus::kUnknown;
  };
  EXPECT_EQ(check(""), ServingStatus::kNotServing);
  EXPECT_EQ(check("mdf.v1.MdfService"), ServingStatus::kNotServing);
  // Liveness does not depend on the model (Kubernetes must not restart a
  // server that is still loading).
  EXPECT_EQ(check(kLivenessHealthService), ServingStatus::kServing);
  mdf::v1::SampleActionsResponse response;
  EXPECT_EQ(
      server.stub->SampleActions(Ctx().get(), PolicyRequest(2, 2, 1), &response)
          .error_code(),
      grpc::StatusCode::UNAVAILABLE);

  testing::WriteTestModel(empty.path(), "late", 1, 3,
                          testing::SlowTestConfig());
  mdf::v1::ReloadModelsResponse reload;
  ASSERT_TRUE(server.admin
                  ->ReloadModels(testing::AdminCtx().get(),
                                 mdf::v1::ReloadModelsRequest(), &reload)
                  .ok());
  EXPECT_EQ(check(""), ServingStatus::kServing);
  EXPECT_EQ(check("mdf.v1.MdfService"), ServingStatus::kServing);

  // Drain with long requests in flight: NOT_SERVING, new calls UNAVAILABLE,
  // the in-flight calls still complete.
  mdf::v1::SampleActionsRequest slow = PolicyRequest(3, 3, 1);
  slow.mutable_sampling()->set_steps(1000);
  constexpr int kInFlight = 4;
  std::vector<grpc::Status> slow_status(kInFlight);
  std::vector<std::thread> in_flight;
  for (int i = 0; i < kInFlight; ++i) {
    in_flight.emplace_back([&, i] {
      mdf::v1::SampleActionsResponse r;
      slow_status[i] = server.stub->SampleActions(Ctx().get(), slow, &r);
    });
  }
  while (server.server->core().jobs_in_flight() < kInFlight) {
    absl::SleepFor(absl::Milliseconds(1));
  }
  std::thread drain(
      [&] { server.server->Shutdown(absl::Now() + absl::Seconds(10)); });
  while (!server.server->core().draining()) {
    absl::SleepFor(absl::Milliseconds(1));
  }
  absl::SleepFor(absl::Milliseconds(5));
  EXPECT_GT(server.server->core().jobs_in_flight(), 0);
  EXPECT_EQ(check(""), ServingStatus::kNotServing);
  EXPECT_EQ(check(kLivenessHealthService), ServingStatus::kServing);
  EXPECT_EQ(
      server.stub->SampleActions(Ctx().get(), PolicyRequest(2, 2, 1), &response)
          .error_code(),
      grpc::StatusCode::UNAVAILABLE);
  for (auto& t : in_flight) t.join();
  drain.join();
  for (const grpc::Status& s : slow_status) {
    EXPECT_TRUE(s.ok()) << s.error_message();
  }
}

TEST_F(GrpcServiceTest, HealthWatchStreamsEveryChangeUntilShutdown) {
  using grpc::health::v1::HealthCheckRequest;
  using grpc::health::v1::HealthCheckResponse;
  testing::TempDir empty;
  MdfServerOptions options = testing::LoopbackOptions(empty.path());
  options.models.model_name = "late";
  TestServer server(options);
  auto health = grpc::health::v1::Health::NewStub(server.channel);
  struct Watcher {
    grpc::ClientContext ctx;  // No deadline: a watch lasts.
    std::unique_ptr<grpc::ClientReader<HealthCheckResponse>> reader;
    // The next status sent, or -1 once the stream ended.
    int Next() {
      HealthCheckResponse response;
      return reader->Read(&response) ? response.status() : -1;
    }
  };
  const auto watch = [&](const std::string& service) {
    auto w = std::make_unique<Watcher>();
    HealthCheckRequest request;
    request.set_service(service);
    w->reader = health->Watch(&w->ctx, request);
    return w;
  };
  std::unique_ptr<Watcher> ready = watch("mdf.v1.MdfService");
  std::unique_ptr<Watcher> live = watch(kLivenessHealthService);
  std::unique_ptr<Watcher> unknown = watch("no.such.Service");
  EXPECT_EQ(ready->Next(), HealthCheckResponse::NOT_SERVING);
  EXPECT_EQ(live->Next(), HealthCheckResponse::SERVING);
  EXPECT_EQ(unknown->Next(), HealthCheckResponse::SERVICE_UNKNOWN);
  EXPECT_EQ(server.server->health().watches(), 3);
  // Check answers NOT_FOUND for a service the server does not know.
  HealthCheckRequest request;
  request.set_service("no.such.Service");
  HealthCheckResponse checked;
  const grpc::Status not_found = health->Check(Ctx().get(), request, &checked);
  EXPECT_EQ(not_found.error_code(), grpc::StatusCode::NOT_FOUND);
  EXPECT_THAT(not_found.error_message(), HasSubstr("no.such.Service"));

  // A model arrives: readiness turns SERVING; liveness does not change, so
  // it is not sent again.
  testing::WriteTestModel(empty.path(), "late", 1, 3,
                          testing::SlowTestConfig());
  mdf::v1::ReloadModelsResponse reload;
  ASSERT_TRUE(server.admin
                  ->ReloadModels(testing::AdminCtx().get(),
                                 mdf::v1::ReloadModelsRequest(), &reload)
                  .ok());
  EXPECT_EQ(ready->Next(), HealthCheckResponse::SERVING);

  // Shutdown: NOT_SERVING everywhere, then the streams end UNAVAILABLE
  // without holding the shutdown to its deadline.
  const absl::Time start = absl::Now();
  std::thread shutdown(
      [&] { server.server->Shutdown(absl::Now() + absl::Seconds(20)); });
  EXPECT_EQ(ready->Next(), HealthCheckResponse::NOT_SERVING);
  EXPECT_EQ(ready->Next(), -1);
  EXPECT_EQ(live->Next(), HealthCheckResponse::NOT_SERVING);
  EXPECT_EQ(live->Next(), -1);
  EXPECT_EQ(unknown->Next(), -1);
  for (Watcher* w : {ready.get(), live.get(), unknown.get()}) {
    const grpc::Status ended = w->reader->Finish();
    EXPECT_EQ(ended.error_code(), grpc::StatusCode::UNAVAILABLE)
        << ended.error_message();
    EXPECT_THAT(ended.error_message(), HasSubstr("shutting down"));
  }
  shutdown.join();
  EXPECT_LT(absl::Now() - start, absl::Seconds(10));
}

TEST_F(GrpcServiceTest, ReflectionListsTheServices) {
  MdfServerOptions options = testing::LoopbackOptions(repo_.path());
  options.reflection = true;
  TestServer reflected(options);
  // ServerReflectionRequest{list_services: ""} (field 7), sent as one message
  // on the bidi method; the server answers with one response and ends.
  const std::string request_bytes("\x3a\x00", 2);
  grpc::Slice slice(request_bytes);
  grpc::ByteBuffer request(&slice, 1);
  grpc::ByteBuffer response;
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
  grpc::GenericStub stub(reflected.channel);
  absl::Notification done;
  grpc::Status status;
  stub.UnaryCall(&ctx,
                 "/grpc.reflection.v1alpha.ServerReflection/"
                 "ServerReflectionInfo",
                 grpc::StubOptions(), &request, &response, [&](grpc::Status s) {
                   status = std::move(s);
                   done.Notify();
                 });
  done.WaitForNotification();
  ASSERT_TRUE(status.ok()) << status.error_message();
  std::vector<grpc::Slice> slices;
  ASSERT_TRUE(response.Dump(&slices).ok());
  std::string bytes;
  for (const grpc::Slice& piece : slices) {
    bytes.append(reinterpret_cast<const char*>(piece.begin()), piece.size());
  }
  EXPECT_THAT(bytes, HasSubstr("mdf.v1.MdfService"));
  EXPECT_THAT(bytes, HasSubstr("mdf.v1.MdfAdmin"));
  EXPECT_THAT(bytes, HasSubstr("grpc.health.v1.Health"));
}

TEST_F(GrpcServiceTest, BearerTokenIsRequiredWhenConfigured) {
  MdfServerOptions options = testing::LoopbackOptions(repo_.path());
  options.service.auth_token = "s3cret";
  TestServer secured(options);
  mdf::v1::ModelInfo info;
  EXPECT_EQ(
      secured.stub
          ->GetModelInfo(Ctx().get(), mdf::v1::GetModelInfoRequest(), &info)
          .error_code(),
      grpc::StatusCode::UNAUTHENTICATED);
  auto ctx = Ctx();
  ctx->AddMetadata("authorization", "Bearer s3cret");
  EXPECT_TRUE(
      secured.stub
          ->GetModelInfo(ctx.get(), mdf::v1::GetModelInfoRequest(), &info)
          .ok());
}

}  // namespace
}  // namespace mdf::serving
