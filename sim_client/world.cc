#include "sim_client/world.h"

#include <cmath>
#include <utility>

#include "BulletCollision/BroadphaseCollision/btDbvtBroadphase.h"
#include "BulletCollision/CollisionDispatch/btCollisionDispatcher.h"
#include "BulletCollision/CollisionDispatch/btDefaultCollisionConfiguration.h"
#include "BulletCollision/CollisionShapes/btBoxShape.h"
#include "BulletCollision/CollisionShapes/btCompoundShape.h"
#include "BulletCollision/CollisionShapes/btCylinderShape.h"
#include "BulletDynamics/Featherstone/btMultiBody.h"
#include "BulletDynamics/Featherstone/btMultiBodyConstraintSolver.h"
#include "BulletDynamics/Featherstone/btMultiBodyDynamicsWorld.h"
#include "BulletDynamics/Featherstone/btMultiBodyJointFeedback.h"
#include "BulletDynamics/Featherstone/btMultiBodyJointLimitConstraint.h"
#include "BulletDynamics/Featherstone/btMultiBodyLinkCollider.h"
#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "sim_client/iiwa_model.h"

namespace mdf::sim {
namespace {

constexpr double kGravity = 9.81;
constexpr int kToolLink = kIiwaDof;     // bullet link index of the tool
constexpr int kPegLink = kIiwaDof + 1;  // bullet link index of the peg
constexpr int kNumLinks = kIiwaDof + 2;

// Collision groups: the arm and tool only touch static scenery; the
// distractor touches nothing (it is for the camera only).
constexpr int kGroupStatic = 1;
constexpr int kGroupArm = 2;
constexpr int kGroupTool = 4;
constexpr int kGroupDistractor = 8;

// Tool geometry in the tool (= sensor = flange) frame, z along the tool axis.
constexpr double kSensorRadius = 0.035;
constexpr double kSensorHeight = 0.030;
constexpr double kGripperHalf[3] = {0.03, 0.02, 0.02};
constexpr double kGripperBottom = kSensorHeight + 2 * kGripperHalf[2];

constexpr double kShapeMargin = 0.0005;

btVector3 Bt(const Eigen::Vector3d& v) {
  return btVector3(v.x(), v.y(), v.z());
}
btVector3 Bt(const std::array<double, 3>& v) {
  return btVector3(v[0], v[1], v[2]);
}
Eigen::Vector3d Eig(const btVector3& v) { return {v.x(), v.y(), v.z()}; }
Eigen::Matrix3d Eig(const btMatrix3x3& m) {
  Eigen::Matrix3d r;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) r(i, j) = m[i][j];
  return r;
}
Eigen::Isometry3d Eig(const btTransform& t) {
  Eigen::Isometry3d e = Eigen::Isometry3d::Identity();
  e.linear() = Eig(t.getBasis());
  e.translation() = Eig(t.getOrigin());
  return e;
}
btTransform Bt(const Eigen::Isometry3d& e) {
  btMatrix3x3 m;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) m[i][j] = e.linear()(i, j);
  return btTransform(m, Bt(Eigen::Vector3d(e.translation())));
}

// URDF rpy (fixed axes: R = Rz(y)·Ry(p)·Rx(r)).
btQuaternion Rpy(const std::array<double, 3>& rpy) {
  btQuaternion q;
  q.setEulerZYX(rpy[2], rpy[1], rpy[0]);
  return q;
}

// Solid box / cylinder inertia diagonals about their centres.
Eigen::Vector3d BoxInertia(double m, const double h[3]) {
  const double x = 2 * h[0], y = 2 * h[1], z = 2 * h[2];
  return {m * (y * y + z * z) / 12, m * (x * x + z * z) / 12,
          m * (x * x + y * y) / 12};
}
Eigen::Vector3d CylinderInertia(double m, double r, double len) {
  const double t = m * (3 * r * r + len * len) / 12;
  return {t, t, 0.5 * m * r * r};
}

}  // namespace

