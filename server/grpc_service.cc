#include "server/grpc_service.h"

#include <chrono>
#include <deque>
#include <memory>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"
#include "common/grpc_status.h"
#include "common/logging.h"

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
  if (std::string_view(it->second.data(), it->second.size()) != expected) {
    return absl::UnauthenticatedError("invalid bearer token");
  }
  return absl::OkStatus();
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

MdfServiceImpl::MdfServiceImpl(ServiceOptions options, ServingCore* core,
                               SessionRegistry* sessions,
                               ServerMetrics* metrics)
    : options_(std::move(options)),
      core_(core),
      sessions_(sessions),
      metrics_(metrics) {}

template <typename Request, typename Response, typename Method>
grpc::ServerUnaryReactor* MdfServiceImpl::Unary(
    const char* rpc, grpc::CallbackServerContext* context,
    const Request* request, Response* response, Method method) {
  const absl::Time start = absl::Now();
  grpc::ServerUnaryReactor* reactor = context->DefaultReactor();
  auto done = [reactor, rpc, start, metrics = metrics_](absl::Status status) {
    if (metrics != nullptr) {
      metrics->ObserveRequest(rpc, status.code(),
                              absl::ToDoubleSeconds(absl::Now() - start));
    }
    reactor->Finish(ToGrpcStatus(status));
  };
  if (absl::Status auth = CheckBearerToken(*context, options_.auth_token);
      !auth.ok()) {
    done(std::move(auth));
    return reactor;
  }
  CallContext call;
  call.deadline = CallDeadline(*context, options_.default_deadline);
  call.is_cancelled = [context] { return context->IsCancelled(); };
  (core_->*method)(request, response, std::move(call), std::move(done));
  return reactor;
}

grpc::ServerUnaryReactor* MdfServiceImpl::GetModelInfo(
    grpc::CallbackServerContext* context,
    const mdf::v1::GetModelInfoRequest* request, mdf::v1::ModelInfo* response) {
  const absl::Time start = absl::Now();
  grpc::ServerUnaryReactor* reactor = context->DefaultReactor();
  absl::Status status = CheckBearerToken(*context, options_.auth_token);
  // A copy of a cached message: cheap enough for the gRPC thread.
  if (status.ok()) status = core_->GetModelInfo(*request, response);
  if (metrics_ != nullptr) {
    metrics_->ObserveRequest("GetModelInfo", status.code(),
                             absl::ToDoubleSeconds(absl::Now() - start));
  }
  reactor->Finish(ToGrpcStatus(status));
  return reactor;
}

grpc::ServerUnaryReactor* MdfServiceImpl::SampleActions(
    grpc::CallbackServerContext* context,
    const mdf::v1::SampleActionsRequest* request,
    mdf::v1::SampleActionsResponse* response) {
  return Unary("SampleActions", context, request, response,
               &ServingCore::SampleActions);
}

grpc::ServerUnaryReactor* MdfServiceImpl::PredictFuture(
    grpc::CallbackServerContext* context,
    const mdf::v1::PredictFutureRequest* request,
    mdf::v1::PredictFutureResponse* response) {
  return Unary("PredictFuture", context, request, response,
               &ServingCore::PredictFuture);
}

grpc::ServerUnaryReactor* MdfServiceImpl::EstimateState(
    grpc::CallbackServerContext* context,
    const mdf::v1::EstimateStateRequest* request,
    mdf::v1::EstimateStateResponse* response) {
  return Unary("EstimateState", context, request, response,
               &ServingCore::EstimateState);
}

grpc::ServerUnaryReactor* MdfServiceImpl::ScoreAnomaly(
    grpc::CallbackServerContext* context,
    const mdf::v1::ScoreAnomalyRequest* request,
    mdf::v1::ScoreAnomalyResponse* response) {
  return Unary("ScoreAnomaly", context, request, response,
               &ServingCore::ScoreAnomaly);
}

grpc::ServerUnaryReactor* MdfServiceImpl::Sample(
    grpc::CallbackServerContext* context, const mdf::v1::SampleRequest* request,
    mdf::v1::SampleResponse* response) {
  return Unary("Sample", context, request, response, &ServingCore::Sample);
}

// ---------------------------------------------------------------------------
// StreamControl

