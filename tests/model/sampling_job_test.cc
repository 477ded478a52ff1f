#include "model/sampling_job.h"

#include <cmath>

#include "common/status_matchers.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "model/normal_rng.h"
#include "model/run_job.h"
#include "tests/model/test_util.h"

namespace mdf {
namespace {

using ::mdf::testing::IsOk;
using ::mdf::testing::StatusIs;
using ::testing::HasSubstr;

class DdimSampleJobTest : public ::testing::Test {
 protected:
  void SetUp() override {
    model_ = ::mdf::testing::TinyModel(21);
    const ModelConfig& c = model_->config();
    D_ = c.feature_dim();
    M_ = c.num_modalities();
  }

  // Policy-like spec: h=2 history timesteps condition (except action of
  // t=0 discarded), future actions target, future obs discarded.
  SampleSpec PolicySpec(int T, int steps, float eta, uint64_t seed) const {
    SampleSpec s;
    s.num_timesteps = T;
    s.steps = steps;
    s.eta = eta;
    s.seed = seed;
    s.values.resize(size_t(T) * D_);
    for (size_t i = 0; i < s.values.size(); ++i) {
      s.values[i] = std::sin(0.37f * i);
    }
    for (int t = 0; t < T; ++t) {
      for (int m = 0; m < M_; ++m) {
        const bool action = m == 2;
        CellRole r;
        if (t < 2) {
          r = (action && t == 0) ? CellRole::kDiscard : CellRole::kCondition;
        } else {
          r = action ? CellRole::kTarget : CellRole::kDiscard;
        }
        s.roles.push_back(r);
      }
    }
    return s;
  }

  // Dims of cells with role r, as a [T*D] mask.
  std::vector<bool> Mask(const SampleSpec& s, CellRole r) const {
    std::vector<bool> mask(s.values.size(), false);
    const ModelConfig& c = model_->config();
    for (int t = 0; t < s.num_timesteps; ++t) {
      for (int m = 0; m < M_; ++m) {
        if (s.roles[t * M_ + m] != r) continue;
        for (int j = 0; j < c.modalities[m].feature_dim; ++j) {
          mask[t * D_ + c.feature_offset(m) + j] = true;
        }
      }
    }
    return mask;
  }

  std::vector<float> Sample(const SampleSpec& spec) {
    auto job = DdimSampleJob::Create(*model_, spec);
    EXPECT_THAT(job, IsOk());
    EXPECT_THAT(RunJob(*model_, **job, &ws_), IsOk());
    EXPECT_TRUE((*job)->done());
    const auto r = (*job)->result();
    return {r.begin(), r.end()};
  }

