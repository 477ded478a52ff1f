#include "common/pointcloud/preprocess.h"

#include <algorithm>
#include <limits>
#include <numeric>
#include <random>

#include "common/status_matchers.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace mdf::pointcloud {
namespace {

using ::mdf::testing::IsOk;
using ::mdf::testing::StatusIs;

PointMatrix RandomCloud(int n, uint32_t seed, float lo, float hi) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(lo, hi);
  PointMatrix p(n, 3);
  for (int i = 0; i < n; ++i) p.row(i) << u(rng), u(rng), u(rng);
  return p;
}

// Largest distance from any input point to its nearest sample.
float CoverageRadius(const PointMatrix& cloud, const PointMatrix& samples) {
  float worst = 0.0f;
  for (Eigen::Index i = 0; i < cloud.rows(); ++i) {
    float best = std::numeric_limits<float>::max();
    for (Eigen::Index j = 0; j < samples.rows(); ++j) {
      best = std::min(best, (cloud.row(i) - samples.row(j)).norm());
    }
    worst = std::max(worst, best);
  }
  return worst;
}

TEST(CropBoxTest, KeepsOnlyPointsInsideTheBox) {
  const PointMatrix cloud = RandomCloud(2000, 1, -1.0f, 1.0f);
  const Eigen::Vector3f lo(-0.2f, -0.5f, 0.0f), hi(0.3f, 0.5f, 0.8f);
  const PointMatrix kept = CropBox(cloud, lo, hi);
  int expected = 0;
  for (Eigen::Index i = 0; i < cloud.rows(); ++i) {
    const Eigen::Vector3f p = cloud.row(i).transpose();
    expected +=
        (p.array() >= lo.array()).all() && (p.array() <= hi.array()).all();
  }
  ASSERT_EQ(kept.rows(), expected);
  ASSERT_GT(expected, 0);
  for (Eigen::Index i = 0; i < kept.rows(); ++i) {
    const Eigen::Vector3f p = kept.row(i).transpose();
    EXPECT_TRUE((p.array() >= lo.array()).all() &&
                (p.array() <= hi.array()).all());
  }
}

TEST(CropBoxTest, DropsNonFinitePoints) {
  PointMatrix cloud(3, 3);
  cloud << 0, 0, 0, std::numeric_limits<float>::quiet_NaN(), 0, 0, 0,
      std::numeric_limits<float>::infinity(), 0;
  EXPECT_EQ(CropBox(cloud, Eigen::Vector3f::Constant(-1e9f),
                    Eigen::Vector3f::Constant(1e9f))
                .rows(),
            1);
}

TEST(VoxelDownsampleTest, OnePointPerOccupiedVoxel) {
  // 1000 points inside one 1 cm voxel plus one far away → 2 centroids.
  PointMatrix cloud = RandomCloud(1001, 2, 0.001f, 0.009f);
  cloud.row(1000) << 0.5f, 0.5f, 0.5f;
  EXPECT_EQ(VoxelDownsample(cloud, 0.01f).rows(), 2);
}

TEST(FarthestPointSampleTest, ReturnsExactlyNFromLargerAndSmallerClouds) {
  for (int rows : {5, 511, 512, 513, 3000}) {
    auto out = FarthestPointSample(RandomCloud(rows, 3, 0, 1), 512, 7);
    ASSERT_THAT(out, IsOk());
    EXPECT_EQ(out->rows(), 512) << rows << " points in";
  }
}

TEST(FarthestPointSampleTest, EmptyCloudIsFailedPrecondition) {
  EXPECT_THAT(FarthestPointSample(PointMatrix(0, 3), 512, 0),
              StatusIs(absl::StatusCode::kFailedPrecondition));
}

TEST(FarthestPointSampleTest, CoversTheCloudBetterThanRandomSampling) {
  const PointMatrix cloud = RandomCloud(4000, 4, 0, 1);
  auto fps = FarthestPointSample(cloud, 128, 0);
  ASSERT_THAT(fps, IsOk());
  std::mt19937 rng(5);
  std::vector<int> idx(cloud.rows());
  std::iota(idx.begin(), idx.end(), 0);
  std::shuffle(idx.begin(), idx.end(), rng);
  PointMatrix random(128, 3);
  for (int i = 0; i < 128; ++i) random.row(i) = cloud.row(idx[i]);
  const float r_fps = CoverageRadius(cloud, *fps);
  const float r_rand = CoverageRadius(cloud, random);
  EXPECT_LT(r_fps, 0.8f * r_rand) << r_fps << " vs " << r_rand;
}

TEST(PreprocessTest, DeterministicExactlyNAndInsideCrop) {
  const PointMatrix cloud = RandomCloud(20000, 6, -1, 1);
  PreprocessParams p;
  p.crop_min = Eigen::Vector3f(-0.5f, -0.5f, -0.5f);
  p.crop_max = Eigen::Vector3f(0.5f, 0.5f, 0.5f);
  p.voxel_size = 0.02f;
  auto a = Preprocess(cloud, p);
  auto b = Preprocess(cloud, p);
  ASSERT_THAT(a, IsOk());
  ASSERT_THAT(b, IsOk());
  EXPECT_EQ(a->rows(), 512);
  EXPECT_TRUE(*a == *b);
  EXPECT_TRUE((a->array() >= -0.5f).all() && (a->array() <= 0.5f).all());
}

TEST(PreprocessTest, NothingInsideCropIsFailedPrecondition) {
  PreprocessParams p;
  p.crop_min = Eigen::Vector3f::Constant(5);
  p.crop_max = Eigen::Vector3f::Constant(6);
  EXPECT_THAT(Preprocess(RandomCloud(100, 8, 0, 1), p),
              StatusIs(absl::StatusCode::kFailedPrecondition));
}

TEST(PreprocessParamsTest, JsonRoundTrip) {
  PreprocessParams p;
  p.crop_min = Eigen::Vector3f(0.1f, -0.2f, 0.0f);
  p.crop_max = Eigen::Vector3f(0.9f, 0.2f, 0.3f);
  p.voxel_size = 0.003f;
  p.num_points = 256;
  p.seed = 42;
  const nlohmann::json j = p;
  auto back = ParamsFromJson(nlohmann::json::parse(j.dump()));
  ASSERT_THAT(back, IsOk());
  EXPECT_EQ(back->crop_min, p.crop_min);
  EXPECT_EQ(back->crop_max, p.crop_max);
  EXPECT_EQ(back->voxel_size, p.voxel_size);
  EXPECT_EQ(back->num_points, 256);
  EXPECT_EQ(back->seed, 42u);
}

TEST(PreprocessParamsTest, RejectsBadJson) {
  EXPECT_THAT(ParamsFromJson(nlohmann::json{{"num_points", 0}}),
              StatusIs(absl::StatusCode::kInvalidArgument));
  EXPECT_THAT(ParamsFromJson(nlohmann::json{{"crop_min", "x"}}),
              StatusIs(absl::StatusCode::kInvalidArgument));
  EXPECT_THAT(ParamsFromJson(nlohmann::json{{"crop_min", {1, 1, 1}},
                                            {"crop_max", {0, 0, 0}}}),
              StatusIs(absl::StatusCode::kInvalidArgument));
}

}  // namespace
}  // namespace mdf::pointcloud