namespace {

using ControlReactorBase =
    grpc::ServerBidiReactor<mdf::v1::ControlRequest, mdf::v1::ControlResponse>;

// Serializes writes and the final Finish onto the reactor: one write in
// flight at a time (gRPC's rule), Finish after the queue drains. gRPC calls
// are made outside the lock because reactions may run inline. Once Finish is
// issued the reactor is never touched again, so the writer may outlive it
// (the session holds it as its sink).
class StreamWriter : public SessionSink {
 public:
  explicit StreamWriter(ControlReactorBase* reactor) : reactor_(reactor) {}

  void OnChunk(mdf::v1::ActionChunk chunk) override {
    mdf::v1::ControlResponse response;
    *response.mutable_chunk() = std::move(chunk);
    Send(std::move(response));
  }
  void OnScores(mdf::v1::FrameScores scores) override {
    mdf::v1::ControlResponse response;
    *response.mutable_scores() = std::move(scores);
    Send(std::move(response));
  }
  void OnEnd(absl::Status status) override { Finish(std::move(status)); }

  void Send(mdf::v1::ControlResponse response) {
    {
      absl::MutexLock lock(&mu_);
      if (finishing_) return;
      queue_.push_back(std::move(response));
      if (writing_) return;
      writing_ = true;
    }
    Pump();
  }

  void Finish(absl::Status status) {
    {
      absl::MutexLock lock(&mu_);
      if (finishing_) return;
      finishing_ = true;
      final_status_ = std::move(status);
      if (writing_) return;  // OnWriteDone finishes after the last write.
      writing_ = true;
    }
    Pump();
  }

  // From the reactor's OnWriteDone.
  void WriteDone(bool ok) {
    {
      absl::MutexLock lock(&mu_);
      queue_.pop_front();
      if (!ok) {  // The stream is broken; nothing more can be written.
        queue_.clear();
        if (!finishing_) {
          finishing_ = true;
          final_status_ = absl::CancelledError("stream write failed");
        }
      }
    }
    Pump();
  }

 private:
  // Issues the next gRPC op. REQUIRES: this thread set writing_.
  void Pump() {
    const mdf::v1::ControlResponse* next = nullptr;
    absl::Status finish;
    bool do_finish = false;
    {
      absl::MutexLock lock(&mu_);
      if (!queue_.empty()) {
        next = &queue_.front();  // Stable: deque front is not moved.
      } else if (finishing_ && !finished_) {
        finished_ = true;
        do_finish = true;
        finish = final_status_;
      } else {
        writing_ = false;
        return;
      }
    }
    if (next != nullptr) {
      reactor_->StartWrite(next);
    } else if (do_finish) {
      reactor_->Finish(ToGrpcStatus(finish));
    }
  }

  ControlReactorBase* const reactor_;
  absl::Mutex mu_;
  std::deque<mdf::v1::ControlResponse> queue_ ABSL_GUARDED_BY(mu_);
  bool writing_ ABSL_GUARDED_BY(mu_) = false;
  bool finishing_ ABSL_GUARDED_BY(mu_) = false;
  bool finished_ ABSL_GUARDED_BY(mu_) = false;
  absl::Status final_status_ ABSL_GUARDED_BY(mu_);
};

class ControlReactor : public ControlReactorBase {
 public:
  ControlReactor(grpc::CallbackServerContext* context,
                 const ServiceOptions& options, ServingCore* core,
                 SessionRegistry* sessions, ServerMetrics* metrics,
                 std::string id)
      : context_(context),
        options_(options),
        core_(core),
        sessions_(sessions),
        metrics_(metrics),
        id_(std::move(id)),
        start_(absl::Now()),
        writer_(std::make_shared<StreamWriter>(this)) {
    if (absl::Status auth = CheckBearerToken(*context_, options_.auth_token);
        !auth.ok()) {
      End(std::move(auth));
      return;
    }
    StartRead(&request_);
  }

