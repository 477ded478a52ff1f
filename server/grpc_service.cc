#include "server/grpc_service.h"

#include <chrono>
#include <memory>
#include <utility>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"
#include "common/echo.h"
#include "common/grpc_status.h"
#include "common/logging.h"
#include "server/call_reactors.h"

namespace mdf::serving {

absl::Status CheckBearerToken(const grpc::CallbackServerContext& context,
                              const std::string& token) {
  if (token.empty()) return absl::OkStatus();
  const auto& metadata = context.client_metadata();
  auto it = metadata.find("authorization");
  if (it == metadata.end()) {
    return absl::UnauthenticatedError(
        "missing 'authorization: Bearer <token>' metadata");
  }
  const std::string expected = absl::StrCat("Bearer ", token);
  const std::string_view got(it->second.data(), it->second.size());
  // Constant time in the token's bytes: no early exit at the first mismatch.
  unsigned char diff = got.size() == expected.size() ? 0 : 1;
  for (size_t i = 0; i < expected.size(); ++i) {
    diff |=
        static_cast<unsigned char>(expected[i] ^ (i < got.size() ? got[i] : 0));
  }
  if (diff != 0) return absl::UnauthenticatedError("invalid bearer token");
  return absl::OkStatus();
}

absl::Status CheckAdminToken(const grpc::CallbackServerContext& context,
                             const std::string& admin_token) {
  if (admin_token.empty()) {
    return absl::PermissionDeniedError(
        "MdfAdmin is disabled: start mdf_server with --admin_token=<token> "
        "and send 'authorization: Bearer <token>'");
  }
  return CheckBearerToken(context, admin_token);
}

absl::Time CallDeadline(const grpc::CallbackServerContext& context,
                        absl::Duration fallback) {
  const std::chrono::system_clock::time_point deadline = context.deadline();
  // gRPC reports "no deadline" as a far-future time point.
  if (deadline >=
      std::chrono::system_clock::now() + std::chrono::hours(24 * 365)) {
    return fallback > absl::ZeroDuration() ? absl::Now() + fallback
                                           : absl::InfiniteFuture();
  }
  return absl::FromChrono(deadline);
}

namespace {

using internal::ByteBuffer;
using internal::CallEnv;
using internal::CallState;
using internal::kEnded;
using internal::kRunning;
using internal::kTimedOut;
using internal::kWaiting;
using internal::NoFirstMessage;
using internal::Parse;
using internal::ReactorWriter;
using internal::StreamReactor;
using internal::UnaryHandler;

// Method indices in the order of service.proto / admin.proto.
enum ServiceMethod : int {
  kGetModelInfo = 0,
  kSampleActions = 1,
  kPredictFuture = 2,
  kEstimateState = 3,
  kScoreAnomaly = 4,
  kSample = 5,
  kStreamControl = 6,
};
enum AdminMethod : int { kReloadModels = 0, kListModels = 1 };

}  // namespace

// ---------------------------------------------------------------------------
// StreamControl

namespace {

// A ReactorWriter that is a StreamControl session's sink.
class StreamWriter final : public ReactorWriter, public SessionSink {
 public:
  using ReactorWriter::ReactorWriter;

  void OnChunk(mdf::v1::ActionChunk chunk) override {
    mdf::v1::ControlResponse response;
    *response.mutable_chunk() = std::move(chunk);
    Send(response);
  }
  void OnScores(mdf::v1::FrameScores scores) override {
    mdf::v1::ControlResponse response;
    *response.mutable_scores() = std::move(scores);
    Send(response);
  }
  void OnEnd(absl::Status status) override { Finish(std::move(status)); }
};

class ControlReactor : public StreamReactor {
 public:
  ControlReactor(grpc::CallbackServerContext* context,
                 const ServiceOptions& options, ServingCore* core,
                 SessionRegistry* sessions, ServerMetrics* metrics,
                 CallTimer* timer, std::atomic<int>* open_sessions,
                 std::string id)
      : context_(context),
        options_(options),
        core_(core),
        sessions_(sessions),
        metrics_(metrics),
        timer_(timer),
        open_sessions_(open_sessions),
        id_(std::move(id)),
        start_(absl::Now()),
        writer_(std::make_shared<StreamWriter>(this)),
        state_(std::make_shared<CallState>()) {
    if (absl::Status auth = CheckBearerToken(*context_, options_.auth_token);
        !auth.ok()) {
      state_->Leave(kEnded);
      End(std::move(auth));
      return;
    }
    if (timer_ != nullptr &&
        options_.first_message_timeout > absl::ZeroDuration()) {
      // Holds the writer, not the reactor: the reactor is only reached
      // through the writer's Finish, issued once.
      state_->timer_id = timer_->Schedule(
          start_ + options_.first_message_timeout,
          [state = state_, writer = writer_,
           timeout = options_.first_message_timeout] {
            if (!state->Leave(kTimedOut)) return;
            state->end_code =
                static_cast<int>(absl::StatusCode::kDeadlineExceeded);
            writer->Finish(NoFirstMessage(timeout, "SessionOptions message"));
          });
    }
    StartRead(&request_bytes_);
  }

