#include "common/pointcloud/preprocess.h"

#include <algorithm>
#include <cmath>
#include <numeric>
#include <random>
#include <vector>

#include "absl/strings/str_cat.h"
#include "pcl/filters/farthest_point_sampling.h"
#include "pcl/filters/voxel_grid.h"
#include "pcl/point_cloud.h"
#include "pcl/point_types.h"

namespace mdf::pointcloud {
namespace {

pcl::PointCloud<pcl::PointXYZ>::Ptr ToPcl(const PointMatrix& points) {
  auto cloud = std::make_shared<pcl::PointCloud<pcl::PointXYZ>>();
  cloud->resize(points.rows());
  for (Eigen::Index i = 0; i < points.rows(); ++i) {
    (*cloud)[i] = pcl::PointXYZ(points(i, 0), points(i, 1), points(i, 2));
  }
  cloud->width = static_cast<uint32_t>(points.rows());
  cloud->height = 1;
  cloud->is_dense = true;
  return cloud;
}

nlohmann::json Vec(const Eigen::Vector3f& v) { return {v.x(), v.y(), v.z()}; }

}  // namespace

void to_json(nlohmann::json& j, const PreprocessParams& p) {
  j = nlohmann::json{{"crop_min", Vec(p.crop_min)},
                     {"crop_max", Vec(p.crop_max)},
                     {"voxel_size", p.voxel_size},
                     {"num_points", p.num_points},
                     {"seed", p.seed}};
}

void from_json(const nlohmann::json& j, PreprocessParams& p) {
  auto vec = [&](const char* key, Eigen::Vector3f& out) {
    if (!j.contains(key)) return;
    const auto& a = j.at(key);
    if (!a.is_array() || a.size() != 3) {
      throw nlohmann::json::type_error::create(
          302, absl::StrCat(key, " must be an array of 3 numbers"), &a);
    }
    for (int i = 0; i < 3; ++i) out[i] = a.at(i).get<float>();
  };
  vec("crop_min", p.crop_min);
  vec("crop_max", p.crop_max);
  if (j.contains("voxel_size")) p.voxel_size = j.at("voxel_size").get<float>();
  if (j.contains("num_points")) p.num_points = j.at("num_points").get<int>();
  if (j.contains("seed")) p.seed = j.at("seed").get<uint32_t>();
}

absl::StatusOr<PreprocessParams> ParamsFromJson(const nlohmann::json& j) {
  PreprocessParams p;
  try {
    p = j.get<PreprocessParams>();
  } catch (const nlohmann::json::exception& e) {
    return absl::InvalidArgumentError(
        absl::StrCat("pointcloud params: ", e.what()));
  }
  if (p.num_points < 1) {
    return absl::InvalidArgumentError("pointcloud params: num_points < 1");
  }
  if ((p.crop_min.array() > p.crop_max.array()).any()) {
    return absl::InvalidArgumentError(
        "pointcloud params: crop_min > crop_max on some axis");
  }
  return p;
}

PointMatrix CropBox(const PointMatrix& points, const Eigen::Vector3f& min,
                    const Eigen::Vector3f& max) {
  std::vector<Eigen::Index> keep;
  keep.reserve(points.rows());
  for (Eigen::Index i = 0; i < points.rows(); ++i) {
    const Eigen::Vector3f p = points.row(i).transpose();
    if (p.allFinite() && (p.array() >= min.array()).all() &&
        (p.array() <= max.array()).all()) {
      keep.push_back(i);
    }
  }
  PointMatrix out(static_cast<Eigen::Index>(keep.size()), 3);
  for (size_t k = 0; k < keep.size(); ++k) {
    out.row(static_cast<Eigen::Index>(k)) = points.row(keep[k]);
  }
  return out;
}

PointMatrix VoxelDownsample(const PointMatrix& points, float leaf) {
  if (leaf <= 0.0f || points.rows() == 0) return points;
  pcl::VoxelGrid<pcl::PointXYZ> grid;
  grid.setInputCloud(ToPcl(points));
  grid.setLeafSize(leaf, leaf, leaf);
  pcl::PointCloud<pcl::PointXYZ> out;
  grid.filter(out);
  PointMatrix result(static_cast<Eigen::Index>(out.size()), 3);
  for (size_t i = 0; i < out.size(); ++i) {
    result.row(static_cast<Eigen::Index>(i)) << out[i].x, out[i].y, out[i].z;
  }
  return result;
}

absl::StatusOr<PointMatrix> FarthestPointSample(const PointMatrix& points,
                                                int n, uint32_t seed) {
  if (n < 1) return absl::InvalidArgumentError("FarthestPointSample: n < 1");
  if (points.rows() == 0) {
    return absl::FailedPreconditionError("FarthestPointSample: empty cloud");
  }
  const Eigen::Index rows = points.rows();
  PointMatrix out(n, 3);
  if (rows <= n) {
    // Pad: all points once, then a seeded permutation cycled.
    std::vector<Eigen::Index> order(static_cast<size_t>(rows));
    std::iota(order.begin(), order.end(), Eigen::Index{0});
    std::mt19937 rng(seed);
    std::shuffle(order.begin(), order.end(), rng);
    for (Eigen::Index i = 0; i < n; ++i) {
      out.row(i) =
          i < rows ? points.row(i)
                   : points.row(order[static_cast<size_t>((i - rows) % rows)]);
    }
    return out;
  }
  pcl::FarthestPointSampling<pcl::PointXYZ> fps;
  fps.setInputCloud(ToPcl(points));
  fps.setSample(static_cast<std::size_t>(n));
  fps.setSeed(seed);
  pcl::Indices indices;
  fps.filter(indices);
  if (static_cast<int>(indices.size()) != n) {
    return absl::InternalError(absl::StrCat("FarthestPointSample: PCL gave ",
                                            indices.size(), " of ", n));
  }
  for (int i = 0; i < n; ++i) out.row(i) = points.row(indices[i]);
  return out;
}

absl::StatusOr<PointMatrix> Preprocess(const PointMatrix& points,
                                       const PreprocessParams& params) {
  if (params.num_points < 1) {
    return absl::InvalidArgumentError("Preprocess: num_points < 1");
  }
  const PointMatrix cropped = CropBox(points, params.crop_min, params.crop_max);
  if (cropped.rows() == 0) {
    return absl::FailedPreconditionError(absl::StrCat(
        "Preprocess: no points inside the crop box (", points.rows(), " in)"));
  }
  return FarthestPointSample(VoxelDownsample(cropped, params.voxel_size),
                             params.num_points, params.seed);
}

}  // namespace mdf::pointcloud
