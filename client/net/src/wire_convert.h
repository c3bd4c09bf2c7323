// Pose and camera conversions to the wire types (the client's own; the
// server validates what it receives with tandem::service's wire.h).
#pragma once

#include <cmath>

#include "tandem/common/camera.h"
#include "tandem/common/geometry.h"
#include "tandem/v1/mapping.pb.h"

namespace tandem::net {

inline void PoseToProto(const SE3& T, v1::Pose* out) {
  const Eigen::Quaterniond& q = T.quaternion();
  out->set_tx(T.translation().x());
  out->set_ty(T.translation().y());
  out->set_tz(T.translation().z());
  out->set_qx(q.x());
  out->set_qy(q.y());
  out->set_qz(q.z());
  out->set_qw(q.w());
}

/// False for a non-finite pose or a quaternion far from unit length.
inline bool PoseFromProto(const v1::Pose& p, SE3* out) {
  const Eigen::Quaterniond q(p.qw(), p.qx(), p.qy(), p.qz());
  const Eigen::Vector3d t(p.tx(), p.ty(), p.tz());
  if (!q.coeffs().allFinite() || !t.allFinite() || std::abs(q.norm() - 1.0) > 1e-3) return false;
  *out = SE3(q, t);
  return true;
}

inline void CameraToProto(const PinholeCamera& K, v1::CameraIntrinsics* out) {
  out->set_fx(K.fx);
  out->set_fy(K.fy);
  out->set_cx(K.cx);
  out->set_cy(K.cy);
  out->set_width(uint32_t(K.width));
  out->set_height(uint32_t(K.height));
}

}  // namespace tandem::net
