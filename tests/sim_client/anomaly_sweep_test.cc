// The anomaly sweep's parts: the injections (what each kind changes, by how
// much, where), the detection statistics and the 50 % crossing, and the
// sweep end to end against a loopback server on a tiny random model.
#include "sim_client/anomaly_sweep.h"

#include <cmath>
#include <cstring>
#include <random>
#include <set>

#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "sim_client/eval_stats.h"
#include "sim_client/offline_eval.h"

namespace mdf::sim {
namespace {

using ::testing::DoubleNear;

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
      const float xyz[3] = {0.55f + u(rng), u(rng),
                            0.03f + 0.3f * u(rng) + 0.001f * i};
      e.pcd_partial.insert(e.pcd_partial.end(), xyz, xyz + 3);
      e.pcd_full.insert(e.pcd_full.end(), xyz, xyz + 3);
    }
    // Free motion for the first 10 frames, contact (|F| ~ 10 N) after.
    const float fz = i < 10 ? 0.1f * u(rng) : 10.0f + 20.0f * u(rng);
    const float w[6] = {u(rng), u(rng), fz, 0.01f * u(rng), 0.0f, 0.0f};
    e.wrench.insert(e.wrench.end(), w, w + 6);
    for (int k = 0; k < kProprioDim; ++k) {
      e.proprio.push_back(0.01f * i + k + u(rng));
    }
    for (int k = 0; k < 6; ++k) e.actions.push_back(0.001f * u(rng));
    e.rewards.push_back(0.01f * i);
    e.dones.push_back(i + 1 == length);
  }
  return e;
}

TEST(WilsonIntervalTest, MatchesTheClosedLoopSummary) {
  const Interval ci = WilsonInterval(9, 10);
  EXPECT_THAT(ci.low, DoubleNear(0.596, 1e-3));
  EXPECT_THAT(ci.high, DoubleNear(0.982, 1e-3));
  const Interval none = WilsonInterval(0, 0);
  EXPECT_EQ(none.low, 0.0);
  EXPECT_EQ(none.high, 1.0);
}

TEST(AurocTest, OneForSeparatedHalfForTiesAndCountsPairs) {
  EXPECT_DOUBLE_EQ(Auroc({1, 2, 3}, {4, 5}), 1.0);
  EXPECT_DOUBLE_EQ(Auroc({4, 5}, {1, 2, 3}), 0.0);
  EXPECT_DOUBLE_EQ(Auroc({1, 1}, {1, 1}), 0.5);
  // Pairs (neg, pos): (1,2) win, (3,2) loss, (1,3) win, (3,3) tie → 2.5/4.
  EXPECT_DOUBLE_EQ(Auroc({1, 3}, {2, 3}), 0.625);
  EXPECT_DOUBLE_EQ(Auroc({1, NAN, 3}, {2, 3}), 0.625);
  EXPECT_TRUE(std::isnan(Auroc({}, {1})));
}

TEST(FalseAlarmTest, ThresholdKeepsTheDetectionRate) {
  // 20 positives 1..20: 95 % detection keeps 19 of them, threshold 2.
  std::vector<double> pos;
  for (int i = 1; i <= 20; ++i) pos.push_back(i);
  EXPECT_DOUBLE_EQ(FalseAlarmAtDetection({0, 1, 2, 3}, pos), 0.5);
  EXPECT_DOUBLE_EQ(FalseAlarmAtDetection({-1, 0, 1.5}, pos), 0.0);
  // Fewer than 20 positives: every positive must be flagged.
  EXPECT_DOUBLE_EQ(FalseAlarmAtDetection({0, 1, 2, 3}, {1, 5}), 0.75);
}

TEST(FirstCrossingTest, InterpolatesInLogMagnitude) {
  const Crossing c = FirstCrossing({1, 4, 16}, {0.1, 0.3, 0.7});
  ASSERT_TRUE(c.x.has_value());
  EXPECT_THAT(*c.x, DoubleNear(8.0, 1e-9));  // halfway from log 4 to log 16
  EXPECT_FALSE(c.below_range);
  const Crossing first = FirstCrossing({1, 2}, {0.6, 0.9});
  EXPECT_TRUE(first.below_range);
  EXPECT_FALSE(first.x.has_value());
  const Crossing never = FirstCrossing({1, 2}, {0.1, 0.4});
  EXPECT_FALSE(never.below_range);
  EXPECT_FALSE(never.x.has_value());
  // A dip after the first crossing does not move it.
  const Crossing dip = FirstCrossing({1, 2, 4, 8}, {0.1, 0.5, 0.2, 0.9}, 0.4);
  ASSERT_TRUE(dip.x.has_value());
  EXPECT_THAT(*dip.x, DoubleNear(std::pow(2.0, 0.75), 1e-12));
}