  void OnReadDone(bool ok) override {
    if (state_->phase.load() == kWaiting) {
      if (!state_->Leave(kRunning)) return;  // The timer ended the stream.
      CancelTimer();
    } else if (state_->phase.load() == kTimedOut) {
      return;
    }
    if (!ok) {  // Client closed its side or the call is gone.
      if (session_ != nullptr) {
        session_->FinishWhenIdle();
      } else {
        End(absl::InvalidArgumentError(
            "stream closed before its first message (SessionOptions)"));
      }
      return;
    }
    if (absl::Status parsed = Parse(&request_bytes_, &request_); !parsed.ok()) {
      if (session_ != nullptr) session_->Close("invalid_message");
      End(std::move(parsed));
      return;
    }
    if (session_ == nullptr) {
      if (request_.kind_case() != mdf::v1::ControlRequest::kOpen) {
        End(absl::InvalidArgumentError(
            "open: the first message of a session must be SessionOptions"));
        return;
      }
      if (absl::Status opened = OpenSession(); !opened.ok()) {
        End(std::move(opened));
        return;
      }
    } else if (request_.kind_case() == mdf::v1::ControlRequest::kFrame) {
      session_->OnFrame(std::move(*request_.mutable_frame()));
    } else if (request_.kind_case() == mdf::v1::ControlRequest::kHistoryFrame) {
      session_->OnFrame(std::move(*request_.mutable_history_frame()),
                        absl::Now(), /*wants_chunk=*/false);
    } else if (request_.kind_case() == mdf::v1::ControlRequest::kSampling) {
      absl::Status updated = session_->UpdateSampling(request_.sampling());
      if (!updated.ok()) {
        session_->Close("invalid_message");
        End(std::move(updated));
        return;
      }
    } else {
      session_->Close("invalid_message");
      End(absl::InvalidArgumentError(
          "frame: after SessionOptions only frames and sampling updates may be "
          "sent"));
      return;
    }
    request_.Clear();
    StartRead(&request_bytes_);
  }

  void OnWriteDone(bool ok) override { writer_->WriteDone(ok); }

  void OnCancel() override {
    if (state_->phase.load() == kWaiting) {
      if (!state_->Leave(kEnded)) return;  // The timer ended the stream.
      CancelTimer();
    } else if (state_->phase.load() == kTimedOut) {
      return;
    }
    if (session_ != nullptr) session_->Close("disconnect");
    End(absl::CancelledError("client cancelled the stream"));
  }

  void OnDone() override {
    CancelTimer();
    if (session_ != nullptr) {
      session_->Close("disconnect");
      sessions_->Remove(session_->id());
    }
    if (counted_) open_sessions_->fetch_sub(1);
    if (metrics_ != nullptr) {
      metrics_->ObserveRequest(
          "StreamControl",
          static_cast<absl::StatusCode>(state_->end_code.load()),
          absl::ToDoubleSeconds(absl::Now() - start_));
    }
    delete this;
  }

