#include "common/pointcloud/preprocess.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <memory>
#include <numeric>
#include <random>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "pcl/filters/farthest_point_sampling.h"
#include "pcl/filters/statistical_outlier_removal.h"
#include "pcl/filters/voxel_grid.h"
#include "pcl/point_cloud.h"
#include "pcl/point_types.h"

namespace mdf::pointcloud {
namespace {

using Cloud = pcl::PointCloud<pcl::PointXYZ>;

Cloud::Ptr ToPcl(const PointMatrix& points) {
  auto cloud = std::make_shared<Cloud>();
  cloud->resize(points.rows());
  for (Eigen::Index i = 0; i < points.rows(); ++i) {
    (*cloud)[i] = pcl::PointXYZ(points(i, 0), points(i, 1), points(i, 2));
  }
  cloud->width = static_cast<uint32_t>(points.rows());
  cloud->height = 1;  // Unorganized: PCL then searches with a k-d tree.
  cloud->is_dense = true;
  return cloud;
}

PointMatrix FromPcl(const Cloud& cloud) {
  PointMatrix out(static_cast<Eigen::Index>(cloud.size()), 3);
  for (size_t i = 0; i < cloud.size(); ++i) {
    out.row(static_cast<Eigen::Index>(i)) << cloud[i].x, cloud[i].y, cloud[i].z;
  }
  return out;
}

std::string Box(const Eigen::Vector3f& lo, const Eigen::Vector3f& hi) {
  return absl::StrFormat("[%g, %g] x [%g, %g] x [%g, %g] m", lo.x(), hi.x(),
                         lo.y(), hi.y(), lo.z(), hi.z());
}

}  // namespace

absl::Status CheckRigid(const Eigen::Isometry3d& camera_to_base,
                        double tolerance) {
  const Eigen::Matrix3d r = camera_to_base.linear();
  if (!r.allFinite() || !camera_to_base.translation().allFinite()) {
    return absl::InvalidArgumentError(
        "not a rigid transform: it has a NaN/Inf entry");
  }
  const double orth =
      (r.transpose() * r - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
  if (orth > tolerance) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "not a rigid transform: the rotation is not orthonormal "
        "(max |R^T R - I| = %.3g, tolerance %.1g)",
        orth, tolerance));
  }
  const double det = r.determinant();
  if (std::abs(det - 1.0) > tolerance) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "not a rigid transform: det R = %.6g, expected +1 (a reflection, "
        "not a rotation)",
        det));
  }
  return absl::OkStatus();
}

