// Learning checks (ctest label `learning`, ~1-3 min per case
// on an idle core): train a small MDF on the synthetic peg-in-hole data
// inside the test (stage 2 only, vector modalities: clouds and stage 1 are
// covered by trainer_test and the parity tests), then use the Eigen engine
// (mdf::Model + jobs) as the robot would and print the numbers. Every check
// must beat a trivial answer by a stated margin:
//   (a) forward dynamics: given 4 frames of history and the future actions,
//       the predicted future proprio/wrench beat holding the last observed
//       value (constant extrapolation) by a clear factor;
//   (b) policy: from 4 frames of observations, with the history's actions
//       discarded as the served policy has them, the next chunk of actions
//       (each the mean of a few samples, as the robot's consensus takes it)
//       beats repeating the last executed action and the demos' mean
//       action;
//   (c) anomaly: a force spike injected in one random cell is localized at
//       the right (t, m) by the sweeping score in >= 80 % of the trials at
//       the model's default levels and draws, and more often than by the
//       global score at the default levels where global's context is
//       noised (the default mix of levels ties: see the test).
// The recipe mirrors the served one: policy windows with the past actions
// discarded and sweep windows (one cell noised, the rest clean) besides the
// i.i.d. windows.
// All errors are in normalized units (per-dim z-scores of the train split).
#include <unistd.h>
#include <algorithm>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "common/status_matchers.h"
#include "gtest/gtest.h"
#include "model/anomaly_job.h"
#include "model/model.h"
#include "model/run_job.h"
#include "model/sampling_job.h"
#include "model/train/h5_dataset.h"
#include "model/train/synth.h"
#include "model/train/trainer.h"

namespace mdf::train {
namespace {

using ::mdf::testing::IsOk;

constexpr int kHistory = 4;  // h: condition frames.
// DDIM steps for the dynamics and policy checks. With ε-prediction and no
// x̂⁰ clipping, a model this small drifts with many steps (measured on a
// 2000-step d96 model: proprio RMSE 0.25 / 0.35 / 0.93 at 5 / 10 / 25 steps).
constexpr int kSamplingSteps = 5;
// (a) passes when the model's RMSE is this many times below constant
// extrapolation: state (proprio) 1.5x; force 1.2x (contact onsets are
// discrete events, harder to time). Measured with this setup: proprio 1.60x,
// wrench 1.28x (5 DDIM steps; 3 steps 1.44x / 1.31x, 10 steps 1.43x /
// 1.14x).
constexpr double kStateFactor = 1.5;
constexpr double kForceFactor = 1.2;

struct Window {
  std::vector<float> x;  // [T, D] normalized
  int episode = 0, start = 0;
};

class LearningTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    SetTorchThreads(2);
    // Per process: ctest runs each case as its own process, in parallel.
    const std::string dir =
        ::testing::TempDir() + "/" + std::to_string(::getpid()) + "_";
    data_ = dir + "learn.h5";
    SynthOptions so;
    so.num_episodes = 100;
    so.episode_length = 40;
    so.seed = 3;
    so.valid_fraction = 0.15;
    ASSERT_THAT(WriteSynthDataset(data_, so), IsOk());

    MdfOptions mo;
    mo.data_path = data_;
    // Vector modalities only: the checks are about force, state and action,
    // and skipping stage 1 and the 2x64 latent dims keeps the test within a
    // few minutes (stage 1 and clouds are covered by trainer_test and the
    // parity tests).
    mo.modalities = {"wrench", "action", "proprio", "reward"};
    mo.out_path = dir + "learn_model.safetensors";
    mo.transformer.d_model = 64;
    mo.transformer.num_layers = 2;
    mo.transformer.num_heads = 4;
    mo.transformer.d_ff = 256;
    mo.transformer.t_max = 10;
    mo.transformer.noise_embed_dim = 64;
    mo.transformer.noise_hidden_dim = 32;
    mo.optim.steps = 3000;
    mo.optim.batch_size = 64;
    mo.optim.lr = 1e-3;
    mo.optim.warmup_steps = 100;
    mo.optim.checkpoint_every = 0;
    mo.optim.eval_every = 1000;
    mo.nominal_windows = 24;
    // The served recipe's window mix (models/README.md): without policy
    // windows the policy is never trained on the blocks (b) asks for, and
    // without sweep windows the sweeping score's one-cell-noised context is
    // almost never drawn by the i.i.d. sampler.
    mo.policy_window_fraction = 0.3;
    mo.policy_max_history = kHistory;
    mo.discard_past_actions = true;
    mo.sweep_window_fraction = 0.3;
    auto report = TrainMdf(mo);
    ASSERT_THAT(report, IsOk());
    std::printf(
        "stage 2: %d steps in %.1f s (%.1f steps/s), train %.4f, "
        "valid %.4f, %lld windows\n",
        report->steps, report->seconds, report->steps_per_second,
        report->train_loss, report->valid_loss,
        static_cast<long long>(report->num_train_windows));
    auto model = Model::Load(mo.out_path);
    ASSERT_THAT(model, IsOk());
    model_ = *model;

