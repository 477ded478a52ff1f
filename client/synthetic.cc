#include "client/synthetic.h"

#include <cmath>
#include <limits>
#include <random>
#include <string>

#include "Eigen/Geometry"

namespace mdf::client {
namespace {

mdf::v1::PointCloud Cloud(int n, std::mt19937_64& rng) {
  std::uniform_real_distribution<float> u(-0.05f, 0.05f);
  std::string bytes(static_cast<size_t>(n) * 12, '\0');
  float* xyz = reinterpret_cast<float*>(bytes.data());
  for (int i = 0; i < n; ++i) {
    xyz[3 * i + 0] = 0.5f + u(rng);
    xyz[3 * i + 1] = u(rng);
    xyz[3 * i + 2] = 0.2f + u(rng);
  }
  mdf::v1::PointCloud cloud;
  cloud.set_xyz(std::move(bytes));
  cloud.set_num_points(n);
  cloud.set_frame_id("base");
  return cloud;
}

Eigen::Vector3d Corner(const google::protobuf::RepeatedField<float>& v) {
  return v.size() == 3 ? Eigen::Vector3d(v[0], v[1], v[2])
                       : Eigen::Vector3d::Zero();
}

}  // namespace

mdf::v1::PointCloud SyntheticRawCloud(const mdf::v1::CloudPreprocessing& p,
                                      int num_points, uint64_t seed) {
  const Eigen::Vector3d lo = Corner(p.crop_min()), hi = Corner(p.crop_max());
  const Eigen::Vector3d size = hi - lo, centre = 0.5 * (lo + hi);
  // Camera beyond the +x/-y/+z corner, looking at the centre.
  const Eigen::Vector3d eye = hi + Eigen::Vector3d(0.2, -size.y() - 0.2, 0.1);
  const Eigen::Vector3d z = (centre - eye).normalized();
  const Eigen::Vector3d x = z.cross(Eigen::Vector3d::UnitZ()).normalized();
  Eigen::Isometry3d camera_to_base = Eigen::Isometry3d::Identity();
  camera_to_base.linear() << x, z.cross(x), z;
  camera_to_base.translation() = eye;
  const Eigen::Isometry3d to_camera = camera_to_base.inverse();

  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  std::string bytes(static_cast<size_t>(num_points) * 12, '\0');
  float* xyz = reinterpret_cast<float*>(bytes.data());
  for (int i = 0; i < num_points; ++i) {
    const double pick = u(rng), a = u(rng), b = u(rng);
    Eigen::Vector3d q;
    if (pick < 0.05) {
      q.setConstant(std::numeric_limits<double>::quiet_NaN());
    } else if (pick < 0.55) {  // A plane a third of the way up the box.
      q = lo + Eigen::Vector3d(a * size.x(), b * size.y(), size.z() / 3);
    } else if (pick < 0.75) {  // A wall across the box.
      q = lo + Eigen::Vector3d(size.x() / 2, a * size.y(), b * size.z());
    } else {  // Clutter beyond the box in x.
      q = hi + Eigen::Vector3d(0.05 + 0.3 * a, -b * size.y(), -0.5 * size.z());
    }
    const Eigen::Vector3f c = (to_camera * q).cast<float>();
    for (int k = 0; k < 3; ++k) xyz[3 * i + k] = c[k];
  }
  mdf::v1::PointCloud cloud;
  cloud.set_xyz(std::move(bytes));
  cloud.set_num_points(num_points);
  cloud.set_frame_id("synthetic_camera");
  mdf::v1::RigidTransform* t = cloud.mutable_camera_to_base();
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) t->add_rotation(camera_to_base.linear()(r, c));
  }
  for (int r = 0; r < 3; ++r) t->add_translation(eye[r]);
  return cloud;
}

mdf::v1::Frame SyntheticFrame(const mdf::v1::ModelInfo& info, int t,
                              uint64_t seed, bool with_full) {
  std::mt19937_64 rng(seed * 1000003u + static_cast<uint64_t>(t));
  std::normal_distribution<float> n(0.0f, 0.1f);
  mdf::v1::Frame frame;
  frame.set_frame_seq(static_cast<uint64_t>(t));
  for (const mdf::v1::ModalityInfo& m : info.modalities()) {
    const std::string& name = m.name();
    if (m.kind() == mdf::v1::MODALITY_KIND_POINT_CLOUD) {
      if (name == "pcd_partial") {
        *frame.mutable_pcd_partial() = Cloud(m.num_points(), rng);
      } else if (name == "pcd_full" && with_full) {
        *frame.mutable_pcd_full() = Cloud(m.num_points(), rng);
      }
      continue;
    }
    if (name == "action" && t == 0) continue;
    mdf::v1::Vector v;
    for (int i = 0; i < m.raw_dim(); ++i) v.add_values(n(rng));
    if (name == "wrench" && m.raw_dim() == 6) {
      mdf::v1::Wrench* w = frame.mutable_wrench();
      w->set_fx(v.values(0));
      w->set_fy(v.values(1));
      w->set_fz(v.values(2));
      w->set_tx(v.values(3));
      w->set_ty(v.values(4));
      w->set_tz(v.values(5));
    } else if (name == "proprio") {
      *frame.mutable_proprio() = v;
    } else if (name == "action") {
      *frame.mutable_action() = v;
    } else if (name == "reward" && m.raw_dim() == 1) {
      frame.set_reward(v.values(0));
    } else {
      mdf::v1::NamedVector* e = frame.add_extra();
      e->set_modality(name);
      *e->mutable_values() = v.values();
    }
  }
  return frame;
}

mdf::v1::Vector SyntheticAction(const mdf::v1::ModelInfo& info, int i) {
  mdf::v1::Vector v;
  for (const mdf::v1::ModalityInfo& m : info.modalities()) {
    if (m.name() != "action") continue;
    for (int d = 0; d < m.raw_dim(); ++d) v.add_values(0.001f * (i + d));
  }
  return v;
}

}  // namespace mdf::client
