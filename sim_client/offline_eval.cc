#include "sim_client/offline_eval.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <map>
#include <utility>

#include "absl/strings/str_cat.h"
#include "common/status_macros.h"
#include "sim_client/closed_loop.h"
#include "sim_client/render.h"
#include "sim_client/world.h"

namespace mdf::sim {
namespace {

constexpr int kWrenchDim = 6;

void PackCloud(const float* xyz, int n, mdf::v1::PointCloud* out) {
  out->set_num_points(static_cast<uint32_t>(n));
  out->set_frame_id("base");
  out->set_xyz(reinterpret_cast<const char*>(xyz),
               static_cast<size_t>(n) * 3 * sizeof(float));
}

pointcloud::PointMatrix UnpackCloud(const mdf::v1::PointCloud& cloud) {
  const int n = static_cast<int>(cloud.xyz().size() / (3 * sizeof(float)));
  pointcloud::PointMatrix m(n, 3);
  std::memcpy(m.data(), cloud.xyz().data(),
              static_cast<size_t>(n) * 3 * sizeof(float));
  return m;
}

pointcloud::PointMatrix RecordCloud(const std::vector<float>& all, int index,
                                    int n) {
  pointcloud::PointMatrix m(n, 3);
  std::memcpy(m.data(), all.data() + static_cast<size_t>(index) * n * 3,
              static_cast<size_t>(n) * 3 * sizeof(float));
  return m;
}

std::vector<float> WrenchValues(const mdf::v1::Wrench& w) {
  return {w.fx(), w.fy(), w.fz(), w.tx(), w.ty(), w.tz()};
}

// Raw values of vector modality `name` in `frame` (empty if not carried).
std::vector<float> VectorValues(const mdf::v1::Frame& frame,
                                const std::string& name) {
  if (name == "wrench") return WrenchValues(frame.wrench());
  if (name == "proprio") {
    return {frame.proprio().values().begin(), frame.proprio().values().end()};
  }
  if (name == "action") {
    return {frame.action().values().begin(), frame.action().values().end()};
  }
  if (name == "reward") return {frame.reward()};
  return {};
}

// Per-dimension standard deviation of each vector modality over all frames
// of `episodes` (floored at 1e-6), for the reconstruction baseline's error.
VectorStdMap VectorStd(const std::vector<EpisodeRecord>& episodes) {
  std::map<std::string, int> dims = {
      {"wrench", 6}, {"proprio", kProprioDim}, {"action", 6}, {"reward", 1}};
  std::map<std::string, std::vector<double>> out;
  for (const auto& [name, d] : dims) {
    std::vector<double> sum(d, 0.0), sq(d, 0.0);
    double n = 0;
    for (const EpisodeRecord& e : episodes) {
      const std::vector<float>& v = name == "wrench"    ? e.wrench
                                    : name == "proprio" ? e.proprio
                                    : name == "action"  ? e.actions
                                                        : e.rewards;
      for (size_t i = 0; i + d <= v.size(); i += d) {
        for (int k = 0; k < d; ++k) {
          sum[k] += v[i + k];
          sq[k] += static_cast<double>(v[i + k]) * v[i + k];
        }
        n += 1;
      }
    }
    std::vector<double> sd(d, 1.0);
    for (int k = 0; k < d && n > 1; ++k) {
      const double mean = sum[k] / n;
      sd[k] = std::max(1e-6, std::sqrt(std::max(0.0, sq[k] / n - mean * mean)));
    }
    out[name] = std::move(sd);
  }
  return out;
}

struct GridCell {
  int t = 0;
  int m = 0;
};

// Argmax of `scores` (T×M row-major) after per-modality z-scoring with
// `mean`/`sd`.
GridCell ZArgmax(const std::vector<double>& scores, int T, int M,
                 const std::vector<double>& mean,
                 const std::vector<double>& sd) {
  GridCell best;
  double best_z = -std::numeric_limits<double>::infinity();
  for (int t = 0; t < T; ++t) {
    for (int m = 0; m < M; ++m) {
      const double z = (scores[t * M + m] - mean[m]) / sd[m];
      if (z > best_z) {
        best_z = z;
        best = {t, m};
      }
    }
  }
  return best;
}

double Median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const size_t h = v.size() / 2;
  return v.size() % 2 ? v[h] : 0.5 * (v[h - 1] + v[h]);
}

nlohmann::json Stats(const std::vector<double>& v) {
  double sum = 0, sq = 0;
  for (double x : v) {
    sum += x;
    sq += x * x;
  }
  const double n = static_cast<double>(v.size());
  const double mean = n > 0 ? sum / n : 0.0;
  return {{"mean", mean},
          {"std", n > 1 ? std::sqrt(std::max(0.0, sq / n - mean * mean)) : 0.0},
          {"median", Median(v)},
          {"n", v.size()}};
}

// The fixture's top surface around the hole (sim_client/world.h).
struct HoleGeometry {
  double radius = 0.0;     // m
  double surface_z = 0.0;  // fixture top (m)
  double z_band = 0.003;   // surface points: |z - surface_z| <= this
};

HoleGeometry DefaultHoleGeometry() {
  const WorldConfig world;
  return {0.5 * (world.peg_diameter + world.hole_clearance),
          world.hole_depth + world.fixture_floor, 0.003};
}

struct HoleCount {
  double surface = 0, inside = 0;
};

// Points of `cloud` on the fixture's top surface within 3 cm of `centre`,
// and how many of them lie over the hole.
HoleCount CountAroundHole(const pointcloud::PointMatrix& cloud,
                          const Eigen::Vector2f& centre,
                          const HoleGeometry& hole) {
  HoleCount n;
  for (Eigen::Index i = 0; i < cloud.rows(); ++i) {
    const double dx = cloud(i, 0) - centre.x(), dy = cloud(i, 1) - centre.y();
    if (std::abs(cloud(i, 2) - hole.surface_z) > hole.z_band ||
        std::abs(dx) > 0.03 || std::abs(dy) > 0.03) {
      continue;
    }
    n.surface += 1;
    n.inside += std::hypot(dx, dy) < hole.radius;
  }
  return n;
}

pointcloud::PointMatrix Concat(const std::vector<pointcloud::PointMatrix>& v) {
  Eigen::Index rows = 0;
  for (const auto& m : v) rows += m.rows();
  pointcloud::PointMatrix out(rows, 3);
  Eigen::Index r = 0;
  for (const auto& m : v) {
    out.middleRows(r, m.rows()) = m;
    r += m.rows();
  }
  return out;
}

}  // namespace

