#include "sim_client/expert.h"

#include <algorithm>
#include <cmath>

#include "sim_client/controller.h"

namespace mdf::sim {

nlohmann::json ToJson(const ExpertConfig& c) {
  return {{"hole_noise_std", c.hole_noise_std},
          {"approach_height", c.approach_height},
          {"approach_step", c.approach_step},
          {"descend_step", c.descend_step},
          {"press_offset", c.press_offset},
          {"spiral_pitch", c.spiral_pitch},
          {"spiral_step", c.spiral_step},
          {"search_gain", c.search_gain},
          {"spiral_max_radius", c.spiral_max_radius},
          {"dart_noise_std", c.dart_noise_std},
          {"dart_kick_std", c.dart_kick_std}};
}

void Expert::Reset(const Cell& cell, uint64_t seed) {
  std::mt19937_64 rng(seed ^ 0x9e3779b97f4a7c15ull);
  std::normal_distribution<double> g(0.0, 1.0);
  const double lim = 2.5 * config_.hole_noise_std;
  const Eigen::Vector3d noise(
      std::clamp(config_.hole_noise_std * g(rng), -lim, lim),
      std::clamp(config_.hole_noise_std * g(rng), -lim, lim), 0.0);
  hole_estimate_ = cell.privileged().hole_frame.translation() + noise;
  phase_ = Phase::kApproach;
  spiral_angle_ = 0.0;
  stall_steps_ = 0;
  last_depth_ = -1.0;
}

Vector6d Expert::Act(const Cell& cell) {
  const PrivilegedState s = cell.privileged();
  const Eigen::Vector3d tip = s.peg_tip.translation();
  const double depth = hole_estimate_.z() - tip.z();  // > 0 below entrance
  Vector6d a = Vector6d::Zero();
  // Keep the tool vertical with its current yaw.
  const Eigen::Matrix3d r = s.tcp.linear();
  const double yaw = std::atan2(r(1, 0), r(0, 0));
  const Eigen::Quaterniond down(
      Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()) *
      Eigen::AngleAxisd(M_PI, Eigen::Vector3d::UnitX()));
  a.tail<3>() = OrientationError(down, Eigen::Quaterniond(r));
  const Eigen::Vector2d lateral = hole_estimate_.head<2>() - tip.head<2>();

  switch (phase_) {
    case Phase::kApproach: {
      const Eigen::Vector3d goal =
          hole_estimate_ + Eigen::Vector3d(0, 0, config_.approach_height);
      const Eigen::Vector3d to_goal = goal - tip;
      const double dist = to_goal.norm();
      a.head<3>() =
          dist > config_.approach_step
              ? Eigen::Vector3d(to_goal * (config_.approach_step / dist))
              : to_goal;
      if (dist < 0.0015) phase_ = Phase::kDescend;
      break;
    }
    case Phase::kDescend: {
      a.head<2>() = lateral;
      // Slow down near the entrance; press once at or below it.
      a.z() = depth < -0.004 ? -config_.descend_step : -config_.press_offset;
      if (depth > 0.002) {
        phase_ = Phase::kInsert;
      } else if (depth > -0.0015 && std::abs(depth - last_depth_) < 2e-4) {
        // Resting on the surface next to the hole: search.
        if (++stall_steps_ >= 2) phase_ = Phase::kSearch;
      }
      break;
    }
    case Phase::kSearch: {
      // Archimedean spiral r = pitch·θ/2π around the estimate, constant arc
      // step, pressing lightly so the peg drops in when it crosses the bore.
      const double rad =
          std::max(1e-4, config_.spiral_pitch * spiral_angle_ / (2 * M_PI));
      spiral_angle_ += config_.spiral_step / rad;
      const double rn = config_.spiral_pitch * spiral_angle_ / (2 * M_PI);
      const Eigen::Vector2d goal =
          hole_estimate_.head<2>() +
          rn *
              Eigen::Vector2d(std::cos(spiral_angle_), std::sin(spiral_angle_));
      // Friction on the surface makes the compliant TCP lag; over-drive the
      // lateral target so the tip actually follows the spiral.
      a.head<2>() = config_.search_gain * (goal - tip.head<2>());
      a.z() = -0.4 * config_.press_offset;
      if (depth > 0.002) phase_ = Phase::kInsert;
      if (rn > config_.spiral_max_radius) spiral_angle_ = 0.0;  // start over
      break;
    }
    case Phase::kInsert: {
      // In the bore: let the walls guide the peg, comply laterally.
      a.head<2>() = 0.2 * lateral;
      a.z() = -config_.press_offset;
      break;
    }
  }
  last_depth_ = depth;
  return a;
}

}  // namespace mdf::sim
