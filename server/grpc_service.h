// The gRPC edge: MdfService and MdfAdmin on the callback API. Each method
// only checks the bearer token, maps the deadline, delegates to ServingCore /
// ModelManager, converts the status (common/grpc_status.h) and records
// metrics (STYLE.md §1). Inference never runs on gRPC's threads: the core
// runs it on its pool and engine threads and finishes the reactor from there.
//
// Thread-safety: the services are thread-safe; the objects they point to must
// outlive the grpc::Server they are registered with.
#ifndef MDF_SERVER_GRPC_SERVICE_H_
#define MDF_SERVER_GRPC_SERVICE_H_

#include <atomic>
#include <string>

#include "absl/time/time.h"
#include "mdf/v1/admin.grpc.pb.h"
#include "mdf/v1/service.grpc.pb.h"
#include "server/metrics.h"
#include "server/model_manager.h"
#include "server/serving_core.h"
#include "server/session.h"

namespace mdf::serving {

struct ServiceOptions {
  // Applied when the client sets no deadline; zero = none.
  absl::Duration default_deadline = absl::Seconds(30);
  // Sessions without a frame for this long are reaped (unless the session
  // asks for its own timeout).
  absl::Duration session_idle_timeout = absl::Seconds(10);
  // Required "authorization: Bearer <token>" metadata; empty = no auth.
  std::string auth_token;
};

class MdfServiceImpl final : public mdf::v1::MdfService::CallbackService {
 public:
  MdfServiceImpl(ServiceOptions options, ServingCore* core,
                 SessionRegistry* sessions, ServerMetrics* metrics);

  grpc::ServerUnaryReactor* GetModelInfo(
      grpc::CallbackServerContext* context,
      const mdf::v1::GetModelInfoRequest* request,
      mdf::v1::ModelInfo* response) override;
  grpc::ServerUnaryReactor* SampleActions(
      grpc::CallbackServerContext* context,
      const mdf::v1::SampleActionsRequest* request,
      mdf::v1::SampleActionsResponse* response) override;
  grpc::ServerUnaryReactor* PredictFuture(
      grpc::CallbackServerContext* context,
      const mdf::v1::PredictFutureRequest* request,
      mdf::v1::PredictFutureResponse* response) override;
  grpc::ServerUnaryReactor* EstimateState(
      grpc::CallbackServerContext* context,
      const mdf::v1::EstimateStateRequest* request,
      mdf::v1::EstimateStateResponse* response) override;
  grpc::ServerUnaryReactor* ScoreAnomaly(
      grpc::CallbackServerContext* context,
      const mdf::v1::ScoreAnomalyRequest* request,
      mdf::v1::ScoreAnomalyResponse* response) override;
  grpc::ServerUnaryReactor* Sample(grpc::CallbackServerContext* context,
                                   const mdf::v1::SampleRequest* request,
                                   mdf::v1::SampleResponse* response) override;
  grpc::ServerBidiReactor<mdf::v1::ControlRequest, mdf::v1::ControlResponse>*
  StreamControl(grpc::CallbackServerContext* context) override;

 private:
  template <typename Request, typename Response, typename Method>
  grpc::ServerUnaryReactor* Unary(const char* rpc,
                                  grpc::CallbackServerContext* context,
                                  const Request* request, Response* response,
                                  Method method);

  const ServiceOptions options_;
  ServingCore* const core_;
  SessionRegistry* const sessions_;
  ServerMetrics* const metrics_;
  std::atomic<uint64_t> next_session_{1};
};

class MdfAdminImpl final : public mdf::v1::MdfAdmin::CallbackService {
 public:
  MdfAdminImpl(ServiceOptions options, ModelManager* manager, ServingCore* core,
               ServerMetrics* metrics);

  grpc::ServerUnaryReactor* ReloadModels(
      grpc::CallbackServerContext* context,
      const mdf::v1::ReloadModelsRequest* request,
      mdf::v1::ReloadModelsResponse* response) override;
  grpc::ServerUnaryReactor* ListModels(
      grpc::CallbackServerContext* context,
      const mdf::v1::ListModelsRequest* request,
      mdf::v1::ListModelsResponse* response) override;

 private:
  const ServiceOptions options_;
  ModelManager* const manager_;
  ServingCore* const core_;
  ServerMetrics* const metrics_;
};

// UNAUTHENTICATED unless `context` carries "authorization: Bearer <token>"
// (always OK for an empty token).
absl::Status CheckBearerToken(const grpc::CallbackServerContext& context,
                              const std::string& token);

// The call's deadline, or now + `fallback` when the client set none.
absl::Time CallDeadline(const grpc::CallbackServerContext& context,
                        absl::Duration fallback);

}  // namespace mdf::serving

#endif  // MDF_SERVER_GRPC_SERVICE_H_
