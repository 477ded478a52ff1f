#include "sim_client/anomaly_sweep.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "common/status_macros.h"
#include "sim_client/eval_stats.h"
#include "sim_client/offline_eval.h"
#include "sim_client/plot.h"

namespace mdf::sim {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// Raw-score methods (what is asked of the server) and the reported ones
// (sweeping_calset re-reads sweeping's raw maps with other statistics).
struct Method {
  std::string name;
  ScoreMethod raw;
  bool file_stats;  // z from the model file's anomaly_nominal
};

std::vector<Method> Methods(bool reconstruction) {
  std::vector<Method> m = {{"sweeping", ScoreMethod::kSweeping, true},
                           {"global", ScoreMethod::kGlobal, false}};
  if (reconstruction) {
    m.push_back({"reconstruction", ScoreMethod::kReconstruction, false});
  }
  m.push_back({"sweeping_calset", ScoreMethod::kSweeping, false});
  return m;
}

std::string RawName(ScoreMethod m) {
  return m == ScoreMethod::kSweeping ? "sweeping"
         : m == ScoreMethod::kGlobal ? "global"
                                     : "reconstruction";
}

// One scored window: raw maps per raw method.
using RawMaps = std::map<std::string, std::vector<double>>;

// The reduced result of one method on one window.
struct Reduced {
  double score = kNaN;  // max z over scored cells
  int t = -1, m = -1;   // its cell
};

Reduced Reduce(const std::vector<double>& raw, int M,
               const std::vector<NominalStat>& stats) {
  Reduced r;
  for (size_t i = 0; i < raw.size(); ++i) {
    const int m = static_cast<int>(i % M);
    if (std::isnan(raw[i])) continue;
    const double z = (raw[i] - stats[m].mean) / stats[m].std;
    if (std::isnan(r.score) || z > r.score) {
      r.score = z;
      r.t = static_cast<int>(i / M);
      r.m = m;
    }
  }
  return r;
}

// A window position in the evaluation demos.
struct Position {
  int episode = 0, start = 1, onset = 0;
};

Position DrawPosition(const std::vector<const EpisodeRecord*>& usable, int T,
                      int duration, std::mt19937_64& rng) {
  Position p;
  p.episode = static_cast<int>(rng() % usable.size());
  const EpisodeRecord& e = *usable[p.episode];
  p.start = 1 + static_cast<int>(rng() % (e.length - T));
  p.onset = static_cast<int>(rng() % (T - duration + 1));
  return p;
}

// Deployment-rule window: no pcd_full, no reward.
absl::StatusOr<std::vector<mdf::v1::Frame>> DeployedWindow(
    const EpisodeRecord& e, int start, int T) {
  MDF_ASSIGN_OR_RETURN(std::vector<mdf::v1::Frame> frames,
                       DemoWindow(e, start, T, /*with_full=*/false));
  for (mdf::v1::Frame& f : frames) f.clear_reward();
  return frames;
}

struct Scorer {
  client::MdfClient& client;
  const mdf::v1::ModelInfo& info;
  const VectorStdMap& vector_std;
  const AnomalySweepOptions& o;

