#include "sim_client/world.h"

#include <cmath>
#include <random>

#include "common/status_matchers.h"
#include "gtest/gtest.h"
#include "sim_client/iiwa_model.h"

namespace mdf::sim {
namespace {

// Flange pose from the iiwa 14 R820 Denavit–Hartenberg parameters published
// by KUKA (d1 = 0.36, d3 = 0.42, d5 = 0.40, d7 = 0.126, a = 0, alternating
// ±90° twists): an independent description of the same arm.
Eigen::Isometry3d DhFlange(const Vector7d& q) {
  constexpr double d[7] = {0.36, 0, 0.42, 0, 0.40, 0, 0.126};
  constexpr double alpha[7] = {-kPi / 2, kPi / 2, kPi / 2, -kPi / 2,
                               -kPi / 2, kPi / 2, 0};
  Eigen::Isometry3d t = Eigen::Isometry3d::Identity();
  for (int i = 0; i < 7; ++i) {
    t = t * Eigen::AngleAxisd(q[i], Eigen::Vector3d::UnitZ()) *
        Eigen::Translation3d(0, 0, d[i]) *
        Eigen::AngleAxisd(alpha[i], Eigen::Vector3d::UnitX());
  }
  return t;
}

std::unique_ptr<World> MakeWorld(const Vector7d& q0) {
  WorldLayout layout;
  layout.q0 = q0;
  auto w = World::Create(WorldConfig{}, layout);
  EXPECT_THAT(w, mdf::testing::IsOk());
  return std::move(w).value();
}

Vector7d ReadyPose() {
  Vector7d q;
  q << 0, 0.6, 0, -1.6, 0, 0.95, 0;
  return q;
}

TEST(WorldKinematicsTest, FlangeAtZeroPoseIsStraightUp) {
  auto w = MakeWorld(Vector7d::Zero());
  const Eigen::Vector3d p = w->SensorPose().translation();
  EXPECT_NEAR(p.x(), 0.0, 1e-9);
  EXPECT_NEAR(p.y(), 0.0, 1e-9);
  EXPECT_NEAR(p.z(), 0.36 + 0.42 + 0.40 + 0.126, 1e-9);
}

TEST(WorldKinematicsTest, Joint2AtNinetyDegreesLaysTheArmAlongX) {
  Vector7d q = Vector7d::Zero();
  q[1] = kPi / 2;
  auto w = MakeWorld(q);
  const Eigen::Vector3d p = w->SensorPose().translation();
  EXPECT_NEAR(p.x(), 0.42 + 0.40 + 0.126, 1e-9);
  EXPECT_NEAR(p.y(), 0.0, 1e-9);
  EXPECT_NEAR(p.z(), 0.36, 1e-9);
}

TEST(WorldKinematicsTest, FlangeMatchesPublishedDhParametersAtRandomPoses) {
  auto w = MakeWorld(Vector7d::Zero());
  std::mt19937 rng(3);
  for (int trial = 0; trial < 20; ++trial) {
    Vector7d q;
    for (int j = 0; j < 7; ++j) {
      std::uniform_real_distribution<double> u(kIiwaJoints[j].lower,
                                               kIiwaJoints[j].upper);
      q[j] = u(rng);
    }
    w->SetJointPositions(q);
    const Eigen::Isometry3d dh = DhFlange(q);
    const Eigen::Isometry3d bt = w->SensorPose();
    EXPECT_LT((dh.translation() - bt.translation()).norm(), 1e-9)
        << "trial " << trial;
    // z axes (tool direction) must agree; x/y differ by a fixed DH twist.
    EXPECT_LT((dh.linear().col(2) - bt.linear().col(2)).norm(), 1e-9);
  }
}

TEST(WorldDynamicsTest, GravityTorquesHoldTheArm) {
  auto w = MakeWorld(ReadyPose());
  for (int i = 0; i < 1000; ++i) w->Step(w->GravityTorques());
  EXPECT_LT((w->q() - ReadyPose()).cwiseAbs().maxCoeff(), 1e-4);
}

TEST(WorldDynamicsTest, MassMatrixMatchesBulletForwardDynamics) {
  // Free fall from rest for one step: q̈ = M⁻¹(τ − g) ⇒ applying τ = g + M e_j
  // must accelerate only joint j, by 1 rad/s².
  for (int j = 0; j < 7; ++j) {
    auto w = MakeWorld(ReadyPose());
    const Matrix7d m = w->MassMatrix();
    const double dt = w->config().physics_dt;
    Vector7d tau = w->GravityTorques() + m.col(j) * 1.0;
    // Joint damping acts on velocity only (zero at rest).
    w->Step(tau);
    Vector7d expected = Vector7d::Zero();
    expected[j] = dt;
    EXPECT_LT((w->qd() - expected).cwiseAbs().maxCoeff(), 2e-2 * dt)
        << "joint " << j << " qd=" << w->qd().transpose();
  }
}

TEST(WorldSensorTest, ReadsToolAndPegWeightAtRestWhileTorquesApplied) {
  auto w = MakeWorld(ReadyPose());
  for (int i = 0; i < 500; ++i) w->Step(w->GravityTorques());
  const WorldConfig& c = w->config();
  const double weight = (c.sensor_mass + c.gripper_mass + c.peg_mass) * 9.81;
  const Vector6d wrench = w->SensorWrench();
  const Eigen::Vector3d f_world = w->SensorPose().linear() * wrench.head<3>();
  EXPECT_NEAR(f_world.z(), -weight, 0.01 * weight) << wrench.transpose();
  EXPECT_NEAR(f_world.x(), 0.0, 0.01 * weight);
  EXPECT_NEAR(f_world.y(), 0.0, 0.01 * weight);
}

TEST(WorldTest, RejectsTooLargeTimeStepAndNonPositiveClearance) {
  WorldConfig c;
  c.physics_dt = 0.01;
  EXPECT_THAT(World::Create(c, WorldLayout{}),
              mdf::testing::StatusIs(absl::StatusCode::kInvalidArgument));
  c = WorldConfig{};
  c.hole_clearance = 0;
  EXPECT_THAT(World::Create(c, WorldLayout{}),
              mdf::testing::StatusIs(absl::StatusCode::kInvalidArgument));
}

}  // namespace
}  // namespace mdf::sim
