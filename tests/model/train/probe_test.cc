// `mdf_train probe` on a dataset whose answer is known: the fixture (every
// point of both clouds below the fixture top) moves per frame, so the
// partial cloud's centroid predicts the hole exactly (R² = 1) and the mean
// predictor does not (R² ≈ 0); errors name the problem.
#include "model/train/probe.h"

#include <unistd.h>

#include <cmath>
#include <random>
#include <string>

#include "common/status_matchers.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "model/model_file.h"
#include "model/random_init.h"
#include "model/train/h5_dataset.h"

namespace mdf::train {
namespace {

using ::mdf::testing::IsOk;
using ::mdf::testing::StatusIs;
using ::testing::HasSubstr;

std::string TempPath(const std::string& name) {
  return ::testing::TempDir() + "/" + std::to_string(::getpid()) + "_" + name;
}

// L frames around a random hole (x, y) per frame. pcd_partial sees 8
// points of a square around the hole at z = 1 cm (symmetric: its centroid is
// the hole) plus 4 "arm" points high above. pcd_full holds the bore (12
// points on an 8 mm circle at z = 1.5 cm) and 4 wall points on one side of
// the fixture, 4 cm out, a random side per frame: the centroid of its low
// points is 1 cm off the hole.
Episode FixtureEpisode(const std::string& name, int L, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<float> hole(-0.05f, 0.05f);
  Episode e;
  e.name = name;
  e.num_samples = L;
  e.success = true;
  std::uniform_int_distribution<int> side(0, 3);
  constexpr int kBore = 12, kWall = 4, kFull = kBore + kWall, kPartial = 12;
  FloatArray full{{L, kFull, 3}, {}}, partial{{L, kPartial, 3}, {}};
  for (int t = 0; t < L; ++t) {
    const float hx = 0.55f + hole(rng), hy = hole(rng);
    for (int i = 0; i < kBore; ++i) {
      const float a = 2.0f * static_cast<float>(M_PI) * static_cast<float>(i) /
                      static_cast<float>(kBore);
      full.data.insert(full.data.end(), {hx + 0.008f * std::cos(a),
                                         hy + 0.008f * std::sin(a), 0.015f});
    }
    const int s = side(rng);
    for (int i = 0; i < kWall; ++i) {
      const float along = 0.02f * static_cast<float>(i) - 0.03f;
      const float across = (s % 2 == 0) ? 0.04f : -0.04f;
      const float dx = s < 2 ? across : along, dy = s < 2 ? along : across;
      full.data.insert(full.data.end(), {hx + dx, hy + dy, 0.01f});
    }
    // The first 8 fixture points (symmetric pairs keep the centroid on the
    // hole) and 4 arm points above the fixture top.
    for (int i = 0; i < kPartial; ++i) {
      if (i < 8) {
        const int j = i < 4 ? i : i + 8;  // rows 0 and 3 of the square
        const float dx = 0.01f * static_cast<float>(j % 4) - 0.015f;
        const float dy = 0.01f * static_cast<float>(j / 4) - 0.015f;
        partial.data.insert(partial.data.end(), {hx + dx, hy + dy, 0.01f});
      } else {
        partial.data.insert(partial.data.end(),
                            {0.5f + 0.01f * static_cast<float>(i), 0.0f, 0.2f});
      }
    }
  }
  e.obs["pcd_full"] = std::move(full);
  e.obs["pcd_partial"] = std::move(partial);
  e.actions = {{L, 2}, std::vector<float>(static_cast<size_t>(L) * 2, 0.0f)};
  e.rewards.assign(L, 0.0f);
  e.dones.assign(L, 0);
  e.dones.back() = 1;
  return e;
}

class ProbeTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    data_ = TempPath("probe.h5");
    auto writer = H5DatasetWriter::Create(data_, "{}", "[]");
    ASSERT_THAT(writer, IsOk());
    std::vector<std::string> train, valid;
    for (int i = 0; i < 6; ++i) {
      const std::string name = "demo_" + std::to_string(i);
      ASSERT_THAT((*writer)->WriteEpisode(FixtureEpisode(name, 20, i + 1)),
                  IsOk());
      (i < 4 ? train : valid).push_back(name);
    }
    ASSERT_THAT((*writer)->Close(train, valid), IsOk());
    // TinyConfig: pcd_partial (4-D latent), wrench, action; random weights.
    model_ = TempPath("probe_model.safetensors");
    const ModelConfig config = TinyConfig();
    ASSERT_THAT(WriteModelFile(model_, config, RandomWeights(config, 2)),
                IsOk());
  }