void to_json(nlohmann::json& j, const WorldConfig& c) {
  j = nlohmann::json{{"physics_dt", c.physics_dt},
                     {"solver_iterations", c.solver_iterations},
                     {"erp2", c.erp2},
                     {"friction", c.friction},
                     {"peg_diameter", c.peg_diameter},
                     {"peg_length", c.peg_length},
                     {"peg_mass", c.peg_mass},
                     {"peg_protrusion", c.peg_protrusion},
                     {"hole_clearance", c.hole_clearance},
                     {"hole_depth", c.hole_depth},
                     {"fixture_size", c.fixture_size},
                     {"fixture_floor", c.fixture_floor},
                     {"hole_segments", c.hole_segments},
                     {"sensor_mass", c.sensor_mass},
                     {"gripper_mass", c.gripper_mass},
                     {"robot", "kuka_iiwa14_r820"}};
}

struct World::Impl {
  // Declaration order = construction order; the destructor detaches
  // everything from the world explicitly before members go away.
  btDefaultCollisionConfiguration collision_config;
  btCollisionDispatcher dispatcher{&collision_config};
  btDbvtBroadphase broadphase;
  btMultiBodyConstraintSolver solver;
  std::unique_ptr<btMultiBodyDynamicsWorld> world;
  std::vector<std::unique_ptr<btCollisionShape>> shapes;
  std::unique_ptr<btMultiBody> body;
  std::vector<std::unique_ptr<btMultiBodyLinkCollider>> colliders;
  std::vector<std::unique_ptr<btMultiBodyJointLimitConstraint>> limits;
  std::vector<std::unique_ptr<btCollisionObject>> statics;
  btMultiBodyJointFeedback sensor_feedback;
  btCollisionObject* fixture = nullptr;  // owned by `statics`
  Eigen::Vector3d external_force = Eigen::Vector3d::Zero();
  double tcp_offset = 0.0;  // TCP along tool z from the flange
  btAlignedObjectArray<btQuaternion> scratch_q;
  btAlignedObjectArray<btVector3> scratch_m;

  Impl() {
    world = std::make_unique<btMultiBodyDynamicsWorld>(
        &dispatcher, &broadphase, &solver, &collision_config);
  }
  ~Impl() {
    for (auto& c : limits) world->removeMultiBodyConstraint(c.get());
    for (auto& o : statics) world->removeCollisionObject(o.get());
    for (auto& c : colliders) world->removeCollisionObject(c.get());
    if (body) world->removeMultiBody(body.get());
  }

  template <typename Shape, typename... Args>
  Shape* MakeShape(Args&&... args) {
    auto s = std::make_unique<Shape>(std::forward<Args>(args)...);
    Shape* raw = s.get();
    shapes.push_back(std::move(s));
    return raw;
  }

  void UpdateKinematics() {
    body->forwardKinematics(scratch_q, scratch_m);
    body->updateCollisionObjectWorldTransforms(scratch_q, scratch_m);
  }

  // World-frame joint axis and pivot of revolute link j.
  Eigen::Vector3d Axis(int j) const {
    const auto& l = body->getLink(j);
    return Eig(l.m_cachedWorldTransform.getBasis() * l.getAxisTop(0));
  }
  Eigen::Vector3d Pivot(int j) const {
    const auto& l = body->getLink(j);
    return Eig(l.m_cachedWorldTransform.getOrigin() -
               l.m_cachedWorldTransform.getBasis() * l.m_dVector);
  }
  Eigen::Vector3d Com(int l) const {
    return Eig(body->getLink(l).m_cachedWorldTransform.getOrigin());
  }
  // Geometric Jacobian of a world point fixed to link `link`.
  Matrix67d PointJacobian(int link, const Eigen::Vector3d& p) const {
    Matrix67d jac = Matrix67d::Zero();
    for (int j = 0; j < kIiwaDof && j <= link; ++j) {
      const Eigen::Vector3d a = Axis(j);
      jac.block<3, 1>(0, j) = a.cross(p - Pivot(j));
      jac.block<3, 1>(3, j) = a;
    }
    return jac;
  }
};

