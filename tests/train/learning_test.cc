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
//       discarded as the served policy has them, the next action (the mean
//       of a few samples, as the robot's consensus takes it) beats repeating
//       the last executed action and the demos' mean action, overall and
//       most clearly where the action changes (which copy-last cannot
//       predict);
//   (c) anomaly: a force spike injected in one random cell is localized at
//       the right (t, m) by the sweeping score in >= 80 % of the trials, and
//       more often than by the global score, both at the model's default
//       levels and draws.
// The recipe mirrors the served one: policy windows with the past actions
// discarded and sweep windows (one cell noised, the rest clean) besides the
// i.i.d. windows.
// All errors are in normalized units (per-dim z-scores of the train split).
#include <unistd.h>
#include <algorithm>

#include <cmath>
#include <cstdio>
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

// (b) Policy: past observations (past actions discarded) → next action.
// Margins: the model's MAE below kPolicyFactor × each baseline's, overall
// and on the windows where the action changes most (the top half of
// |a_h - a_{h-1}|), where repeating the last action is wrong by design.
constexpr double kPolicyFactor = 0.8;
constexpr int kPolicySamples = 8;  // consensus: mean of this many samples

TEST_F(LearningTest, PolicyBeatsCopyLastAndMeanAction) {
  const ModelConfig& c = config();
  const int T = c.transformer.t_max, M = c.num_modalities(),
            D = c.feature_dim();
  const int action = Index("action");
  const int off = c.feature_offset(action), dim = 6;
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
  // The demos' mean action (normalized) over the train windows' history.
  std::vector<double> mean(dim, 0.0);
  for (const Window& w : windows_) {
    for (int j = 0; j < dim; ++j) mean[j] += w.x[kHistory * D + off + j];
  }
  for (double& v : mean) v /= windows_.size();
  const int n = std::min<int>(80, windows_.size());
  struct Errors {
    double model = 0, repeat = 0, mean = 0, change = 0;
  };
  std::vector<Errors> per_window;
  for (int i = 0; i < n; ++i) {
    const Window& w = windows_[i * windows_.size() / n];
    std::vector<double> pred(dim, 0.0);
    for (int k = 0; k < kPolicySamples; ++k) {
      const std::vector<float> s = Sample(w, roles, 500 + 16 * i + k);
      for (int j = 0; j < dim; ++j) {
        pred[j] += s[kHistory * D + off + j] / kPolicySamples;
      }
    }
    // Token h holds actions[h-1]: the controller's response to obs h-1.
    Errors e;
    for (int j = 0; j < dim; ++j) {
      const float truth = w.x[kHistory * D + off + j];
      const float last = w.x[(kHistory - 1) * D + off + j];
      e.model += std::abs(pred[j] - truth) / dim;
      e.repeat += std::abs(last - truth) / dim;
      e.mean += std::abs(mean[j] - truth) / dim;
    }
    e.change = e.repeat;
    per_window.push_back(e);
  }
  auto mae = [](const std::vector<Errors>& v, double Errors::*f) {
    double sum = 0;
    for (const Errors& e : v) sum += e.*f;
    return sum / v.size();
  };
  std::vector<Errors> changing = per_window;
  std::sort(
      changing.begin(), changing.end(),
      [](const Errors& a, const Errors& b) { return a.change > b.change; });
  changing.resize(changing.size() / 2);
  for (const auto& [label, set] :
       {std::pair<const char*, const std::vector<Errors>*>{"all", &per_window},
        {"changing half", &changing}}) {
    const double model = mae(*set, &Errors::model);
    const double repeat = mae(*set, &Errors::repeat);
    const double mean_mae = mae(*set, &Errors::mean);
    std::printf(
        "(b) next action MAE (normalized), %s windows (%zu): model %.4f, "
        "repeat-last %.4f, mean action %.4f\n",
        label, set->size(), model, repeat, mean_mae);
    EXPECT_LT(model, kPolicyFactor * repeat) << label;
    EXPECT_LT(model, kPolicyFactor * mean_mae) << label;
  }
}

// (c) Anomaly localization: a Fz spike at a random t, scored over all T×M
// cells at the model's default levels and draws. The two modes differ only
// in what the model sees around a noised cell: sweeping keeps every other
// cell clean, global noises them all to the same level. Two sizes: +8 N
// (4.3 train-split std), where sweeping must localize >= 80 %, and +3 N,
// small enough that neither mode is at its ceiling, so "sweeping beats
// global" is not decided by both scoring 100 %. 300 trials each; the margin
// is stated by the test (sweeping ahead by more than kSweepMargin trials).
// Scores are raw (z_score off), the same for both modes. Training is
// deterministic on one machine.
constexpr int kSweepMargin = 5;

struct LocalizationCount {
  int sweeping = 0, global = 0;
};

LocalizationCount LocalizeSpikes(const Model& model,
                                 const std::vector<Window>& windows, int wrench,
                                 float spike_newtons, int trials) {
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
      // Empty levels, 0 draws: the model's defaults (config().anomaly).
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

TEST_F(LearningTest, SweepingLocalizesInjectedForceSpikeBetterThanGlobal) {
  constexpr int kTrials = 300;
  const int wrench = Index("wrench");
  const std::vector<int>& levels = config().anomaly.levels;
  const LocalizationCount big =
      LocalizeSpikes(*model_, windows_, wrench, 8.0f, kTrials);
  const LocalizationCount small =
      LocalizeSpikes(*model_, windows_, wrench, 3.0f, kTrials);
  std::printf(
      "(c) Fz spike at (t, wrench), default levels %d..%d, draws %d: +8 N "
      "sweeping %d/%d, global %d/%d; +3 N sweeping %d/%d, global %d/%d\n",
      levels.front(), levels.back(), config().anomaly.draws, big.sweeping,
      kTrials, big.global, kTrials, small.sweeping, kTrials, small.global,
      kTrials);
  EXPECT_GE(big.sweeping, kTrials * 8 / 10);
  EXPECT_GT(small.sweeping, small.global + kSweepMargin);
}

}  // namespace
}  // namespace mdf::train
