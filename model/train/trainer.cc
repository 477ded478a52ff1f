// Stage 1 (point-cloud diffusion autoencoders) and stage 2 (MDF) training.
// See trainer.h for the objectives. libtorch throws: every public function
// runs its body inside TorchGuard, which turns exceptions into
// absl::Status.
#include "model/train/trainer.h"

#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <limits>
#include <map>
#include <memory>
#include <numbers>
#include <numeric>
#include <optional>
#include <string>
#include <vector>

#include "absl/algorithm/container.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "common/json_fields.h"
#include "common/logging.h"
#include "common/pointcloud/params.h"
#include "common/status_macros.h"
#include "model/anomaly_job.h"
#include "model/model.h"
#include "model/model_file.h"
#include "model/run_job.h"
#include "model/safetensors.h"
#include "model/schedule.h"
#include "model/train/distributed.h"
#include "model/train/h5_dataset.h"
#include "model/train/level_sampler.h"
#include "model/train/torch_modules.h"

extern "C" void openblas_set_num_threads(int) __attribute__((weak));

namespace mdf::train {
namespace {

constexpr char kAeFormat[] = "mdf_ae";
constexpr char kAeFormatVersion[] = "1";

// Model indices of a policy-block flag's modalities (never the action,
// which the policy samples); INVALID_ARGUMENT naming `flag` and the name.
absl::StatusOr<std::vector<int>> PolicyModalityIndices(
    const ModelConfig& config, const std::vector<std::string>& names,
    absl::string_view flag) {
  std::vector<int> indices;
  for (const std::string& name : names) {
    absl::StatusOr<int> m = config.ModalityIndex(name);
    if (!m.ok() || name == "action") {
      return absl::InvalidArgumentError(
          absl::StrCat(flag, ": '", name,
                       m.ok() ? "' is the action, which a policy must sample"
                              : "' is not a modality of this model"));
    }
    indices.push_back(*m);
  }
  return indices;
}

// Runs `body`, turning libtorch / std exceptions into INTERNAL errors.
template <typename T>
absl::StatusOr<T> TorchGuard(const char* what,
                             const std::function<absl::StatusOr<T>()>& body) {
  try {
    return body();
  } catch (const c10::Error& e) {
    return absl::InternalError(
        absl::StrCat(what, ": libtorch error: ", e.what_without_backtrace()));
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat(what, ": ", e.what()));
  }
}

// ----------------------------------------------------------------- progress

std::string FormatDuration(double seconds) {
  if (!std::isfinite(seconds) || seconds < 0) return "?";
  const int s = static_cast<int>(seconds);
  if (s >= 3600) return absl::StrFormat("%dh%02dm", s / 3600, s / 60 % 60);
  if (s >= 60) return absl::StrFormat("%dm%02ds", s / 60, s % 60);
  return absl::StrFormat("%ds", s);
}

// One self-overwriting line on stderr: step, loss, val, steps/s, ETA.
class ProgressBar {
 public:
  ProgressBar(std::string label, int total, bool enabled)
      : label_(std::move(label)), total_(total), enabled_(enabled) {}

  void Update(int step, int steps_this_run, double seconds, double loss,
              double valid) {
    if (!enabled_) return;
    const double rate = seconds > 0 ? steps_this_run / seconds : 0.0;
    const double eta = rate > 0 ? (total_ - step) / rate : -1;
    constexpr int kWidth = 24;
    const int filled = total_ > 0 ? kWidth * step / total_ : kWidth;
    std::string bar(filled, '#');
    bar.resize(kWidth, '.');
    std::fprintf(
        stderr,
        "\r%s [%s] step %d/%d  loss %.4f  val %s  %.2f steps/s  "
        "ETA %s   ",
        label_.c_str(), bar.c_str(), step, total_, loss,
        std::isfinite(valid) ? absl::StrFormat("%.4f", valid).c_str() : "-",
        rate, FormatDuration(eta).c_str());
    std::fflush(stderr);
  }
  void Finish() {
    if (enabled_) std::fprintf(stderr, "\n");
  }

