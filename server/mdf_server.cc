#include "server/mdf_server.h"

#include <algorithm>
#include <exception>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "common/logging.h"
#include "grpcpp/ext/health_check_service_server_builder_option.h"
#include "grpcpp/ext/proto_server_reflection_plugin.h"
#include "grpcpp/impl/server_builder_option.h"
#include "grpcpp/security/server_credentials.h"
#include "grpcpp/server_builder.h"
#include "model/safetensors.h"
#include "openssl/bio.h"
#include "openssl/evp.h"
#include "openssl/pem.h"
#include "openssl/x509.h"

namespace mdf::serving {

namespace {

// The PEM file behind a TLS flag, or an error naming the flag and the path.
absl::StatusOr<std::string> ReadPem(const char* flag, const std::string& path) {
  absl::StatusOr<std::string> bytes = ReadFileBytes(path);
  if (!bytes.ok()) {
    return absl::InvalidArgumentError(absl::StrCat(
        flag, ": cannot read '", path, "': ", bytes.status().message()));
  }
  return bytes;
}

// The first certificate of `cert_pem` and the key of `key_pem` parse, and the
// key is the certificate's (OpenSSL X509_check_private_key). gRPC would only
// fail at the first handshake, with a log line far from the cause.
absl::Status CheckKeyMatchesCertificate(const std::string& cert_pem,
                                        const std::string& cert_path,
                                        const std::string& key_pem,
                                        const std::string& key_path) {
  std::unique_ptr<BIO, decltype(&BIO_free)> cert_bio(
      BIO_new_mem_buf(cert_pem.data(), static_cast<int>(cert_pem.size())),
      &BIO_free);
  std::unique_ptr<X509, decltype(&X509_free)> cert(
      PEM_read_bio_X509(cert_bio.get(), nullptr, nullptr, nullptr), &X509_free);
  if (cert == nullptr) {
    return absl::InvalidArgumentError(
        absl::StrCat("--tls_cert: '", cert_path, "' holds no PEM certificate"));
  }
  std::unique_ptr<BIO, decltype(&BIO_free)> key_bio(
      BIO_new_mem_buf(key_pem.data(), static_cast<int>(key_pem.size())),
      &BIO_free);
  std::unique_ptr<EVP_PKEY, decltype(&EVP_PKEY_free)> key(
      PEM_read_bio_PrivateKey(key_bio.get(), nullptr, nullptr, nullptr),
      &EVP_PKEY_free);
  if (key == nullptr) {
    return absl::InvalidArgumentError(
        absl::StrCat("--tls_key: '", key_path,
                     "' holds no PEM private key (or it is encrypted)"));
  }
  if (X509_check_private_key(cert.get(), key.get()) != 1) {
    return absl::InvalidArgumentError(absl::StrCat(
        "--tls_key: the private key in '", key_path,
        "' does not match the certificate in --tls_cert '", cert_path, "'"));
  }
  return absl::OkStatus();
}

// Puts gRPC's proto reflection plugin on one ServerBuilder, or takes it off.
// Linking grpc++_reflection may register the plugin for every ServerBuilder
// of the process (a static initializer), so "off" removes it as well.
class ReflectionOption final : public grpc::ServerBuilderOption {
 public:
  explicit ReflectionOption(bool enabled) : enabled_(enabled) {}

  void UpdateArguments(grpc::ChannelArguments* /*args*/) override {}

  void UpdatePlugins(std::vector<std::unique_ptr<grpc::ServerBuilderPlugin>>*
                         plugins) override {
    const std::string name =
        grpc::reflection::ProtoServerReflectionPlugin().name();
    plugins->erase(
        std::remove_if(
            plugins->begin(), plugins->end(),
            [&](const std::unique_ptr<grpc::ServerBuilderPlugin>& plugin) {
              return plugin->name() == name;
            }),
        plugins->end());
    if (enabled_) {
      plugins->push_back(
          std::make_unique<grpc::reflection::ProtoServerReflectionPlugin>());
    }
  }