  absl::StatusOr<RawMaps> Score(const std::vector<mdf::v1::Frame>& frames,
                                uint64_t window_seed) const {
    ScoreMapOptions so;
    so.draws = o.draws;
    so.levels = o.levels;
    so.reconstruction_steps = o.reconstruction_steps;
    so.seed = window_seed;
    so.reconstruction_seed = window_seed * 7919u;
    RawMaps maps;
    std::vector<ScoreMethod> raw = {ScoreMethod::kSweeping,
                                    ScoreMethod::kGlobal};
    if (o.reconstruction) raw.push_back(ScoreMethod::kReconstruction);
    for (const ScoreMethod m : raw) {
      MDF_ASSIGN_OR_RETURN(
          maps[RawName(m)],
          ScoreWindowMap(client, info, frames, m, vector_std, so));
    }
    return maps;
  }
};

// Per-modality mean/std of every finite raw score in `maps`.
std::vector<NominalStat> CalsetStats(const std::vector<RawMaps>& maps,
                                     const std::string& method, int M) {
  std::vector<double> sum(M, 0.0), sq(M, 0.0), n(M, 0.0);
  for (const RawMaps& w : maps) {
    const std::vector<double>& v = w.at(method);
    for (size_t i = 0; i < v.size(); ++i) {
      if (std::isnan(v[i])) continue;
      sum[i % M] += v[i];
      sq[i % M] += v[i] * v[i];
      n[i % M] += 1;
    }
  }
  std::vector<NominalStat> out(M);
  for (int m = 0; m < M; ++m) {
    if (n[m] < 2) continue;
    out[m].mean = sum[m] / n[m];
    out[m].std = std::max(
        1e-12,
        std::sqrt(std::max(0.0, sq[m] / n[m] - out[m].mean * out[m].mean)));
  }
  return out;
}

nlohmann::json Rate(int hits, int n) {
  const Interval ci = WilsonInterval(hits, n);
  return {{"hits", hits},
          {"n", n},
          {"rate", n > 0 ? static_cast<double>(hits) / n : kNaN},
          {"ci95", {ci.low, ci.high}}};
}

nlohmann::json ScalesJson(const NominalScales& s) {
  return {{"wrench_free_std", s.wrench_free_std},
          {"wrench_contact_std", s.wrench_contact_std},
          {"proprio_std", s.proprio_std},
          {"contact_force_n", s.contact_force_n},
          {"free_frames", s.free_frames},
          {"contact_frames", s.contact_frames}};
}

// One injected window's outcome per method.
struct Outcome {
  std::map<std::string, Reduced> by_method;
  std::vector<int> frames;
};

bool TimeHit(const Reduced& r, const std::vector<int>& frames) {
  return std::find(frames.begin(), frames.end(), r.t) != frames.end();
}

// Accuracy, detection and crossing summary of one kind.
nlohmann::json SummarizeKind(
    AnomalyKind kind, const std::vector<double>& magnitudes, int m_target,
    const std::vector<std::vector<Outcome>>& outcomes,  // [magnitude][window]
    const std::map<std::string, std::vector<double>>& nominal_scores,
    const std::vector<Method>& methods) {
  nlohmann::json points = nlohmann::json::array();
  std::map<std::string, std::vector<double>> time_mod_curve;
  for (size_t k = 0; k < magnitudes.size(); ++k) {
    nlohmann::json per_method = nlohmann::json::object();
    for (const Method& method : methods) {
      int time = 0, both = 0, n = 0;
      std::vector<double> scores;
      for (const Outcome& out : outcomes[k]) {
        const Reduced& r = out.by_method.at(method.name);
        const bool t_ok = TimeHit(r, out.frames);
        time += t_ok;
        both += t_ok && r.m == m_target;
        ++n;
        scores.push_back(r.score);
      }
      const std::vector<double>& neg = nominal_scores.at(method.name);
      per_method[method.name] = {
          {"time", Rate(time, n)},
          {"time_mod", Rate(both, n)},
          {"auroc", Auroc(neg, scores)},
          {"false_alarm_at_95_detection", FalseAlarmAtDetection(neg, scores)}};
      time_mod_curve[method.name].push_back(n > 0 ? double(both) / n : kNaN);
    }
    points.push_back({{"magnitude", magnitudes[k]}, {"methods", per_method}});
  }
  nlohmann::json crossing = nlohmann::json::object();
  for (const Method& method : methods) {
    const Crossing c =
        FirstCrossing(magnitudes, time_mod_curve[method.name], 0.5);
    crossing[method.name] = {
        {"magnitude", c.x.has_value() ? nlohmann::json(*c.x) : nullptr},
        {"below_range", c.below_range},
        {"never", !c.x.has_value() && !c.below_range}};
  }
  return {{"modality", AnomalyModality(kind)},
          {"unit", AnomalyUnit(kind)},
          {"duration_frames", AnomalyDuration(kind)},
          {"points", points},
          {"time_mod_50", crossing}};
}

// The kind's name in the report: wrench kinds restricted to a phase carry
// it ("wrench_step@contact").
std::string ReportName(AnomalyKind kind, const AnomalySweepOptions& o) {
  using Phase = AnomalySweepOptions::Phase;
  std::string name = AnomalyKindName(kind);
  if (AnomalyModality(kind) == "wrench" && o.wrench_phase != Phase::kAny) {
    name += o.wrench_phase == Phase::kContact ? "@contact" : "@free";
  }
  return name;
}

// Every reported method's reduction of one window's raw maps.
std::map<std::string, Reduced> ReduceAll(
    const RawMaps& maps, const std::vector<Method>& methods,
    const std::map<std::string, std::vector<NominalStat>>& stats, int M) {
  std::map<std::string, Reduced> r;
  for (const Method& method : methods) {
    r[method.name] =
        Reduce(maps.at(RawName(method.raw)), M, stats.at(method.name));
  }
  return r;
}

// One kind's windows at every magnitude, and their summary.
struct KindSweep {
  const AnomalySweepOptions& o;
  const std::vector<const EpisodeRecord*>& eval;
  int T;
  const std::vector<std::string>& names;
  const NominalScales& scales;
  const Scorer& scorer;
  const std::map<std::string, std::vector<NominalStat>>& stats;
  const std::map<std::string, std::vector<double>>& nominal_scores;
  const std::vector<Method>& methods;