  static ProbeOptions Options() {
    ProbeOptions o;
    o.model_path = model_;
    o.data_path = data_;
    o.stride = 1;
    o.fixture_top_z = 0.03f;
    return o;
  }

  static std::string data_, model_;
};
std::string ProbeTest::data_, ProbeTest::model_;

TEST_F(ProbeTest, CentroidOfAVisibleFixturePredictsTheHoleExactly) {
  absl::StatusOr<ProbeReport> report = ProbeLatent(Options());
  ASSERT_THAT(report, IsOk());
  EXPECT_EQ(report->train_frames, 4 * 20);
  EXPECT_EQ(report->valid_frames, 2 * 20);
  ASSERT_EQ(report->fits.size(), 7u);
  EXPECT_EQ(report->fits[0].target, "hole_xy");
  EXPECT_EQ(report->fits[3].target, "action_xy");
  EXPECT_EQ(report->fits[3].features, "latent+proprio");
  EXPECT_EQ(report->fits[4].features, "proprio");
  const ProbeFit& latent = report->fits[0];
  const ProbeFit& centroid = report->fits[1];
  const ProbeFit& mean = report->fits[2];
  EXPECT_EQ(latent.features, "latent");
  EXPECT_EQ(latent.dims, 4);
  EXPECT_EQ(centroid.features, "partial_centroid");
  EXPECT_EQ(centroid.dims, 2);
  EXPECT_GT(centroid.r2_x, 0.999);
  EXPECT_GT(centroid.r2_y, 0.999);
  EXPECT_LT(centroid.rmse_mm, 0.5);
  EXPECT_EQ(mean.features, "mean");
  EXPECT_EQ(mean.dims, 0);
  // The train mean on held-out holes: R² at or a little below 0, RMSE about
  // the spread of a uniform ±5 cm (29 mm per axis).
  EXPECT_LT(mean.r2_x, 0.05);
  EXPECT_GT(mean.r2_x, -0.5);
  EXPECT_GT(mean.rmse_mm, 15.0);
  EXPECT_LT(centroid.rmse_mm, mean.rmse_mm);
  EXPECT_TRUE(std::isfinite(latent.r2_x));
  EXPECT_TRUE(std::isfinite(latent.rmse_mm));
}

// The target is the bore's centre, not the centroid of the privileged
// cloud's low points: the exact partial centroid above scores < 0.5 mm
// against it, and the centroid of pcd_full's low points (1 cm off towards a
// random side per frame) is far from it.
TEST_F(ProbeTest, TargetIsTheBoreCentreNotTheWallCentroid) {
  absl::StatusOr<ProbeReport> report = ProbeLatent(Options());
  ASSERT_THAT(report, IsOk());
  ASSERT_EQ(report->fits.size(), 7u);
  const ProbeFit& walls = report->fits[6];
  EXPECT_EQ(walls.target, "hole_xy");
  EXPECT_EQ(walls.features, "full_wall_centroid");
  EXPECT_EQ(walls.dims, 2);
  EXPECT_GT(walls.rmse_mm, 5.0);
  EXPECT_LT(report->fits[1].rmse_mm, 0.5);
}

TEST_F(ProbeTest, ErrorsNameTheProblem) {
  ProbeOptions o = Options();
  o.modality = "wrench";
  EXPECT_THAT(ProbeLatent(o), StatusIs(absl::StatusCode::kInvalidArgument,
                                       HasSubstr("not a point-cloud")));
  o = Options();
  o.modality = "lidar";
  EXPECT_THAT(ProbeLatent(o),
              StatusIs(absl::StatusCode::kNotFound, HasSubstr("lidar")));
  o = Options();
  o.stride = 100;  // One frame per episode: too few to fit 4 + 1 weights.
  EXPECT_THAT(ProbeLatent(o), StatusIs(absl::StatusCode::kFailedPrecondition,
                                       HasSubstr("too few frames")));
}

}  // namespace
}  // namespace mdf::train
