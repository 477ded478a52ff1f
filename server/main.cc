// mdf_server: serves an MDF model repository over gRPC (DESIGN.md §4).
//
//   mdf_server --model_repository=models                # loopback only
//   mdf_server --grpc_address=0.0.0.0:50051 --metrics_address=0.0.0.0:9464
//
// Both listeners bind 127.0.0.1 unless an address is given (a container
// passes 0.0.0.0). Tokens come from files (--auth_token_file,
// --admin_token_file) or flags; reflection only with --reflection.
// SIGTERM / SIGINT drain: health NOT_SERVING, new calls UNAVAILABLE,
// in-flight calls and the chunk each open StreamControl stream has in
// progress finish within --drain_deadline_s (then the streams end
// UNAVAILABLE), then exit 0. A signal during start-up (the first model load
// can take long) exits 1 at once: nothing is served yet, so there is nothing
// to drain. Unusable flags exit 2.
#include <unistd.h>

#include <cmath>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/strings/str_cat.h"
#include "absl/time/time.h"
#include "common/logging.h"
#include "common/secret_flags.h"
#include "model/weight_precision.h"
#include "server/mdf_server.h"

#ifndef MDF_DEFAULT_MODEL_REPOSITORY
#define MDF_DEFAULT_MODEL_REPOSITORY "models"
#endif

ABSL_FLAG(std::string, grpc_address, "127.0.0.1:50051",
          "host:port for gRPC (MdfService, MdfAdmin, grpc.health.v1, "
          "reflection with --reflection); loopback by default, 0.0.0.0:50051 "
          "for every interface; port 0 picks a free port (logged)");
ABSL_FLAG(std::string, metrics_address, "127.0.0.1:9464",
          "host:port for the Prometheus /metrics HTTP endpoint (no "
          "credential: scrapers); loopback by default; empty disables it");
ABSL_FLAG(std::string, model_repository, MDF_DEFAULT_MODEL_REPOSITORY,
          "model repository: <dir>/<name>/<version>/model.safetensors; the "
          "highest version is served unless --model_version pins one");
ABSL_FLAG(std::string, model_name, "",
          "model to serve (a directory of --model_repository); empty = the "
          "only one there (the first by name if several)");
ABSL_FLAG(int64_t, model_version, 0,
          "version to serve (a <version> directory of --model_name); 0 = the "
          "newest that loads. A pinned version is never swapped by reloads "
          "or polling");
ABSL_FLAG(int, max_batch_windows, 64,
          "most engine windows in one batched forward pass (continuous "
          "batching across all requests)");
ABSL_FLAG(int, max_queue_wait_us, 0,
          "when the engine is idle, wait this long (microseconds) for more "
          "requests before the first forward pass");
ABSL_FLAG(int, max_queue, 256,
          "requests waiting for a batch slot before new ones are rejected "
          "with RESOURCE_EXHAUSTED");
ABSL_FLAG(int, threads, 2,
          "worker threads for validation, point-cloud encoding/decoding and "
          "response building");
ABSL_FLAG(int, engine_threads, 1,
          "engine threads, each running its own continuous batch");
ABSL_FLAG(bool, split_across_engine_threads, true,
          "with --engine_threads > 1, an engine thread with several windows "
          "to run (a request's consensus chains, an anomaly sweep) splits "
          "them across engine threads that have nothing else to do, so a "
          "lone request uses the idle cores; bit-identical results. Threads "
          "busy with their own requests are never borrowed");
ABSL_FLAG(int, default_deadline_ms, 30000,
          "deadline for calls that set none (ms); 0 = none");
ABSL_FLAG(double, session_idle_timeout_s, 10.0,
          "StreamControl sessions without a frame for this long are reaped "
          "(a session may ask for its own)");
ABSL_FLAG(int, max_message_bytes, 64 << 20,
          "largest request/response message; bigger ones get "
          "RESOURCE_EXHAUSTED");
ABSL_FLAG(int, max_raw_cloud_points, mdf::serving::kDefaultMaxRawCloudPoints,
          "most points a raw camera point cloud (PointCloud.camera_to_base "
          "set, preprocessed by the server) may carry; more is "
          "INVALID_ARGUMENT");
