// The seed corpus of the message fuzzer: small valid inputs of every record
// kind and malformed variants (what a careless or hostile client sends).
#include <cmath>

#include "message_fuzzer.h"
#include "tandem/mesh/mesh_codec.h"
#include "tandem/service/image_codec.h"
#include "tandem/v1/mapping.pb.h"

namespace tandem::fuzz {
namespace {

std::string Record(int kind, const std::string& payload) {
  std::string r(3, '\0');
  r[0] = char(kind);
  r[1] = char(payload.size() & 0xff);
  r[2] = char((payload.size() >> 8) & 0xff);
  return r + payload.substr(0, 65535);
}
std::string Record(int kind, const google::protobuf::Message& m) { return Record(kind, m.SerializeAsString()); }

ImageRgb Gradient() {
  ImageRgb img(32, 24);
  for (int y = 0; y < 24; ++y) {
    for (int x = 0; x < 32; ++x) {
      const uint8_t v = uint8_t(8 * x + 3 * y);
      img(x, y) = {v, uint8_t(255 - v), uint8_t(4 * y)};
    }
  }
  return img;
}

std::string PlaneDepthPng(int w, int h, double metres) {
  DepthMap d(w, h);
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) d(x, y) = float(metres + 0.01 * x);
  }
  return *service::EncodePng16(service::DepthToU16(d, 5000.0));
}

void SetPose(v1::Pose* p, double tx = 0, double qw = 1) {
  p->set_tx(tx);
  p->set_qw(qw);
}

v1::ClientMessage Keyframe(uint64_t id, double tx = 0) {
  v1::ClientMessage m;
  v1::Keyframe* k = m.mutable_keyframe();
  k->set_id(id);
  k->set_timestamp(0.1 * double(id));
  k->mutable_image()->set_codec(v1::EncodedImage::CODEC_JPEG);
  k->mutable_image()->set_data(*service::EncodeJpeg(Gradient(), 80));
  k->mutable_image()->set_width(32);
  k->mutable_image()->set_height(24);
  SetPose(k->mutable_pose(), tx);
  k->mutable_sensor_depth()->set_png16(PlaneDepthPng(32, 24, 1.0));
  k->mutable_sensor_depth()->set_scale(5000);
  k->mutable_sensor_depth()->set_width(32);
  k->mutable_sensor_depth()->set_height(24);
  return m;
}

v1::ClientMessage Window(std::initializer_list<uint64_t> ids) {
  v1::ClientMessage m;
  for (uint64_t id : ids) {
    auto* member = m.mutable_window()->add_members();
    member->set_keyframe_id(id);
    SetPose(member->mutable_pose(), 0.02 * double(id));
  }
  return m;
}

v1::ClientMessage Marginalized(std::initializer_list<uint64_t> ids) {
  v1::ClientMessage m;
  for (uint64_t id : ids) m.mutable_marginalized()->add_keyframe_ids(id);
  return m;
}

std::string Download(v1::DownloadMeshRequest::Format f) {
  v1::DownloadMeshRequest r;
  r.set_session_id("0123456789abcdef");
  r.set_format(f);
  return Record(2, r);
}

std::string Subscribe(uint64_t since) {
  v1::SubscribeMeshRequest r;
  r.set_session_id("0123456789abcdef");
  r.set_since_generation(since);
  return Record(3, r);
}

v1::OpenSessionRequest Open(int w, int h, float voxel, float max_depth) {
  v1::OpenSessionRequest r;
  r.set_client_name("fuzz");
  auto* c = r.mutable_camera();
  c->set_fx(0.9 * w);
  c->set_fy(0.9 * w);
  c->set_cx(0.5 * (w - 1));
  c->set_cy(0.5 * (h - 1));
  c->set_width(uint32_t(w));
  c->set_height(uint32_t(h));
  r.mutable_map()->set_voxel_size(voxel);
  r.mutable_map()->set_max_depth(max_depth);
  return r;
}