absl::StatusOr<std::vector<mdf::v1::Frame>> DemoWindow(const EpisodeRecord& e,
                                                       int start, int length,
                                                       bool with_full) {
  if (start < 1 || length < 1 || start + length > e.length) {
    return absl::InvalidArgumentError(
        absl::StrCat("window [", start, ", ", start + length,
                     ") does not fit an episode of ", e.length,
                     " frames (start must be >= 1)"));
  }
  // Same wire packing as the closed loop: an Observation through ToFrame.
  const int n = e.num_points;
  std::vector<mdf::v1::Frame> frames;
  frames.reserve(length);
  std::mt19937_64 unused_rng(0);  // no corruption: ToFrame draws nothing
  for (int t = 0; t < length; ++t) {
    const int i = start + t;
    Observation obs;
    obs.pcd_partial = RecordCloud(e.pcd_partial, i, n);
    for (int k = 0; k < kWrenchDim; ++k)
      obs.wrench[k] = e.wrench[i * kWrenchDim + k];
    for (int k = 0; k < kProprioDim; ++k) {
      obs.proprio[k] = e.proprio[static_cast<size_t>(i) * kProprioDim + k];
    }
    obs.reward = e.rewards[i - 1];
    Vector6d action;
    for (int k = 0; k < 6; ++k) action[k] = e.actions[(i - 1) * 6 + k];
    mdf::v1::Frame f =
        ToFrame(obs, &action, static_cast<int64_t>(i) * 100'000'000,
                static_cast<uint64_t>(i), CloudCorruption{}, unused_rng);
    if (with_full) {
      PackCloud(e.pcd_full.data() + static_cast<size_t>(i) * n * 3, n,
                f.mutable_pcd_full());
    }
    frames.push_back(std::move(f));
  }
  return frames;
}

double ChamferDistance(const pointcloud::PointMatrix& a,
                       const pointcloud::PointMatrix& b) {
  auto one_way = [](const pointcloud::PointMatrix& x,
                    const pointcloud::PointMatrix& y) {
    double sum = 0;
    for (Eigen::Index i = 0; i < x.rows(); ++i) {
      const float best =
          (y.rowwise() - x.row(i)).rowwise().squaredNorm().minCoeff();
      sum += std::sqrt(static_cast<double>(best));
    }
    return sum / static_cast<double>(x.rows());
  };
  return 0.5 * (one_way(a, b) + one_way(b, a));
}

void InjectCloudOutliers(mdf::v1::Frame& frame, double fraction,
                         std::mt19937_64& rng) {
  pointcloud::PointMatrix cloud = UnpackCloud(frame.pcd_partial());
  const int n = static_cast<int>(cloud.rows());
  if (n == 0) return;
  const Eigen::RowVector3f lo = cloud.colwise().minCoeff();
  const Eigen::RowVector3f hi = cloud.colwise().maxCoeff();
  std::vector<int> order(n);
  for (int i = 0; i < n; ++i) order[i] = i;
  std::shuffle(order.begin(), order.end(), rng);
  const int k = std::clamp(static_cast<int>(std::lround(fraction * n)), 0, n);
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  for (int j = 0; j < k; ++j) {
    for (int c = 0; c < 3; ++c) {
      cloud(order[j], c) = lo[c] + u(rng) * (hi[c] - lo[c]);
    }
  }
  PackCloud(cloud.data(), n, frame.mutable_pcd_partial());
}

