// mdf_sim_client: runs simulated peg-insertion episodes against an MDF server
// over StreamControl and reports success and chunk latency.
//
//   mdf_sim_client --server=127.0.0.1:50051 --episodes=10 --seed=1000
//                  --report=report.json [--raw_clouds] [--sampling_seed=7]
//   # live anomaly monitoring with a push at step 20, stop on alert:
//   mdf_sim_client --monitor --clock=paused --inject=push --inject_step=20
//                  --on_alert=stop
//   # 200 ms of server latency charged to the robot, reproducibly:
//   mdf_sim_client --clock=injected --latency_ms=200 --latency_jitter_ms=50
//
// Seed splits: --split=dev runs seeds from 1000 (1000-1999, for development
// and studies), --split=test from 7000 (7000-7999, reserved for final
// numbers); every report records the split, the served model's sha256 and
// all flags.
#include <cstdio>
#include <fstream>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/reflection.h"
#include "absl/flags/usage.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/time/time.h"
#include "client/mdf_client.h"
#include "common/logging.h"
#include "sim_client/closed_loop.h"

ABSL_FLAG(std::string, server, "127.0.0.1:50051",
          "MDF server host:port or gRPC target (e.g. dns:///svc:50051)");
ABSL_FLAG(std::string, lb_policy, "",
          "gRPC load-balancing policy: empty (pick_first) or round_robin");
ABSL_FLAG(int, episodes, 10, "episodes to run");
ABSL_FLAG(std::string, policy, "server",
          "server (the served MDF over StreamControl) or expert (the scripted "
          "expert, no server: the reference row of RESULTS.md Table 1)");
ABSL_FLAG(std::optional<uint64_t>, seed, std::nullopt,
          "seed of the first episode; episode i uses seed + i (training "
          "demonstrations use seeds below 1000 by convention); unset = the "
          "first seed of --split (1000 without one)");
ABSL_FLAG(std::string, split, "",
          "seed split: dev (seeds 1000-1999: development, studies) or test "
          "(7000-7999: reserved for final numbers); the episodes' seeds "
          "must lie in it. Empty = no check; the summary still says which "
          "split the seeds are in");
ABSL_FLAG(std::string, clock, "measured",
          "how chunk latency reaches the robot: measured (the simulation "
          "runs in real time while a chunk is computed; the robot finishes "
          "its current chunk, then holds, and skips the late actions of the "
          "new one), injected (the same with --latency_ms +- "
          "--latency_jitter_ms of simulated latency, reproducible; the "
          "simulation waits for the call) or paused (the simulation waits "
          "for every chunk: latency costs the robot nothing)");
ABSL_FLAG(double, latency_ms, 0.0,
          "--clock=injected: latency of every chunk in simulated ms");
ABSL_FLAG(double, latency_jitter_ms, 0.0,
          "--clock=injected: uniform jitter +- this (ms), seeded per "
          "episode and --latency_seed");
ABSL_FLAG(uint64_t, latency_seed, 0, "--clock=injected: jitter seed");
ABSL_FLAG(int, history, 2, "history frames per chunk (h)");
ABSL_FLAG(int, horizon, 8, "actions per chunk (H); h + H <= the model's t_max");
ABSL_FLAG(int, execute, 4, "actions executed per chunk (receding horizon)");
ABSL_FLAG(int, steps, 0, "DDIM steps; 0 = the model's default");
ABSL_FLAG(int, num_samples, 0,
          "consensus sampling: each chunk is the mean of this many samples "
          "drawn in one batch (0/1 = one sample; <= 64)");
ABSL_FLAG(int, contact_num_samples, -1,
          "switch consensus sampling at first contact: once the tared wrist "
          "force exceeds --contact_force_n the session's later chunks use "
          "this many samples (0/1 = one sample; the other sampling options "
          "stay), e.g. --num_samples=8 --contact_num_samples=1; -1 = no "
          "switch");
ABSL_FLAG(double, contact_force_n, 3.0,
          "contact threshold for --contact_num_samples: change of the wrist "
          "force from the episode's first reading (N)");
ABSL_FLAG(std::optional<double>, eta, std::nullopt,
          "DDIM eta in [0, 1]; unset = the served model's default");
ABSL_FLAG(std::string, mode, "policy", "policy or world_action");
ABSL_FLAG(bool, estimate_state, true,
          "also sample the history's privileged full cloud (MDF's implicit "
          "state estimation); false discards those cells");
