// Offline evaluations (Table 2 and the state-estimation figure): the wire
// conventions of recorded windows, the metrics, the injections, and both
// studies end to end against a real loopback server on a tiny random model.
#include "sim_client/offline_eval.h"

#include <cstring>
#include <filesystem>

#include "absl/strings/str_cat.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "tests/server/grpc_test_util.h"
#include "tests/sim_client/cell_test_model.h"

namespace mdf::sim {
namespace {

using ::testing::DoubleNear;

// A recorded episode with distinguishable values per frame.
EpisodeRecord MakeEpisode(int length, int points, uint64_t seed) {
  EpisodeRecord e;
  e.seed = seed;
  e.success = true;
  e.length = length;
  e.num_points = points;
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<float> u(-0.05f, 0.05f);
  for (int i = 0; i < length; ++i) {
    for (int p = 0; p < points; ++p) {
      const float xyz[3] = {0.55f + u(rng), u(rng), 0.03f + 0.3f * u(rng)};
      e.pcd_partial.insert(e.pcd_partial.end(), xyz, xyz + 3);
      const float full[3] = {xyz[0], xyz[1], xyz[2] - 0.01f};
      e.pcd_full.insert(e.pcd_full.end(), full, full + 3);
    }
    for (int k = 0; k < 6; ++k) e.wrench.push_back(0.1f * i + k + u(rng));
    for (int k = 0; k < kProprioDim; ++k) e.proprio.push_back(0.01f * i + k);
    for (int k = 0; k < 6; ++k) e.actions.push_back(100.0f * i + k);
    e.rewards.push_back(1000.0f + i);
    e.dones.push_back(i + 1 == length);
  }
  return e;
}

pointcloud::PointMatrix Cloud(const mdf::v1::PointCloud& c) {
  pointcloud::PointMatrix m(c.num_points(), 3);
  std::memcpy(m.data(), c.xyz().data(), c.xyz().size());
  return m;
}

TEST(DemoWindowTest, FramesCarryThePreviousActionAndTheRewardOfTheirState) {
  const EpisodeRecord e = MakeEpisode(6, 4, 1);
  absl::StatusOr<std::vector<mdf::v1::Frame>> w = DemoWindow(e, 2, 3, true);
  ASSERT_TRUE(w.ok()) << w.status();
  ASSERT_EQ(w->size(), 3u);
  for (int t = 0; t < 3; ++t) {
    const int i = 2 + t;
    const mdf::v1::Frame& f = (*w)[t];
    EXPECT_EQ(f.action().values(0), 100.0f * (i - 1));  // actions[i-1]
    EXPECT_EQ(f.reward(), 1000.0f + (i - 1));           // rewards[i-1]
    EXPECT_EQ(f.proprio().values_size(), kProprioDim);
    EXPECT_EQ(f.pcd_partial().num_points(), 4u);
    EXPECT_EQ(0, std::memcmp(f.pcd_partial().xyz().data(),
                             e.pcd_partial.data() + i * 4 * 3, 4 * 3 * 4));
    EXPECT_TRUE(f.has_pcd_full());
  }
  EXPECT_FALSE(DemoWindow(e, 0, 3, false).ok());  // start 0 has no action
  EXPECT_FALSE(DemoWindow(e, 4, 3, false).ok());  // runs past the end
  EXPECT_FALSE((*DemoWindow(e, 1, 2, false))[0].has_pcd_full());
}

TEST(ChamferDistanceTest, ZeroForIdenticalAndShiftForATranslatedPoint) {
  pointcloud::PointMatrix a(1, 3), b(1, 3);
  a << 0, 0, 0;
  b << 0.003f, 0.004f, 0;
  EXPECT_DOUBLE_EQ(ChamferDistance(a, a), 0.0);
  EXPECT_THAT(ChamferDistance(a, b), DoubleNear(0.005, 1e-7));
  pointcloud::PointMatrix c(2, 3);
  c << 0, 0, 0, 1, 0, 0;  // one exact match, one point 1 m away
  EXPECT_THAT(ChamferDistance(a, c), DoubleNear(0.5 * (0.0 + 0.5), 1e-7));
}

TEST(InjectionTest, CloudOutliersReplaceTheFractionInsideTheBoundingBox) {
  const EpisodeRecord e = MakeEpisode(3, 100, 2);
  mdf::v1::Frame f = (*DemoWindow(e, 1, 1, false))[0];
  const pointcloud::PointMatrix before = Cloud(f.pcd_partial());
  std::mt19937_64 rng(3);
  InjectCloudOutliers(f, 0.2, rng);
  const pointcloud::PointMatrix after = Cloud(f.pcd_partial());
  ASSERT_EQ(after.rows(), 100);
  int changed = 0;
  for (int i = 0; i < 100; ++i) changed += !(after.row(i) == before.row(i));
  EXPECT_EQ(changed, 20);
  const Eigen::RowVector3f lo = before.colwise().minCoeff();
  const Eigen::RowVector3f hi = before.colwise().maxCoeff();
  for (int i = 0; i < 100; ++i) {
    for (int k = 0; k < 3; ++k) {
      EXPECT_GE(after(i, k), lo[k]);
      EXPECT_LE(after(i, k), hi[k]);
    }
  }
  mdf::v1::Frame g = f;
  InjectWrenchNoise(g, {1, 1, 1, 0, 0, 0}, rng);
  EXPECT_NE(g.wrench().fx(), f.wrench().fx());
  EXPECT_EQ(g.wrench().tx(), f.wrench().tx());  // sigma 0: untouched
}

class OfflineEvalServerTest : public ::testing::Test {
 protected:
  void SetUp() override {
    serving::testing::WriteTestModel(repo_.path(), "cell_tiny", 1, 5,
                                     CellModelConfig());
    server_ = std::make_unique<serving::testing::TestServer>(
        serving::testing::LoopbackOptions(repo_.path()));
    client::ClientOptions options;
    options.target = absl::StrCat("127.0.0.1:", server_->server->grpc_port());
    auto client = client::MdfClient::Connect(options);
    ASSERT_TRUE(client.ok()) << client.status();
    client_ = *std::move(client);
    for (uint64_t s = 0; s < 3; ++s)
      episodes_.push_back(MakeEpisode(12, 512, s));
  }

