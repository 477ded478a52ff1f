// mdf_train: synthetic data, stage-1 autoencoder and stage-2 MDF training,
// golden parity files. `mdf_train --help` lists every flag.
//
//   mdf_train synth  --episodes 200 --out synth.h5 --seed 1
//   mdf_train ae     --data synth.h5 --out ae.safetensors
//   mdf_train mdf    --data synth.h5 --ae ae.safetensors --out
//   model.safetensors mdf_train golden --out_dir tests/testdata
//   mdf_train extract-ae --model model.safetensors --out ae.safetensors
// Data-parallel ae / mdf: the same command on every rank, with
// WORLD_SIZE, RANK, MASTER_ADDR, MASTER_PORT (or --world_size, --rank,
// --master_addr, --master_port) set per rank (DEPLOY.md).
#include <cstdio>
#include <string>
#include <utility>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/time/time.h"
#include "common/logging.h"
#include "common/parse_ints.h"
#include "common/status_macros.h"
#include "model/train/calibrate.h"
#include "model/train/distributed.h"
#include "model/train/golden.h"
#include "model/train/probe.h"
#include "model/train/synth.h"
#include "model/train/trainer.h"

// Common.
ABSL_FLAG(std::string, data, "",
          "Input HDF5 dataset (ae, mdf); several shards of one collection "
          "as a,b,c.");
ABSL_FLAG(std::string, out, "",
          "Output: .h5 (synth), ae.safetensors (ae), model.safetensors (mdf). "
          "Checkpoints go to <out>.ckpt.");
ABSL_FLAG(uint64_t, seed, 0, "Random seed.");
ABSL_FLAG(int, threads, 2, "Torch intra-op threads.");
ABSL_FLAG(std::string, log_level, "info", "spdlog level.");
// synth.
ABSL_FLAG(int, episodes, 100, "synth: number of episodes.");
ABSL_FLAG(int, episode_length, 40, "synth: frames per episode (10 Hz).");
ABSL_FLAG(int, points, 512, "synth: points per cloud.");
ABSL_FLAG(double, valid_fraction, 0.1, "synth: fraction of episodes in valid.");
// Optimization (ae, mdf).
ABSL_FLAG(int, steps, 2000, "Optimizer steps (total, including resumed).");
ABSL_FLAG(int, batch_size, 128, "Windows (mdf) or clouds (ae) per step.");
ABSL_FLAG(double, lr, 1e-3, "Peak learning rate (AdamW).");
ABSL_FLAG(int, warmup_steps, 100, "Linear LR warmup steps, then cosine.");
ABSL_FLAG(double, weight_decay, 1e-4, "AdamW decoupled weight decay.");
ABSL_FLAG(double, ema_decay, 0.999, "EMA decay of the exported weights.");
ABSL_FLAG(double, grad_clip, 1.0, "Global grad-norm clip; <= 0 disables.");
ABSL_FLAG(int, checkpoint_every, 500, "Checkpoint period in steps; 0 = off.");
ABSL_FLAG(bool, resume, false, "Resume from <out>.ckpt when it exists.");
ABSL_FLAG(int, eval_every, 250, "Validation-loss period in steps.");
ABSL_FLAG(bool, progress, true, "Progress bar on stderr.");
// Data parallelism (ae, mdf): PyTorch's launch variables, or these flags,
// which win over them.
ABSL_FLAG(int, world_size, 0,
          "ae, mdf: data-parallel ranks (0 = $WORLD_SIZE, else 1). Each rank "
          "draws --batch_size per step; a step is the union of the ranks' "
          "batches.");
ABSL_FLAG(int, rank, -1, "ae, mdf: this process's rank (-1 = $RANK, else 0).");
ABSL_FLAG(std::string, master_addr, "",
          "ae, mdf: host of rank 0's rendezvous store (empty = $MASTER_ADDR, "
          "else 127.0.0.1).");
ABSL_FLAG(int, master_port, 0,
          "ae, mdf: port of rank 0's rendezvous store (0 = $MASTER_PORT, "
          "else 29500).");
ABSL_FLAG(double, dist_timeout_s, 300,
          "ae, mdf: a rank that has not joined, or not reached a step's "
          "all-reduce, within this many seconds fails the others.");