ABSL_FLAG(std::string, absent, "",
          "comma-separated modalities the robot lacks (e.g. wrench)");
ABSL_FLAG(std::string, condition_levels, "",
          "comma-separated modality=level pairs: show those history cells to "
          "the model noised to that level (0..K-1) instead of clean, e.g. "
          "pcd_partial=200 for a camera the robot trusts less "
          "(SessionOptions.condition_levels)");
ABSL_FLAG(double, pcd_translate_m, 0.0,
          "per-frame random translation of the partial cloud, uniform in "
          "[-x, x] m per axis");
ABSL_FLAG(double, pcd_jitter_m, 0.0, "per-point Gaussian noise std (m)");
ABSL_FLAG(double, pcd_episode_offset_m, 0.0,
          "one constant translation of the partial cloud per episode, uniform "
          "in [-x, x] m per axis, as a miscalibrated camera gives");
ABSL_FLAG(double, pcd_dropout, 0.0, "fraction of points dropped (0..1)");
ABSL_FLAG(std::string, sensor_noise, "realistic",
          "the cell's camera and F/T sensor noise: realistic (default; depth "
          "noise growing with range, missing returns at grazing angles, F/T "
          "white noise and bias drift, SIM.md \"Sensor noise\") none "
          "(ideal sensors), camera_only or wrench_only (one sensor noisy)");
ABSL_FLAG(std::optional<double>, peg_offset_range_m, std::nullopt,
          "peg-in-hand offset drawn uniform in +-this per tool axis (m); "
          "unset = the cell's default (CellConfig::peg_offset_range, the "
          "training demos' range). A study knob: 0 = the peg centred");
ABSL_FLAG(bool, raw_clouds, false,
          "thin-client mode: send the camera's raw cloud (all ray hits, "
          "camera frame, with camera_to_base) and let the server preprocess "
          "it, instead of the locally preprocessed 512-point cloud "
          "(also spelled --raw-clouds)");
ABSL_FLAG(int64_t, sampling_seed, -1,
          "DDIM seed of every session (>= 0) so runs are reproducible, e.g. "
          "to compare --raw_clouds with local preprocessing; -1 = "
          "server-chosen");
ABSL_FLAG(bool, trace, false,
          "record per-step ground-truth progress (lateral error, depth, "
          "action) in the report");
ABSL_FLAG(double, timeout_s, 10.0, "per-call deadline (s)");
// Live anomaly monitoring.
ABSL_FLAG(bool, monitor, false,
          "turn on live anomaly monitoring (SessionOptions.monitoring): the "
          "server scores every frame; alerts per modality");
ABSL_FLAG(std::string, monitor_modalities, "",
          "comma-separated modalities to score (empty = all but the action)");
ABSL_FLAG(std::optional<double>, alert_threshold, std::nullopt,
          "z-score that raises an alert (unset = server default 5)");
ABSL_FLAG(std::optional<double>, clear_threshold, std::nullopt,
          "z-score below which an alert clears (unset = server default)");
ABSL_FLAG(int, raise_frames, 0,
          "consecutive anomalous frames to raise an alert (0 = default 1)");
ABSL_FLAG(int, clear_frames, 0,
          "consecutive nominal frames to clear an alert (0 = default 3)");
ABSL_FLAG(std::optional<uint64_t>, monitor_seed, std::nullopt,
          "seed of the scoring noise (unset = server-chosen)");
ABSL_FLAG(std::string, inject, "none",
          "disturbance: none | push (external force on the end effector) | "
          "distractor (an extra box in the camera view)");
ABSL_FLAG(int, inject_step, 20,
          "control step at which the disturbance starts (acts during that "
          "step: frame inject_step+1 is the first to show it)");
ABSL_FLAG(double, inject_force_n, 20.0, "push: horizontal force (N)");
ABSL_FLAG(int, inject_duration_steps, 10,
          "push: duration in control steps (the distractor stays)");
ABSL_FLAG(std::string, distractor_half_extents_m, "0.025,0.025,0.04",
          "distractor: box half extents x,y,z (m)");
ABSL_FLAG(std::string, on_alert, "continue",
          "reaction to a raised alert: stop | back_off | continue");