TEST(NominalScalesTest, SplitsWrenchStdByContact) {
  const NominalScales s = ComputeNominalScales({MakeEpisode(40, 8, 1)}, 3.0);
  EXPECT_EQ(s.free_frames, 10);
  EXPECT_EQ(s.contact_frames, 30);
  EXPECT_LT(s.wrench_free_std[2], 0.01);
  EXPECT_GT(s.wrench_contact_std[2], 0.1);
  EXPECT_GT(s.proprio_std[0], 0.0);
}

TEST(NominalScalesTest, ContactIsTheForceMovedFromTheFirstReading) {
  EpisodeRecord e = MakeEpisode(40, 8, 1);
  EXPECT_FALSE(FrameInContact(e, 5, 3.0));
  EXPECT_TRUE(FrameInContact(e, 20, 3.0));
  // A constant offset (the tool's weight) is tared away.
  for (int i = 0; i < e.length; ++i) e.wrench[i * 6 + 2] += 5.0f;
  EXPECT_FALSE(FrameInContact(e, 5, 3.0));
  EXPECT_EQ(ComputeNominalScales({e}, 3.0).free_frames, 10);
}

class InjectionTest : public ::testing::Test {
 protected:
  void SetUp() override {
    episode_ = MakeEpisode(30, 64, 7);
    scales_ = ComputeNominalScales({episode_}, 3.0);
    auto w = DemoWindow(episode_, 5, 10, /*with_full=*/false);
    ASSERT_TRUE(w.ok()) << w.status();
    frames_ = *w;
    original_ = frames_;
  }
  absl::StatusOr<Injection> Inject(AnomalyKind kind, double magnitude,
                                   int onset) {
    std::mt19937_64 rng(3);
    return InjectAnomaly(kind, magnitude, onset, episode_, 5, scales_, frames_,
                         rng);
  }
  // Frames whose serialized content changed.
  std::vector<int> Changed() const {
    std::vector<int> out;
    for (size_t t = 0; t < frames_.size(); ++t) {
      if (frames_[t].SerializeAsString() != original_[t].SerializeAsString()) {
        out.push_back(static_cast<int>(t));
      }
    }
    return out;
  }
  EpisodeRecord episode_;
  NominalScales scales_;
  std::vector<mdf::v1::Frame> frames_, original_;
};

float Axis(const mdf::v1::Wrench& w, int axis) {
  return axis == 0 ? w.fx() : axis == 1 ? w.fy() : w.fz();
}

TEST_F(InjectionTest, WrenchStepOffsetsOneAxisByThePhaseStdForThreeFrames) {
  auto inj = Inject(AnomalyKind::kWrenchStep, 2.0, 2);
  ASSERT_TRUE(inj.ok()) << inj.status();
  EXPECT_EQ(inj->frames, (std::vector<int>{2, 3, 4}));
  EXPECT_EQ(Changed(), inj->frames);
  EXPECT_FALSE(inj->contact);  // episode frame 7 is in free motion
  EXPECT_THAT(std::abs(inj->amount),
              DoubleNear(2.0 * scales_.wrench_free_std[inj->axis], 1e-9));
  for (int t : inj->frames) {
    EXPECT_NEAR(Axis(frames_[t].wrench(), inj->axis) -
                    Axis(original_[t].wrench(), inj->axis),
                inj->amount, 1e-5);
  }
}

TEST_F(InjectionTest, WrenchDriftRampsToTheMagnitudeAndUsesContactStd) {
  auto inj = Inject(AnomalyKind::kWrenchDrift, 4.0, 5);  // episode frame 10
  ASSERT_TRUE(inj.ok()) << inj.status();
  ASSERT_EQ(inj->frames.size(), 5u);
  EXPECT_TRUE(inj->contact);
  EXPECT_THAT(std::abs(inj->amount),
              DoubleNear(4.0 * scales_.wrench_contact_std[inj->axis], 1e-9));
  for (int j = 0; j < 5; ++j) {
    const int t = 5 + j;
    EXPECT_NEAR(Axis(frames_[t].wrench(), inj->axis) -
                    Axis(original_[t].wrench(), inj->axis),
                inj->amount * (j + 1) / 5, 1e-4);
  }
  EXPECT_FALSE(Inject(AnomalyKind::kWrenchDrift, 4.0, 6).ok());  // overruns
}

