// libFuzzer target over the mapping server's message handlers, without gRPC:
// the bytes a client can send are parsed as the service's protobuf messages
// and go through the same validation, decoding and session methods as in
// mapping_server.cpp (Track messages, window map work, mesh requests), plus
// the image, depth and Draco decoders on raw bytes.
//
// Input: records [kind: 1 byte][length: 2 bytes, little endian][payload].
//   0 OpenSessionRequest  -> a new session (cameras up to 64x64 are mapped;
//                            protocol_version, a fuzz knob here, picks the
//                            server's mesh_steps_per_voxel: 1 + v % 4096,
//                            0 = the default 256)
//   1 ClientMessage       -> keyframe / window (+ its map job) / marginalised
//   2 DownloadMeshRequest -> format check, mesh extraction and coding
//   3 SubscribeMeshRequest-> since_generation check, paging the mesh cache
//   4 raw bytes           -> JPEG, PNG and 16-bit PNG decoders
//   5 raw bytes           -> Draco block decoder (the viewer's side)
//   6 raw bytes           -> a session id (LoadSession's store path check)
// Each input starts with a 32x24 session, so records of kind 1 alone reach
// the keyframe paths. Built as a libFuzzer binary with clang (TANDEM_FUZZ)
// and always as tandem_fuzz_replay, which runs the seed corpus as a test.
#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>

#include <google/protobuf/stubs/logging.h>

#include "message_fuzzer.h"
#include "tandem/mesh/mesh_codec.h"
#include "tandem/service/image_codec.h"
#include "tandem/service/session.h"
#include "tandem/service/wire.h"

namespace tandem::fuzz {
namespace {

using service::Session;

std::unique_ptr<Session> MakeSession(const v1::OpenSessionRequest& req) {
  PinholeCamera K;
  if (!service::CameraFromProto(req.camera(), &K).ok()) return nullptr;
  if (K.width * K.height > 64 * 64) return nullptr;  // validated above; mapping it would only be slow
  service::MapDefaults defaults;
  defaults.map_threads = 1;
  if (req.protocol_version() != 0) defaults.mesh_steps_per_voxel = 1 + int(req.protocol_version() % 4096);
  service::SessionLimits limits;
  limits.max_keyframes = 64;
  limits.max_blocks = 4096;
  Session::Identity id{"0123456789abcdef", req.client_name(), "t", "v", 0};
  auto s = Session::Create(id, K, req.map(), defaults, limits);
  return s.ok() ? std::move(*s) : nullptr;
}

v1::OpenSessionRequest DefaultOpen() {
  v1::OpenSessionRequest req;
  v1::CameraIntrinsics* c = req.mutable_camera();
  c->set_fx(30);
  c->set_fy(30);
  c->set_cx(15.5);
  c->set_cy(11.5);
  c->set_width(32);
  c->set_height(24);
  req.mutable_map()->set_voxel_size(0.05f);
  return req;
}

// What TrackReactor::HandleMessage does with one message, synchronously.
void HandleClientMessage(Session* s, const v1::ClientMessage& msg, size_t bytes) {
  switch (msg.payload_case()) {
    case v1::ClientMessage::kKeyframe:
      (void)s->AddKeyframe(msg.keyframe(), bytes);
      return;
    case v1::ClientMessage::kWindow: {
      service::KeyframeWindow window;
      uint64_t bad = 0;
      if (!s->ApplyWindow(msg.window(), &window, &bad).ok()) return;
      (void)s->SkipUnfinished(window.reference().id, "fuzz");
      service::MapResult r = s->RunMapJob(window);
      s->RecordMapStatus(r.status);
      return;
    }
    case v1::ClientMessage::kMarginalized: {
      uint64_t bad = 0;
      (void)s->ApplyMarginalized(msg.marginalized(), &bad);
      return;
    }
    case v1::ClientMessage::PAYLOAD_NOT_SET:
      return;
  }
}

void HandleDownload(Session* s, const v1::DownloadMeshRequest& req) {
  if (!service::CheckDownloadFormat(req.format()).ok()) return;
  const TriangleMesh mesh = s->ExtractMesh();
  if (req.format() == v1::DownloadMeshRequest::FORMAT_DRACO) {
    auto bytes = mesh::EncodeMesh(mesh, s->codec());
    if (bytes.ok()) (void)mesh::DecodeMesh(*bytes, s->codec());
  }
}

void HandleSubscribe(Session* s, const v1::SubscribeMeshRequest& req) {
  const uint64_t generation = s->mesh_cache().generation();
  if (!service::CheckSinceGeneration(req.since_generation(), generation).ok()) return;
  service::MeshCursor cursor;
  const bool snapshot = req.since_generation() == 0;
  if (!snapshot) {
    cursor.version = req.since_generation();
    cursor.index = {INT32_MAX, INT32_MAX, INT32_MAX};
  }
  for (int pages = 0; pages < 10000; ++pages) {
    service::MeshPage page = s->mesh_cache().Page(cursor, snapshot ? generation : 0, 4096, snapshot);
    cursor = page.next;
    if (page.done || page.blocks.empty()) break;
  }
}

}  // namespace

int RunOneInput(const uint8_t* data, size_t size) {
  // Invalid UTF-8 in string fields is a parse failure; protobuf also logs it.
  static const bool quiet = [] {
    google::protobuf::SetLogHandler([](google::protobuf::LogLevel, const char*, int, const std::string&) {});
    return true;
  }();
  (void)quiet;
  std::unique_ptr<Session> session = MakeSession(DefaultOpen());
  size_t pos = 0;
  while (pos + 3 <= size) {
    const uint8_t kind = data[pos];
    const size_t len = std::min<size_t>(size_t(data[pos + 1]) | (size_t(data[pos + 2]) << 8), size - pos - 3);
    const std::string payload(reinterpret_cast<const char*>(data + pos + 3), len);
    pos += 3 + len;
    switch (kind % 7) {
      case 0: {
        v1::OpenSessionRequest req;
        if (req.ParseFromString(payload)) {
          if (auto s = MakeSession(req)) session = std::move(s);
        }
        break;
      }
      case 1: {
        v1::ClientMessage msg;
        if (session && msg.ParseFromString(payload)) HandleClientMessage(session.get(), msg, payload.size());
        break;
      }
      case 2: {
        v1::DownloadMeshRequest req;
        if (session && req.ParseFromString(payload)) HandleDownload(session.get(), req);
        break;
      }
      case 3: {
        v1::SubscribeMeshRequest req;
        if (session && req.ParseFromString(payload)) HandleSubscribe(session.get(), req);
        break;
      }
      case 4: {
        (void)service::DecodeImage(payload, service::ImageCodec::kJpeg);
        (void)service::DecodeImage(payload, service::ImageCodec::kPng);
        (void)service::DecodePng16(payload);
        break;
      }
      case 5: {
        mesh::MeshCodecOptions codec = session ? session->codec() : mesh::CodecOptionsForVoxel(0.05);
        (void)mesh::DecodeMesh(payload, codec);
        break;
      }
      case 6:
        (void)service::IsValidSessionId(payload);
        break;
    }
  }
  return 0;
}

}  // namespace tandem::fuzz