  std::shared_ptr<const Model> model_;
  ForwardWorkspace ws_;
  int D_ = 0, M_ = 0;
};

TEST_F(DdimSampleJobTest, ConditionCellsBitIdenticalAndDiscardUnchanged) {
  const SampleSpec spec = PolicySpec(6, 10, 0.5f, 3);
  auto job = *DdimSampleJob::Create(*model_, spec);
  const auto initial =
      std::vector<float>(job->result().begin(), job->result().end());
  ASSERT_THAT(RunJob(*model_, *job, &ws_), IsOk());
  const auto out = job->result();
  const auto cond = Mask(spec, CellRole::kCondition);
  const auto disc = Mask(spec, CellRole::kDiscard);
  const auto targ = Mask(spec, CellRole::kTarget);
  int moved = 0;
  for (size_t i = 0; i < out.size(); ++i) {
    if (cond[i]) {
      EXPECT_EQ(std::memcmp(&out[i], &spec.values[i], 4), 0) << i;
    } else if (disc[i]) {
      EXPECT_EQ(std::memcmp(&out[i], &initial[i], 4), 0) << i;
    } else {
      ASSERT_TRUE(targ[i]);
      moved += out[i] != initial[i];
      EXPECT_TRUE(std::isfinite(out[i]));
    }
  }
  EXPECT_GT(moved, 0);
}

TEST_F(DdimSampleJobTest, LevelsFollowRolesAndDdimTimesteps) {
  const SampleSpec spec = PolicySpec(4, 10, 0.0f, 1);
  auto job = *DdimSampleJob::Create(*model_, spec);
  EXPECT_EQ(job->remaining_steps(), 10);
  std::vector<float> eps(size_t(4) * D_, 0.0f);
  const float* e = eps.data();
  for (int step = 0; step < 10; ++step) {
    const auto windows = job->PendingWindows();
    ASSERT_EQ(windows.size(), 1u);
    for (int i = 0; i < 4 * M_; ++i) {
      const int32_t lv = windows[0].levels[i];
      switch (spec.roles[i]) {
        case CellRole::kCondition:
          EXPECT_EQ(lv, 0);
          break;
        case CellRole::kDiscard:
          EXPECT_EQ(lv, 999);
          break;
        case CellRole::kTarget:
          EXPECT_EQ(lv, 900 - 100 * step);
          break;
      }
    }
    job->Advance({&e, 1});
    EXPECT_EQ(job->remaining_steps(), 9 - step);
  }
  EXPECT_TRUE(job->done());
}

TEST_F(DdimSampleJobTest, OneStepMatchesDdimFormula) {
  SampleSpec spec = PolicySpec(3, 4, 0.0f, 9);
  auto job = *DdimSampleJob::Create(*model_, spec);
  const std::vector<float> x(job->result().begin(), job->result().end());
  std::vector<float> eps(x.size());
  for (size_t i = 0; i < eps.size(); ++i) eps[i] = 0.1f * std::cos(1.0f * i);
  const float* e = eps.data();
  job->Advance({&e, 1});
  const NoiseSchedule& s = model_->schedule();
  const double ab = s.alpha_bar(750), ab_prev = s.alpha_bar(500);
  const auto targ = Mask(spec, CellRole::kTarget);
  for (size_t i = 0; i < x.size(); ++i) {
    if (!targ[i]) continue;
    const double x0 = (x[i] - std::sqrt(1 - ab) * eps[i]) / std::sqrt(ab);
    const double want =
        std::sqrt(ab_prev) * x0 + std::sqrt(1 - ab_prev) * eps[i];
    EXPECT_NEAR(job->result()[i], want, 1e-5) << i;
  }
}

TEST_F(DdimSampleJobTest, SameSeedSameSampleDifferentSeedDiffers) {
  for (float eta : {0.0f, 1.0f}) {
    const auto a = Sample(PolicySpec(6, 8, eta, 42));
    const auto b = Sample(PolicySpec(6, 8, eta, 42));
    const auto c = Sample(PolicySpec(6, 8, eta, 43));
    EXPECT_EQ(a, b) << eta;
    EXPECT_NE(a, c) << eta;
  }
}

TEST_F(DdimSampleJobTest, FullThousandStepDeterministicSampleIsFinite) {
  const auto out = Sample(PolicySpec(6, 1000, 0.0f, 7));
  for (float v : out) ASSERT_TRUE(std::isfinite(v));
}

TEST_F(DdimSampleJobTest, ExplicitNoiseHookReproducesRngDraws) {
  const SampleSpec from_rng = PolicySpec(5, 6, 0.0f, 77);
  SampleSpec explicit_noise = PolicySpec(5, 6, 0.0f, 12345);
  NormalRng rng(77);
  explicit_noise.initial_noise.resize(size_t(5) * D_);
  explicit_noise.discard_noise.resize(size_t(5) * D_);
  rng.Fill(explicit_noise.initial_noise);
  rng.Fill(explicit_noise.discard_noise);
  EXPECT_EQ(Sample(from_rng), Sample(explicit_noise));
}

TEST_F(DdimSampleJobTest, NoisedConditionShownAtItsLevelAndReturnedClean) {
  SampleSpec spec = PolicySpec(4, 5, 0.0f, 11);
  spec.condition_levels.assign(size_t(4) * M_, 0);
  const int noised_cell = 1 * M_ + 0;  // t=1, first modality: a condition.
  ASSERT_EQ(spec.roles[noised_cell], CellRole::kCondition);
  spec.condition_levels[noised_cell] = 300;
  auto job = *DdimSampleJob::Create(*model_, spec);
  // The model sees sqrt(ab) x + sqrt(1-ab) eps, eps the RNG's third block.
  NormalRng rng(11);
  std::vector<float> block(size_t(4) * D_);
  rng.Fill(block);
  rng.Fill(block);
  rng.Fill(block);
  const double ab = model_->schedule().alpha_bar(300);
  const ModelConfig& c = model_->config();
  const WindowRef w = job->PendingWindows()[0];
  EXPECT_EQ(w.levels[noised_cell], 300);
  EXPECT_EQ(w.levels[0 * M_ + 0], 0);  // The other frame stays clean.
  for (int j = 0; j < c.modalities[0].feature_dim; ++j) {
    const size_t i = size_t(D_) + c.feature_offset(0) + j;
    EXPECT_NEAR(w.features[i],
                std::sqrt(ab) * spec.values[i] + std::sqrt(1 - ab) * block[i],
                1e-6)
        << j;
  }
  ASSERT_THAT(RunJob(*model_, *job, &ws_), IsOk());
  const auto cond = Mask(spec, CellRole::kCondition);
  for (size_t i = 0; i < cond.size(); ++i) {
    if (cond[i]) {
      EXPECT_EQ(std::memcmp(&job->result()[i], &spec.values[i], 4), 0) << i;
    }
  }
  // The noised context changes what is sampled.
  EXPECT_NE(Sample(spec), Sample(PolicySpec(4, 5, 0.0f, 11)));
}

TEST_F(DdimSampleJobTest, AllZeroConditionLevelsEqualNone) {
  for (float eta : {0.0f, 1.0f}) {
    SampleSpec zero = PolicySpec(5, 6, eta, 8);
    zero.condition_levels.assign(size_t(5) * M_, 0);
    // A level at a target cell is ignored and draws no extra noise.
    zero.condition_levels[4 * M_ + 2] = 500;
    EXPECT_EQ(Sample(zero), Sample(PolicySpec(5, 6, eta, 8))) << eta;
  }
}

TEST_F(DdimSampleJobTest, ConditionNoiseHookReproducesRngDraw) {
  SampleSpec from_rng = PolicySpec(4, 5, 0.0f, 31);
  from_rng.condition_levels.assign(size_t(4) * M_, 0);
  from_rng.condition_levels[1 * M_ + 1] = 700;
  SampleSpec hooked = from_rng;
  hooked.seed = 999;
  NormalRng rng(31);
  for (auto* v : {&hooked.initial_noise, &hooked.discard_noise,
                  &hooked.condition_noise}) {
    v->resize(size_t(4) * D_);
    rng.Fill(*v);
  }
  EXPECT_EQ(Sample(from_rng), Sample(hooked));
}

TEST_F(DdimSampleJobTest, ConsensusSampleIsTheMeanOfItsChains) {
  constexpr uint64_t kStep = 0x9E3779B97F4A7C15ull;  // Header's seed rule.
  for (float eta : {0.0f, 1.0f}) {
    SampleSpec spec = PolicySpec(5, 6, eta, 42);
    spec.condition_levels.assign(size_t(5) * M_, 0);
    spec.condition_levels[1 * M_ + 1] = 250;  // Noised context per chain too.
    spec.num_samples = 4;
    auto job = *DdimSampleJob::Create(*model_, spec);
    EXPECT_EQ(job->num_samples(), 4);
    EXPECT_EQ(job->PendingWindows().size(), 4u);  // One batch row per chain.
    ASSERT_THAT(RunJob(*model_, *job, &ws_), IsOk());
    const std::vector<float> mean(job->result().begin(), job->result().end());
    std::vector<std::vector<float>> chains;
    for (uint64_t n = 0; n < 4; ++n) {
      SampleSpec one = spec;
      one.num_samples = 1;
      one.seed = 42 + n * kStep;
      chains.push_back(Sample(one));
    }
    const auto target = Mask(spec, CellRole::kTarget);
    int distinct = 0;
    for (size_t i = 0; i < mean.size(); ++i) {
      if (!target[i]) {
        // Condition cells are the clean values; discards are chain 0's.
        EXPECT_EQ(mean[i], chains[0][i]) << i;
        continue;
      }
      const double expected =
          (double(chains[0][i]) + chains[1][i] + chains[2][i] + chains[3][i]) /
          4;
      EXPECT_NEAR(mean[i], expected, 1e-5) << i;
      distinct += chains[0][i] != chains[1][i];
    }
    EXPECT_GT(distinct, 0) << "chains must draw different noise";
  }
}

TEST_F(DdimSampleJobTest, ConsensusHooksSetChainZeroOnly) {
  SampleSpec spec = PolicySpec(4, 5, 0.0f, 9);
  spec.initial_noise.assign(size_t(4) * D_, 0.5f);
  spec.num_samples = 2;
  auto job = *DdimSampleJob::Create(*model_, spec);
  const auto target = Mask(spec, CellRole::kTarget);
  const WindowRef w0 = job->PendingWindows()[0], w1 = job->PendingWindows()[1];
  for (size_t i = 0; i < target.size(); ++i) {
    if (!target[i]) continue;
    EXPECT_EQ(w0.features[i], 0.5f) << i;
    EXPECT_NE(w1.features[i], 0.5f) << i;
  }
}

TEST_F(DdimSampleJobTest, ValidationNamesTheField) {
  SampleSpec s = PolicySpec(4, 10, 0.0f, 1);
  s.num_timesteps = 7;
  EXPECT_THAT(
      DdimSampleJob::Create(*model_, s),
      StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("num_timesteps")));
  s = PolicySpec(4, 10, 0.0f, 1);
  s.values.pop_back();
  EXPECT_THAT(
      DdimSampleJob::Create(*model_, s),
      StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("values")));
  s = PolicySpec(4, 10, 0.0f, 1);
  s.roles.pop_back();
  EXPECT_THAT(DdimSampleJob::Create(*model_, s),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("roles")));
  s = PolicySpec(4, 0, 0.0f, 1);
  EXPECT_THAT(DdimSampleJob::Create(*model_, s),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("steps")));
  s = PolicySpec(4, 10, -1.0f, 1);
  EXPECT_THAT(DdimSampleJob::Create(*model_, s),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("eta")));
  s = PolicySpec(4, 10, 0.0f, 1);
  s.initial_noise = {1.0f};
  EXPECT_THAT(
      DdimSampleJob::Create(*model_, s),
      StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("initial_noise")));
  s = PolicySpec(4, 10, 0.0f, 1);
  s.condition_levels.assign(3, 0);
  EXPECT_THAT(DdimSampleJob::Create(*model_, s),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("condition_levels: must be empty or hold")));
  s.condition_levels.assign(size_t(4) * M_, 0);
  s.condition_levels[M_] = 1000;
  EXPECT_THAT(DdimSampleJob::Create(*model_, s),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("must be in [0, 999], got 1000")));
  s.condition_levels[M_] = 10;
  s.condition_noise = {1.0f};
  EXPECT_THAT(DdimSampleJob::Create(*model_, s),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("condition_noise")));
  for (int n : {0, kMaxNumSamples + 1}) {
    s = PolicySpec(4, 10, 0.0f, 1);
    s.num_samples = n;
    EXPECT_THAT(DdimSampleJob::Create(*model_, s),
                StatusIs(absl::StatusCode::kInvalidArgument,
                         HasSubstr("num_samples: must be in [1, 64]")));
  }
  s = PolicySpec(4, 10, 0.0f, 1);
  s.values[D_ + 1] = std::nanf("");  // t=1 wrench: condition.
  EXPECT_THAT(DdimSampleJob::Create(*model_, s),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       HasSubstr("condition cell")));
}

}  // namespace
}  // namespace mdf