ABSL_FLAG(int, emulate_ranks, 1,
          "ae, mdf: one process trains exactly as this many data-parallel "
          "ranks would (their shards, streams and union batch).");
ABSL_FLAG(int, num_train_steps, 1000,
          "ae: diffusion steps K (mdf: from --ae).");
// ae.
ABSL_FLAG(std::string, clouds, "pcd_partial,pcd_full",
          "ae: point-cloud modalities (one autoencoder each).");
ABSL_FLAG(int, latent_dim, 64, "ae: encoder latent dims.");
ABSL_FLAG(int, decoder_hidden_dim, 128, "ae: decoder width H.");
ABSL_FLAG(int, decoder_time_dim, 32, "ae: decoder level-embedding dims.");
ABSL_FLAG(int, decoder_points, 256, "ae: points per cloud in the loss.");
// mdf.
ABSL_FLAG(std::string, ae, "", "mdf: stage-1 autoencoder file.");
ABSL_FLAG(std::string, init_from, "",
          "mdf: fine-tune from this model file (its weights, autoencoders "
          "and normalization; same --modalities and sizes; no --ae).");
ABSL_FLAG(std::string, restat_modalities, "",
          "mdf with --init_from: comma-separated modalities whose "
          "normalization is recomputed from this run's data instead of kept "
          "from the init model (e.g. wrench, after adding sensor noise).");
ABSL_FLAG(std::string, modalities,
          "pcd_partial,pcd_full,wrench,action,proprio,reward",
          "mdf: modalities in model order.");
ABSL_FLAG(int, d_model, 128, "mdf: transformer width.");
ABSL_FLAG(int, num_layers, 4, "mdf: transformer layers.");
ABSL_FLAG(int, num_heads, 4, "mdf: attention heads.");
ABSL_FLAG(int, d_ff, 512, "mdf: FFN width.");
ABSL_FLAG(int, t_max, 10, "mdf: window length T_max.");
ABSL_FLAG(int, noise_embed_dim, 128, "mdf: sinusoidal level-embedding dims.");
ABSL_FLAG(int, noise_hidden_dim, 64, "mdf: level-embedding MLP width E.");
ABSL_FLAG(std::string, level_sampler, "iid",
          "mdf: 'iid' (MDF, per-cell uniform levels) or 'binary' (baseline: "
          "clean observations, future actions at one level).");
ABSL_FLAG(double, policy_window_fraction, 0.0,
          "mdf (iid sampler): share of windows drawn with the policy's "
          "inference blocks (clean history, future actions targets, future "
          "observations discarded); 0 = the paper's i.i.d. sampler only.");
ABSL_FLAG(int, policy_max_history, 2,
          "mdf: longest history of those policy windows.");
ABSL_FLAG(bool, discard_past_actions, false,
          "mdf: history actions discarded in policy windows and the binary "
          "sampler, and by the server in policy mode (model file key "
          "policy_past_actions).");
ABSL_FLAG(int, binary_max_history, 0,
          "mdf: --level_sampler binary: longest history of its windows "
          "(0 = any, up to t_max - 1).");
ABSL_FLAG(std::string, policy_dropout_modalities, "",
          "mdf: comma-separated modalities (e.g. wrench,pcd_full) discarded "
          "in --policy_dropout_fraction of the policy windows, each "
          "independently.");
ABSL_FLAG(double, policy_dropout_fraction, 0.0,
          "mdf: share of policy windows without each "
          "--policy_dropout_modalities modality, in [0, 1].");
ABSL_FLAG(std::string, policy_noise_modalities, "",
          "mdf: comma-separated modalities (e.g. pcd_partial) whose history "
          "is shown noised, at one level uniform in [1, "
          "--policy_noise_max_level], in --policy_noise_fraction of the "
          "policy windows (what SessionOptions.condition_levels serve).");
ABSL_FLAG(double, policy_noise_fraction, 0.0,
          "mdf: share of policy windows with each --policy_noise_modalities "
          "modality's history noised, in [0, 1].");
ABSL_FLAG(int, policy_noise_max_level, 0,
          "mdf: highest level of --policy_noise_modalities (0 = K-1).");