void InjectWrenchNoise(mdf::v1::Frame& frame, const std::vector<double>& sigma,
                       std::mt19937_64& rng) {
  std::normal_distribution<double> g(0.0, 1.0);
  mdf::v1::Wrench* w = frame.mutable_wrench();
  auto s = [&](int i) { return static_cast<float>(sigma[i] * g(rng)); };
  w->set_fx(w->fx() + s(0));
  w->set_fy(w->fy() + s(1));
  w->set_fz(w->fz() + s(2));
  w->set_tx(w->tx() + s(3));
  w->set_ty(w->ty() + s(4));
  w->set_tz(w->tz() + s(5));
}

namespace {

// Whether the frame carries modality `name` (what the server encodes).
bool Carries(const mdf::v1::Frame& f, const std::string& name) {
  if (name == "pcd_partial") return f.pcd_partial().num_points() > 0;
  if (name == "pcd_full") return f.pcd_full().num_points() > 0;
  if (name == "wrench") return f.has_wrench();
  if (name == "proprio") return f.proprio().values_size() > 0;
  if (name == "action") return f.action().values_size() > 0;
  if (name == "reward") return f.has_reward();
  return false;
}

// Reconstruction error of every carried cell: each inpainted by Sample from
// every other carried cell (cells the frames do not carry are discarded).
absl::StatusOr<std::vector<double>> ReconstructionMap(
    client::MdfClient& client, const mdf::v1::ModelInfo& info,
    const std::vector<mdf::v1::Frame>& frames, const std::vector<bool>& carried,
    const VectorStdMap& vector_std, const ScoreMapOptions& o) {
  const int T = static_cast<int>(frames.size());
  const int M = info.modalities_size();
  std::vector<double> scores(static_cast<size_t>(T) * M,
                             std::numeric_limits<double>::quiet_NaN());
  for (int t = 0; t < T; ++t) {
    for (int m = 0; m < M; ++m) {
      if (!carried[m]) continue;
      const std::string& name = info.modalities(m).name();
      mdf::v1::SampleRequest req;
      for (const auto& f : frames) *req.add_frames() = f;
      for (int mm = 0; mm < M; ++mm) {
        mdf::v1::ModalityBlocks* b = req.add_blocks();
        b->set_modality(info.modalities(mm).name());
        for (int tt = 0; tt < T; ++tt) {
          b->add_roles(!carried[mm]         ? mdf::v1::CELL_ROLE_DISCARD
                       : tt == t && mm == m ? mdf::v1::CELL_ROLE_TARGET
                                            : mdf::v1::CELL_ROLE_CONDITION);
        }
      }
      req.mutable_sampling()->set_steps(o.reconstruction_steps);
      req.mutable_sampling()->set_eta(0.0f);  // deterministic DDIM
      req.mutable_sampling()->set_seed(o.reconstruction_seed + t * M + m);
      const bool cloud =
          info.modalities(m).kind() == mdf::v1::MODALITY_KIND_POINT_CLOUD;
      req.set_decode_clouds(cloud);
      MDF_ASSIGN_OR_RETURN(const mdf::v1::SampleResponse resp,
                           client.Sample(req));
      if (resp.targets_size() != 1) {
        return absl::InternalError("Sample returned != 1 target");
      }
      const mdf::v1::CellValue& v = resp.targets(0);
      double err = 0;
      if (cloud) {
        const mdf::v1::PointCloud& observed =
            name == "pcd_full" ? frames[t].pcd_full() : frames[t].pcd_partial();
        err = ChamferDistance(UnpackCloud(v.decoded_cloud()),
                              UnpackCloud(observed));
      } else {
        const std::vector<float> x = VectorValues(frames[t], name);
        const auto it = vector_std.find(name);
        if (x.size() != static_cast<size_t>(v.values_size()) ||
            it == vector_std.end()) {
          return absl::InternalError(
              absl::StrCat("no observed value for ", name));
        }
        for (size_t k = 0; k < x.size(); ++k) {
          const double d = (v.values(k) - x[k]) / it->second[k];
          err += d * d;
        }
        err /= static_cast<double>(x.size());
      }
      scores[t * M + m] = err;
    }
  }
  return scores;
}

}  // namespace

VectorStdMap VectorModalityStd(const std::vector<EpisodeRecord>& episodes) {
  return VectorStd(episodes);
}

