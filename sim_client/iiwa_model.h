// KUKA LBR iiwa 14 R820: the one table of kinematics, inertia and limits the
// simulator builds the arm from (no URDF file: this table is the source of
// truth). Values are drake's iiwa14_primitive_collision.urdf (RobotLocomotion
// drake, manipulation/models/iiwa_description), which uses the published
// KUKA joint offsets (d1 = 0.36, d3 = 0.42, d5 = 0.40, flange 0.126 m) and
// the brochure torque/velocity limits. Collision geometry: drake's primitive
// cylinders for links 0–5, cylinders for links 6/7 (drake uses meshes there).
//
// Units: metres, kilograms, kg·m², radians, N·m, rad/s. Frames follow URDF:
// joint i connects link i-1 to link i; joint origin is given in the parent
// link frame; every joint rotates about its own z axis.
#ifndef MDF_SIM_CLIENT_IIWA_MODEL_H_
#define MDF_SIM_CLIENT_IIWA_MODEL_H_

#include <array>

namespace mdf::sim {

struct CylinderGeom {
  std::array<double, 3> xyz;  // cylinder centre in the link frame
  std::array<double, 3> rpy;  // URDF fixed-axis roll, pitch, yaw; axis = z
  double radius;
  double length;
};

struct IiwaLink {
  const char* name;
  double mass;
  std::array<double, 3> com;      // in the link frame
  std::array<double, 3> inertia;  // ixx, iyy, izz about the COM (diagonal)
  CylinderGeom collision;
};

struct IiwaJoint {
  const char* name;
  std::array<double, 3> xyz;  // origin in the parent link frame
  std::array<double, 3> rpy;
  double lower, upper;  // position limits (rad)
  double effort;        // torque limit (N·m)
  double velocity;      // velocity limit (rad/s)
  double damping;       // viscous joint damping (N·m·s/rad)
};

inline constexpr int kIiwaDof = 7;

// links[0] is the fixed base (iiwa_link_0); links[i] is moved by joints[i-1].
inline constexpr std::array<IiwaLink, 8> kIiwaLinks = {{
    {"iiwa_link_0",
     5.0,
     {-0.1, 0, 0.07},
     {0.05, 0.06, 0.03},
     {{-0.015, 0, 0.07}, {0, 0, 0}, 0.139, 0.17}},
    {"iiwa_link_1",
     5.76,
     {0, -0.03, 0.12},
     {0.033, 0.0333, 0.0123},
     {{0, -0.014, 0.14}, {0, 0, 0}, 0.101, 0.29}},
    {"iiwa_link_2",
     6.35,
     {0.0003, 0.059, 0.042},
     {0.0305, 0.0304, 0.011},
     {{0, 0.056, 0.035}, {1.570796326794897, 0, 0}, 0.101, 0.29}},
    {"iiwa_link_3",
     3.5,
     {0, 0.03, 0.13},
     {0.025, 0.0238, 0.0076},
     {{0, 0.025, 0.137}, {0, 0, 0}, 0.092, 0.29}},
    {"iiwa_link_4",
     3.5,
     {0, 0.067, 0.034},
     {0.017, 0.0164, 0.006},
     {{0, 0.056, 0.025}, {1.570796326794897, 0, 0}, 0.092, 0.25}},
    {"iiwa_link_5",
     3.5,
     {0.0001, 0.021, 0.076},
     {0.01, 0.0087, 0.00449},
     {{0, 0.03, 0.13}, {-0.3, 0, 0}, 0.07, 0.29}},
    {"iiwa_link_6",
     1.8,
     {0, 0.0006, 0.0004},
     {0.0049, 0.0047, 0.0036},
     {{0, 0, 0}, {0, 0, 0}, 0.07, 0.14}},
    {"iiwa_link_7",
     1.2,
     {0, 0, 0.02},
     {0.001, 0.001, 0.001},
     {{0, 0, 0.02}, {0, 0, 0}, 0.05, 0.05}},
}};

inline constexpr double kPi = 3.141592653589793;

inline constexpr std::array<IiwaJoint, kIiwaDof> kIiwaJoints = {{
    {"iiwa_joint_1",
     {0, 0, 0.1575},
     {0, 0, 0},
     -2.96705972839,
     2.96705972839,
     320,
     1.4835298641951802,
     0.5},
    {"iiwa_joint_2",
     {0, 0, 0.2025},
     {kPi / 2, 0, kPi},
     -2.09439510239,
     2.09439510239,
     320,
     1.4835298641951802,
     0.5},
    {"iiwa_joint_3",
     {0, 0.2045, 0},
     {kPi / 2, 0, kPi},
     -2.96705972839,
     2.96705972839,
     176,
     1.7453292519943295,
     0.5},
    {"iiwa_joint_4",
     {0, 0, 0.2155},
     {kPi / 2, 0, 0},
     -2.09439510239,
     2.09439510239,
     176,
     1.3089969389957472,
     0.5},
    {"iiwa_joint_5",
     {0, 0.1845, 0},
     {-kPi / 2, kPi, 0},
     -2.96705972839,
     2.96705972839,
     110,
     2.2689280275926285,
     0.5},
    {"iiwa_joint_6",
     {0, 0, 0.2155},
     {kPi / 2, 0, 0},
     -2.09439510239,
     2.09439510239,
     40,
     2.356194490192345,
     0.5},
    {"iiwa_joint_7",
     {0, 0.081, 0},
     {-kPi / 2, kPi, 0},
     -3.05432619099,
     3.05432619099,
     40,
     2.356194490192345,
     0.5},
}};

// Flange (iiwa_link_ee) origin in the link-7 frame, same orientation.
inline constexpr double kIiwaFlangeOffset = 0.045;

}  // namespace mdf::sim

#endif  // MDF_SIM_CLIENT_IIWA_MODEL_H_