namespace {

// p_base = R p + t in double, rounded to float once: the one definition of
// the camera-to-base step (TransformPoints and the fused crop below).
inline Eigen::Vector3f Apply(const Eigen::Matrix3d& r, const Eigen::Vector3d& t,
                             const Eigen::Vector3f& p) {
  return (r * p.cast<double>() + t).cast<float>();
}

inline bool InBox(const Eigen::Vector3f& p, const Eigen::Vector3f& lo,
                  const Eigen::Vector3f& hi) {
  return p.allFinite() && (p.array() >= lo.array()).all() &&
         (p.array() <= hi.array()).all();
}

// [transform →] drop non-finite → crop, in one pass straight into a PCL
// cloud (no full-size temporaries: a raw cloud can hold 300 000 points).
Cloud::Ptr CropToPcl(const PointMatrix& points,
                     const Eigen::Isometry3d* transform,
                     const Eigen::Vector3f& lo, const Eigen::Vector3f& hi,
                     int64_t* finite) {
  auto cloud = std::make_shared<Cloud>();
  cloud->reserve(static_cast<size_t>(points.rows()));
  Eigen::Matrix3d r = Eigen::Matrix3d::Identity();
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
  if (transform != nullptr) {
    r = transform->linear();
    t = transform->translation();
  }
  int64_t n_finite = 0;
  for (Eigen::Index i = 0; i < points.rows(); ++i) {
    Eigen::Vector3f p = points.row(i).transpose();
    if (!p.allFinite()) continue;
    ++n_finite;
    if (transform != nullptr) p = Apply(r, t, p);
    if (InBox(p, lo, hi)) cloud->push_back(pcl::PointXYZ(p.x(), p.y(), p.z()));
  }
  cloud->width = static_cast<uint32_t>(cloud->size());
  cloud->height = 1;  // Unorganized: PCL then searches with a k-d tree.
  cloud->is_dense = true;
  if (finite != nullptr) *finite = n_finite;
  return cloud;
}

absl::StatusOr<Cloud::Ptr> VoxelGridPcl(const Cloud::Ptr& in, float leaf) {
  if (leaf <= 0.0f || in->empty()) return in;
  // pcl::VoxelGrid's own overflow test (voxel_grid.hpp), done first because
  // PCL answers it with a warning and the unfiltered cloud.
  Eigen::Vector3f lo = in->front().getVector3fMap(), hi = lo;
  for (const pcl::PointXYZ& p : *in) {
    lo = lo.cwiseMin(p.getVector3fMap());
    hi = hi.cwiseMax(p.getVector3fMap());
  }
  const float inverse = 1.0f / leaf;
  int64_t cells = 1;
  for (int k = 0; k < 3; ++k) {
    cells *= static_cast<int64_t>((hi[k] - lo[k]) * inverse) + 1;
    if (cells > std::numeric_limits<int32_t>::max()) {
      return absl::InvalidArgumentError(absl::StrCat(
          "voxel_size ", leaf, " m is too small for a cloud spanning ",
          Box(lo, hi), " (more than 2^31 voxels); crop it first"));
    }
  }
  pcl::VoxelGrid<pcl::PointXYZ> grid;
  grid.setInputCloud(in);
  grid.setLeafSize(leaf, leaf, leaf);
  auto out = std::make_shared<Cloud>();
  grid.filter(*out);
  return out;
}

Cloud::Ptr OutliersPcl(const Cloud::Ptr& in, int neighbors, float std_ratio) {
  // PCL reads neighbors + 1 search results per point without checking how
  // many it got, so small clouds are returned as they are.
  if (neighbors <= 0 || static_cast<int64_t>(in->size()) <= neighbors) {
    return in;
  }
  pcl::StatisticalOutlierRemoval<pcl::PointXYZ> sor;
  sor.setInputCloud(in);
  sor.setMeanK(neighbors);
  sor.setStddevMulThresh(std_ratio);
  auto out = std::make_shared<Cloud>();
  sor.filter(*out);
  return out;
}

absl::StatusOr<PointMatrix> FpsPcl(const Cloud::Ptr& in, int n, uint32_t seed) {
  if (n < 1) return absl::InvalidArgumentError("FarthestPointSample: n < 1");
  if (in->empty()) {
    return absl::FailedPreconditionError("FarthestPointSample: empty cloud");
  }
  const Cloud& cloud = *in;
  const Eigen::Index rows = static_cast<Eigen::Index>(cloud.size());
  PointMatrix out(n, 3);
  auto row = [&](Eigen::Index i, Eigen::Index from) {
    const pcl::PointXYZ& p = cloud[static_cast<size_t>(from)];
    out.row(i) << p.x, p.y, p.z;
  };
  if (rows <= n) {
    // Pad: all points once, then a seeded permutation cycled.
    std::vector<Eigen::Index> order(static_cast<size_t>(rows));
    std::iota(order.begin(), order.end(), Eigen::Index{0});
    std::mt19937 rng(seed);
    std::shuffle(order.begin(), order.end(), rng);
    for (Eigen::Index i = 0; i < n; ++i) {
      row(i, i < rows ? i : order[static_cast<size_t>((i - rows) % rows)]);
    }
    return out;
  }
  pcl::FarthestPointSampling<pcl::PointXYZ> fps;
  fps.setInputCloud(in);
  fps.setSample(static_cast<std::size_t>(n));
  fps.setSeed(seed);
  pcl::Indices indices;
  fps.filter(indices);
  if (static_cast<int>(indices.size()) != n) {
    return absl::InternalError(absl::StrCat("FarthestPointSample: PCL gave ",
                                            indices.size(), " of ", n));
  }
  for (int i = 0; i < n; ++i) row(i, indices[i]);
  return out;
}

absl::StatusOr<PointMatrix> Pipeline(const PointMatrix& points,
                                     const Eigen::Isometry3d* transform,
                                     const PreprocessParams& params,
                                     PreprocessStats* stats) {
  PreprocessStats local;
  PreprocessStats& s = stats != nullptr ? *stats : local;
  s = PreprocessStats{};
  s.input = points.rows();
  if (absl::Status v = ValidateParams(params); !v.ok()) return v;
  const Eigen::Vector3f crop_min(params.crop_min.data());
  const Eigen::Vector3f crop_max(params.crop_max.data());
  const Cloud::Ptr cropped =
      CropToPcl(points, transform, crop_min, crop_max, &s.finite);
  s.cropped = static_cast<int64_t>(cropped->size());
  if (s.finite == 0) {
    return absl::FailedPreconditionError(absl::StrCat(
        "no finite point (", s.input, " in, all with a NaN/Inf coordinate)"));
  }
  if (s.cropped < params.num_points) {
    return absl::FailedPreconditionError(absl::StrCat(
        s.cropped == 0 ? "no point" : absl::StrCat("only ", s.cropped), " of ",
        s.finite, " finite points inside the workspace crop box ",
        Box(crop_min, crop_max), " (base frame); at least ", params.num_points,
        " (the model's point count) are needed"));
  }
  absl::StatusOr<Cloud::Ptr> voxels = VoxelGridPcl(cropped, params.voxel_size);
  if (!voxels.ok()) return voxels.status();
  s.voxels = static_cast<int64_t>((*voxels)->size());
  const Cloud::Ptr inliers =
      OutliersPcl(*voxels, params.outlier_neighbors, params.outlier_std_ratio);
  s.inliers = static_cast<int64_t>(inliers->size());
  s.padded = s.inliers < params.num_points;
  return FpsPcl(inliers, params.num_points, params.seed);
}

}  // namespace