    // Valid episodes as normalized windows, featurized by the engine.
    auto reader = H5DatasetReader::Open(data_);
    ASSERT_THAT(reader, IsOk());
    const ModelConfig& c = model_->config();
    const int T = c.transformer.t_max, D = c.feature_dim();
    int ep_index = 0;
    for (const auto& name : (*reader)->valid_names()) {
      auto ep = (*reader)->ReadEpisode(name);
      ASSERT_THAT(ep, IsOk());
      const int L = static_cast<int>(ep->num_samples);
      std::vector<float> f(size_t(L) * D);
      for (int t = 0; t < L; ++t) {
        for (int m = 0; m < c.num_modalities(); ++m) {
          const ModalityConfig& mc = c.modalities[m];
          std::vector<float> raw;
          if (mc.name == "action") {
            raw.assign(6, 0.0f);  // t = 0 never used (windows start >= 1).
            if (t > 0) {
              raw.assign(ep->actions.data.begin() + 6 * (t - 1),
                         ep->actions.data.begin() + 6 * t);
            }
          } else if (mc.name == "reward") {
            raw = {ep->rewards[t]};
          } else {
            const auto& a = ep->obs.at(mc.name);
            raw.assign(a.data.begin() + size_t(t) * mc.raw_dim,
                       a.data.begin() + size_t(t + 1) * mc.raw_dim);
          }
          std::span<float> out(&f[size_t(t) * D + c.feature_offset(m)],
                               mc.feature_dim);
          ASSERT_THAT(model_->NormalizeFeature(m, raw, out), IsOk());
        }
      }
      for (int s = 1; s + T <= L; s += 3) {
        windows_.push_back(
            {{f.begin() + size_t(s) * D, f.begin() + size_t(s + T) * D},
             ep_index,
             s});
      }
      ++ep_index;
    }
    std::printf("%zu valid windows from %d episodes\n", windows_.size(),
                ep_index);
  }

  static void TearDownTestSuite() { model_.reset(); }

  const ModelConfig& config() const { return model_->config(); }
  int Index(const char* name) const { return *config().ModalityIndex(name); }

  // DDIM sample of one window with the given roles.
  std::vector<float> Sample(const Window& w, const std::vector<CellRole>& roles,
                            uint64_t seed) const {
    SampleSpec spec;
    spec.num_timesteps = config().transformer.t_max;
    spec.values = w.x;
    spec.roles = roles;
    spec.steps = kSamplingSteps;
    spec.seed = seed;
    auto job = DdimSampleJob::Create(*model_, spec);
    EXPECT_THAT(job, IsOk());
    ForwardWorkspace ws;
    EXPECT_THAT(RunJob(*model_, **job, &ws), IsOk());
    return {(*job)->result().begin(), (*job)->result().end()};
  }

  static std::string data_;
  static std::shared_ptr<const Model> model_;
  static std::vector<Window> windows_;
};

std::string LearningTest::data_;
std::shared_ptr<const Model> LearningTest::model_;
std::vector<Window> LearningTest::windows_;

// (a) Forward dynamics: past obs + all actions → future obs.
TEST_F(LearningTest, DynamicsBeatsConstantExtrapolation) {
  const ModelConfig& c = config();
  const int T = c.transformer.t_max, M = c.num_modalities(),
            D = c.feature_dim();
  const int action = Index("action");
  std::vector<CellRole> roles(size_t(T) * M, CellRole::kCondition);
  for (int t = kHistory; t < T; ++t) {
    for (int m = 0; m < M; ++m) {
      if (m != action) roles[t * M + m] = CellRole::kTarget;
    }
  }
  const int n = std::min<int>(60, windows_.size());
  for (const char* name : {"proprio", "wrench"}) {
    const int m = Index(name), off = c.feature_offset(m);
    const int dim = c.modalities[m].feature_dim;
    double se_model = 0, se_const = 0;
    for (int i = 0; i < n; ++i) {
      const Window& w = windows_[i * windows_.size() / n];
      const std::vector<float> pred = Sample(w, roles, 100 + i);
      for (int t = kHistory; t < T; ++t) {
        for (int j = 0; j < dim; ++j) {
          const float truth = w.x[t * D + off + j];
          const float last = w.x[(kHistory - 1) * D + off + j];
          se_model += std::pow(pred[t * D + off + j] - truth, 2);
          se_const += std::pow(last - truth, 2);
        }
      }
    }
    const double cells = double(n) * (T - kHistory) * dim;
    const double rmse_model = std::sqrt(se_model / cells);
    const double rmse_const = std::sqrt(se_const / cells);
    std::printf(
        "(a) %s future %d steps: RMSE model %.4f vs constant %.4f "
        "(factor %.2f)\n",
        name, T - kHistory, rmse_model, rmse_const, rmse_const / rmse_model);
    const double factor =
        std::string(name) == "proprio" ? kStateFactor : kForceFactor;
    EXPECT_LT(rmse_model, rmse_const / factor) << name;
  }
}