World::World(const WorldConfig& config, const WorldLayout& layout)
    : config_(config), layout_(layout), impl_(std::make_unique<Impl>()) {}

World::~World() = default;

absl::StatusOr<std::unique_ptr<World>> World::Create(
    const WorldConfig& config, const WorldLayout& layout) {
  if (config.physics_dt <= 0 || config.physics_dt > 1.0 / 500) {
    return absl::InvalidArgumentError(absl::StrCat(
        "physics_dt must be in (0, 1/500] s, got ", config.physics_dt));
  }
  if (config.hole_clearance <= 0) {
    return absl::InvalidArgumentError("hole_clearance must be > 0");
  }
  if (config.peg_protrusion >= config.peg_length ||
      config.peg_protrusion <= 0) {
    return absl::InvalidArgumentError(
        "peg_protrusion must be in (0, peg_length)");
  }
  if (config.hole_segments < 8) {
    return absl::InvalidArgumentError("hole_segments must be >= 8");
  }
  const double r_hole = 0.5 * (config.peg_diameter + config.hole_clearance);
  if (r_hole + 0.004 > 0.02 || config.fixture_size < 0.07) {
    return absl::InvalidArgumentError(
        "hole too large for the fixture (bore radius must be < 16 mm, "
        "fixture_size >= 70 mm)");
  }
  std::unique_ptr<World> w(new World(config, layout));
  if (absl::Status s = w->Build(); !s.ok()) return s;
  return w;
}