ABSL_FLAG(double, sweep_window_fraction, 0.0,
          "mdf (iid sampler): share of the non-policy windows with one cell "
          "noised and every other cell clean (the sweeping anomaly score's "
          "and live monitoring's context); 0 = none.");
ABSL_FLAG(double, short_window_fraction, 0.2,
          "mdf: fraction of windows shorter than t_max.");
ABSL_FLAG(int, sampling_steps, 50, "mdf: default DDIM steps in the file.");
ABSL_FLAG(double, sampling_eta, 0.0,
          "mdf: default DDIM eta in the file, in [0, 1] (requests that leave "
          "eta unset get it; 1 lets policy chunks explore).");
ABSL_FLAG(int, nominal_windows, 32,
          "mdf: valid windows for nominal anomaly stats (0 = skip).");
// golden.
ABSL_FLAG(std::string, out_dir, "tests/testdata", "golden: output folder.");
// calibrate.
ABSL_FLAG(std::string, model, "",
          "calibrate: model file to calibrate (rewritten in place unless "
          "--out is given); probe, extract-ae: the model file to read.");
ABSL_FLAG(std::string, split, "valid",
          "calibrate: episodes to use: valid (held-out, /mask/valid), train "
          "or all.");
ABSL_FLAG(bool, include_failures, false,
          "calibrate: also use episodes whose success attribute is 0.");
ABSL_FLAG(int, max_episodes, 0, "calibrate: at most N episodes (0 = all).");
ABSL_FLAG(std::string, history, "2",
          "calibrate: window lengths to calibrate, comma-separated (the "
          "StreamControl session histories that will be monitored).");
ABSL_FLAG(std::string, levels, "",
          "calibrate: noise levels of the score, comma-separated (empty = "
          "the model's anomaly defaults); sessions score with these.");
ABSL_FLAG(int, draws, 0,
          "calibrate: noise draws per level (0 = the model's default).");
ABSL_FLAG(std::string, unobserved, "pcd_full",
          "calibrate: modalities the robot does not send (discarded in every "
          "window), comma-separated; the model's privileged modalities are "
          "always discarded too.");
ABSL_FLAG(int, stride, 1, "calibrate: frames between scored frames.");
ABSL_FLAG(int, max_frames, 4000,
          "calibrate: scored frames per window length (evenly subsampled).");