// (b) Policy: past observations (past actions discarded, as the served
// policy has them) → the chunk of the next T - h actions, each the mean of
// kPolicySamples samples (the robot's consensus). Margin: the chunk MAE
// below kPolicyFactor × that of repeating the last executed action for the
// whole chunk and of the demos' mean action. Measured (2026-12-22, 8
// samples): chunk 0.098 vs repeat-last 0.178 and mean 0.197. The first
// action alone is checked against the mean only: the scripted actions are
// smooth, so one step ahead repeating the last one is hard to beat (first
// action 0.111 vs repeat-last 0.090, printed); what repeating cannot do is
// follow the controller's changes over the chunk (repeat-last error 0.15 →
// 0.22 from the 2nd to the 6th action, the model's 0.11 → 0.08).
constexpr double kPolicyFactor = 0.8;
constexpr int kPolicySamples = 8;

TEST_F(LearningTest, PolicyChunkBeatsCopyLastAndMeanAction) {
  const ModelConfig& c = config();
  const int T = c.transformer.t_max, M = c.num_modalities(),
            D = c.feature_dim();
  const int action = Index("action");
  const int off = c.feature_offset(action), dim = 6, H = T - kHistory;
  std::vector<CellRole> roles(size_t(T) * M, CellRole::kCondition);
  for (int t = 0; t < T; ++t) {
    for (int m = 0; m < M; ++m) {
      if (t >= kHistory) {
        roles[t * M + m] = m == action ? CellRole::kTarget : CellRole::kDiscard;
      } else if (m == action) {
        roles[t * M + m] = CellRole::kDiscard;
      }
    }
  }
  std::vector<double> mean(dim, 0.0);
  for (const Window& w : windows_) {
    for (int j = 0; j < dim; ++j) mean[j] += w.x[kHistory * D + off + j];
  }
  for (double& v : mean) v /= windows_.size();
  const int n = std::min<int>(80, windows_.size());
  // Mean absolute error per chunk position: model, repeat-last, mean.
  std::vector<double> model(H, 0.0), repeat(H, 0.0), mean_err(H, 0.0);
  for (int i = 0; i < n; ++i) {
    const Window& w = windows_[i * windows_.size() / n];
    std::vector<double> pred(size_t(H) * dim, 0.0);
    for (int k = 0; k < kPolicySamples; ++k) {
      const std::vector<float> s = Sample(w, roles, 500 + 16 * i + k);
      for (int h = 0; h < H; ++h) {
        for (int j = 0; j < dim; ++j) {
          pred[h * dim + j] += s[(kHistory + h) * D + off + j] / kPolicySamples;
        }
      }
    }
    // Token t holds actions[t-1]: the controller's response to obs t-1.
    for (int h = 0; h < H; ++h) {
      for (int j = 0; j < dim; ++j) {
        const float truth = w.x[(kHistory + h) * D + off + j];
        const float last = w.x[(kHistory - 1) * D + off + j];
        model[h] += std::abs(pred[h * dim + j] - truth) / (dim * n);
        repeat[h] += std::abs(last - truth) / (dim * n);
        mean_err[h] += std::abs(mean[j] - truth) / (dim * n);
      }
    }
  }
  auto average = [](const std::vector<double>& v) {
    double sum = 0;
    for (double x : v) sum += x;
    return sum / v.size();
  };
  std::printf(
      "(b) next %d actions, MAE (normalized), %d windows: model %.4f, "
      "repeat-last %.4f, mean action %.4f; first action: model %.4f, "
      "repeat-last %.4f, mean %.4f\n",
      H, n, average(model), average(repeat), average(mean_err), model[0],
      repeat[0], mean_err[0]);
  EXPECT_LT(average(model), kPolicyFactor * average(repeat));
  EXPECT_LT(average(model), kPolicyFactor * average(mean_err));
  EXPECT_LT(model[0], kPolicyFactor * mean_err[0]);
}