absl::Status World::Build() {
  Impl& m = *impl_;
  btMultiBodyDynamicsWorld& world = *m.world;
  world.setGravity(btVector3(0, 0, -kGravity));
  btContactSolverInfo& info = world.getSolverInfo();
  info.m_numIterations = config_.solver_iterations;
  info.m_erp2 = config_.erp2;
  info.m_frictionERP = 0.2;
  info.m_linearSlop = 1e-5;
  info.m_warmstartingFactor = 0.1;
  info.m_leastSquaresResidualThreshold = 1e-7;
  info.m_minimumSolverBatchSize = 0;
  info.m_jointFeedbackInWorldSpace = true;
  info.m_jointFeedbackInJointFrame = true;

  // ---- Robot ----
  const IiwaLink& base = kIiwaLinks[0];
  m.body = std::make_unique<btMultiBody>(kNumLinks, base.mass, Bt(base.inertia),
                                         /*fixedBase=*/true,
                                         /*canSleep=*/false);
  btMultiBody& mb = *m.body;
  mb.setBaseWorldTransform(
      btTransform(btQuaternion::getIdentity(), Bt(base.com)));
  for (int j = 0; j < kIiwaDof; ++j) {
    const IiwaJoint& joint = kIiwaJoints[j];
    const IiwaLink& parent = kIiwaLinks[j];
    const IiwaLink& child = kIiwaLinks[j + 1];
    // URDF → btMultiBody with translation-only inertial frames
    // (sim_anchors.md §1.2): rotParentToThis = R_parent_joint⁻¹.
    mb.setupRevolute(j, child.mass, Bt(child.inertia), j - 1,
                     Rpy(joint.rpy).inverse(), btVector3(0, 0, 1),
                     Bt(joint.xyz) - Bt(parent.com), Bt(child.com),
                     /*disableParentCollision=*/true);
  }
  // Tool: F/T sensor plate (cylinder) + gripper block, fixed at the flange.
  const double m_s = config_.sensor_mass, m_g = config_.gripper_mass;
  const double z_s = 0.5 * kSensorHeight;
  const double z_g = kSensorHeight + kGripperHalf[2];
  const double tool_com_z = (m_s * z_s + m_g * z_g) / (m_s + m_g);
  Eigen::Vector3d tool_inertia =
      CylinderInertia(m_s, kSensorRadius, kSensorHeight) +
      BoxInertia(m_g, kGripperHalf);
  tool_inertia.x() +=
      m_s * std::pow(z_s - tool_com_z, 2) + m_g * std::pow(z_g - tool_com_z, 2);
  tool_inertia.y() +=
      m_s * std::pow(z_s - tool_com_z, 2) + m_g * std::pow(z_g - tool_com_z, 2);
  const IiwaLink& l7 = kIiwaLinks[7];
  mb.setupFixed(kToolLink, m_s + m_g, Bt(tool_inertia), kIiwaDof - 1,
                btQuaternion::getIdentity(),
                btVector3(0, 0, kIiwaFlangeOffset) - Bt(l7.com),
                btVector3(0, 0, tool_com_z));
  // Peg: centre below the gripper, offset in hand.
  const double peg_center_z =
      kGripperBottom + config_.peg_protrusion - 0.5 * config_.peg_length;
  const double r_peg = 0.5 * config_.peg_diameter;
  mb.setupFixed(
      kPegLink, config_.peg_mass,
      Bt(CylinderInertia(config_.peg_mass, r_peg, config_.peg_length)),
      kToolLink, btQuaternion::getIdentity(),
      btVector3(layout_.peg_offset.x(), layout_.peg_offset.y(),
                peg_center_z - tool_com_z),
      btVector3(0, 0, 0));
  m.tcp_offset = kGripperBottom + config_.peg_protrusion;
  mb.setHasSelfCollision(false);
  mb.setLinearDamping(0);
  mb.setAngularDamping(0);
  mb.finalizeMultiDof();
  for (int j = 0; j < kIiwaDof; ++j) mb.setJointPos(j, layout_.q0[j]);
  mb.getLink(kToolLink).m_jointFeedback = &m.sensor_feedback;
  world.addMultiBody(&mb);
  m.UpdateKinematics();

  // Colliders. Each link's shape lives in its COM frame.
  auto add_collider = [&](int link, btCollisionShape* shape, int group,
                          int mask) {
    auto col = std::make_unique<btMultiBodyLinkCollider>(&mb, link);
    col->setCollisionShape(shape);
    col->setFriction(config_.friction);
    const btTransform tr = link < 0 ? mb.getBaseWorldTransform()
                                    : mb.getLink(link).m_cachedWorldTransform;
    col->setWorldTransform(tr);
    world.addCollisionObject(col.get(), group, mask);
    col->setUserIndex(link == kPegLink    ? kSegPeg
                      : link == kToolLink ? kSegTool
                                          : kSegArm);
    if (link < 0) {
      mb.setBaseCollider(col.get());
    } else {
      mb.getLink(link).m_collider = col.get();
    }
    m.colliders.push_back(std::move(col));
  };
  for (int l = 0; l <= kIiwaDof; ++l) {
    const IiwaLink& link = kIiwaLinks[l];
    const CylinderGeom& g = link.collision;
    auto* cyl = m.MakeShape<btCylinderShapeZ>(
        btVector3(g.radius, g.radius, 0.5 * g.length));
    cyl->setMargin(0.001);
    auto* compound = m.MakeShape<btCompoundShape>();
    compound->addChildShape(btTransform(Rpy(g.rpy), Bt(g.xyz) - Bt(link.com)),
                            cyl);
    const bool is_base = l == 0;
    // The base never needs contacts (static vs static), but a non-zero mask
    // keeps it visible to camera rays.
    add_collider(l - 1, compound, is_base ? kGroupStatic : kGroupArm,
                 is_base ? kGroupDistractor : kGroupStatic);
  }
  {
    auto* plate = m.MakeShape<btCylinderShapeZ>(
        btVector3(kSensorRadius, kSensorRadius, 0.5 * kSensorHeight));
    plate->setMargin(kShapeMargin);
    auto* grip = m.MakeShape<btBoxShape>(
        btVector3(kGripperHalf[0], kGripperHalf[1], kGripperHalf[2]));
    grip->setMargin(kShapeMargin);
    auto* tool = m.MakeShape<btCompoundShape>();
    tool->addChildShape(btTransform(btQuaternion::getIdentity(),
                                    btVector3(0, 0, z_s - tool_com_z)),
                        plate);
    tool->addChildShape(btTransform(btQuaternion::getIdentity(),
                                    btVector3(0, 0, z_g - tool_com_z)),
                        grip);
    add_collider(kToolLink, tool, kGroupTool, kGroupStatic);
    auto* peg = m.MakeShape<btCylinderShapeZ>(
        btVector3(r_peg, r_peg, 0.5 * config_.peg_length));
    peg->setMargin(kShapeMargin);
    add_collider(kPegLink, peg, kGroupTool, kGroupStatic);
  }
  for (int j = 0; j < kIiwaDof; ++j) {
    auto lim = std::make_unique<btMultiBodyJointLimitConstraint>(
        &mb, j, kIiwaJoints[j].lower, kIiwaJoints[j].upper);
    world.addMultiBodyConstraint(lim.get());
    m.limits.push_back(std::move(lim));
  }

  // ---- Table: top surface at z = 0 ----
  auto add_static = [&](btCollisionShape* shape, const btTransform& tr,
                        int group, int mask, int segment) {
    auto obj = std::make_unique<btCollisionObject>();
    obj->setUserIndex(segment);
    obj->setCollisionShape(shape);
    obj->setWorldTransform(tr);
    obj->setFriction(config_.friction);
    world.addCollisionObject(obj.get(), group, mask);
    btCollisionObject* raw = obj.get();
    m.statics.push_back(std::move(obj));
    return raw;
  };
  auto* table = m.MakeShape<btBoxShape>(btVector3(0.6, 0.7, 0.05));
  table->setMargin(kShapeMargin);
  add_static(
      table,
      btTransform(btQuaternion::getIdentity(), btVector3(0.45, 0, -0.05)),
      kGroupStatic, kGroupArm | kGroupTool, kSegTable);

  // ---- Hole fixture: compound of boxes in the hole frame (origin at the
  // entrance centre, z up). Bore = inscribed N-gon whose faces lie exactly at
  // the hole radius; an outer square frame and a floor close the block.
  const double depth = config_.hole_depth;
  const double r_hole = 0.5 * hole_diameter();
  const double half = 0.5 * config_.fixture_size;
  const double a = 0.02;            // inner half-size of the square frame
  const double ring_outer = 0.030;  // > a·√2: the ring fills the corners
  auto* fixture = m.MakeShape<btCompoundShape>();
  auto add_box = [&](const btVector3& h, const btTransform& tr) {
    auto* b = m.MakeShape<btBoxShape>(h);
    b->setMargin(std::min(kShapeMargin, 0.5 * h.minAxis() * 0.5));
    fixture->addChildShape(tr, b);
  };
  const btQuaternion id = btQuaternion::getIdentity();
  add_box(
      btVector3(half, half, 0.5 * config_.fixture_floor),
      btTransform(id, btVector3(0, 0, -depth - 0.5 * config_.fixture_floor)));
  const double frame_w = 0.5 * (half - a);
  for (int s : {-1, 1}) {
    add_box(btVector3(half, frame_w, 0.5 * depth),
            btTransform(id, btVector3(0, s * (a + frame_w), -0.5 * depth)));
    add_box(btVector3(frame_w, a, 0.5 * depth),
            btTransform(id, btVector3(s * (a + frame_w), 0, -0.5 * depth)));
  }
  const int n = config_.hole_segments;
  const double t = ring_outer - r_hole;
  const double w = 1.05 * 2 * ring_outer * std::tan(M_PI / n);
  for (int i = 0; i < n; ++i) {
    const double th = 2 * M_PI * i / n;
    const double rc = r_hole + 0.5 * t;
    add_box(btVector3(0.5 * t, 0.5 * w, 0.5 * depth),
            btTransform(
                btQuaternion(btVector3(0, 0, 1), th),
                btVector3(rc * std::cos(th), rc * std::sin(th), -0.5 * depth)));
  }
  layout_.hole_top.z() = fixture_height();
  m.fixture = add_static(fixture, Bt(HoleFrame()), kGroupStatic,
                         kGroupArm | kGroupTool, kSegFixture);
  return absl::OkStatus();
}