 private:
  std::string label_;
  int total_;
  bool enabled_;
};

// ----------------------------------------------------------- training loop

double LearningRate(const OptimOptions& o, int step) {
  if (step < o.warmup_steps) return o.lr * (step + 1) / o.warmup_steps;
  const double progress =
      std::min(1.0, double(step - o.warmup_steps) /
                        std::max(1, o.steps - o.warmup_steps));
  constexpr double kFloor = 0.1;  // Decay to 10 % of the peak.
  return o.lr * (kFloor + (1 - kFloor) * 0.5 *
                              (1 + std::cos(std::numbers::pi * progress)));
}

// A training batch's loss as a sum of loss terms and their count, so that
// the batches of several ranks (or emulated ranks) combine into the loss of
// their union: sum over every batch / count over every batch.
struct BatchLoss {
  torch::Tensor sum;    // Scalar, graph attached.
  torch::Tensor count;  // Scalar float, no graph.
};

struct LoopHooks {
  // Training items (MDF: windows; AE: clouds) the batches draw from.
  int64_t num_items = 0;
  // Loss of one fresh training batch drawn from `items` (int64 indices of
  // training items), or from every item when `items` is undefined.
  std::function<BatchLoss(const torch::Tensor& items)> train_loss;
  // Validation loss with the EMA weights; NaN if there is no valid split.
  std::function<double()> valid_loss;
};

// The items of shard `shard` of `num_shards`; undefined (= all) for one.
absl::StatusOr<torch::Tensor> ShardTensor(int64_t num_items, int num_shards,
                                          int shard) {
  if (num_shards == 1) return torch::Tensor();
  MDF_ASSIGN_OR_RETURN(const std::vector<int64_t> items,
                       ShardItems(num_items, num_shards, shard));
  return torch::tensor(items, torch::kInt64);
}

int64_t TotalNumel(const std::vector<torch::Tensor>& params) {
  int64_t n = 0;
  for (const auto& p : params) n += p.numel();
  return n;
}

// The tensors' values (or gradients; zeros for a tensor without one) into
// the first TotalNumel(tensors) floats of `buf`, for one collective.
void PackInto(const std::vector<torch::Tensor>& tensors,
              std::vector<float>& buf, bool grads) {
  torch::NoGradGuard no_grad;
  int64_t off = 0;
  for (const auto& p : tensors) {
    torch::Tensor dst = torch::from_blob(buf.data() + off, {p.numel()});
    const torch::Tensor src = grads ? p.grad() : p.detach();
    if (src.defined()) {
      dst.copy_(src.reshape({-1}));
    } else {
      dst.zero_();
    }
    off += p.numel();
  }
}

// Writes `buf` * scale back into the parameters (or their gradients; a
// parameter without one gets it, so every rank's AdamW sees the same).
void UnpackFrom(const std::vector<float>& buf, float scale,
                std::vector<torch::Tensor>& tensors, bool grads) {
  torch::NoGradGuard no_grad;
  int64_t off = 0;
  for (auto& p : tensors) {
    const torch::Tensor src =
        torch::from_blob(const_cast<float*>(buf.data()) + off, p.sizes());
    if (!grads) {
      p.copy_(src);
    } else if (p.grad().defined()) {
      p.mutable_grad().copy_(src).mul_(scale);
    } else {
      p.mutable_grad() = src.clone().mul_(scale);
    }
    off += p.numel();
  }
}

// What every rank of a data-parallel run must agree on before the first
// step; a mismatch (other flags, data or checkpoint) is an error naming it
// rather than a hang or a silently wrong step.
struct Fingerprint {
  const char* what;
  double value;
};

absl::Status CheckRanksAgree(ProcessGroup& group,
                             const std::vector<Fingerprint>& mine) {
  std::vector<double> values;
  for (const auto& f : mine) values.push_back(f.value);
  MDF_ASSIGN_OR_RETURN(const std::vector<double> all, group.AllGather(values));
  const size_t n = mine.size();
  for (size_t i = 0; i < n; ++i) {
    for (int r = 0; r < group.world_size(); ++r) {
      const double theirs = all[r * n + i];
      const double tol = 1e-6 * std::max(1.0, std::abs(mine[i].value));
      if (std::abs(theirs - mine[i].value) > tol) {
        return absl::FailedPreconditionError(absl::StrFormat(
            "data-parallel ranks disagree on %s: rank %d has %.9g, rank %d "
            "has %.9g (same flags, data and checkpoint on every rank?)",
            mine[i].what, group.rank(), mine[i].value, r, theirs));
      }
    }
  }
  return absl::OkStatus();
}

double AbsSum(const std::vector<torch::Tensor>& params) {
  torch::NoGradGuard no_grad;
  double s = 0.0;
  for (const auto& p : params) {
    s += p.detach().to(torch::kFloat64).abs().sum().item<double>();
  }
  return s;
}

// The global CPU generator of torch, swapped between the streams of the
// emulated ranks (the batch draws use the global generator).
at::Generator& GlobalGenerator() {
  static at::Generator gen = at::detail::getDefaultCPUGenerator();
  return gen;
}

// Trains `params` (of `net`) with AdamW + warmup/cosine, keeps an EMA of
// them in `ema_params` (same order), checkpoints to `ckpt_path`.
absl::StatusOr<TrainReport> RunLoop(const std::string& label,
                                    const OptimOptions& o,
                                    std::vector<torch::Tensor> params,
                                    std::vector<torch::Tensor> ema_params,
                                    const std::string& ckpt_path,
                                    const LoopHooks& hooks) {
  const int world = o.dist.world_size, rank = o.dist.rank;
  if (o.emulate_ranks < 1 || (o.emulate_ranks > 1 && world > 1)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "--emulate_ranks must be >= 1 and needs a world size of 1, got ",
        o.emulate_ranks, " with world size ", world));
  }
  // Rank 0 (and a single process) writes, shows and validates.
  const bool leader = rank == 0;
  std::unique_ptr<ProcessGroup> group;
  if (world > 1) {
    spdlog::info("{}: rank {} of {}: joining {}:{}", label, rank, world,
                 o.dist.master_addr, o.dist.master_port);
    MDF_ASSIGN_OR_RETURN(group, ProcessGroup::Connect(o.dist));
    spdlog::info("{}: rank {} of {}: every rank joined", label, rank, world);
  }
  // The shards this process draws from: its own rank's, or every emulated
  // rank's.
  const int num_shards = world > 1 ? world : o.emulate_ranks;
  std::vector<int> my_shards;
  if (world > 1) {
    my_shards = {rank};
  } else {
    for (int s = 0; s < o.emulate_ranks; ++s) my_shards.push_back(s);
  }
  std::vector<torch::Tensor> shard_items;
  for (int s : my_shards) {
    MDF_ASSIGN_OR_RETURN(torch::Tensor items,
                         ShardTensor(hooks.num_items, num_shards, s));
    shard_items.push_back(std::move(items));
  }

  torch::optim::AdamW optim(
      params, torch::optim::AdamWOptions(o.lr).weight_decay(o.weight_decay));
  int start = 0;
  // Smoothed training loss, carried through checkpoints so a resumed run —
  // also one that only rewrites the finished model with new file defaults —
  // reports the run's loss, not NaN.
  double smoothed = std::numeric_limits<double>::quiet_NaN();
  if (o.resume && std::filesystem::exists(ckpt_path)) {
    torch::serialize::InputArchive in;
    in.load_from(ckpt_path);
    torch::Tensor step;
    in.read("step", step);
    start = static_cast<int>(step.item<int64_t>());
    if (torch::Tensor loss; in.try_read("train_loss", loss)) {
      smoothed = loss.item<double>();
    }
    torch::NoGradGuard no_grad;
    for (size_t i = 0; i < params.size(); ++i) {
      torch::Tensor p, e;
      in.read(absl::StrCat("param/", i), p);
      in.read(absl::StrCat("ema/", i), e);
      if (!p.sizes().equals(params[i].sizes())) {
        return absl::FailedPreconditionError(absl::StrCat(
            "checkpoint ", ckpt_path, " does not match this model (parameter ",
            i, " has another shape); delete it or drop --resume"));
      }
      params[i].copy_(p);
      ema_params[i].copy_(e);
    }
    torch::serialize::InputArchive optim_in;
    in.read("optim", optim_in);
    optim.load(optim_in);
    spdlog::info("{}: resumed from {} at step {}", label, ckpt_path, start);
  }
  const int64_t numel = TotalNumel(params);
  if (group) {
    // Every rank read the same checkpoint (or none) and builds the same
    // batches; then rank 0's weights everywhere, so the ranks start equal
    // even where initialization is not bit-reproducible across machines.
    MDF_RETURN_IF_ERROR(CheckRanksAgree(
        *group, {{"the step to start from (resumed checkpoint)", double(start)},
                 {"the number of parameter tensors", double(params.size())},
                 {"the number of parameters", double(numel)},
                 {"--steps", double(o.steps)},
                 {"--batch_size", double(o.batch_size)},
                 {"--lr", o.lr},
                 {"--warmup_steps", double(o.warmup_steps)},
                 {"--weight_decay", o.weight_decay},
                 {"--ema_decay", o.ema_decay},
                 {"--grad_clip", o.grad_clip},
                 {"--seed", double(o.seed)},
                 {"the number of training items", double(hooks.num_items)},
                 {"the checkpoint's weights (sum of |w|)",
                  start > 0 ? AbsSum(params) : 0.0}}));
    std::vector<float> weights(numel);
    for (auto* set : {&params, &ema_params}) {
      PackInto(*set, weights, /*grads=*/false);
      MDF_RETURN_IF_ERROR(group->Broadcast(absl::MakeSpan(weights), 0));
      UnpackFrom(weights, 1.0f, *set, /*grads=*/false);
    }
  }
  // Resumed runs draw a different batch stream than the first run; each
  // rank (or emulated rank) its own (rank 0's is the single-process one).
  std::vector<torch::Tensor> stream_states;
  if (world > 1) {
    torch::manual_seed(RankStreamSeed(o.seed, start, rank));
  } else {
    for (int s : my_shards) {
      torch::manual_seed(RankStreamSeed(o.seed, start, s));
      stream_states.push_back(GlobalGenerator().get_state());
    }
  }
  auto save_checkpoint = [&](int step) {
    torch::serialize::OutputArchive out, optim_out;
    out.write("step", torch::tensor(int64_t{step}));
    out.write("train_loss", torch::tensor(smoothed, torch::kFloat64));
    for (size_t i = 0; i < params.size(); ++i) {
      out.write(absl::StrCat("param/", i), params[i].detach());
      out.write(absl::StrCat("ema/", i), ema_params[i].detach());
    }
    optim.save(optim_out);
    out.write("optim", optim_out);
    const std::string tmp = ckpt_path + ".tmp";
    out.save_to(tmp);
    std::filesystem::rename(tmp, ckpt_path);
  };

  // Gradients, then the batches' loss sum and term count, in one
  // all-reduce per step.
  std::vector<float> reduced(group ? numel + 2 : 0);
  double allreduce_seconds = 0.0;

  ProgressBar bar(label, o.steps, o.progress && leader);
  const auto t0 = std::chrono::steady_clock::now();
  double valid = std::numeric_limits<double>::quiet_NaN();
  int step = start;
  for (; step < o.steps; ++step) {
    for (auto& group_options : optim.param_groups()) {
      static_cast<torch::optim::AdamWOptions&>(group_options.options())
          .lr(LearningRate(o, step));
    }
    optim.zero_grad();
    double l = 0.0;
    if (group) {
      const BatchLoss b = hooks.train_loss(shard_items[0]);
      // d(sum) here; divided by the count over every rank below, that is
      // the gradient of the union batch's loss.
      b.sum.backward();
      PackInto(params, reduced, /*grads=*/true);
      reduced[numel] = b.sum.item<float>();
      reduced[numel + 1] = b.count.item<float>();
      const auto c0 = std::chrono::steady_clock::now();
      MDF_RETURN_IF_ERROR(group->AllReduceSum(absl::MakeSpan(reduced)));
      allreduce_seconds +=
          std::chrono::duration<double>(std::chrono::steady_clock::now() - c0)
              .count();
      const float count = std::max(reduced[numel + 1], 1.0f);
      UnpackFrom(reduced, 1.0f / count, params, /*grads=*/true);
      l = reduced[numel] / count;
    } else if (my_shards.size() == 1) {
      const BatchLoss b = hooks.train_loss(shard_items[0]);
      torch::Tensor loss = b.sum / b.count.clamp_min(1.0);
      loss.backward();
      l = loss.item<double>();
    } else {
      // Emulated ranks: each shard's batch from its rank's stream.
      torch::Tensor sum, count;
      for (size_t i = 0; i < my_shards.size(); ++i) {
        GlobalGenerator().set_state(stream_states[i]);
        const BatchLoss b = hooks.train_loss(shard_items[i]);
        stream_states[i] = GlobalGenerator().get_state();
        sum = sum.defined() ? sum + b.sum : b.sum;
        count = count.defined() ? count + b.count : b.count;
      }
      torch::Tensor loss = sum / count.clamp_min(1.0);
      loss.backward();
      l = loss.item<double>();
    }
    if (o.grad_clip > 0) torch::nn::utils::clip_grad_norm_(params, o.grad_clip);
    optim.step();
    {
      torch::NoGradGuard no_grad;
      const double decay = std::min(o.ema_decay, (1.0 + step) / (10.0 + step));
      for (size_t i = 0; i < params.size(); ++i) {
        ema_params[i].mul_(decay).add_(params[i].detach(), 1 - decay);
      }
    }
    if (!std::isfinite(l)) {
      return absl::InternalError(absl::StrCat(
          label, ": loss became non-finite at step ", step, "; lower --lr"));
    }
    smoothed = std::isfinite(smoothed) ? 0.98 * smoothed + 0.02 * l : l;
    const bool last = step + 1 == o.steps;
    if (leader &&
        ((o.eval_every > 0 && (step + 1) % o.eval_every == 0) || last)) {
      valid = hooks.valid_loss();
      // For time-to-loss measurements (--log_level debug).
      spdlog::debug(
          "{}: step {} train {:.5f} valid {:.5f} at {:.2f} s", label, step + 1,
          smoothed, valid,
          std::chrono::duration<double>(std::chrono::steady_clock::now() - t0)
              .count());
    }
    if (leader &&
        ((o.checkpoint_every > 0 && (step + 1) % o.checkpoint_every == 0) ||
         (last && o.checkpoint_every > 0))) {
      save_checkpoint(step + 1);
    }
    const double secs =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t0)
            .count();
    if (step % 10 == 0 || last) {
      bar.Update(step + 1, step + 1 - start, secs, smoothed, valid);
    }
  }
  bar.Finish();
  // No step ran (resumed at the end): still report the model's valid loss.
  if (leader && start >= o.steps) valid = hooks.valid_loss();
  TrainReport r;
  r.steps = step;
  r.train_loss = smoothed;
  r.valid_loss = valid;
  r.seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0)
          .count();
  r.steps_per_second = r.seconds > 0 ? (step - start) / r.seconds : 0.0;
  if (group) {
    // Identical updates keep the ranks' weights identical; check it, since
    // a rank that diverged would leave rank 0's file silently unrepresentative.
    MDF_RETURN_IF_ERROR(CheckRanksAgree(
        *group, {{"the trained weights (sum of |w|)", AbsSum(params)}}));
    r.world_size = world;
    r.rank = rank;
    const int ran = step - start;
    r.allreduce_seconds_per_step = ran > 0 ? allreduce_seconds / ran : 0.0;
    r.allreduce_bytes_per_step =
        static_cast<int64_t>(reduced.size() * sizeof(float));
  }
  return r;
}

