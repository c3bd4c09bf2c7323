#include "tandem/service/wire.h"

#include <cmath>

namespace tandem::service {

Status PoseFromProto(const v1::Pose& p, const std::string& what, SE3* out) {
  const double v[7] = {p.tx(), p.ty(), p.tz(), p.qx(), p.qy(), p.qz(), p.qw()};
  for (double x : v) {
    if (!std::isfinite(x)) return InvalidArgument(what + ": pose has a non-finite value (NaN or inf)");
  }
  const Eigen::Vector3d t(p.tx(), p.ty(), p.tz());
  if (t.norm() > kMaxTranslation) return InvalidArgument(what + ": pose translation is implausibly large");
  const Eigen::Quaterniond q(p.qw(), p.qx(), p.qy(), p.qz());
  const double n = q.norm();
  if (std::abs(n - 1.0) > kUnitQuaternionTolerance) {
    return InvalidArgument(what + ": pose quaternion is not unit (|q| = " + std::to_string(n) + ")");
  }
  *out = SE3(q.normalized(), t);
  return Status::Ok();
}

void PoseToProto(const SE3& T, v1::Pose* out) {
  out->set_tx(T.translation().x());
  out->set_ty(T.translation().y());
  out->set_tz(T.translation().z());
  const Eigen::Quaterniond& q = T.quaternion();
  out->set_qx(q.x());
  out->set_qy(q.y());
  out->set_qz(q.z());
  out->set_qw(q.w());
}

Status CameraFromProto(const v1::CameraIntrinsics& c, PinholeCamera* out) {
  const double v[4] = {c.fx(), c.fy(), c.cx(), c.cy()};
  for (double x : v) {
    if (!std::isfinite(x)) return InvalidArgument("camera: non-finite intrinsics");
  }
  if (c.width() == 0 || c.height() == 0 || c.width() > 8192 || c.height() > 8192) {
    return InvalidArgument("camera: width and height must be in 1..8192 (got " + std::to_string(c.width()) + "x" +
                           std::to_string(c.height()) + ")");
  }
  PinholeCamera K;
  K.fx = c.fx();
  K.fy = c.fy();
  K.cx = c.cx();
  K.cy = c.cy();
  K.width = int(c.width());
  K.height = int(c.height());
  Status s = K.Validate();
  if (!s.ok()) return InvalidArgument("camera: " + s.message());
  *out = K;
  return Status::Ok();
}

void CameraToProto(const PinholeCamera& K, v1::CameraIntrinsics* out) {
  out->set_fx(K.fx);
  out->set_fy(K.fy);
  out->set_cx(K.cx);
  out->set_cy(K.cy);
  out->set_width(uint32_t(K.width));
  out->set_height(uint32_t(K.height));
}

bool IsValidSessionId(const std::string& id) {
  if (id.empty() || id.size() > 64) return false;
  for (char c : id) {
    if (!((c >= '0' && c <= '9') || (c >= 'a' && c <= 'f'))) return false;
  }
  return true;
}

grpc::Status CheckDownloadFormat(int format) {
  if (format == v1::DownloadMeshRequest::FORMAT_PLY || format == v1::DownloadMeshRequest::FORMAT_OBJ ||
      format == v1::DownloadMeshRequest::FORMAT_DRACO) {
    return grpc::Status::OK;
  }
  return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                      "format must be PLY, OBJ or DRACO (got " + std::to_string(format) + ")");
}

grpc::Status CheckSinceGeneration(uint64_t since, uint64_t generation) {
  if (since <= generation) return grpc::Status::OK;
  return grpc::Status(grpc::StatusCode::OUT_OF_RANGE, "since_generation " + std::to_string(since) +
                                                          " is newer than the map's " + std::to_string(generation));
}

grpc::StatusCode ToGrpcCode(StatusCode code) {
  switch (code) {
    case StatusCode::kOk: return grpc::StatusCode::OK;
    case StatusCode::kInvalidArgument: return grpc::StatusCode::INVALID_ARGUMENT;
    case StatusCode::kNotFound: return grpc::StatusCode::NOT_FOUND;
    case StatusCode::kDataLoss: return grpc::StatusCode::DATA_LOSS;
    case StatusCode::kFailedPrecondition: return grpc::StatusCode::FAILED_PRECONDITION;
    case StatusCode::kOutOfRange: return grpc::StatusCode::OUT_OF_RANGE;
    case StatusCode::kResourceExhausted: return grpc::StatusCode::RESOURCE_EXHAUSTED;
    case StatusCode::kUnimplemented: return grpc::StatusCode::UNIMPLEMENTED;
    case StatusCode::kInternal: return grpc::StatusCode::INTERNAL;
  }
  return grpc::StatusCode::UNKNOWN;
}

grpc::Status ToGrpc(const Status& s) {
  if (s.ok()) return grpc::Status::OK;
  return grpc::Status(ToGrpcCode(s.code()), s.message());
}

}  // namespace tandem::service