void World::Step(const Vector7d& tau) {
  Impl& m = *impl_;
  btMultiBody& mb = *m.body;
  for (int j = 0; j < kIiwaDof; ++j) {
    // URDF viscous damping is not simulated by Bullet; apply it here.
    const double t = tau[j] - kIiwaJoints[j].damping * mb.getJointVel(j);
    const btVector3 ta = t * Bt(m.Axis(j));
    mb.addLinkTorque(j, ta);
    if (j == 0) {
      mb.addBaseTorque(-ta);
    } else {
      mb.addLinkTorque(j - 1, -ta);
    }
  }
  if (!m.external_force.isZero()) {
    const Eigen::Vector3d p = TcpPose().translation();
    mb.addLinkForce(kToolLink, Bt(m.external_force));
    mb.addLinkTorque(
        kToolLink,
        Bt(Eigen::Vector3d((p - m.Com(kToolLink)).cross(m.external_force))));
  }
  m.world->stepSimulation(config_.physics_dt, 0, config_.physics_dt);
  m.UpdateKinematics();
  time_ += config_.physics_dt;
}

Vector7d World::q() const {
  Vector7d q;
  for (int j = 0; j < kIiwaDof; ++j) q[j] = impl_->body->getJointPos(j);
  return q;
}

Vector7d World::qd() const {
  Vector7d v;
  for (int j = 0; j < kIiwaDof; ++j) v[j] = impl_->body->getJointVel(j);
  return v;
}

