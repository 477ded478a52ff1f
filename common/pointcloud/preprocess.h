// Point-cloud preprocessing shared by the simulator (camera clouds) and the
// server (raw robot camera clouds, issue 9): crop to a workspace box, voxel
// grid, then farthest-point sampling to exactly N points.
//
// Clouds are N×3 float32, row-major (x, y, z per row), in whatever frame the
// caller uses (the MDF convention is the robot base frame, metres). Row-major
// so that the buffer is the packed xyz float32 layout the gRPC API carries.
//
// All functions are pure: thread-safe, deterministic for a given input and
// seed (bit-identical across runs on the same build).
#ifndef MDF_COMMON_POINTCLOUD_PREPROCESS_H_
#define MDF_COMMON_POINTCLOUD_PREPROCESS_H_

#include <cstdint>

#include "Eigen/Core"
#include "absl/status/statusor.h"
#include "nlohmann/json.hpp"

namespace mdf::pointcloud {

// N×3 float32, row-major; row i = point i (x, y, z).
using PointMatrix = Eigen::Matrix<float, Eigen::Dynamic, 3, Eigen::RowMajor>;

// Everything that decides what Preprocess() returns. Serialized into dataset
// and model metadata so that training and serving preprocess identically.
struct PreprocessParams {
  // Axis-aligned crop box, inclusive bounds, same frame and units as the
  // cloud (metres). Points with any non-finite coordinate are always dropped.
  Eigen::Vector3f crop_min{-1e9f, -1e9f, -1e9f};
  Eigen::Vector3f crop_max{1e9f, 1e9f, 1e9f};
  // Voxel grid leaf size (metres, cubic); <= 0 skips the voxel grid.
  float voxel_size = 0.004f;
  // Exact number of points out (the model's N).
  int num_points = 512;
  // Seed for the farthest-point sampler's first point.
  uint32_t seed = 0;
};

void to_json(nlohmann::json& j, const PreprocessParams& p);
// Missing keys keep their defaults; wrong types throw nlohmann::json
// exceptions (use ParamsFromJson for a Status).
void from_json(const nlohmann::json& j, PreprocessParams& p);
// Status-returning parse: INVALID_ARGUMENT on wrong types, num_points < 1 or
// crop_min > crop_max.
absl::StatusOr<PreprocessParams> ParamsFromJson(const nlohmann::json& j);

// Keeps the finite points inside [min, max] (inclusive), in input order.
PointMatrix CropBox(const PointMatrix& points, const Eigen::Vector3f& min,
                    const Eigen::Vector3f& max);

// pcl::VoxelGrid: one centroid per occupied voxel of size `leaf` (metres).
// Output order is PCL's (sorted by voxel index), which is deterministic.
PointMatrix VoxelDownsample(const PointMatrix& points, float leaf);

// Exactly `n` points. More than n in: pcl::FarthestPointSampling with `seed`.
// Fewer than n in: every input point once, then points repeated in a
// seed-shuffled order until n (so duplicates carry no new information, like
// PointNet's usual padding). REQUIRES: points non-empty, n >= 1.
absl::StatusOr<PointMatrix> FarthestPointSample(const PointMatrix& points,
                                                int n, uint32_t seed);

// CropBox → VoxelDownsample → FarthestPointSample. FAILED_PRECONDITION when
// nothing is left after the crop (caller decides: e.g. treat the camera as a
// missing sensor), INVALID_ARGUMENT for bad params.
absl::StatusOr<PointMatrix> Preprocess(const PointMatrix& points,
                                       const PreprocessParams& params);

}  // namespace mdf::pointcloud

#endif  // MDF_COMMON_POINTCLOUD_PREPROCESS_H_