// Ranks whose batches make one step (batch_size each), emulated or not.
int DataParallelRanks(const OptimOptions& o) {
  return o.dist.world_size * o.emulate_ranks;
}

std::vector<torch::Tensor> TrainableParams(torch::nn::Module& m) {
  return m.parameters(/*recurse=*/true);
}

void CopyParams(const std::vector<torch::Tensor>& from,
                const std::vector<torch::Tensor>& to) {
  torch::NoGradGuard no_grad;
  for (size_t i = 0; i < from.size(); ++i) to[i].copy_(from[i]);
}

// --------------------------------------------------------------- datasets

// Where a modality's raw values live in an episode.
absl::StatusOr<const FloatArray*> ObsArray(const Episode& e,
                                           const std::string& name) {
  const auto it = e.obs.find(name);
  if (it == e.obs.end()) {
    return absl::NotFoundError(
        absl::StrCat(e.name, " has no obs/", name, " (modality '", name, "')"));
  }
  return &it->second;
}

nlohmann::json ParseOrString(const std::string& s) {
  if (s.empty()) return nlohmann::json::object();
  auto j = nlohmann::json::parse(s, nullptr, /*allow_exceptions=*/false);
  return j.is_discarded() ? nlohmann::json(s) : j;
}

// The modality recorded from the depth camera, whose clouds went through the
// dataset's env.preprocessing (sim_client/cell.cc ToJson).
constexpr char kCameraModality[] = "pcd_partial";

// The dataset's camera preprocessing (env.preprocessing, written by the
// simulator), copied into the model file so the server preprocesses raw
// camera clouds exactly like this training data. None when the env has no
// such key (e.g. the synthetic generator, whose clouds are made directly);
// INVALID_ARGUMENT when it is malformed or for another point count.
absl::StatusOr<std::optional<pointcloud::PreprocessParams>> CameraPreprocessing(
    const nlohmann::json& env, int num_points) {
  if (!env.is_object() || !env.contains("preprocessing")) return std::nullopt;
  absl::StatusOr<pointcloud::PreprocessParams> params =
      pointcloud::ParamsFromJson(env["preprocessing"]);
  if (!params.ok()) {
    return absl::InvalidArgumentError(
        absl::StrCat("dataset env.preprocessing: ", params.status().message()));
  }
  if (params->num_points != num_points) {
    return absl::InvalidArgumentError(absl::StrCat(
        "dataset env.preprocessing.num_points is ", params->num_points,
        " but the ", kCameraModality, " clouds have ", num_points, " points"));
  }
  return *params;
}

// Center and isotropic scale of a point set [n, 3] (scale = largest
// per-axis std, so the encoder sees coordinates of unit spread).
std::pair<std::array<float, 3>, float> CloudNormalization(
    const torch::Tensor& points) {
  const torch::Tensor flat = points.reshape({-1, 3}).to(torch::kFloat64);
  const torch::Tensor mean = flat.mean(0);
  const double scale = std::max(flat.std(0).max().item<double>(), 1e-6);
  return {{static_cast<float>(mean[0].item<double>()),
           static_cast<float>(mean[1].item<double>()),
           static_cast<float>(mean[2].item<double>())},
          static_cast<float>(scale)};
}

// A token carries all D feature dims; a narrower residual stream cannot pass
// them through, and the widest modalities (the cloud latents) are the ones
// dropped (RESULTS.md "Why the transformer ignored the clouds"). A warning,
// not an error: peg_insert/1 is d_model 128 < 157 and works. `model_path`
// names the written file, or is empty before training.
void WarnIfTokensWiderThanModel(const ModelConfig& config,
                                const std::string& model_path) {
  if (config.transformer.d_model >= config.feature_dim()) return;
  spdlog::warn(
      "mdf: {}d_model {} is narrower than the {} feature dims of a token; "
      "the model will not be able to denoise every modality (widen "
      "--d_model or shrink --latent_dim)",
      model_path.empty() ? "" : model_path + ": ", config.transformer.d_model,
      config.feature_dim());
}

// Per-dim mean/std with a floor: constant dims get std 1 (their normalized
// value is 0 whatever the std), near-constant dims are not blown up.
void SetStats(const torch::Tensor& values, ModalityConfig* mc) {
  const torch::Tensor v = values.to(torch::kFloat64);
  const torch::Tensor mean = v.mean(0), std = v.std(0, /*unbiased=*/false);
  mc->mean.resize(v.size(1));
  mc->std.resize(v.size(1));
  for (int64_t j = 0; j < v.size(1); ++j) {
    mc->mean[j] = static_cast<float>(mean[j].item<double>());
    const double s = std[j].item<double>();
    mc->std[j] = static_cast<float>(s < 1e-6 ? 1.0 : std::max(s, 1e-4));
  }
}

std::string CheckpointPath(const std::string& out) { return out + ".ckpt"; }

// ------------------------------------------------------------ stage 1: AE

