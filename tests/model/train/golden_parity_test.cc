// The Eigen engine against goldens made by the libtorch modules
// (model/train/golden.h; regenerate with
// `build/model/train/mdf_train golden --out_dir tests/testdata`). Needs no
// torch, so the engine is checked against the trainer on every build.
#include <cmath>
#include <cstdio>
#include <fstream>
#include <memory>
#include <string>
#include <vector>

#include "common/status_matchers.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "model/anomaly_job.h"
#include "model/model.h"
#include "model/run_job.h"
#include "model/sampling_job.h"
#include "nlohmann/json.hpp"

namespace mdf {
namespace {

using ::mdf::testing::IsOk;

const std::string kDir = std::string(MDF_SOURCE_DIR) + "/tests/testdata/";

class GoldenParityTest : public ::testing::Test {
 protected:
  void SetUp() override {
    std::ifstream in(kDir + "tiny_golden.json");
    ASSERT_TRUE(in) << "missing " << kDir << "tiny_golden.json";
    golden_ = nlohmann::json::parse(in);
    tol_ = golden_.at("tolerance").get<double>();
    auto model = Model::Load(kDir + "tiny_model.safetensors");
    ASSERT_THAT(model, IsOk());
    model_ = *model;
  }

  double MaxAbsDiff(const std::vector<float>& a, const nlohmann::json& b) {
    EXPECT_EQ(a.size(), b.size());
    double m = 0.0;
    for (size_t i = 0; i < std::min(a.size(), b.size()); ++i) {
      m = std::max(m, std::abs(double(a[i]) - b[i].get<double>()));
    }
    std::printf("  max |eigen - torch golden| = %.3g\n", m);
    return m;
  }

  nlohmann::json golden_;
  double tol_ = 0.0;
  std::shared_ptr<const Model> model_;
};

TEST_F(GoldenParityTest, EncoderMatchesTorch) {
  const auto& g = golden_.at("encoder");
  const auto xyz = g.at("xyz").get<std::vector<float>>();
  auto latent = model_->EncodeCloud(g.at("modality"), xyz, g.at("num_points"));
  ASSERT_THAT(latent, IsOk());
  EXPECT_LE(MaxAbsDiff(*latent, g.at("latent")), tol_);
}

TEST_F(GoldenParityTest, DecoderEpsMatchesTorch) {
  const auto& g = golden_.at("decoder");
  auto eps = model_->DecoderEps(
      g.at("modality"), g.at("latent").get<std::vector<float>>(),
      g.at("x").get<std::vector<float>>(), g.at("level"));
  ASSERT_THAT(eps, IsOk());
  EXPECT_LE(MaxAbsDiff(*eps, g.at("eps")), tol_);
}

TEST_F(GoldenParityTest, MdfEpsMatchesTorchForEveryWindow) {
  const int D = model_->config().feature_dim();
  std::vector<std::vector<float>> feats, outs;
  std::vector<std::vector<int32_t>> levels;
  std::vector<WindowRef> windows;
  for (const auto& w : golden_.at("mdf")) {
    feats.push_back(w.at("features").get<std::vector<float>>());
    levels.push_back(w.at("levels").get<std::vector<int32_t>>());
    outs.emplace_back(size_t(w.at("num_timesteps").get<int>()) * D);
  }
  std::vector<float*> out_ptrs;
  for (size_t i = 0; i < feats.size(); ++i) {
    windows.push_back({golden_["mdf"][i].at("num_timesteps").get<int>(),
                       feats[i].data(), levels[i].data()});
    out_ptrs.push_back(outs[i].data());
  }
  ForwardWorkspace ws;
  ASSERT_THAT(model_->PredictNoise(windows, out_ptrs, &ws), IsOk());
  for (size_t i = 0; i < outs.size(); ++i) {
    EXPECT_LE(MaxAbsDiff(outs[i], golden_["mdf"][i].at("eps")), tol_)
        << "window " << i;
  }
}

TEST_F(GoldenParityTest, DdimStepAndFullSampleMatchTorch) {
  const auto& g = golden_.at("ddim");
  SampleSpec spec;
  spec.num_timesteps = g.at("num_timesteps");
  spec.values = g.at("values").get<std::vector<float>>();
  for (int r : g.at("roles")) spec.roles.push_back(static_cast<CellRole>(r));
  spec.steps = g.at("steps");
  spec.eta = g.at("eta");
  spec.seed = g.at("seed");
  spec.initial_noise = g.at("initial_noise").get<std::vector<float>>();
  spec.discard_noise = g.at("discard_noise").get<std::vector<float>>();
  auto job = DdimSampleJob::Create(*model_, spec);
  ASSERT_THAT(job, IsOk());
  ForwardWorkspace ws;
  // First step by hand, then the rest.
  const WindowRef w = (*job)->PendingWindows()[0];
  std::vector<float> eps(size_t(w.num_timesteps) *
                         model_->config().feature_dim());
  float* out[] = {eps.data()};
  ASSERT_THAT(model_->PredictNoise({&w, 1}, out, &ws), IsOk());
  const float* in[] = {eps.data()};
  (*job)->Advance(in);
  EXPECT_LE(MaxAbsDiff({(*job)->result().begin(), (*job)->result().end()},
                       g.at("after_one_step")),
            tol_);
  ASSERT_THAT(RunJob(*model_, **job, &ws), IsOk());
  EXPECT_LE(MaxAbsDiff({(*job)->result().begin(), (*job)->result().end()},
                       g.at("result")),
            tol_);
}

TEST_F(GoldenParityTest, AnomalyMapsMatchTorch) {
  for (const auto& g : golden_.at("anomaly")) {
    AnomalySpec spec;
    spec.num_timesteps = g.at("num_timesteps");
    spec.values = g.at("values").get<std::vector<float>>();
    spec.mode = g.at("mode") == "sweeping" ? AnomalyMode::kSweeping
                                           : AnomalyMode::kGlobal;
    spec.levels = g.at("levels").get<std::vector<int>>();
    spec.draws = g.at("draws");
    spec.eps = g.at("eps").get<std::vector<float>>();
    auto job = AnomalyJob::Create(*model_, spec);
    ASSERT_THAT(job, IsOk());
    ForwardWorkspace ws;
    ASSERT_THAT(RunJob(*model_, **job, &ws), IsOk());
    const auto& scores = (*job)->result().scores;
    const auto& want = g.at("scores");
    ASSERT_EQ(scores.size(), want.size());
    for (size_t i = 0; i < scores.size(); ++i) {
      const double r = want[i].get<double>();
      EXPECT_LE(std::abs(scores[i] - r) / std::max(1.0, std::abs(r)), tol_)
          << g.at("mode") << " cell " << i;
    }
  }
}

}  // namespace
}  // namespace mdf
