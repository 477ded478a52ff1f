// The MDF network in libtorch, line by line against model/ARCHITECTURE.md
// (the contract with the Eigen engine in model/; parity tests in
// tests/model/train/ hold the two together). Parameter names from
// named_parameters() are exactly the model-file tensor names
// ("mdf.blocks.0.attn.qkv.weight", "pcd.pcd_full.encoder.fc1.weight", ...).
//
// Also: the DDIM sampler and the anomaly score in torch (reference
// implementations of model/sampling_job.h and model/anomaly_job.h, used by
// the parity tests), and moving weights between modules and TensorMap
// (export to / import from the model file).
//
// Internal to model/train/: this header includes torch and may throw
// c10::Error; the public, torch-free entry points (trainer.h,
// torch_forward.h) catch at the edge.
//
// Shapes: B batch, T timesteps (<= t_max), M modalities, D = Σ feature_dim,
// N points, d = d_model, E = noise_hidden_dim.
#ifndef MDF_MODEL_TRAIN_TORCH_MODULES_H_
#define MDF_MODEL_TRAIN_TORCH_MODULES_H_

#include <torch/torch.h>

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "model/anomaly_job.h"
#include "model/config.h"
#include "model/safetensors.h"
#include "model/sampling_job.h"
#include "model/schedule.h"

namespace mdf::train {

// [..., dim]: [sin(s f_0..f_{h-1}), cos(s f_0..f_{h-1})], f_j =
// exp(-ln(1e4) j / h), h = dim/2, computed in double then cast to float (as
// the engine does). `s` is any numeric tensor.
torch::Tensor Sinusoidal(const torch::Tensor& s, int64_t dim);

// e(k) = fc2(SiLU(fc1(sinusoidal_S(k)))).
struct NoiseEmbeddingImpl : torch::nn::Module {
  NoiseEmbeddingImpl(int64_t embed_dim, int64_t hidden_dim);
  // levels: int64 [...] → [..., E].
  torch::Tensor forward(const torch::Tensor& levels);

  int64_t embed_dim;
  torch::nn::Linear fc1{nullptr}, fc2{nullptr};
};
TORCH_MODULE(NoiseEmbedding);

// Multi-head self-attention; qkv output split q | k | v, heads contiguous.
struct SelfAttentionImpl : torch::nn::Module {
  SelfAttentionImpl(int64_t d_model, int64_t num_heads);
  // x [B, T, d]; key_pad [B, T] bool, true = padded key (may be undefined).
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& key_pad);

  int64_t num_heads;
  torch::nn::Linear qkv{nullptr}, proj{nullptr};
};
TORCH_MODULE(SelfAttention);

// Pre-LN block: h += attn(ln1(h)); h += fc2(GELU(fc1(ln2(h)))).
struct BlockImpl : torch::nn::Module {
  BlockImpl(int64_t d_model, int64_t num_heads, int64_t d_ff);
  torch::Tensor forward(torch::Tensor h, const torch::Tensor& key_pad);

  torch::nn::LayerNorm ln1{nullptr}, ln2{nullptr};
  SelfAttention attn{nullptr};
  torch::nn::Linear fc1{nullptr}, fc2{nullptr};
};
TORCH_MODULE(Block);

// The MDF transformer ("mdf.*").
struct MdfTransformerImpl : torch::nn::Module {
  explicit MdfTransformerImpl(const ModelConfig& config);
  // x [B, T, D] normalized features, levels int64 [B, T, M], lengths int64
  // [B] (T_b <= T; undefined = all T). Returns ε̂ [B, T, D]; rows t >= T_b
  // are unspecified.
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& levels,
                        const torch::Tensor& lengths = {});

  std::vector<int64_t> feature_dims;  // Per modality, model order.
  NoiseEmbedding noise_emb{nullptr};
  torch::nn::Linear in_proj{nullptr};
  torch::nn::ModuleList blocks{nullptr};
  torch::nn::LayerNorm ln_f{nullptr};
  torch::nn::Linear out_proj{nullptr};
  torch::Tensor pos;  // Buffer [t_max, d]: sinusoidal_d(t).
};
TORCH_MODULE(MdfTransformer);

// PointNet: per point 3→64→128→256 (LayerNorm, ReLU on the first two),
// max-pool, head → latent.
struct PointNetEncoderImpl : torch::nn::Module {
  explicit PointNetEncoderImpl(int64_t latent_dim);
  // p [B, N, 3] normalized coords → raw latent [B, latent_dim].
  torch::Tensor forward(const torch::Tensor& p);