 private:
  absl::Status OpenSession() {
    const mdf::v1::SessionOptions& open = request_.open();
    if (open.robot_id().size() > kMaxRobotIdBytes) {
      return absl::InvalidArgumentError(absl::StrCat(
          "open.robot_id: ", open.robot_id().size(), " bytes; at most ",
          kMaxRobotIdBytes, " (got '", Echo(open.robot_id(), 32), "')"));
    }
    if (options_.max_sessions > 0) {
      if (open_sessions_->fetch_add(1) >= options_.max_sessions) {
        open_sessions_->fetch_sub(1);
        return absl::ResourceExhaustedError(absl::StrCat(
            "open: ", options_.max_sessions,
            " StreamControl sessions are open, the most this server takes "
            "(--max_sessions); retry later or elsewhere"));
      }
    } else {
      open_sessions_->fetch_add(1);
    }
    counted_ = true;
    absl::StatusOr<std::shared_ptr<ControlSession>> session =
        ControlSession::Open(core_, open, id_, writer_,
                             options_.session_idle_timeout);
    if (!session.ok()) return session.status();
    session_ = std::move(*session);
    sessions_->Add(session_);
    mdf::v1::ControlResponse started;
    *started.mutable_started() = session_->started();
    writer_->Send(started);
    return absl::OkStatus();
  }

  void CancelTimer() {
    if (timer_ != nullptr && state_->timer_id != 0) {
      timer_->Cancel(state_->timer_id);
    }
  }

  // The first end wins, and its code is the one counted.
  void End(absl::Status status) {
    const int code = static_cast<int>(status.code());
    if (writer_->Finish(std::move(status))) state_->end_code = code;
  }

