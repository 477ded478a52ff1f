// MdfServer: the whole serving process in one object — metrics, model
// manager, serving core, sessions, the gRPC server (MdfService, MdfAdmin,
// grpc.health.v1, optionally reflection) and the /metrics HTTP endpoint.
// mdf_server's main() is flags + Start + wait for SIGTERM + Shutdown; the
// integration tests run the same object in-process on port 0.
//
// Health: grpc.health.v1 (server/health_service.h, the server's own
// implementation: every call has the first-message deadline) reports
// NOT_SERVING (overall "" and "mdf.v1.MdfService") until a model is loaded
// and warmed, SERVING after, and NOT_SERVING again from the start of
// Shutdown; "liveness" is SERVING until gRPC stops. Health and /metrics need
// no credential (probes and scrapers); MdfService takes service.auth_token
// and MdfAdmin service.admin_token (grpc_service.h).
//
// Reflection (grpc.reflection.v1alpha) is off unless options.reflection:
// gRPC serves it on a synchronous thread per stream with no first-message
// deadline, so a client that opens reflection streams and never sends holds
// server threads. When on, it lists the registered services: MdfAdmin only
// with an admin token (without one MdfAdmin is not registered).
//
// Thread-safety: Start and Shutdown from one thread; accessors thread-safe.
#ifndef MDF_SERVER_MDF_SERVER_H_
#define MDF_SERVER_MDF_SERVER_H_

#include <memory>
#include <string>

#include "absl/status/status.h"
#include "absl/time/time.h"
#include "grpcpp/server.h"
#include "prometheus/exposer.h"
#include "server/call_timer.h"
#include "server/grpc_service.h"
#include "server/health_service.h"
#include "server/metrics.h"
#include "server/model_manager.h"
#include "server/serving_core.h"
#include "server/session.h"

namespace mdf::serving {

// grpc.health.v1 service names: "" and "mdf.v1.MdfService" are SERVING only
// with a loaded, warmed model and not draining (readiness); this one is
// SERVING while the process answers (liveness).
inline constexpr char kLivenessHealthService[] = "liveness";

struct MdfServerOptions {
  // Loopback unless told otherwise: a container passes 0.0.0.0 explicitly.
  std::string grpc_address = "127.0.0.1:50051";
  // host:port of the Prometheus endpoint; empty = no HTTP endpoint.
  std::string metrics_address = "127.0.0.1:9464";
  ModelManagerOptions models;
  ServingCoreOptions core;
  ServiceOptions service;
  // gRPC callback threads are gRPC's; this bounds request/response size.
  int max_message_bytes = 64 << 20;
  // Most calls (streams) open at once on one client connection (HTTP/2
  // SETTINGS_MAX_CONCURRENT_STREAMS): a client's further calls wait in its
  // own transport until one ends. >= 1.
  int max_concurrent_streams_per_connection = 100;
  // Serve grpc.reflection.v1alpha (for grpcurl without .proto files).
  bool reflection = false;
  // TLS: PEM files; empty cert = plaintext. A client CA turns on mTLS.
  std::string tls_cert;
  std::string tls_key;
  std::string tls_client_ca;
  // After in-flight calls drained, keep answering new calls UNAVAILABLE
  // ("server is draining") this long before gRPC stops (bounded by the drain
  // deadline), so clients still sending are told to retry elsewhere. A call
  // that reaches the server in the instant gRPC begins to stop (before the
  // client has processed its GOAWAY, and before a service has it) is
  // cancelled by gRPC itself (CANCELLED, never run): gRPC sets its stopping
  // flag before it sends the GOAWAY. mdf_client retries it (client/retry.h).
  absl::Duration drain_grace = absl::ZeroDuration();
};

class MdfServer {
 public:
  explicit MdfServer(MdfServerOptions options);
  // Shuts down with a zero drain deadline if still running.
  ~MdfServer();

  MdfServer(const MdfServer&) = delete;
  MdfServer& operator=(const MdfServer&) = delete;

  // Binds the ports, starts serving (NOT_SERVING), loads the newest model
  // and turns SERVING. A model that fails to load is not fatal: the server
  // stays up NOT_SERVING and polling/ReloadModels may load one later. Errors
  // (before anything is bound): unreadable TLS files (naming the flag and
  // path), a TLS key that does not match its certificate; then ports that
  // cannot be bound.
  absl::Status Start();

  // Drain: NOT_SERVING, new calls and sessions get UNAVAILABLE, in-flight
  // engine work finishes (up to `deadline`; ServingCore::Drain): unary calls,
  // and each open stream's chunk in progress, which is delivered — a frame
  // that would start another ends its stream UNAVAILABLE. Then the open
  // streams are ended (UNAVAILABLE), new calls keep getting UNAVAILABLE for
  // the drain grace, health Watch streams end, and the gRPC server stops.
  // Work still running at `deadline` is stopped (UNAVAILABLE). Does not wait
  // for a model load in progress (poll thread or ReloadModels): that
  // finishes on its own thread and is joined by the destructor.
  void Shutdown(absl::Time deadline);

  int grpc_port() const { return grpc_port_; }
  int metrics_port() const { return metrics_port_; }
  ModelManager& models() { return *manager_; }
  ServingCore& core() { return *core_; }
  ServerMetrics& metrics() { return *metrics_; }
  SessionRegistry& sessions() { return *sessions_; }
  HealthServiceImpl& health() { return *health_; }

 private:
  void SetServing(bool serving);

  MdfServerOptions options_;
  std::unique_ptr<ServerMetrics> metrics_;
  std::unique_ptr<prometheus::Exposer> exposer_;
  std::unique_ptr<ModelManager> manager_;
  std::unique_ptr<ServingCore> core_;
  std::unique_ptr<SessionRegistry> sessions_;
  std::unique_ptr<CallTimer> timer_;
  std::unique_ptr<MdfServiceImpl> service_;
  std::unique_ptr<MdfAdminImpl> admin_;  // Null without an admin token.
  std::unique_ptr<HealthServiceImpl> health_;
  std::unique_ptr<UnregisteredMethodService> unregistered_;
  std::unique_ptr<grpc::Server> server_;
  int grpc_port_ = 0;
  int metrics_port_ = 0;
  bool shut_down_ = false;
};

}  // namespace mdf::serving

#endif  // MDF_SERVER_MDF_SERVER_H_
