// Offline evaluations of a served MDF on recorded (held-out) demonstrations,
// over the public RPCs only (RESULTS.md Table 2 and the
// state-estimation figure):
//
//   - anomaly localization: windows of T frames × M modalities, one injected
//     anomaly each (point cloud: random extra points; wrench: additive noise,
//     like a push); each method's T×M score map is reduced to its argmax cell
//     and compared with the injected one (Time and Time-Mod accuracy).
//     Methods: MDF sweeping and MDF global (ScoreAnomaly), and a
//     reconstruction-error baseline (each cell in turn inpainted by Sample
//     from all the others, error against the observed value).
//   - state estimation: EstimateState's decoded full cloud against the
//     privileged ground truth, Chamfer distance, next to the trivial baseline
//     (the partial cloud itself).
//
// Scores of different modalities live on different scales, so every method's
// map is z-scored per modality with the mean/std of that method's scores on
// the cells that were NOT injected (the same rule for all three methods),
// then the argmax is taken.
//
// Thread-safety: free functions; one client call at a time.
#ifndef MDF_SIM_CLIENT_OFFLINE_EVAL_H_
#define MDF_SIM_CLIENT_OFFLINE_EVAL_H_

#include <cstdint>
#include <functional>
#include <map>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "client/mdf_client.h"
#include "common/pointcloud/preprocess.h"
#include "mdf/v1/service.pb.h"
#include "nlohmann/json.hpp"
#include "sim_client/dataset.h"
#include "sim_client/state_baselines.h"

