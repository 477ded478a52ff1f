// The two training stages of MDF, torch-free API (the
// implementation in trainer.cc uses libtorch and catches its exceptions;
// every error comes back as absl::Status).
//
// Stage 1, TrainAutoencoder: one PointNet encoder + point-wise diffusion
// decoder per point-cloud modality (pcd_partial, pcd_full), trained as a
// diffusion autoencoder (Luo & Hu 2021): z = enc(cloud), one level
// k ~ U{0..K-1} per cloud, ε-MSE of dec(x^k, z, k) on a random subset of
// points. Output: a safetensors file with the pcd.<name>.* tensors and
// `__metadata__` {"format": "mdf_ae", "format_version": "1", "config":
// {"pcd", "schedule", "modalities": [{name, feature_dim, num_points,
// cloud_center, cloud_scale}], "provenance"}}.
//
// Stage 2, TrainMdf: frozen encoders from the stage-1 file; latents of every
// frame precomputed once; normalization stats (per-dim mean/std of vectors
// and latents) from the train split; windows of length T of the demos with
// token t holding obs[t] and actions[t-1] (token 0 of an episode has no
// action: unavailable); per-cell levels from a LevelSampler; unavailable
// cells at level K-1 holding pure noise and excluded from the loss; loss =
// mean over available cells of the cell's mean squared ε error (each cell
// weighs the same whatever its dim). AdamW, linear warmup then cosine decay
// to 10 % of the peak LR, EMA of the weights (exported), validation loss of
// the EMA weights on fixed valid windows/levels/noise, checkpoint every N
// steps (+ resume), and after training per-modality nominal anomaly-score
// stats (Eigen engine, sweeping, on valid windows) written into the model
// file so the server can z-score.
//
// Data parallelism (OptimOptions::dist, distributed.h): world_size
// processes (ranks) each draw batch_size windows (clouds) per step from their
// own shard of the training set with their own random stream; the loss sums
// and loss-term counts of every rank's batch are summed over the ranks, so
// a step is the step one process would take on the union of their batches
// (world_size * batch_size): the same loss, the same AdamW update on every
// rank. Every rank reads the data and the checkpoint; rank 0 alone writes
// the checkpoint and the output file, shows the progress bar and computes
// the validation loss (the EMA weights are the same on every rank, so the
// others would only repeat it; their TrainReport::valid_loss is NaN).
//
// Threads: torch uses `threads` intra-op threads; call SetTorchThreads.
#ifndef MDF_MODEL_TRAIN_TRAINER_H_
#define MDF_MODEL_TRAIN_TRAINER_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "model/config.h"
#include "model/train/distributed.h"