  torch::nn::Linear fc1{nullptr}, fc2{nullptr}, fc3{nullptr}, head{nullptr};
  torch::nn::LayerNorm ln1{nullptr}, ln2{nullptr}, ln3{nullptr};
};
TORCH_MODULE(PointNetEncoder);

// Point-wise conditional ε-prediction decoder (Luo & Hu 2021).
struct PointDecoderImpl : torch::nn::Module {
  PointDecoderImpl(int64_t latent_dim, int64_t hidden_dim, int64_t time_dim);
  // x [B, N, 3] noised normalized points, z [B, latent], levels int64 [B]
  // → ε̂ [B, N, 3].
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& z,
                        const torch::Tensor& levels);

  int64_t time_dim;
  torch::nn::Linear fc1{nullptr}, fc2{nullptr}, fc3{nullptr}, fc4{nullptr};
};
TORCH_MODULE(PointDecoder);

struct CloudAutoencoderImpl : torch::nn::Module {
  CloudAutoencoderImpl(int64_t latent_dim, const PcdConfig& pcd);
  PointNetEncoder encoder{nullptr};
  PointDecoder decoder{nullptr};
};
TORCH_MODULE(CloudAutoencoder);

// Every network of a model file: "mdf" plus "pcd.<name>" for each
// point-cloud modality (optionally without the transformer, for stage 1).
struct MdfNetImpl : torch::nn::Module {
  explicit MdfNetImpl(const ModelConfig& config, bool with_transformer = true);
  // The autoencoder of modality `name`. REQUIRES: it exists.
  CloudAutoencoder cloud(const std::string& name) const;

  MdfTransformer mdf{nullptr};
  torch::nn::ModuleDict pcd{nullptr};
};
TORCH_MODULE(MdfNet);

// ------------------------------------------------------------- weights I/O

// Every parameter (not buffers) as a contiguous CPU float32 copy.
TensorMap ModuleTensors(const torch::nn::Module& module);

// Copies tensors into the module's parameters of the same names.
// INVALID_ARGUMENT naming a missing or mis-shaped tensor; a parameter whose
// name starts with one of `skip_prefixes` is left untouched; tensors the
// module does not have are ignored.
absl::Status LoadModuleTensors(
    const TensorMap& tensors, torch::nn::Module& module,
    const std::vector<std::string>& skip_prefixes = {});

// [K] float64 ᾱ of the engine's schedule (the single source of truth).
torch::Tensor AlphaBarTensor(const NoiseSchedule& schedule);

// Converts between flat float vectors and tensors (copying).
torch::Tensor ToTensor(const std::vector<float>& v,
                       const std::vector<int64_t>& shape);
std::vector<float> ToVector(const torch::Tensor& t);

// A point cloud [..., 3] (base frame, m) in the encoder's input frame:
// (xyz − cloud_center) / cloud_scale, as the Eigen engine does before its
// encoder.
torch::Tensor NormalizeCloud(const torch::Tensor& xyz,
                             const ModalityConfig& mc);

// ----------------------------------------------------- reference samplers

// DDIM over a block spec, the same algorithm and conventions as
// DdimSampleJob (model/sampling_job.h); initial_noise and discard_noise are
// REQUIRED here ([T, D]), and condition_noise too when a condition cell has
// a level > 0; eta > 0 draws z from NormalRng(spec.seed) after the [T, D]
// blocks, as the engine does. Runs the first `max_steps`
// steps (-1 = all). Returns the [T, D] iterate.
torch::Tensor TorchDdimSample(MdfTransformer& net, const ModelConfig& config,
                              const NoiseSchedule& schedule,
                              const SampleSpec& spec, int max_steps = -1);

// The anomaly map of AnomalyJob (model/anomaly_job.h) in torch: spec.levels,
// spec.draws and spec.eps ([|I|, draws, T, D]) REQUIRED; all cells
// available. Returns [T, M] float64 scores (not z-scored).
torch::Tensor TorchAnomalyScores(MdfTransformer& net, const ModelConfig& config,
                                 const NoiseSchedule& schedule,
                                 const AnomalySpec& spec);

}  // namespace mdf::train

#endif  // MDF_MODEL_TRAIN_TORCH_MODULES_H_