  // A window position whose onset frame is in the requested phase (wrench
  // kinds; any position otherwise).
  absl::StatusOr<Position> DrawPhase(AnomalyKind kind,
                                     std::mt19937_64& rng) const {
    using Phase = AnomalySweepOptions::Phase;
    const bool wrench = AnomalyModality(kind) == "wrench";
    for (int tries = 0; tries < 100000; ++tries) {
      const Position p = DrawPosition(eval, T, AnomalyDuration(kind), rng);
      if (!wrench || o.wrench_phase == Phase::kAny) return p;
      const bool contact = FrameInContact(*eval[p.episode], p.start + p.onset,
                                          o.contact_force_n);
      if (contact == (o.wrench_phase == Phase::kContact)) return p;
    }
    return absl::FailedPreconditionError(
        "no window onset in the requested wrench phase");
  }

  // `ki`: the kind's index in the requested list (seeds its windows).
  // Appends a record per window to `records`.
  absl::StatusOr<nlohmann::json> Run(AnomalyKind kind, size_t ki,
                                     nlohmann::json& records) const {
    const int M = static_cast<int>(names.size());
    const auto mag_it = o.magnitudes.find(kind);
    const std::vector<double> magnitudes = mag_it != o.magnitudes.end()
                                               ? mag_it->second
                                               : DefaultSweepMagnitudes(kind);
    const auto op_it = o.operating_point.find(kind);
    const double op = op_it != o.operating_point.end()
                          ? op_it->second
                          : DefaultOperatingPoint(kind);
    if (std::find(magnitudes.begin(), magnitudes.end(), op) ==
        magnitudes.end()) {
      return absl::InvalidArgumentError(
          absl::StrCat(AnomalyKindName(kind), ": operating point ", op,
                       " is not one of the swept magnitudes"));
    }
    const int m_target = static_cast<int>(
        std::find(names.begin(), names.end(), AnomalyModality(kind)) -
        names.begin());
    if (m_target == M) {
      return absl::FailedPreconditionError(absl::StrCat(
          "the model has no modality '", AnomalyModality(kind), "'"));
    }
    std::vector<std::vector<Outcome>> outcomes(magnitudes.size());
    for (int w = 0; w < o.windows_per_point; ++w) {
      const uint64_t base = o.seed + 1000003ULL * (ki + 1) + 7919ULL * w;
      std::mt19937_64 pos_rng(base);
      MDF_ASSIGN_OR_RETURN(const Position p, DrawPhase(kind, pos_rng));
      const EpisodeRecord& e = *eval[p.episode];
      for (size_t k = 0; k < magnitudes.size(); ++k) {
        MDF_ASSIGN_OR_RETURN(auto frames, DeployedWindow(e, p.start, T));
        std::mt19937_64 inj_rng(base ^ 0x5eed);  // same draws at every size
        MDF_ASSIGN_OR_RETURN(const Injection inj,
                             InjectAnomaly(kind, magnitudes[k], p.onset, e,
                                           p.start, scales, frames, inj_rng));
        MDF_ASSIGN_OR_RETURN(RawMaps maps, scorer.Score(frames, base));
        Outcome out{ReduceAll(maps, methods, stats, M), inj.frames};
        nlohmann::json rec = {{"kind", ReportName(kind, o)},
                              {"magnitude", magnitudes[k]},
                              {"seed", e.seed},
                              {"start", p.start},
                              {"frames", inj.frames},
                              {"axis", inj.axis},
                              {"contact", inj.contact},
                              {"amount", inj.amount}};
        for (const auto& [name, r] : out.by_method) {
          rec[name] = {{"score", r.score},
                       {"t", r.t},
                       {"modality", r.m >= 0 ? names[r.m] : ""}};
        }
        records.push_back(std::move(rec));
        outcomes[k].push_back(std::move(out));
      }
    }
    nlohmann::json summary = SummarizeKind(kind, magnitudes, m_target, outcomes,
                                           nominal_scores, methods);
    summary["operating_point"] = op;
    return summary;
  }
};

}  // namespace