absl::StatusOr<std::vector<double>> ScoreWindowMap(
    client::MdfClient& client, const mdf::v1::ModelInfo& info,
    const std::vector<mdf::v1::Frame>& frames, ScoreMethod method,
    const VectorStdMap& vector_std, const ScoreMapOptions& o) {
  if (frames.empty()) return absl::InvalidArgumentError("no frames to score");
  const int T = static_cast<int>(frames.size());
  const int M = info.modalities_size();
  std::vector<bool> carried(M);
  for (int m = 0; m < M; ++m) {
    carried[m] = Carries(frames[0], info.modalities(m).name());
  }
  if (method == ScoreMethod::kReconstruction) {
    return ReconstructionMap(client, info, frames, carried, vector_std, o);
  }
  mdf::v1::ScoreAnomalyRequest req;
  for (const auto& f : frames) *req.add_frames() = f;
  req.set_method(method == ScoreMethod::kSweeping
                     ? mdf::v1::ANOMALY_METHOD_SWEEPING
                     : mdf::v1::ANOMALY_METHOD_GLOBAL);
  req.set_num_draws(o.draws);
  for (const int level : o.levels) req.add_levels(level);
  req.set_seed(o.seed);
  MDF_ASSIGN_OR_RETURN(const mdf::v1::ScoreAnomalyResponse resp,
                       client.ScoreAnomaly(req));
  if (resp.map().scores_size() != T * M) {
    return absl::InternalError("ScoreAnomaly returned a wrong-size map");
  }
  std::vector<double> scores(static_cast<size_t>(T) * M);
  for (int i = 0; i < T * M; ++i) {
    // Cells the frames do not carry are no candidates, whatever the server
    // reports for them.
    scores[i] = carried[i % M] ? resp.map().scores(i)
                               : std::numeric_limits<double>::quiet_NaN();
  }
  return scores;
}

