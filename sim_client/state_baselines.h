// Baselines and metrics for judging EstimateState's full cloud (RESULTS.md
// "State estimation"): what a method that does not model the scene gets
// from the same partial cloud.
//
//   - mean cloud: the training full clouds pooled about their own partial
//     cloud's centroid (a density of the average scene seen from the partial
//     view), subsampled to N points and moved to the query's partial
//     centroid;
//   - nearest neighbour: the training frame whose partial cloud is nearest
//     (Chamfer; candidates preselected by partial centroid and extent), its
//     full cloud moved by the difference of the two partial centroids.
//
// The metrics are the symmetric Chamfer distance (offline_eval.h) and the
// F-score at a distance τ (Knapitsch et al. 2017, "Tanks and Temples"):
// precision = share of estimate points within τ of the truth, recall = share
// of truth points within τ of the estimate, F = 2PR / (P + R).
//
// Thread-safety: StateBaselines is immutable after Build; const methods are
// safe to call concurrently.
#ifndef MDF_SIM_CLIENT_STATE_BASELINES_H_
#define MDF_SIM_CLIENT_STATE_BASELINES_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "common/pointcloud/preprocess.h"
#include "sim_client/dataset.h"

namespace mdf::sim {

// F-score at `tau` metres. REQUIRES: both non-empty.
double FScore(const pointcloud::PointMatrix& estimate,
              const pointcloud::PointMatrix& truth, double tau);

class StateBaselines {
 public:
  // Every `stride`-th frame of `train` (>= 1), clouds of `num_points`.
  // INVALID_ARGUMENT when no frame is left or the clouds differ in size.
  static absl::StatusOr<StateBaselines> Build(
      const std::vector<EpisodeRecord>& train, int stride, uint64_t seed);

  pointcloud::PointMatrix MeanCloud(
      const pointcloud::PointMatrix& partial) const;
  pointcloud::PointMatrix NearestNeighbour(
      const pointcloud::PointMatrix& partial) const;
  int num_frames() const { return static_cast<int>(partials_.size()); }

 private:
  StateBaselines() = default;

  pointcloud::PointMatrix mean_offsets_;  // [N, 3], about the partial centroid
  std::vector<pointcloud::PointMatrix> partials_, fulls_;
  std::vector<Eigen::Matrix<float, 1, 9>> keys_;  // centroid, min, max
};

// One panel of the hole figure: truth and estimate of one window, the hole
// at `centre` (x, y in metres).
struct HolePanel {
  pointcloud::PointMatrix truth, estimate;
  Eigen::Vector2f centre;
};

// Writes a PNG of top-down views (x right, y up) of the fixture's top
// surface around the hole, one column per panel: truth (green, top row),
// estimate (blue, bottom row), only points within `half_width` of the
// centre in x and y and within `z_band` of `surface_z`; a grey circle marks
// the hole (diameter `hole_diameter`).
absl::Status WriteHoleFigure(const std::string& path,
                             const std::vector<HolePanel>& panels,
                             double half_width, double surface_z, double z_band,
                             double hole_diameter);

}  // namespace mdf::sim

#endif  // MDF_SIM_CLIENT_STATE_BASELINES_H_