namespace mdf::train {

// How stage 2 picks the noise level of each cell.
enum class LevelSamplerKind {
  // MDF: every cell i.i.d. uniform in {0..K-1}.
  kIidUniform,
  // Binary-mask baseline: observations (and past actions) clean at level 0,
  // the future actions (t >= a random split h in [1, T-1]) share one
  // uniform level; only those cells are in the loss.
  kBinaryMask,
};

struct OptimOptions {
  int steps = 2000;
  int batch_size = 128;
  double lr = 1e-3;            // Peak learning rate.
  int warmup_steps = 100;      // Linear warmup from 0.
  double weight_decay = 1e-4;  // AdamW (decoupled).
  double ema_decay = 0.999;    // Upper bound; warmed up as (1+s)/(10+s).
  double grad_clip = 1.0;      // Global L2 norm; <= 0 disables.
  int checkpoint_every = 500;  // Steps; <= 0 disables.
  bool resume = false;         // Continue from <out>.ckpt if it exists.
  int eval_every = 250;        // Steps between validation losses.
  bool progress = true;        // One-line progress bar on stderr.
  uint64_t seed = 0;
  // This process's rank in a data-parallel run (see the top of this file);
  // world_size 1: one process, no process group.
  DistOptions dist;
  // One process trains exactly as this many ranks would: each step draws
  // every rank's shard batch from that rank's stream and steps once on
  // their union — a data-parallel run (or the resumption of its checkpoint)
  // reproduced on one machine. 1 = off; only with dist.world_size 1.
  int emulate_ranks = 1;
};

struct AeOptions {
  std::string data_path;  // HDF5 (DESIGN.md §5).
  std::string out_path;   // ae.safetensors.
  std::vector<std::string> modalities = {"pcd_partial", "pcd_full"};
  int latent_dim = 64;
  PcdConfig pcd;               // Decoder sizes.
  int num_train_steps = 1000;  // K, shared with the MDF.
  int decoder_points = 256;    // Points per cloud in the decoder loss.
  int max_frames = 20000;      // Clouds kept in memory per modality.
  OptimOptions optim;
};

struct MdfOptions {
  std::string data_path;
  std::string ae_path;   // Stage-1 output; empty if no point-cloud modality.
  std::string out_path;  // model.safetensors.
  // Fine-tuning: start from this MDF model file's weights (transformer and
  // autoencoders) and keep its normalization; fresh optimizer, steps count
  // from 0. Needs the same modalities and transformer sizes
  // (INVALID_ARGUMENT otherwise) and no ae_path. The file's anomaly and
  // monitoring calibration are not carried over (the weights change).
  std::string init_path;
  // Fine-tuning only: modalities whose normalization (mean/std) is computed
  // again from this run's training data instead of kept from init_path —
  // for data whose statistics changed (e.g. sensor noise added to a wrench
  // the init model saw noiseless, where a std of 1e-3 N·m would turn
  // 5e-3 N·m of noise into 5σ inputs). The weights then adapt to the new
  // scale. Names must be modalities of the model (INVALID_ARGUMENT
  // otherwise); empty = keep every modality's normalization.
  std::vector<std::string> restat_modalities;
  // Model order. Names map to the dataset: "action" = /actions,
  // "reward" = /rewards, anything else = /obs/<name>; point clouds need the
  // stage-1 autoencoder.
  std::vector<std::string> modalities = {"pcd_partial", "pcd_full", "wrench",
                                         "action",      "proprio",  "reward"};
  TransformerConfig transformer;
  LevelSamplerKind level_sampler = LevelSamplerKind::kIidUniform;
  // i.i.d. sampler only: this fraction of the windows of every batch gets
  // the policy's inference blocks instead (DESIGN.md §1 "policy"): history
  // observations clean (length uniform in [1, min(policy_max_history,
  // T_b - 1)]), future actions at one shared uniform level, history pcd_full
  // at that level too (state estimation), future observations and rewards at
  // K-1; only the target cells are in the loss. 0 = the paper's sampler.
  double policy_window_fraction = 0.0;
  int policy_max_history = 2;
  // Policy windows and the binary sampler: the history's executed actions at
  // K-1 (discarded, not in the loss) instead of clean. Recorded in the file
  // (ModelConfig::policy_conditions_on_past_actions = false) so the server
  // discards them too. Without it a policy learns to repeat the last action
  // (the demos' actions are smooth) and never reads the point cloud.
  bool discard_past_actions = false;
  // i.i.d. sampler only: this share of the rows not given policy blocks has
  // one cell noised (uniform level, the only cell in the loss) and every
  // other cell clean, pcd_full discarded in half of them: the context of the
  // sweeping anomaly score and of live monitoring, which the i.i.d. sampler
  // alone almost never draws. 0 = none.
  double sweep_window_fraction = 0.0;
  // Binary sampler only: longest history of its windows (0 = any split,
  // up to T_b - 1). A policy served with history h is best trained on
  // h <= 2 (RESULTS.md "Why the policy failed", item 7).
  int binary_max_history = 0;
  // i.i.d. sampler's policy rows: each of these modalities (not "action") is
  // discarded in this share of them, independently — the contexts of a
  // robot without the wrench (absent_modalities) or a session without state
  // estimation ("pcd_full"), which clean policy blocks never show.
  std::vector<std::string> policy_dropout_modalities;
  double policy_dropout_fraction = 0.0;
  // i.i.d. sampler's policy rows: each of these modalities' (not "action")
  // history shown at one uniform level in [1, policy_noise_max_level]
  // (0 = K-1) in this share of them — the contexts a session's
  // condition_levels give (SessionOptions.condition_levels).
  std::vector<std::string> policy_noise_modalities;
  double policy_noise_fraction = 0.0;
  int policy_noise_max_level = 0;
  // Fraction of training windows shorter than t_max (uniform in
  // [2, t_max - 1]), so every T <= t_max is seen.
  double short_window_fraction = 0.2;
  int default_sampling_steps = 50;
  double default_eta = 0.0;  // DDIM eta in [0, 1] recorded in the file.
  int nominal_windows = 32;  // Valid windows for anomaly stats; 0 = skip.
  OptimOptions optim;
};

struct TrainReport {
  int steps = 0;            // Total steps done (including resumed).
  double train_loss = 0.0;  // EMA-smoothed training loss at the end.
  double valid_loss = 0.0;  // Last validation loss (NaN if no valid).
  double seconds = 0.0;     // Wall time of this call.
  double steps_per_second = 0.0;
  int64_t num_train_windows = 0;  // MDF: windows; AE: clouds.
  // Data parallelism: ranks, this rank, and per step the mean wall time in
  // the gradient all-reduce (including the wait for slower ranks) and the
  // payload this rank contributed (a ring all-reduce sends and receives
  // 2 (W - 1) / W times it). 0 for a single process.
  int world_size = 1;
  int rank = 0;
  double allreduce_seconds_per_step = 0.0;
  int64_t allreduce_bytes_per_step = 0;
};

// The one-line summary the trainer logs at the end: steps/s, wall time and,
// for a data-parallel run, the all-reduce time and bytes per step.
std::string FormatTrainSummary(const TrainReport& report);

// Sets torch's intra-op threads and OPENBLAS_NUM_THREADS=1 (two thread pools
// on two cores oversubscribe, TOOLCHAIN.md). Call before any training.
void SetTorchThreads(int threads);

absl::StatusOr<TrainReport> TrainAutoencoder(const AeOptions& options);
absl::StatusOr<TrainReport> TrainMdf(const MdfOptions& options);

// Writes the stage-1 autoencoder file that `model_path` (an MDF model file)
// was trained with: its point-cloud encoders and decoders (tensors `pcd.*`),
// their normalization, decoder and schedule config, and the autoencoder's
// provenance from the model's, plus `extracted_from`. A new MDF trained with
// `--ae` on it shares the model's latent space without retraining stage 1.
// Errors: the file's own read/parse errors; INVALID_ARGUMENT for a file that
// is not an MDF model (e.g. already an autoencoder file);
// FAILED_PRECONDITION for a model without point-cloud modalities.
absl::Status ExtractAutoencoder(const std::string& model_path,
                                const std::string& out_path);

}  // namespace mdf::train

#endif  // MDF_MODEL_TRAIN_TRAINER_H_
