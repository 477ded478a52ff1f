// Parity of the Eigen engine and the libtorch modules on the weights we
// ship (models/<name>/<version>/model.safetensors), not only on random ones
// (parity_test.cc): trained weights have other magnitudes (LayerNorm inputs
// of small variance, large biases), which is where a difference in an
// epsilon or a summation would show. Every shipped model file is loaded into
// both; each point-cloud encoder and the transformer run the same inputs.
#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <random>
#include <string>
#include <vector>

#include "common/status_matchers.h"
#include "gtest/gtest.h"
#include "model/model.h"
#include "model/model_file.h"
#include "model/train/torch_modules.h"

namespace mdf::train {
namespace {

using ::mdf::testing::IsOk;

// Float32 on both sides; trained weights give up to ~1e-5 on the
// transformer's output (summation order over d_model 256).
constexpr double kTol = 1e-4;

std::vector<std::string> ShippedModelFiles() {
  std::vector<std::string> files;
  const std::filesystem::path root =
      std::filesystem::path(MDF_SOURCE_DIR) / "models";
  for (const auto& name : std::filesystem::directory_iterator(root)) {
    if (!name.is_directory()) continue;
    for (const auto& version : std::filesystem::directory_iterator(name)) {
      const auto file = version.path() / "model.safetensors";
      if (std::filesystem::exists(file)) files.push_back(file.string());
    }
  }
  std::sort(files.begin(), files.end());
  return files;
}

double MaxAbsDiff(const std::vector<float>& a, const std::vector<float>& b) {
  EXPECT_EQ(a.size(), b.size());
  double m = 0.0;
  for (size_t i = 0; i < std::min(a.size(), b.size()); ++i) {
    m = std::max(m, std::abs(double(a[i]) - double(b[i])));
  }
  return m;
}

TEST(ShippedParityTest, EveryShippedModelIsFound) {
  // The served default and its baselines at least.
  EXPECT_GE(ShippedModelFiles().size(), 3u);
}

TEST(ShippedParityTest, EncodersAndTransformerMatchTorchOnShippedWeights) {
  torch::set_num_threads(1);
  torch::NoGradGuard no_grad;
  for (const std::string& path : ShippedModelFiles()) {
    SCOPED_TRACE(path);
    absl::StatusOr<ModelFile> file = ReadModelFile(path);
    ASSERT_THAT(file, IsOk());
    const ModelConfig& config = file->config;
    MdfNet net(config);
    ASSERT_THAT(LoadModuleTensors(file->tensors, *net), IsOk());
    absl::StatusOr<std::shared_ptr<const Model>> model = Model::Load(path);
    ASSERT_THAT(model, IsOk());
    std::mt19937_64 rng(17);
    std::normal_distribution<float> normal(0.0f, 1.0f);

    for (int m = 0; m < config.num_modalities(); ++m) {
      const ModalityConfig& mc = config.modalities[m];
      if (mc.kind != ModalityKind::kPointCloud) continue;
      // A cloud spread like the data: around the normalization centre, at
      // its scale.
      const int n = mc.num_points;
      std::vector<float> xyz(size_t(n) * 3);
      for (int p = 0; p < n; ++p) {
        for (int k = 0; k < 3; ++k) {
          xyz[p * 3 + k] = mc.cloud_center[k] + mc.cloud_scale * normal(rng);
        }
      }
      absl::StatusOr<std::vector<float>> eigen =
          (*model)->EncodeCloud(m, xyz, n);
      ASSERT_THAT(eigen, IsOk());
      const torch::Tensor p = NormalizeCloud(ToTensor(xyz, {1, n, 3}), mc);
      const std::vector<float> ref =
          ToVector(net->cloud(mc.name)->encoder(p)[0]);
      EXPECT_LE(MaxAbsDiff(*eigen, ref), kTol) << mc.name << " encoder";
    }

    // One full window, normalized features ~ N(0, 1), levels across [0, K).
    const int T = config.transformer.t_max;
    const int D = config.feature_dim(), M = config.num_modalities();
    std::uniform_int_distribution<int32_t> level(
        0, config.schedule.num_train_steps - 1);
    std::vector<float> features(size_t(T) * D), out(size_t(T) * D);
    for (float& v : features) v = normal(rng);
    std::vector<int32_t> levels(size_t(T) * M);
    for (int32_t& l : levels) l = level(rng);
    const WindowRef window{T, features.data(), levels.data()};
    float* outs[] = {out.data()};
    ForwardWorkspace workspace;
    ASSERT_THAT((*model)->PredictNoise({&window, 1}, outs, &workspace), IsOk());
    const std::vector<int64_t> levels64(levels.begin(), levels.end());
    const std::vector<float> ref = ToVector(net->mdf(
        ToTensor(features, {1, T, D}), torch::tensor(levels64).view({1, T, M}),
        torch::tensor(std::vector<int64_t>{T}))[0]);
    EXPECT_LE(MaxAbsDiff(out, ref), kTol) << "transformer eps";
  }
}

}  // namespace
}  // namespace mdf::train
