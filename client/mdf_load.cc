// mdf_load: load tester for an MDF server.
//
// Unary mode (SampleActions with synthetic frames matching ModelInfo):
//   closed loop: --concurrency workers, each sends its next request when the
//                previous one returns;
//   open loop:   --rate requests/s in total, sent on schedule whatever the
//                server does (latency counted from the scheduled send time,
//                so a slow server cannot hide queueing: no coordinated
//                omission).
// Stream mode: --sessions StreamControl sessions, each sending frames at
//   --stream_hz, --sessions_per_connection of them per connection; a chunk
//   is late when it arrives more than one control period after the frame it
//   answers was sent.
// Mixed mode: both at once (the streams and the unary closed loop or open
//   loop), reported apart under "stream" and "unary" (soak tests).
//
// A closed-loop worker that gets UNAVAILABLE (no model, draining) or
// CANCELLED (the server's gRPC stopping) waits before its next request with
// the client's exponential backoff and jitter (client/retry.h), so a
// draining server is not hammered.
//
// Prints RPS, latency p50/p90/p99/p99.9, server overhead (end-to-end minus
// the server's reported denoising time, compute_seconds: so it includes
// queueing, validation, point-cloud encoding unless --clouds=false, response
// building and the gRPC round trip), status-code counts, late-chunk rate;
// --json_out writes the same as JSON. --raw_cloud_points=N sends raw camera
// clouds of N points instead of model-ready ones (the server preprocesses
// them), so the two can be timed side by side.
#include <algorithm>
#include <atomic>
#include <cmath>
#include <fstream>
#include <iostream>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/strings/str_format.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/clock.h"
#include "client/mdf_client.h"
#include "client/retry.h"
#include "client/synthetic.h"
#include "common/logging.h"
#include "common/secret_flags.h"
#include "nlohmann/json.hpp"

ABSL_FLAG(std::string, target, "127.0.0.1:50051",
          "server host:port or gRPC target (e.g. dns:///svc:50051)");
ABSL_FLAG(std::string, lb_policy, "",
          "gRPC load-balancing policy: empty (pick_first) or round_robin");
ABSL_FLAG(std::string, mode, "unary", "unary | stream | mixed");
ABSL_FLAG(int, concurrency, 1, "unary closed loop: concurrent workers");
ABSL_FLAG(double, rate, 0.0,
          "unary open loop: total requests/s (0 = closed loop)");
ABSL_FLAG(double, duration_s, 10.0, "measured duration (s)");
ABSL_FLAG(double, warmup_s, 1.0, "load before measuring, not counted (s)");
ABSL_FLAG(int, history, 2, "history frames h");
ABSL_FLAG(int, horizon, 4, "actions per chunk H");
ABSL_FLAG(int, steps, 10, "DDIM steps per request");
ABSL_FLAG(int, num_samples, 0,
          "consensus chains per request (SamplingOptions.num_samples; 0 = "
          "one sample)");
ABSL_FLAG(int, timeout_ms, 5000, "deadline per request (ms)");
ABSL_FLAG(int, sessions, 1, "stream: concurrent StreamControl sessions");
ABSL_FLAG(int, sessions_per_connection, 50,
          "stream: sessions sharing one connection; more sessions open more "
          "connections (the server caps the streams of one connection: "
          "--max_concurrent_streams_per_connection, default 100)");
ABSL_FLAG(double, stream_hz, 10.0, "stream: frames per second per session");
ABSL_FLAG(std::string, auth_token, "", "bearer token");
ABSL_FLAG(std::string, auth_token_file, "",
          "file holding --auth_token (content, trailing newline stripped); "
          "keeps it out of the process list. Not with --auth_token");
ABSL_FLAG(std::string, rpc, "sample_actions",
          "unary closed loop: sample_actions | get_model_info (the latter "
          "measures the bare gRPC round trip of this machine)");
ABSL_FLAG(bool, clouds, true,
          "send point clouds (false: vector modalities only, so the "
          "server-overhead figure excludes point-cloud encoding)");
ABSL_FLAG(int, raw_cloud_points, 0,
          "send pcd_partial as a raw camera cloud of this many points "
          "(camera frame + camera_to_base, about 70 % inside the model's "
          "workspace) for the server to preprocess; 0 = model-ready clouds. "
          "Needs a model whose ModelInfo has raw_cloud_preprocessing");
ABSL_FLAG(std::string, json_out, "", "write the report as JSON here");
ABSL_FLAG(bool, monitor, false,
          "stream: turn on live anomaly monitoring in every session "
          "(SessionOptions.monitoring, default options) and measure the "
          "scores' latency too");