namespace {

using mdf::ParseInts;
using mdf::train::OptimOptions;

absl::StatusOr<OptimOptions> Optim() {
  OptimOptions o;
  mdf::train::DistOverrides flags;
  if (const int v = absl::GetFlag(FLAGS_world_size); v != 0) {
    flags.world_size = v;
  }
  if (const int v = absl::GetFlag(FLAGS_rank); v != -1) flags.rank = v;
  if (std::string v = absl::GetFlag(FLAGS_master_addr); !v.empty()) {
    flags.master_addr = std::move(v);
  }
  if (const int v = absl::GetFlag(FLAGS_master_port); v != 0) {
    flags.master_port = v;
  }
  flags.timeout = absl::Seconds(absl::GetFlag(FLAGS_dist_timeout_s));
  MDF_ASSIGN_OR_RETURN(o.dist, mdf::train::ResolveDistOptions(flags));
  o.emulate_ranks = absl::GetFlag(FLAGS_emulate_ranks);
  o.steps = absl::GetFlag(FLAGS_steps);
  o.batch_size = absl::GetFlag(FLAGS_batch_size);
  o.lr = absl::GetFlag(FLAGS_lr);
  o.warmup_steps = absl::GetFlag(FLAGS_warmup_steps);
  o.weight_decay = absl::GetFlag(FLAGS_weight_decay);
  o.ema_decay = absl::GetFlag(FLAGS_ema_decay);
  o.grad_clip = absl::GetFlag(FLAGS_grad_clip);
  o.checkpoint_every = absl::GetFlag(FLAGS_checkpoint_every);
  o.resume = absl::GetFlag(FLAGS_resume);
  o.eval_every = absl::GetFlag(FLAGS_eval_every);
  o.progress = absl::GetFlag(FLAGS_progress);
  o.seed = absl::GetFlag(FLAGS_seed);
  return o;
}

absl::Status Require(const std::string& value, const char* flag) {
  if (value.empty()) {
    return absl::InvalidArgumentError(absl::StrCat("--", flag, " is required"));
  }
  return absl::OkStatus();
}

absl::Status Run(const std::string& command) {
  const std::string out = absl::GetFlag(FLAGS_out);
  if (command == "synth") {
    MDF_RETURN_IF_ERROR(Require(out, "out"));
    mdf::train::SynthOptions o;
    o.num_episodes = absl::GetFlag(FLAGS_episodes);
    o.episode_length = absl::GetFlag(FLAGS_episode_length);
    o.num_points = absl::GetFlag(FLAGS_points);
    o.seed = absl::GetFlag(FLAGS_seed);
    o.valid_fraction = absl::GetFlag(FLAGS_valid_fraction);
    MDF_RETURN_IF_ERROR(mdf::train::WriteSynthDataset(out, o));
    spdlog::info("synth: wrote {} episodes to {}", o.num_episodes, out);
    return absl::OkStatus();
  }
  if (command == "golden") {
    const std::string dir = absl::GetFlag(FLAGS_out_dir);
    MDF_RETURN_IF_ERROR(
        mdf::train::WriteGoldenFiles(dir, absl::GetFlag(FLAGS_seed)));
    spdlog::info("golden: wrote {}/{{{}, {}}}", dir,
                 mdf::train::kGoldenModelFile, mdf::train::kGoldenJsonFile);
    return absl::OkStatus();
  }
  if (command == "extract-ae") {
    const std::string model = absl::GetFlag(FLAGS_model);
    MDF_RETURN_IF_ERROR(Require(model, "model"));
    MDF_RETURN_IF_ERROR(Require(out, "out"));
    MDF_RETURN_IF_ERROR(mdf::train::ExtractAutoencoder(model, out));
    spdlog::info("extract-ae: wrote {} (the autoencoders of {})", out, model);
    return absl::OkStatus();
  }
  if (command == "calibrate") {
    mdf::train::CalibrateOptions o;
    o.model_path = absl::GetFlag(FLAGS_model);
    o.data_path = absl::GetFlag(FLAGS_data);
    o.out_path = out;
    MDF_RETURN_IF_ERROR(Require(o.model_path, "model"));
    MDF_RETURN_IF_ERROR(Require(o.data_path, "data"));
    o.split = absl::GetFlag(FLAGS_split);
    o.include_failures = absl::GetFlag(FLAGS_include_failures);
    o.max_episodes = absl::GetFlag(FLAGS_max_episodes);
    MDF_ASSIGN_OR_RETURN(o.monitor.windows,
                         ParseInts(absl::GetFlag(FLAGS_history), "history"));
    MDF_ASSIGN_OR_RETURN(o.monitor.levels,
                         ParseInts(absl::GetFlag(FLAGS_levels), "levels"));
    o.monitor.draws = absl::GetFlag(FLAGS_draws);
    o.monitor.unobserved =
        absl::StrSplit(absl::GetFlag(FLAGS_unobserved), ',', absl::SkipEmpty());
    o.monitor.stride = absl::GetFlag(FLAGS_stride);
    o.monitor.max_frames = absl::GetFlag(FLAGS_max_frames);
    o.monitor.seed = absl::GetFlag(FLAGS_seed);
    MDF_ASSIGN_OR_RETURN(const auto report, mdf::train::CalibrateModelFile(o));
    for (const mdf::MonitorCalibration& c : report.calibrations) {
      for (const auto& [name, stats] : c.modalities) {
        spdlog::info(
            "calibrate: window {} {:<12} n={} mean={:.4g} std={:.4g} "
            "p99={:.4g} max={:.4g}",
            c.window, name, stats.count, stats.mean, stats.std,
            stats.quantiles[stats.quantiles.size() * 99 / 100],
            stats.quantiles.back());
      }
    }
    spdlog::info("calibrate: wrote {} ({} episodes, {} frames)",
                 report.out_path, report.episodes, report.frames);
    return absl::OkStatus();
  }
  if (command == "probe") {
    mdf::train::ProbeOptions o;
    o.model_path = absl::GetFlag(FLAGS_model);
    o.data_path = absl::GetFlag(FLAGS_data);
    MDF_RETURN_IF_ERROR(Require(o.model_path, "model"));
    MDF_RETURN_IF_ERROR(Require(o.data_path, "data"));
    o.stride = absl::GetFlag(FLAGS_stride);
    o.max_episodes = absl::GetFlag(FLAGS_max_episodes);
    MDF_ASSIGN_OR_RETURN(const auto report, mdf::train::ProbeLatent(o));
    spdlog::info("probe: {} latent ({} train / {} valid frames)", o.modality,
                 report.train_frames, report.valid_frames);
    for (const mdf::train::ProbeFit& f : report.fits) {
      spdlog::info(
          "probe: {:<9} from {:<16} dims {:>3}  R2 x {:.3f} y {:.3f}  "
          "RMSE/axis {:.2f} mm",
          f.target, f.features, f.dims, f.r2_x, f.r2_y, f.rmse_mm);
    }
    return absl::OkStatus();
  }
  mdf::train::SetTorchThreads(absl::GetFlag(FLAGS_threads));
  if (command == "ae") {
    mdf::train::AeOptions o;
    o.data_path = absl::GetFlag(FLAGS_data);
    o.out_path = out;
    MDF_RETURN_IF_ERROR(Require(o.data_path, "data"));
    MDF_RETURN_IF_ERROR(Require(o.out_path, "out"));
    o.modalities =
        absl::StrSplit(absl::GetFlag(FLAGS_clouds), ',', absl::SkipEmpty());
    o.latent_dim = absl::GetFlag(FLAGS_latent_dim);
    o.pcd.decoder_hidden_dim = absl::GetFlag(FLAGS_decoder_hidden_dim);
    o.pcd.decoder_time_dim = absl::GetFlag(FLAGS_decoder_time_dim);
    o.num_train_steps = absl::GetFlag(FLAGS_num_train_steps);
    o.decoder_points = absl::GetFlag(FLAGS_decoder_points);
    MDF_ASSIGN_OR_RETURN(o.optim, Optim());
    MDF_ASSIGN_OR_RETURN(const auto report, mdf::train::TrainAutoencoder(o));
    spdlog::info("ae: {}", mdf::train::FormatTrainSummary(report));
    return absl::OkStatus();
  }
  if (command == "mdf") {
    mdf::train::MdfOptions o;
    o.data_path = absl::GetFlag(FLAGS_data);
    o.ae_path = absl::GetFlag(FLAGS_ae);
    o.init_path = absl::GetFlag(FLAGS_init_from);
    o.out_path = out;
    MDF_RETURN_IF_ERROR(Require(o.data_path, "data"));
    MDF_RETURN_IF_ERROR(Require(o.out_path, "out"));
    o.modalities =
        absl::StrSplit(absl::GetFlag(FLAGS_modalities), ',', absl::SkipEmpty());
    o.transformer.d_model = absl::GetFlag(FLAGS_d_model);
    o.transformer.num_layers = absl::GetFlag(FLAGS_num_layers);
    o.transformer.num_heads = absl::GetFlag(FLAGS_num_heads);
    o.transformer.d_ff = absl::GetFlag(FLAGS_d_ff);
    o.transformer.t_max = absl::GetFlag(FLAGS_t_max);
    o.transformer.noise_embed_dim = absl::GetFlag(FLAGS_noise_embed_dim);
    o.transformer.noise_hidden_dim = absl::GetFlag(FLAGS_noise_hidden_dim);
    const std::string sampler = absl::GetFlag(FLAGS_level_sampler);
    if (sampler == "iid") {
      o.level_sampler = mdf::train::LevelSamplerKind::kIidUniform;
    } else if (sampler == "binary") {
      o.level_sampler = mdf::train::LevelSamplerKind::kBinaryMask;
    } else {
      return absl::InvalidArgumentError(absl::StrCat(
          "--level_sampler must be 'iid' or 'binary', got '", sampler, "'"));
    }
    o.short_window_fraction = absl::GetFlag(FLAGS_short_window_fraction);
    o.policy_window_fraction = absl::GetFlag(FLAGS_policy_window_fraction);
    o.policy_max_history = absl::GetFlag(FLAGS_policy_max_history);
    o.discard_past_actions = absl::GetFlag(FLAGS_discard_past_actions);
    if (o.policy_window_fraction < 0 || o.policy_window_fraction > 1) {
      return absl::InvalidArgumentError(
          "--policy_window_fraction must be in [0, 1]");
    }
    o.sweep_window_fraction = absl::GetFlag(FLAGS_sweep_window_fraction);
    o.binary_max_history = absl::GetFlag(FLAGS_binary_max_history);
    o.restat_modalities = absl::StrSplit(absl::GetFlag(FLAGS_restat_modalities),
                                         ',', absl::SkipEmpty());
    o.policy_dropout_modalities = absl::StrSplit(
        absl::GetFlag(FLAGS_policy_dropout_modalities), ',', absl::SkipEmpty());
    o.policy_dropout_fraction = absl::GetFlag(FLAGS_policy_dropout_fraction);
    if (o.policy_dropout_fraction < 0 || o.policy_dropout_fraction > 1) {
      return absl::InvalidArgumentError(
          "--policy_dropout_fraction must be in [0, 1]");
    }
    o.policy_noise_modalities = absl::StrSplit(
        absl::GetFlag(FLAGS_policy_noise_modalities), ',', absl::SkipEmpty());
    o.policy_noise_fraction = absl::GetFlag(FLAGS_policy_noise_fraction);
    if (o.policy_noise_fraction < 0 || o.policy_noise_fraction > 1) {
      return absl::InvalidArgumentError(
          "--policy_noise_fraction must be in [0, 1]");
    }
    o.policy_noise_max_level = absl::GetFlag(FLAGS_policy_noise_max_level);
    if (o.binary_max_history < 0) {
      return absl::InvalidArgumentError("--binary_max_history must be >= 0");
    }
    if (o.sweep_window_fraction < 0 || o.sweep_window_fraction > 1) {
      return absl::InvalidArgumentError(
          "--sweep_window_fraction must be in [0, 1]");
    }
    if (o.policy_max_history < 1) {
      return absl::InvalidArgumentError("--policy_max_history must be >= 1");
    }
    o.default_sampling_steps = absl::GetFlag(FLAGS_sampling_steps);
    o.default_eta = absl::GetFlag(FLAGS_sampling_eta);
    o.nominal_windows = absl::GetFlag(FLAGS_nominal_windows);
    MDF_ASSIGN_OR_RETURN(o.optim, Optim());
    MDF_ASSIGN_OR_RETURN(const auto report, mdf::train::TrainMdf(o));
    spdlog::info("mdf: {}", mdf::train::FormatTrainSummary(report));
    return absl::OkStatus();
  }
  return absl::InvalidArgumentError(
      absl::StrCat("unknown command '", command,
                   "' (synth | ae | mdf | golden | calibrate | probe | "
                   "extract-ae; --help)"));
}

}  // namespace

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage(
      "MDF trainer.\n"
      "  mdf_train synth  --episodes N --out synth.h5 --seed S\n"
      "  mdf_train ae     --data D.h5 --out ae.safetensors\n"
      "  mdf_train mdf    --data D.h5 --ae ae.safetensors --out "
      "model.safetensors\n"
      "  mdf_train golden --out_dir tests/testdata\n"
      "  mdf_train calibrate --model M.safetensors --data D.h5 [--history 2] "
      "[--out M2.safetensors]\n"
      "  mdf_train extract-ae --model M.safetensors --out ae.safetensors\n"
      "Flags below; --helpfull adds the libraries' flags.");
  const std::vector<char*> args = absl::ParseCommandLine(argc, argv);
  if (const absl::Status s = mdf::InitLogging(absl::GetFlag(FLAGS_log_level));
      !s.ok()) {
    std::fprintf(stderr, "%s\n", s.ToString().c_str());
    return 2;
  }
  if (args.size() != 2) {
    std::fprintf(stderr, "%s\n", absl::ProgramUsageMessage().data());
    return 2;
  }
  const absl::Status status = Run(args[1]);
  if (!status.ok()) {
    spdlog::error("{}", status.ToString());
    return 1;
  }
  return 0;
}
