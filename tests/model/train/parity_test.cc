// Parity of the libtorch modules (model/train/) and the Eigen engine
// (model/) on the same random weights: the torch net is exported through
// WriteModelFile, loaded with mdf::Model, and both run identical inputs.
// Tolerance: max abs diff <= 1e-4 everywhere (float32 on both sides; the
// only differences are summation order and libm).
#include <torch/torch.h>

#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "common/status_macros.h"
#include "common/status_matchers.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "model/anomaly_job.h"
#include "model/model.h"
#include "model/model_file.h"
#include "model/random_init.h"
#include "model/run_job.h"
#include "model/sampling_job.h"
#include "model/train/torch_modules.h"

namespace mdf::train {
namespace {

using ::mdf::testing::IsOk;

constexpr double kTol = 1e-4;

// Also prints the value, so the margin to kTol is visible in the log.
double MaxAbsDiff(const std::vector<float>& a, const std::vector<float>& b) {
  EXPECT_EQ(a.size(), b.size());
  double m = 0.0;
  for (size_t i = 0; i < std::min(a.size(), b.size()); ++i) {
    m = std::max(m, std::abs(double(a[i]) - double(b[i])));
  }
  std::printf("  max |eigen - torch| = %.3g over %zu values\n", m, a.size());
  return m;
}

std::vector<float> Normal(size_t n, uint64_t seed, float scale = 1.0f) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<float> normal(0.0f, scale);
  std::vector<float> v(n);
  for (float& x : v) x = normal(rng);
  return v;
}

// A config exercising everything: two point clouds of different latent size,
// three vectors, 2 layers, t_max 6.
ModelConfig ParityConfig() {
  ModelConfig c = TinyConfig();
  ModalityConfig full = c.modalities[0];
  full.name = "pcd_full";
  full.feature_dim = 5;
  full.mean.assign(5, 0.1f);
  full.std.assign(5, 0.7f);
  full.cloud_center = {0.4f, -0.1f, 0.2f};
  full.cloud_scale = 0.3f;
  c.modalities.insert(c.modalities.begin() + 1, full);
  EXPECT_THAT(c.Validate(), IsOk());
  return c;
}

class ParityTest : public ::testing::Test {
 protected:
  void SetUp() override {
    torch::manual_seed(1234);
    torch::set_num_threads(1);
    config_ = ParityConfig();
    net_ = MdfNet(config_);
    // torch's default init leaves LayerNorm at (1, 0): perturb every
    // parameter so the affine parts and biases are exercised.
    {
      torch::NoGradGuard no_grad;
      for (auto& p : net_->parameters()) p.add_(0.05 * torch::randn_like(p));
    }
    const std::string path = ::testing::TempDir() + "/" +
                             std::to_string(::getpid()) + "_parity.safetensors";
    ASSERT_THAT(WriteModelFile(path, config_, ModuleTensors(*net_)), IsOk());
    auto model = Model::Load(path);
    ASSERT_THAT(model, IsOk());
    model_ = *model;
    auto schedule = NoiseSchedule::SquaredCosine(
        config_.schedule.num_train_steps, config_.schedule.max_beta);
    ASSERT_THAT(schedule, IsOk());
    schedule_ = std::make_unique<NoiseSchedule>(*schedule);
  }

  int D() const { return config_.feature_dim(); }
  int M() const { return config_.num_modalities(); }
  int K() const { return config_.schedule.num_train_steps; }