std::vector<double> DefaultSweepMagnitudes(AnomalyKind kind) {
  switch (kind) {
    case AnomalyKind::kWrenchStep:
    case AnomalyKind::kWrenchDrift:
    case AnomalyKind::kProprioGlitch:
      return {0.25, 0.5, 1, 2, 4, 8};
    case AnomalyKind::kCloudOutliers:
      return {0.2, 0.5, 1, 2, 5, 10, 20};
    case AnomalyKind::kCloudShift:
      return {1, 2, 4, 8, 16, 32};
    case AnomalyKind::kCloudOcclusion:
      return {2, 5, 10, 20, 30, 50};
    case AnomalyKind::kStaleCloud:
      return {1, 2, 3, 5, 8, 12};
  }
  return {};
}

double DefaultOperatingPoint(AnomalyKind kind) {
  switch (kind) {
    case AnomalyKind::kWrenchStep:
    case AnomalyKind::kWrenchDrift:
    case AnomalyKind::kProprioGlitch:
      return 4;
    case AnomalyKind::kCloudOutliers:
      return 5;
    case AnomalyKind::kCloudShift:
      return 8;
    case AnomalyKind::kCloudOcclusion:
      return 20;
    case AnomalyKind::kStaleCloud:
      return 5;
  }
  return 0;
}