  void OnReadDone(bool ok) override {
    if (!ok) {  // Client closed its side or the call is gone.
      if (session_ != nullptr) {
        session_->FinishWhenIdle();
      } else {
        End(absl::InvalidArgumentError(
            "stream closed before its first message (SessionOptions)"));
      }
      return;
    }
    if (session_ == nullptr) {
      if (request_.kind_case() != mdf::v1::ControlRequest::kOpen) {
        End(absl::InvalidArgumentError(
            "open: the first message of a session must be SessionOptions"));
        return;
      }
      absl::StatusOr<std::shared_ptr<ControlSession>> session =
          ControlSession::Open(core_, request_.open(), id_, writer_,
                               options_.session_idle_timeout);
      if (!session.ok()) {
        End(session.status());
        return;
      }
      session_ = std::move(*session);
      sessions_->Add(session_);
      mdf::v1::ControlResponse started;
      *started.mutable_started() = session_->started();
      writer_->Send(std::move(started));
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
    StartRead(&request_);
  }

  void OnWriteDone(bool ok) override { writer_->WriteDone(ok); }

  void OnCancel() override {
    if (session_ != nullptr) session_->Close("disconnect");
    End(absl::CancelledError("client cancelled the stream"));
  }

  void OnDone() override {
    if (session_ != nullptr) {
      session_->Close("disconnect");
      sessions_->Remove(session_->id());
    }
    if (metrics_ != nullptr) {
      metrics_->ObserveRequest("StreamControl", end_code_,
                               absl::ToDoubleSeconds(absl::Now() - start_));
    }
    delete this;
  }

 private:
  void End(absl::Status status) {
    end_code_ = status.code();
    writer_->Finish(std::move(status));
  }

  grpc::CallbackServerContext* const context_;
  const ServiceOptions& options_;
  ServingCore* const core_;
  SessionRegistry* const sessions_;
  ServerMetrics* const metrics_;
  const std::string id_;
  const absl::Time start_;
  std::shared_ptr<StreamWriter> writer_;
  std::shared_ptr<ControlSession> session_;  // Reaction threads only.
  mdf::v1::ControlRequest request_;
  absl::StatusCode end_code_ = absl::StatusCode::kOk;
};

}  // namespace

grpc::ServerBidiReactor<mdf::v1::ControlRequest, mdf::v1::ControlResponse>*
MdfServiceImpl::StreamControl(grpc::CallbackServerContext* context) {
  return new ControlReactor(context, options_, core_, sessions_, metrics_,
                            absl::StrCat("s", next_session_.fetch_add(1)));
}

// ---------------------------------------------------------------------------
// MdfAdmin

MdfAdminImpl::MdfAdminImpl(ServiceOptions options, ModelManager* manager,
                           ServingCore* core, ServerMetrics* metrics)
    : options_(std::move(options)),
      manager_(manager),
      core_(core),
      metrics_(metrics) {}

grpc::ServerUnaryReactor* MdfAdminImpl::ReloadModels(
    grpc::CallbackServerContext* context,
    const mdf::v1::ReloadModelsRequest* /*request*/,
    mdf::v1::ReloadModelsResponse* response) {
  const absl::Time start = absl::Now();
  grpc::ServerUnaryReactor* reactor = context->DefaultReactor();
  auto done = [reactor, start, metrics = metrics_](absl::Status status) {
    if (metrics != nullptr) {
      metrics->ObserveRequest("ReloadModels", status.code(),
                              absl::ToDoubleSeconds(absl::Now() - start));
    }
    reactor->Finish(ToGrpcStatus(status));
  };
  if (absl::Status auth = CheckBearerToken(*context, options_.auth_token);
      !auth.ok()) {
    done(std::move(auth));
    return reactor;
  }
  // Loading and warming a model is engine work: on the core's pool.
  core_->pool().Schedule([this, response, done = std::move(done)]() mutable {
    // A failed load is reported in the status list, not as an RPC error:
    // the old version keeps serving and the reload call itself worked.
    manager_->Reload(/*retry_failed=*/true).IgnoreError();
    *response->add_models() = manager_->status();
    done(absl::OkStatus());
  });
  return reactor;
}

grpc::ServerUnaryReactor* MdfAdminImpl::ListModels(
    grpc::CallbackServerContext* context,
    const mdf::v1::ListModelsRequest* /*request*/,
    mdf::v1::ListModelsResponse* response) {
  const absl::Time start = absl::Now();
  grpc::ServerUnaryReactor* reactor = context->DefaultReactor();
  absl::Status status = CheckBearerToken(*context, options_.auth_token);
  if (status.ok()) *response->add_models() = manager_->status();
  if (metrics_ != nullptr) {
    metrics_->ObserveRequest("ListModels", status.code(),
                             absl::ToDoubleSeconds(absl::Now() - start));
  }
  reactor->Finish(ToGrpcStatus(status));
  return reactor;
}

}  // namespace mdf::serving