// Writes a stage-1 file (read back by ReadAeFile): the autoencoders'
// tensors and what a stage-2 run takes from `config` — decoder and schedule
// config, each point-cloud modality's latent size and normalization.
absl::Status WriteAeFile(const std::string& path, const TensorMap& tensors,
                         const ModelConfig& config, const nlohmann::json& env,
                         const nlohmann::json& provenance) {
  nlohmann::json mods = nlohmann::json::array();
  for (const auto& mc : config.modalities) {
    if (mc.kind != ModalityKind::kPointCloud) continue;
    mods.push_back({{"name", mc.name},
                    {"feature_dim", mc.feature_dim},
                    {"num_points", mc.num_points},
                    {"cloud_center", mc.cloud_center},
                    {"cloud_scale", mc.cloud_scale}});
  }
  const nlohmann::json cfg = {
      {"pcd",
       {{"decoder_hidden_dim", config.pcd.decoder_hidden_dim},
        {"decoder_time_dim", config.pcd.decoder_time_dim}}},
      {"schedule",
       {{"type", config.schedule.type},
        {"num_train_steps", config.schedule.num_train_steps},
        {"max_beta", config.schedule.max_beta}}},
      {"modalities", mods},
      {"env", env},
      {"provenance", provenance}};
  MDF_ASSIGN_OR_RETURN(
      const std::string bytes,
      SerializeSafetensors(tensors, {{"format", kAeFormat},
                                     {"format_version", kAeFormatVersion},
                                     {"config", cfg.dump()}}));
  return WriteFileBytes(path, bytes);
}

absl::StatusOr<TrainReport> TrainAutoencoderImpl(const AeOptions& o) {
  if (o.modalities.empty()) {
    return absl::InvalidArgumentError("ae: no point-cloud modality given");
  }
  MDF_ASSIGN_OR_RETURN(DatasetEpisodes data, ReadDatasetShards(o.data_path));
  std::vector<Episode> train = std::move(data.train);
  std::vector<Episode> valid = std::move(data.valid);
  if (train.empty()) {
    return absl::FailedPreconditionError(
        absl::StrCat(o.data_path, ": no training episodes"));
  }
  torch::manual_seed(o.optim.seed);
  // Clouds per modality, [F, N, 3] raw metres; F capped at max_frames by
  // striding through the frames.
  auto gather = [&](const std::vector<Episode>& eps, const std::string& name,
                    int cap) -> absl::StatusOr<torch::Tensor> {
    std::vector<torch::Tensor> frames;
    for (const Episode& e : eps) {
      MDF_ASSIGN_OR_RETURN(const FloatArray* a, ObsArray(e, name));
      if (a->shape.size() != 3 || a->shape[2] != 3) {
        return absl::InvalidArgumentError(
            absl::StrCat(e.name, "/obs/", name, " is not [L, N, 3]: shape [",
                         absl::StrJoin(a->shape, ","), "]"));
      }
      frames.push_back(ToTensor(a->data, a->shape));
    }
    if (frames.empty()) return torch::Tensor();
    torch::Tensor all = torch::cat(frames, 0);
    if (all.size(0) > cap) {
      all = all.index_select(
          0, torch::linspace(0, all.size(0) - 1, cap).to(torch::kInt64));
    }
    return all;
  };
  ModelConfig config;
  config.schedule.num_train_steps = o.num_train_steps;
  config.pcd = o.pcd;
  std::vector<torch::Tensor> train_clouds, valid_clouds;
  for (const auto& name : o.modalities) {
    MDF_ASSIGN_OR_RETURN(torch::Tensor tc, gather(train, name, o.max_frames));
    MDF_ASSIGN_OR_RETURN(torch::Tensor vc, gather(valid, name, 256));
    ModalityConfig mc;
    mc.name = name;
    mc.kind = ModalityKind::kPointCloud;
    mc.raw_dim = 3;
    mc.feature_dim = o.latent_dim;
    mc.num_points = static_cast<int>(tc.size(1));
    mc.mean.assign(o.latent_dim, 0.0f);
    mc.std.assign(o.latent_dim, 1.0f);
    std::tie(mc.cloud_center, mc.cloud_scale) = CloudNormalization(tc);
    train_clouds.push_back(NormalizeCloud(tc, mc));
    valid_clouds.push_back(vc.defined() ? NormalizeCloud(vc, mc) : vc);
    config.modalities.push_back(mc);
  }
  MDF_ASSIGN_OR_RETURN(const NoiseSchedule schedule,
                       NoiseSchedule::SquaredCosine(o.num_train_steps,
                                                    config.schedule.max_beta));
  const torch::Tensor alpha_bar = AlphaBarTensor(schedule).to(torch::kFloat32);
  const int K = o.num_train_steps;

  MdfNet net(config, /*with_transformer=*/false);
  MdfNet ema(config, /*with_transformer=*/false);
  CopyParams(TrainableParams(*net), TrainableParams(*ema));

  // Diffusion-AE loss of `clouds` [B, N, 3] for autoencoder `ae`.
  auto ae_loss = [&](CloudAutoencoder& ae, const torch::Tensor& clouds,
                     const torch::Tensor& levels, const torch::Tensor& idx,
                     const torch::Tensor& eps) {
    const torch::Tensor z = ae->encoder(clouds);           // [B, L]
    const torch::Tensor x0 = clouds.index_select(1, idx);  // [B, P, 3]
    const torch::Tensor ab = alpha_bar.index_select(0, levels).view({-1, 1, 1});
    const torch::Tensor xk = ab.sqrt() * x0 + (1 - ab).sqrt() * eps;
    return torch::mse_loss(ae->decoder(xk, z, levels), eps);
  };
  const int P = o.decoder_points;
  LoopHooks hooks;
  // Every modality has a cloud per kept frame: the items are the frames.
  hooks.num_items = train_clouds[0].size(0);
  hooks.train_loss = [&](const torch::Tensor& items) {
    torch::Tensor total = torch::zeros({});
    for (size_t m = 0; m < config.modalities.size(); ++m) {
      const torch::Tensor& all = train_clouds[m];
      const int64_t N = all.size(1);
      torch::Tensor pick =
          torch::randint(items.defined() ? items.size(0) : all.size(0),
                         {o.optim.batch_size}, torch::kInt64);
      if (items.defined()) pick = items.index_select(0, pick);
      const torch::Tensor idx = torch::randperm(N, torch::kInt64)
                                    .narrow(0, 0, std::min<int64_t>(P, N));
      const torch::Tensor levels =
          torch::randint(K, {o.optim.batch_size}, torch::kInt64);
      const torch::Tensor eps =
          torch::randn({o.optim.batch_size, idx.size(0), 3});
      CloudAutoencoder ae = net->cloud(config.modalities[m].name);
      total = total + ae_loss(ae, all.index_select(0, pick), levels, idx, eps);
    }
    // A mean over a batch of batch_size clouds: one term per batch (every
    // rank's batch has the same size).
    return BatchLoss{total, torch::ones({})};
  };
  // Fixed validation draws (RunLoop reseeds the global generator after).
  std::vector<std::tuple<torch::Tensor, torch::Tensor, torch::Tensor>> vfixed;
  {
    torch::manual_seed(o.optim.seed + 1);
    for (const auto& vc : valid_clouds) {
      if (!vc.defined()) {
        vfixed.emplace_back();
        continue;
      }
      const int64_t n = vc.size(0), N = vc.size(1);
      const torch::Tensor idx = torch::randperm(N, torch::kInt64)
                                    .narrow(0, 0, std::min<int64_t>(P, N));
      vfixed.emplace_back(torch::randint(K, {n}, torch::kInt64), idx,
                          torch::randn({n, idx.size(0), 3}));
    }
  }
  hooks.valid_loss = [&]() -> double {
    torch::NoGradGuard no_grad;
    double total = 0.0;
    for (size_t m = 0; m < config.modalities.size(); ++m) {
      if (!valid_clouds[m].defined()) {
        return std::numeric_limits<double>::quiet_NaN();
      }
      const auto& [levels, idx, eps] = vfixed[m];
      CloudAutoencoder ae = ema->cloud(config.modalities[m].name);
      total += ae_loss(ae, valid_clouds[m], levels, idx, eps).item<double>();
    }
    return total;
  };
  MDF_ASSIGN_OR_RETURN(
      TrainReport report,
      RunLoop("ae", o.optim, TrainableParams(*net), TrainableParams(*ema),
              CheckpointPath(o.out_path), hooks));
  report.num_train_windows = train_clouds[0].size(0);
  if (o.optim.dist.rank != 0) {
    spdlog::info("ae: rank {} done; rank 0 writes {}", o.optim.dist.rank,
                 o.out_path);
    return report;
  }

  const nlohmann::json provenance = {
      {"stage", "ae"},
      {"data", o.data_path},
      {"train_episodes", train.size()},
      {"valid_episodes", valid.size()},
      {"train_clouds", report.num_train_windows},
      {"seed", o.optim.seed},
      {"steps", report.steps},
      {"batch_size", o.optim.batch_size},
      {"ranks", DataParallelRanks(o.optim)},
      {"lr", o.optim.lr},
      {"decoder_points", P},
      {"train_loss", report.train_loss},
      {"valid_loss", std::isfinite(report.valid_loss)
                         ? nlohmann::json(report.valid_loss)
                         : nlohmann::json(nullptr)}};
  MDF_RETURN_IF_ERROR(WriteAeFile(o.out_path, ModuleTensors(*ema), config,
                                  ParseOrString(data.env_json), provenance));
  spdlog::info("ae: wrote {} ({} steps, train loss {:.4f}, valid {:.4f})",
               o.out_path, report.steps, report.train_loss, report.valid_loss);
  return report;
}

