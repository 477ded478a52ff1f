#include "server/mdf_server.h"

#include <exception>
#include <utility>

#include "absl/strings/str_cat.h"
#include "common/logging.h"
#include "grpcpp/ext/proto_server_reflection_plugin.h"
#include "grpcpp/health_check_service_interface.h"
#include "grpcpp/security/server_credentials.h"
#include "grpcpp/server_builder.h"
#include "model/safetensors.h"

namespace mdf::serving {

MdfServer::MdfServer(MdfServerOptions options) : options_(std::move(options)) {}

MdfServer::~MdfServer() {
  if (server_ != nullptr && !shut_down_) Shutdown(absl::Now());
}

void MdfServer::SetServing(bool serving) {
  if (server_ == nullptr) return;
  grpc::HealthCheckServiceInterface* health = server_->GetHealthCheckService();
  if (health == nullptr) return;
  health->SetServingStatus(serving);  // Overall ("") and every service.
  health->SetServingStatus(mdf::v1::MdfService::service_full_name(), serving);
  // Process liveness (Kubernetes livenessProbe): SERVING whenever the server
  // answers at all, so a slow model load or a drain never gets it restarted.
  health->SetServingStatus(std::string(kLivenessHealthService), true);
}

absl::Status MdfServer::Start() {
  metrics_ = std::make_unique<ServerMetrics>();
  if (!options_.metrics_address.empty()) {
    try {
      exposer_ = std::make_unique<prometheus::Exposer>(options_.metrics_address,
                                                       /*num_threads=*/1);
    } catch (const std::exception& e) {  // civetweb throws on bind failure.
      return absl::UnavailableError(absl::StrCat("cannot serve metrics on '",
                                                 options_.metrics_address,
                                                 "': ", e.what()));
    }
    exposer_->RegisterCollectable(metrics_->registry());
    const std::vector<int> ports = exposer_->GetListeningPorts();
    metrics_port_ = ports.empty() ? 0 : ports.front();
  }

  ModelManagerOptions models = options_.models;
  models.on_swap = [this](const ServedModel&) {
    SetServing(!core_->draining());
  };
  manager_ = std::make_unique<ModelManager>(models, metrics_.get());
  core_ = std::make_unique<ServingCore>(options_.core, manager_.get(),
                                        metrics_.get());
  sessions_ = std::make_unique<SessionRegistry>(metrics_.get(),
                                                absl::Milliseconds(100));
  service_ = std::make_unique<MdfServiceImpl>(options_.service, core_.get(),
                                              sessions_.get(), metrics_.get());
  admin_ = std::make_unique<MdfAdminImpl>(options_.service, manager_.get(),
                                          core_.get(), metrics_.get());

  std::shared_ptr<grpc::ServerCredentials> credentials;
  if (!options_.tls_cert.empty()) {
    grpc::SslServerCredentialsOptions ssl;
    absl::StatusOr<std::string> cert = ReadFileBytes(options_.tls_cert);
    absl::StatusOr<std::string> key = ReadFileBytes(options_.tls_key);
    if (!cert.ok()) return cert.status();
    if (!key.ok()) return key.status();
    ssl.pem_key_cert_pairs.push_back({*key, *cert});
    if (!options_.tls_client_ca.empty()) {
      absl::StatusOr<std::string> ca = ReadFileBytes(options_.tls_client_ca);
      if (!ca.ok()) return ca.status();
      ssl.pem_root_certs = *ca;
      ssl.client_certificate_request =
          GRPC_SSL_REQUEST_AND_REQUIRE_CLIENT_CERTIFICATE_AND_VERIFY;
    }
    credentials = grpc::SslServerCredentials(ssl);
  } else {
    credentials = grpc::InsecureServerCredentials();
  }

  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  builder.AddListeningPort(options_.grpc_address, credentials, &grpc_port_);
  builder.RegisterService(service_.get());
  builder.RegisterService(admin_.get());
  builder.SetMaxReceiveMessageSize(options_.max_message_bytes);
  builder.SetMaxSendMessageSize(options_.max_message_bytes);
  server_ = builder.BuildAndStart();
  if (server_ == nullptr || grpc_port_ == 0) {
    server_.reset();
    return absl::UnavailableError(
        absl::StrCat("cannot listen on '", options_.grpc_address, "'"));
  }
  SetServing(false);
  spdlog::info("gRPC on {} (port {}), metrics on {} (port {})",
               options_.grpc_address, grpc_port_, options_.metrics_address,
               metrics_port_);

  if (absl::Status loaded = manager_->LoadInitial(); !loaded.ok()) {
    spdlog::error("no model served yet (health NOT_SERVING): {}",
                  loaded.ToString());
  }
  manager_->StartPolling();
  return absl::OkStatus();
}

void MdfServer::Shutdown(absl::Time deadline) {
  if (shut_down_ || server_ == nullptr) return;
  shut_down_ = true;
  spdlog::info("draining: NOT_SERVING, finishing in-flight requests");
  SetServing(false);
  manager_->StopPolling();
  const bool drained = core_->Drain(deadline);
  if (!drained) {
    spdlog::warn("drain deadline passed with requests still in flight");
  }
  // Streams have no natural end: close them so their RPCs finish.
  sessions_->EndAll(absl::UnavailableError("server is shutting down"),
                    "shutdown");
  server_->Shutdown(absl::ToChronoTime(deadline));  // Cancels what is left.
  server_->Wait();
  spdlog::info("server stopped");
}

}  // namespace mdf::serving