absl::StatusOr<nlohmann::json> RunAnomalyEval(
    client::MdfClient& client, const std::vector<EpisodeRecord>& episodes,
    const AnomalyEvalOptions& o) {
  const int T = o.window_length;
  std::vector<const EpisodeRecord*> usable;
  for (const EpisodeRecord& e : episodes) {
    if (e.length >= T + 1) usable.push_back(&e);
  }
  if (usable.empty() || o.windows < 2) {
    return absl::InvalidArgumentError(absl::StrCat(
        "anomaly eval needs >= 2 windows and episodes of >= ", T + 1,
        " frames"));
  }
  MDF_ASSIGN_OR_RETURN(const mdf::v1::ModelInfo info, client.GetModelInfo());
  std::vector<std::string> names;
  for (const auto& m : info.modalities()) names.push_back(m.name());
  const int M = static_cast<int>(names.size());
  auto index_of = [&](const std::string& n) {
    return static_cast<int>(std::find(names.begin(), names.end(), n) -
                            names.begin());
  };
  const int m_cloud = index_of("pcd_partial"), m_wrench = index_of("wrench");
  if (m_cloud == M || m_wrench == M) {
    return absl::FailedPreconditionError(
        "anomaly eval needs a model with 'pcd_partial' and 'wrench'");
  }
  const auto data_std = VectorStd(episodes);
  std::vector<double> wrench_sigma(6);
  for (int i = 0; i < 6; ++i) {
    wrench_sigma[i] = o.wrench_sigma_scale * data_std.at("wrench")[i];
  }

  std::mt19937_64 rng(o.seed);
  const std::vector<std::string> methods =
      o.reconstruction
          ? std::vector<std::string>{"sweeping", "global", "reconstruction"}
          : std::vector<std::string>{"sweeping", "global"};
  struct Window {
    GridCell injected;
    std::vector<std::vector<double>> scores;  // per method, T×M
  };
  std::vector<Window> windows;
  for (int w = 0; w < o.windows; ++w) {
    const EpisodeRecord& e = *usable[w % usable.size()];
    std::uniform_int_distribution<int> start_d(1, e.length - T);
    std::uniform_int_distribution<int> t_d(0, T - 1);
    const int start = start_d(rng);
    MDF_ASSIGN_OR_RETURN(std::vector<mdf::v1::Frame> frames,
                         DemoWindow(e, start, T, /*with_full=*/true));
    Window win;
    win.injected.t = t_d(rng);
    if (w % 2 == 0) {
      win.injected.m = m_cloud;
      InjectCloudOutliers(frames[win.injected.t], o.cloud_fraction, rng);
    } else {
      win.injected.m = m_wrench;
      InjectWrenchNoise(frames[win.injected.t], wrench_sigma, rng);
    }
    ScoreMapOptions so;
    so.draws = o.draws;
    so.levels = o.levels;
    so.reconstruction_steps = o.reconstruction_steps;
    so.seed = o.seed + static_cast<uint64_t>(w);
    so.reconstruction_seed = o.seed + 7919u * w;
    for (const std::string& method : methods) {
      const ScoreMethod sm = method == "sweeping" ? ScoreMethod::kSweeping
                             : method == "global"
                                 ? ScoreMethod::kGlobal
                                 : ScoreMethod::kReconstruction;
      MDF_ASSIGN_OR_RETURN(
          std::vector<double> scores,
          ScoreWindowMap(client, info, frames, sm, data_std, so));
      win.scores.push_back(std::move(scores));
    }
    windows.push_back(std::move(win));
  }

  // Per method and modality: stats over cells that were not injected.
  nlohmann::json results = nlohmann::json::object();
  nlohmann::json per_window = nlohmann::json::array();
  for (size_t w = 0; w < windows.size(); ++w) {
    per_window.push_back({{"injected_t", windows[w].injected.t},
                          {"injected_modality", names[windows[w].injected.m]}});
  }
  for (size_t k = 0; k < methods.size(); ++k) {
    std::vector<double> sum(M, 0), sq(M, 0), cnt(M, 0);
    for (const Window& win : windows) {
      for (int t = 0; t < T; ++t) {
        for (int m = 0; m < M; ++m) {
          if (t == win.injected.t && m == win.injected.m) continue;
          const double s = win.scores[k][t * M + m];
          sum[m] += s;
          sq[m] += s * s;
          cnt[m] += 1;
        }
      }
    }
    std::vector<double> mean(M), sd(M);
    for (int m = 0; m < M; ++m) {
      mean[m] = sum[m] / cnt[m];
      sd[m] = std::max(
          1e-12, std::sqrt(std::max(0.0, sq[m] / cnt[m] - mean[m] * mean[m])));
    }
    std::map<std::string, std::pair<int, int>> time_hits, timemod_hits;
    std::map<std::string, int> total;
    for (size_t w = 0; w < windows.size(); ++w) {
      const Window& win = windows[w];
      const GridCell best = ZArgmax(win.scores[k], T, M, mean, sd);
      const std::string type =
          win.injected.m == m_cloud ? "point_cloud" : "wrench";
      total[type] += 1;
      const bool time_ok = best.t == win.injected.t;
      const bool both_ok = time_ok && best.m == win.injected.m;
      time_hits[type].first += time_ok;
      timemod_hits[type].first += both_ok;
      per_window[w][methods[k]] = {{"argmax_t", best.t},
                                   {"argmax_modality", names[best.m]}};
    }
    nlohmann::json r = nlohmann::json::object();
    for (const auto& [type, n] : total) {
      r[type] = {
          {"windows", n},
          {"time_accuracy", static_cast<double>(time_hits[type].first) / n},
          {"time_mod_accuracy",
           static_cast<double>(timemod_hits[type].first) / n}};
    }
    results[methods[k]] = r;
  }
  return nlohmann::json{
      {"options",
       {{"windows", o.windows},
        {"window_length", T},
        {"modalities", names},
        {"seed", o.seed},
        {"cloud_fraction", o.cloud_fraction},
        {"wrench_sigma_scale", o.wrench_sigma_scale},
        {"wrench_sigma", wrench_sigma},
        {"draws", o.draws},
        {"levels", o.levels},
        {"reconstruction_steps", o.reconstruction_steps},
        {"random_guess", 1.0 / (T * M)}}},
      {"model",
       {{"name", info.model().name()}, {"version", info.model().version()}}},
      {"results", results},
      {"windows", per_window}};
}