void World::SetJointPositions(const Vector7d& q) {
  for (int j = 0; j < kIiwaDof; ++j) {
    impl_->body->setJointPos(j, q[j]);
    impl_->body->setJointVel(j, 0);
  }
  impl_->UpdateKinematics();
}

Eigen::Isometry3d World::SensorPose() const {
  const auto& l = impl_->body->getLink(kToolLink);
  Eigen::Isometry3d com = Eig(l.m_cachedWorldTransform);
  // Tool link frame = COM frame shifted back along z by the COM offset.
  return com * Eigen::Translation3d(-Eig(l.m_dVector));
}

Eigen::Isometry3d World::TcpPose() const {
  return SensorPose() * Eigen::Translation3d(0, 0, impl_->tcp_offset);
}

Eigen::Isometry3d World::PegTipPose() const {
  const auto& l = impl_->body->getLink(kPegLink);
  return Eig(l.m_cachedWorldTransform) *
         Eigen::Translation3d(0, 0, 0.5 * config_.peg_length);
}

Matrix67d World::TcpJacobian() const {
  return impl_->PointJacobian(kToolLink, TcpPose().translation());
}

Matrix7d World::MassMatrix() const {
  const Impl& m = *impl_;
  Matrix7d mass = Matrix7d::Zero();
  for (int l = 0; l < kNumLinks; ++l) {
    const Matrix67d jac = m.PointJacobian(l, m.Com(l));
    const Eigen::Matrix3d r =
        Eig(m.body->getLink(l).m_cachedWorldTransform.getBasis());
    const Eigen::Matrix3d inertia =
        r * Eig(m.body->getLinkInertia(l)).asDiagonal() * r.transpose();
    mass += m.body->getLinkMass(l) * jac.topRows<3>().transpose() *
                jac.topRows<3>() +
            jac.bottomRows<3>().transpose() * inertia * jac.bottomRows<3>();
  }
  return mass;
}