// ----------------------------------------------------------- stage 2: MDF

struct AeFile {
  nlohmann::json config;
  TensorMap tensors;
};

absl::StatusOr<AeFile> ReadAeFile(const std::string& path) {
  MDF_ASSIGN_OR_RETURN(const std::string bytes, ReadFileBytes(path));
  MDF_ASSIGN_OR_RETURN(SafetensorsContents c, ParseSafetensors(bytes));
  if (c.metadata["format"] != kAeFormat) {
    return absl::InvalidArgumentError(
        absl::StrCat(path, " is not a stage-1 autoencoder file (format '",
                     c.metadata["format"], "', expected '", kAeFormat,
                     "'); make one with `mdf_train ae`"));
  }
  if (c.metadata["format_version"] != kAeFormatVersion) {
    return absl::InvalidArgumentError(
        absl::StrCat(path, ": unsupported autoencoder format_version '",
                     c.metadata["format_version"], "'"));
  }
  AeFile f;
  f.config = nlohmann::json::parse(c.metadata["config"], nullptr, false);
  if (f.config.is_discarded()) {
    return absl::DataLossError(absl::StrCat(path, ": bad config JSON"));
  }
  f.tensors = std::move(c.tensors);
  return f;
}

// All frames of one episode as model features (raw, unnormalized).
struct EpisodeFeatures {
  torch::Tensor raw;    // [L, D]
  torch::Tensor avail;  // [L, M] bool
};

// Builds the raw feature table of an episode: obs[t] and actions[t-1]
// (token 0's action unavailable), latents for point clouds.
absl::StatusOr<EpisodeFeatures> Featurize(const Episode& e,
                                          const ModelConfig& config,
                                          MdfNet& net) {
  const int64_t L = e.num_samples;
  const int M = config.num_modalities();
  std::vector<torch::Tensor> cols;
  torch::Tensor avail = torch::ones({L, M}, torch::kBool);
  for (int m = 0; m < M; ++m) {
    const ModalityConfig& mc = config.modalities[m];
    if (mc.kind == ModalityKind::kPointCloud) {
      MDF_ASSIGN_OR_RETURN(const FloatArray* a, ObsArray(e, mc.name));
      const torch::Tensor clouds =
          NormalizeCloud(ToTensor(a->data, a->shape), mc);
      torch::NoGradGuard no_grad;
      std::vector<torch::Tensor> z;
      for (int64_t s = 0; s < L; s += 64) {
        z.push_back(net->cloud(mc.name)->encoder(
            clouds.narrow(0, s, std::min<int64_t>(64, L - s))));
      }
      cols.push_back(torch::cat(z, 0));
    } else if (mc.name == "action") {
      if (e.actions.row_size() != mc.raw_dim) {
        return absl::InvalidArgumentError(
            absl::StrCat(e.name, "/actions has ", e.actions.row_size(),
                         " dims, expected ", mc.raw_dim));
      }
      // Token t holds actions[t-1] (ARCHITECTURE.md); token 0 has none.
      const torch::Tensor a = ToTensor(e.actions.data, {L, mc.raw_dim});
      cols.push_back(torch::cat(
          {torch::zeros({1, mc.raw_dim}), a.narrow(0, 0, L - 1)}, 0));
      avail.index_put_({0, m}, false);
    } else if (mc.name == "reward") {
      // rewards[i] is of the state reached by actions[i], i.e. of frame i+1:
      // token t takes rewards[t-1] (ARCHITECTURE.md); token 0 has none.
      const torch::Tensor r = ToTensor(e.rewards, {L, 1});
      cols.push_back(
          torch::cat({torch::zeros({1, 1}), r.narrow(0, 0, L - 1)}, 0));
      avail.index_put_({0, m}, false);
    } else {
      MDF_ASSIGN_OR_RETURN(const FloatArray* a, ObsArray(e, mc.name));
      if (a->row_size() != mc.raw_dim) {
        return absl::InvalidArgumentError(
            absl::StrCat(e.name, "/obs/", mc.name, " has ", a->row_size(),
                         " dims, expected ", mc.raw_dim));
      }
      cols.push_back(ToTensor(a->data, {L, mc.raw_dim}));
    }
  }
  return EpisodeFeatures{torch::cat(cols, 1), avail};
}

// A contiguous table of episodes' normalized features with window starts.
struct WindowTable {
  torch::Tensor feats;   // [F, D] normalized
  torch::Tensor avail;   // [F, M] bool
  torch::Tensor starts;  // [W] int64 first frame of each t_max window
};

WindowTable BuildWindows(const std::vector<EpisodeFeatures>& eps,
                         const torch::Tensor& mean, const torch::Tensor& std,
                         int t_max) {
  WindowTable w;
  std::vector<torch::Tensor> f, a;
  std::vector<int64_t> starts;
  int64_t offset = 0;
  for (const auto& e : eps) {
    const int64_t L = e.raw.size(0);
    torch::Tensor n = (e.raw - mean) / std;
    // Unavailable cells hold 0 (their input is replaced by noise anyway).
    f.push_back(n);
    a.push_back(e.avail);
    for (int64_t s = 0; s + t_max <= L; ++s) starts.push_back(offset + s);
    offset += L;
  }
  w.feats = torch::cat(f, 0);
  w.avail = torch::cat(a, 0);
  w.starts = torch::tensor(starts, torch::kInt64);
  return w;
}

// A fine-tuning run must train the init model's network: same modalities
// in the same order and the same transformer sizes.
absl::Status CheckInitModel(const ModelFile& init, const MdfOptions& o) {
  std::vector<std::string> names;
  for (const auto& mc : init.config.modalities) names.push_back(mc.name);
  if (names != o.modalities) {
    return absl::InvalidArgumentError(
        absl::StrCat("--init_from ", o.init_path, " has modalities ",
                     absl::StrJoin(names, ","), ", this run asks for ",
                     absl::StrJoin(o.modalities, ",")));
  }
  const TransformerConfig& a = init.config.transformer;
  const TransformerConfig& b = o.transformer;
  const std::pair<const char*, std::pair<int, int>> sizes[] = {
      {"d_model", {a.d_model, b.d_model}},
      {"num_layers", {a.num_layers, b.num_layers}},
      {"num_heads", {a.num_heads, b.num_heads}},
      {"d_ff", {a.d_ff, b.d_ff}},
      {"t_max", {a.t_max, b.t_max}},
      {"noise_embed_dim", {a.noise_embed_dim, b.noise_embed_dim}},
      {"noise_hidden_dim", {a.noise_hidden_dim, b.noise_hidden_dim}}};
  for (const auto& [flag, v] : sizes) {
    if (v.first != v.second) {
      return absl::InvalidArgumentError(
          absl::StrCat("--init_from ", o.init_path, " has ", flag, " ", v.first,
                       ", this run asks for --", flag, " ", v.second));
    }
  }
  if (!o.ae_path.empty()) {
    return absl::InvalidArgumentError(
        "--init_from brings its own autoencoders; drop --ae");
  }
  for (const std::string& name : o.restat_modalities) {
    if (!absl::c_linear_search(names, name)) {
      return absl::InvalidArgumentError(
          absl::StrCat("--restat_modalities: '", name,
                       "' is not a modality of ", o.init_path));
    }
  }
  return absl::OkStatus();
}