absl::StatusOr<nlohmann::json> RunStateEval(
    client::MdfClient& client, const std::vector<EpisodeRecord>& episodes,
    const StateEvalOptions& o) {
  std::vector<const EpisodeRecord*> usable;
  for (const EpisodeRecord& e : episodes) {
    if (e.length >= o.history + 1) usable.push_back(&e);
  }
  if (usable.empty() || o.windows < 1) {
    return absl::InvalidArgumentError("state eval: no usable episode");
  }
  std::mt19937_64 rng(o.seed);
  // Method name → per-window Chamfer and F-score.
  std::map<std::string, std::vector<double>> chamfer, fscore;
  nlohmann::json per_window = nlohmann::json::array();
  std::vector<HolePanel> hole_panels;
  const HoleGeometry hole = DefaultHoleGeometry();
  // [truth, estimate] x [surface points, of which over the hole].
  double hole_counts[2][2] = {};
  std::vector<pointcloud::PointMatrix> pooled[2];
  for (int w = 0; w < o.windows; ++w) {
    const EpisodeRecord& e = *usable[w % usable.size()];
    std::uniform_int_distribution<int> start_d(1, e.length - o.history);
    const int start = start_d(rng);
    MDF_ASSIGN_OR_RETURN(std::vector<mdf::v1::Frame> frames,
                         DemoWindow(e, start, o.history, /*with_full=*/false));
    mdf::v1::EstimateStateRequest req;
    for (const auto& f : frames) *req.add_frames() = f;
    req.set_decode_cloud(true);
    req.mutable_sampling()->set_steps(o.steps);
    if (o.eta.has_value()) req.mutable_sampling()->set_eta(*o.eta);
    req.mutable_sampling()->set_seed(o.seed + static_cast<uint64_t>(w));
    MDF_ASSIGN_OR_RETURN(const mdf::v1::EstimateStateResponse resp,
                         client.EstimateState(req));
    if (resp.estimates_size() < 1 ||
        resp.estimates(0).decoded_cloud().num_points() == 0) {
      return absl::InternalError("EstimateState returned no decoded cloud");
    }
    const int newest = start + o.history - 1;
    const pointcloud::PointMatrix truth =
        RecordCloud(e.pcd_full, newest, e.num_points);
    const pointcloud::PointMatrix partial =
        RecordCloud(e.pcd_partial, newest, e.num_points);
    std::vector<std::pair<std::string, pointcloud::PointMatrix>> clouds = {
        {"estimate", UnpackCloud(resp.estimates(0).decoded_cloud())},
        {"partial", partial}};
    if (o.autoencode) {
      MDF_ASSIGN_OR_RETURN(pointcloud::PointMatrix ae,
                           o.autoencode(truth, o.seed + w));
      clouds.emplace_back("autoencoder", std::move(ae));
    }
    if (o.baselines != nullptr) {
      clouds.emplace_back("mean_cloud", o.baselines->MeanCloud(partial));
      clouds.emplace_back("nearest_neighbour",
                          o.baselines->NearestNeighbour(partial));
    }
    nlohmann::json rec = {{"seed", e.seed}, {"frame", newest}};
    for (const auto& [name, cloud] : clouds) {
      const double cd = ChamferDistance(cloud, truth);
      const double f = FScore(cloud, truth, o.fscore_tau);
      chamfer[name].push_back(cd);
      fscore[name].push_back(f);
      rec[name] = {{"chamfer_m", cd}, {"fscore", f}};
    }
    // Earlier readers of the report use these two names.
    rec["estimate_chamfer_m"] = chamfer["estimate"].back();
    rec["partial_chamfer_m"] = chamfer["partial"].back();
    per_window.push_back(std::move(rec));
    if (w == 0 && !o.figure_png.empty()) {
      MDF_RETURN_IF_ERROR(
          WriteCloudPanels(o.figure_png, {partial, clouds[0].second, truth}));
    }
    // The hole is under the peg at the end of a successful demo.
    const float* last =
        e.proprio.data() + static_cast<size_t>(e.length - 1) * kProprioDim;
    const Eigen::Vector2f centre(last[0], last[1]);
    for (int k = 0; k < 2; ++k) {
      const pointcloud::PointMatrix& c = k == 0 ? truth : clouds[0].second;
      const HoleCount n = CountAroundHole(c, centre, hole);
      hole_counts[k][0] += n.surface;
      hole_counts[k][1] += n.inside;
      pooled[k].push_back(c);
      pooled[k].back().rowwise() -=
          Eigen::RowVector3f(centre.x(), centre.y(), 0.0f);
    }
    if (static_cast<int>(hole_panels.size()) < o.hole_panels) {
      hole_panels.push_back({truth, clouds[0].second, centre});
    }
  }
  if (!o.hole_figure_png.empty()) {
    // First column: every window pooled about its hole centre.
    HolePanel all{Concat(pooled[0]), Concat(pooled[1]), {0.0f, 0.0f}};
    hole_panels.insert(hole_panels.begin(), std::move(all));
    MDF_RETURN_IF_ERROR(WriteHoleFigure(o.hole_figure_png, hole_panels, 0.03,
                                        hole.surface_z, hole.z_band,
                                        2 * hole.radius));
  }
  nlohmann::json methods = nlohmann::json::object();
  const std::vector<double>& est = chamfer["estimate"];
  for (const auto& [name, cd] : chamfer) {
    int better = 0;
    for (size_t i = 0; i < cd.size(); ++i) better += est[i] < cd[i];
    methods[name] = {
        {"chamfer_m", Stats(cd)},
        {"fscore", Stats(fscore[name])},
        {"estimate_better_fraction", static_cast<double>(better) / cd.size()}};
  }
  return nlohmann::json{
      {"options",
       {{"windows", o.windows},
        {"history", o.history},
        {"steps", o.steps},
        {"fscore_tau_m", o.fscore_tau},
        {"seed", o.seed}}},
      {"estimate_chamfer_m", Stats(est)},
      {"partial_baseline_chamfer_m", Stats(chamfer["partial"])},
      {"estimate_better_fraction",
       methods["partial"]["estimate_better_fraction"]},
      {"methods", methods},
      {"hole",
       {{"radius_m", hole.radius},
        {"surface_z_m", hole.surface_z},
        {"z_band_m", hole.z_band},
        {"truth_surface_points", hole_counts[0][0] / o.windows},
        {"truth_points_in_hole", hole_counts[0][1] / o.windows},
        {"estimate_surface_points", hole_counts[1][0] / o.windows},
        {"estimate_points_in_hole", hole_counts[1][1] / o.windows}}},
      {"windows", per_window}};
}

