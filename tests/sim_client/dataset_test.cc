#include "sim_client/dataset.h"

#include <cmath>
#include <filesystem>
#include <set>

#include "common/status_macros.h"
#include "common/status_matchers.h"
#include "gtest/gtest.h"
#include "nlohmann/json.hpp"

namespace mdf::sim {
namespace {

using ::mdf::testing::IsOk;

TEST(DatasetTest, WriteAndReadBackRoundTrip) {
  CellConfig c;
  c.episode_seconds = 0.5;  // short episodes: 5 samples each
  auto cell = Cell::Create(c);
  ASSERT_THAT(cell, IsOk());
  const std::string path =
      (std::filesystem::temp_directory_path() / "mdf_sim_dataset_test.h5")
          .string();
  std::vector<EpisodeRecord> eps;
  {
    auto writer = DatasetWriter::Create(path, ToJson(c).dump());
    ASSERT_THAT(writer, IsOk());
    for (uint64_t seed : {11, 12, 13}) {
      auto ep = RecordExpertEpisode(**cell, seed);
      ASSERT_THAT(ep, IsOk());
      ASSERT_EQ(ep->length, 5);
      ASSERT_THAT((*writer)->Append(*ep), IsOk());
      eps.push_back(*std::move(ep));
    }
    ASSERT_THAT((*writer)->Finish(0.34, 0), IsOk());
  }
  for (size_t i = 0; i < eps.size(); ++i) {
    auto back = ReadDemo(path, "demo_" + std::to_string(i));
    ASSERT_THAT(back, IsOk());
    EXPECT_EQ(back->seed, eps[i].seed);
    EXPECT_EQ(back->success, eps[i].success);
    EXPECT_EQ(back->length, eps[i].length);
    EXPECT_EQ(back->num_points, 512);
    EXPECT_EQ(back->pcd_partial, eps[i].pcd_partial);
    EXPECT_EQ(back->pcd_full, eps[i].pcd_full);
    EXPECT_EQ(back->wrench, eps[i].wrench);
    EXPECT_EQ(back->proprio, eps[i].proprio);
    EXPECT_EQ(back->actions, eps[i].actions);
    EXPECT_EQ(back->rewards, eps[i].rewards);
    EXPECT_EQ(back->dones, eps[i].dones);
    EXPECT_EQ(back->dones.back(), 1);  // time limit ends the episode
  }
  auto train = ReadMask(path, "train");
  auto valid = ReadMask(path, "valid");
  ASSERT_THAT(train, IsOk());
  ASSERT_THAT(valid, IsOk());
  EXPECT_EQ(valid->size(), 1u);
  std::set<std::string> all(train->begin(), train->end());
  all.insert(valid->begin(), valid->end());
  EXPECT_EQ(all, (std::set<std::string>{"demo_0", "demo_1", "demo_2"}));
  auto env = ReadDataAttribute(path, "env");
  ASSERT_THAT(env, IsOk());
  const auto j = nlohmann::json::parse(*env);
  EXPECT_EQ(j.at("task"), "peg_insertion");
  EXPECT_DOUBLE_EQ(j.at("policy_hz").get<double>(), 10.0);
  EXPECT_TRUE(j.at("camera").contains("fx"));
  EXPECT_TRUE(j.at("preprocessing").contains("voxel_size"));
  EXPECT_TRUE(j.at("controller").contains("kp_pos"));
  std::filesystem::remove(path);
}

// Records seed's episode with `expert` on a fresh default cell.
absl::StatusOr<EpisodeRecord> Record(uint64_t seed,
                                     const ExpertConfig& expert = {}) {
  MDF_ASSIGN_OR_RETURN(std::unique_ptr<Cell> cell, Cell::Create(CellConfig()));
  return RecordExpertEpisode(*cell, seed, expert);
}

TEST(DatasetTest, DartNoisePerturbsTheExecutedPathAndRecordsTheExpert) {
  ExpertConfig dart;
  dart.dart_noise_std = 0.0015;
  auto clean = Record(1000);
  auto noisy = Record(1000, dart);
  auto again = Record(1000, dart);
  ASSERT_THAT(clean, IsOk());
  ASSERT_THAT(noisy, IsOk());
  ASSERT_THAT(again, IsOk());
  EXPECT_TRUE(clean->success);
  EXPECT_TRUE(noisy->success);  // The expert corrects what the noise does.
  // The first action is the expert's from the same start in both ...
  for (int i = 0; i < 6; ++i) EXPECT_EQ(noisy->actions[i], clean->actions[i]);
  // ... then the executed noise moves the robot elsewhere: by step 3 the
  // TCP is off the clean path by about the noise.
  const int p = 3 * kProprioDim;
  const double off = std::hypot(noisy->proprio[p] - clean->proprio[p],
                                noisy->proprio[p + 1] - clean->proprio[p + 1]);
  EXPECT_GT(off, 1e-4);
  EXPECT_LT(off, 0.01);
  // Reproducible: the noise stream is seeded by the episode seed.
  EXPECT_EQ(noisy->actions, again->actions);
  EXPECT_EQ(noisy->proprio, again->proprio);
  EXPECT_EQ(ToJson(dart).at("dart_noise_std").get<double>(), 0.0015);
}

TEST(DatasetTest, DartKickLeavesTheApproachAndMovesTheDescent) {
  ExpertConfig kick;
  kick.dart_kick_std = 0.002;
  auto clean = Record(1001);
  auto kicked = Record(1001, kick);
  ASSERT_THAT(clean, IsOk());
  ASSERT_THAT(kicked, IsOk());
  EXPECT_TRUE(kicked->success);
  // The approach (its first steps at least) is the clean one, bit for bit ...
  for (int i = 0; i < 3 * kProprioDim; ++i) {
    EXPECT_EQ(kicked->proprio[i], clean->proprio[i]) << i;
  }
  // ... and the kick changes what follows.
  EXPECT_NE(kicked->proprio, clean->proprio);
  EXPECT_EQ(ToJson(kick).at("dart_kick_std").get<double>(), 0.002);
}

TEST(DatasetTest, MissingDemoIsAnError) {
  EXPECT_FALSE(ReadDemo("/nonexistent/file.h5", "demo_0").ok());
}

}  // namespace
}  // namespace mdf::sim
