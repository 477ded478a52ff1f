#include "model/anomaly_job.h"

#include <cmath>
#include <set>

#include "absl/strings/str_cat.h"

#include "common/status_matchers.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "model/normal_rng.h"
#include "model/random_init.h"
#include "model/run_job.h"
#include "tests/model/test_util.h"

namespace mdf {
namespace {

using ::mdf::testing::IsOk;
using ::mdf::testing::StatusIs;
using ::testing::HasSubstr;

class AnomalyJobTest : public ::testing::Test {
 protected:
  void SetUp() override {
    model_ = ::mdf::testing::TinyModel(31);
    D_ = model_->config().feature_dim();
    M_ = model_->config().num_modalities();
  }

  AnomalySpec Spec(int T, AnomalyMode mode) const {
    AnomalySpec s;
    s.num_timesteps = T;
    s.mode = mode;
    s.levels = {20, 200, 500};
    s.draws = 2;
    s.seed = 5;
    s.values.resize(size_t(T) * D_);
    for (size_t i = 0; i < s.values.size(); ++i)
      s.values[i] = std::cos(0.3f * i);
    return s;
  }

  AnomalyResult Score(const AnomalySpec& spec, int* windows = nullptr) {
    auto job = AnomalyJob::Create(*model_, spec);
    EXPECT_THAT(job, IsOk());
    if (windows) *windows = (*job)->num_windows();
    EXPECT_EQ((*job)->remaining_steps(), 1);
    EXPECT_THAT(RunJob(*model_, **job, &ws_), IsOk());
    EXPECT_EQ((*job)->remaining_steps(), 0);
    return (*job)->result();
  }

