// mdf_offline_eval: RESULTS.md Table 2 (anomaly localization) and the
// state-estimation figure, on held-out recorded demonstrations, against a
// running mdf_server (sim_client/offline_eval.h).
#include <cstdio>
#include <fstream>
#include <optional>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/strings/str_split.h"
#include "absl/time/time.h"
#include "client/mdf_client.h"
#include "common/logging.h"
#include "common/parse_ints.h"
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
ABSL_FLAG(double, timeout_s, 60.0, "per-call deadline (s)");
ABSL_FLAG(std::string, log_level, "info", "spdlog level");

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage(
      "mdf_offline_eval anomaly|state|policy --server=H:P --data=heldout.h5 "
      "[--windows N] [--out report.json]");
  std::vector<char*> args = absl::ParseCommandLine(argc, argv);
  if (absl::Status s = mdf::InitLogging(absl::GetFlag(FLAGS_log_level));
      !s.ok()) {
    std::fprintf(stderr, "%s\n", std::string(s.message()).c_str());
    return 2;
  }
  const std::string cmd = args.size() == 2 ? args[1] : "";
  if (cmd != "anomaly" && cmd != "state" && cmd != "policy") {
    std::fprintf(stderr,
                 "usage: mdf_offline_eval anomaly|state|policy [flags]\n");
    return 2;
  }
  const std::string data = absl::GetFlag(FLAGS_data);
  if (data.empty()) {
    spdlog::error("--data is required");
    return 2;
  }
  std::vector<mdf::sim::EpisodeRecord> episodes;
  for (const char* split : {"train", "valid"}) {
    auto names = mdf::sim::ReadMask(data, split);
    if (!names.ok()) {
      spdlog::error("{}: {}", data, names.status().ToString());
      return 1;
    }
    for (const std::string& n : *names) {
      auto e = mdf::sim::ReadDemo(data, n);
      if (!e.ok()) {
        spdlog::error("{}: {}", n, e.status().ToString());
        return 1;
      }
      episodes.push_back(*std::move(e));
    }
  }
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
  if (cmd == "anomaly") {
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
    mdf::sim::StateEvalOptions o;
    o.windows = absl::GetFlag(FLAGS_windows);
    o.seed = absl::GetFlag(FLAGS_seed);
    o.history = absl::GetFlag(FLAGS_history);
    o.steps = absl::GetFlag(FLAGS_steps);
    if (const auto eta = absl::GetFlag(FLAGS_eta)) o.eta = float(*eta);
    o.figure_png = absl::GetFlag(FLAGS_figure);
    report = mdf::sim::RunStateEval(**client, episodes, o);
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
    }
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
