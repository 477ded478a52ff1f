// The stage-2 level samplers give every cell the level its inference use
// will see: the policy blocks (DESIGN.md §1) in the share of rows asked for,
// history actions discarded when asked, and only target cells in the loss.
#include "model/train/level_sampler.h"

#include <torch/torch.h>

#include "gtest/gtest.h"

namespace mdf::train {
namespace {

// Modality order of the peg models: pcd_partial, pcd_full, wrench, action,
// proprio, reward.
constexpr int kPcdFull = 1, kAction = 3, kReward = 5, kM = 6, kK = 100;
constexpr int64_t kB = 512, kT = 10;

SamplerSpec PolicySpec(double fraction, bool discard) {
  SamplerSpec s;
  s.kind = LevelSamplerKind::kIidUniform;
  s.policy_window_fraction = fraction;
  s.policy_max_history = 2;
  s.discard_past_actions = discard;
  s.action_index = kAction;
  s.pcd_full_index = kPcdFull;
  return s;
}

// History length of a policy-block row: the first t whose observations are
// at K-1.
int64_t Split(const torch::Tensor& levels_row) {
  for (int64_t t = 0; t < kT; ++t) {
    if (levels_row[t][0].item<int64_t>() == kK - 1) return t;
  }
  return kT;
}

TEST(LevelSamplerTest, PolicyRowsHaveTheInferenceBlocks) {
  torch::manual_seed(3);
  const torch::Tensor lengths = torch::full({kB}, kT, torch::kInt64);
  const LevelDraw d =
      DrawLevels(PolicySpec(1.0, /*discard=*/true), kB, kT, kM, kK, lengths);
  ASSERT_EQ(d.levels.sizes(), (std::vector<int64_t>{kB, kT, kM}));
  int histories[3] = {0, 0, 0};
  for (int64_t b = 0; b < kB; ++b) {
    const torch::Tensor row = d.levels[b];
    const int64_t h = Split(row);
    ASSERT_GE(h, 1);
    ASSERT_LE(h, 2);  // policy_max_history
    ++histories[h];
    const int64_t k = row[h][kAction].item<int64_t>();
    for (int64_t t = 0; t < kT; ++t) {
      for (int m = 0; m < kM; ++m) {
        const int64_t level = row[t][m].item<int64_t>();
        const bool loss = d.loss[b][t][m].item<bool>();
        if (t < h && m == kAction) {
          EXPECT_EQ(level, kK - 1) << "history action discarded";
          EXPECT_FALSE(loss);
        } else if (t < h && m == kPcdFull) {
          EXPECT_EQ(level, k) << "state estimation at the actions' level";
          EXPECT_TRUE(loss);
        } else if (t < h) {
          EXPECT_EQ(level, 0) << "history observations clean";
          EXPECT_FALSE(loss);
        } else if (m == kAction) {
          EXPECT_EQ(level, k) << "future actions share one level";
          EXPECT_TRUE(loss);
        } else {
          EXPECT_EQ(level, kK - 1) << "future observations discarded";
          EXPECT_FALSE(loss);
        }
      }
    }
  }
  // Both history lengths are drawn (uniform: ~256 each of 512).
  EXPECT_GT(histories[1], 150);
  EXPECT_GT(histories[2], 150);
}

TEST(LevelSamplerTest, PastActionsStayCleanUnlessDiscarded) {
  torch::manual_seed(4);
  const torch::Tensor lengths = torch::full({kB}, kT, torch::kInt64);
  const LevelDraw d =
      DrawLevels(PolicySpec(1.0, /*discard=*/false), kB, kT, kM, kK, lengths);
  for (int64_t b = 0; b < kB; ++b) {
    const int64_t h = Split(d.levels[b]);
    for (int64_t t = 0; t < h; ++t) {
      EXPECT_EQ(d.levels[b][t][kAction].item<int64_t>(), 0);
    }
  }
}

TEST(LevelSamplerTest, FractionOfRowsGetsPolicyBlocksTheRestIid) {
  torch::manual_seed(5);
  const torch::Tensor lengths = torch::full({kB}, kT, torch::kInt64);
  const LevelDraw d =
      DrawLevels(PolicySpec(0.5, /*discard=*/true), kB, kT, kM, kK, lengths);
  int policy_rows = 0;
  for (int64_t b = 0; b < kB; ++b) {
    // Policy rows put every future observation at K-1 and leave the
    // history observations out of the loss; i.i.d. rows have every cell in
    // the loss.
    const bool all_in_loss = d.loss[b].all().item<bool>();
    if (!all_in_loss) {
      ++policy_rows;
      const int64_t h = Split(d.levels[b]);
      EXPECT_EQ(d.levels[b][kT - 1][0].item<int64_t>(), kK - 1);
      EXPECT_EQ(d.levels[b][0][kAction].item<int64_t>(), kK - 1);
      EXPECT_LE(h, 2);
    }
  }
  EXPECT_GT(policy_rows, 200);
  EXPECT_LT(policy_rows, 312);
  // The i.i.d. rows use the whole level range.
  EXPECT_EQ(d.levels.min().item<int64_t>(), 0);
  EXPECT_EQ(d.levels.max().item<int64_t>(), kK - 1);
}

TEST(LevelSamplerTest, BinaryMaskHasNoStateTargetAndRespectsLengths) {
  torch::manual_seed(6);
  SamplerSpec s = PolicySpec(0.0, /*discard=*/true);
  s.kind = LevelSamplerKind::kBinaryMask;
  const torch::Tensor lengths = torch::randint(2, kT + 1, {kB}, torch::kInt64);
  const LevelDraw d = DrawLevels(s, kB, kT, kM, kK, lengths);
  for (int64_t b = 0; b < kB; ++b) {
    const int64_t len = lengths[b].item<int64_t>();
    const int64_t h = Split(d.levels[b]);
    ASSERT_GE(h, 1);
    ASSERT_LE(h, len - 1);
    EXPECT_FALSE(d.loss[b].select(1, kPcdFull).any().item<bool>());
    for (int64_t t = 0; t < kT; ++t) {
      // Cells past the window's length are never in the loss.
      if (t >= len) {
        EXPECT_FALSE(d.loss[b][t].any().item<bool>());
      }
      if (t < h) {
        EXPECT_EQ(d.levels[b][t][kAction].item<int64_t>(), kK - 1);
      }
    }
  }
}

TEST(LevelSamplerTest, BinaryMaskHistoryIsCappedWhenAsked) {
  torch::manual_seed(7);
  SamplerSpec s = PolicySpec(0.0, /*discard=*/true);
  s.kind = LevelSamplerKind::kBinaryMask;
  s.binary_max_history = 2;
  const torch::Tensor lengths = torch::randint(2, kT + 1, {kB}, torch::kInt64);
  const LevelDraw d = DrawLevels(s, kB, kT, kM, kK, lengths);
  int seen[3] = {0, 0, 0};
  for (int64_t b = 0; b < kB; ++b) {
    const int64_t h = Split(d.levels[b]);
    ASSERT_GE(h, 1);
    ASSERT_LE(h, 2);
    ASSERT_LE(h, lengths[b].item<int64_t>() - 1);
    ++seen[h];
    // Only the future actions are in the loss.
    EXPECT_EQ(d.loss[b].sum().item<int64_t>(), lengths[b].item<int64_t>() - h);
  }
  // Both lengths are drawn (rows of length 2 can only have h = 1).
  EXPECT_GT(seen[1], kB / 4);
  EXPECT_GT(seen[2], kB / 4);
}

TEST(LevelSamplerTest, PolicyDropoutDiscardsEachModalityInItsShareOfRows) {
  torch::manual_seed(8);
  constexpr int kWrench = 2;
  SamplerSpec s = PolicySpec(1.0, /*discard=*/true);
  s.policy_dropout_indices = {kWrench, kPcdFull};
  s.policy_dropout_fraction = 0.3;
  const torch::Tensor lengths = torch::full({kB}, kT, torch::kInt64);
  const LevelDraw d = DrawLevels(s, kB, kT, kM, kK, lengths);
  int no_wrench = 0, no_state = 0, neither = 0;
  for (int64_t b = 0; b < kB; ++b) {
    const int64_t h = Split(d.levels[b]);
    const bool wrench_dropped =
        d.levels[b][0][kWrench].item<int64_t>() == kK - 1;
    const bool state_dropped = !d.loss[b][0][kPcdFull].item<bool>();
    for (int64_t t = 0; t < h; ++t) {
      // A dropped modality is discarded in the history too; a kept wrench
      // is clean there and a kept pcd_full is the state target.
      EXPECT_EQ(d.levels[b][t][kWrench].item<int64_t>(),
                wrench_dropped ? kK - 1 : 0);
      EXPECT_EQ(d.loss[b][t][kPcdFull].item<bool>(), !state_dropped);
      if (state_dropped) {
        EXPECT_EQ(d.levels[b][t][kPcdFull].item<int64_t>(), kK - 1);
      }
    }
    EXPECT_FALSE(d.loss[b].select(1, kWrench).any().item<bool>());
    // The actions are always the target.
    EXPECT_EQ(d.loss[b].select(1, kAction).sum().item<int64_t>(), kT - h);
    no_wrench += wrench_dropped;
    no_state += state_dropped;
    neither += !wrench_dropped && !state_dropped;
  }
  EXPECT_NEAR(no_wrench / double(kB), 0.3, 0.07);
  EXPECT_NEAR(no_state / double(kB), 0.3, 0.07);
  // Independent per modality: both kept in about 0.7 * 0.7 of the rows.
  EXPECT_NEAR(neither / double(kB), 0.49, 0.08);
}

TEST(LevelSamplerTest, PolicyNoiseShowsTheHistoryAtOneLevelPerRow) {
  torch::manual_seed(9);
  // Modality 0 (clean) marks the split; the wrench is noised / dropped.
  constexpr int kClean = 0, kNoised = 2;
  SamplerSpec s = PolicySpec(1.0, /*discard=*/true);
  s.policy_dropout_indices = {kNoised};
  s.policy_dropout_fraction = 0.2;
  s.policy_noise_indices = {kNoised};
  s.policy_noise_fraction = 0.5;
  s.policy_noise_max_level = 400;
  const torch::Tensor lengths = torch::full({kB}, kT, torch::kInt64);
  const LevelDraw d = DrawLevels(s, kB, kT, kM, kK, lengths);
  int noised = 0, dropped = 0;
  for (int64_t b = 0; b < kB; ++b) {
    const int64_t h = Split(d.levels[b]);
    const int64_t k0 = d.levels[b][0][kNoised].item<int64_t>();
    for (int64_t t = 0; t < h; ++t) {
      // One level for the whole history; the other modalities stay clean.
      EXPECT_EQ(d.levels[b][t][kNoised].item<int64_t>(), k0);
      EXPECT_EQ(d.levels[b][t][kClean].item<int64_t>(), 0);
    }
    for (int64_t t = h; t < kT; ++t) {
      EXPECT_EQ(d.levels[b][t][kNoised].item<int64_t>(), kK - 1);
    }
    // Never a target: the actions are, and only they (and the state).
    EXPECT_FALSE(d.loss[b].select(1, kNoised).any().item<bool>());
    EXPECT_EQ(d.loss[b].select(1, kAction).sum().item<int64_t>(), kT - h);
    if (k0 == kK - 1) {
      ++dropped;  // Dropout wins over noise.
    } else if (k0 > 0) {
      EXPECT_LE(k0, 400);
      ++noised;
    }
  }
  EXPECT_NEAR(dropped / double(kB), 0.2, 0.06);
  EXPECT_NEAR(noised / double(kB), 0.8 * 0.5, 0.08);
}

TEST(LevelSamplerTest, SweepRowsNoiseOneValidCellInTheLoss) {
  torch::manual_seed(7);
  SamplerSpec s = PolicySpec(0.0, /*discard=*/false);
  s.sweep_window_fraction = 1.0;
  const torch::Tensor lengths = torch::randint(2, kT + 1, {kB}, torch::kInt64);
  const LevelDraw d = DrawLevels(s, kB, kT, kM, kK, lengths);
  int pcd_full_dropped = 0, noised_at_t[kT] = {};
  for (int64_t b = 0; b < kB; ++b) {
    const int64_t len = lengths[b].item<int64_t>();
    const torch::Tensor loss = d.loss[b];
    ASSERT_EQ(loss.sum().item<int64_t>(), 1) << "one cell in the loss";
    const int64_t cell = loss.flatten().nonzero().item<int64_t>();
    const int64_t tc = cell / kM, mc = cell % kM;
    ASSERT_LT(tc, len) << "inside the window's length";
    ++noised_at_t[tc];
    const int64_t level = d.levels[b][tc][mc].item<int64_t>();
    EXPECT_GE(level, 1);
    EXPECT_LE(level, kK - 1);
    // pcd_full is either clean or discarded for the whole row.
    const int64_t other_t = tc == 0 ? 1 : 0;
    const int64_t full = d.levels[b][other_t][kPcdFull].item<int64_t>();
    EXPECT_TRUE(full == 0 || full == kK - 1);
    pcd_full_dropped += full == kK - 1;
    for (int64_t t = 0; t < kT; ++t) {
      for (int m = 0; m < kM; ++m) {
        if ((t == tc && m == mc) || m == kPcdFull) continue;
        EXPECT_EQ(d.levels[b][t][m].item<int64_t>(), 0) << "clean context";
      }
    }
  }
  // Half the rows discard pcd_full (~256 of 512); every timestep is noised
  // sometimes.
  EXPECT_GT(pcd_full_dropped, 200);
  EXPECT_LT(pcd_full_dropped, 312);
  for (int t = 0; t < kT; ++t) EXPECT_GT(noised_at_t[t], 0) << t;
}

TEST(LevelSamplerTest, PrivilegedHistoryIsNeverAPolicyCondition) {
  torch::manual_seed(9);
  for (LevelSamplerKind kind :
       {LevelSamplerKind::kIidUniform, LevelSamplerKind::kBinaryMask}) {
    SamplerSpec s = PolicySpec(1.0, /*discard=*/true);
    s.kind = kind;
    s.privileged_indices = {kPcdFull, kReward};
    const torch::Tensor lengths = torch::full({kB}, kT, torch::kInt64);
    const LevelDraw d = DrawLevels(s, kB, kT, kM, kK, lengths);
    for (int64_t b = 0; b < kB; ++b) {
      const int64_t h = Split(d.levels[b]);
      const int64_t k = d.levels[b][h][kAction].item<int64_t>();
      for (int64_t t = 0; t < h; ++t) {
        EXPECT_EQ(d.levels[b][t][kReward].item<int64_t>(), kK - 1);
        EXPECT_FALSE(d.loss[b][t][kReward].item<bool>());
        // pcd_full: the state-estimation target of MDF's policy rows, at the
        // actions' level; discarded in the binary baseline's.
        const int64_t full = d.levels[b][t][kPcdFull].item<int64_t>();
        EXPECT_EQ(full, kind == LevelSamplerKind::kBinaryMask ? kK - 1 : k);
        EXPECT_EQ(d.levels[b][t][0].item<int64_t>(), 0) << "camera clean";
      }
    }
  }
}

TEST(LevelSamplerTest, SweepRowsDropEveryPrivilegedModalityTogether) {
  torch::manual_seed(10);
  SamplerSpec s = PolicySpec(0.0, /*discard=*/false);
  s.sweep_window_fraction = 1.0;
  s.privileged_indices = {kPcdFull, kReward};
  const torch::Tensor lengths = torch::full({kB}, kT, torch::kInt64);
  const LevelDraw d = DrawLevels(s, kB, kT, kM, kK, lengths);
  int dropped = 0;
  for (int64_t b = 0; b < kB; ++b) {
    const int64_t cell = d.loss[b].flatten().nonzero().item<int64_t>();
    const int64_t tc = cell / kM;
    const int64_t other_t = tc == 0 ? 1 : 0;
    const int64_t full = d.levels[b][other_t][kPcdFull].item<int64_t>();
    const int64_t reward = d.levels[b][other_t][kReward].item<int64_t>();
    EXPECT_EQ(full, reward) << "one draw per row for all privileged cells";
    dropped += full == kK - 1;
  }
  EXPECT_GT(dropped, 200);
  EXPECT_LT(dropped, 312);
}

TEST(LevelSamplerTest, SweepRowsComeOnlyFromTheNonPolicyRows) {
  torch::manual_seed(8);
  SamplerSpec s = PolicySpec(0.5, /*discard=*/true);
  s.sweep_window_fraction = 0.5;
  const torch::Tensor lengths = torch::full({kB}, kT, torch::kInt64);
  const LevelDraw d = DrawLevels(s, kB, kT, kM, kK, lengths);
  int sweep = 0, policy = 0, iid = 0;
  for (int64_t b = 0; b < kB; ++b) {
    const int64_t in_loss = d.loss[b].sum().item<int64_t>();
    if (in_loss == 1) {
      ++sweep;
    } else if (in_loss == kT * kM) {
      ++iid;
    } else {
      ++policy;
      EXPECT_EQ(d.levels[b][0][kAction].item<int64_t>(), kK - 1);
    }
  }
  // Expected shares 1/2, 1/4, 1/4 of 512.
  EXPECT_GT(policy, 200);
  EXPECT_GT(sweep, 90);
  EXPECT_GT(iid, 90);
  EXPECT_LT(sweep, 170);
}

}  // namespace
}  // namespace mdf::train