  std::shared_ptr<const Model> model_;
  ForwardWorkspace ws_;
  int D_ = 0, M_ = 0;
};

TEST_F(AnomalyJobTest, SweepingIssuesEveryQueryInOneRound) {
  const AnomalySpec spec = Spec(5, AnomalyMode::kSweeping);
  auto job = *AnomalyJob::Create(*model_, spec);
  const auto windows = job->PendingWindows();
  ASSERT_EQ(windows.size(), size_t(5 * M_ * 3 * 2));
  // Each window noises exactly one cell, at one of the levels.
  std::set<int> levels_seen;
  for (const WindowRef& w : windows) {
    int noised = 0;
    for (int i = 0; i < 5 * M_; ++i) {
      if (w.levels[i] != 0) {
        ++noised;
        levels_seen.insert(w.levels[i]);
      }
    }
    EXPECT_EQ(noised, 1);
  }
  EXPECT_EQ(levels_seen, (std::set<int>{20, 200, 500}));
}

TEST_F(AnomalyJobTest, SweepingMapShapeAndArgmax) {
  int windows = 0;
  const AnomalyResult r = Score(Spec(4, AnomalyMode::kSweeping), &windows);
  EXPECT_EQ(windows, 4 * M_ * 3 * 2);
  ASSERT_EQ(r.scores.size(), size_t(4 * M_));
  EXPECT_EQ(r.num_timesteps, 4);
  EXPECT_EQ(r.num_modalities, M_);
  int best = 0;
  for (int i = 0; i < 4 * M_; ++i) {
    EXPECT_TRUE(std::isfinite(r.scores[i]));
    EXPECT_GE(r.scores[i], 0.0);
    if (r.scores[i] > r.scores[best]) best = i;
  }
  EXPECT_EQ(r.argmax_t, best / M_);
  EXPECT_EQ(r.argmax_m, best % M_);
  EXPECT_FALSE(r.z_scored);
}

TEST_F(AnomalyJobTest, GlobalUsesOneWindowPerLevelAndDraw) {
  int windows = 0;
  const AnomalyResult r = Score(Spec(4, AnomalyMode::kGlobal), &windows);
  EXPECT_EQ(windows, 3 * 2);
  ASSERT_EQ(r.scores.size(), size_t(4 * M_));
  for (double s : r.scores) EXPECT_TRUE(std::isfinite(s));
  // Different from sweeping (other cells are noised too).
  const AnomalyResult sw = Score(Spec(4, AnomalyMode::kSweeping));
  EXPECT_NE(r.scores, sw.scores);
}

TEST_F(AnomalyJobTest, ScoreMatchesKlFormulaForOneCell) {
  // Recompute cell (1, wrench) by hand: windows of that cell, KL weight,
  // mean over the cell's dims, mean over levels and draws.
  AnomalySpec spec = Spec(3, AnomalyMode::kSweeping);
  auto job = *AnomalyJob::Create(*model_, spec);
  const int cell = 1 * M_ + 1;
  const int off = model_->config().feature_offset(1);
  const int dims = model_->config().modalities[1].feature_dim;
  NormalRng rng(spec.seed);
  std::vector<float> eps(size_t(3) * 2 * 3 * D_);
  rng.Fill(eps);
  double want = 0;
  int used = 0;
  const auto windows = job->PendingWindows();
  int q = 0;
  for (int l = 0; l < 3; ++l) {
    for (int d = 0; d < 2; ++d) {
      for (int c = 0; c < 3 * M_; ++c, ++q) {
        if (c != cell) continue;
        std::vector<float> eh(size_t(3) * D_);
        float* p = eh.data();
        ASSERT_THAT(model_->PredictNoise({&windows[q], 1}, {&p, 1}, &ws_),
                    IsOk());
        const float* e = &eps[(size_t(l) * 2 + d) * 3 * D_];
        double sq = 0;
        for (int j = 0; j < dims; ++j) {
          const int i = 1 * D_ + off + j;
          sq += (e[i] - eh[i]) * double(e[i] - eh[i]);
        }
        want += model_->schedule().AnomalyKlWeight(spec.levels[l]) * sq / dims;
        ++used;
      }
    }
  }
  ASSERT_EQ(used, 6);
  ASSERT_THAT(RunJob(*model_, *job, &ws_), IsOk());
  EXPECT_NEAR(job->result().scores[cell], want / 6, 1e-6 * want);
}

TEST_F(AnomalyJobTest, ZScoreUsesNominalStats) {
  ModelFile f{TinyConfig(), RandomWeights(TinyConfig(), 31), ""};
  for (int m = 0; m < M_; ++m) {
    f.config.modalities[m].anomaly_nominal = NominalScore{0.5 * m, 2.0 + m};
  }
  model_ = *Model::FromFile(std::move(f));
  AnomalySpec spec = Spec(3, AnomalyMode::kSweeping);
  const AnomalyResult raw = Score(spec);
  spec.z_score = true;
  const AnomalyResult z = Score(spec);
  EXPECT_TRUE(z.z_scored);
  for (int i = 0; i < 3 * M_; ++i) {
    const int m = i % M_;
    EXPECT_NEAR(z.scores[i], (raw.scores[i] - 0.5 * m) / (2.0 + m), 1e-9);
  }
}

TEST_F(AnomalyJobTest, ZScoreWithoutNominalStatsFails) {
  AnomalySpec spec = Spec(3, AnomalyMode::kSweeping);
  spec.z_score = true;
  EXPECT_THAT(AnomalyJob::Create(*model_, spec),
              StatusIs(absl::StatusCode::kFailedPrecondition,
                       HasSubstr("pcd_partial")));
}

TEST_F(AnomalyJobTest, UnavailableCellsAreNotScored) {
  AnomalySpec spec = Spec(3, AnomalyMode::kSweeping);
  spec.available.assign(3 * M_, 1);
  spec.available[0] = 0;
  spec.available[4] = 0;
  int windows = 0;
  const AnomalyResult r = Score(spec, &windows);
  EXPECT_EQ(windows, (3 * M_ - 2) * 3 * 2);
  EXPECT_TRUE(std::isnan(r.scores[0]));
  EXPECT_TRUE(std::isnan(r.scores[4]));
  EXPECT_NE(r.argmax_t * M_ + r.argmax_m, 0);
  EXPECT_TRUE(std::isfinite(r.scores[1]));
}

TEST_F(AnomalyJobTest, ExplicitEpsHookReproducesRngAndSeedDeterminism) {
  const AnomalySpec a = Spec(3, AnomalyMode::kGlobal);
  AnomalySpec b = Spec(3, AnomalyMode::kGlobal);
  b.seed = 999;
  NormalRng rng(a.seed);
  b.eps.resize(size_t(3) * 2 * 3 * D_);
  rng.Fill(b.eps);
  EXPECT_EQ(Score(a).scores, Score(b).scores);
  b.eps.clear();
  EXPECT_NE(Score(a).scores, Score(b).scores);
}

TEST_F(AnomalyJobTest, ValidationNamesTheField) {
  AnomalySpec s = Spec(3, AnomalyMode::kSweeping);
  s.levels = {10, 0};
  EXPECT_THAT(
      AnomalyJob::Create(*model_, s),
      StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("levels[1]")));
  s = Spec(3, AnomalyMode::kSweeping);
  s.draws = -1;
  EXPECT_THAT(AnomalyJob::Create(*model_, s),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("draws")));
  s = Spec(3, AnomalyMode::kSweeping);
  s.values[2] = INFINITY;
  EXPECT_THAT(
      AnomalyJob::Create(*model_, s),
      StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("values[2]")));
  s = Spec(3, AnomalyMode::kSweeping);
  s.available = {1};
  EXPECT_THAT(
      AnomalyJob::Create(*model_, s),
      StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("available")));
  s = Spec(3, AnomalyMode::kSweeping);
  s.eps = {1.0f};
  EXPECT_THAT(AnomalyJob::Create(*model_, s),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("eps")));
  // Config defaults fill empty levels/draws.
  s = Spec(2, AnomalyMode::kSweeping);
  s.levels.clear();
  s.draws = 0;
  auto job = AnomalyJob::Create(*model_, s);
  ASSERT_THAT(job, IsOk());
  EXPECT_EQ((*job)->num_windows(), 2 * M_ * 3 * 2);  // Tiny: 3 levels, 2 draws.
}