  grpc::CallbackServerContext* const context_;
  const ServiceOptions& options_;
  ServingCore* const core_;
  SessionRegistry* const sessions_;
  ServerMetrics* const metrics_;
  CallTimer* const timer_;
  std::atomic<int>* const open_sessions_;
  const std::string id_;
  const absl::Time start_;
  std::shared_ptr<StreamWriter> writer_;
  const std::shared_ptr<CallState> state_;
  std::shared_ptr<ControlSession> session_;  // Reaction threads only.
  bool counted_ = false;                     // In *open_sessions_.
  ByteBuffer request_bytes_;
  mdf::v1::ControlRequest request_;
};

// Ends a call at once with a fixed status (UnregisteredMethodService).
class RefusingReactor final : public grpc::ServerGenericBidiReactor {
 public:
  explicit RefusingReactor(grpc::Status status) { Finish(std::move(status)); }
  void OnDone() override { delete this; }
};

}  // namespace

MdfServiceImpl::MdfServiceImpl(ServiceOptions options, ServingCore* core,
                               SessionRegistry* sessions,
                               ServerMetrics* metrics, CallTimer* timer)
    : options_(std::move(options)),
      core_(core),
      sessions_(sessions),
      metrics_(metrics),
      timer_(timer) {
  // The engine RPCs: auth, deadline, then the core (which reports on its
  // threads, or inline for requests it rejects at once).
  auto engine = [this](auto method) {
    return [this, method](grpc::CallbackServerContext* context,
                          const auto* request, auto* response,
                          DoneCallback done) {
      if (absl::Status auth = CheckBearerToken(*context, options_.auth_token);
          !auth.ok()) {
        std::move(done)(std::move(auth));
        return;
      }
      CallContext call;
      call.deadline = CallDeadline(*context, options_.default_deadline);
      call.is_cancelled = [context] { return context->IsCancelled(); };
      (core_->*method)(request, response, std::move(call), std::move(done));
    };
  };
  auto env = [this](const char* rpc) {
    return CallEnv{rpc, metrics_, timer_, options_.first_message_timeout};
  };
  using namespace mdf::v1;  // NOLINT(build/namespaces): message types only.
  MarkMethodStreamed(
      kGetModelInfo,
      UnaryHandler<GetModelInfoRequest, ModelInfo>(
          env("GetModelInfo"), [this](grpc::CallbackServerContext* context,
                                      const GetModelInfoRequest* request,
                                      ModelInfo* response, DoneCallback done) {
            absl::Status status =
                CheckBearerToken(*context, options_.auth_token);
            // A copy of a cached message: cheap enough for the gRPC thread.
            if (status.ok()) status = core_->GetModelInfo(*request, response);
            std::move(done)(std::move(status));
          }));
  MarkMethodStreamed(
      kSampleActions,
      UnaryHandler<SampleActionsRequest, SampleActionsResponse>(
          env("SampleActions"), engine(&ServingCore::SampleActions)));
  MarkMethodStreamed(
      kPredictFuture,
      UnaryHandler<PredictFutureRequest, PredictFutureResponse>(
          env("PredictFuture"), engine(&ServingCore::PredictFuture)));
  MarkMethodStreamed(
      kEstimateState,
      UnaryHandler<EstimateStateRequest, EstimateStateResponse>(
          env("EstimateState"), engine(&ServingCore::EstimateState)));
  MarkMethodStreamed(
      kScoreAnomaly,
      UnaryHandler<ScoreAnomalyRequest, ScoreAnomalyResponse>(
          env("ScoreAnomaly"), engine(&ServingCore::ScoreAnomaly)));
  MarkMethodStreamed(kSample, UnaryHandler<SampleRequest, SampleResponse>(
                                  env("Sample"), engine(&ServingCore::Sample)));
  MarkMethodStreamed(
      kStreamControl,
      new grpc::internal::CallbackBidiHandler<ByteBuffer, ByteBuffer>(
          [this](grpc::CallbackServerContext* context) {
            return new ControlReactor(
                context, options_, core_, sessions_, metrics_, timer_,
                &open_sessions_, absl::StrCat("s", next_session_.fetch_add(1)));
          }));
}

// ---------------------------------------------------------------------------
// MdfAdmin

MdfAdminImpl::MdfAdminImpl(ServiceOptions options, ModelManager* manager,
                           ServingCore* core, ServerMetrics* metrics,
                           CallTimer* timer)
    : options_(std::move(options)),
      manager_(manager),
      core_(core),
      metrics_(metrics),
      timer_(timer) {
  auto env = [this](const char* rpc) {
    return CallEnv{rpc, metrics_, timer_, options_.first_message_timeout};
  };
  using mdf::v1::ListModelsRequest;
  using mdf::v1::ListModelsResponse;
  using mdf::v1::ReloadModelsRequest;
  using mdf::v1::ReloadModelsResponse;
  // A model load cannot be interrupted: a cancelled reload call (shutdown)
  // ends at once and the load finishes on the pool (shutdown does not wait).
  CallEnv reload_env = env("ReloadModels");
  reload_env.abandon_on_cancel = true;
  MarkMethodStreamed(
      kReloadModels,
      UnaryHandler<ReloadModelsRequest, ReloadModelsResponse>(
          reload_env,
          [this](grpc::CallbackServerContext* context,
                 const ReloadModelsRequest* /*request*/,
                 ReloadModelsResponse* /*response: see finalize*/,
                 DoneCallback done) {
            if (absl::Status auth =
                    CheckAdminToken(*context, options_.admin_token);
                !auth.ok()) {
              std::move(done)(std::move(auth));
              return;
            }
            if (core_->draining()) {
              std::move(done)(absl::UnavailableError(
                  "server is draining; no reloads while it shuts down"));
              return;
            }
            // Loading and warming a model is engine work: on the core's
            // pool. A failed load is reported in the status list, not as an
            // RPC error: the old version keeps serving and the reload call
            // itself worked.
            core_->Post([this, done = std::move(done)]() mutable {
              manager_->Reload(/*retry_failed=*/true).IgnoreError();
              std::move(done)(absl::OkStatus());
            });
          },
          [this](ReloadModelsResponse* response) {
            *response->add_models() = manager_->status();
          }));
  MarkMethodStreamed(
      kListModels, UnaryHandler<ListModelsRequest, ListModelsResponse>(
                       env("ListModels"),
                       [this](grpc::CallbackServerContext* context,
                              const ListModelsRequest* /*request*/,
                              ListModelsResponse* response, DoneCallback done) {
                         absl::Status status =
                             CheckAdminToken(*context, options_.admin_token);
                         if (status.ok())
                           *response->add_models() = manager_->status();
                         std::move(done)(std::move(status));
                       }));
}

grpc::ServerGenericBidiReactor* UnregisteredMethodService::CreateReactor(
    grpc::GenericCallbackServerContext* context) {
  const std::string& method = context->method();
  if (absl::StartsWith(method, "/mdf.v1.MdfAdmin/")) {
    return new RefusingReactor(ToGrpcStatus(absl::PermissionDeniedError(
        "MdfAdmin is disabled: start mdf_server with --admin_token=<token> "
        "and send 'authorization: Bearer <token>'")));
  }
  return new RefusingReactor(
      grpc::Status(grpc::StatusCode::UNIMPLEMENTED,
                   absl::StrCat("unknown method '", Echo(method), "'")));
}

}  // namespace mdf::serving
