// Anomalies injected into recorded wire windows for the offline anomaly
// sweep (mdf_offline_eval sweep, RESULTS.md "Anomaly sweeps"): one kind per
// window, its size set by one magnitude so accuracy and detection can be
// read against it.
//
//   kind           modality     magnitude              frames affected
//   wrench_step    wrench       k · σ_phase (one axis) 3 from the onset
//   wrench_drift   wrench       k · σ_phase at the end 5 from the onset,
//                                                      rising linearly
//   cloud_outliers pcd_partial  % of points replaced   1
//   cloud_shift    pcd_partial  mm (patch of 25 %)     1
//   cloud_occlusion pcd_partial % of points missing    1
//   stale_cloud    pcd_partial  age in frames          1
//   proprio_glitch proprio      k · σ (one dimension)  1
//
// σ_phase is the nominal per-axis std of the wrench in free motion or in
// contact (the force more than contact_force_n from its reading at the
// episode's first frame, as the closed loop senses contact), whichever
// phase the onset frame is in, so
// a "2σ push" is as hard to see in contact as in free flight. The axis is a
// force axis (Fx, Fy, Fz) drawn per window, the sign too.
//
// A camera cloud has a fixed point count on the wire, so an occlusion is
// points missing from a patch: the `fraction` of points nearest to a random
// point are removed and the count is refilled with duplicates of randomly
// chosen remaining points (what a preprocessing stage that resamples to N
// points gives when a region drops out).
//
// Thread-safety: free functions; each call uses only its arguments.
#ifndef MDF_SIM_CLIENT_ANOMALY_INJECTION_H_
#define MDF_SIM_CLIENT_ANOMALY_INJECTION_H_

#include <array>
#include <random>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/pointcloud/preprocess.h"
#include "mdf/v1/types.pb.h"
#include "sim_client/cell.h"
#include "sim_client/dataset.h"

namespace mdf::sim {

enum class AnomalyKind {
  kWrenchStep,
  kWrenchDrift,
  kCloudOutliers,
  kCloudShift,
  kCloudOcclusion,
  kStaleCloud,
  kProprioGlitch,
};

// Every kind, in the order of the table above.
const std::vector<AnomalyKind>& AllAnomalyKinds();
std::string AnomalyKindName(AnomalyKind kind);
// The model modality an injection of `kind` corrupts.
std::string AnomalyModality(AnomalyKind kind);
// The magnitude's unit, for plots and reports.
std::string AnomalyUnit(AnomalyKind kind);
// INVALID_ARGUMENT for an unknown name.
absl::StatusOr<AnomalyKind> ParseAnomalyKind(const std::string& name);

// Nominal scales the magnitudes are expressed in.
struct NominalScales {
  std::array<double, 6> wrench_free_std{};     // per axis, free motion
  std::array<double, 6> wrench_contact_std{};  // per axis, in contact
  std::array<double, kProprioDim> proprio_std{};
  double contact_force_n = 3.0;  // |F - F(frame 0)| above this = contact
  int free_frames = 0, contact_frames = 0;
};

// Per-axis stds over every frame of `episodes` (floored at 1e-6), split by
// the recorded force's distance from the episode's first reading.
NominalScales ComputeNominalScales(const std::vector<EpisodeRecord>& episodes,
                                   double contact_force_n = 3.0);

// What one injection did.
struct Injection {
  AnomalyKind kind = AnomalyKind::kCloudOutliers;
  double magnitude = 0.0;
  std::vector<int> frames;  // window indices it changed, ascending
  int axis = -1;            // wrench axis or proprio dimension; -1 = none
  bool contact = false;     // the onset frame's phase (wrench kinds)
  double amount = 0.0;      // SI size: N, m, points or frames
};

// Whether episode frame `frame` is in contact: its force more than
// `threshold` (N) from the reading at the episode's first frame.
bool FrameInContact(const EpisodeRecord& episode, int frame, double threshold);

// The longest event: onsets are drawn so it fits a window.
int AnomalyDuration(AnomalyKind kind);

// Injects `kind` at `magnitude` into `frames` (a DemoWindow of `episode`
// starting at episode frame `start`), at onset `onset` (0 <= onset <=
// frames.size() - AnomalyDuration). Draws axis, sign and patch from `rng`.
// INVALID_ARGUMENT for an onset that does not fit or a frame without the
// modality.
absl::StatusOr<Injection> InjectAnomaly(AnomalyKind kind, double magnitude,
                                        int onset, const EpisodeRecord& episode,
                                        int start, const NominalScales& scales,
                                        std::vector<mdf::v1::Frame>& frames,
                                        std::mt19937_64& rng);

// The cloud edits, on a matrix, for the injections above and their tests.
// Moves the `patch_fraction` of points nearest to point `centre` by `offset`.
void ShiftCloudPatch(pointcloud::PointMatrix& cloud, int centre,
                     double patch_fraction, const Eigen::RowVector3f& offset);
// Removes the round(fraction·N) points nearest to point `centre` and refills
// them with duplicates of uniformly drawn remaining points; returns how many
// were removed (at most N - 1, so a point survives).
int OccludeCloudPatch(pointcloud::PointMatrix& cloud, int centre,
                      double fraction, std::mt19937_64& rng);

// Wire PointCloud <-> matrix (base frame, float xyz).
pointcloud::PointMatrix CloudFromWire(const mdf::v1::PointCloud& cloud);
void CloudToWire(const pointcloud::PointMatrix& cloud,
                 mdf::v1::PointCloud* out);

}  // namespace mdf::sim

#endif  // MDF_SIM_CLIENT_ANOMALY_INJECTION_H_