// Marks the modalities the dataset's env config lists under
// "privileged_modalities" (ground truth a deployed robot does not measure;
// sim_client/cell.cc writes it). Files fine-tuned from keep the marks they
// had. INVALID_ARGUMENT for a malformed list; names the model lacks are
// skipped (a model may leave a recorded modality out).
absl::Status MarkPrivileged(const nlohmann::json& env,
                            std::vector<ModalityConfig>& modalities) {
  if (!env.is_object() || !env.contains("privileged_modalities")) {
    return absl::OkStatus();
  }
  std::vector<std::string> names;
  MDF_RETURN_IF_ERROR(
      JsonField(env, "dataset env.", "privileged_modalities", &names));
  for (ModalityConfig& mc : modalities) {
    if (absl::c_linear_search(names, mc.name)) mc.privileged = true;
  }
  return absl::OkStatus();
}

absl::StatusOr<TrainReport> TrainMdfImpl(const MdfOptions& o) {
  MDF_ASSIGN_OR_RETURN(DatasetEpisodes data, ReadDatasetShards(o.data_path));
  std::vector<Episode> train = std::move(data.train);
  std::vector<Episode> valid = std::move(data.valid);
  if (train.empty()) {
    return absl::FailedPreconditionError(
        absl::StrCat(o.data_path, ": no training episodes"));
  }
  torch::manual_seed(o.optim.seed);

  // The model config: modality table (stats filled below), sizes, schedule.
  ModelConfig config;
  config.transformer = o.transformer;
  config.default_sampling_steps = o.default_sampling_steps;
  config.default_eta = o.default_eta;
  config.policy_conditions_on_past_actions = !o.discard_past_actions;
  config.env = ParseOrString(data.env_json);
  if (config.env.is_object() && config.env.contains("control_rate_hz") &&
      config.env["control_rate_hz"].is_number()) {
    config.control_rate_hz = config.env["control_rate_hz"].get<double>();
  }
  AeFile ae;
  bool have_ae = false;
  // Fine-tuning: the modality table (with its normalization), decoder and
  // schedule come from the model file, so its weights see the inputs they
  // were trained on; the autoencoders come from it too (no --ae).
  std::optional<ModelFile> init;
  if (o.init_path.empty() && !o.restat_modalities.empty()) {
    return absl::InvalidArgumentError(
        "--restat_modalities needs --init_from (a run from scratch computes "
        "every modality's normalization anyway)");
  }
  if (!o.init_path.empty()) {
    MDF_ASSIGN_OR_RETURN(init, ReadModelFile(o.init_path));
    MDF_RETURN_IF_ERROR(CheckInitModel(*init, o));
    config.modalities = init->config.modalities;
    for (auto& mc : config.modalities) mc.anomaly_nominal.reset();
    config.pcd = init->config.pcd;
    config.schedule = init->config.schedule;
  } else {
    // From the data and the stage-1 file (stats filled below).
    for (const auto& name : o.modalities) {
      ModalityConfig mc;
      mc.name = name;
      const bool is_cloud = absl::StartsWith(name, "pcd");
      if (is_cloud) {
        if (!have_ae) {
          if (o.ae_path.empty()) {
            return absl::InvalidArgumentError(absl::StrCat(
                "modality '", name,
                "' is a point cloud: pass --ae with the stage-1 file"));
          }
          MDF_ASSIGN_OR_RETURN(ae, ReadAeFile(o.ae_path));
          have_ae = true;
          config.pcd.decoder_hidden_dim =
              ae.config["pcd"]["decoder_hidden_dim"];
          config.pcd.decoder_time_dim = ae.config["pcd"]["decoder_time_dim"];
          config.schedule.num_train_steps =
              ae.config["schedule"]["num_train_steps"];
        }
        const nlohmann::json* found = nullptr;
        for (const auto& m : ae.config["modalities"]) {
          if (m["name"] == name) found = &m;
        }
        if (found == nullptr) {
          return absl::InvalidArgumentError(
              absl::StrCat(o.ae_path, " has no autoencoder for '", name, "'"));
        }
        mc.kind = ModalityKind::kPointCloud;
        mc.raw_dim = 3;
        mc.feature_dim = (*found)["feature_dim"];
        mc.num_points = (*found)["num_points"];
        mc.cloud_center = (*found)["cloud_center"];
        mc.cloud_scale = (*found)["cloud_scale"];
        if (name == kCameraModality) {
          MDF_ASSIGN_OR_RETURN(mc.preprocessing,
                               CameraPreprocessing(config.env, mc.num_points));
        }
      } else {
        mc.kind = ModalityKind::kVector;
        if (name == "action") {
          mc.raw_dim = static_cast<int>(train[0].actions.row_size());
        } else if (name == "reward") {
          mc.raw_dim = 1;
        } else {
          MDF_ASSIGN_OR_RETURN(const FloatArray* a, ObsArray(train[0], name));
          mc.raw_dim = static_cast<int>(a->row_size());
        }
        mc.feature_dim = mc.raw_dim;
      }
      mc.mean.assign(mc.feature_dim, 0.0f);
      mc.std.assign(mc.feature_dim, 1.0f);
      config.modalities.push_back(mc);
    }
  }
  MDF_RETURN_IF_ERROR(MarkPrivileged(config.env, config.modalities));
  MDF_RETURN_IF_ERROR(config.Validate());
  // Checked before the (minutes-long) featurization of the data.
  MDF_ASSIGN_OR_RETURN(
      const std::vector<int> dropout_indices,
      PolicyModalityIndices(config, o.policy_dropout_modalities,
                            "--policy_dropout_modalities"));
  MDF_ASSIGN_OR_RETURN(const std::vector<int> noise_indices,
                       PolicyModalityIndices(config, o.policy_noise_modalities,
                                             "--policy_noise_modalities"));
  if (o.policy_noise_max_level < 0 ||
      o.policy_noise_max_level >= config.schedule.num_train_steps) {
    return absl::InvalidArgumentError(
        absl::StrCat("--policy_noise_max_level: must be in [0, ",
                     config.schedule.num_train_steps - 1, "], got ",
                     o.policy_noise_max_level));
  }
  const int M = config.num_modalities(), D = config.feature_dim();
  WarnIfTokensWiderThanModel(config, "");
  const int K = config.schedule.num_train_steps;
  const int T = config.transformer.t_max;
  MDF_ASSIGN_OR_RETURN(
      const NoiseSchedule schedule,
      NoiseSchedule::SquaredCosine(K, config.schedule.max_beta));
  const torch::Tensor alpha_bar = AlphaBarTensor(schedule).to(torch::kFloat32);

  MdfNet net(config), ema(config);
  if (init) {
    MDF_RETURN_IF_ERROR(LoadModuleTensors(init->tensors, *net));
    MDF_RETURN_IF_ERROR(LoadModuleTensors(init->tensors, *ema));
  } else if (have_ae) {
    MDF_RETURN_IF_ERROR(LoadModuleTensors(ae.tensors, *net, {"mdf."}));
    MDF_RETURN_IF_ERROR(LoadModuleTensors(ae.tensors, *ema, {"mdf."}));
  }

  // Latents once, then train-split statistics.
  std::vector<EpisodeFeatures> train_f, valid_f;
  for (const auto* split : {&train, &valid}) {
    for (const Episode& e : *split) {
      if (e.num_samples < T) {
        spdlog::warn("mdf: skipping {} ({} frames < t_max {})", e.name,
                     e.num_samples, T);
        continue;
      }
      MDF_ASSIGN_OR_RETURN(EpisodeFeatures f, Featurize(e, config, net));
      (split == &train ? train_f : valid_f).push_back(std::move(f));
    }
  }
  if (train_f.empty()) {
    return absl::FailedPreconditionError("mdf: no training episode >= t_max");
  }
  if (!init || !o.restat_modalities.empty()) {
    std::vector<torch::Tensor> raw, av;
    for (const auto& f : train_f) {
      raw.push_back(f.raw);
      av.push_back(f.avail);
    }
    const torch::Tensor all = torch::cat(raw, 0), avail = torch::cat(av, 0);
    for (int m = 0; m < M; ++m) {
      if (init && !absl::c_linear_search(o.restat_modalities,
                                         config.modalities[m].name)) {
        continue;
      }
      const torch::Tensor rows = avail.select(1, m).nonzero().squeeze(1);
      SetStats(
          all.index_select(0, rows).narrow(1, config.feature_offset(m),
                                           config.modalities[m].feature_dim),
          &config.modalities[m]);
    }
  }
  std::vector<float> mean_v, std_v;
  for (const auto& mc : config.modalities) {
    mean_v.insert(mean_v.end(), mc.mean.begin(), mc.mean.end());
    std_v.insert(std_v.end(), mc.std.begin(), mc.std.end());
  }
  const torch::Tensor mean = ToTensor(mean_v, {D}), stdv = ToTensor(std_v, {D});
  const WindowTable tw = BuildWindows(train_f, mean, stdv, T);
  const WindowTable vw =
      valid_f.empty() ? WindowTable{} : BuildWindows(valid_f, mean, stdv, T);
  // dim → modality, for the per-cell reductions.
  std::vector<int64_t> dim_mod;
  for (int m = 0; m < M; ++m) {
    dim_mod.insert(dim_mod.end(), config.modalities[m].feature_dim, m);
  }
  const torch::Tensor dim_to_mod = torch::tensor(dim_mod, torch::kInt64);
  std::vector<float> inv_dims;
  for (const auto& mc : config.modalities)
    inv_dims.push_back(1.0f / mc.feature_dim);
  const torch::Tensor cell_norm = ToTensor(inv_dims, {M});
  const int action_index = config.ModalityIndex("action").ok()
                               ? *config.ModalityIndex("action")
                               : -1;
  const torch::Tensor steps_t = torch::arange(T, torch::kInt64);

  // Loss of a batch of windows (starts [B], lengths [B]) under `model`.
  auto batch_loss = [&](MdfTransformer& model, const WindowTable& w,
                        const torch::Tensor& starts,
                        const torch::Tensor& lengths, const LevelDraw& draw,
                        const torch::Tensor& eps) {
    const int64_t B = starts.size(0);
    const torch::Tensor rows = (starts.unsqueeze(1) + steps_t).view({-1});
    const torch::Tensor x0 = w.feats.index_select(0, rows).view({B, T, D});
    const torch::Tensor avail = w.avail.index_select(0, rows).view({B, T, M});
    const torch::Tensor levels =
        torch::where(avail, draw.levels, torch::full_like(draw.levels, K - 1));
    const torch::Tensor ab =
        alpha_bar.index_select(0, levels.view({-1})).view({B, T, M});
    const torch::Tensor ab_dim = ab.index_select(2, dim_to_mod);  // [B,T,D]
    const torch::Tensor avail_dim = avail.index_select(2, dim_to_mod);
    const torch::Tensor clean =
        torch::where(avail_dim, x0, torch::zeros_like(x0));
    const torch::Tensor xk = ab_dim.sqrt() * clean + (1 - ab_dim).sqrt() * eps;
    const torch::Tensor eps_hat = model(xk, levels, lengths);
    const torch::Tensor se = (eps_hat - eps).square();  // [B, T, D]
    const torch::Tensor cell =
        torch::zeros({B, T, M}).index_add_(2, dim_to_mod, se) * cell_norm;
    const torch::Tensor mask = (draw.loss & avail).to(torch::kFloat32);
    return BatchLoss{(cell * mask).sum(), mask.sum()};
  };

  SamplerSpec sampler;
  sampler.kind = o.level_sampler;
  sampler.policy_window_fraction = o.policy_window_fraction;
  sampler.policy_max_history = o.policy_max_history;
  sampler.discard_past_actions = o.discard_past_actions;
  sampler.sweep_window_fraction = o.sweep_window_fraction;
  sampler.binary_max_history = o.binary_max_history;
  sampler.policy_dropout_fraction = o.policy_dropout_fraction;
  sampler.policy_dropout_indices = dropout_indices;
  sampler.policy_noise_fraction = o.policy_noise_fraction;
  sampler.policy_noise_indices = noise_indices;
  sampler.policy_noise_max_level = o.policy_noise_max_level;
  sampler.action_index = action_index;
  if (auto m = config.ModalityIndex("pcd_full"); m.ok()) {
    sampler.pcd_full_index = *m;
  }
  for (int m = 0; m < M; ++m) {
    if (config.modalities[m].privileged)
      sampler.privileged_indices.push_back(m);
  }
  LoopHooks hooks;
  const int64_t B = o.optim.batch_size;
  hooks.num_items = tw.starts.size(0);
  hooks.train_loss = [&](const torch::Tensor& items) {
    torch::Tensor pick =
        torch::randint(items.defined() ? items.size(0) : tw.starts.size(0), {B},
                       torch::kInt64);
    if (items.defined()) pick = items.index_select(0, pick);
    const torch::Tensor starts = tw.starts.index_select(0, pick);
    torch::Tensor lengths = torch::full({B}, T, torch::kInt64);
    if (o.short_window_fraction > 0 && T > 2) {
      const torch::Tensor short_len = torch::randint(2, T, {B}, torch::kInt64);
      lengths = torch::where(torch::rand({B}) < o.short_window_fraction,
                             short_len, lengths);
    }
    const LevelDraw draw = DrawLevels(sampler, B, T, M, K, lengths);
    return batch_loss(net->mdf, tw, starts, lengths, draw,
                      torch::randn({B, T, D}));
  };
  // Fixed validation windows, levels and noise (RunLoop reseeds after).
  torch::Tensor v_starts, v_lengths, v_eps;
  LevelDraw v_draw;
  if (vw.starts.defined() && vw.starts.size(0) > 0) {
    torch::manual_seed(o.optim.seed + 1);
    const int64_t nv = std::min<int64_t>(256, vw.starts.size(0));
    v_starts = vw.starts.index_select(
        0, torch::linspace(0, vw.starts.size(0) - 1, nv).to(torch::kInt64));
    v_lengths = torch::full({nv}, T, torch::kInt64);
    v_draw = DrawLevels(sampler, nv, T, M, K, v_lengths);
    v_eps = torch::randn({nv, T, D});
  }
  hooks.valid_loss = [&]() -> double {
    if (!v_starts.defined()) return std::numeric_limits<double>::quiet_NaN();
    torch::NoGradGuard no_grad;
    const BatchLoss b =
        batch_loss(ema->mdf, vw, v_starts, v_lengths, v_draw, v_eps);
    return (b.sum / b.count.clamp_min(1.0)).item<double>();
  };
  spdlog::info(
      "mdf: {} train windows ({} episodes), {} valid windows; D={} M={} "
      "d_model={} layers={}",
      tw.starts.size(0), train_f.size(),
      vw.starts.defined() ? vw.starts.size(0) : 0, D, M,
      config.transformer.d_model, config.transformer.num_layers);
  MDF_ASSIGN_OR_RETURN(
      TrainReport report,
      RunLoop("mdf", o.optim, TrainableParams(*net->mdf),
              TrainableParams(*ema->mdf), CheckpointPath(o.out_path), hooks));
  report.num_train_windows = tw.starts.size(0);
  if (o.optim.dist.rank != 0) {
    spdlog::info("mdf: rank {} done; rank 0 writes {}", o.optim.dist.rank,
                 o.out_path);
    return report;
  }

  // Where the demonstrations came from: their seeds and the cell's config.
  int64_t seed_min = std::numeric_limits<int64_t>::max(), seed_max = -1;
  for (const auto* split : {&train, &valid}) {
    for (const Episode& e : *split) {
      seed_min = std::min(seed_min, e.seed);
      seed_max = std::max(seed_max, e.seed);
    }
  }
  nlohmann::json env = nlohmann::json::parse(data.env_json, nullptr,
                                             /*allow_exceptions=*/false);
  config.provenance = {
      {"stage", "mdf"},
      {"data_demos", train.size() + valid.size()},
      {"data_seeds", {{"min", seed_min}, {"max", seed_max}}},
      {"data_env", env.is_discarded() ? nlohmann::json(nullptr) : env},
      {"trainer", "mdf_train (libtorch " TORCH_VERSION ")"},
      {"data", o.data_path},
      {"train_episodes", train_f.size()},
      {"valid_episodes", valid_f.size()},
      {"train_windows", report.num_train_windows},
      {"seed", o.optim.seed},
      {"steps", report.steps},
      {"batch_size", o.optim.batch_size},
      {"ranks", DataParallelRanks(o.optim)},
      {"lr", o.optim.lr},
      {"warmup_steps", o.optim.warmup_steps},
      {"weight_decay", o.optim.weight_decay},
      {"ema_decay", o.optim.ema_decay},
      {"level_sampler", o.level_sampler == LevelSamplerKind::kIidUniform
                            ? "iid_uniform"
                            : "binary_mask"},
      {"short_window_fraction", o.short_window_fraction},
      {"policy_window_fraction", o.policy_window_fraction},
      {"policy_max_history", o.policy_max_history},
      {"discard_past_actions", o.discard_past_actions},
      {"sweep_window_fraction", o.sweep_window_fraction},
      {"binary_max_history", o.binary_max_history},
      {"policy_dropout_modalities", o.policy_dropout_modalities},
      {"policy_dropout_fraction", o.policy_dropout_fraction},
      {"policy_noise_modalities", o.policy_noise_modalities},
      {"policy_noise_fraction", o.policy_noise_fraction},
      {"policy_noise_max_level", o.policy_noise_max_level},
      {"weights", "ema"},
      {"train_loss", report.train_loss},
      {"valid_loss", std::isfinite(report.valid_loss)
                         ? nlohmann::json(report.valid_loss)
                         : nlohmann::json(nullptr)},
      {"ae", o.ae_path},
      {"ae_provenance",
       have_ae ? ae.config.value("provenance", nlohmann::json::object())
       : init  ? init->config.provenance.value("ae_provenance",
                                               nlohmann::json(nullptr))
               : nlohmann::json(nullptr)}};
  if (init) {
    // "steps" above counts this run's; the init model's own record follows.
    config.provenance["init_from"] = {{"path", o.init_path},
                                      {"sha256", init->sha256},
                                      {"provenance", init->config.provenance}};
    if (!o.restat_modalities.empty()) {
      config.provenance["init_from"]["restat_modalities"] = o.restat_modalities;
    }
  }
  const TensorMap tensors = ModuleTensors(*ema);
  MDF_RETURN_IF_ERROR(WriteModelFile(o.out_path, config, tensors));

  // Nominal anomaly-score statistics with the Eigen engine, on valid
  // windows that have every cell (start >= 1: token 0's action exists).
  if (o.nominal_windows > 0 && vw.starts.defined() && vw.starts.size(0) > 0) {
    MDF_ASSIGN_OR_RETURN(auto model, Model::Load(o.out_path));
    std::vector<std::vector<double>> per_mod(M);
    ForwardWorkspace ws;
    const int64_t nw = vw.starts.size(0);
    for (int i = 0; i < o.nominal_windows; ++i) {
      const int64_t s = vw.starts[(i * 7919) % nw].item<int64_t>();
      const torch::Tensor av = vw.avail.narrow(0, s, T);
      if (!av.all().item<bool>()) continue;
      AnomalySpec spec;
      spec.num_timesteps = T;
      spec.values = ToVector(vw.feats.narrow(0, s, T));
      spec.seed = o.optim.seed + i;
      MDF_ASSIGN_OR_RETURN(auto job, AnomalyJob::Create(*model, spec));
      MDF_RETURN_IF_ERROR(RunJob(*model, *job, &ws));
      for (int c = 0; c < T * M; ++c) {
        per_mod[c % M].push_back(job->result().scores[c]);
      }
    }
    bool any = false;
    for (int m = 0; m < M; ++m) {
      if (per_mod[m].size() < 2) continue;
      const double mu =
          std::accumulate(per_mod[m].begin(), per_mod[m].end(), 0.0) /
          per_mod[m].size();
      double var = 0;
      for (double v : per_mod[m]) var += (v - mu) * (v - mu);
      const double sd = std::sqrt(var / per_mod[m].size());
      config.modalities[m].anomaly_nominal =
          NominalScore{mu, std::max(sd, 1e-9)};
      any = true;
    }
    if (any) MDF_RETURN_IF_ERROR(WriteModelFile(o.out_path, config, tensors));
  }
  spdlog::info("mdf: wrote {} ({} steps, train loss {:.4f}, valid {:.4f})",
               o.out_path, report.steps, report.train_loss, report.valid_loss);
  // Again at the end: the warning at the start scrolls away under a long
  // progress log (session 9 lost a 30-minute run to it).
  WarnIfTokensWiderThanModel(config, o.out_path);
  return report;
}

}  // namespace

