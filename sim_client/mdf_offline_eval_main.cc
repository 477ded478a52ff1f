// mdf_offline_eval: RESULTS.md Table 2 (anomaly localization and
// detection, the magnitude sweep) and the state-estimation figure, on
// held-out recorded demonstrations, against a running mdf_server
// (sim_client/offline_eval.h, sim_client/anomaly_sweep.h).
#include <cstdio>
#include <fstream>
#include <map>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/time/time.h"
#include "client/mdf_client.h"
#include "common/logging.h"
#include "common/parse_ints.h"
#include "model/model.h"
#include "sim_client/anomaly_sweep.h"
#include "sim_client/dataset.h"
#include "sim_client/offline_eval.h"

ABSL_FLAG(std::string, server, "127.0.0.1:50051", "MDF server host:port");
ABSL_FLAG(std::string, data, "",
          "held-out demonstrations (mdf_sim collect output), every split");
ABSL_FLAG(int, windows, 200, "windows to evaluate");
ABSL_FLAG(uint64_t, seed, 0, "seed of window choice, injections and noise");
ABSL_FLAG(std::string, out, "", "write the JSON report here");
ABSL_FLAG(double, cloud_fraction, 0.2,
          "anomaly: share of pcd_partial points replaced by random points");
ABSL_FLAG(double, wrench_sigma_scale, 3.0,
          "anomaly: wrench noise std as a multiple of the data's per-dim std");
ABSL_FLAG(int, draws, 0, "anomaly: ScoreAnomaly draws (0 = model default)");
ABSL_FLAG(std::string, levels, "",
          "anomaly: ScoreAnomaly noise levels, e.g. 300,500,700 (empty = the "
          "model's default levels)");
ABSL_FLAG(bool, reconstruction, true,
          "anomaly: also run the reconstruction-error baseline (T·M Sample "
          "calls per window)");
ABSL_FLAG(int, history, 2, "state: observed frames per estimate");
ABSL_FLAG(int, steps, 0, "state, policy: DDIM steps (0 = model default)");
ABSL_FLAG(int, num_samples, 0,
          "policy: consensus sampling, the mean of this many samples per "
          "chunk (0/1 = one)");
ABSL_FLAG(std::optional<double>, eta, std::nullopt,
          "state, policy: DDIM eta in [0, 1] (unset = model default)");
ABSL_FLAG(int, horizon, 8, "policy: actions per chunk");
ABSL_FLAG(bool, estimate_state, true, "policy: also sample history pcd_full");
ABSL_FLAG(int, max_start, 0,
          "policy: windows start in frames [1, N] (the approach); 0 = "
          "anywhere");
ABSL_FLAG(
    std::string, drop, "",
    "policy: frame fields left out (pcd_partial,wrench,proprio,action), an "
    "ablation");
ABSL_FLAG(std::string, figure, "", "state: PNG of partial / estimate / truth");
ABSL_FLAG(std::string, calibration_data, "",
          "sweep: nominal demonstrations for the magnitudes' scales and the "
          "global/reconstruction statistics (not the evaluation demos)");
ABSL_FLAG(std::string, model_file, "",
          "sweep, state: the served model file (sweep: its anomaly_nominal "
          "z-scores sweeping; state: its autoencoder reconstructs the true "
          "pcd_full, the upper bound); its sha256 must match the server's");
ABSL_FLAG(std::string, train_data, "",
          "state: training demonstrations for the mean-cloud and "
          "nearest-neighbour baselines");
ABSL_FLAG(int, train_stride, 4, "state: every N-th training frame");
ABSL_FLAG(int, hole_panels, 3,
          "state: single windows in the hole figure (after the pooled one)");
ABSL_FLAG(std::string, hole_figure, "",
          "state: PNG of truth vs estimate around the hole (top view)");
ABSL_FLAG(int, windows_per_point, 24,
          "sweep: injected windows per (kind, magnitude)");
ABSL_FLAG(int, nominal_windows, 96, "sweep: nominal evaluation windows");
ABSL_FLAG(int, calibration_windows, 48,
          "sweep: nominal windows of --calibration_data");
ABSL_FLAG(std::string, kinds, "",
          "sweep: anomaly kinds (comma-separated; empty = all)");
ABSL_FLAG(std::string, wrench_phase, "any",
          "sweep: onset phase of the wrench kinds' windows: any, free or "
          "contact (reported as <kind>@free / <kind>@contact)");
ABSL_FLAG(std::string, plot_dir, "",
          "sweep: write <kind>.png (accuracy vs magnitude) here");
ABSL_FLAG(double, timeout_s, 60.0, "per-call deadline (s)");
ABSL_FLAG(std::string, log_level, "info", "spdlog level");