ABSL_FLAG(std::string, weight_precision, "fp32",
          "Precision of the engine's transformer weights: fp32 (the "
          "reference), bf16 (AVX512-BF16), int8 (AVX512-VNNI / AVX-VNNI) or "
          "auto (the fastest the CPU has: int8, else bf16, else fp32). "
          "Chosen at each model load from what the CPU has; one it lacks "
          "runs fp32 (logged, GetModelInfo.engine_kernels, the "
          "mdf_engine_kernels metric). MDF_FORCE_FP32_KERNELS=1 in the "
          "environment forces fp32");
ABSL_FLAG(double, poll_interval_s, 0.0,
          "rescan the repository for new versions this often (s); 0 = only "
          "on MdfAdmin.ReloadModels");
ABSL_FLAG(double, drain_deadline_s, 10.0,
          "on SIGTERM, time allowed for in-flight calls and the chunks of "
          "open streams to finish (s)");
ABSL_FLAG(double, drain_grace_s, 1.0,
          "on SIGTERM, after in-flight calls finished, keep answering new "
          "calls UNAVAILABLE this long before stopping gRPC (s; within "
          "--drain_deadline_s)");
ABSL_FLAG(double, first_message_timeout_s, 5.0,
          "a call must send its request message (StreamControl: its "
          "SessionOptions) this soon after its headers, else it ends "
          "DEADLINE_EXCEEDED (s); 0 = no limit");
ABSL_FLAG(int, max_sessions, 256,
          "most StreamControl sessions open at once; more are refused with "
          "RESOURCE_EXHAUSTED; 0 = no cap");
ABSL_FLAG(int, max_concurrent_streams_per_connection, 100,
          "most calls and streams open at once on one client connection "
          "(HTTP/2 SETTINGS_MAX_CONCURRENT_STREAMS); a client's further calls "
          "wait in its own transport until one ends. Clients with more "
          "sessions than this (load generators) need more connections");
ABSL_FLAG(bool, reflection, false,
          "serve gRPC server reflection (grpc.reflection.v1alpha, e.g. for "
          "grpcurl without .proto files). Off by default: gRPC serves it on "
          "one synchronous thread per stream, with no first-message deadline, "
          "so clients that open reflection streams and never send hold "
          "server threads. Lists MdfAdmin only when an admin token is set");
ABSL_FLAG(std::string, tls_cert, "",
          "PEM server certificate chain; empty = plaintext");
ABSL_FLAG(std::string, tls_key, "", "PEM private key of --tls_cert");
ABSL_FLAG(std::string, tls_client_ca, "",
          "PEM CA bundle; when set, clients must present a certificate it "
          "signed (mTLS)");
ABSL_FLAG(std::string, auth_token, "",
          "when set, every MdfService call needs 'authorization: Bearer "
          "<token>' metadata (else UNAUTHENTICATED); health and /metrics "
          "stay open. Visible in the process list: prefer --auth_token_file");
ABSL_FLAG(std::string, auth_token_file, "",
          "file holding --auth_token (its content, trailing newline "
          "stripped; e.g. a mounted Secret). Not together with --auth_token; "
          "an unreadable or empty file exits 2");
ABSL_FLAG(std::string, admin_token, "",
          "MdfAdmin (ReloadModels, ListModels) credential: calls need "
          "'authorization: Bearer <admin token>'. Empty = MdfAdmin disabled "
          "(PERMISSION_DENIED, not listed by reflection). Must differ from "
          "--auth_token. Visible in the process list: prefer "
          "--admin_token_file");
ABSL_FLAG(std::string, admin_token_file, "",
          "file holding --admin_token (its content, trailing newline "
          "stripped; e.g. a mounted Secret). Not together with "
          "--admin_token; an unreadable or empty file exits 2");
ABSL_FLAG(std::string, log_level, "info",
          "trace, debug, info, warn, error, critical or off");