namespace mdf::sim {

// Frames start..start+length-1 of a recorded episode as wire frames, with the
// wire conventions (types.proto): frame t carries obs[t], the action executed
// in the period that ended at t (actions[t-1]) and the reward of the state at
// t (rewards[t-1]). REQUIRES 1 <= start, start + length <= episode.length.
// `with_full`: also send the privileged pcd_full.
absl::StatusOr<std::vector<mdf::v1::Frame>> DemoWindow(
    const EpisodeRecord& episode, int start, int length, bool with_full);

// Symmetric Chamfer distance: mean nearest-neighbour distance from a to b
// plus from b to a, halved (metres). REQUIRES: both non-empty.
double ChamferDistance(const pointcloud::PointMatrix& a,
                       const pointcloud::PointMatrix& b);

// Replaces round(fraction · N) points of the frame's pcd_partial by points
// drawn uniformly in the cloud's axis-aligned bounding box.
void InjectCloudOutliers(mdf::v1::Frame& frame, double fraction,
                         std::mt19937_64& rng);
// Adds N(0, sigma[i]²) to wrench component i (N, N·m).
void InjectWrenchNoise(mdf::v1::Frame& frame, const std::vector<double>& sigma,
                       std::mt19937_64& rng);

// Per-dimension std of each vector modality over every frame of
// `episodes` (floored at 1e-6): the reconstruction error's scale.
using VectorStdMap = std::map<std::string, std::vector<double>>;
VectorStdMap VectorModalityStd(const std::vector<EpisodeRecord>& episodes);

enum class ScoreMethod { kSweeping, kGlobal, kReconstruction };

struct ScoreMapOptions {
  int draws = 0;                  // ScoreAnomaly draws (0 = model default)
  std::vector<int> levels;        // ScoreAnomaly levels (empty = model's)
  uint64_t seed = 0;              // ScoreAnomaly seed
  int reconstruction_steps = 10;  // DDIM steps of each inpainting (eta 0)
  // Cell (t, m) of the reconstruction is sampled with seed
  // reconstruction_seed + t·M + m.
  uint64_t reconstruction_seed = 0;
};

// The raw T×M score map of one window (row-major, model modality order) by
// one method. Only the modalities the frames carry are scored and used:
// ScoreAnomaly leaves the others unavailable, the reconstruction baseline
// discards them; their cells are NaN. Reconstruction: each carried cell in
// turn inpainted by Sample from all the other carried cells; error =
// normalized squared error (vectors, scaled by `vector_std`) or Chamfer
// distance of the decoded cloud (point clouds).
absl::StatusOr<std::vector<double>> ScoreWindowMap(
    client::MdfClient& client, const mdf::v1::ModelInfo& info,
    const std::vector<mdf::v1::Frame>& frames, ScoreMethod method,
    const VectorStdMap& vector_std, const ScoreMapOptions& options);

struct AnomalyEvalOptions {
  int windows = 200;       // half point cloud, half wrench (alternating)
  int window_length = 10;  // T
  uint64_t seed = 0;
  double cloud_fraction = 0.2;    // share of pcd_partial points replaced
  double wrench_sigma_scale = 3;  // noise std = scale × per-dim data std
  int draws = 0;                  // ScoreAnomaly draws (0 = model default)
  std::vector<int> levels;        // ScoreAnomaly levels (empty = model's)
  bool reconstruction = true;     // run the (slow) reconstruction baseline
  int reconstruction_steps = 10;  // DDIM steps of each inpainting (eta 0)
};

// Runs the anomaly-localization study on `episodes` (held-out demos of at
// least window_length + 1 frames). Returns a JSON report: options, per method
// × injection type Time / Time-Mod accuracy, and per-window argmaxes.
absl::StatusOr<nlohmann::json> RunAnomalyEval(
    client::MdfClient& client, const std::vector<EpisodeRecord>& episodes,
    const AnomalyEvalOptions& options);

struct StateEvalOptions {
  int windows = 100;
  int history = 2;
  int steps = 0;             // DDIM steps (0 = model default)
  std::optional<float> eta;  // DDIM eta (unset = model default)
  uint64_t seed = 0;
  std::string figure_png;  // if set: partial / estimate / truth of window 0
  // The upper bound: the autoencoder's own reconstruction of the true
  // pcd_full (encode, then decode with `seed`); unset = not reported.
  std::function<absl::StatusOr<pointcloud::PointMatrix>(
      const pointcloud::PointMatrix& cloud, uint64_t seed)>
      autoencode;
  // Mean-cloud and nearest-neighbour baselines; null = not reported.
  const StateBaselines* baselines = nullptr;
  double fscore_tau = 0.002;  // metres
  // If set: truth vs estimate around the hole (WriteHoleFigure): every
  // window pooled about its hole centre, then the first `hole_panels`
  // windows. The report's "hole" counts, per window, the points on the
  // fixture's top surface near the hole and those over the hole itself.
  std::string hole_figure_png;
  int hole_panels = 4;
};

// EstimateState (decoded) vs ground truth pcd_full, Chamfer distance and
// F-score at fscore_tau, next to the baselines: the partial cloud itself and
// those the options provide. JSON: per method mean/std/median of both
// metrics and the share of windows where the estimate is closer (Chamfer),
// per window the values.
absl::StatusOr<nlohmann::json> RunStateEval(
    client::MdfClient& client, const std::vector<EpisodeRecord>& episodes,
    const StateEvalOptions& options);

struct PolicyEvalOptions {
  int windows = 100;
  int history = 2;
  int horizon = 8;
  int steps = 0;             // DDIM steps (0 = model default)
  std::optional<float> eta;  // DDIM eta (unset = model default)
  int num_samples = 0;       // consensus sampling (0/1 = one sample)
  bool estimate_state = true;
  uint64_t seed = 0;
  // Window starts uniform in [1, max_start] (the approach phase, where the
  // expert closes the lateral offset); 0 = anywhere in the episode.
  int max_start = 0;
  // Frame fields cleared before sending ("pcd_partial", "wrench",
  // "proprio", "action" = the history's executed actions): an ablation that
  // shows how much the sample depends on them.
  std::vector<std::string> drop;
};

// Open-loop action error on recorded demos: SampleActions on h demo frames
// vs the actions the expert executed next. JSON: RMSE of the first action
// (position mm, rotation mrad) and of the whole chunk, next to predicting
// the demos' mean action; for the first action also the lateral (x, y) RMSE
// and the R² of the model's lateral action against the expert's (1 = the
// model moves where the expert moved, 0 = no better than the mean).
absl::StatusOr<nlohmann::json> RunPolicyEval(
    client::MdfClient& client, const std::vector<EpisodeRecord>& episodes,
    const PolicyEvalOptions& options);

// Writes a PNG of clouds side by side (top row: top view x–y, bottom row:
// side view x–z), one column per cloud, a shared metric scale.
absl::Status WriteCloudPanels(
    const std::string& path,
    const std::vector<pointcloud::PointMatrix>& clouds);

}  // namespace mdf::sim

#endif  // MDF_SIM_CLIENT_OFFLINE_EVAL_H_
