// The one conversion between absl::Status (used everywhere inside MDF Serve)
// and grpc::Status (used only at the RPC edge: server/ and client/).
//
// Codes map one to one (both follow google.rpc.Code); the message is kept.
#ifndef MDF_COMMON_GRPC_STATUS_H_
#define MDF_COMMON_GRPC_STATUS_H_

#include "absl/status/status.h"
#include "grpcpp/support/status.h"

namespace mdf {

// absl -> gRPC, for returning from a service method.
grpc::Status ToGrpcStatus(const absl::Status& status);

// gRPC -> absl, for a client returning a call's outcome to its caller.
absl::Status FromGrpcStatus(const grpc::Status& status);

}  // namespace mdf

#endif  // MDF_COMMON_GRPC_STATUS_H_