absl::StatusOr<nlohmann::json> RunPolicyEval(
    client::MdfClient& client, const std::vector<EpisodeRecord>& episodes,
    const PolicyEvalOptions& o) {
  const int h = o.history, H = o.horizon;
  std::vector<const EpisodeRecord*> usable;
  std::vector<double> mean(6, 0.0);
  double n_actions = 0;
  for (const std::string& d : o.drop) {
    if (d != "pcd_partial" && d != "wrench" && d != "proprio" &&
        d != "action") {
      return absl::InvalidArgumentError(
          absl::StrCat("policy eval: cannot drop '", d,
                       "' (pcd_partial, wrench, proprio or action)"));
    }
  }
  for (const EpisodeRecord& e : episodes) {
    if (e.length >= h + H) usable.push_back(&e);
    for (size_t i = 0; i < e.actions.size(); ++i) mean[i % 6] += e.actions[i];
    n_actions += e.length;
  }
  if (usable.empty() || o.windows < 1) {
    return absl::InvalidArgumentError("policy eval: no usable episode");
  }
  for (double& m : mean) m /= n_actions;
  std::mt19937_64 rng(o.seed);
  // Squared errors: [first action | whole chunk] × [model | mean] × [pos|rot].
  double se[2][2][2] = {};
  double count[2] = {0, 0};
  // First action, lateral (x, y): model vs expert, and the expert's spread.
  double lateral_se = 0.0, lateral_mean_se = 0.0;
  std::vector<double> truth_xy, model_xy;
  for (int w = 0; w < o.windows; ++w) {
    const EpisodeRecord& e = *usable[w % usable.size()];
    const int last_start = e.length - h - H + 1;
    std::uniform_int_distribution<int> start_d(
        1, o.max_start > 0 ? std::min(o.max_start, last_start) : last_start);
    const int start = start_d(rng);
    MDF_ASSIGN_OR_RETURN(std::vector<mdf::v1::Frame> frames,
                         DemoWindow(e, start, h, /*with_full=*/false));
    for (mdf::v1::Frame& f : frames) {
      for (const std::string& d : o.drop) {
        if (d == "pcd_partial") f.clear_pcd_partial();
        if (d == "wrench") f.clear_wrench();
        if (d == "proprio") f.clear_proprio();
        if (d == "action") f.clear_action();
      }
    }
    mdf::v1::SampleActionsRequest req;
    for (const auto& f : frames) *req.add_history() = f;
    req.set_horizon(H);
    req.set_return_state_estimate(o.estimate_state);
    req.mutable_sampling()->set_steps(o.steps);
    if (o.eta.has_value()) req.mutable_sampling()->set_eta(*o.eta);
    req.mutable_sampling()->set_num_samples(o.num_samples);
    req.mutable_sampling()->set_seed(o.seed + static_cast<uint64_t>(w));
    MDF_ASSIGN_OR_RETURN(const mdf::v1::SampleActionsResponse resp,
                         client.SampleActions(req));
    if (resp.actions_size() != H) {
      return absl::InternalError("SampleActions returned a wrong horizon");
    }
    for (int k = 0; k < H; ++k) {
      // Chunk action k is executed after frame start+h-1+k.
      const float* truth =
          e.actions.data() + static_cast<size_t>(start + h - 1 + k) * 6;
      for (int d = 0; d < 6; ++d) {
        const double model_err = resp.actions(k).values(d) - truth[d];
        const double mean_err = mean[d] - truth[d];
        const int part = d < 3 ? 0 : 1;
        for (int scope = 0; scope < 2; ++scope) {
          if (scope == 0 && k > 0) continue;
          se[scope][0][part] += model_err * model_err;
          se[scope][1][part] += mean_err * mean_err;
        }
      }
      count[1] += 1;
      if (k == 0) {
        count[0] += 1;
        for (int d = 0; d < 2; ++d) {
          const double m = resp.actions(0).values(d);
          lateral_se += (m - truth[d]) * (m - truth[d]);
          lateral_mean_se += (mean[d] - truth[d]) * (mean[d] - truth[d]);
          truth_xy.push_back(truth[d]);
          model_xy.push_back(m);
        }
      }
    }
  }
  // R² of the model's lateral first action against the expert's, about the
  // expert's own mean over these windows.
  double truth_mean[2] = {0, 0};
  for (size_t i = 0; i < truth_xy.size(); ++i) truth_mean[i % 2] += truth_xy[i];
  for (double& m : truth_mean) m /= std::max<size_t>(1, truth_xy.size() / 2);
  double ss_res = 0.0, ss_tot = 0.0;
  for (size_t i = 0; i < truth_xy.size(); ++i) {
    ss_res += (model_xy[i] - truth_xy[i]) * (model_xy[i] - truth_xy[i]);
    ss_tot +=
        (truth_xy[i] - truth_mean[i % 2]) * (truth_xy[i] - truth_mean[i % 2]);
  }
  auto rmse = [&](int scope, int who, int part) {
    return 1e3 * std::sqrt(se[scope][who][part] / (3 * count[scope]));
  };
  nlohmann::json r;
  for (int scope = 0; scope < 2; ++scope) {
    r[scope == 0 ? "first_action" : "chunk"] = {
        {"model_pos_rmse_mm", rmse(scope, 0, 0)},
        {"model_rot_rmse_mrad", rmse(scope, 0, 1)},
        {"mean_action_pos_rmse_mm", rmse(scope, 1, 0)},
        {"mean_action_rot_rmse_mrad", rmse(scope, 1, 1)}};
  }
  r["first_action"]["model_lateral_rmse_mm"] =
      1e3 * std::sqrt(lateral_se / (2 * count[0]));
  r["first_action"]["mean_action_lateral_rmse_mm"] =
      1e3 * std::sqrt(lateral_mean_se / (2 * count[0]));
  r["first_action"]["model_lateral_r2"] =
      ss_tot > 0 ? 1.0 - ss_res / ss_tot : 0.0;
  r["options"] = {{"windows", o.windows},
                  {"max_start", o.max_start},
                  {"drop", o.drop},
                  {"history", h},
                  {"horizon", H},
                  {"steps", o.steps},
                  {"estimate_state", o.estimate_state},
                  {"seed", o.seed}};
  return r;
}