void SetTorchThreads(int threads) {
  // OpenBLAS reads the variable when it loads, so also set it directly when
  // the library is linked in (weak symbol: absent otherwise).
  setenv("OPENBLAS_NUM_THREADS", "1", /*overwrite=*/1);
  if (openblas_set_num_threads != nullptr) openblas_set_num_threads(1);
  torch::set_num_threads(std::max(1, threads));
}

absl::Status ExtractAutoencoder(const std::string& model_path,
                                const std::string& out_path) {
  MDF_ASSIGN_OR_RETURN(const std::string bytes, ReadFileBytes(model_path));
  MDF_ASSIGN_OR_RETURN(SafetensorsContents c, ParseSafetensors(bytes));
  if (c.metadata["format"] != kModelFormat) {
    return absl::InvalidArgumentError(absl::StrCat(
        model_path, " is not an MDF model file (format '", c.metadata["format"],
        "', expected '", kModelFormat, "')"));
  }
  const nlohmann::json json =
      nlohmann::json::parse(c.metadata["config"], nullptr, false);
  if (json.is_discarded()) {
    return absl::DataLossError(absl::StrCat(model_path, ": bad config JSON"));
  }
  MDF_ASSIGN_OR_RETURN(const ModelConfig config, ModelConfig::FromJson(json));
  if (std::none_of(config.modalities.begin(), config.modalities.end(),
                   [](const ModalityConfig& m) {
                     return m.kind == ModalityKind::kPointCloud;
                   })) {
    return absl::FailedPreconditionError(absl::StrCat(
        model_path, " has no point-cloud modality: nothing to extract"));
  }
  TensorMap tensors;
  for (auto& [name, t] : c.tensors) {
    if (absl::StartsWith(name, "pcd.")) tensors.emplace(name, std::move(t));
  }
  nlohmann::json provenance =
      config.provenance.value("ae_provenance", nlohmann::json::object());
  provenance["extracted_from"] = model_path;
  return WriteAeFile(out_path, tensors, config, config.env, provenance);
}

