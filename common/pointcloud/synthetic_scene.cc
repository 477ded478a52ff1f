#include "common/pointcloud/synthetic_scene.h"

#include <limits>
#include <random>

namespace mdf::pointcloud {
namespace {

// Explicit mapping (not std::uniform_real_distribution) so the scene is the
// same with any standard library.
double Uniform(std::mt19937_64& rng, double lo, double hi) {
  return lo + (hi - lo) * (static_cast<double>(rng() >> 11) * 0x1.0p-53);
}

Eigen::Isometry3d LookAt(const Eigen::Vector3d& position,
                         const Eigen::Vector3d& target) {
  const Eigen::Vector3d z = (target - position).normalized();
  const Eigen::Vector3d x = z.cross(Eigen::Vector3d::UnitZ()).normalized();
  const Eigen::Vector3d y = z.cross(x);
  Eigen::Isometry3d t = Eigen::Isometry3d::Identity();
  t.linear().col(0) = x;
  t.linear().col(1) = y;
  t.linear().col(2) = z;
  t.translation() = position;
  return t;
}

}  // namespace

SyntheticScene MakeSyntheticScene(int64_t num_points, uint64_t seed,
                                  double nan_fraction) {
  SyntheticScene s;
  s.camera_to_base = LookAt({0.85, -0.30, 0.32}, {0.55, 0.0, 0.06});
  s.box_min = Eigen::Vector3f(0.51f, -0.02f, 0.0f);
  s.box_max = Eigen::Vector3f(0.59f, 0.06f, 0.05f);
  const Eigen::Vector3d lo = s.box_min.cast<double>();
  const Eigen::Vector3d hi = s.box_max.cast<double>();
  const Eigen::Isometry3d base_to_camera = s.camera_to_base.inverse();
  std::mt19937_64 rng(seed);
  s.camera_points.resize(num_points, 3);
  const float nan = std::numeric_limits<float>::quiet_NaN();
  for (int64_t i = 0; i < num_points; ++i) {
    const double pick = Uniform(rng, 0, 1);
    Eigen::Vector3d p;
    if (pick < nan_fraction) {
      s.camera_points.row(i) << nan, nan, nan;
      ++s.num_nan;
      continue;
    }
    const double u = Uniform(rng, 0, 1), v = Uniform(rng, 0, 1);
    if (pick < nan_fraction + 0.40) {
      // Box: top face (area 64 cm²) or one of the four sides (40 cm² each).
      const double face = Uniform(rng, 0, 64 + 4 * 40);
      if (face < 64) {
        p = {lo.x() + u * (hi.x() - lo.x()), lo.y() + v * (hi.y() - lo.y()),
             hi.z()};
      } else {
        const int side = static_cast<int>((face - 64) / 40) % 4;
        const double z = lo.z() + v * (hi.z() - lo.z());
        const double x = lo.x() + u * (hi.x() - lo.x());
        const double y = lo.y() + u * (hi.y() - lo.y());
        p = side == 0   ? Eigen::Vector3d(lo.x(), y, z)
            : side == 1 ? Eigen::Vector3d(hi.x(), y, z)
            : side == 2 ? Eigen::Vector3d(x, lo.y(), z)
                        : Eigen::Vector3d(x, hi.y(), z);
      }
    } else if (pick < nan_fraction + 0.70) {
      // Table top at z = 0, below the crop box.
      p = {0.2 + 0.8 * u, -0.5 + 1.0 * v, 0.0};
    } else if (pick < nan_fraction + 0.85) {
      // A second object beyond the workspace (x > 0.80).
      p = {0.85 + 0.10 * u, 0.32 + 0.10 * v, Uniform(rng, 0, 0.10)};
    } else {
      // The wall behind it.
      p = {1.2, -0.5 + 1.0 * u, 0.6 * v};
    }
    s.camera_points.row(i) = (base_to_camera * p).cast<float>().transpose();
  }
  return s;
}

PreprocessParams SyntheticSceneParams(int num_points) {
  PreprocessParams p;
  p.crop_min = {0.35f, -0.30f, 0.003f};
  p.crop_max = {0.80f, 0.30f, 0.30f};
  p.voxel_size = 0.004f;
  p.num_points = num_points;
  p.seed = 0;
  return p;
}

}  // namespace mdf::pointcloud
