#include "client/synthetic.h"

#include <random>
#include <string>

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

}  // namespace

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
