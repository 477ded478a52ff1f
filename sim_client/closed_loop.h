// Closed-loop evaluation of a served MDF policy on the simulated cell: the
// robot side of the product. Talks to the server only through client/
// (StreamControl); never links the model or the server (DESIGN.md §3).
//
// Receding horizon: at a decision step the runner sends the newest
// observation, waits for the chunk conditioned on it, executes the first
// `execute_actions` of its actions (one per policy period, frames of the
// intermediate steps are sent too so the server's history window stays
// complete), and decides again. The simulation is paused while the model runs
// (as in most simulated evaluations), so latency affects wall time, not the
// task; it is measured and reported.
//
// Thread-safety: a ClosedLoopRunner is used by one thread.
#ifndef MDF_SIM_CLIENT_CLOSED_LOOP_H_
#define MDF_SIM_CLIENT_CLOSED_LOOP_H_

#include <cstdint>
#include <random>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "client/mdf_client.h"
#include "mdf/v1/service.pb.h"
#include "nlohmann/json.hpp"
#include "sim_client/cell.h"

namespace mdf::sim {

// Test-time corruption of the partial point cloud (issue 6 noisy-cloud rows).
struct CloudCorruption {
  // Per-frame random translation of the whole cloud, uniform in
  // [-translate_m, translate_m] per axis (metres; 0 = off). The MDF paper's
  // "noisy point cloud" setting shifts the observed cloud; 1 cm is our default
  // magnitude for that study.
  double translate_m = 0.0;
  // Per-point Gaussian jitter, standard deviation in metres (0 = off).
  double jitter_m = 0.0;
  // Fraction of points dropped and replaced by copies of surviving points
  // (keeps the model's point count), 0..1.
  double dropout = 0.0;
};

struct ClosedLoopOptions {
  mdf::v1::SessionOptions session;  // history, horizon, mode, sampling, absent
  int execute_actions = 4;          // actions executed per chunk, >= 1
  // Corrupts the locally preprocessed cloud; not with raw_clouds.
  CloudCorruption corruption;
  int max_wait_chunks = 64;  // chunks read while waiting for the decision one
  bool trace = false;        // record EpisodeResult::trace
  // Thin-client mode (issue 9): send the camera's raw cloud (every ray hit,
  // camera frame, with camera_to_base) and let the server preprocess it,
  // instead of the locally preprocessed 512-point pcd_partial. Both give the
  // model bit-identical clouds (same pointcloud::PreprocessCameraCloud call).
  bool raw_clouds = false;
};

// One policy step of an episode, from privileged ground truth (diagnostics:
// how close the policy got; never sent to the server).
struct StepTrace {
  int step = 0;
  double lateral_error_m = 0.0;        // peg tip to hole axis
  double depth_m = 0.0;                // tip below the entrance, < 0 above
  Vector6d action = Vector6d::Zero();  // as executed (clipped)
};

struct EpisodeResult {
  uint64_t seed = 0;
  bool success = false;
  int steps = 0;
  double sim_seconds = 0.0;  // simulated time until success / time limit
  double wall_seconds = 0.0;
  std::vector<double> chunk_latency_s;  // send(decision frame) → its chunk
  int chunks_received = 0;
  uint64_t frames_skipped = 0;  // server-side, from the chunks
  int64_t model_version = 0;
  std::string model_name;
  // FNV-1a over the float bits of every executed action, in order: equal
  // digests = the same actions (e.g. raw vs locally preprocessed clouds).
  uint64_t action_digest = 0xcbf29ce484222325ull;
  // Final and best (smallest lateral error while within 5 mm of the entrance)
  // ground-truth errors, always filled; per-step records if options.trace.
  double final_lateral_error_m = 0.0, final_depth_m = 0.0;
  double max_depth_m = -1.0;
  std::vector<StepTrace> trace;
};

struct Summary {
  int episodes = 0;
  int successes = 0;
  double success_rate = 0.0;
  double ci95_low = 0.0, ci95_high = 0.0;  // Wilson score interval
  double mean_insertion_s = 0.0;           // over successful episodes
  double latency_p50_s = 0.0, latency_p99_s = 0.0, latency_max_s = 0.0;
};

// Frame id the simulated camera's raw clouds carry.
inline constexpr char kSimCameraFrame[] = "sim_camera_optical";

// Converts a cell observation into the wire frame. `last_action` is the
// action executed in the control period that ended at this observation
// (null for the first frame of an episode: the cell is then not observed).
// pcd_full (privileged) is never sent. Applies `corruption` with `rng`.
// With `raw_cloud`, pcd_partial is the raw camera cloud
// (obs.raw_camera_cloud, frame kSimCameraFrame, obs.camera_to_base) —
// omitted only when the camera had no return at all — and `corruption` is
// not applied.
mdf::v1::Frame ToFrame(const Observation& obs, const Vector6d* last_action,
                       int64_t timestamp_ns, uint64_t frame_seq,
                       const CloudCorruption& corruption, std::mt19937_64& rng,
                       bool raw_cloud = false);

// Packs a camera-frame cloud and its pose as a raw wire PointCloud.
void PackRawCloud(const pointcloud::PointMatrix& camera_points,
                  const Eigen::Isometry3d& camera_to_base,
                  const std::string& frame_id, mdf::v1::PointCloud* out);

class ClosedLoopRunner {
 public:
  // `client` must outlive the runner.
  ClosedLoopRunner(client::MdfClient* client, ClosedLoopOptions options,
                   CellConfig cell_config = CellConfig());

  // Runs one episode from `seed` over a fresh StreamControl session.
  absl::StatusOr<EpisodeResult> RunEpisode(uint64_t seed);

 private:
  client::MdfClient* client_;
  ClosedLoopOptions options_;
  CellConfig cell_config_;
};

// Runs one episode from `seed` with the scripted expert instead of a served
// policy (Table 1's reference row); no server involved, no chunk latencies.
absl::StatusOr<EpisodeResult> RunExpertEpisode(
    uint64_t seed, const CellConfig& cell_config = CellConfig());

// Success rate with a 95 % Wilson interval, insertion time and chunk-latency
// percentiles over `results`.
Summary Summarize(const std::vector<EpisodeResult>& results);

// JSON report: options, per-episode results and the summary.
nlohmann::json ReportJson(const ClosedLoopOptions& options,
                          const std::vector<EpisodeResult>& results,
                          const Summary& summary);

}  // namespace mdf::sim

#endif  // MDF_SIM_CLIENT_CLOSED_LOOP_H_
