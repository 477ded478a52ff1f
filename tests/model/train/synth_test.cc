#include "model/train/synth.h"

#include <unistd.h>

#include <cmath>
#include <string>

#include "common/status_matchers.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "model/train/h5_dataset.h"
#include "nlohmann/json.hpp"

namespace mdf::train {
namespace {

using ::mdf::testing::IsOk;

SynthOptions SmallOptions() {
  SynthOptions o;
  o.num_episodes = 20;
  o.episode_length = 40;
  o.seed = 7;
  return o;
}

TEST(SynthTest, EpisodeHasTheDesignLayout) {
  const SynthOptions o = SmallOptions();
  const Episode e = GenerateSynthEpisode(o, 3);
  ASSERT_THAT(ValidateEpisode(e), IsOk());
  EXPECT_EQ(e.name, "demo_3");
  EXPECT_EQ(e.obs.at("pcd_partial").shape, (std::vector<int64_t>{40, 512, 3}));
  EXPECT_EQ(e.obs.at("pcd_full").shape, (std::vector<int64_t>{40, 512, 3}));
  EXPECT_EQ(e.obs.at("wrench").shape, (std::vector<int64_t>{40, 6}));
  EXPECT_EQ(e.obs.at("proprio").shape, (std::vector<int64_t>{40, 16}));
  EXPECT_EQ(e.actions.shape, (std::vector<int64_t>{40, 6}));
  EXPECT_EQ(e.dones.back(), 1);
  for (float r : e.rewards) {
    EXPECT_GE(r, 0.0f);
    EXPECT_LE(r, 1.0f);
  }
}

TEST(SynthTest, IsDeterministicInSeedAndIndex) {
  const SynthOptions o = SmallOptions();
  const Episode a = GenerateSynthEpisode(o, 5);
  const Episode b = GenerateSynthEpisode(o, 5);
  const Episode c = GenerateSynthEpisode(o, 6);
  EXPECT_EQ(a.obs.at("pcd_partial").data, b.obs.at("pcd_partial").data);
  EXPECT_EQ(a.actions.data, b.actions.data);
  EXPECT_NE(a.actions.data, c.actions.data);
}

// The recorded action is the scripted controller applied to that frame's
// proprio and wrench (what the policy learning check relies on).
TEST(SynthTest, ActionsAreTheScriptedControllerOfTheFrame) {
  const Episode e = GenerateSynthEpisode(SmallOptions(), 1);
  for (int t = 0; t < e.num_samples; ++t) {
    float a[6];
    ScriptedAction(&e.obs.at("proprio").data[16 * t],
                   &e.obs.at("wrench").data[6 * t], a);
    for (int i = 0; i < 6; ++i) EXPECT_EQ(a[i], e.actions.data[6 * t + i]);
  }
}

// Most episodes insert the peg, and the wrench is near zero in free motion
// but shows contact (Fz > 2 N) in every episode.
TEST(SynthTest, ControllerInsertsAndMakesContact) {
  const SynthOptions o = SmallOptions();
  int successes = 0;
  for (int i = 0; i < o.num_episodes; ++i) {
    const Episode e = GenerateSynthEpisode(o, i);
    successes += e.success;
    const auto& w = e.obs.at("wrench").data;
    EXPECT_LT(std::abs(w[2]), 1.0f) << "first frame is free motion";
    bool contact = false;
    for (int t = 0; t < e.num_samples; ++t) contact |= w[6 * t + 2] > 2.0f;
    EXPECT_TRUE(contact) << e.name;
    EXPECT_GT(e.rewards.back(), e.rewards.front()) << e.name;
  }
  EXPECT_GE(successes, o.num_episodes * 6 / 10);
}

TEST(SynthTest, DatasetFileHasMasksAndAttributes) {
  SynthOptions o = SmallOptions();
  o.num_episodes = 5;
  o.episode_length = 6;
  const std::string path =
      ::testing::TempDir() + "/" + std::to_string(::getpid()) + "_synth.h5";
  ASSERT_THAT(WriteSynthDataset(path, o), IsOk());
  auto reader = H5DatasetReader::Open(path);
  ASSERT_THAT(reader, IsOk());
  EXPECT_EQ((*reader)->train_names().size() + (*reader)->valid_names().size(),
            5u);
  EXPECT_FALSE((*reader)->valid_names().empty());
  const auto env = nlohmann::json::parse((*reader)->env_json());
  EXPECT_EQ(env.at("task"), "synthetic_peg_insertion");
  EXPECT_EQ(nlohmann::json::parse((*reader)->modalities_json()).size(), 6u);
  auto ep = (*reader)->ReadEpisode("demo_4");
  ASSERT_THAT(ep, IsOk());
  EXPECT_EQ(ep->actions.data, GenerateSynthEpisode(o, 4).actions.data);
}

}  // namespace
}  // namespace mdf::train