ABSL_FLAG(int, back_off_steps, 5, "back_off: steps retreating straight up");
ABSL_FLAG(int, detect_window_steps, 30,
          "an alert within this many steps after the injection is its "
          "detection; earlier ones are false alerts");
ABSL_FLAG(bool, record_scores, true,
          "keep every frame's scores in the report (for plots)");
ABSL_FLAG(std::string, report, "", "write a JSON report here");
ABSL_FLAG(std::string, log_level, "info", "spdlog level");

namespace {

struct SeedSplit {
  const char* name;
  uint64_t first, last;  // inclusive
};
// dev: the seeds every study so far used; test: reserved for final numbers
// (no script, demo or training set uses 7000-7999).
constexpr SeedSplit kSplits[] = {{"dev", 1000, 1999}, {"test", 7000, 7999}};

// The split seeds [first, last] are in, or "none" ("mixed" across splits).
std::string SplitOf(uint64_t first, uint64_t last) {
  for (const SeedSplit& s : kSplits) {
    if (first >= s.first && last <= s.last) return s.name;
  }
  for (const SeedSplit& s : kSplits) {
    if (first <= s.last && last >= s.first) return "mixed";
  }
  return "none";
}

// Every flag of this binary, name -> value as absl prints it, sorted: the
// canonical record of how a report was run.
nlohmann::json CanonicalFlags() {
  std::map<std::string, std::string> flags;
  for (const auto& [name, flag] : absl::GetAllFlags()) {
    if (absl::StrContains(flag->Filename(), "mdf_sim_client_main")) {
      flags[std::string(name)] = flag->CurrentValue();
    }
  }
  return flags;
}

}  // namespace

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage(
      "Runs simulated KUKA iiwa peg-insertion episodes against an MDF server "
      "over StreamControl; prints per-episode results, success rate with a "
      "95% CI and chunk latency.");
  // Accept the issue's "--raw-clouds" spelling (absl flags use _).
  std::vector<std::string> args(argv, argv + argc);
  for (std::string& a : args) {
    if (a == "--raw-clouds" || a.rfind("--raw-clouds=", 0) == 0) a[5] = '_';
  }
  std::vector<char*> cargs;
  for (std::string& a : args) cargs.push_back(a.data());
  absl::ParseCommandLine(static_cast<int>(cargs.size()), cargs.data());
  if (absl::Status s = mdf::InitLogging(absl::GetFlag(FLAGS_log_level));
      !s.ok()) {
    std::fprintf(stderr, "%s\n", std::string(s.message()).c_str());
    return 2;
  }

  const std::string policy = absl::GetFlag(FLAGS_policy);
  if (policy != "server" && policy != "expert") {
    spdlog::error("--policy must be server or expert, got '{}'", policy);
    return 2;
  }
  mdf::client::ClientOptions client_options;
  client_options.target = absl::GetFlag(FLAGS_server);
  client_options.lb_policy = absl::GetFlag(FLAGS_lb_policy);
  client_options.timeout = absl::Seconds(absl::GetFlag(FLAGS_timeout_s));
  auto client = mdf::client::MdfClient::Connect(client_options);
  if (!client.ok() && policy == "server") {
    spdlog::error("connect: {}", client.status().ToString());
    return 1;
  }

  mdf::sim::ClosedLoopOptions options;
  {
    absl::StatusOr<mdf::sim::LatencyClock> clock =
        mdf::sim::ParseLatencyClock(absl::GetFlag(FLAGS_clock));
    if (!clock.ok()) {
      spdlog::error("--{}", std::string(clock.status().message()));
      return 2;
    }
    options.latency.clock = *clock;
    options.latency.latency_ms = absl::GetFlag(FLAGS_latency_ms);
    options.latency.jitter_ms = absl::GetFlag(FLAGS_latency_jitter_ms);
    options.latency.seed = absl::GetFlag(FLAGS_latency_seed);
    if (*clock != mdf::sim::LatencyClock::kInjected &&
        (options.latency.latency_ms != 0.0 ||
         options.latency.jitter_ms != 0.0)) {
      spdlog::error("--latency_ms/--latency_jitter_ms need --clock=injected");
      return 2;
    }
    if (absl::GetFlag(FLAGS_monitor) &&
        *clock != mdf::sim::LatencyClock::kPaused) {
      spdlog::error(
          "--monitor needs --clock=paused (the runner waits for each frame's "
          "scores)");
      return 2;
    }
  }
  options.execute_actions = absl::GetFlag(FLAGS_execute);
  options.trace = absl::GetFlag(FLAGS_trace);
  mdf::v1::SessionOptions& session = options.session;
  session.set_history(absl::GetFlag(FLAGS_history));
  session.set_horizon(absl::GetFlag(FLAGS_horizon));
  session.mutable_sampling()->set_steps(absl::GetFlag(FLAGS_steps));
  session.mutable_sampling()->set_num_samples(absl::GetFlag(FLAGS_num_samples));
  if (const std::optional<double> eta = absl::GetFlag(FLAGS_eta)) {
    session.mutable_sampling()->set_eta(static_cast<float>(*eta));
  }
  session.set_estimate_state(absl::GetFlag(FLAGS_estimate_state));
  const std::string mode = absl::GetFlag(FLAGS_mode);
  if (mode == "policy") {
    session.set_mode(mdf::v1::SAMPLE_MODE_POLICY);
  } else if (mode == "world_action") {
    session.set_mode(mdf::v1::SAMPLE_MODE_WORLD_ACTION);
  } else {
    spdlog::error("--mode must be policy or world_action, got '{}'", mode);
    return 2;
  }
  for (absl::string_view m :
       absl::StrSplit(absl::GetFlag(FLAGS_absent), ',', absl::SkipEmpty())) {
    session.add_absent_modalities(std::string(m));
  }
  for (absl::string_view pair : absl::StrSplit(
           absl::GetFlag(FLAGS_condition_levels), ',', absl::SkipEmpty())) {
    const std::vector<absl::string_view> kv = absl::StrSplit(pair, '=');
    int level = 0;
    if (kv.size() != 2 || kv[0].empty() || !absl::SimpleAtoi(kv[1], &level)) {
      spdlog::error("--condition_levels: expected modality=level, got '{}'",
                    std::string(pair));
      return 2;
    }
    mdf::v1::ConditionLevel* l = session.add_condition_levels();
    l->set_modality(std::string(kv[0]));
    l->set_level(level);
  }
  if (const int64_t seed = absl::GetFlag(FLAGS_sampling_seed); seed >= 0) {
    session.mutable_sampling()->set_seed(static_cast<uint64_t>(seed));
  }
  session.set_robot_id("mdf_sim_client");
  options.raw_clouds = absl::GetFlag(FLAGS_raw_clouds);
  if (const int n = absl::GetFlag(FLAGS_contact_num_samples); n >= 0) {
    mdf::v1::SamplingOptions contact = session.sampling();
    contact.set_num_samples(n);
    options.contact_sampling = contact;
    options.contact_force_n = absl::GetFlag(FLAGS_contact_force_n);
  }
  options.corruption.translate_m = absl::GetFlag(FLAGS_pcd_translate_m);
  options.corruption.jitter_m = absl::GetFlag(FLAGS_pcd_jitter_m);
  options.corruption.episode_offset_m =
      absl::GetFlag(FLAGS_pcd_episode_offset_m);
  options.corruption.dropout = absl::GetFlag(FLAGS_pcd_dropout);

  if (absl::GetFlag(FLAGS_monitor)) {
    mdf::v1::MonitoringOptions* m = session.mutable_monitoring();
    for (absl::string_view name : absl::StrSplit(
             absl::GetFlag(FLAGS_monitor_modalities), ',', absl::SkipEmpty())) {
      m->add_modalities(std::string(name));
    }
    if (auto v = absl::GetFlag(FLAGS_alert_threshold)) {
      m->set_alert_threshold(*v);
    }
    if (auto v = absl::GetFlag(FLAGS_clear_threshold)) {
      m->set_clear_threshold(*v);
    }
    m->set_raise_frames(absl::GetFlag(FLAGS_raise_frames));
    m->set_clear_frames(absl::GetFlag(FLAGS_clear_frames));
    if (auto v = absl::GetFlag(FLAGS_monitor_seed)) m->set_seed(*v);
  }
  const std::string inject = absl::GetFlag(FLAGS_inject);
  if (inject == "push") {
    options.injection.kind = mdf::sim::InjectionKind::kPush;
  } else if (inject == "distractor") {
    options.injection.kind = mdf::sim::InjectionKind::kDistractor;
  } else if (inject != "none") {
    spdlog::error("--inject must be none, push or distractor, got '{}'",
                  inject);
    return 2;
  }
  options.injection.step = absl::GetFlag(FLAGS_inject_step);
  options.injection.force_n = absl::GetFlag(FLAGS_inject_force_n);
  options.injection.duration_steps = absl::GetFlag(FLAGS_inject_duration_steps);
  {
    std::vector<std::string> parts = absl::StrSplit(
        absl::GetFlag(FLAGS_distractor_half_extents_m), ',', absl::SkipEmpty());
    double v[3];
    if (parts.size() != 3 || !absl::SimpleAtod(parts[0], &v[0]) ||
        !absl::SimpleAtod(parts[1], &v[1]) ||
        !absl::SimpleAtod(parts[2], &v[2]) || v[0] <= 0 || v[1] <= 0 ||
        v[2] <= 0) {
      spdlog::error("--distractor_half_extents_m must be x,y,z > 0 (m)");
      return 2;
    }
    options.injection.distractor_half_extents =
        Eigen::Vector3d(v[0], v[1], v[2]);
  }
  const std::string on_alert = absl::GetFlag(FLAGS_on_alert);
  if (on_alert == "stop") {
    options.monitor.on_alert = mdf::sim::AlertReaction::kStop;
  } else if (on_alert == "back_off") {
    options.monitor.on_alert = mdf::sim::AlertReaction::kBackOff;
  } else if (on_alert != "continue") {
    spdlog::error("--on_alert must be stop, back_off or continue, got '{}'",
                  on_alert);
    return 2;
  }
  options.monitor.back_off_steps = absl::GetFlag(FLAGS_back_off_steps);
  options.monitor.detect_window_steps =
      absl::GetFlag(FLAGS_detect_window_steps);
  options.monitor.record_scores = absl::GetFlag(FLAGS_record_scores);

  mdf::sim::CellConfig cell_config;
  const absl::StatusOr<mdf::sim::SensorNoise> sensor_noise =
      mdf::sim::ParseSensorNoise(absl::GetFlag(FLAGS_sensor_noise));
  if (!sensor_noise.ok()) {
    spdlog::error("--sensor_noise: {}", sensor_noise.status().ToString());
    return 2;
  }
  mdf::sim::ApplySensorNoise(*sensor_noise, cell_config);
  if (const auto r = absl::GetFlag(FLAGS_peg_offset_range_m)) {
    cell_config.peg_offset_range = *r;
  }
  mdf::sim::ClosedLoopRunner runner(client.ok() ? client->get() : nullptr,
                                    options, cell_config);
  std::vector<mdf::sim::EpisodeResult> results;
  const int episodes = absl::GetFlag(FLAGS_episodes);
  const std::string split = absl::GetFlag(FLAGS_split);
  const SeedSplit* chosen = nullptr;
  for (const SeedSplit& s : kSplits) {
    if (split == s.name) chosen = &s;
  }
  if (!split.empty() && chosen == nullptr) {
    spdlog::error("--split must be dev or test, got '{}'", split);
    return 2;
  }
  const uint64_t seed0 =
      absl::GetFlag(FLAGS_seed)
          .value_or(chosen != nullptr ? chosen->first : 1000);
  const uint64_t seed_last =
      seed0 + static_cast<uint64_t>(std::max(episodes, 1)) - 1;
  if (chosen != nullptr &&
      (seed0 < chosen->first || seed_last > chosen->last)) {
    spdlog::error("--split={}: seeds {}-{} leave its range {}-{}", split, seed0,
                  seed_last, chosen->first, chosen->last);
    return 2;
  }
  const std::string seed_split = SplitOf(seed0, seed_last);
  for (int i = 0; i < episodes; ++i) {
    absl::StatusOr<mdf::sim::EpisodeResult> r =
        policy == "expert"
            ? mdf::sim::RunExpertEpisode(seed0 + i, cell_config, options.trace)
            : runner.RunEpisode(seed0 + i);
    if (!r.ok()) {
      spdlog::error("episode seed {}: {}", seed0 + i, r.status().ToString());
      return 1;
    }
    const auto s = mdf::sim::Summarize({*r});
    std::printf(
        "episode %3d seed %llu: %-7s  %5.1f s sim  lateral %4.1f mm  depth "
        "%5.1f mm  %3d chunks  latency p50 %.1f ms p99 %.1f ms  skipped %d "
        "held %d  (%s v%lld)  actions %016llx\n",
        i, static_cast<unsigned long long>(r->seed),
        r->success ? "SUCCESS" : "fail", r->sim_seconds,
        1e3 * r->final_lateral_error_m, 1e3 * r->final_depth_m,
        r->chunks_received, 1e3 * s.latency_p50_s, 1e3 * s.latency_p99_s,
        s.actions_skipped, s.steps_held, r->model_name.c_str(),
        static_cast<long long>(r->model_version),
        static_cast<unsigned long long>(r->action_digest));
    if (r->monitored) {
      std::string alerts;
      for (const mdf::sim::AlertRecord& a : r->alerts) {
        if (!a.raised) continue;
        alerts +=
            absl::StrCat(alerts.empty() ? "" : ", ", a.modality, "@", a.step);
      }
      std::printf(
          "    monitor: %s at step %d; alerts [%s]; %s%s%s\n",
          mdf::sim::InjectionKindName(r->injection), r->injection_step,
          alerts.c_str(),
          r->detected
              ? absl::StrCat("detected by ", r->detection_modality, " after ",
                             r->detection_delay_steps, " steps")
                    .c_str()
              : "not detected",
          r->false_alerts > 0
              ? absl::StrCat(", ", r->false_alerts, " false").c_str()
              : "",
          r->reaction.empty()
              ? ""
              : absl::StrCat(", ", r->reaction, " at step ", r->reaction_step)
                    .c_str());
    }
    std::fflush(stdout);
    results.push_back(*std::move(r));
  }
  const mdf::sim::Summary summary = mdf::sim::Summarize(results);
  std::printf(
      "success %d/%d = %.1f%% (95%% CI %.1f–%.1f%%), mean insertion %.2f s, "
      "chunk latency p50 %.1f ms p99 %.1f ms\n",
      summary.successes, summary.episodes, 100 * summary.success_rate,
      100 * summary.ci95_low, 100 * summary.ci95_high, summary.mean_insertion_s,
      1e3 * summary.latency_p50_s, 1e3 * summary.latency_p99_s);
  std::printf(
      "seeds %llu-%llu (split: %s), clock %s: %d actions skipped over %d "
      "chunks, %d steps held, charged latency p50 %.1f ms max %.1f ms\n",
      static_cast<unsigned long long>(seed0),
      static_cast<unsigned long long>(seed_last), seed_split.c_str(),
      mdf::sim::LatencyClockName(options.latency.clock),
      summary.actions_skipped, summary.chunks, summary.steps_held,
      1e3 * summary.charged_latency_p50_s, 1e3 * summary.charged_latency_max_s);
  if (summary.monitored > 0) {
    std::printf(
        "monitoring: detected %d/%d injected (%.1f%%), attributed %d/%d "
        "(%.1f%%), false alerts %d (%.2f per episode), median delay %.1f "
        "steps (%.2f s), scoring latency p50 %.1f ms p99 %.1f ms\n",
        summary.detected, summary.injected, 100 * summary.detection_rate,
        summary.attributed, summary.detected,
        100 * summary.attribution_accuracy, summary.false_alerts,
        summary.false_alerts_per_episode, summary.median_delay_steps,
        summary.median_delay_s, 1e3 * summary.score_latency_p50_s,
        1e3 * summary.score_latency_p99_s);
  }
  if (const std::string path = absl::GetFlag(FLAGS_report); !path.empty()) {
    std::ofstream out(path);
    nlohmann::json report = mdf::sim::ReportJson(options, results, summary);
    report["split"] = seed_split;
    report["flags"] = CanonicalFlags();
    // The served model, from the sessions (every episode's must agree).
    nlohmann::json model = {
        {"name", results.empty() ? "" : results[0].model_name},
        {"version", results.empty() ? 0 : results[0].model_version},
        {"sha256", results.empty() ? "" : results[0].model_sha256},
        {"weight_precision",
         results.empty() ? "" : results[0].weight_precision}};
    for (const mdf::sim::EpisodeResult& r : results) {
      if (r.model_sha256 != results[0].model_sha256) model["sha256"] = "mixed";
      if (r.weight_precision != results[0].weight_precision) {
        model["weight_precision"] = "mixed";
      }
    }
    report["model"] = model;
    out << report.dump(2) << "\n";
    if (!out) {
      spdlog::error("could not write {}", path);
      return 1;
    }
  }
  return 0;
}
