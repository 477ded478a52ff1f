#include "model/train/torch_forward.h"

#include <torch/torch.h>

#include <utility>

#include "absl/strings/str_cat.h"
#include "common/status_macros.h"
#include "model/model_file.h"
#include "model/train/torch_modules.h"
#include "model/train/trainer.h"

namespace mdf::train {

struct TorchMdfForward::Impl {
  explicit Impl(ModelConfig c) : config(std::move(c)), net(config) {}
  ModelConfig config;
  MdfTransformer net;
};

TorchMdfForward::TorchMdfForward(std::unique_ptr<Impl> impl)
    : impl_(std::move(impl)) {}
TorchMdfForward::~TorchMdfForward() = default;

const ModelConfig& TorchMdfForward::config() const { return impl_->config; }

absl::StatusOr<std::unique_ptr<TorchMdfForward>> TorchMdfForward::Load(
    const std::string& model_path) {
  MDF_ASSIGN_OR_RETURN(ModelFile file, ReadModelFile(model_path));
  try {
    SetTorchThreads(1);
    auto impl = std::make_unique<Impl>(std::move(file.config));
    // The transformer's parameters are named without the "mdf." prefix.
    TensorMap mdf_tensors;
    for (auto& [name, t] : file.tensors) {
      if (name.rfind("mdf.", 0) == 0)
        mdf_tensors[name.substr(4)] = std::move(t);
    }
    MDF_RETURN_IF_ERROR(LoadModuleTensors(mdf_tensors, *impl->net));
    impl->net->eval();
    return std::unique_ptr<TorchMdfForward>(
        new TorchMdfForward(std::move(impl)));
  } catch (const c10::Error& e) {
    return absl::InternalError(
        absl::StrCat("libtorch: ", e.what_without_backtrace()));
  }
}

absl::Status TorchMdfForward::Forward(int batch, int num_timesteps,
                                      std::span<const float> features,
                                      std::span<const int32_t> levels,
                                      std::span<float> eps_out) {
  const ModelConfig& c = impl_->config;
  const int D = c.feature_dim(), M = c.num_modalities();
  const size_t cells = size_t(batch) * num_timesteps;
  if (batch < 1 || num_timesteps < 1 || num_timesteps > c.transformer.t_max) {
    return absl::InvalidArgumentError(
        absl::StrCat("batch ", batch, " / num_timesteps ", num_timesteps,
                     " out of range (t_max ", c.transformer.t_max, ")"));
  }
  if (features.size() != cells * D || eps_out.size() != cells * D ||
      levels.size() != cells * M) {
    return absl::InvalidArgumentError(
        "features/eps_out must be [batch, T, D] and levels [batch, T, M]");
  }
  try {
    torch::NoGradGuard no_grad;
    const torch::Tensor x =
        torch::from_blob(const_cast<float*>(features.data()),
                         {batch, num_timesteps, D}, torch::kFloat32);
    const torch::Tensor lv =
        torch::from_blob(const_cast<int32_t*>(levels.data()),
                         {batch, num_timesteps, M}, torch::kInt32)
            .to(torch::kInt64);
    const torch::Tensor eps = impl_->net->forward(x, lv).contiguous();
    std::copy_n(eps.data_ptr<float>(), eps.numel(), eps_out.data());
    return absl::OkStatus();
  } catch (const c10::Error& e) {
    return absl::InternalError(
        absl::StrCat("libtorch forward: ", e.what_without_backtrace()));
  }
}

}  // namespace mdf::train
