#include "model/schedule.h"

#include "common/status_matchers.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace mdf {
namespace {

using ::mdf::testing::StatusIs;

TEST(NoiseScheduleTest, SquaredCosineKnownValues) {
  const NoiseSchedule s = *NoiseSchedule::SquaredCosine(1000);
  ASSERT_EQ(s.num_train_steps(), 1000);
  // Values from diffusers squaredcos_cap_v2 (double precision).
  EXPECT_NEAR(s.beta(0), 4.13e-5, 1e-7);
  EXPECT_NEAR(s.alpha_bar(0), 0.99996, 1e-5);
  EXPECT_NEAR(s.alpha_bar(499), 0.4938, 1e-4);
  EXPECT_NEAR(s.alpha_bar(799), 0.0940, 1e-4);
  EXPECT_DOUBLE_EQ(s.beta(999), 0.999);  // The cap.
  EXPECT_NEAR(s.alpha_bar(999), 2.4e-9, 0.2e-9);
  EXPECT_DOUBLE_EQ(s.alpha_bar_prev(0), 1.0);
}

TEST(NoiseScheduleTest, AlphaBarStrictlyDecreasing) {
  const NoiseSchedule s = *NoiseSchedule::SquaredCosine(1000);
  for (int k = 1; k < 1000; ++k) {
    ASSERT_LT(s.alpha_bar(k), s.alpha_bar(k - 1)) << k;
    ASSERT_GT(s.beta(k), 0.0);
  }
}

TEST(NoiseScheduleTest, DdimTimestepsLeadingSpacing) {
  const NoiseSchedule s = *NoiseSchedule::SquaredCosine(1000);
  const std::vector<int> t200 = *s.DdimTimesteps(200);
  ASSERT_EQ(t200.size(), 200u);
  EXPECT_EQ(t200.front(), 995);
  EXPECT_EQ(t200[1], 990);
  EXPECT_EQ(t200.back(), 0);
  const std::vector<int> t3 = *s.DdimTimesteps(3);
  EXPECT_EQ(t3, (std::vector<int>{666, 333, 0}));
  EXPECT_EQ(s.DdimTimesteps(1000)->front(), 999);
  EXPECT_THAT(s.DdimTimesteps(0), StatusIs(absl::StatusCode::kInvalidArgument));
  EXPECT_THAT(s.DdimTimesteps(1001),
              StatusIs(absl::StatusCode::kInvalidArgument));
}

TEST(NoiseScheduleTest, PosteriorMatchesDdpmAndKlWeight) {
  const NoiseSchedule s = *NoiseSchedule::SquaredCosine(1000);
  for (int k : {1, 10, 500, 998}) {
    const NoiseSchedule::Posterior p = s.posterior(k);
    // With x⁰ = x^k / √ᾱ_k (ε = 0) the posterior mean is x^k / √α_k.
    const double xk = 1.0;
    const double mean =
        p.coef_x0 * xk / std::sqrt(s.alpha_bar(k)) + p.coef_xk * xk;
    EXPECT_NEAR(mean, xk / std::sqrt(s.alpha(k)), 1e-9) << k;
    // KL weight = (coefficient of ε in μ̃)² / (2 β̃).
    const double c_eps =
        s.beta(k) / (std::sqrt(s.alpha(k)) * std::sqrt(1 - s.alpha_bar(k)));
    EXPECT_NEAR(s.AnomalyKlWeight(k), c_eps * c_eps / (2 * p.variance),
                1e-9 * s.AnomalyKlWeight(k))
        << k;
  }
  EXPECT_DOUBLE_EQ(s.posterior(0).variance, 0.0);
}

TEST(NoiseScheduleTest, RejectsBadParameters) {
  EXPECT_THAT(NoiseSchedule::SquaredCosine(1),
              StatusIs(absl::StatusCode::kInvalidArgument));
  EXPECT_THAT(NoiseSchedule::SquaredCosine(100, 1.0),
              StatusIs(absl::StatusCode::kInvalidArgument));
}

}  // namespace
}  // namespace mdf