absl::StatusOr<nlohmann::json> RunAnomalySweep(
    client::MdfClient& client, const std::vector<EpisodeRecord>& evaluation,
    const std::vector<EpisodeRecord>& calibration,
    const std::map<std::string, NominalStat>& file_nominal,
    const AnomalySweepOptions& o) {
  const int T = o.window_length;
  auto usable_of = [&](const std::vector<EpisodeRecord>& eps) {
    std::vector<const EpisodeRecord*> u;
    for (const EpisodeRecord& e : eps) {
      if (e.length >= T + 1) u.push_back(&e);
    }
    return u;
  };
  const std::vector<const EpisodeRecord*> eval = usable_of(evaluation);
  const std::vector<const EpisodeRecord*> cal = usable_of(calibration);
  if (eval.empty() || cal.empty() || o.windows_per_point < 1 ||
      o.nominal_windows < 2 || o.calibration_windows < 2) {
    return absl::InvalidArgumentError(absl::StrCat(
        "sweep needs evaluation and calibration episodes of >= ", T + 1,
        " frames, windows_per_point >= 1 and >= 2 nominal and calibration "
        "windows"));
  }
  MDF_ASSIGN_OR_RETURN(const mdf::v1::ModelInfo info, client.GetModelInfo());
  const int M = info.modalities_size();
  std::vector<std::string> names;
  for (const auto& m : info.modalities()) names.push_back(m.name());
  const NominalScales scales =
      ComputeNominalScales(calibration, o.contact_force_n);
  const VectorStdMap vector_std = VectorModalityStd(calibration);
  const Scorer scorer{client, info, vector_std, o};
  const std::vector<Method> methods = Methods(o.reconstruction);

  // Calibration windows (nominal, other demos) → per-method statistics.
  std::vector<RawMaps> cal_maps;
  std::mt19937_64 cal_rng(o.seed ^ 0xca11b7a7e5ULL);
  for (int w = 0; w < o.calibration_windows; ++w) {
    const Position p = DrawPosition(cal, T, 1, cal_rng);
    MDF_ASSIGN_OR_RETURN(auto frames,
                         DeployedWindow(*cal[p.episode], p.start, T));
    MDF_ASSIGN_OR_RETURN(RawMaps maps, scorer.Score(frames, 900000 + w));
    cal_maps.push_back(std::move(maps));
  }
  std::map<std::string, std::vector<NominalStat>> stats;
  nlohmann::json cal_json = nlohmann::json::object();
  for (const Method& method : methods) {
    std::vector<NominalStat> s = CalsetStats(cal_maps, RawName(method.raw), M);
    nlohmann::json j = nlohmann::json::object();
    for (int m = 0; m < M; ++m) {
      if (method.file_stats) {
        const auto it = file_nominal.find(names[m]);
        if (it == file_nominal.end()) continue;
        s[m] = it->second;
      }
      j[names[m]] = {{"mean", s[m].mean}, {"std", s[m].std}};
    }
    cal_json[method.name] = {
        {"source", method.file_stats ? "model file anomaly_nominal"
                                     : "calibration windows"},
        {"modalities", j}};
    stats[method.name] = std::move(s);
  }

  // Nominal evaluation windows: the detection negatives.
  std::map<std::string, std::vector<double>> nominal_scores;
  std::mt19937_64 nom_rng(o.seed ^ 0x9e3779b97f4a7c15ULL);
  for (int w = 0; w < o.nominal_windows; ++w) {
    const Position p = DrawPosition(eval, T, 1, nom_rng);
    MDF_ASSIGN_OR_RETURN(auto frames,
                         DeployedWindow(*eval[p.episode], p.start, T));
    MDF_ASSIGN_OR_RETURN(RawMaps maps, scorer.Score(frames, 800000 + w));
    for (const auto& [name, r] : ReduceAll(maps, methods, stats, M)) {
      nominal_scores[name].push_back(r.score);
    }
  }

  nlohmann::json kinds_json = nlohmann::json::object();
  nlohmann::json table2 = nlohmann::json::object();
  nlohmann::json records = nlohmann::json::array();
  const KindSweep sweep{o,     eval,           T,      names, scales, scorer,
                        stats, nominal_scores, methods};
  const std::vector<AnomalyKind> kinds =
      o.kinds.empty() ? AllAnomalyKinds() : o.kinds;
  for (size_t ki = 0; ki < kinds.size(); ++ki) {
    const std::string name = ReportName(kinds[ki], o);
    MDF_ASSIGN_OR_RETURN(nlohmann::json summary,
                         sweep.Run(kinds[ki], ki, records));
    const double op = summary["operating_point"];
    for (const nlohmann::json& p : summary["points"]) {
      if (p["magnitude"].get<double>() != op) continue;
      table2[name] = {{"magnitude", op},
                      {"unit", AnomalyUnit(kinds[ki])},
                      {"methods", p["methods"]}};
    }
    kinds_json[name] = std::move(summary);
  }

  nlohmann::json nominal_json = nlohmann::json::object();
  for (const auto& [name, v] : nominal_scores) nominal_json[name] = v;
  return nlohmann::json{{"options",
                         {{"windows_per_point", o.windows_per_point},
                          {"nominal_windows", o.nominal_windows},
                          {"calibration_windows", o.calibration_windows},
                          {"window_length", T},
                          {"seed", o.seed},
                          {"draws", o.draws},
                          {"levels", o.levels},
                          {"reconstruction", o.reconstruction},
                          {"reconstruction_steps", o.reconstruction_steps},
                          {"modalities", names},
                          {"privileged_in_context", false},
                          {"evaluation_episodes", evaluation.size()},
                          {"calibration_episodes", calibration.size()}}},
                        {"model",
                         {{"name", info.model().name()},
                          {"version", info.model().version()},
                          {"sha256", info.checksum()}}},
                        {"scales", ScalesJson(scales)},
                        {"calibration", cal_json},
                        {"nominal_scores", nominal_json},
                        {"kinds", kinds_json},
                        {"table2", table2},
                        {"windows", records}};
}

