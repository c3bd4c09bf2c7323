// Conversions between the wire types (tandem.v1) and the project's types,
// with the validation every external input gets. Errors name the field.
#pragma once

#include <string>

#include <grpcpp/support/status.h>

#include "tandem/common/camera.h"
#include "tandem/common/geometry.h"
#include "tandem/common/status.h"
#include "tandem/v1/mapping.pb.h"

namespace tandem::service {

/// Tolerance on |q| - 1 of a wire quaternion (it is renormalised).
constexpr double kUnitQuaternionTolerance = 1e-3;
/// Largest accepted |translation| (in VO units).
constexpr double kMaxTranslation = 1e6;

/// A finite pose with a unit quaternion; `what` names it in the error.
Status PoseFromProto(const v1::Pose& pose, const std::string& what, SE3* out);
void PoseToProto(const SE3& T, v1::Pose* out);
Status CameraFromProto(const v1::CameraIntrinsics& camera, PinholeCamera* out);
void CameraToProto(const PinholeCamera& camera, v1::CameraIntrinsics* out);

/// A session id as the server makes them: 1..64 lower-case hex digits (it
/// names a directory of the store, so nothing else is accepted).
bool IsValidSessionId(const std::string& id);
/// DownloadMeshRequest.format: PLY, OBJ or DRACO (INVALID_ARGUMENT otherwise).
grpc::Status CheckDownloadFormat(int format);
/// SubscribeMeshRequest.since_generation against the map's generation
/// (OUT_OF_RANGE when it is newer).
grpc::Status CheckSinceGeneration(uint64_t since_generation, uint64_t map_generation);

/// Our status codes as gRPC's.
grpc::StatusCode ToGrpcCode(StatusCode code);
grpc::Status ToGrpc(const Status& status);

}  // namespace tandem::service