absl::Status WriteCloudPanels(
    const std::string& path,
    const std::vector<pointcloud::PointMatrix>& clouds) {
  constexpr int kPanel = 260, kMargin = 10;
  const int cols = static_cast<int>(clouds.size());
  if (cols == 0) return absl::InvalidArgumentError("no clouds to draw");
  Eigen::RowVector3f lo = Eigen::RowVector3f::Constant(1e9f);
  Eigen::RowVector3f hi = Eigen::RowVector3f::Constant(-1e9f);
  for (const auto& c : clouds) {
    if (c.rows() == 0) continue;
    lo = lo.cwiseMin(c.colwise().minCoeff());
    hi = hi.cwiseMax(c.colwise().maxCoeff());
  }
  const float extent =
      std::max({hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2], 1e-3f});
  RgbImage img;
  img.width = cols * kPanel;
  img.height = 2 * kPanel;
  img.rgb.assign(static_cast<size_t>(img.width) * img.height * 3, 255);
  const uint8_t colours[3][3] = {{200, 40, 40}, {40, 80, 200}, {30, 150, 60}};
  auto dot = [&](int x, int y, const uint8_t* c) {
    for (int dy = 0; dy < 2; ++dy) {
      for (int dx = 0; dx < 2; ++dx) {
        const int px = x + dx, py = y + dy;
        if (px < 0 || py < 0 || px >= img.width || py >= img.height) continue;
        uint8_t* p = &img.rgb[(static_cast<size_t>(py) * img.width + px) * 3];
        p[0] = c[0];
        p[1] = c[1];
        p[2] = c[2];
      }
    }
  };
  const float scale = (kPanel - 2 * kMargin) / extent;
  for (int k = 0; k < cols; ++k) {
    const uint8_t* c = colours[k % 3];
    // Grey separators between panels and views.
    const uint8_t grey[3] = {190, 190, 190};
    for (int i = 0; i < 2 * kPanel; ++i) dot(k * kPanel, i, grey);
    for (int i = 0; i < kPanel; ++i) dot(k * kPanel + i, kPanel, grey);
    for (Eigen::Index i = 0; i < clouds[k].rows(); ++i) {
      const float x = clouds[k](i, 0), y = clouds[k](i, 1), z = clouds[k](i, 2);
      // Top view: x right, y up.
      dot(k * kPanel + kMargin + static_cast<int>((x - lo[0]) * scale),
          kPanel - kMargin - static_cast<int>((y - lo[1]) * scale), c);
      // Side view: x right, z up.
      dot(k * kPanel + kMargin + static_cast<int>((x - lo[0]) * scale),
          2 * kPanel - kMargin - static_cast<int>((z - lo[2]) * scale), c);
    }
  }
  return WritePng(path, img);
}

}  // namespace mdf::sim
