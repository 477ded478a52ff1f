// Operational-space (Khatib / robosuite OSC_POSE style) Cartesian impedance
// controller for the iiwa TCP, evaluated at every physics step:
//
//   F   = Λ(q) · (Kp ∘ e − Kd ∘ v)            e = [p* − p; log(R* Rᵀ)]
//   τ   = Jᵀ F + g(q) + b q̇ + Nᵀ M (kp_null (q_null − q) − kd_null q̇)
//         (b q̇: compensation of the viscous joint damping of the table)
//   N   = I − J̄ J,  J̄ = M⁻¹ Jᵀ Λ,  Λ = (J M⁻¹ Jᵀ)⁻¹
//   τ_i clipped to ±effort_i · torque_limit_scale
//
// Λ-weighting gives a configuration-independent closed-loop response
// (ωn = √kp); in quasi-static contact the TCP pushes with F = Λ Kp e, so a
// target below a surface acts as a bounded pressing force.
//
// Thread-safety: stateless apart from its gains; Compute() is const.
#ifndef MDF_SIM_CLIENT_CONTROLLER_H_
#define MDF_SIM_CLIENT_CONTROLLER_H_

#include "Eigen/Core"
#include "Eigen/Geometry"
#include "nlohmann/json.hpp"
#include "sim_client/world.h"

namespace mdf::sim {

struct ControllerGains {
  double kp_pos = 150.0;  // 1/s² (position), critically damped by default
  double kp_rot = 150.0;  // 1/s² (orientation)
  double damping_ratio = 1.0;
  double kp_null = 10.0;  // 1/s², joint-space posture in the null space
  double kd_null = 6.32;  // 1/s
  // Fraction of the iiwa's rated joint torques the controller may use.
  double torque_limit_scale = 1.0;
};

void to_json(nlohmann::json& j, const ControllerGains& g);

// TCP pose target in the world (= base) frame.
struct PoseTarget {
  Eigen::Vector3d position = Eigen::Vector3d::Zero();
  Eigen::Quaterniond orientation = Eigen::Quaterniond::Identity();
};

// Axis-angle error (rad) rotating `current` onto `target`, shortest path.
Eigen::Vector3d OrientationError(const Eigen::Quaterniond& target,
                                 const Eigen::Quaterniond& current);

class OscController {
 public:
  explicit OscController(const ControllerGains& gains) : gains_(gains) {}

  // Joint torques (N·m) for the current state of `world`. `q_null` is the
  // posture the null-space term pulls towards (usually the reset posture).
  Vector7d Compute(const World& world, const PoseTarget& target,
                   const Vector7d& q_null) const;

  const ControllerGains& gains() const { return gains_; }

 private:
  ControllerGains gains_;
};

}  // namespace mdf::sim

#endif  // MDF_SIM_CLIENT_CONTROLLER_H_