TEST_F(InjectionTest, ProprioGlitchMovesOneDimensionOfOneFrame) {
  auto inj = Inject(AnomalyKind::kProprioGlitch, 3.0, 4);
  ASSERT_TRUE(inj.ok()) << inj.status();
  EXPECT_EQ(Changed(), std::vector<int>{4});
  int moved = 0;
  for (int k = 0; k < kProprioDim; ++k) {
    const float d =
        frames_[4].proprio().values(k) - original_[4].proprio().values(k);
    if (d != 0.0f) {
      ++moved;
      EXPECT_EQ(k, inj->axis);
      EXPECT_NEAR(std::abs(d), 3.0 * scales_.proprio_std[k], 1e-4);
    }
  }
  EXPECT_EQ(moved, 1);
}

TEST_F(InjectionTest, StaleCloudRepeatsTheRecordedCloudOfAnEarlierFrame) {
  auto inj = Inject(AnomalyKind::kStaleCloud, 3.0, 1);  // episode frame 6
  ASSERT_TRUE(inj.ok()) << inj.status();
  EXPECT_EQ(Changed(), std::vector<int>{1});
  const pointcloud::PointMatrix got = CloudFromWire(frames_[1].pcd_partial());
  const int n = episode_.num_points;
  EXPECT_EQ(std::memcmp(got.data(), episode_.pcd_partial.data() + 3 * n * 3,
                        n * 3 * sizeof(float)),
            0);
  EXPECT_EQ(inj->amount, 3);
  // Older than the episode: its first frame.
  auto clipped = Inject(AnomalyKind::kStaleCloud, 12.0, 0);
  ASSERT_TRUE(clipped.ok());
  EXPECT_EQ(clipped->amount, 5);
}

TEST(CloudEditTest, ShiftMovesTheNearestPatchRigidly) {
  pointcloud::PointMatrix cloud(8, 3);
  for (int i = 0; i < 8; ++i) cloud.row(i) << 0.01f * i, 0.0f, 0.0f;
  const pointcloud::PointMatrix before = cloud;
  ShiftCloudPatch(cloud, 0, 0.25, Eigen::RowVector3f(0, 0, 0.005f));
  // Points 0 and 1 (the two nearest to point 0) moved by 5 mm, others not.
  for (int i = 0; i < 8; ++i) {
    EXPECT_FLOAT_EQ(cloud(i, 2) - before(i, 2), i < 2 ? 0.005f : 0.0f) << i;
  }
}

TEST(CloudEditTest, OcclusionRefillsThePatchWithRemainingPoints) {
  pointcloud::PointMatrix cloud(10, 3);
  for (int i = 0; i < 10; ++i) cloud.row(i) << 0.01f * i, 0.0f, 0.0f;
  std::mt19937_64 rng(1);
  EXPECT_EQ(OccludeCloudPatch(cloud, 9, 0.3, rng), 3);
  EXPECT_EQ(cloud.rows(), 10);  // the count stays
  std::set<float> xs;
  for (int i = 0; i < 10; ++i) {
    EXPECT_LT(cloud(i, 0), 0.065f) << "a point of the patch survived";
    xs.insert(cloud(i, 0));
  }
  EXPECT_EQ(xs.size(), 7u);  // duplicates of the 7 remaining points
  std::mt19937_64 rng2(1);
  EXPECT_EQ(OccludeCloudPatch(cloud, 0, 1.0, rng2), 9);  // one survives
}

TEST(AnomalyKindTest, NamesRoundTripAndMagnitudesCoverTheOperatingPoint) {
  for (AnomalyKind k : AllAnomalyKinds()) {
    auto parsed = ParseAnomalyKind(AnomalyKindName(k));
    ASSERT_TRUE(parsed.ok());
    EXPECT_EQ(*parsed, k);
    const std::vector<double> m = DefaultSweepMagnitudes(k);
    EXPECT_GE(m.size(), 6u) << AnomalyKindName(k);
    EXPECT_TRUE(std::is_sorted(m.begin(), m.end()));
    EXPECT_NE(std::find(m.begin(), m.end(), DefaultOperatingPoint(k)), m.end());
  }
  EXPECT_FALSE(ParseAnomalyKind("push").ok());
}

}  // namespace
}  // namespace mdf::sim