Vector7d World::GravityTorques() const {
  const Impl& m = *impl_;
  Vector7d tau = Vector7d::Zero();
  const Eigen::Vector3d up(0, 0, kGravity);
  for (int l = 0; l < kNumLinks; ++l) {
    const Matrix67d jac = m.PointJacobian(l, m.Com(l));
    tau += jac.topRows<3>().transpose() * (m.body->getLinkMass(l) * up);
  }
  return tau;
}

Vector6d World::SensorWrench() const {
  const btSpatialForceVector& f = impl_->sensor_feedback.m_reactionForces;
  // Feedback = wrench the flange exerts on the tool subtree (world frame,
  // moment about the joint pivot = sensor origin); the sensor reports the
  // opposite, the load, in its own frame.
  const Eigen::Matrix3d rt = SensorPose().linear().transpose();
  Vector6d w;
  w.head<3>() = -(rt * Eig(f.getLinear()));
  w.tail<3>() = -(rt * Eig(f.getAngular()));
  return w;
}

Eigen::Vector3d World::ToolContactForce() const {
  const Impl& m = *impl_;
  const btCollisionObject* tool = m.body->getLink(kToolLink).m_collider;
  const btCollisionObject* peg = m.body->getLink(kPegLink).m_collider;
  Eigen::Vector3d total = Eigen::Vector3d::Zero();
  const btDispatcher& d = m.dispatcher;
  for (int i = 0; i < d.getNumManifolds(); ++i) {
    const btPersistentManifold* man =
        const_cast<btDispatcher&>(d).getManifoldByIndexInternal(i);
    const bool a = man->getBody0() == tool || man->getBody0() == peg;
    const bool b = man->getBody1() == tool || man->getBody1() == peg;
    if (a == b) continue;
    for (int k = 0; k < man->getNumContacts(); ++k) {
      const btManifoldPoint& pt = man->getContactPoint(k);
      // The normal points from body 1 to body 0: the impulse pushes body 0.
      const btVector3 f =
          pt.m_normalWorldOnB * pt.getAppliedImpulse() +
          pt.m_lateralFrictionDir1 * pt.m_appliedImpulseLateral1 +
          pt.m_lateralFrictionDir2 * pt.m_appliedImpulseLateral2;
      total += (a ? 1.0 : -1.0) * Eig(f) / config_.physics_dt;
    }
  }
  return total;
}

void World::SetExternalTcpForce(const Eigen::Vector3d& force) {
  impl_->external_force = force;
}

int World::AddDistractorBox(const Eigen::Vector3d& half_extents,
                            const Eigen::Isometry3d& pose) {
  Impl& m = *impl_;
  auto* box = m.MakeShape<btBoxShape>(Bt(half_extents));
  box->setMargin(kShapeMargin);
  auto obj = std::make_unique<btCollisionObject>();
  obj->setCollisionShape(box);
  obj->setWorldTransform(Bt(pose));
  obj->setUserIndex(kSegDistractor);
  // Mask = own group only: no contact with anything, still hit by rays.
  m.world->addCollisionObject(obj.get(), kGroupDistractor, kGroupDistractor);
  m.statics.push_back(std::move(obj));
  return static_cast<int>(m.statics.size()) - 1;
}

const btCollisionWorld& World::collision_world() const { return *impl_->world; }

Eigen::Isometry3d World::HoleFrame() const {
  Eigen::Isometry3d f = Eigen::Isometry3d::Identity();
  f.translation() = layout_.hole_top;
  f.linear() =
      Eigen::AngleAxisd(layout_.hole_yaw, Eigen::Vector3d::UnitZ()).matrix();
  return f;
}

const btCollisionObject* World::peg_object() const {
  return impl_->body->getLink(kPegLink).m_collider;
}
const btCollisionObject* World::fixture_object() const {
  return impl_->fixture;
}

}  // namespace mdf::sim