  ModelConfig config_;
  MdfNet net_{nullptr};
  std::shared_ptr<const Model> model_;
  std::unique_ptr<NoiseSchedule> schedule_;
};

TEST_F(ParityTest, ExportedFileLoadsBackIntoTorchIdentically) {
  const std::string path = ::testing::TempDir() + "/" +
                           std::to_string(::getpid()) + "_parity.safetensors";
  auto file = ReadModelFile(path);
  ASSERT_THAT(file, IsOk());
  MdfNet other(config_);
  ASSERT_THAT(LoadModuleTensors(file->tensors, *other), IsOk());
  const TensorMap a = ModuleTensors(*net_), b = ModuleTensors(*other);
  ASSERT_EQ(a.size(), b.size());
  for (const auto& [name, t] : a) EXPECT_EQ(t.data, b.at(name).data) << name;
}

TEST_F(ParityTest, EncoderLatentMatches) {
  for (const int m : {0, 1}) {
    const ModalityConfig& mc = config_.modalities[m];
    for (const int n : {16, 512}) {
      std::vector<float> xyz = Normal(size_t(n) * 3, 10 + n + m, 0.2f);
      for (int p = 0; p < n; ++p) {
        for (int k = 0; k < 3; ++k) xyz[p * 3 + k] += mc.cloud_center[k];
      }
      auto eigen = model_->EncodeCloud(m, xyz, n);
      ASSERT_THAT(eigen, IsOk());
      const torch::Tensor p = NormalizeCloud(ToTensor(xyz, {1, n, 3}), mc);
      const std::vector<float> ref =
          ToVector(net_->cloud(mc.name)->encoder(p)[0]);
      EXPECT_LE(MaxAbsDiff(*eigen, ref), kTol) << mc.name << " N=" << n;
    }
  }
}

TEST_F(ParityTest, DecoderEpsMatches) {
  for (const int level : {0, 1, 437, 999}) {
    const ModalityConfig& mc = config_.modalities[1];
    const std::vector<float> z = Normal(mc.feature_dim, 3 + level);
    const std::vector<float> x = Normal(64 * 3, 4 + level);
    auto eigen = model_->DecoderEps(1, z, x, level);
    ASSERT_THAT(eigen, IsOk());
    const std::vector<float> ref = ToVector(net_->cloud(mc.name)->decoder(
        ToTensor(x, {1, 64, 3}), ToTensor(z, {1, mc.feature_dim}),
        torch::tensor({int64_t{level}})));
    EXPECT_LE(MaxAbsDiff(*eigen, ref), kTol) << "level " << level;
  }
}

// A batch of windows of different T (all < t_max but one), random levels in
// [0, K): the engine packs, torch pads with a key-padding mask.
TEST_F(ParityTest, MdfEpsMatchesForMixedLevelsAndWindowLengths) {
  const int t_max = config_.transformer.t_max;
  const std::vector<int> lengths = {1, 3, t_max - 1, t_max};
  const int B = static_cast<int>(lengths.size());
  std::mt19937_64 rng(99);
  std::uniform_int_distribution<int32_t> level(0, K() - 1);
  std::vector<std::vector<float>> feats, outs;
  std::vector<std::vector<int32_t>> lvls;
  torch::Tensor x = torch::zeros({B, t_max, D()});
  torch::Tensor lv = torch::zeros({B, t_max, M()}, torch::kInt64);
  for (int b = 0; b < B; ++b) {
    const int T = lengths[b];
    feats.push_back(Normal(size_t(T) * D(), 50 + b));
    lvls.emplace_back(size_t(T) * M());
    for (auto& l : lvls.back()) l = level(rng);
    if (b == 0) lvls.back()[0] = K() - 1;  // Extremes included.
    if (b == 1) lvls.back()[1] = 0;
    x[b].narrow(0, 0, T).copy_(ToTensor(feats.back(), {T, D()}));
    std::vector<int64_t> l64(lvls.back().begin(), lvls.back().end());
    lv[b].narrow(0, 0, T).copy_(torch::tensor(l64).view({T, M()}));
    outs.emplace_back(size_t(T) * D());
  }
  std::vector<WindowRef> windows;
  std::vector<float*> out_ptrs;
  for (int b = 0; b < B; ++b) {
    windows.push_back({lengths[b], feats[b].data(), lvls[b].data()});
    out_ptrs.push_back(outs[b].data());
  }
  ForwardWorkspace ws;
  ASSERT_THAT(model_->PredictNoise(windows, out_ptrs, &ws), IsOk());
  torch::NoGradGuard no_grad;
  const torch::Tensor ref = net_->mdf(
      x, lv,
      torch::tensor(std::vector<int64_t>(lengths.begin(), lengths.end())));
  for (int b = 0; b < B; ++b) {
    const std::vector<float> r = ToVector(ref[b].narrow(0, 0, lengths[b]));
    EXPECT_LE(MaxAbsDiff(outs[b], r), kTol) << "window " << b;
  }
}

// Runs one denoising step of `job` through the Eigen engine.
absl::Status OneEngineStep(const Model& model, DdimSampleJob& job) {
  const WindowRef w = job.PendingWindows()[0];
  std::vector<float> eps(size_t(w.num_timesteps) *
                         model.config().feature_dim());
  float* out[] = {eps.data()};
  ForwardWorkspace ws;
  MDF_RETURN_IF_ERROR(model.PredictNoise({&w, 1}, out, &ws));
  const float* in[] = {eps.data()};
  job.Advance(in);
  return absl::OkStatus();
}

// A policy-like block spec: history condition, future action targets,
// future observations discarded; fixed initial and discard noise.
SampleSpec PolicySpec(const ModelConfig& c, int T, int steps, float eta) {
  const int M = c.num_modalities(), D = c.feature_dim();
  SampleSpec spec;
  spec.num_timesteps = T;
  spec.values = Normal(size_t(T) * D, 7);
  spec.roles.assign(size_t(T) * M, CellRole::kCondition);
  const int action = *c.ModalityIndex("action");
  for (int t = 2; t < T; ++t) {
    for (int m = 0; m < M; ++m) {
      spec.roles[t * M + m] = m == action ? CellRole::kTarget
                              : m == 0    ? CellRole::kDiscard
                                          : CellRole::kTarget;
    }
  }
  spec.roles[1 * M + 1] = CellRole::kDiscard;  // A missing sensor.
  spec.steps = steps;
  spec.eta = eta;
  spec.seed = 5;
  spec.initial_noise = Normal(size_t(T) * D, 8);
  spec.discard_noise = Normal(size_t(T) * D, 9);
  return spec;
}

TEST_F(ParityTest, OneDdimStepMatches) {
  const SampleSpec spec = PolicySpec(config_, 5, 10, 0.0f);
  auto job = DdimSampleJob::Create(*model_, spec);
  ASSERT_THAT(job, IsOk());
  ASSERT_THAT(OneEngineStep(*model_, **job), IsOk());
  const std::vector<float> eigen((*job)->result().begin(),
                                 (*job)->result().end());
  const std::vector<float> ref = ToVector(
      TorchDdimSample(net_->mdf, config_, *schedule_, spec, /*max_steps=*/1));
  EXPECT_LE(MaxAbsDiff(eigen, ref), kTol);
  // Condition cells are bit-identical.
  for (int t = 0; t < spec.num_timesteps; ++t) {
    for (int m = 0; m < M(); ++m) {
      if (spec.roles[t * M() + m] != CellRole::kCondition) continue;
      for (int j = 0; j < config_.modalities[m].feature_dim; ++j) {
        const int i = t * D() + config_.feature_offset(m) + j;
        EXPECT_EQ(eigen[i], spec.values[i]);
      }
    }
  }
}

TEST_F(ParityTest, FullTenStepSampleMatches) {
  for (const float eta : {0.0f, 0.7f}) {
    const SampleSpec spec =
        PolicySpec(config_, config_.transformer.t_max - 1, 10, eta);
    auto job = DdimSampleJob::Create(*model_, spec);
    ASSERT_THAT(job, IsOk());
    ForwardWorkspace ws;
    ASSERT_THAT(RunJob(*model_, **job, &ws), IsOk());
    const std::vector<float> eigen((*job)->result().begin(),
                                   (*job)->result().end());
    const std::vector<float> ref =
        ToVector(TorchDdimSample(net_->mdf, config_, *schedule_, spec));
    EXPECT_LE(MaxAbsDiff(eigen, ref), kTol) << "eta " << eta;
  }
}

TEST_F(ParityTest, NoisedConditionSampleMatches) {
  for (const float eta : {0.0f, 0.7f}) {
    SampleSpec spec = PolicySpec(config_, 5, 10, eta);
    spec.condition_levels.assign(size_t(5) * M(), 0);
    spec.condition_levels[0 * M() + 0] = 250;  // Older frame, noised more.
    spec.condition_levels[1 * M() + 0] = 100;
    spec.condition_noise = Normal(size_t(5) * D(), 10);
    for (const int max_steps : {1, -1}) {
      auto job = DdimSampleJob::Create(*model_, spec);
      ASSERT_THAT(job, IsOk());
      ForwardWorkspace ws;
      ASSERT_THAT(max_steps < 0 ? RunJob(*model_, **job, &ws)
                                : OneEngineStep(*model_, **job),
                  IsOk());
      const std::vector<float> eigen((*job)->result().begin(),
                                     (*job)->result().end());
      const std::vector<float> ref = ToVector(
          TorchDdimSample(net_->mdf, config_, *schedule_, spec, max_steps));
      EXPECT_LE(MaxAbsDiff(eigen, ref), kTol)
          << "eta " << eta << " steps " << max_steps;
    }
  }
}

TEST_F(ParityTest, AnomalyMapMatchesForSweepingAndGlobal) {
  for (const AnomalyMode mode :
       {AnomalyMode::kSweeping, AnomalyMode::kGlobal}) {
    AnomalySpec spec;
    spec.num_timesteps = 4;
    spec.values = Normal(size_t(4) * D(), 21);
    spec.mode = mode;
    spec.levels = {1, 50, 300, 900};
    spec.draws = 3;
    spec.eps = Normal(spec.levels.size() * 3 * 4 * D(), 22);
    auto job = AnomalyJob::Create(*model_, spec);
    ASSERT_THAT(job, IsOk());
    ForwardWorkspace ws;
    ASSERT_THAT(RunJob(*model_, **job, &ws), IsOk());
    const torch::Tensor ref =
        TorchAnomalyScores(net_->mdf, config_, *schedule_, spec);
    const auto& scores = (*job)->result().scores;
    ASSERT_EQ(scores.size(), size_t(4) * M());
    double worst = 0.0;
    for (int t = 0; t < 4; ++t) {
      for (int m = 0; m < M(); ++m) {
        const double r = ref[t][m].item<double>();
        // Scores reach O(10) at level 1 (large KL weight): compare relative
        // to max(1, |score|).
        worst = std::max(worst, std::abs(scores[t * M() + m] - r) /
                                    std::max(1.0, std::abs(r)));
      }
    }
    std::printf("  anomaly max rel diff = %.3g\n", worst);
    EXPECT_LE(worst, kTol) << (mode == AnomalyMode::kSweeping ? "sweeping"
                                                              : "global");
  }
}

}  // namespace
}  // namespace mdf::train