namespace {

// Every demo of a collect file (train and valid masks).
absl::StatusOr<std::vector<mdf::sim::EpisodeRecord>> ReadAll(
    const std::string& path) {
  std::vector<mdf::sim::EpisodeRecord> episodes;
  for (const char* split : {"train", "valid"}) {
    absl::StatusOr<std::vector<std::string>> names =
        mdf::sim::ReadMask(path, split);
    if (!names.ok()) return names.status();
    for (const std::string& n : *names) {
      absl::StatusOr<mdf::sim::EpisodeRecord> e = mdf::sim::ReadDemo(path, n);
      if (!e.ok()) return e.status();
      episodes.push_back(*std::move(e));
    }
  }
  return episodes;
}

// --model_file, after checking that it is the file the server serves.
absl::StatusOr<std::shared_ptr<const mdf::Model>> LoadServedModel(
    mdf::client::MdfClient& client) {
  const std::string path = absl::GetFlag(FLAGS_model_file);
  absl::StatusOr<std::shared_ptr<const mdf::Model>> model =
      mdf::Model::Load(path);
  if (!model.ok()) return model.status();
  absl::StatusOr<mdf::v1::ModelInfo> info = client.GetModelInfo();
  if (!info.ok()) return info.status();
  if (info->checksum() != (*model)->checksum()) {
    return absl::FailedPreconditionError(
        absl::StrCat("--model_file sha256 ", (*model)->checksum(),
                     " is not the served model's ", info->checksum()));
  }
  return model;
}

// The sweep subcommand: the model file's nominal statistics, the run, the
// plots.
absl::StatusOr<nlohmann::json> RunSweep(
    mdf::client::MdfClient& client,
    const std::vector<mdf::sim::EpisodeRecord>& episodes) {
  const std::string cal_path = absl::GetFlag(FLAGS_calibration_data);
  const std::string model_path = absl::GetFlag(FLAGS_model_file);
  if (cal_path.empty() || model_path.empty()) {
    return absl::InvalidArgumentError(
        "sweep needs --calibration_data and --model_file");
  }
  absl::StatusOr<std::vector<mdf::sim::EpisodeRecord>> calibration =
      ReadAll(cal_path);
  if (!calibration.ok()) return calibration.status();
  absl::StatusOr<std::shared_ptr<const mdf::Model>> model =
      LoadServedModel(client);
  if (!model.ok()) return model.status();
  std::map<std::string, mdf::sim::NominalStat> file_nominal;
  for (const mdf::ModalityConfig& m : (*model)->config().modalities) {
    if (m.anomaly_nominal.has_value()) {
      file_nominal[m.name] = {m.anomaly_nominal->mean, m.anomaly_nominal->std};
    }
  }
  mdf::sim::AnomalySweepOptions o;
  o.windows_per_point = absl::GetFlag(FLAGS_windows_per_point);
  o.nominal_windows = absl::GetFlag(FLAGS_nominal_windows);
  o.calibration_windows = absl::GetFlag(FLAGS_calibration_windows);
  o.seed = absl::GetFlag(FLAGS_seed);
  o.draws = absl::GetFlag(FLAGS_draws);
  absl::StatusOr<std::vector<int>> levels =
      mdf::ParseInts(absl::GetFlag(FLAGS_levels), "levels");
  if (!levels.ok()) return levels.status();
  o.levels = *std::move(levels);
  o.reconstruction = absl::GetFlag(FLAGS_reconstruction);
  const std::string phase = absl::GetFlag(FLAGS_wrench_phase);
  using Phase = mdf::sim::AnomalySweepOptions::Phase;
  if (phase == "free") {
    o.wrench_phase = Phase::kFree;
  } else if (phase == "contact") {
    o.wrench_phase = Phase::kContact;
  } else if (phase != "any") {
    return absl::InvalidArgumentError(
        "--wrench_phase must be any, free or contact");
  }
  for (absl::string_view k :
       absl::StrSplit(absl::GetFlag(FLAGS_kinds), ',', absl::SkipEmpty())) {
    absl::StatusOr<mdf::sim::AnomalyKind> kind =
        mdf::sim::ParseAnomalyKind(std::string(k));
    if (!kind.ok()) return kind.status();
    o.kinds.push_back(*kind);
  }
  absl::StatusOr<nlohmann::json> report = mdf::sim::RunAnomalySweep(
      client, episodes, *calibration, file_nominal, o);
  if (!report.ok()) return report;
  report->at("options")["data"] = absl::GetFlag(FLAGS_data);
  report->at("options")["calibration_data"] = cal_path;
  std::printf("%-16s %-16s %-10s %-22s %s\n", "kind", "method", "magnitude",
              "Time-Mod (95 % CI)", "AUROC");
  for (const auto& [kind, k] : (*report)["kinds"].items()) {
    for (const nlohmann::json& p : k["points"]) {
      for (const auto& [method, r] : p["methods"].items()) {
        std::printf("%-16s %-16s %-10g %5.1f %% (%4.1f-%5.1f)   %.3f\n",
                    kind.c_str(), method.c_str(), p["magnitude"].get<double>(),
                    100 * r["time_mod"]["rate"].get<double>(),
                    100 * r["time_mod"]["ci95"][0].get<double>(),
                    100 * r["time_mod"]["ci95"][1].get<double>(),
                    r["auroc"].is_number() ? r["auroc"].get<double>() : -1.0);
      }
    }
    if (const std::string dir = absl::GetFlag(FLAGS_plot_dir); !dir.empty()) {
      absl::StatusOr<mdf::sim::RgbImage> img =
          mdf::sim::SweepPlot(*report, kind);
      if (!img.ok()) return img.status();
      if (absl::Status s = mdf::sim::WritePng(dir + "/" + kind + ".png", *img);
          !s.ok()) {
        return s;
      }
    }
  }
  return report;
}

// The state subcommand: EstimateState against its baselines.
absl::StatusOr<nlohmann::json> RunState(
    mdf::client::MdfClient& client,
    const std::vector<mdf::sim::EpisodeRecord>& episodes) {
  mdf::sim::StateEvalOptions o;
  o.windows = absl::GetFlag(FLAGS_windows);
  o.seed = absl::GetFlag(FLAGS_seed);
  o.history = absl::GetFlag(FLAGS_history);
  o.steps = absl::GetFlag(FLAGS_steps);
  if (const auto eta = absl::GetFlag(FLAGS_eta)) o.eta = float(*eta);
  o.figure_png = absl::GetFlag(FLAGS_figure);
  o.hole_figure_png = absl::GetFlag(FLAGS_hole_figure);
  o.hole_panels = absl::GetFlag(FLAGS_hole_panels);
  std::shared_ptr<const mdf::Model> model;
  if (!absl::GetFlag(FLAGS_model_file).empty()) {
    auto loaded = LoadServedModel(client);
    if (!loaded.ok()) return loaded.status();
    model = *std::move(loaded);
    const auto full = model->config().ModalityIndex("pcd_full");
    if (!full.ok()) return full.status();
    o.autoencode =
        [model, m = *full, steps = o.steps](
            const mdf::pointcloud::PointMatrix& cloud,
            uint64_t seed) -> absl::StatusOr<mdf::pointcloud::PointMatrix> {
      const int n = static_cast<int>(cloud.rows());
      // PointMatrix is row-major [n, 3]: the encoder's xyz layout.
      absl::StatusOr<std::vector<float>> latent = model->EncodeCloud(
          m, std::span<const float>(cloud.data(), size_t(n) * 3), n);
      if (!latent.ok()) return latent.status();
      absl::StatusOr<std::vector<float>> xyz =
          model->DecodeCloud(m, *latent, n, steps > 0 ? steps : 10, 0.0f, seed);
      if (!xyz.ok()) return xyz.status();
      mdf::pointcloud::PointMatrix out(n, 3);
      std::copy(xyz->begin(), xyz->end(), out.data());
      return out;
    };
  }
  std::optional<mdf::sim::StateBaselines> baselines;
  if (const std::string train = absl::GetFlag(FLAGS_train_data);
      !train.empty()) {
    auto demos = ReadAll(train);
    if (!demos.ok()) return demos.status();
    auto built = mdf::sim::StateBaselines::Build(
        *demos, absl::GetFlag(FLAGS_train_stride), o.seed);
    if (!built.ok()) return built.status();
    baselines = *std::move(built);
    o.baselines = &*baselines;
    spdlog::info("state baselines: {} training frames",
                 baselines->num_frames());
  }
  absl::StatusOr<nlohmann::json> report =
      mdf::sim::RunStateEval(client, episodes, o);
  if (report.ok()) {
    const auto& r = *report;
    std::printf(
        "Chamfer to ground truth over %d windows: estimate %.2f mm "
        "(median %.2f), partial-cloud baseline %.2f mm (median %.2f); "
        "estimate better in %.0f %%\n",
        o.windows, 1e3 * r["estimate_chamfer_m"]["mean"].get<double>(),
        1e3 * r["estimate_chamfer_m"]["median"].get<double>(),
        1e3 * r["partial_baseline_chamfer_m"]["mean"].get<double>(),
        1e3 * r["partial_baseline_chamfer_m"]["median"].get<double>(),
        100 * r["estimate_better_fraction"].get<double>());
    for (const auto& [name, m] : r["methods"].items()) {
      std::printf(
          "  %-18s Chamfer %6.2f mm (median %6.2f)  F@%.0fmm %.3f  "
          "estimate closer in %3.0f %%\n",
          name.c_str(), 1e3 * m["chamfer_m"]["mean"].get<double>(),
          1e3 * m["chamfer_m"]["median"].get<double>(), 1e3 * o.fscore_tau,
          m["fscore"]["mean"].get<double>(),
          100 * m["estimate_better_fraction"].get<double>());
    }
  }
  return report;
}

}  // namespace

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage(
      "mdf_offline_eval anomaly|sweep|state|policy --server=H:P "
      "--data=heldout.h5 "
      "[--windows N] [--out report.json]");
  std::vector<char*> args = absl::ParseCommandLine(argc, argv);
  if (absl::Status s = mdf::InitLogging(absl::GetFlag(FLAGS_log_level));
      !s.ok()) {
    std::fprintf(stderr, "%s\n", std::string(s.message()).c_str());
    return 2;
  }
  const std::string cmd = args.size() == 2 ? args[1] : "";
  if (cmd != "anomaly" && cmd != "sweep" && cmd != "state" && cmd != "policy") {
    std::fprintf(
        stderr, "usage: mdf_offline_eval anomaly|sweep|state|policy [flags]\n");
    return 2;
  }
  const std::string data = absl::GetFlag(FLAGS_data);
  if (data.empty()) {
    spdlog::error("--data is required");
    return 2;
  }
  absl::StatusOr<std::vector<mdf::sim::EpisodeRecord>> read = ReadAll(data);
  if (!read.ok()) {
    spdlog::error("{}: {}", data, read.status().ToString());
    return 1;
  }
  std::vector<mdf::sim::EpisodeRecord> episodes = *std::move(read);
  spdlog::info("{} episodes from {}", episodes.size(), data);

  mdf::client::ClientOptions co;
  co.target = absl::GetFlag(FLAGS_server);
  co.timeout = absl::Seconds(absl::GetFlag(FLAGS_timeout_s));
  auto client = mdf::client::MdfClient::Connect(co);
  if (!client.ok()) {
    spdlog::error("connect: {}", client.status().ToString());
    return 1;
  }
  absl::StatusOr<nlohmann::json> report;
  if (cmd == "sweep") {
    report = RunSweep(**client, episodes);
  } else if (cmd == "anomaly") {
    mdf::sim::AnomalyEvalOptions o;
    o.windows = absl::GetFlag(FLAGS_windows);
    o.seed = absl::GetFlag(FLAGS_seed);
    o.cloud_fraction = absl::GetFlag(FLAGS_cloud_fraction);
    o.wrench_sigma_scale = absl::GetFlag(FLAGS_wrench_sigma_scale);
    o.draws = absl::GetFlag(FLAGS_draws);
    absl::StatusOr<std::vector<int>> levels =
        mdf::ParseInts(absl::GetFlag(FLAGS_levels), "levels");
    if (!levels.ok()) {
      std::fprintf(stderr, "%s\n", levels.status().ToString().c_str());
      return 2;
    }
    o.levels = *std::move(levels);
    o.reconstruction = absl::GetFlag(FLAGS_reconstruction);
    report = mdf::sim::RunAnomalyEval(**client, episodes, o);
    if (report.ok()) {
      std::printf("method          type         Time     Time-Mod\n");
      for (const auto& [method, r] : (*report)["results"].items()) {
        for (const auto& [type, v] : r.items()) {
          std::printf("%-15s %-12s %5.1f %%  %5.1f %%\n", method.c_str(),
                      type.c_str(), 100 * v["time_accuracy"].get<double>(),
                      100 * v["time_mod_accuracy"].get<double>());
        }
      }
    }
  } else if (cmd == "policy") {
    mdf::sim::PolicyEvalOptions o;
    o.windows = absl::GetFlag(FLAGS_windows);
    o.seed = absl::GetFlag(FLAGS_seed);
    o.history = absl::GetFlag(FLAGS_history);
    o.horizon = absl::GetFlag(FLAGS_horizon);
    o.steps = absl::GetFlag(FLAGS_steps);
    if (const auto eta = absl::GetFlag(FLAGS_eta)) o.eta = float(*eta);
    o.num_samples = absl::GetFlag(FLAGS_num_samples);
    o.estimate_state = absl::GetFlag(FLAGS_estimate_state);
    o.max_start = absl::GetFlag(FLAGS_max_start);
    o.drop = absl::StrSplit(absl::GetFlag(FLAGS_drop), ',', absl::SkipEmpty());
    report = mdf::sim::RunPolicyEval(**client, episodes, o);
    if (report.ok()) std::printf("%s\n", report->dump(2).c_str());
  } else {
    report = RunState(**client, episodes);
  }
  if (!report.ok()) {
    spdlog::error("{}", report.status().ToString());
    return 1;
  }
  if (const std::string path = absl::GetFlag(FLAGS_out); !path.empty()) {
    std::ofstream out(path);
    out << report->dump(2) << "\n";
    if (!out) {
      spdlog::error("could not write {}", path);
      return 1;
    }
  }
  return 0;
}
