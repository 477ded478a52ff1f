#include "model/train/synth.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <numbers>
#include <random>
#include <vector>

#include "absl/strings/str_cat.h"
#include "common/status_macros.h"

namespace mdf::train {
namespace {

using Vec3 = std::array<double, 3>;

// ---------------------------------------------------------------- constants
constexpr double kControlDt = 0.1;  // 10 Hz.
constexpr int kSubsteps = 50;       // 500 Hz physics.
constexpr double kPegHalfWidth = 0.02;
constexpr double kPegHalfHeight = 0.04;
constexpr double kPegMass = 0.5;
constexpr double kGraspStiffness = 400.0;  // N/m.
constexpr double kGraspDamping = 20.0;     // N·s/m.
constexpr double kContactStiffness = 5000.0;
constexpr double kContactDamping = 30.0;
constexpr double kFriction = 0.3;
constexpr double kHoleX = 0.5, kHoleY = 0.0;
constexpr double kHoleHalfWidth = 0.025;
constexpr double kHoleDepth = 0.05;
constexpr double kHoverZ = 0.10;  // EE height above the hole before descent.
constexpr double kMaxSlip = 0.012;
constexpr Vec3 kCamera = {0.8, 0.0, 0.4};
constexpr double kForceNoise = 0.05, kTorqueNoise = 0.002;
constexpr double kCloudNoise = 0.002;
constexpr int kFixturePoints = 192;  // Of num_points; the rest on the peg.
// Controller.
constexpr double kMaxStep = 0.01;      // m per control period.
constexpr double kMaxYawStep = 0.1;    // rad per control period.
constexpr double kContactForce = 2.0;  // N: "in contact".
// EE heights: with the peg pressed on the table the EE sits at ≈ 0.08 m
// (2·half height) minus the grasp spring's give (≤ 15 mm at 6 N), on the hole
// floor at ≈ 0.03 m; in free motion the peg's bottom is below the table top
// (so inside the hole) once the EE is below 0.079 m.
constexpr double kOnFloorEeZ = 0.055;
constexpr double kInHoleEeZ = 0.079;

// Deterministic uniform / normal draws (std:: distributions are
// implementation-defined; datasets should not depend on the library).
class Rng {
 public:
  explicit Rng(uint64_t seed) : engine_(seed) {}
  double Uniform() { return (engine_() >> 11) * 0x1.0p-53; }
  double Uniform(double lo, double hi) { return lo + (hi - lo) * Uniform(); }
  double Normal() {
    const double u1 = std::max(Uniform(), 1e-300), u2 = Uniform();
    return std::sqrt(-2.0 * std::log(u1)) *
           std::cos(2.0 * std::numbers::pi * u2);
  }
  int Index(int n) { return std::min(n - 1, static_cast<int>(Uniform() * n)); }

