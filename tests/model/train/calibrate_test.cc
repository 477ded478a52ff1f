// `mdf_train calibrate` without torch: synthetic demos → HDF5 → calibrated
// model file.
#include "model/train/calibrate.h"

#include <unistd.h>

#include <cmath>
#include <string>

#include "absl/strings/str_cat.h"
#include "common/status_matchers.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "model/model_file.h"
#include "model/random_init.h"
#include "model/train/synth.h"

namespace mdf::train {
namespace {

using ::mdf::testing::IsOk;
using ::mdf::testing::StatusIs;
using ::testing::HasSubstr;

std::string Temp(const std::string& name) {
  return absl::StrCat(::testing::TempDir(), "/calibrate_", getpid(), "_", name);
}

// The synthetic dataset's modalities with a tiny transformer.
ModelConfig SynthModelConfig() {
  ModelConfig c = TinyConfig();
  ModalityConfig cloud = c.modalities[0];
  cloud.num_points = 512;
  cloud.cloud_center = {0.5f, 0.0f, 0.05f};
  cloud.cloud_scale = 0.1f;
  cloud.mean.assign(cloud.feature_dim, 0.0f);  // Features = raw latents.
  cloud.std.assign(cloud.feature_dim, 1.0f);
  ModalityConfig full = cloud;
  full.name = "pcd_full";
  auto vec = [&](const std::string& name, int dim) {
    ModalityConfig m = c.modalities[1];
    m.name = name;
    m.raw_dim = m.feature_dim = dim;
    m.mean.assign(dim, 0.0f);
    m.std.assign(dim, 1.0f);
    return m;
  };
  c.modalities = {cloud,
                  full,
                  vec("wrench", 6),
                  vec("action", 6),
                  vec("proprio", 16),
                  vec("reward", 1)};
  return c;
}

class CalibrateTest : public ::testing::Test {
 protected:
  void SetUp() override {
    data_ = Temp("demos.h5");
    model_ = Temp("model.safetensors");
    SynthOptions so;
    so.episode_length = 8;
    so.seed = 3;
    auto writer = H5DatasetWriter::Create(data_, SynthEnvJson(so).dump(),
                                          SynthModalitiesJson(so).dump());
    ASSERT_THAT(writer, IsOk());
    std::vector<std::string> train, valid;
    for (int i = 0; i < 6; ++i) {
      Episode e = GenerateSynthEpisode(so, i);
      // demo_3 (valid) failed; demo_0..2 train, demo_3..5 valid.
      e.success = i != 3;
      ASSERT_THAT((*writer)->WriteEpisode(e), IsOk());
      (i < 3 ? train : valid).push_back(e.name);
    }
    ASSERT_THAT((*writer)->Close(train, valid), IsOk());
    const ModelConfig c = SynthModelConfig();
    ASSERT_THAT(WriteModelFile(model_, c, RandomWeights(c, 5)), IsOk());
  }
  void TearDown() override {
    unlink(data_.c_str());
    unlink(model_.c_str());
  }

  CalibrateOptions Options() const {
    CalibrateOptions o;
    o.model_path = model_;
    o.data_path = data_;
    o.monitor.windows = {1, 2};
    o.monitor.levels = {100, 400};
    o.monitor.draws = 1;
    o.monitor.unobserved = {"pcd_full"};
    o.monitor.seed = 2;
    return o;
  }