std::string FormatTrainSummary(const TrainReport& r) {
  std::string s = absl::StrFormat("%.2f steps/s over %.0f s",
                                  r.steps_per_second, r.seconds);
  if (r.world_size > 1) {
    const double step_s = r.steps_per_second > 0 ? 1.0 / r.steps_per_second : 0;
    const double ring = 2.0 * (r.world_size - 1) / r.world_size;
    absl::StrAppendFormat(
        &s,
        "; rank %d of %d: all-reduce %.2f ms/step (%.0f %% of a step), "
        "%.3f MB/step payload (ring: %.3f MB sent and received)",
        r.rank, r.world_size, 1e3 * r.allreduce_seconds_per_step,
        step_s > 0 ? 100.0 * r.allreduce_seconds_per_step / step_s : 0.0,
        r.allreduce_bytes_per_step / 1e6,
        ring * r.allreduce_bytes_per_step / 1e6);
  }
  return s;
}

absl::StatusOr<TrainReport> TrainAutoencoder(const AeOptions& options) {
  return TorchGuard<TrainReport>("mdf_train ae",
                                 [&] { return TrainAutoencoderImpl(options); });
}

absl::StatusOr<TrainReport> TrainMdf(const MdfOptions& options) {
  return TorchGuard<TrainReport>("mdf_train mdf",
                                 [&] { return TrainMdfImpl(options); });
}

}  // namespace mdf::train