TEST_F(AnomalyJobTest, ScoredMaskSweepsOnlyThoseCellsAndMatchesTheFullMap) {
  AnomalySpec spec = Spec(3, AnomalyMode::kSweeping);
  const AnomalyResult full = Score(spec);
  // Only the newest frame's cells: the others stay clean conditions, so each
  // scored cell sees exactly the windows it saw in the full sweep.
  spec.scored.assign(3 * M_, 0);
  for (int m = 0; m < M_; ++m) spec.scored[2 * M_ + m] = 1;
  int windows = 0;
  const AnomalyResult newest = Score(spec, &windows);
  EXPECT_EQ(windows, M_ * 3 * 2);
  for (int cell = 0; cell < 3 * M_; ++cell) {
    if (cell >= 2 * M_) {
      EXPECT_DOUBLE_EQ(newest.scores[cell], full.scores[cell]) << cell;
    } else {
      EXPECT_TRUE(std::isnan(newest.scores[cell])) << cell;
    }
  }
  EXPECT_EQ(newest.argmax_t, 2);
}

TEST_F(AnomalyJobTest, ScoredCellMustBeAvailable) {
  AnomalySpec spec = Spec(2, AnomalyMode::kSweeping);
  spec.available.assign(2 * M_, 1);
  spec.available[M_] = 0;
  spec.scored.assign(2 * M_, 0);
  spec.scored[M_] = 1;
  EXPECT_THAT(AnomalyJob::Create(*model_, spec),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr(absl::StrCat("scored[", M_, "]"))));
  spec.scored = {1};
  EXPECT_THAT(
      AnomalyJob::Create(*model_, spec),
      StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("scored")));
  spec = Spec(2, AnomalyMode::kSweeping);
  spec.max_windows_per_step = -1;
  EXPECT_THAT(AnomalyJob::Create(*model_, spec),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("max_windows_per_step")));
}

TEST_F(AnomalyJobTest, RoundsOfAtMostMaxWindowsGiveTheSameScores) {
  AnomalySpec spec = Spec(3, AnomalyMode::kSweeping);
  const AnomalyResult one_round = Score(spec);
  const int total = 3 * M_ * 3 * 2;
  spec.max_windows_per_step = 7;
  auto job = *AnomalyJob::Create(*model_, spec);
  EXPECT_EQ(job->remaining_steps(), (total + 6) / 7);
  int rounds = 0, windows = 0;
  const int D = D_;
  while (!job->done()) {
    const auto pending = job->PendingWindows();
    ASSERT_LE(pending.size(), 7u);
    ASSERT_GT(pending.size(), 0u);
    windows += static_cast<int>(pending.size());
    std::vector<std::vector<float>> eps(pending.size());
    std::vector<float*> out;
    std::vector<const float*> in;
    for (size_t i = 0; i < pending.size(); ++i) {
      eps[i].resize(size_t(pending[i].num_timesteps) * D);
      out.push_back(eps[i].data());
      in.push_back(eps[i].data());
    }
    ASSERT_THAT(model_->PredictNoise(pending, out, &ws_), IsOk());
    const int before = job->remaining_steps();
    job->Advance(in);
    ++rounds;
    EXPECT_EQ(job->remaining_steps(), job->done() ? 0 : before - 1);
  }
  EXPECT_EQ(windows, total);
  EXPECT_EQ(rounds, (total + 6) / 7);
  EXPECT_EQ(job->result().scores, one_round.scores);
  EXPECT_EQ(job->result().argmax_t, one_round.argmax_t);
  EXPECT_EQ(job->result().argmax_m, one_round.argmax_m);
}

}  // namespace
}  // namespace mdf