namespace {

using Clock = std::chrono::steady_clock;

double Seconds(Clock::duration d) {
  return std::chrono::duration<double>(d).count();
}

struct Recorder {
  absl::Mutex mu;
  std::vector<double> latency ABSL_GUARDED_BY(mu);   // s, OK calls.
  std::vector<double> overhead ABSL_GUARDED_BY(mu);  // s, OK calls.
  std::map<std::string, int64_t> codes ABSL_GUARDED_BY(mu);
  int64_t chunks ABSL_GUARDED_BY(mu) = 0;
  int64_t late ABSL_GUARDED_BY(mu) = 0;
  int64_t frames ABSL_GUARDED_BY(mu) = 0;
  int64_t skipped ABSL_GUARDED_BY(mu) = 0;
  // Monitored streams: frame sent → its FrameScores received (s).
  std::vector<double> score_latency ABSL_GUARDED_BY(mu);
  int64_t unscored ABSL_GUARDED_BY(mu) = 0;
  std::atomic<bool> measuring{false};

  void Record(grpc::StatusCode code, double latency_s, double engine_s) {
    if (!measuring) return;
    absl::MutexLock lock(&mu);
    codes[absl::StatusCodeToString(static_cast<absl::StatusCode>(code))]++;
    if (code == grpc::StatusCode::OK) {
      latency.push_back(latency_s);
      if (engine_s >= 0) overhead.push_back(latency_s - engine_s);
    }
  }
};

double Percentile(std::vector<double> v, double p) {
  if (v.empty()) return NAN;
  std::sort(v.begin(), v.end());
  const size_t i = std::min(
      v.size() - 1, static_cast<size_t>(std::ceil(p / 100.0 * v.size())) - 1);
  return v[i];
}

nlohmann::json Summary(const std::vector<double>& v) {
  nlohmann::json j;
  for (double p : {50.0, 90.0, 99.0, 99.9}) {
    j[absl::StrFormat("p%g_ms", p)] = Percentile(v, p) * 1e3;
  }
  double sum = 0;
  for (double x : v) sum += x;
  j["mean_ms"] = v.empty() ? NAN : sum / v.size() * 1e3;
  j["max_ms"] = v.empty() ? NAN : *std::max_element(v.begin(), v.end()) * 1e3;
  j["count"] = v.size();
  return j;
}

// With --raw_cloud_points, frame t's pcd_partial becomes a raw camera cloud
// (made once per worker and reused: the server's cost does not depend on
// the values). Without clouds, none.
void SetCloud(const mdf::v1::ModelInfo& info, int worker,
              mdf::v1::Frame* frame) {
  if (!absl::GetFlag(FLAGS_clouds)) {
    frame->clear_pcd_partial();
    return;
  }
  const int raw = absl::GetFlag(FLAGS_raw_cloud_points);
  if (raw <= 0 || !frame->has_pcd_partial()) return;
  static absl::Mutex mu;
  static auto* cache = new std::map<int, mdf::v1::PointCloud>();
  absl::MutexLock lock(&mu);
  auto it = cache->find(worker);
  if (it == cache->end()) {
    for (const mdf::v1::ModalityInfo& m : info.modalities()) {
      if (m.name() != "pcd_partial") continue;
      it = cache
               ->emplace(worker, mdf::client::SyntheticRawCloud(
                                     m.raw_cloud_preprocessing(), raw,
                                     static_cast<uint64_t>(worker)))
               .first;
    }
  }
  *frame->mutable_pcd_partial() = it->second;
}

mdf::v1::SampleActionsRequest MakeRequest(const mdf::v1::ModelInfo& info,
                                          int worker) {
  mdf::v1::SampleActionsRequest r;
  for (int t = 0; t < absl::GetFlag(FLAGS_history); ++t) {
    *r.add_history() = mdf::client::SyntheticFrame(info, t, worker);
    SetCloud(info, worker, r.mutable_history(t));
  }
  r.set_horizon(absl::GetFlag(FLAGS_horizon));
  r.mutable_sampling()->set_steps(absl::GetFlag(FLAGS_steps));
  r.mutable_sampling()->set_num_samples(absl::GetFlag(FLAGS_num_samples));
  return r;
}

void RunClosedLoop(mdf::client::MdfClient& client,
                   const mdf::v1::ModelInfo& info, Recorder& rec,
                   Clock::time_point end) {
  std::vector<std::thread> workers;
  for (int w = 0; w < absl::GetFlag(FLAGS_concurrency); ++w) {
    workers.emplace_back([&, w] {
      const mdf::v1::SampleActionsRequest request = MakeRequest(info, w);
      mdf::client::Backoff backoff(client.retry_policy());
      while (Clock::now() < end) {
        grpc::ClientContext ctx;
        client.Prepare(&ctx);
        ctx.set_deadline(
            std::chrono::system_clock::now() +
            std::chrono::milliseconds(absl::GetFlag(FLAGS_timeout_ms)));
        mdf::v1::SampleActionsResponse response;
        const auto t0 = Clock::now();
        grpc::Status s;
        if (absl::GetFlag(FLAGS_rpc) == "get_model_info") {
          mdf::v1::ModelInfo info_response;
          s = client.stub().GetModelInfo(&ctx, mdf::v1::GetModelInfoRequest(),
                                         &info_response);
        } else {
          s = client.stub().SampleActions(&ctx, request, &response);
        }
        rec.Record(s.error_code(), Seconds(Clock::now() - t0),
                   s.ok() ? response.compute_seconds() : -1);
        if (mdf::client::IsRetryable(
                static_cast<absl::StatusCode>(s.error_code()))) {
          const auto wait = std::min(
              end, Clock::now() + absl::ToChronoNanoseconds(backoff.Next()));
          std::this_thread::sleep_until(wait);
        } else {
          backoff.Reset();
        }
      }
    });
  }
  for (auto& t : workers) t.join();
}

void RunOpenLoop(mdf::client::MdfClient& client, const mdf::v1::ModelInfo& info,
                 Recorder& rec, Clock::time_point end) {
  const double rate = absl::GetFlag(FLAGS_rate);
  const mdf::v1::SampleActionsRequest request = MakeRequest(info, 0);
  std::atomic<int64_t> outstanding{0};
  const auto period = std::chrono::duration_cast<Clock::duration>(
      std::chrono::duration<double>(1.0 / rate));
  auto next = Clock::now();
  while (next < end) {
    std::this_thread::sleep_until(next);
    struct Call {
      grpc::ClientContext ctx;
      mdf::v1::SampleActionsResponse response;
      Clock::time_point scheduled;
    };
    auto* call = new Call();  // Owned by its completion callback.
    call->scheduled = next;
    client.Prepare(&call->ctx);
    call->ctx.set_deadline(
        std::chrono::system_clock::now() +
        std::chrono::milliseconds(absl::GetFlag(FLAGS_timeout_ms)));
    ++outstanding;
    client.stub().async()->SampleActions(
        &call->ctx, &request, &call->response,
        [call, &rec, &outstanding](grpc::Status s) {
          rec.Record(s.error_code(), Seconds(Clock::now() - call->scheduled),
                     s.ok() ? call->response.compute_seconds() : -1);
          delete call;
          --outstanding;
        });
    next += period;
  }
  while (outstanding > 0)
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
}

void RunStreams(const mdf::client::ClientOptions& client_options,
                const mdf::v1::ModelInfo& info, Recorder& rec,
                Clock::time_point end) {
  const double hz = absl::GetFlag(FLAGS_stream_hz);
  const double period_s = 1.0 / hz;
  // One client, with a connection of its own, per group of sessions.
  const int per_connection =
      std::max(1, absl::GetFlag(FLAGS_sessions_per_connection));
  std::vector<std::unique_ptr<mdf::client::MdfClient>> clients;
  for (int s = 0; s < absl::GetFlag(FLAGS_sessions); s += per_connection) {
    mdf::client::ClientOptions options = client_options;
    options.own_connection = true;
    auto client = mdf::client::MdfClient::Connect(options);
    if (!client.ok()) {
      absl::MutexLock lock(&rec.mu);
      rec.codes[absl::StatusCodeToString(client.status().code())]++;
      return;
    }
    clients.push_back(*std::move(client));
  }
  std::vector<std::thread> threads;
  for (int s = 0; s < absl::GetFlag(FLAGS_sessions); ++s) {
    threads.emplace_back([&, s] {
      mdf::client::MdfClient& client = *clients[s / per_connection];
      mdf::v1::SessionOptions options;
      options.set_history(absl::GetFlag(FLAGS_history));
      options.set_horizon(absl::GetFlag(FLAGS_horizon));
      options.mutable_sampling()->set_steps(absl::GetFlag(FLAGS_steps));
      options.mutable_sampling()->set_num_samples(
          absl::GetFlag(FLAGS_num_samples));
      options.set_robot_id(absl::StrFormat("load-%d", s));
      if (absl::GetFlag(FLAGS_monitor)) options.mutable_monitoring();
      auto stream = client.OpenControlStream(options);
      if (!stream.ok()) {
        absl::MutexLock lock(&rec.mu);
        rec.codes[absl::StatusCodeToString(stream.status().code())]++;
        return;
      }
      std::thread reader([&, st = stream->get()] {
        while (true) {
          absl::StatusOr<mdf::v1::ControlResponse> response =
              st->ReadResponse();
          if (!response.ok()) break;
          if (response->has_scores()) {
            const mdf::v1::FrameScores& sc = response->scores();
            const double latency =
                (absl::GetCurrentTimeNanos() - sc.timestamp_ns()) * 1e-9;
            if (!rec.measuring) continue;
            absl::MutexLock lock(&rec.mu);
            rec.score_latency.push_back(latency);
            rec.unscored += sc.frames_unscored();
            continue;
          }
          if (!response->has_chunk()) continue;
          const mdf::v1::ActionChunk* chunk = &response->chunk();
          const double latency = (absl::GetCurrentTimeNanos() -
                                  chunk->observation_timestamp_ns()) *
                                 1e-9;
          if (!rec.measuring) continue;
          absl::MutexLock lock(&rec.mu);
          rec.chunks++;
          rec.skipped += chunk->frames_skipped();
          rec.latency.push_back(latency);
          if (latency > period_s) rec.late++;
        }
      });
      // Stagger session phases over one period.
      auto next =
          Clock::now() + std::chrono::duration_cast<Clock::duration>(
                             std::chrono::duration<double>(
                                 period_s * s / absl::GetFlag(FLAGS_sessions)));
      const auto step = std::chrono::duration_cast<Clock::duration>(
          std::chrono::duration<double>(period_s));
      int t = 0;
      while (next < end) {
        std::this_thread::sleep_until(next);
        mdf::v1::Frame frame = mdf::client::SyntheticFrame(info, t + 1, s);
        SetCloud(info, s, &frame);
        frame.set_timestamp_ns(absl::GetCurrentTimeNanos());
        frame.set_frame_seq(++t);
        if (!(*stream)->Send(frame)) break;
        if (rec.measuring) {
          absl::MutexLock lock(&rec.mu);
          rec.frames++;
        }
        next += step;
      }
      (*stream)->CloseSend();
      reader.join();
      const absl::Status closed = (*stream)->Close();
      absl::MutexLock lock(&rec.mu);
      rec.codes[absl::StatusCodeToString(closed.code())]++;
    });
  }
  for (auto& t : threads) t.join();
}

}  // namespace

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage(
      "mdf_load --target=host:port [--mode=unary|stream] [--concurrency=N | "
      "--rate=R] [--sessions=S --stream_hz=F] --duration_s=D "
      "[--json_out=report.json]");
  absl::ParseCommandLine(argc, argv);
  mdf::InitLogging("warn").IgnoreError();
  mdf::client::ClientOptions options;
  options.target = absl::GetFlag(FLAGS_target);
  options.lb_policy = absl::GetFlag(FLAGS_lb_policy);
  options.timeout = absl::Milliseconds(absl::GetFlag(FLAGS_timeout_ms));
  absl::StatusOr<std::string> auth_token =
      mdf::SecretFromFlagOrFile("auth_token", absl::GetFlag(FLAGS_auth_token),
                                absl::GetFlag(FLAGS_auth_token_file));
  if (!auth_token.ok()) {
    std::cerr << "error: " << auth_token.status().message() << "\n";
    return 2;
  }
  options.auth_token = *std::move(auth_token);
  auto client = mdf::client::MdfClient::Connect(options);
  if (!client.ok()) {
    std::cerr << client.status() << "\n";
    return 1;
  }
  auto info = (*client)->GetModelInfo();
  if (!info.ok()) {
    std::cerr << "GetModelInfo: " << info.status() << "\n";
    return 1;
  }
  if (absl::GetFlag(FLAGS_raw_cloud_points) > 0) {
    bool supported = false;
    for (const mdf::v1::ModalityInfo& m : info->modalities()) {
      supported |= m.name() == "pcd_partial" && m.has_raw_cloud_preprocessing();
    }
    if (!supported) {
      std::cerr << "--raw_cloud_points: the served model's pcd_partial has "
                   "no raw_cloud_preprocessing\n";
      return 2;
    }
  }
  Recorder rec;
  const std::string mode = absl::GetFlag(FLAGS_mode);
  const auto start = Clock::now();
  const auto warm_end =
      start + std::chrono::duration_cast<Clock::duration>(
                  std::chrono::duration<double>(absl::GetFlag(FLAGS_warmup_s)));
  const auto end =
      warm_end +
      std::chrono::duration_cast<Clock::duration>(
          std::chrono::duration<double>(absl::GetFlag(FLAGS_duration_s)));
  Recorder stream_rec;  // Mixed mode: the streams' own figures.
  std::thread timer([&] {
    std::this_thread::sleep_until(warm_end);
    rec.measuring = true;
    stream_rec.measuring = true;
    std::this_thread::sleep_until(end);
    rec.measuring = false;
    stream_rec.measuring = false;
  });
  auto run_unary = [&](Recorder& r) {
    if (absl::GetFlag(FLAGS_rate) > 0) {
      RunOpenLoop(**client, *info, r, end);
    } else {
      RunClosedLoop(**client, *info, r, end);
    }
  };
  if (mode == "stream") {
    RunStreams(options, *info, rec, end);
  } else if (mode == "mixed") {
    std::thread streams([&] { RunStreams(options, *info, stream_rec, end); });
    run_unary(rec);
    streams.join();
  } else if (mode == "unary") {
    run_unary(rec);
  } else {
    std::cerr << "--mode: unary, stream or mixed, not '" << mode << "'\n";
    timer.join();
    return 2;
  }
  timer.join();

  const double duration = absl::GetFlag(FLAGS_duration_s);
  auto stream_report = [&](Recorder& r) ABSL_NO_THREAD_SAFETY_ANALYSIS {
    nlohmann::json report;
    report["codes"] = r.codes;
    report["sessions"] = absl::GetFlag(FLAGS_sessions);
    report["stream_hz"] = absl::GetFlag(FLAGS_stream_hz);
    report["frames_sent"] = r.frames;
    report["chunks"] = r.chunks;
    report["frames_skipped"] = r.skipped;
    report["late_chunks"] = r.late;
    report["late_chunk_rate"] =
        r.chunks > 0 ? static_cast<double>(r.late) / r.chunks : NAN;
    report["chunks_per_s"] = r.chunks / duration;
    report["chunk_latency"] = Summary(r.latency);
    if (absl::GetFlag(FLAGS_monitor)) {
      report["monitor"] = true;
      report["score_latency"] = Summary(r.score_latency);
      report["frames_unscored"] = r.unscored;
    }
    return report;
  };
  auto unary_report = [&](Recorder& r) ABSL_NO_THREAD_SAFETY_ANALYSIS {
    nlohmann::json report;
    report["codes"] = r.codes;
    report["concurrency"] = absl::GetFlag(FLAGS_concurrency);
    report["rpc"] = absl::GetFlag(FLAGS_rpc);
    report["rate"] = absl::GetFlag(FLAGS_rate);
    report["rps"] = r.latency.size() / duration;
    report["latency"] = Summary(r.latency);
    report["server_overhead"] = Summary(r.overhead);
    return report;
  };
  absl::MutexLock lock(&rec.mu);
  absl::MutexLock stream_lock(&stream_rec.mu);
  nlohmann::json report;
  report["mode"] = mode;
  report["target"] = options.target;
  report["model"] = {{"name", info->model().name()},
                     {"version", info->model().version()}};
  report["duration_s"] = duration;
  report["steps"] = absl::GetFlag(FLAGS_steps);
  report["num_samples"] = absl::GetFlag(FLAGS_num_samples);
  report["raw_cloud_points"] = absl::GetFlag(FLAGS_raw_cloud_points);
  report["history"] = absl::GetFlag(FLAGS_history);
  report["horizon"] = absl::GetFlag(FLAGS_horizon);
  if (mode == "mixed") {
    report["unary"] = unary_report(rec);
    report["stream"] = stream_report(stream_rec);
    std::map<std::string, int64_t> codes = rec.codes;
    for (const auto& [code, n] : stream_rec.codes) codes[code] += n;
    report["codes"] = codes;
  } else {
    nlohmann::json part =
        mode == "stream" ? stream_report(rec) : unary_report(rec);
    for (auto it = part.begin(); it != part.end(); ++it) {
      report[it.key()] = it.value();
    }
  }
  std::cout << report.dump(2) << "\n";
  if (!absl::GetFlag(FLAGS_json_out).empty()) {
    std::ofstream(absl::GetFlag(FLAGS_json_out)) << report.dump(2) << "\n";
  }
  return 0;
}