// A PNG signature and an IHDR claiming a huge image (a decompression bomb).
std::string HugePngHeader() {
  std::string png = *service::EncodePng(ImageU8(4, 4));
  // IHDR width/height are bytes 16..23 (big endian).
  const uint32_t side = 100000;
  for (int i = 0; i < 4; ++i) {
    png[size_t(16 + i)] = char((side >> (24 - 8 * i)) & 0xff);
    png[size_t(20 + i)] = char((side >> (24 - 8 * i)) & 0xff);
  }
  return png;
}

}  // namespace

std::map<std::string, std::string> MakeSeeds() {
  std::map<std::string, std::string> s;
  const std::string kf1 = Record(1, Keyframe(1)), kf2 = Record(1, Keyframe(2, 0.02)), kf3 = Record(1, Keyframe(3, 0.04));
  // Valid sessions.
  s["valid_keyframe"] = kf1;
  s["valid_fuse_one"] = kf1 + Record(1, Window({1}));
  s["valid_session"] = kf1 + Record(1, Window({1})) + kf2 + Record(1, Window({1, 2})) + kf3 +
                       Record(1, Window({1, 2, 3})) + Record(1, Marginalized({1})) +
                       Download(v1::DownloadMeshRequest::FORMAT_PLY) + Download(v1::DownloadMeshRequest::FORMAT_DRACO) +
                       Subscribe(0) + Subscribe(1);
  s["valid_open_then_keyframe"] = Record(0, Open(32, 24, 0.02f, 3.0f)) + kf1 + Record(1, Window({1}));
  for (uint32_t steps : {64u, 100u, 1u}) {  // protocol_version: the server's mesh_steps_per_voxel - 1 (fuzz knob)
    v1::OpenSessionRequest o = Open(32, 24, 0.05f, 3.0f);
    o.set_protocol_version(steps - 1 == 0 ? 4096 : steps - 1);
    s["valid_lattice_steps_" + std::to_string(steps)] = Record(0, o) + kf1 + Record(1, Window({1})) + kf2 +
                                                        Record(1, Window({1, 2})) +
                                                        Download(v1::DownloadMeshRequest::FORMAT_DRACO) + Subscribe(0);
  }
  // Malformed keyframes.
  auto bad = [&](const char* name, v1::ClientMessage m) { s[std::string("bad_kf_") + name] = kf1 + Record(1, m) + Record(1, Window({1, 2})); };
  v1::ClientMessage m = Keyframe(2);
  m.mutable_keyframe()->mutable_pose()->set_qx(std::nan(""));
  bad("nan_quaternion", m);
  m = Keyframe(2);
  m.mutable_keyframe()->mutable_pose()->set_qw(7);
  bad("non_unit_quaternion", m);
  m = Keyframe(2);
  m.mutable_keyframe()->mutable_pose()->set_tx(1e300);
  bad("huge_translation", m);
  m = Keyframe(2);
  m.mutable_keyframe()->mutable_image()->set_width(640);
  bad("declared_size", m);
  m = Keyframe(2);
  m.mutable_keyframe()->mutable_image()->set_data(*service::EncodeJpeg(ImageRgb(16, 12)));
  bad("decoded_size", m);
  m = Keyframe(2);
  m.mutable_keyframe()->mutable_image()->set_data("not a jpeg");
  bad("undecodable_jpeg", m);
  m = Keyframe(2);
  m.mutable_keyframe()->mutable_image()->set_codec(v1::EncodedImage::CODEC_PNG);
  bad("jpeg_bytes_as_png", m);
  m = Keyframe(2);
  m.mutable_keyframe()->mutable_image()->set_codec(v1::EncodedImage::Codec(9));
  bad("unknown_codec", m);
  m = Keyframe(2);
  m.mutable_keyframe()->mutable_sensor_depth()->set_png16(PlaneDepthPng(16, 12, 1.0));
  bad("depth_size", m);
  m = Keyframe(2);
  m.mutable_keyframe()->mutable_sensor_depth()->set_scale(-1);
  bad("depth_scale", m);
  m = Keyframe(2);
  m.mutable_keyframe()->mutable_sensor_depth()->set_png16(*service::EncodePng(Gradient()));
  bad("depth_8bit", m);
  m = Keyframe(2);
  m.mutable_keyframe()->set_timestamp(INFINITY);
  bad("timestamp", m);
  bad("duplicate_id", Keyframe(1));
  bad("out_of_order", Keyframe(0));
  // Malformed windows and notices.
  s["bad_window_unknown"] = kf1 + Record(1, Window({1, 5}));
  s["bad_window_order"] = kf1 + kf2 + Record(1, Window({2, 1}));
  s["bad_window_empty"] = kf1 + Record(1, v1::ClientMessage().mutable_window()->New()->SerializeAsString());
  v1::ClientMessage big;
  for (uint64_t i = 1; i <= 40; ++i) SetPose(big.mutable_window()->add_members()->mutable_pose());
  s["bad_window_too_many"] = kf1 + Record(1, big);
  m = Window({1});
  m.mutable_window()->mutable_members(0)->mutable_brightness()->set_a(std::nan(""));
  s["bad_window_brightness"] = kf1 + Record(1, m);
  s["bad_marginalized_unknown"] = kf1 + Record(1, Marginalized({1, 9})) + Record(1, Window({1}));
  s["bad_no_payload"] = Record(1, v1::ClientMessage());
  s["bad_truncated_proto"] = Record(1, Keyframe(1).SerializeAsString().substr(0, 40));
  s["bad_download_format"] = kf1 + Record(1, Window({1})) + Download(v1::DownloadMeshRequest::Format(42));
  s["bad_subscribe_future"] = Subscribe(1000000);
  // Sessions with odd parameters.
  s["open_fine_voxel_far_depth"] = Record(0, Open(32, 24, 1e-3f, 100.0f)) + kf1 + Record(1, Window({1}));
  s["open_large_camera"] = Record(0, Open(8192, 8192, 0.01f, 0)) + kf1;
  v1::OpenSessionRequest nan_open = Open(32, 24, 0.05f, 0);
  nan_open.mutable_camera()->set_fx(std::nan(""));
  s["open_nan_camera"] = Record(0, nan_open) + kf1;
  s["open_negative_voxel"] = Record(0, Open(32, 24, -1.0f, 0)) + kf1;
  // Raw images.
  const std::string jpeg = *service::EncodeJpeg(Gradient());
  const std::string png = *service::EncodePng(Gradient());
  s["image_jpeg"] = Record(4, jpeg);
  s["image_jpeg_truncated"] = Record(4, jpeg.substr(0, jpeg.size() / 2));
  s["image_png"] = Record(4, png);
  s["image_png_truncated"] = Record(4, png.substr(0, png.size() / 3));
  s["image_png16"] = Record(4, PlaneDepthPng(32, 24, 2.0));
  s["image_png_huge_header"] = Record(4, HugePngHeader());
  // Draco block bytes.
  TriangleMesh tri;
  tri.vertices = {{0, 0, 0}, {0.05f, 0, 0}, {0, 0.05f, 0}};
  tri.triangles = {{0, 1, 2}};
  const std::string draco = *mesh::EncodeMesh(tri, mesh::CodecOptionsForVoxel(0.05));
  s["draco_block"] = Record(5, draco);
  s["draco_truncated"] = Record(5, draco.substr(0, draco.size() / 2));
  s["draco_garbage"] = Record(5, "DRACO\x02\x02\x01\x01\x00\x00\xff\xff\xff\xff");
  // Session ids.
  s["id_valid"] = Record(6, "0123456789abcdef");
  s["id_path"] = Record(6, "../../etc/passwd");
  s["id_long"] = Record(6, std::string(65, 'a'));
  return s;
}

}  // namespace tandem::fuzz