namespace {

volatile std::sig_atomic_t g_stop = 0;
volatile std::sig_atomic_t g_started = 0;

void OnSignal(int) {
  if (!g_started) {
    // Async-signal-safe: write(2) and _exit(2) only.
    static const char kMessage[] =
        "mdf_server: signal during start-up (model loading); exiting without "
        "serving\n";
    [[maybe_unused]] const ssize_t n =
        write(STDERR_FILENO, kMessage, sizeof(kMessage) - 1);
    _exit(1);
  }
  g_stop = 1;
}

// Collects "--flag must be ..." messages for out-of-range numeric flags.
class FlagBounds {
 public:
  template <typename T>
  void Check(const char* flag, T value, T lo, T hi) {
    bool ok = value >= lo && value <= hi;
    if constexpr (std::is_floating_point_v<T>) ok = ok && std::isfinite(value);
    if (!ok) {
      errors_.push_back(absl::StrCat("--", flag, "=", value, ": must be in [",
                                     lo, ", ", hi, "]"));
    }
  }
  const std::vector<std::string>& errors() const { return errors_; }

 private:
  std::vector<std::string> errors_;
};

}  // namespace

int main(int argc, char** argv) {
  // First: a signal during start-up must end the process (OnSignal).
  std::signal(SIGTERM, OnSignal);
  std::signal(SIGINT, OnSignal);
  absl::SetProgramUsageMessage(
      "Serves a Multimodal Diffusion Forcing model over gRPC.\n"
      "  mdf_server --model_repository=models [--model_name=peg_insert]\n"
      "Health: grpc.health.v1 is SERVING once a model is loaded and warm. "
      "SIGTERM drains and exits 0.");
  absl::ParseCommandLine(argc, argv);
  if (absl::Status s = mdf::InitLogging(absl::GetFlag(FLAGS_log_level));
      !s.ok()) {
    spdlog::error("{}", s.ToString());
    return 2;
  }

  FlagBounds bounds;
  bounds.Check("model_version", absl::GetFlag(FLAGS_model_version), int64_t{0},
               int64_t{1} << 53);
  bounds.Check("max_batch_windows", absl::GetFlag(FLAGS_max_batch_windows), 1,
               4096);
  bounds.Check("max_queue_wait_us", absl::GetFlag(FLAGS_max_queue_wait_us), 0,
               1000000);
  bounds.Check("max_queue", absl::GetFlag(FLAGS_max_queue), 0, 1000000);
  bounds.Check("threads", absl::GetFlag(FLAGS_threads), 1, 256);
  bounds.Check("engine_threads", absl::GetFlag(FLAGS_engine_threads), 1, 256);
  bounds.Check("default_deadline_ms", absl::GetFlag(FLAGS_default_deadline_ms),
               0, 86400000);
  bounds.Check("session_idle_timeout_s",
               absl::GetFlag(FLAGS_session_idle_timeout_s), 0.001, 86400.0);
  bounds.Check("max_message_bytes", absl::GetFlag(FLAGS_max_message_bytes),
               1024, 1 << 30);
  bounds.Check("max_raw_cloud_points",
               absl::GetFlag(FLAGS_max_raw_cloud_points), 1, 100000000);
  bounds.Check("poll_interval_s", absl::GetFlag(FLAGS_poll_interval_s), 0.0,
               86400.0);
  bounds.Check("drain_deadline_s", absl::GetFlag(FLAGS_drain_deadline_s), 0.0,
               3600.0);
  bounds.Check("drain_grace_s", absl::GetFlag(FLAGS_drain_grace_s), 0.0, 60.0);
  bounds.Check("first_message_timeout_s",
               absl::GetFlag(FLAGS_first_message_timeout_s), 0.0, 3600.0);
  bounds.Check("max_sessions", absl::GetFlag(FLAGS_max_sessions), 0, 1000000);
  bounds.Check("max_concurrent_streams_per_connection",
               absl::GetFlag(FLAGS_max_concurrent_streams_per_connection), 1,
               100000);
  if (!bounds.errors().empty()) {
    for (const std::string& e : bounds.errors()) spdlog::error("{}", e);
    return 2;
  }
  absl::StatusOr<std::string> auth_token =
      mdf::SecretFromFlagOrFile("auth_token", absl::GetFlag(FLAGS_auth_token),
                                absl::GetFlag(FLAGS_auth_token_file));
  absl::StatusOr<std::string> admin_token =
      mdf::SecretFromFlagOrFile("admin_token", absl::GetFlag(FLAGS_admin_token),
                                absl::GetFlag(FLAGS_admin_token_file));
  if (!auth_token.ok() || !admin_token.ok()) {
    for (const absl::Status& s : {auth_token.status(), admin_token.status()}) {
      if (!s.ok()) spdlog::error("{}", std::string(s.message()));
    }
    return 2;
  }

  const absl::StatusOr<mdf::WeightPrecision> weight_precision =
      mdf::ParseWeightPrecision(absl::GetFlag(FLAGS_weight_precision));
  if (!weight_precision.ok()) {
    spdlog::error("--weight_precision: {}",
                  std::string(weight_precision.status().message()));
    return 2;
  }

  mdf::serving::MdfServerOptions options;
  options.grpc_address = absl::GetFlag(FLAGS_grpc_address);
  options.metrics_address = absl::GetFlag(FLAGS_metrics_address);
  options.models.repository = absl::GetFlag(FLAGS_model_repository);
  options.models.model_name = absl::GetFlag(FLAGS_model_name);
  options.models.model_version = absl::GetFlag(FLAGS_model_version);
  options.models.max_raw_cloud_points =
      absl::GetFlag(FLAGS_max_raw_cloud_points);
  options.models.weight_precision = *weight_precision;
  options.models.poll_interval =
      absl::Seconds(absl::GetFlag(FLAGS_poll_interval_s));
  options.core.worker_threads = absl::GetFlag(FLAGS_threads);
  options.core.scheduler.max_batch_windows =
      absl::GetFlag(FLAGS_max_batch_windows);
  options.core.scheduler.max_queue_wait =
      absl::Microseconds(absl::GetFlag(FLAGS_max_queue_wait_us));
  options.core.scheduler.max_queue = absl::GetFlag(FLAGS_max_queue);
  options.core.scheduler.num_engine_threads =
      absl::GetFlag(FLAGS_engine_threads);
  options.core.scheduler.split_across_idle_threads =
      absl::GetFlag(FLAGS_split_across_engine_threads);
  options.service.default_deadline =
      absl::Milliseconds(absl::GetFlag(FLAGS_default_deadline_ms));
  options.service.session_idle_timeout =
      absl::Seconds(absl::GetFlag(FLAGS_session_idle_timeout_s));
  options.service.auth_token = *std::move(auth_token);
  options.service.admin_token = *std::move(admin_token);
  options.service.first_message_timeout =
      absl::Seconds(absl::GetFlag(FLAGS_first_message_timeout_s));
  options.service.max_sessions = absl::GetFlag(FLAGS_max_sessions);
  options.drain_grace = absl::Seconds(absl::GetFlag(FLAGS_drain_grace_s));
  options.max_message_bytes = absl::GetFlag(FLAGS_max_message_bytes);
  options.max_concurrent_streams_per_connection =
      absl::GetFlag(FLAGS_max_concurrent_streams_per_connection);
  options.reflection = absl::GetFlag(FLAGS_reflection);
  options.tls_cert = absl::GetFlag(FLAGS_tls_cert);
  options.tls_key = absl::GetFlag(FLAGS_tls_key);
  options.tls_client_ca = absl::GetFlag(FLAGS_tls_client_ca);
  if (options.tls_cert.empty() != options.tls_key.empty()) {
    spdlog::error("--tls_cert and --tls_key go together");
    return 2;
  }
  if (!options.service.admin_token.empty() &&
      options.service.admin_token == options.service.auth_token) {
    spdlog::error(
        "--admin_token must differ from --auth_token (every robot holds the "
        "auth token; also with the _file variants)");
    return 2;
  }

  mdf::serving::MdfServer server(options);
  if (absl::Status s = server.Start(); !s.ok()) {
    spdlog::error("cannot start: {}", s.ToString());
    return 1;
  }
  g_started = 1;  // From here a signal drains.
  // Machine-readable line for scripts and tests that start on port 0.
  spdlog::info("listening grpc_port={} metrics_port={}", server.grpc_port(),
               server.metrics_port());
  while (!g_stop) absl::SleepFor(absl::Milliseconds(50));
  spdlog::info("signal received; draining (deadline {} s)",
               absl::GetFlag(FLAGS_drain_deadline_s));
  server.Shutdown(absl::Now() +
                  absl::Seconds(absl::GetFlag(FLAGS_drain_deadline_s)));
  // A model load still running in the background (poll, ReloadModels) is
  // not waited for: the destructors would join it.
  spdlog::default_logger()->flush();
  std::fflush(nullptr);
  std::_Exit(0);
}
