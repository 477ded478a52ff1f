#include "model/train/golden.h"

#include <torch/torch.h>

#include <filesystem>
#include <fstream>
#include <vector>

#include "absl/strings/str_cat.h"
#include "common/status_macros.h"
#include "model/model_file.h"
#include "model/random_init.h"
#include "model/schedule.h"
#include "model/train/torch_modules.h"
#include "nlohmann/json.hpp"

namespace mdf::train {
namespace {

std::vector<float> Randn(std::vector<int64_t> shape, float scale = 1.0f) {
  return ToVector(scale * torch::randn(shape));
}

absl::Status WriteGoldenFilesImpl(const std::string& dir, uint64_t seed) {
  torch::manual_seed(seed);
  torch::set_num_threads(1);
  const ModelConfig config = TinyConfig();
  MDF_RETURN_IF_ERROR(config.Validate());
  MdfNet net(config);
  {
    torch::NoGradGuard no_grad;
    for (auto& p : net->parameters()) p.add_(0.05 * torch::randn_like(p));
  }
  std::filesystem::create_directories(dir);
  MDF_RETURN_IF_ERROR(
      WriteModelFile((std::filesystem::path(dir) / kGoldenModelFile).string(),
                     config, ModuleTensors(*net)));
  MDF_ASSIGN_OR_RETURN(
      const NoiseSchedule schedule,
      NoiseSchedule::SquaredCosine(config.schedule.num_train_steps,
                                   config.schedule.max_beta));
  torch::NoGradGuard no_grad;
  const int D = config.feature_dim(), M = config.num_modalities();
  const int K = config.schedule.num_train_steps;
  const int t_max = config.transformer.t_max;
  nlohmann::json g = {{"tolerance", 1e-4}, {"seed", seed}};

  // Encoder / decoder of modality 0 (the point cloud).
  const ModalityConfig& pc = config.modalities[0];
  {
    const int n = 24;
    torch::Tensor xyz = 0.2f * torch::randn({n, 3}) +
                        torch::tensor(std::vector<float>(
                            pc.cloud_center.begin(), pc.cloud_center.end()));
    const torch::Tensor p =
        (xyz - torch::tensor(std::vector<float>(pc.cloud_center.begin(),
                                                pc.cloud_center.end()))) /
        pc.cloud_scale;
    g["encoder"] = {
        {"modality", 0},
        {"num_points", n},
        {"xyz", ToVector(xyz)},
        {"latent", ToVector(net->cloud(pc.name)->encoder(p.unsqueeze(0))[0])}};
    const std::vector<float> z = Randn({pc.feature_dim});
    const std::vector<float> x = Randn({10, 3});
    const int level = 321;
    g["decoder"] = {
        {"modality", 0},
        {"level", level},
        {"latent", z},
        {"x", x},
        {"eps", ToVector(net->cloud(pc.name)->decoder(
                    ToTensor(x, {1, 10, 3}), ToTensor(z, {1, pc.feature_dim}),
                    torch::tensor({int64_t{level}})))}};
  }
  // MDF ε for windows of several T, levels over the whole range.
  g["mdf"] = nlohmann::json::array();
  for (const int T : {1, 3, t_max}) {
    const std::vector<float> f = Randn({T, D});
    const torch::Tensor lv = torch::randint(K, {1, T, M}, torch::kInt64);
    const std::vector<int64_t> levels(lv.data_ptr<int64_t>(),
                                      lv.data_ptr<int64_t>() + lv.numel());
    g["mdf"].push_back(
        {{"num_timesteps", T},
         {"features", f},
         {"levels", levels},
         {"eps", ToVector(net->mdf(ToTensor(f, {1, T, D}), lv)[0])}});
  }
  // DDIM: policy-like spec, 10 steps, η = 0.
  {
    SampleSpec spec;
    const int T = t_max - 1;
    spec.num_timesteps = T;
    spec.values = Randn({T, D});
    spec.roles.assign(size_t(T) * M, CellRole::kCondition);
    const int action = *config.ModalityIndex("action");
    for (int t = 2; t < T; ++t) {
      for (int m = 0; m < M; ++m) {
        spec.roles[t * M + m] =
            m == action || m == 1 ? CellRole::kTarget : CellRole::kDiscard;
      }
    }
    spec.steps = 10;
    spec.eta = 0.0f;
    spec.seed = seed;
    spec.initial_noise = Randn({T, D});
    spec.discard_noise = Randn({T, D});
    std::vector<int> roles;
    for (CellRole r : spec.roles) roles.push_back(static_cast<int>(r));
    g["ddim"] = {{"num_timesteps", T},
                 {"values", spec.values},
                 {"roles", roles},
                 {"steps", spec.steps},
                 {"eta", spec.eta},
                 {"seed", spec.seed},
                 {"initial_noise", spec.initial_noise},
                 {"discard_noise", spec.discard_noise},
                 {"after_one_step", ToVector(TorchDdimSample(
                                        net->mdf, config, schedule, spec, 1))},
                 {"result",
                  ToVector(TorchDdimSample(net->mdf, config, schedule, spec))}};
  }
  // Anomaly maps, sweeping and global, with explicit ε.
  g["anomaly"] = nlohmann::json::array();
  for (const AnomalyMode mode :
       {AnomalyMode::kSweeping, AnomalyMode::kGlobal}) {
    AnomalySpec spec;
    spec.num_timesteps = 4;
    spec.values = Randn({4, D});
    spec.mode = mode;
    spec.levels = {1, 100, 500};
    spec.draws = 2;
    spec.eps = Randn({3, 2, 4, D});
    const torch::Tensor scores =
        TorchAnomalyScores(net->mdf, config, schedule, spec).contiguous();
    g["anomaly"].push_back(
        {{"mode", mode == AnomalyMode::kSweeping ? "sweeping" : "global"},
         {"num_timesteps", 4},
         {"values", spec.values},
         {"levels", spec.levels},
         {"draws", spec.draws},
         {"eps", spec.eps},
         {"scores",
          std::vector<double>(scores.data_ptr<double>(),
                              scores.data_ptr<double>() + scores.numel())}});
  }
  const std::string json_path =
      (std::filesystem::path(dir) / kGoldenJsonFile).string();
  std::ofstream out(json_path);
  out << g.dump() << "\n";
  if (!out) return absl::PermissionDeniedError("cannot write " + json_path);
  return absl::OkStatus();
}

}  // namespace

absl::Status WriteGoldenFiles(const std::string& dir, uint64_t seed) {
  try {
    return WriteGoldenFilesImpl(dir, seed);
  } catch (const c10::Error& e) {
    return absl::InternalError(
        absl::StrCat("golden: libtorch error: ", e.what_without_backtrace()));
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("golden: ", e.what()));
  }
}

}  // namespace mdf::train
