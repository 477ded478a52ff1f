// Live-monitoring logic without gRPC or the engine: option resolution, the
// alert hysteresis and the per-frame score message.
#include "server/monitor.h"

#include <cmath>
#include <limits>

#include "common/status_matchers.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "tests/server/test_model.h"

namespace mdf::serving {
namespace {

using ::mdf::testing::IsOk;
using ::mdf::testing::StatusIs;
using ::testing::ElementsAre;
using ::testing::HasSubstr;

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// ServingTestConfig (pcd_partial, pcd_full, wrench, action, reward) with a
// calibration for windows of 2 (levels 10/100, 2 draws) on wrench and
// reward, and one for windows of 1 with other levels.
std::shared_ptr<const Model> CalibratedModel(bool calibrate = true) {
  ModelConfig c = testing::ServingTestConfig();
  if (calibrate) {
    MonitorCalibration w2;
    w2.window = 2;
    w2.levels = {10, 100};
    w2.draws = 2;
    w2.unobserved = {"pcd_full"};
    std::vector<double> nominal;
    for (int i = 0; i <= 100; ++i) nominal.push_back(1.0 + 0.01 * i);
    w2.modalities["wrench"] = *ScoreCalibration::FromScores(nominal);
    w2.modalities["reward"] = *ScoreCalibration::FromScores({0.0, 2.0});
    c.monitor_calibration.push_back(w2);
    MonitorCalibration w1 = w2;
    w1.window = 1;
    w1.levels = {20};
    c.monitor_calibration.push_back(w1);
  }
  ModelFile f{c, RandomWeights(c, 3), ""};
  absl::StatusOr<std::shared_ptr<const Model>> model =
      Model::FromFile(std::move(f));
  EXPECT_THAT(model, IsOk());
  return *model;
}

TEST(ResolveMonitoringTest, DefaultsAndCalibrationOfTheHistoryLength) {
  auto model = CalibratedModel();
  std::vector<bool> absent(5, false);
  absent[1] = true;  // pcd_full declared absent.
  absl::StatusOr<MonitorSettings> s =
      ResolveMonitoring(*model, {}, 2, absent, 64, 99);
  ASSERT_THAT(s, IsOk());
  // Every modality but the action and the absent one.
  EXPECT_THAT(s->score, ElementsAre(true, false, true, false, true));
  EXPECT_EQ(s->levels, (std::vector<int>{10, 100}));
  EXPECT_EQ(s->draws, 2);
  EXPECT_EQ(s->alert_threshold, kDefaultAlertThreshold);
  EXPECT_EQ(s->clear_threshold, kDefaultClearThreshold);
  EXPECT_EQ(s->raise_frames, kDefaultRaiseFrames);
  EXPECT_EQ(s->clear_frames, kDefaultClearFrames);
  EXPECT_EQ(s->seed, 99u);
  EXPECT_EQ(s->max_windows_per_step, 32);
  ASSERT_EQ(s->calibration.size(), 3u);
  EXPECT_TRUE(s->calibration[2][2].has_value());   // wrench, window 2
  EXPECT_FALSE(s->calibration[2][0].has_value());  // pcd_partial: none
  // Window 1 was calibrated with other levels: not usable.
  EXPECT_FALSE(s->calibration[1][2].has_value());
  const mdf::v1::MonitoringStatus& st = s->status;
  EXPECT_TRUE(st.calibrated());
  EXPECT_THAT(st.modalities(), ElementsAre("pcd_partial", "wrench", "reward"));
  EXPECT_THAT(st.levels(), ElementsAre(10, 100));
  EXPECT_THAT(st.calibration_unobserved(), ElementsAre("pcd_full"));
}

TEST(ResolveMonitoringTest, ExplicitOptionsAndUncalibratedHistory) {
  auto model = CalibratedModel();
  mdf::v1::MonitoringOptions o;
  o.add_modalities("reward");
  o.add_modalities("wrench");
  o.set_alert_threshold(4.0);
  o.set_raise_frames(2);
  o.set_clear_frames(5);
  o.set_seed(7);
  absl::StatusOr<MonitorSettings> s =
      ResolveMonitoring(*model, o, 2, {}, 10, 1);
  ASSERT_THAT(s, IsOk());
  EXPECT_THAT(s->score, ElementsAre(false, false, true, false, true));
  EXPECT_EQ(s->clear_threshold, 2.0);
  EXPECT_EQ(s->raise_frames, 2);
  EXPECT_EQ(s->clear_frames, 5);
  EXPECT_EQ(s->seed, 7u);
  EXPECT_EQ(s->max_windows_per_step, 5);
  // A low alert threshold pulls the default clear threshold below it.
  o.set_alert_threshold(1.5);
  EXPECT_EQ(ResolveMonitoring(*model, o, 2, {}, 10, 1)->clear_threshold, 0.5);

  // History 3 has no calibration: raw scores with the model's default
  // levels, fine unless a threshold is asked for explicitly.
  s = ResolveMonitoring(*model, {}, 3, {}, 64, 1);
  ASSERT_THAT(s, IsOk());
  EXPECT_FALSE(s->status.calibrated());
  EXPECT_EQ(s->levels, model->config().anomaly.levels);
  EXPECT_THAT(ResolveMonitoring(*model, o, 3, {}, 64, 1),
              StatusIs(absl::StatusCode::kFailedPrecondition,
                       HasSubstr("mdf_train calibrate --history 3")));
  EXPECT_THAT(ResolveMonitoring(*CalibratedModel(false), o, 2, {}, 64, 1),
              StatusIs(absl::StatusCode::kFailedPrecondition,
                       HasSubstr("open.monitoring.alert_threshold")));
}

TEST(ResolveMonitoringTest, BadOptionsNameTheField) {
  auto model = CalibratedModel();
  std::vector<bool> absent(5, false);
  absent[2] = true;
  auto check = [&](const mdf::v1::MonitoringOptions& o, const char* field) {
    EXPECT_THAT(ResolveMonitoring(*model, o, 2, absent, 64, 1),
                StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr(field)))
        << field;
  };
  mdf::v1::MonitoringOptions o;
  o.add_modalities("lidar");
  check(o, "open.monitoring.modalities[0]");
  o.Clear();
  o.add_modalities("reward");
  o.add_modalities("reward");
  check(o, "open.monitoring.modalities[1]");
  o.Clear();
  o.add_modalities("wrench");  // Declared absent.
  check(o, "open.monitoring.modalities[0]");
  o.Clear();
  o.set_alert_threshold(3.0);
  o.set_clear_threshold(3.0);
  check(o, "open.monitoring.clear_threshold");
  o.Clear();
  o.set_alert_threshold(std::numeric_limits<double>::infinity());
  check(o, "open.monitoring.alert_threshold");
  o.Clear();
  o.set_raise_frames(-1);
  check(o, "open.monitoring.raise_frames");
  o.Clear();
  o.set_clear_frames(5000);
  check(o, "open.monitoring.clear_frames");
}

TEST(AlertTrackerTest, RaisesAfterARunAndClearsWithHysteresis) {
  AlertTracker t(/*alert=*/5.0, /*clear=*/2.0, /*raise=*/2, /*clear=*/2);
  EXPECT_FALSE(t.Update(6.0, 1, 10).has_value());  // Run of 1 < 2.
  EXPECT_FALSE(t.Update(1.0, 2, 20).has_value());  // Run broken.
  EXPECT_FALSE(t.Update(7.0, 3, 30).has_value());
  EXPECT_FALSE(t.Update(kNaN, 4, 40).has_value());  // No evidence: no change.
  auto raised = t.Update(5.0, 5, 50);               // >= threshold counts.
  ASSERT_TRUE(raised.has_value());
  EXPECT_TRUE(raised->raised);
  EXPECT_EQ(raised->onset_frame_seq, 3u);
  EXPECT_EQ(raised->onset_timestamp_ns, 30);
  EXPECT_TRUE(t.alerting());
  // Between the thresholds: stays raised (no flapping at 4-5).
  for (int i = 0; i < 5; ++i) {
    EXPECT_FALSE(t.Update(i % 2 ? 4.9 : 3.0, 6 + i, 0).has_value());
  }
  EXPECT_FALSE(t.Update(1.0, 20, 200).has_value());
  EXPECT_FALSE(t.Update(2.5, 21, 210).has_value());  // Not < 2: run broken.
  EXPECT_FALSE(t.Update(1.9, 22, 220).has_value());
  auto cleared = t.Update(-1.0, 23, 230);
  ASSERT_TRUE(cleared.has_value());
  EXPECT_FALSE(cleared->raised);
  EXPECT_EQ(cleared->onset_frame_seq, 22u);
  EXPECT_FALSE(t.alerting());
}

TEST(AlertTrackerTest, RunOfOneRaisesOnTheFirstAnomalousFrame) {
  AlertTracker t(5.0, 2.0, 1, 1);
  auto raised = t.Update(50.0, 9, 90);
  ASSERT_TRUE(raised.has_value());
  EXPECT_EQ(raised->onset_frame_seq, 9u);
  auto cleared = t.Update(0.0, 10, 100);
  ASSERT_TRUE(cleared.has_value());
  EXPECT_FALSE(cleared->raised);
}

TEST(FrameScoreBuilderTest, ReportsRawZExceedanceAndAlerts) {
  auto model = CalibratedModel();
  mdf::v1::MonitoringOptions o;
  o.set_alert_threshold(5.0);
  o.set_clear_threshold(1.0);
  MonitorSettings s = *ResolveMonitoring(*model, o, 2, {}, 64, 1);
  FrameScoreBuilder builder(s);
  const ScoreCalibration& wrench = *s.calibration[2][2];
  // A window-2 result: only the newest frame's cells (t = 1) are scored.
  AnomalyResult r;
  r.num_timesteps = 2;
  r.num_modalities = 5;
  r.scores.assign(10, kNaN);
  r.scores[5 + 0] = 0.3;                            // pcd_partial (raw)
  r.scores[5 + 2] = wrench.mean + 10 * wrench.std;  // wrench, z = 10
  r.scores[5 + 4] = 1.0;                            // reward, z = 0
  mdf::v1::FrameScores f = builder.Build(r, 2, 42, 4200);
  EXPECT_EQ(f.frame_seq(), 42u);
  EXPECT_EQ(f.timestamp_ns(), 4200);
  EXPECT_EQ(f.window_length(), 2);
  ASSERT_EQ(f.scores_size(), 3);
  EXPECT_EQ(f.scores(0).modality(), "pcd_partial");
  EXPECT_FLOAT_EQ(f.scores(0).raw(), 0.3f);
  EXPECT_FALSE(f.scores(0).has_z_score());  // Not calibrated.
  EXPECT_FALSE(f.scores(0).has_exceedance());
  EXPECT_EQ(f.scores(1).modality(), "wrench");
  EXPECT_NEAR(f.scores(1).z_score(), 10.0, 1e-4);
  EXPECT_NEAR(f.scores(1).exceedance(), 1.0 / 102, 1e-6);  // Above all 101.
  EXPECT_TRUE(f.scores(1).alerting());
  EXPECT_NEAR(f.scores(2).z_score(), 0.0, 1e-6);
  EXPECT_FALSE(f.scores(2).alerting());
  EXPECT_EQ(f.argmax_modality(), "wrench");
  ASSERT_EQ(f.alerts_size(), 1);
  EXPECT_EQ(f.alerts(0).modality(), "wrench");
  EXPECT_EQ(f.alerts(0).transition(), mdf::v1::ALERT_TRANSITION_RAISED);
  EXPECT_EQ(f.alerts(0).frame_seq(), 42u);
  EXPECT_EQ(f.alerts(0).onset_frame_seq(), 42u);
  EXPECT_NEAR(f.alerts(0).z_score(), 10.0, 1e-4);

  // Next frame nominal: the wrench alert clears (clear_frames default 3).
  r.scores[5 + 2] = wrench.mean;
  for (int i = 0; i < 2; ++i) {
    EXPECT_EQ(builder.Build(r, 2, 43 + i, 0).alerts_size(), 0);
  }
  f = builder.Build(r, 2, 45, 0);
  ASSERT_EQ(f.alerts_size(), 1);
  EXPECT_EQ(f.alerts(0).transition(), mdf::v1::ALERT_TRANSITION_CLEARED);
  EXPECT_EQ(f.alerts(0).onset_frame_seq(), 43u);

  // A window of 1 has no usable calibration: raw only, no alerts.
  AnomalyResult r1;
  r1.num_timesteps = 1;
  r1.num_modalities = 5;
  r1.scores = {0.1, kNaN, 1e6, kNaN, 0.2};
  f = builder.Build(r1, 1, 1, 0);
  ASSERT_EQ(f.scores_size(), 3);
  EXPECT_FALSE(f.scores(1).has_z_score());
  EXPECT_EQ(f.alerts_size(), 0);
  EXPECT_EQ(f.argmax_modality(), "wrench");  // Raw ranking.
}

}  // namespace
}  // namespace mdf::serving
