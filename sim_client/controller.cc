#include "sim_client/controller.h"

#include <algorithm>
#include <cmath>

#include "Eigen/Cholesky"
#include "Eigen/LU"
#include "sim_client/iiwa_model.h"

namespace mdf::sim {

void to_json(nlohmann::json& j, const ControllerGains& g) {
  j = nlohmann::json{{"type", "operational_space"},
                     {"kp_pos", g.kp_pos},
                     {"kp_rot", g.kp_rot},
                     {"damping_ratio", g.damping_ratio},
                     {"kp_null", g.kp_null},
                     {"kd_null", g.kd_null},
                     {"torque_limit_scale", g.torque_limit_scale}};
}

Eigen::Vector3d OrientationError(const Eigen::Quaterniond& target,
                                 const Eigen::Quaterniond& current) {
  Eigen::Quaterniond d = target * current.inverse();
  if (d.w() < 0) d.coeffs() = -d.coeffs();
  const Eigen::AngleAxisd aa(d.normalized());
  return aa.angle() * aa.axis();
}

Vector7d OscController::Compute(const World& world, const PoseTarget& target,
                                const Vector7d& q_null) const {
  const Eigen::Isometry3d tcp = world.TcpPose();
  const Matrix67d jac = world.TcpJacobian();
  const Matrix7d mass = world.MassMatrix();
  const Vector7d q = world.q();
  const Vector7d qd = world.qd();

  const Eigen::LLT<Matrix7d> llt(mass);
  const Eigen::Matrix<double, 7, 6> minv_jt = llt.solve(jac.transpose());
  const Eigen::Matrix<double, 6, 6> lambda_inv = jac * minv_jt;
  // Pseudo-inverse guard near singularities: damped inverse.
  const Eigen::Matrix<double, 6, 6> lambda =
      (lambda_inv + 1e-6 * Eigen::Matrix<double, 6, 6>::Identity()).inverse();

  Vector6d err;
  err.head<3>() = target.position - tcp.translation();
  err.tail<3>() =
      OrientationError(target.orientation, Eigen::Quaterniond(tcp.linear()));
  const Vector6d vel = jac * qd;
  const double kd_pos = 2.0 * gains_.damping_ratio * std::sqrt(gains_.kp_pos);
  const double kd_rot = 2.0 * gains_.damping_ratio * std::sqrt(gains_.kp_rot);
  Vector6d acc;
  acc.head<3>() = gains_.kp_pos * err.head<3>() - kd_pos * vel.head<3>();
  acc.tail<3>() = gains_.kp_rot * err.tail<3>() - kd_rot * vel.tail<3>();
  const Vector6d force = lambda * acc;

  // Null-space posture torque, projected so it does not disturb the TCP.
  const Eigen::Matrix<double, 7, 6> jbar = minv_jt * lambda;
  const Matrix7d null_proj =
      Matrix7d::Identity() - jac.transpose() * jbar.transpose();
  const Vector7d tau_null =
      null_proj *
      (mass * (gains_.kp_null * (q_null - q) - gains_.kd_null * qd));

  // The drives compensate the viscous joint friction (as the iiwa's joint
  // torque controller does), so the commanded impedance is what the TCP feels.
  Vector7d friction_comp;
  for (int j = 0; j < kIiwaDof; ++j) {
    friction_comp[j] = kIiwaJoints[j].damping * qd[j];
  }
  Vector7d tau = jac.transpose() * force + world.GravityTorques() + tau_null +
                 friction_comp;
  for (int j = 0; j < kIiwaDof; ++j) {
    const double lim = kIiwaJoints[j].effort * gains_.torque_limit_scale;
    tau[j] = std::clamp(tau[j], -lim, lim);
  }
  return tau;
}

}  // namespace mdf::sim
