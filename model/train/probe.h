// `mdf_train probe`: does a model's frozen point-cloud latent carry the task
// geometry? A linear (ridge) probe from the normalized pcd_partial latent to
// the hole position, fitted on the training demos and scored on the held-out
// ones — the check to run on an autoencoder before spending a stage-2 run
// on it (RESULTS.md: a latent that does not carry the hole position gives a
// policy that never closes the lateral offset).
//
// Targets: (1) the hole centre in the base frame (x, y, metres), from the
// privileged pcd_full of the same frame: a circle fit to its bore-wall
// points (z between the hole floor + 1 mm and the fixture top − 2 mm, within
// `bore_gate_m` of the centre). Exact, since those points lie on the hole's
// circle. (Until session 9 the target was the mean x, y of all pcd_full
// points below the top — walls included — which is off by ~2 mm per axis
// because pcd_full samples the fixture at random; the "full_wall_centroid"
// row shows how well that old target predicts the new one.) Reference rows:
// the same ridge probe on hand-made features of the raw cloud (centroid of
// the pcd_partial points below the fixture top: what the partial cloud
// itself offers), and the mean predictor (R² = 0).
// (2) the expert's lateral action (x, y of the action executed after the
// frame) from the latent + proprio, from proprio alone and the mean: how much
// of what a policy must output a linear readout of its inputs already gives.
//
// Torch-free (library mdf_probe): the HDF5 reader and the Eigen engine.
// Thread-safety: free functions; one call at a time per process (libhdf5).
#ifndef MDF_MODEL_TRAIN_PROBE_H_
#define MDF_MODEL_TRAIN_PROBE_H_

#include <string>
#include <vector>

#include "absl/status/statusor.h"

namespace mdf::train {

struct ProbeOptions {
  std::string model_path;  // Model file whose encoder is probed.
  std::string data_path;   // HDF5 dataset(s), "a.h5,b.h5" for shards.
  std::string modality = "pcd_partial";  // Point-cloud modality to encode.
  int stride = 5;               // Every stride-th frame of each episode.
  int max_episodes = 0;         // Per split; 0 = all.
  float fixture_top_z = 0.03f;  // m, base frame (CellConfig world geometry).
  float hole_depth = 0.025f;    // m (WorldConfig::hole_depth).
  double bore_gate_m = 0.015;   // Bore radius 8.25 mm < gate < walls' 40 mm.
  double ridge = 1e-3;          // L2 weight on the (standardized) coefficients.
};

// One probe's held-out fit.
struct ProbeFit {
  std::string target;    // "hole_xy" or "action_xy".
  std::string features;  // "latent", "partial_centroid", "latent+proprio",
                         // "proprio", "mean", "full_wall_centroid".
  int dims = 0;          // Input dims (without the bias).
  double r2_x = 0.0, r2_y = 0.0;  // Coefficient of determination, valid.
  double rmse_mm = 0.0;  // sqrt(mean squared error per axis), valid, mm.
};

struct ProbeReport {
  int train_frames = 0, valid_frames = 0;
  std::vector<ProbeFit> fits;
};

// Reads the model and the data and fits the probes. FAILED_PRECONDITION
// when a split has too few frames (fewer than features + 2) or the dataset
// has no pcd_full; INVALID_ARGUMENT when the modality is not a point cloud
// of the model.
absl::StatusOr<ProbeReport> ProbeLatent(const ProbeOptions& options);

}  // namespace mdf::train

#endif  // MDF_MODEL_TRAIN_PROBE_H_