  std::string data_, model_;
};

TEST_F(CalibrateTest, FeaturizeFollowsTheTrainingTokenConventions) {
  auto model = Model::Load(model_);
  ASSERT_THAT(model, IsOk());
  SynthOptions so;
  so.episode_length = 8;
  so.seed = 3;
  const Episode e = GenerateSynthEpisode(so, 1);
  auto seq = FeaturizeEpisode(**model, e);
  ASSERT_THAT(seq, IsOk());
  const ModelConfig& c = (*model)->config();
  const int D = c.feature_dim(), M = c.num_modalities();
  const int action = *c.ModalityIndex("action");
  const int wrench = *c.ModalityIndex("wrench");
  EXPECT_EQ(seq->num_frames, 8);
  // Frame 0 has no executed action; frame i carries actions[i-1] and the
  // reward of the state it reached, rewards[i-1].
  const int reward = *c.ModalityIndex("reward");
  EXPECT_EQ(seq->observed[0 * M + action], 0);
  EXPECT_EQ(seq->observed[0 * M + reward], 0);
  EXPECT_FLOAT_EQ(seq->features[4 * D + c.feature_offset(reward)],
                  e.rewards[3]);
  EXPECT_EQ(seq->observed[3 * M + action], 1);
  EXPECT_FLOAT_EQ(seq->features[3 * D + c.feature_offset(action)],
                  e.actions.data[2 * 6]);  // mean 0, std 1
  EXPECT_FLOAT_EQ(seq->features[3 * D + c.feature_offset(wrench) + 2],
                  e.obs.at("wrench").data[3 * 6 + 2]);
  // Clouds go through the model's encoder, like a session's frames.
  auto latent = (*model)->EncodeCloud(
      0,
      std::span<const float>(&e.obs.at("pcd_partial").data[5 * 512 * 3],
                             512 * 3),
      512);
  ASSERT_THAT(latent, IsOk());
  EXPECT_FLOAT_EQ(seq->features[5 * D + 3], (*latent)[3]);
}

TEST_F(CalibrateTest, WritesCalibrationFromHeldOutSuccessfulDemos) {
  CalibrateOptions o = Options();
  o.out_path = Temp("calibrated.safetensors");
  auto report = CalibrateModelFile(o);
  ASSERT_THAT(report, IsOk());
  EXPECT_EQ(report->episodes, 2);  // valid demo_4, demo_5 (demo_3 failed)
  EXPECT_EQ(report->frames, 16);
  auto file = ReadModelFile(o.out_path);
  ASSERT_THAT(file, IsOk());
  const ModelConfig& c = file->config;
  ASSERT_EQ(c.monitor_calibration.size(), 2u);
  const MonitorCalibration* w2 = c.FindMonitorCalibration(2);
  ASSERT_NE(w2, nullptr);
  EXPECT_EQ(w2->levels, (std::vector<int>{100, 400}));
  EXPECT_EQ(w2->unobserved, (std::vector<std::string>{"pcd_full"}));
  EXPECT_EQ(w2->source["split"], "valid");
  EXPECT_EQ(w2->source["episodes"], 2);
  EXPECT_EQ(w2->source["scored_frames"], 14);  // 7 windows per episode
  EXPECT_FALSE(w2->modalities.contains("pcd_full"));
  EXPECT_EQ(w2->modalities.at("wrench").count, 14);
  // Action: frame 0 has none, windows end at frames >= 1 → all 14 scored.
  EXPECT_EQ(w2->modalities.at("action").count, 14);
  EXPECT_EQ(c.FindMonitorCalibration(1)->modalities.at("action").count, 14);
  EXPECT_EQ(c.FindMonitorCalibration(1)->modalities.at("wrench").count, 16);
  // The weights are untouched; the source file was not rewritten.
  auto original = ReadModelFile(model_);
  ASSERT_THAT(original, IsOk());
  EXPECT_TRUE(original->config.monitor_calibration.empty());
  EXPECT_EQ(file->tensors.at("mdf.out_proj.bias").data,
            original->tensors.at("mdf.out_proj.bias").data);
  unlink(o.out_path.c_str());
}

TEST_F(CalibrateTest, RecalibratingAWindowReplacesOnlyThatWindow) {
  CalibrateOptions o = Options();
  ASSERT_THAT(CalibrateModelFile(o), IsOk());  // In place: windows 1, 2.
  o.monitor.windows = {2, 3};
  o.split = "all";
  ASSERT_THAT(CalibrateModelFile(o), IsOk());
  auto file = ReadModelFile(model_);
  ASSERT_THAT(file, IsOk());
  const ModelConfig& c = file->config;
  ASSERT_EQ(c.monitor_calibration.size(), 3u);
  EXPECT_EQ(c.monitor_calibration[0].window, 1);
  EXPECT_EQ(c.monitor_calibration[0].source["split"], "valid");
  EXPECT_EQ(c.monitor_calibration[1].source["split"], "all");
  EXPECT_EQ(c.monitor_calibration[2].window, 3);
}

TEST_F(CalibrateTest, ErrorsNameTheProblem) {
  CalibrateOptions o = Options();
  o.split = "test";
  EXPECT_THAT(CalibrateModelFile(o),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("split")));
  o = Options();
  o.max_episodes = 0;
  o.split = "valid";
  o.include_failures = false;
  o.monitor.windows = {11};
  EXPECT_THAT(
      CalibrateModelFile(o),
      StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("windows[0]")));
  o = Options();
  o.data_path = Temp("missing.h5");
  EXPECT_FALSE(CalibrateModelFile(o).ok());
}

}  // namespace
}  // namespace mdf::train