  serving::testing::TempDir repo_;
  std::unique_ptr<serving::testing::TestServer> server_;
  std::unique_ptr<client::MdfClient> client_;
  std::vector<EpisodeRecord> episodes_;
};

TEST_F(OfflineEvalServerTest, AnomalyStudyScoresEveryMethodAndType) {
  AnomalyEvalOptions o;
  o.windows = 4;
  o.window_length = 6;  // the tiny model's t_max
  o.reconstruction_steps = 2;
  o.draws = 1;
  absl::StatusOr<nlohmann::json> r = RunAnomalyEval(*client_, episodes_, o);
  ASSERT_TRUE(r.ok()) << r.status();
  for (const char* method : {"sweeping", "global", "reconstruction"}) {
    for (const char* type : {"point_cloud", "wrench"}) {
      const nlohmann::json& v = (*r)["results"][method][type];
      EXPECT_EQ(v["windows"], 2) << method << " " << type;
      const double time = v["time_accuracy"], both = v["time_mod_accuracy"];
      EXPECT_GE(time, both);
      EXPECT_GE(both, 0.0);
      EXPECT_LE(time, 1.0);
    }
  }
  EXPECT_EQ((*r)["windows"].size(), 4u);
  EXPECT_EQ((*r)["windows"][0]["injected_modality"], "pcd_partial");
  EXPECT_EQ((*r)["windows"][1]["injected_modality"], "wrench");
  EXPECT_THAT((*r)["options"]["random_guess"].get<double>(),
              DoubleNear(1.0 / 36, 1e-12));
}

TEST_F(OfflineEvalServerTest, AnomalyStudySendsItsLevelsToTheServer) {
  AnomalyEvalOptions o;
  o.windows = 2;
  o.window_length = 6;
  o.draws = 1;
  o.reconstruction = false;
  o.levels = {5, 20};
  absl::StatusOr<nlohmann::json> r = RunAnomalyEval(*client_, episodes_, o);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ((*r)["options"]["levels"], nlohmann::json({5, 20}));
  // Level 0 is not a noise level: the server's validation answers, so the
  // levels did reach it.
  o.levels = {0};
  r = RunAnomalyEval(*client_, episodes_, o);
  EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument)
      << r.status();
}

TEST_F(OfflineEvalServerTest, StateStudyComparesDecodedEstimateWithPartial) {
  StateEvalOptions o;
  o.windows = 3;
  o.steps = 2;
  o.figure_png = (std::filesystem::temp_directory_path() /
                  absl::StrCat("mdf_state_", getpid(), ".png"))
                     .string();
  absl::StatusOr<nlohmann::json> r = RunStateEval(*client_, episodes_, o);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ((*r)["windows"].size(), 3u);
  EXPECT_GT((*r)["estimate_chamfer_m"]["mean"].get<double>(), 0.0);
  // The synthetic partial cloud is the full one shifted by 1 cm in z: every
  // nearest neighbour is at most 1 cm away, and not all are exact.
  const double partial = (*r)["partial_baseline_chamfer_m"]["mean"];
  EXPECT_GT(partial, 0.0);
  EXPECT_LE(partial, 0.01 + 1e-6);
  EXPECT_TRUE(std::filesystem::exists(o.figure_png));
  std::filesystem::remove(o.figure_png);
}

TEST_F(OfflineEvalServerTest, StateStudyReportsEveryBaselineAndTheHole) {
  StateEvalOptions o;
  o.windows = 2;
  o.steps = 2;
  // An exact autoencoder: the bound is the truth itself.
  o.autoencode = [](const pointcloud::PointMatrix& cloud,
                    uint64_t) -> absl::StatusOr<pointcloud::PointMatrix> {
    return cloud;
  };
  absl::StatusOr<StateBaselines> baselines =
      StateBaselines::Build(episodes_, 3, 0);
  ASSERT_TRUE(baselines.ok()) << baselines.status();
  o.baselines = &*baselines;
  o.hole_figure_png = (std::filesystem::temp_directory_path() /
                       absl::StrCat("mdf_state_hole_", getpid(), ".png"))
                          .string();
  absl::StatusOr<nlohmann::json> r = RunStateEval(*client_, episodes_, o);
  ASSERT_TRUE(r.ok()) << r.status();
  for (const char* m : {"estimate", "partial", "autoencoder", "mean_cloud",
                        "nearest_neighbour"}) {
    ASSERT_TRUE((*r)["methods"].contains(m)) << m;
    EXPECT_EQ((*r)["methods"][m]["chamfer_m"]["n"], 2u) << m;
  }
  EXPECT_EQ((*r)["methods"]["autoencoder"]["chamfer_m"]["mean"], 0.0);
  EXPECT_EQ((*r)["methods"]["autoencoder"]["fscore"]["mean"], 1.0);
  EXPECT_TRUE((*r)["hole"].contains("estimate_points_in_hole"));
  EXPECT_TRUE(std::filesystem::exists(o.hole_figure_png));
  std::filesystem::remove(o.hole_figure_png);
}

}  // namespace
}  // namespace mdf::sim
