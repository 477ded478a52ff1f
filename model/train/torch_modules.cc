// libtorch MDF modules; read against model/ARCHITECTURE.md section by
// section. Shapes in comments: B batch, T timesteps, M modalities, D
// features, d model width, E noise hidden width, N points.
#include "model/train/torch_modules.h"

#include <cmath>
#include <limits>
#include <numeric>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "model/normal_rng.h"

namespace mdf::train {

namespace F = torch::nn::functional;
using torch::indexing::Slice;

torch::Tensor Sinusoidal(const torch::Tensor& s, int64_t dim) {
  const int64_t h = dim / 2;
  const torch::Tensor j = torch::arange(h, torch::kFloat64);
  const torch::Tensor f = torch::exp(-std::log(10000.0) * j / h);
  const torch::Tensor arg = s.to(torch::kFloat64).unsqueeze(-1) * f;
  return torch::cat({arg.sin(), arg.cos()}, -1).to(torch::kFloat32);
}

// ------------------------------------------------------------ transformer

NoiseEmbeddingImpl::NoiseEmbeddingImpl(int64_t embed_dim, int64_t hidden_dim)
    : embed_dim(embed_dim) {
  fc1 = register_module("fc1", torch::nn::Linear(embed_dim, hidden_dim));
  fc2 = register_module("fc2", torch::nn::Linear(hidden_dim, hidden_dim));
}

torch::Tensor NoiseEmbeddingImpl::forward(const torch::Tensor& levels) {
  return fc2(F::silu(fc1(Sinusoidal(levels, embed_dim))));
}

SelfAttentionImpl::SelfAttentionImpl(int64_t d_model, int64_t num_heads)
    : num_heads(num_heads) {
  qkv = register_module("qkv", torch::nn::Linear(d_model, 3 * d_model));
  proj = register_module("proj", torch::nn::Linear(d_model, d_model));
}

torch::Tensor SelfAttentionImpl::forward(const torch::Tensor& x,
                                         const torch::Tensor& key_pad) {
  const int64_t B = x.size(0), T = x.size(1), d = x.size(2);
  const int64_t dh = d / num_heads;
  const auto parts = qkv(x).split(d, -1);  // q | k | v, each [B, T, d]
  auto heads = [&](const torch::Tensor& t) {
    return t.reshape({B, T, num_heads, dh}).transpose(1, 2);  // [B,H,T,dh]
  };
  const torch::Tensor q = heads(parts[0]), k = heads(parts[1]);
  const torch::Tensor v = heads(parts[2]);
  torch::Tensor scores =
      torch::matmul(q * (1.0f / std::sqrt(static_cast<float>(dh))),
                    k.transpose(-2, -1));  // [B, H, T, T]
  if (key_pad.defined()) {
    scores = scores.masked_fill(key_pad.view({B, 1, 1, T}),
                                -std::numeric_limits<float>::infinity());
  }
  const torch::Tensor out = torch::matmul(torch::softmax(scores, -1), v);
  return proj(out.transpose(1, 2).reshape({B, T, d}));
}

BlockImpl::BlockImpl(int64_t d_model, int64_t num_heads, int64_t d_ff) {
  auto ln = [&] {
    return torch::nn::LayerNorm(
        torch::nn::LayerNormOptions({d_model}).eps(1e-5));
  };
  ln1 = register_module("ln1", ln());
  attn = register_module("attn", SelfAttention(d_model, num_heads));
  ln2 = register_module("ln2", ln());
  fc1 = register_module("fc1", torch::nn::Linear(d_model, d_ff));
  fc2 = register_module("fc2", torch::nn::Linear(d_ff, d_model));
}

torch::Tensor BlockImpl::forward(torch::Tensor h,
                                 const torch::Tensor& key_pad) {
  h = h + attn(ln1(h), key_pad);
  return h + fc2(torch::gelu(fc1(ln2(h))));  // exact erf GELU.
}

MdfTransformerImpl::MdfTransformerImpl(const ModelConfig& config) {
  const TransformerConfig& t = config.transformer;
  int64_t D = 0;
  for (const ModalityConfig& m : config.modalities) {
    feature_dims.push_back(m.feature_dim);
    D += m.feature_dim;
  }
  const int64_t M = static_cast<int64_t>(feature_dims.size());
  noise_emb = register_module(
      "noise_emb", NoiseEmbedding(t.noise_embed_dim, t.noise_hidden_dim));
  in_proj = register_module(
      "in_proj", torch::nn::Linear(D + M * t.noise_hidden_dim, t.d_model));
  blocks = register_module("blocks", torch::nn::ModuleList());
  for (int i = 0; i < t.num_layers; ++i) {
    blocks->push_back(Block(t.d_model, t.num_heads, t.d_ff));
  }
  ln_f = register_module(
      "ln_f",
      torch::nn::LayerNorm(torch::nn::LayerNormOptions({t.d_model}).eps(1e-5)));
  out_proj = register_module("out_proj", torch::nn::Linear(t.d_model, D));
  pos = register_buffer(
      "pos", Sinusoidal(torch::arange(t.t_max, torch::kFloat64), t.d_model));
}

torch::Tensor MdfTransformerImpl::forward(const torch::Tensor& x,
                                          const torch::Tensor& levels,
                                          const torch::Tensor& lengths) {
  const int64_t B = x.size(0), T = x.size(1);
  const torch::Tensor e = noise_emb(levels);  // [B, T, M, E]
  // token_t = concat_m [x_{t,m}, e(k_{t,m})]   [B, T, D + M·E]
  std::vector<torch::Tensor> parts;
  int64_t off = 0;
  for (size_t m = 0; m < feature_dims.size(); ++m) {
    parts.push_back(x.narrow(-1, off, feature_dims[m]));
    parts.push_back(e.select(2, static_cast<int64_t>(m)));
    off += feature_dims[m];
  }
  torch::Tensor h = in_proj(torch::cat(parts, -1)) + pos.narrow(0, 0, T);
  torch::Tensor key_pad;
  if (lengths.defined()) {
    key_pad = torch::arange(T, lengths.options()).unsqueeze(0).expand({B, T}) >=
              lengths.unsqueeze(1);
  }
  for (const auto& block : *blocks) {
    h = block->as<BlockImpl>()->forward(h, key_pad);
  }
  return out_proj(ln_f(h));  // [B, T, D]
}

// ------------------------------------------------------------ point clouds

PointNetEncoderImpl::PointNetEncoderImpl(int64_t latent_dim) {
  const auto& w = PcdConfig::kEncoderWidths;
  auto ln = [](int64_t n) {
    return torch::nn::LayerNorm(torch::nn::LayerNormOptions({n}).eps(1e-5));
  };
  fc1 = register_module("fc1", torch::nn::Linear(3, w[0]));
  ln1 = register_module("ln1", ln(w[0]));
  fc2 = register_module("fc2", torch::nn::Linear(w[0], w[1]));
  ln2 = register_module("ln2", ln(w[1]));
  fc3 = register_module("fc3", torch::nn::Linear(w[1], w[2]));
  ln3 = register_module("ln3", ln(w[2]));
  head = register_module("head", torch::nn::Linear(w[2], latent_dim));
}

torch::Tensor PointNetEncoderImpl::forward(const torch::Tensor& p) {
  torch::Tensor a = torch::relu(ln1(fc1(p)));  // [B, N, 64]
  torch::Tensor b = torch::relu(ln2(fc2(a)));  // [B, N, 128]
  torch::Tensor c = ln3(fc3(b));               // [B, N, 256]
  return head(std::get<0>(c.max(1)));          // [B, latent]
}

PointDecoderImpl::PointDecoderImpl(int64_t latent_dim, int64_t hidden_dim,
                                   int64_t time_dim)
    : time_dim(time_dim) {
  fc1 = register_module(
      "fc1", torch::nn::Linear(3 + latent_dim + time_dim, hidden_dim));
  fc2 = register_module("fc2", torch::nn::Linear(hidden_dim, hidden_dim));
  fc3 = register_module("fc3", torch::nn::Linear(hidden_dim, hidden_dim));
  fc4 = register_module("fc4", torch::nn::Linear(hidden_dim, 3));
}

torch::Tensor PointDecoderImpl::forward(const torch::Tensor& x,
                                        const torch::Tensor& z,
                                        const torch::Tensor& levels) {
  const int64_t B = x.size(0), N = x.size(1);
  const torch::Tensor ctx =
      torch::cat({z, Sinusoidal(levels, time_dim)}, -1);  // [B, L + td]
  const torch::Tensor u =
      torch::cat({x, ctx.unsqueeze(1).expand({B, N, ctx.size(-1)})}, -1);
  torch::Tensor h = F::silu(fc1(u));
  h = F::silu(fc2(h));
  h = F::silu(fc3(h));
  return fc4(h);  // [B, N, 3]
}

CloudAutoencoderImpl::CloudAutoencoderImpl(int64_t latent_dim,
                                           const PcdConfig& pcd) {
  encoder = register_module("encoder", PointNetEncoder(latent_dim));
  decoder = register_module(
      "decoder",
      PointDecoder(latent_dim, pcd.decoder_hidden_dim, pcd.decoder_time_dim));
}

MdfNetImpl::MdfNetImpl(const ModelConfig& config, bool with_transformer) {
  if (with_transformer) mdf = register_module("mdf", MdfTransformer(config));
  pcd = register_module("pcd", torch::nn::ModuleDict());
  for (const ModalityConfig& m : config.modalities) {
    if (m.kind == ModalityKind::kPointCloud) {
      pcd->update(
          {{m.name, CloudAutoencoder(m.feature_dim, config.pcd).ptr()}});
    }
  }
}

CloudAutoencoder MdfNetImpl::cloud(const std::string& name) const {
  return CloudAutoencoder(
      std::dynamic_pointer_cast<CloudAutoencoderImpl>(pcd->operator[](name)));
}

// -------------------------------------------------------------- weights I/O

TensorMap ModuleTensors(const torch::nn::Module& module) {
  TensorMap out;
  for (const auto& p : module.named_parameters(/*recurse=*/true)) {
    const torch::Tensor t =
        p.value().detach().to(torch::kCPU, torch::kFloat32).contiguous();
    Tensor& dst = out[p.key()];
    dst.shape.assign(t.sizes().begin(), t.sizes().end());
    dst.data.assign(t.data_ptr<float>(), t.data_ptr<float>() + t.numel());
  }
  return out;
}

absl::Status LoadModuleTensors(const TensorMap& tensors,
                               torch::nn::Module& module,
                               const std::vector<std::string>& skip_prefixes) {
  torch::NoGradGuard no_grad;
  for (auto& p : module.named_parameters(/*recurse=*/true)) {
    bool skip = false;
    for (const auto& prefix : skip_prefixes) {
      skip = skip || absl::StartsWith(p.key(), prefix);
    }
    if (skip) continue;
    const auto it = tensors.find(p.key());
    const std::vector<int64_t> want(p.value().sizes().begin(),
                                    p.value().sizes().end());
    if (it == tensors.end()) {
      return absl::InvalidArgumentError(
          absl::StrCat("missing tensor '", p.key(), "' (expected shape [",
                       absl::StrJoin(want, ", "), "])"));
    }
    if (it->second.shape != want) {
      return absl::InvalidArgumentError(absl::StrCat(
          "tensor '", p.key(), "': expected shape [", absl::StrJoin(want, ", "),
          "], got [", absl::StrJoin(it->second.shape, ", "), "]"));
    }
    p.value().copy_(ToTensor(it->second.data, want));
  }
  return absl::OkStatus();
}

torch::Tensor AlphaBarTensor(const NoiseSchedule& schedule) {
  std::vector<double> ab(schedule.num_train_steps());
  for (int k = 0; k < schedule.num_train_steps(); ++k) {
    ab[k] = schedule.alpha_bar(k);
  }
  return torch::tensor(ab, torch::kFloat64);
}

torch::Tensor ToTensor(const std::vector<float>& v,
                       const std::vector<int64_t>& shape) {
  return torch::from_blob(const_cast<float*>(v.data()), shape, torch::kFloat32)
      .clone();
}

torch::Tensor NormalizeCloud(const torch::Tensor& xyz,
                             const ModalityConfig& mc) {
  const torch::Tensor c = torch::tensor(
      std::vector<float>(mc.cloud_center.begin(), mc.cloud_center.end()));
  return (xyz - c) / mc.cloud_scale;
}

std::vector<float> ToVector(const torch::Tensor& t) {
  const torch::Tensor c =
      t.detach().to(torch::kCPU, torch::kFloat32).contiguous();
  return std::vector<float>(c.data_ptr<float>(),
                            c.data_ptr<float>() + c.numel());
}

// ------------------------------------------------------ reference samplers

namespace {

// [T, D] bool mask of the dims of cells whose role is `role`.
torch::Tensor RoleMask(const ModelConfig& config, int T,
                       const std::vector<CellRole>& roles, CellRole role) {
  const int M = config.num_modalities(), D = config.feature_dim();
  torch::Tensor mask = torch::zeros({T, D}, torch::kBool);
  for (int t = 0; t < T; ++t) {
    for (int m = 0; m < M; ++m) {
      if (roles[t * M + m] != role) continue;
      mask.index_put_({t, Slice(config.feature_offset(m),
                                config.feature_offset(m) +
                                    config.modalities[m].feature_dim)},
                      true);
    }
  }
  return mask;
}

}  // namespace

torch::Tensor TorchDdimSample(MdfTransformer& net, const ModelConfig& config,
                              const NoiseSchedule& schedule,
                              const SampleSpec& spec, int max_steps) {
  torch::NoGradGuard no_grad;
  const int T = spec.num_timesteps, D = config.feature_dim();
  const int M = config.num_modalities();
  const int K = schedule.num_train_steps();
  const torch::Tensor target =
      RoleMask(config, T, spec.roles, CellRole::kTarget);
  const torch::Tensor discard =
      RoleMask(config, T, spec.roles, CellRole::kDiscard);
  torch::Tensor x = ToTensor(spec.values, {T, D});
  x = torch::where(target, ToTensor(spec.initial_noise, {T, D}), x);
  x = torch::where(discard, ToTensor(spec.discard_noise, {T, D}), x);
  // Noised condition cells: √ᾱ_k x + √(1-ᾱ_k) ε at level k (the engine's
  // rule); the clean values come back once every step has run.
  std::vector<int64_t> cond_level(size_t(T) * M, 0);
  bool any_noised = false;
  for (size_t c = 0; c < spec.condition_levels.size(); ++c) {
    if (spec.roles[c] != CellRole::kCondition) continue;
    cond_level[c] = spec.condition_levels[c];
    any_noised |= cond_level[c] > 0;
  }
  const torch::Tensor clean = x.clone();
  torch::Tensor noised_mask = torch::zeros({T, D}, torch::kBool);
  if (any_noised) {
    std::vector<double> a(size_t(T) * D, 1.0), s(size_t(T) * D, 0.0);
    for (int t = 0; t < T; ++t) {
      for (int m = 0; m < M; ++m) {
        const int64_t k = cond_level[t * M + m];
        if (k == 0) continue;
        for (int j = 0; j < config.modalities[m].feature_dim; ++j) {
          const size_t i = size_t(t) * D + config.feature_offset(m) + j;
          a[i] = std::sqrt(schedule.alpha_bar(k));
          s[i] = std::sqrt(1 - schedule.alpha_bar(k));
        }
      }
    }
    const auto opts = torch::TensorOptions().dtype(torch::kFloat64);
    const torch::Tensor at = torch::tensor(a, opts).view({T, D});
    const torch::Tensor st = torch::tensor(s, opts).view({T, D});
    noised_mask = st > 0;
    const torch::Tensor noised =
        at * x.to(torch::kFloat64) +
        st * ToTensor(spec.condition_noise, {T, D}).to(torch::kFloat64);
    x = torch::where(noised_mask, noised.to(torch::kFloat32), x);
  }
  NormalRng rng(spec.seed);
  std::vector<float> z(size_t(T) * D);
  rng.Fill(z);  // The engine's initial and discard blocks.
  rng.Fill(z);
  if (any_noised) rng.Fill(z);  // Its condition-noise block.
  const std::vector<int> taus = schedule.DdimTimesteps(spec.steps).value();
  const int steps = max_steps < 0 ? static_cast<int>(taus.size())
                                  : std::min<int>(max_steps, taus.size());
  for (int i = 0; i < steps; ++i) {
    const int tau = taus[i];
    std::vector<int64_t> lv(size_t(T) * M);
    for (size_t c = 0; c < lv.size(); ++c) {
      lv[c] = spec.roles[c] == CellRole::kCondition ? cond_level[c]
              : spec.roles[c] == CellRole::kDiscard ? K - 1
                                                    : tau;
    }
    const torch::Tensor levels = torch::tensor(lv).view({1, T, M});
    const torch::Tensor eps =
        net->forward(x.unsqueeze(0), levels)[0].to(torch::kFloat64);
    const double ab = schedule.alpha_bar(tau);
    const double ab_prev = i + 1 < static_cast<int>(taus.size())
                               ? schedule.alpha_bar(taus[i + 1])
                               : 1.0;
    const double sigma = spec.eta * std::sqrt((1 - ab_prev) / (1 - ab)) *
                         std::sqrt(1 - ab / ab_prev);
    const double c_eps = std::sqrt(std::max(0.0, 1 - ab_prev - sigma * sigma));
    const torch::Tensor x0 =
        (x.to(torch::kFloat64) - std::sqrt(1 - ab) * eps) / std::sqrt(ab);
    torch::Tensor v = std::sqrt(ab_prev) * x0 + c_eps * eps;
    if (spec.eta > 0) {
      rng.Fill(z);
      v = v + sigma * ToTensor(z, {T, D}).to(torch::kFloat64);
    }
    x = torch::where(target, v.to(torch::kFloat32), x);
  }
  if (steps == static_cast<int>(taus.size())) {
    x = torch::where(noised_mask, clean, x);
  }
  return x;
}

torch::Tensor TorchAnomalyScores(MdfTransformer& net, const ModelConfig& config,
                                 const NoiseSchedule& schedule,
                                 const AnomalySpec& spec) {
  torch::NoGradGuard no_grad;
  const int T = spec.num_timesteps, D = config.feature_dim();
  const int M = config.num_modalities();
  const int L = static_cast<int>(spec.levels.size()), R = spec.draws;
  const torch::Tensor x0 = ToTensor(spec.values, {T, D});
  const torch::Tensor eps = ToTensor(spec.eps, {L, R, T, D});
  const bool sweeping = spec.mode == AnomalyMode::kSweeping;
  // One window per (cell, level, draw) when sweeping, per (level, draw)
  // for global; query q noises the cells in cell_mask[q].
  std::vector<torch::Tensor> feats, lvls, masks, weights, eps_q;
  for (int l = 0; l < L; ++l) {
    const int k = spec.levels[l];
    const float a = static_cast<float>(std::sqrt(schedule.alpha_bar(k)));
    const float s = static_cast<float>(std::sqrt(1 - schedule.alpha_bar(k)));
    const torch::Tensor noised_all = a * x0 + s * eps[l];  // [R, T, D]
    for (int r = 0; r < R; ++r) {
      for (int cell = 0; cell < (sweeping ? T * M : 1); ++cell) {
        torch::Tensor dim_mask = torch::zeros({T, D}, torch::kBool);
        torch::Tensor cell_lv = torch::zeros({T, M}, torch::kInt64);
        if (sweeping) {
          const int t = cell / M, m = cell % M;
          dim_mask.index_put_({t, Slice(config.feature_offset(m),
                                        config.feature_offset(m) +
                                            config.modalities[m].feature_dim)},
                              true);
          cell_lv.index_put_({t, m}, k);
        } else {
          dim_mask.fill_(true);
          cell_lv.fill_(k);
        }
        feats.push_back(torch::where(dim_mask, noised_all[r], x0));
        lvls.push_back(cell_lv);
        masks.push_back(dim_mask);
        eps_q.push_back(eps[l][r]);
        weights.push_back(
            torch::tensor(schedule.AnomalyKlWeight(k), torch::kFloat64));
      }
    }
  }
  const torch::Tensor eps_hat =
      net->forward(torch::stack(feats), torch::stack(lvls));  // [Q, T, D]
  const torch::Tensor sq =
      (torch::stack(eps_q).to(torch::kFloat64) - eps_hat.to(torch::kFloat64))
          .square() *
      torch::stack(masks);  // [Q, T, D], zero outside the noised cells.
  const torch::Tensor w = torch::stack(weights).view({-1, 1, 1});
  const torch::Tensor sum = (sq * w).sum(0);  // [T, D]
  torch::Tensor scores = torch::zeros({T, M}, torch::kFloat64);
  for (int m = 0; m < M; ++m) {
    const int dm = config.modalities[m].feature_dim;
    scores.index_put_(
        {Slice(), m},
        sum.narrow(1, config.feature_offset(m), dm).sum(1) / dm / (L * R));
  }
  return scores;
}

}  // namespace mdf::train
