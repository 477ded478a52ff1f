// The state-estimation baselines and the F-score.
#include "sim_client/state_baselines.h"

#include <unistd.h>

#include <filesystem>

#include "absl/strings/str_cat.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace mdf::sim {
namespace {

using ::testing::DoubleNear;

// One frame per episode: partial = a square patch at `x`, full = the patch
// plus a point 1 cm below it.
EpisodeRecord SceneAt(float x, uint64_t seed) {
  EpisodeRecord e;
  e.seed = seed;
  e.length = 1;
  e.num_points = 4;
  const float partial[4][3] = {
      {x, 0, 0}, {x + 0.01f, 0, 0}, {x, 0.01f, 0}, {x + 0.01f, 0.01f, 0}};
  for (const auto& p : partial)
    e.pcd_partial.insert(e.pcd_partial.end(), p, p + 3);
  const float full[4][3] = {
      {x, 0, 0}, {x + 0.01f, 0, 0}, {x, 0.01f, 0}, {x, 0, -0.01f}};
  for (const auto& p : full) e.pcd_full.insert(e.pcd_full.end(), p, p + 3);
  return e;
}

pointcloud::PointMatrix Partial(const EpisodeRecord& e) {
  return Eigen::Map<const pointcloud::PointMatrix>(e.pcd_partial.data(),
                                                   e.num_points, 3);
}
pointcloud::PointMatrix Full(const EpisodeRecord& e) {
  return Eigen::Map<const pointcloud::PointMatrix>(e.pcd_full.data(),
                                                   e.num_points, 3);
}

TEST(FScoreTest, OneForIdenticalAndCountsBothDirections) {
  const EpisodeRecord e = SceneAt(0.5f, 1);
  EXPECT_DOUBLE_EQ(FScore(Full(e), Full(e), 0.002), 1.0);
  // 3 of 4 points shared each way: P = R = 0.75.
  EXPECT_DOUBLE_EQ(FScore(Partial(e), Full(e), 0.002), 0.75);
  pointcloud::PointMatrix far = Full(e);
  far.col(2).array() += 0.1f;
  EXPECT_DOUBLE_EQ(FScore(far, Full(e), 0.002), 0.0);
}

TEST(StateBaselinesTest, NearestNeighbourReturnsTheMatchingSceneMoved) {
  const std::vector<EpisodeRecord> train = {SceneAt(0.40f, 1),
                                            SceneAt(0.60f, 2)};
  auto b = StateBaselines::Build(train, 1, 0);
  ASSERT_TRUE(b.ok()) << b.status();
  EXPECT_EQ(b->num_frames(), 2);
  // A query 2 mm beside the second scene: its full cloud, moved by 2 mm.
  const EpisodeRecord query = SceneAt(0.602f, 3);
  const pointcloud::PointMatrix nn = b->NearestNeighbour(Partial(query));
  EXPECT_LT((nn - Full(query)).cwiseAbs().maxCoeff(), 1e-5f);
}

TEST(StateBaselinesTest, MeanCloudSitsAtThePartialCentroid) {
  const std::vector<EpisodeRecord> train = {SceneAt(0.40f, 1),
                                            SceneAt(0.60f, 2)};
  auto b = StateBaselines::Build(train, 1, 0);
  ASSERT_TRUE(b.ok());
  const EpisodeRecord query = SceneAt(0.70f, 3);
  const pointcloud::PointMatrix mean = b->MeanCloud(Partial(query));
  ASSERT_EQ(mean.rows(), 4);
  // Every pooled point lies within the scene's extent about the centroid.
  const Eigen::RowVector3f c = Partial(query).colwise().mean();
  for (Eigen::Index i = 0; i < mean.rows(); ++i) {
    EXPECT_LT((mean.row(i) - c).norm(), 0.02f);
  }
  EXPECT_FALSE(StateBaselines::Build({}, 1, 0).ok());
  EXPECT_FALSE(StateBaselines::Build(train, 0, 0).ok());
}

TEST(HoleFigureTest, WritesAPngAndRejectsNoPanels) {
  const EpisodeRecord e = SceneAt(0.5f, 1);
  const std::string path = (std::filesystem::temp_directory_path() /
                            absl::StrCat("mdf_hole_", ::getpid(), ".png"))
                               .string();
  ASSERT_TRUE(WriteHoleFigure(path, {{Full(e), Partial(e), {0.5f, 0.0f}}}, 0.03,
                              0.0, 0.003, 0.0165)
                  .ok());
  EXPECT_TRUE(std::filesystem::exists(path));
  std::filesystem::remove(path);
  EXPECT_FALSE(WriteHoleFigure(path, {}, 0.03, 0.0, 0.003, 0.0165).ok());
}

}  // namespace
}  // namespace mdf::sim