 private:
  std::mt19937_64 engine_;
};

double Clamp(double v, double lim) { return std::clamp(v, -lim, lim); }

// The 7 "joint angles": a fixed smooth, invertible-looking function of the EE
// pose, standing in for IK so proprio has the real robot's 16 dims.
void JointAngles(const Vec3& e, double yaw, float* q) {
  static constexpr double kA[7][4] = {
      {1.2, -0.7, 2.0, 0.1}, {-0.5, 1.5, 1.1, 0.3},  {0.9, 0.4, -1.6, -0.2},
      {2.1, 0.2, 0.7, 0.5},  {-1.1, -0.9, 1.4, 0.0}, {0.3, 1.8, -0.4, 0.8},
      {0.0, 0.0, 0.5, 1.0}};
  static constexpr double kB[7] = {0.1, -0.4, 0.7, 0.2, -0.3, 0.5, 0.0};
  const double in[4] = {e[0] - kHoleX, e[1] - kHoleY, e[2], yaw};
  for (int j = 0; j < 7; ++j) {
    double s = kB[j];
    for (int i = 0; i < 4; ++i) s += kA[j][i] * in[i];
    q[j] = static_cast<float>(1.5 * std::sin(s));
  }
}

void Proprio(const Vec3& e, double yaw, float* p) {
  p[0] = static_cast<float>(e[0]);
  p[1] = static_cast<float>(e[1]);
  p[2] = static_cast<float>(e[2]);
  // Rotation 6D: first two columns of Rz(yaw).
  const double c = std::cos(yaw), s = std::sin(yaw);
  const double r6[6] = {c, s, 0.0, -s, c, 0.0};
  for (int i = 0; i < 6; ++i) p[3 + i] = static_cast<float>(r6[i]);
  JointAngles(e, yaw, p + 9);
}

// Lateral half extent of the peg's footprint at this yaw.
double FootprintHalfWidth(double yaw) {
  return kPegHalfWidth * (std::abs(std::cos(yaw)) + std::abs(std::sin(yaw)));
}

struct PegState {
  Vec3 o;  // Peg centre.
  Vec3 v;  // Peg velocity.
};

// Contact force on the peg from table, hole floor and hole walls.
Vec3 ContactForce(const PegState& s, double yaw) {
  Vec3 f = {0.0, 0.0, 0.0};
  const double bottom = s.o[2] - kPegHalfHeight;
  const double dx = s.o[0] - kHoleX, dy = s.o[1] - kHoleY;
  const double free_half = kHoleHalfWidth - FootprintHalfWidth(yaw);
  // Inside the hole once the bottom is below the table top and the footprint
  // (with 2 mm of chamfer) fits the opening.
  const bool inside = bottom < 0.0 && std::abs(dx) < free_half + 0.002 &&
                      std::abs(dy) < free_half + 0.002;
  const bool over_hole = std::abs(dx) < free_half && std::abs(dy) < free_half;
  const double floor = (inside || over_hole) ? -kHoleDepth : 0.0;
  double normal = 0.0;
  if (bottom < floor) {
    normal = kContactStiffness * (floor - bottom) - kContactDamping * s.v[2];
    normal = std::max(normal, 0.0);
    f[2] += normal;
  }
  if (inside) {
    const double pen_x = std::abs(dx) - free_half;
    const double pen_y = std::abs(dy) - free_half;
    if (pen_x > 0) f[0] -= std::copysign(kContactStiffness * pen_x, dx);
    if (pen_y > 0) f[1] -= std::copysign(kContactStiffness * pen_y, dy);
  }
  if (normal > 0.0) {
    const double speed = std::hypot(s.v[0], s.v[1]);
    const double scale = kFriction * normal / std::max(speed, 0.005);
    f[0] -= scale * s.v[0];
    f[1] -= scale * s.v[1];
  }
  return f;
}

// Sensor reading: force and torque the peg exerts on the EE (base axes).
void Wrench(const Vec3& e, const Vec3& ee_vel, const PegState& s,
            const Vec3& slip, Rng& rng, float* w) {
  Vec3 f;
  for (int i = 0; i < 3; ++i) {
    const double rest = e[i] + slip[i] - (i == 2 ? kPegHalfHeight : 0.0);
    f[i] = kGraspStiffness * (s.o[i] - rest) +
           kGraspDamping * (s.v[i] - ee_vel[i]);
  }
  // Lever arm: from the sensor to the peg's bottom centre.
  const Vec3 r = {s.o[0] - e[0], s.o[1] - e[1], s.o[2] - kPegHalfHeight - e[2]};
  const Vec3 tau = {r[1] * f[2] - r[2] * f[1], r[2] * f[0] - r[0] * f[2],
                    r[0] * f[1] - r[1] * f[0]};
  for (int i = 0; i < 3; ++i) {
    w[i] = static_cast<float>(f[i] + kForceNoise * rng.Normal());
    w[3 + i] = static_cast<float>(tau[i] + kTorqueNoise * rng.Normal());
  }
}

// A point on the peg's surface: face index (0..5 = +x,-x,+y,-y,+z,-z) and
// uniform coordinates; area-weighted face choice.
struct SurfacePoint {
  Vec3 p;  // World.
  Vec3 n;  // World normal.
  int face;
};

SurfacePoint SamplePeg(const PegState& s, double yaw, Rng& rng) {
  const double ax = kPegHalfWidth, ay = kPegHalfWidth, az = kPegHalfHeight;
  const double side_x = ay * az, side_y = ax * az, cap = ax * ay;
  const double total = 2 * (side_x + side_y + cap);
  double u = rng.Uniform() * total;
  int face = 0;
  const double areas[6] = {side_x, side_x, side_y, side_y, cap, cap};
  while (face < 5 && u > areas[face]) u -= areas[face++];
  const double a = rng.Uniform(-1, 1), b = rng.Uniform(-1, 1);
  Vec3 local, normal;
  const double sign = (face % 2 == 0) ? 1.0 : -1.0;
  switch (face / 2) {
    case 0:
      local = {sign * ax, a * ay, b * az};
      normal = {sign, 0, 0};
      break;
    case 1:
      local = {a * ax, sign * ay, b * az};
      normal = {0, sign, 0};
      break;
    default:
      local = {a * ax, b * ay, sign * az};
      normal = {0, 0, sign};
      break;
  }
  const double c = std::cos(yaw), sn = std::sin(yaw);
  SurfacePoint out;
  out.p = {s.o[0] + c * local[0] - sn * local[1],
           s.o[1] + sn * local[0] + c * local[1], s.o[2] + local[2]};
  out.n = {c * normal[0] - sn * normal[1], sn * normal[0] + c * normal[1],
           normal[2]};
  out.face = face;
  return out;
}

// Table top around the hole (outside the opening), or, if `walls`, also the
// hole's inner walls.
Vec3 SampleFixture(Rng& rng, bool walls) {
  if (walls && rng.Uniform() < 0.3) {
    const int side = rng.Index(4);
    const double a = rng.Uniform(-kHoleHalfWidth, kHoleHalfWidth);
    const double z = rng.Uniform(-kHoleDepth, 0.0);
    const double sgn = side % 2 == 0 ? 1.0 : -1.0;
    if (side < 2) return {kHoleX + sgn * kHoleHalfWidth, kHoleY + a, z};
    return {kHoleX + a, kHoleY + sgn * kHoleHalfWidth, z};
  }
  while (true) {
    const double x = rng.Uniform(-0.06, 0.06), y = rng.Uniform(-0.06, 0.06);
    if (std::abs(x) > kHoleHalfWidth || std::abs(y) > kHoleHalfWidth) {
      return {kHoleX + x, kHoleY + y, 0.0};
    }
  }
}

void RenderClouds(const PegState& s, double yaw, int num_points, Rng& rng,
                  float* full, float* partial) {
  const int peg_points = num_points - kFixturePoints;
  auto put = [](float* dst, int i, const Vec3& p) {
    for (int k = 0; k < 3; ++k) dst[3 * i + k] = static_cast<float>(p[k]);
  };
  for (int i = 0; i < peg_points; ++i) put(full, i, SamplePeg(s, yaw, rng).p);
  for (int i = peg_points; i < num_points; ++i) {
    put(full, i, SampleFixture(rng, /*walls=*/true));
  }
  // Partial: faces facing the camera, top face hidden by the gripper, an
  // occluded blob half of the time.
  std::vector<Vec3> visible;
  const bool blob = rng.Uniform() < 0.5;
  const SurfacePoint blob_centre = SamplePeg(s, yaw, rng);
  for (int i = 0; i < 4 * peg_points; ++i) {
    const SurfacePoint sp = SamplePeg(s, yaw, rng);
    if (sp.face == 4) continue;
    double dot = 0;
    for (int k = 0; k < 3; ++k) dot += sp.n[k] * (kCamera[k] - sp.p[k]);
    if (dot <= 0) continue;
    if (blob) {
      double d2 = 0;
      for (int k = 0; k < 3; ++k) {
        d2 += (sp.p[k] - blob_centre.p[k]) * (sp.p[k] - blob_centre.p[k]);
      }
      if (d2 < 0.012 * 0.012) continue;
    }
    visible.push_back(sp.p);
  }
  if (visible.empty()) visible.push_back(s.o);
  for (int i = 0; i < num_points; ++i) {
    Vec3 p = i < peg_points ? visible[rng.Index(visible.size())]
                            : SampleFixture(rng, /*walls=*/false);
    for (int k = 0; k < 3; ++k) p[k] += kCloudNoise * rng.Normal();
    put(partial, i, p);
  }
}

}  // namespace

void ScriptedAction(const float* proprio, const float* wrench, float* action) {
  const double ex = proprio[0], ey = proprio[1], ez = proprio[2];
  const double yaw = std::atan2(proprio[4], proprio[3]);
  const double fx = wrench[0], fy = wrench[1], fz = wrench[2];
  const double tx = wrench[3], ty = wrench[4];
  double a[6] = {0, 0, 0, 0, 0, 0};
  a[5] = Clamp(-0.5 * yaw, kMaxYawStep);
  const double err_x = kHoleX - ex, err_y = kHoleY - ey;
  const double lever = 2 * kPegHalfHeight;
  if (fz > kContactForce && ez < kOnFloorEeZ) {
    // Peg resting on the hole's floor: hold.
  } else if (fz > kContactForce) {
    // Peg on the table beside the hole: the torque gives the slip offset
    // (τ_y = -lever·F_x - δ_x·F_z, τ_x = lever·F_y + δ_y·F_z); slide the peg
    // over the opening, keeping a light press.
    const double slip_x = -(ty + lever * fx) / fz;
    const double slip_y = (tx - lever * fy) / fz;
    a[0] = Clamp(0.6 * (err_x - slip_x), 0.004);
    a[1] = Clamp(0.6 * (err_y - slip_y), 0.004);
    a[2] = fz < 6.0 ? -0.002 : 0.0;
  } else if (ez < kInHoleEeZ) {
    // Peg inside the hole: straight down.
    a[2] = -0.008;
  } else if (std::hypot(err_x, err_y) > 0.003 || std::abs(yaw) > 0.05) {
    a[0] = Clamp(0.4 * err_x, kMaxStep);
    a[1] = Clamp(0.4 * err_y, kMaxStep);
    a[2] = Clamp(0.4 * (kHoverZ - ez), kMaxStep);
  } else {
    a[0] = 0.4 * err_x;
    a[1] = 0.4 * err_y;
    a[2] = -0.008;
  }
  for (int i = 0; i < 6; ++i) action[i] = static_cast<float>(a[i]);
}

nlohmann::json SynthEnvJson(const SynthOptions& o) {
  return {
      {"task", "synthetic_peg_insertion"},
      {"generator", "mdf_train synth (model/train/synth.h)"},
      {"control_rate_hz", 1.0 / kControlDt},
      {"physics_rate_hz", kSubsteps / kControlDt},
      {"episode_length", o.episode_length},
      {"seed", o.seed},
      {"camera",
       {{"position", {kCamera[0], kCamera[1], kCamera[2]}},
        {"num_points", o.num_points},
        {"noise_std_m", kCloudNoise}}},
      {"controller",
       {{"type", "scripted_torque_search"},
        {"action", "delta EE pose [dx,dy,dz,drx,dry,drz] per period (m, rad)"},
        {"max_step_m", kMaxStep}}},
      {"wrench_frame", "base axes at the wrist sensor"},
      {"hole",
       {{"center", {kHoleX, kHoleY, 0.0}},
        {"half_width", kHoleHalfWidth},
        {"depth", kHoleDepth}}},
  };
}

nlohmann::json SynthModalitiesJson(const SynthOptions& o) {
  return nlohmann::json::array({
      {{"name", "pcd_partial"},
       {"kind", "point_cloud"},
       {"key", "obs/pcd_partial"},
       {"shape", {o.num_points, 3}}},
      {{"name", "pcd_full"},
       {"kind", "point_cloud"},
       {"key", "obs/pcd_full"},
       {"shape", {o.num_points, 3}}},
      {{"name", "wrench"},
       {"kind", "vector"},
       {"key", "obs/wrench"},
       {"shape", {6}}},
      {{"name", "action"},
       {"kind", "vector"},
       {"key", "actions"},
       {"shape", {6}}},
      {{"name", "proprio"},
       {"kind", "vector"},
       {"key", "obs/proprio"},
       {"shape", {16}}},
      {{"name", "reward"},
       {"kind", "vector"},
       {"key", "rewards"},
       {"shape", {1}}},
  });
}

Episode GenerateSynthEpisode(const SynthOptions& options, int index) {
  Rng rng(options.seed * 0x9E3779B97F4A7C15ull + static_cast<uint64_t>(index));
  const int L = options.episode_length;
  const int N = options.num_points;
  Episode ep;
  ep.name = absl::StrCat("demo_", index);
  ep.num_samples = L;
  ep.seed = static_cast<int64_t>(options.seed) * 100000 + index;
  ep.obs["pcd_partial"] = {{L, N, 3}, std::vector<float>(size_t(L) * N * 3)};
  ep.obs["pcd_full"] = {{L, N, 3}, std::vector<float>(size_t(L) * N * 3)};
  ep.obs["wrench"] = {{L, 6}, std::vector<float>(size_t(L) * 6)};
  ep.obs["proprio"] = {{L, 16}, std::vector<float>(size_t(L) * 16)};
  ep.actions = {{L, 6}, std::vector<float>(size_t(L) * 6)};
  ep.rewards.resize(L);
  ep.dones.assign(L, 0);
  ep.dones[L - 1] = 1;

  Vec3 e = {kHoleX + rng.Uniform(-0.08, 0.08),
            kHoleY + rng.Uniform(-0.03, 0.03), rng.Uniform(0.11, 0.16)};
  double yaw = rng.Uniform(-0.5, 0.5);
  const Vec3 slip = {rng.Uniform(-kMaxSlip, kMaxSlip), 0.0, 0.0};
  PegState peg;
  peg.o = {e[0] + slip[0], e[1] + slip[1], e[2] - kPegHalfHeight};
  peg.v = {0, 0, 0};
  const Vec3 goal = {kHoleX, kHoleY, -kHoleDepth + kPegHalfHeight};
  auto dist = [&](const Vec3& p) {
    return std::sqrt((p[0] - goal[0]) * (p[0] - goal[0]) +
                     (p[1] - goal[1]) * (p[1] - goal[1]) +
                     (p[2] - goal[2]) * (p[2] - goal[2]));
  };
  const double d0 = std::max(dist(peg.o), 1e-3);
  Vec3 ee_vel = {0, 0, 0};
  bool success = false;
  for (int t = 0; t < L; ++t) {
    float* wrench = ep.obs["wrench"].data.data() + 6 * t;
    float* proprio = ep.obs["proprio"].data.data() + 16 * t;
    Wrench(e, ee_vel, peg, slip, rng, wrench);
    Proprio(e, yaw, proprio);
    RenderClouds(peg, yaw, N, rng,
                 ep.obs["pcd_full"].data.data() + size_t(t) * N * 3,
                 ep.obs["pcd_partial"].data.data() + size_t(t) * N * 3);
    const double progress = std::clamp(1.0 - dist(peg.o) / d0, 0.0, 1.0);
    ep.rewards[t] = static_cast<float>(progress);
    success = success || dist(peg.o) < 0.005;

    float* action = ep.actions.data.data() + 6 * t;
    ScriptedAction(proprio, wrench, action);
    // Execute: the EE moves linearly through the period; physics substeps.
    const double h = kControlDt / kSubsteps;
    for (int i = 0; i < 3; ++i) ee_vel[i] = action[i] / kControlDt;
    const double yaw_rate = action[5] / kControlDt;
    for (int k = 0; k < kSubsteps; ++k) {
      for (int i = 0; i < 3; ++i) e[i] += ee_vel[i] * h;
      yaw += yaw_rate * h;
      const Vec3 fc = ContactForce(peg, yaw);
      for (int i = 0; i < 3; ++i) {
        const double rest = e[i] + slip[i] - (i == 2 ? kPegHalfHeight : 0.0);
        const double spring = -kGraspStiffness * (peg.o[i] - rest) -
                              kGraspDamping * (peg.v[i] - ee_vel[i]);
        peg.v[i] += h * (spring + fc[i]) / kPegMass;
        peg.o[i] += h * peg.v[i];
      }
    }
  }
  ep.success = success;
  return ep;
}

absl::Status WriteSynthDataset(const std::string& path,
                               const SynthOptions& options) {
  if (options.num_episodes < 1 || options.episode_length < 2 ||
      options.num_points <= kFixturePoints) {
    return absl::InvalidArgumentError(absl::StrCat(
        "synth: need episodes >= 1, episode_length >= 2, num_points > ",
        kFixturePoints));
  }
  MDF_ASSIGN_OR_RETURN(auto writer, H5DatasetWriter::Create(
                                        path, SynthEnvJson(options).dump(),
                                        SynthModalitiesJson(options).dump()));
  const int num_valid =
      std::clamp(static_cast<int>(std::lround(options.valid_fraction *
                                              options.num_episodes)),
                 options.num_episodes > 1 ? 1 : 0, options.num_episodes - 1);
  std::vector<std::string> train, valid;
  for (int i = 0; i < options.num_episodes; ++i) {
    const Episode ep = GenerateSynthEpisode(options, i);
    MDF_RETURN_IF_ERROR(writer->WriteEpisode(ep));
    (i < options.num_episodes - num_valid ? train : valid).push_back(ep.name);
  }
  return writer->Close(train, valid);
}

}  // namespace mdf::train