absl::StatusOr<RgbImage> SweepPlot(const nlohmann::json& report,
                                   const std::string& kind) {
  if (!report.contains("kinds") || !report["kinds"].contains(kind)) {
    return absl::InvalidArgumentError(
        absl::StrCat("the sweep report has no kind '", kind, "'"));
  }
  const nlohmann::json& k = report["kinds"][kind];
  const std::vector<std::pair<std::string, Rgb>> methods = {
      {"sweeping", {200, 40, 40}},
      {"global", {40, 80, 200}},
      {"reconstruction", {30, 150, 60}}};
  auto make = [&](const std::string& metric, const std::string& label) {
    PlotSpec spec;
    spec.title = absl::StrCat(kind, ": ", label, " (",
                              k["modality"].get<std::string>(), ")");
    spec.x_label =
        absl::StrCat("log10 magnitude (", k["unit"].get<std::string>(), ")");
    spec.y_label = absl::StrCat(label, " (%)");
    for (const auto& [name, color] : methods) {
      if (!k["points"][0]["methods"].contains(name)) continue;
      const Rgb light = {static_cast<uint8_t>(155 + color[0] / 2.5),
                         static_cast<uint8_t>(155 + color[1] / 2.5),
                         static_cast<uint8_t>(155 + color[2] / 2.5)};
      PlotSeries mid{name, color, {}, {}};
      PlotSeries lo{"", light, {}, {}}, hi{"", light, {}, {}};
      for (const nlohmann::json& p : k["points"]) {
        const double x = std::log10(p["magnitude"].get<double>());
        const nlohmann::json& r = p["methods"][name][metric];
        mid.x.push_back(x);
        mid.y.push_back(100 * r["rate"].get<double>());
        lo.x.push_back(x);
        lo.y.push_back(100 * r["ci95"][0].get<double>());
        hi.x.push_back(x);
        hi.y.push_back(100 * r["ci95"][1].get<double>());
        spec.points.push_back({x, mid.y.back(), color});
      }
      spec.series.push_back(std::move(lo));
      spec.series.push_back(std::move(hi));
      spec.series.push_back(std::move(mid));
    }
    spec.horizontal = {{50.0, {120, 120, 120}, "50%", true},
                       {0.0, {200, 200, 200}, "", true},
                       {100.0, {200, 200, 200}, "", true}};
    return RenderLinePlot(spec, 960, 420, 2);
  };
  const RgbImage top = make("time_mod", "Time-Mod");
  const RgbImage bottom = make("time", "Time");
  RgbImage out;
  out.width = top.width;
  out.height = top.height + bottom.height;
  out.rgb = top.rgb;
  out.rgb.insert(out.rgb.end(), bottom.rgb.begin(), bottom.rgb.end());
  return out;
}

}  // namespace mdf::sim