 private:
  const bool enabled_;
};

}  // namespace

MdfServer::MdfServer(MdfServerOptions options) : options_(std::move(options)) {}

MdfServer::~MdfServer() {
  if (server_ != nullptr && !shut_down_) Shutdown(absl::Now());
  // A load still running (poll thread, ReloadModels on the pool) calls
  // on_swap, which reads server_ and core_: finish it while both exist.
  if (manager_ != nullptr) manager_->StopPolling();
  if (core_ != nullptr) core_.reset();
}

void MdfServer::SetServing(bool serving) {
  if (health_ == nullptr) return;
  health_->SetServingStatus("", serving);
  health_->SetServingStatus(mdf::v1::MdfService::service_full_name(), serving);
  // Process liveness (Kubernetes livenessProbe): SERVING whenever the server
  // answers at all, so a slow model load or a drain never gets it restarted.
  health_->SetServingStatus(std::string(kLivenessHealthService), true);
}

absl::Status MdfServer::Start() {
  // Credentials first: a bad TLS file fails before any port is bound.
  std::shared_ptr<grpc::ServerCredentials> credentials;
  if (!options_.tls_cert.empty()) {
    grpc::SslServerCredentialsOptions ssl;
    absl::StatusOr<std::string> cert = ReadPem("--tls_cert", options_.tls_cert);
    if (!cert.ok()) return cert.status();
    absl::StatusOr<std::string> key = ReadPem("--tls_key", options_.tls_key);
    if (!key.ok()) return key.status();
    if (absl::Status match = CheckKeyMatchesCertificate(
            *cert, options_.tls_cert, *key, options_.tls_key);
        !match.ok()) {
      return match;
    }
    ssl.pem_key_cert_pairs.push_back({*key, *cert});
    if (!options_.tls_client_ca.empty()) {
      absl::StatusOr<std::string> ca =
          ReadPem("--tls_client_ca", options_.tls_client_ca);
      if (!ca.ok()) return ca.status();
      ssl.pem_root_certs = *ca;
      ssl.client_certificate_request =
          GRPC_SSL_REQUEST_AND_REQUIRE_CLIENT_CERTIFICATE_AND_VERIFY;
    }
    credentials = grpc::SslServerCredentials(ssl);
  } else {
    if (!options_.tls_client_ca.empty()) {
      return absl::InvalidArgumentError(
          "--tls_client_ca needs --tls_cert and --tls_key (mTLS is TLS)");
    }
    credentials = grpc::InsecureServerCredentials();
  }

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
    SetServing(core_ != nullptr && !core_->draining());
  };
  manager_ = std::make_unique<ModelManager>(models, metrics_.get());
  core_ = std::make_unique<ServingCore>(options_.core, manager_.get(),
                                        metrics_.get());
  sessions_ = std::make_unique<SessionRegistry>(metrics_.get(),
                                                absl::Milliseconds(100));
  timer_ = std::make_unique<CallTimer>();
  service_ = std::make_unique<MdfServiceImpl>(options_.service, core_.get(),
                                              sessions_.get(), metrics_.get(),
                                              timer_.get());
  if (!options_.service.admin_token.empty()) {
    admin_ = std::make_unique<MdfAdminImpl>(options_.service, manager_.get(),
                                            core_.get(), metrics_.get(),
                                            timer_.get());
  }
  unregistered_ = std::make_unique<UnregisteredMethodService>();
  health_ = std::make_unique<HealthServiceImpl>(
      timer_.get(), options_.service.first_message_timeout);
  SetServing(false);  // Before the port opens: no probe sees another state.

  grpc::ServerBuilder builder;
  // Never gRPC's default health service (its calls have no first-message
  // deadline), whatever the process enabled: health_ serves grpc.health.v1.
  builder.SetOption(
      std::make_unique<grpc::HealthCheckServiceServerBuilderOption>(nullptr));
  builder.AddListeningPort(options_.grpc_address, credentials, &grpc_port_);
  builder.RegisterService(service_.get());
  if (admin_ != nullptr) builder.RegisterService(admin_.get());
  builder.RegisterService(health_.get());
  builder.RegisterCallbackGenericService(unregistered_.get());
  builder.SetMaxReceiveMessageSize(options_.max_message_bytes);
  builder.SetMaxSendMessageSize(options_.max_message_bytes);
  builder.AddChannelArgument(GRPC_ARG_MAX_CONCURRENT_STREAMS,
                             options_.max_concurrent_streams_per_connection);
  builder.SetOption(std::make_unique<ReflectionOption>(options_.reflection));
  server_ = builder.BuildAndStart();
  if (server_ == nullptr || grpc_port_ == 0) {
    server_.reset();
    return absl::UnavailableError(
        absl::StrCat("cannot listen on '", options_.grpc_address, "'"));
  }
  spdlog::info(
      "gRPC on {} (port {}), metrics on {} (port {}); MdfAdmin {}; "
      "reflection {}",
      options_.grpc_address, grpc_port_, options_.metrics_address,
      metrics_port_,
      admin_ != nullptr ? "enabled (admin token)"
                        : "disabled (no --admin_token)",
      options_.reflection ? "on" : "off");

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
  // Only asks the poll thread to stop: a load in progress is not waited for.
  manager_->RequestStopPolling();
  // Waits for every engine job: unary calls, and the chunk (and scores) each
  // open stream has in progress, delivered. A stream that asks for more is
  // ended UNAVAILABLE by its session.
  const bool drained = core_->Drain(deadline);
  if (!drained) {
    spdlog::warn("drain deadline passed with engine jobs still in flight");
  }
  // Streams have no natural end: close the idle ones so their RPCs finish.
  sessions_->EndAll(absl::UnavailableError("server is shutting down"),
                    "shutdown");
  // New calls are still answered UNAVAILABLE by the services (the core is
  // draining) until gRPC stops.
  const absl::Time grace_end =
      std::min(deadline, absl::Now() + options_.drain_grace);
  if (grace_end > absl::Now()) absl::SleepFor(grace_end - absl::Now());
  // Health Watch streams end now (UNAVAILABLE), so they do not hold gRPC's
  // shutdown to its deadline; liveness turns NOT_SERVING with the rest.
  health_->Shutdown();
  server_->Shutdown(absl::ToChronoTime(deadline));  // Cancels what is left.
  server_->Wait();
  spdlog::info("server stopped");
}

}  // namespace mdf::serving
