#include "sim_client/anomaly_injection.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <numeric>

#include "absl/strings/str_cat.h"
#include "sim_client/offline_eval.h"

namespace mdf::sim {
namespace {

constexpr double kShiftPatchFraction = 0.25;

struct KindInfo {
  AnomalyKind kind;
  const char* name;
  const char* modality;
  const char* unit;
  int duration;
};

constexpr KindInfo kKinds[] = {
    {AnomalyKind::kWrenchStep, "wrench_step", "wrench", "sigma", 3},
    {AnomalyKind::kWrenchDrift, "wrench_drift", "wrench", "sigma", 5},
    {AnomalyKind::kCloudOutliers, "cloud_outliers", "pcd_partial", "%", 1},
    {AnomalyKind::kCloudShift, "cloud_shift", "pcd_partial", "mm", 1},
    {AnomalyKind::kCloudOcclusion, "cloud_occlusion", "pcd_partial", "%", 1},
    {AnomalyKind::kStaleCloud, "stale_cloud", "pcd_partial", "frames", 1},
    {AnomalyKind::kProprioGlitch, "proprio_glitch", "proprio", "sigma", 1},
};

const KindInfo& Info(AnomalyKind kind) {
  for (const KindInfo& k : kKinds) {
    if (k.kind == kind) return k;
  }
  return kKinds[0];  // unreachable: every enumerator is listed
}

std::array<double, 6> AxisStd(const std::array<double, 6>& sum,
                              const std::array<double, 6>& sq, double n) {
  std::array<double, 6> sd;
  for (int k = 0; k < 6; ++k) {
    const double mean = n > 0 ? sum[k] / n : 0.0;
    const double var = n > 1 ? sq[k] / n - mean * mean : 0.0;
    sd[k] = std::max(1e-6, std::sqrt(std::max(0.0, var)));
  }
  return sd;
}

// Indices of the k points nearest to `centre` (centre included).
std::vector<int> Nearest(const pointcloud::PointMatrix& cloud, int centre,
                         int k) {
  const int n = static_cast<int>(cloud.rows());
  std::vector<float> d(n);
  for (int i = 0; i < n; ++i) {
    d[i] = (cloud.row(i) - cloud.row(centre)).squaredNorm();
  }
  std::vector<int> order(n);
  std::iota(order.begin(), order.end(), 0);
  k = std::clamp(k, 0, n);
  std::partial_sort(order.begin(), order.begin() + k, order.end(),
                    [&](int a, int b) { return d[a] < d[b]; });
  order.resize(k);
  return order;
}

double Signed(std::mt19937_64& rng) { return rng() % 2 == 0 ? 1.0 : -1.0; }

// Contact as the closed loop senses it (ClosedLoopOptions::contact_force_n):
// the force moved more than `threshold` from its reading at the episode's
// first frame (the tare: the tool's weight).
bool InContact(const float* force, const float* tare, double threshold) {
  const double dx = force[0] - tare[0], dy = force[1] - tare[1],
               dz = force[2] - tare[2];
  return std::sqrt(dx * dx + dy * dy + dz * dz) > threshold;
}

// Step or drift on one force axis; returns the injection record.
Injection InjectWrench(AnomalyKind kind, double magnitude, int onset,
                       const EpisodeRecord& episode,
                       const NominalScales& scales,
                       std::vector<mdf::v1::Frame>& frames,
                       std::mt19937_64& rng) {
  Injection inj;
  inj.kind = kind;
  inj.magnitude = magnitude;
  inj.axis = static_cast<int>(rng() % 3);
  const mdf::v1::Wrench& w0 = frames[onset].wrench();
  const float f[3] = {w0.fx(), w0.fy(), w0.fz()};
  inj.contact = InContact(f, episode.wrench.data(), scales.contact_force_n);
  const double sigma = inj.contact ? scales.wrench_contact_std[inj.axis]
                                   : scales.wrench_free_std[inj.axis];
  inj.amount = Signed(rng) * magnitude * sigma;
  const int duration = AnomalyDuration(kind);
  for (int j = 0; j < duration; ++j) {
    const double a = kind == AnomalyKind::kWrenchStep
                         ? inj.amount
                         : inj.amount * (j + 1) / duration;
    mdf::v1::Wrench* w = frames[onset + j].mutable_wrench();
    if (inj.axis == 0) w->set_fx(static_cast<float>(w->fx() + a));
    if (inj.axis == 1) w->set_fy(static_cast<float>(w->fy() + a));
    if (inj.axis == 2) w->set_fz(static_cast<float>(w->fz() + a));
    inj.frames.push_back(onset + j);
  }
  return inj;
}

}  // namespace

const std::vector<AnomalyKind>& AllAnomalyKinds() {
  static const std::vector<AnomalyKind> kAll = [] {
    std::vector<AnomalyKind> v;
    for (const KindInfo& k : kKinds) v.push_back(k.kind);
    return v;
  }();
  return kAll;
}

std::string AnomalyKindName(AnomalyKind kind) { return Info(kind).name; }
std::string AnomalyModality(AnomalyKind kind) { return Info(kind).modality; }
std::string AnomalyUnit(AnomalyKind kind) { return Info(kind).unit; }
int AnomalyDuration(AnomalyKind kind) { return Info(kind).duration; }

bool FrameInContact(const EpisodeRecord& episode, int frame, double threshold) {
  return InContact(episode.wrench.data() + static_cast<size_t>(frame) * 6,
                   episode.wrench.data(), threshold);
}

absl::StatusOr<AnomalyKind> ParseAnomalyKind(const std::string& name) {
  for (const KindInfo& k : kKinds) {
    if (name == k.name) return k.kind;
  }
  return absl::InvalidArgumentError(
      absl::StrCat("unknown anomaly kind '", name, "'"));
}

NominalScales ComputeNominalScales(const std::vector<EpisodeRecord>& episodes,
                                   double contact_force_n) {
  NominalScales s;
  s.contact_force_n = contact_force_n;
  std::array<double, 6> free_sum{}, free_sq{}, con_sum{}, con_sq{};
  std::array<double, kProprioDim> p_sum{}, p_sq{};
  double n_free = 0, n_contact = 0, n_all = 0;
  for (const EpisodeRecord& e : episodes) {
    for (int i = 0; i < e.length; ++i) {
      const float* w = e.wrench.data() + static_cast<size_t>(i) * 6;
      const bool contact = InContact(w, e.wrench.data(), contact_force_n);
      auto& sum = contact ? con_sum : free_sum;
      auto& sq = contact ? con_sq : free_sq;
      for (int k = 0; k < 6; ++k) {
        sum[k] += w[k];
        sq[k] += static_cast<double>(w[k]) * w[k];
      }
      (contact ? n_contact : n_free) += 1;
      const float* p = e.proprio.data() + static_cast<size_t>(i) * kProprioDim;
      for (int k = 0; k < kProprioDim; ++k) {
        p_sum[k] += p[k];
        p_sq[k] += static_cast<double>(p[k]) * p[k];
      }
      n_all += 1;
    }
  }
  s.wrench_free_std = AxisStd(free_sum, free_sq, n_free);
  s.wrench_contact_std = AxisStd(con_sum, con_sq, n_contact);
  for (int k = 0; k < kProprioDim; ++k) {
    const double mean = n_all > 0 ? p_sum[k] / n_all : 0.0;
    const double var = n_all > 1 ? p_sq[k] / n_all - mean * mean : 0.0;
    s.proprio_std[k] = std::max(1e-6, std::sqrt(std::max(0.0, var)));
  }
  s.free_frames = static_cast<int>(n_free);
  s.contact_frames = static_cast<int>(n_contact);
  return s;
}

pointcloud::PointMatrix CloudFromWire(const mdf::v1::PointCloud& cloud) {
  const int n = static_cast<int>(cloud.xyz().size() / (3 * sizeof(float)));
  pointcloud::PointMatrix m(n, 3);
  std::memcpy(m.data(), cloud.xyz().data(),
              static_cast<size_t>(n) * 3 * sizeof(float));
  return m;
}

void CloudToWire(const pointcloud::PointMatrix& cloud,
                 mdf::v1::PointCloud* out) {
  out->set_num_points(static_cast<uint32_t>(cloud.rows()));
  out->set_frame_id("base");
  out->set_xyz(reinterpret_cast<const char*>(cloud.data()),
               static_cast<size_t>(cloud.rows()) * 3 * sizeof(float));
}

void ShiftCloudPatch(pointcloud::PointMatrix& cloud, int centre,
                     double patch_fraction, const Eigen::RowVector3f& offset) {
  const int k = static_cast<int>(std::lround(patch_fraction * cloud.rows()));
  for (int i : Nearest(cloud, centre, k)) cloud.row(i) += offset;
}

int OccludeCloudPatch(pointcloud::PointMatrix& cloud, int centre,
                      double fraction, std::mt19937_64& rng) {
  const int n = static_cast<int>(cloud.rows());
  if (n < 2) return 0;
  const int k =
      std::clamp(static_cast<int>(std::lround(fraction * n)), 0, n - 1);
  const std::vector<int> removed = Nearest(cloud, centre, k);
  std::vector<uint8_t> gone(n, 0);
  for (int i : removed) gone[i] = 1;
  std::vector<int> kept;
  for (int i = 0; i < n; ++i) {
    if (!gone[i]) kept.push_back(i);
  }
  const pointcloud::PointMatrix original = cloud;
  for (int i : removed) {
    cloud.row(i) = original.row(kept[rng() % kept.size()]);
  }
  return k;
}

absl::StatusOr<Injection> InjectAnomaly(AnomalyKind kind, double magnitude,
                                        int onset, const EpisodeRecord& episode,
                                        int start, const NominalScales& scales,
                                        std::vector<mdf::v1::Frame>& frames,
                                        std::mt19937_64& rng) {
  const int T = static_cast<int>(frames.size());
  if (onset < 0 || onset + AnomalyDuration(kind) > T) {
    return absl::InvalidArgumentError(
        absl::StrCat(AnomalyKindName(kind), ": onset ", onset,
                     " does not fit a window of ", T, " frames"));
  }
  const std::string modality = AnomalyModality(kind);
  mdf::v1::Frame& f = frames[onset];
  if ((modality == "pcd_partial" && f.pcd_partial().num_points() == 0) ||
      (modality == "wrench" && !f.has_wrench()) ||
      (modality == "proprio" && f.proprio().values_size() != kProprioDim)) {
    return absl::InvalidArgumentError(
        absl::StrCat("frame ", onset, " carries no ", modality));
  }
  if (kind == AnomalyKind::kWrenchStep || kind == AnomalyKind::kWrenchDrift) {
    return InjectWrench(kind, magnitude, onset, episode, scales, frames, rng);
  }
  Injection inj;
  inj.kind = kind;
  inj.magnitude = magnitude;
  inj.frames = {onset};
  if (kind == AnomalyKind::kProprioGlitch) {
    inj.axis = static_cast<int>(rng() % kProprioDim);
    inj.amount = Signed(rng) * magnitude * scales.proprio_std[inj.axis];
    f.mutable_proprio()->set_values(
        inj.axis,
        static_cast<float>(f.proprio().values(inj.axis) + inj.amount));
    return inj;
  }
  if (kind == AnomalyKind::kCloudOutliers) {
    InjectCloudOutliers(f, magnitude / 100.0, rng);
    inj.amount = std::lround(magnitude / 100.0 * f.pcd_partial().num_points());
    return inj;
  }
  if (kind == AnomalyKind::kStaleCloud) {
    // The camera delivered an old frame again: the cloud recorded `age`
    // frames before this one (the episode's first frame at the earliest).
    const int age = static_cast<int>(std::lround(magnitude));
    const int source = std::max(0, start + onset - age);
    const int n = episode.num_points;
    pointcloud::PointMatrix old(n, 3);
    std::memcpy(
        old.data(),
        episode.pcd_partial.data() + static_cast<size_t>(source) * n * 3,
        static_cast<size_t>(n) * 3 * sizeof(float));
    CloudToWire(old, f.mutable_pcd_partial());
    inj.amount = start + onset - source;
    return inj;
  }
  pointcloud::PointMatrix cloud = CloudFromWire(f.pcd_partial());
  const int centre = static_cast<int>(rng() % cloud.rows());
  if (kind == AnomalyKind::kCloudShift) {
    std::normal_distribution<float> g(0.0f, 1.0f);
    Eigen::RowVector3f dir(g(rng), g(rng), g(rng));
    dir /= std::max(1e-6f, dir.norm());
    inj.amount = magnitude * 1e-3;
    ShiftCloudPatch(cloud, centre, kShiftPatchFraction,
                    dir * static_cast<float>(inj.amount));
  } else {
    inj.amount = OccludeCloudPatch(cloud, centre, magnitude / 100.0, rng);
  }
  CloudToWire(cloud, f.mutable_pcd_partial());
  return inj;
}

}  // namespace mdf::sim
