// A synthetic raw camera cloud with known content, for the preprocessing
// tests and benchmarks (no simulator needed): a box standing in the
// workspace, the table it stands on (below the crop box), clutter outside
// the crop box, and NaN points where the "camera" had no return, expressed in
// the frame of a camera looking at the box like the simulated cell's.
//
// Not ray-cast (nothing is occluded): the content is what matters here.
// Thread-safety: pure functions.
#ifndef MDF_COMMON_POINTCLOUD_SYNTHETIC_SCENE_H_
#define MDF_COMMON_POINTCLOUD_SYNTHETIC_SCENE_H_

#include <cstdint>

#include "Eigen/Core"
#include "Eigen/Geometry"
#include "common/pointcloud/params.h"
#include "common/pointcloud/preprocess.h"

namespace mdf::pointcloud {

struct SyntheticScene {
  // The raw cloud, camera frame (OpenCV axes), metres; NaN rows included.
  PointMatrix camera_points;
  // Camera pose in the base frame.
  Eigen::Isometry3d camera_to_base = Eigen::Isometry3d::Identity();
  // The box inside the workspace (base frame, metres): every point that
  // survives the crop lies on its surface.
  Eigen::Vector3f box_min, box_max;
  int64_t num_nan = 0;  // NaN rows in camera_points.
};

// `num_points` rows: about 40 % on the box's top and sides, 30 % on the
// table (z = 0), 25 % clutter outside the crop box, `nan_fraction` NaN.
// Deterministic in (num_points, seed, nan_fraction).
SyntheticScene MakeSyntheticScene(int64_t num_points, uint64_t seed,
                                  double nan_fraction = 0.05);

// Preprocessing matching the scene: the simulated cell's workspace crop
// (x [0.35, 0.80], y [-0.30, 0.30], z [0.003, 0.30] m), voxel 4 mm, FPS to
// `num_points`, outlier removal off.
PreprocessParams SyntheticSceneParams(int num_points = 512);

}  // namespace mdf::pointcloud

#endif  // MDF_COMMON_POINTCLOUD_SYNTHETIC_SCENE_H_