// (c) Anomaly localization: a Fz spike at a random t, scored over all T×M
// cells at the model's default levels {50, 100, 200, 400} and draws. The
// two modes differ only in what the model sees around a noised cell:
// sweeping keeps every other cell clean, global noises them all to the same
// level. Checks, 300 trials each, raw scores (the same for both modes):
//   - +8 N (4.3 train-split std), the default score: sweeping >= 80 %;
//   - +3 N, small enough that neither mode is at its ceiling, each default
//     level on its own: at 200 and 400, where global's context is visibly
//     noised, sweeping ahead of global by more than kSweepMargin trials
//     (measured 214 vs 177 and 208 vs 162; at 50 and 100 they tie, 147 vs
//     147 and 179 vs 183).
// The default score itself (all four levels) does NOT separate them: +3 N
// 201 vs 197 (printed, not asserted). The score averages the KL terms, and
// their weight β_i / (2 α_i (1 - ᾱ_{i-1})) is largest at the lowest level
// (printed), so the mix is close to the level-50 score, where both modes
// see a nearly clean context. RESULTS.md Table 2 finds the same on the
// served model. Training is deterministic on one machine.
constexpr int kSweepMargin = 10;

struct LocalizationCount {
  int sweeping = 0, global = 0;
};

// `levels` empty = the model's default levels.
LocalizationCount LocalizeSpikes(const Model& model,
                                 const std::vector<Window>& windows, int wrench,
                                 float spike_newtons, int trials,
                                 const std::vector<int>& levels) {
  const ModelConfig& c = model.config();
  const int T = c.transformer.t_max, D = c.feature_dim();
  const int fz = c.feature_offset(wrench) + 2;
  std::mt19937_64 rng(11);
  LocalizationCount hits;
  for (int trial = 0; trial < trials; ++trial) {
    Window w = windows[rng() % windows.size()];
    const int t_spike = static_cast<int>(rng() % T);
    w.x[t_spike * D + fz] += spike_newtons / c.modalities[wrench].std[2];
    for (const AnomalyMode mode :
         {AnomalyMode::kSweeping, AnomalyMode::kGlobal}) {
      AnomalySpec spec;
      spec.num_timesteps = T;
      spec.values = w.x;
      spec.mode = mode;
      spec.levels = levels;  // 0 draws: the model's default
      spec.seed = trial;
      auto job = AnomalyJob::Create(model, spec);
      EXPECT_THAT(job, IsOk());
      if (!job.ok()) return hits;
      ForwardWorkspace ws;
      EXPECT_THAT(RunJob(model, **job, &ws), IsOk());
      const AnomalyResult& r = (*job)->result();
      const bool hit = r.argmax_t == t_spike && r.argmax_m == wrench;
      (mode == AnomalyMode::kSweeping ? hits.sweeping : hits.global) += hit;
    }
  }
  return hits;
}

TEST_F(LearningTest, SweepingLocalizesForceSpikeAndBeatsGlobalAtNoisedLevels) {
  constexpr int kTrials = 300;
  const int wrench = Index("wrench");
  const std::vector<int>& levels = config().anomaly.levels;
  const LocalizationCount big =
      LocalizeSpikes(*model_, windows_, wrench, 8.0f, kTrials, {});
  const LocalizationCount mix =
      LocalizeSpikes(*model_, windows_, wrench, 3.0f, kTrials, {});
  std::printf(
      "(c) Fz spike, default levels %d..%d, draws %d: +8 N sweeping %d/%d, "
      "global %d/%d; +3 N sweeping %d/%d, global %d/%d (not asserted)\n",
      levels.front(), levels.back(), config().anomaly.draws, big.sweeping,
      kTrials, big.global, kTrials, mix.sweeping, kTrials, mix.global, kTrials);
  EXPECT_GE(big.sweeping, kTrials * 8 / 10);
  for (const int level : levels) {
    const LocalizationCount one =
        LocalizeSpikes(*model_, windows_, wrench, 3.0f, kTrials, {level});
    std::printf(
        "(c) +3 N, level %d alone (KL weight %.3g): sweeping %d/%d, global "
        "%d/%d\n",
        level, model_->schedule().AnomalyKlWeight(level), one.sweeping, kTrials,
        one.global, kTrials);
    if (level >= 200) {
      EXPECT_GT(one.sweeping, one.global + kSweepMargin) << "level " << level;
    }
  }
}

}  // namespace
}  // namespace mdf::train