PointMatrix TransformPoints(const PointMatrix& points,
                            const Eigen::Isometry3d& transform) {
  const Eigen::Matrix3d r = transform.linear();
  const Eigen::Vector3d t = transform.translation();
  PointMatrix out(points.rows(), 3);
  for (Eigen::Index i = 0; i < points.rows(); ++i) {
    out.row(i) = Apply(r, t, points.row(i).transpose()).transpose();
  }
  return out;
}

PointMatrix CropBox(const PointMatrix& points, const Eigen::Vector3f& min,
                    const Eigen::Vector3f& max) {
  return FromPcl(*CropToPcl(points, nullptr, min, max, nullptr));
}

absl::StatusOr<PointMatrix> VoxelDownsample(const PointMatrix& points,
                                            float leaf) {
  if (leaf <= 0.0f || points.rows() == 0) return points;
  absl::StatusOr<Cloud::Ptr> out = VoxelGridPcl(ToPcl(points), leaf);
  if (!out.ok()) return out.status();
  return FromPcl(**out);
}

PointMatrix RemoveStatisticalOutliers(const PointMatrix& points, int neighbors,
                                      float std_ratio) {
  if (neighbors <= 0 || points.rows() <= neighbors) return points;
  return FromPcl(*OutliersPcl(ToPcl(points), neighbors, std_ratio));
}

absl::StatusOr<PointMatrix> FarthestPointSample(const PointMatrix& points,
                                                int n, uint32_t seed) {
  return FpsPcl(ToPcl(points), n, seed);
}

absl::StatusOr<PointMatrix> Preprocess(const PointMatrix& points,
                                       const PreprocessParams& params,
                                       PreprocessStats* stats) {
  return Pipeline(points, nullptr, params, stats);
}

absl::StatusOr<PointMatrix> PreprocessCameraCloud(
    const PointMatrix& camera_points, const Eigen::Isometry3d& camera_to_base,
    const PreprocessParams& params, PreprocessStats* stats) {
  if (stats != nullptr) {
    *stats = PreprocessStats{};
    stats->input = camera_points.rows();
  }
  if (absl::Status s = CheckRigid(camera_to_base); !s.ok()) {
    return absl::InvalidArgumentError(
        absl::StrCat("camera_to_base: ", s.message()));
  }
  return Pipeline(camera_points, &camera_to_base, params, stats);
}

}  // namespace mdf::pointcloud
