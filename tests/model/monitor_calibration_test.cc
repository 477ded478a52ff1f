#include "model/monitor_calibration.h"

#include <cmath>
#include <random>

#include "common/status_matchers.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "model/run_job.h"
#include "tests/model/test_util.h"

namespace mdf {
namespace {

using ::mdf::testing::IsOk;
using ::mdf::testing::StatusIs;
using ::testing::HasSubstr;

FeatureSequence RandomSequence(const ModelConfig& c, int frames,
                               uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<float> normal;
  FeatureSequence s;
  s.num_frames = frames;
  s.features.resize(size_t(frames) * c.feature_dim());
  for (float& v : s.features) v = normal(rng);
  s.observed.assign(size_t(frames) * c.num_modalities(), 1);
  return s;
}

class MonitorCalibrationTest : public ::testing::Test {
 protected:
  void SetUp() override {
    model_ = ::mdf::testing::TinyModel(7);
    M_ = model_->config().num_modalities();
    D_ = model_->config().feature_dim();
  }
  std::shared_ptr<const Model> model_;
  int M_ = 0, D_ = 0;
};

TEST_F(MonitorCalibrationTest, NewestFrameSpecScoresOnlyTheLastFrame) {
  const ModelConfig& c = model_->config();
  std::vector<uint8_t> available(3 * M_, 1);
  available[2 * M_ + 1] = 0;  // Newest frame misses modality 1.
  std::vector<bool> score(M_, true);
  score[0] = false;  // And modality 0 is not monitored.
  const AnomalySpec spec =
      NewestFrameSpec(c, 3, std::vector<float>(3 * D_, 0.5f), available, score,
                      {10, 100}, 2, 9);
  for (int cell = 0; cell < 3 * M_; ++cell) {
    const bool want = cell >= 2 * M_ && cell != 2 * M_ && cell != 2 * M_ + 1;
    EXPECT_EQ(spec.scored[cell] != 0, want) << cell;
  }
  auto job = AnomalyJob::Create(*model_, spec);
  ASSERT_THAT(job, IsOk());
  EXPECT_EQ((*job)->num_windows(), (M_ - 2) * 2 * 2);
}

TEST_F(MonitorCalibrationTest, CalibratesEachWindowFromTheNewestFrames) {
  std::vector<FeatureSequence> seqs = {RandomSequence(model_->config(), 6, 1),
                                       RandomSequence(model_->config(), 4, 2)};
  MonitorCalibrationOptions o;
  o.windows = {1, 3};
  o.levels = {30, 300};
  o.draws = 2;
  o.unobserved = {model_->config().modalities[0].name};
  o.seed = 11;
  o.source = {{"data", "unit"}};
  auto cals = CalibrateMonitor(*model_, seqs, o);
  ASSERT_THAT(cals, IsOk());
  ASSERT_EQ(cals->size(), 2u);
  const MonitorCalibration& w1 = (*cals)[0];
  const MonitorCalibration& w3 = (*cals)[1];
  EXPECT_EQ(w1.window, 1);
  EXPECT_EQ(w3.window, 3);
  EXPECT_EQ(w3.levels, (std::vector<int>{30, 300}));
  EXPECT_EQ(w3.draws, 2);
  EXPECT_EQ(w3.unobserved, o.unobserved);
  EXPECT_EQ(w3.source["data"], "unit");
  // Window 1: every frame (6 + 4); window 3: frames 2..5 and 2..3.
  EXPECT_EQ(w1.source["scored_frames"], 10);
  EXPECT_EQ(w3.source["scored_frames"], 6);
  // The unobserved modality gets no calibration, every other one does.
  EXPECT_FALSE(w3.modalities.contains(o.unobserved[0]));
  ASSERT_EQ(static_cast<int>(w3.modalities.size()), M_ - 1);
  const std::string name = model_->config().modalities[1].name;
  EXPECT_EQ(w3.modalities.at(name).count, 6);

  // Scoring every window-3 frame by hand, with the seeds the calibration
  // used (seed + frame counter; window 1 took counters 0..9), gives the same
  // distribution.
  std::vector<double> by_hand;
  uint64_t counter = 10;
  ForwardWorkspace ws;
  for (const FeatureSequence& seq : seqs) {
    for (int e = 2; e < seq.num_frames; ++e, ++counter) {
      std::vector<float> values(seq.features.begin() + (e - 2) * D_,
                                seq.features.begin() + (e + 1) * D_);
      std::vector<uint8_t> available(3 * M_, 1);
      for (int t = 0; t < 3; ++t) available[t * M_] = 0;
      auto job = *AnomalyJob::Create(
          *model_, NewestFrameSpec(model_->config(), 3, values, available, {},
                                   {30, 300}, 2, 11 + counter));
      ASSERT_THAT(RunJob(*model_, *job, &ws), IsOk());
      by_hand.push_back(job->result().scores[2 * M_ + 1]);
    }
  }
  const ScoreCalibration want = *ScoreCalibration::FromScores(by_hand);
  const ScoreCalibration& cal = w3.modalities.at(name);
  EXPECT_DOUBLE_EQ(cal.mean, want.mean);
  EXPECT_DOUBLE_EQ(cal.std, want.std);
  EXPECT_EQ(cal.quantiles, want.quantiles);
  // Reproducible.
  auto again = CalibrateMonitor(*model_, seqs, o);
  ASSERT_THAT(again, IsOk());
  EXPECT_EQ((*again)[1].modalities.at(name).mean, cal.mean);
}

TEST_F(MonitorCalibrationTest, SubsamplesToMaxFramesAndRejectsBadOptions) {
  std::vector<FeatureSequence> seqs = {RandomSequence(model_->config(), 30, 3)};
  MonitorCalibrationOptions o;
  o.windows = {2};
  o.levels = {100};
  o.draws = 1;
  o.max_frames = 5;
  auto cals = CalibrateMonitor(*model_, seqs, o);
  ASSERT_THAT(cals, IsOk());
  EXPECT_EQ((*cals)[0].source["scored_frames"], 5);

  auto bad = [&](auto edit, const char* field) {
    MonitorCalibrationOptions b = o;
    edit(b);
    EXPECT_THAT(CalibrateMonitor(*model_, seqs, b),
                StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr(field)))
        << field;
  };
  bad([](auto& b) { b.windows = {0}; }, "windows[0]");
  bad([](auto& b) { b.windows = {2, 2}; }, "windows[1]");
  bad([](auto& b) { b.levels = {5, 5000}; }, "levels[1]");
  bad([](auto& b) { b.draws = -2; }, "draws");
  bad([](auto& b) { b.unobserved = {"lidar"}; }, "unobserved[0]");
  bad([](auto& b) { b.stride = 0; }, "stride");
  bad([](auto& b) { b.max_frames = 1; }, "max_frames");
  std::vector<FeatureSequence> broken = seqs;
  broken[0].observed.pop_back();
  EXPECT_THAT(
      CalibrateMonitor(*model_, broken, o),
      StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("sequences[0]")));
  std::vector<FeatureSequence> short_seq = {
      RandomSequence(model_->config(), 1, 4)};
  EXPECT_THAT(
      CalibrateMonitor(*model_, short_seq, o),
      StatusIs(absl::StatusCode::kFailedPrecondition, HasSubstr("window 2")));
}

}  // namespace
}  // namespace mdf
