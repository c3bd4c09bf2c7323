#include "service_test_utils.h"

#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <condition_variable>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <mutex>
#include <thread>

#include <gtest/gtest.h>

#include "tandem/common/io.h"
#include "tandem/mesh/mesh_codec.h"
#include "tandem/render/trajectory.h"
#include "tandem/service/image_codec.h"

namespace tandem::service::testing {

Sequence MakeSequence(uint64_t seed, int num_keyframes, int stride) {
  Sequence seq;
  auto scene = render::GenerateScene({}, seed);
  EXPECT_TRUE(scene.ok());
  seq.scene = std::make_unique<render::Scene>(std::move(*scene));
  render::TrajectoryOptions topt;
  topt.num_frames = num_keyframes * stride;
  auto poses = render::GenerateTrajectory(*seq.scene, topt, seed);
  EXPECT_TRUE(poses.ok());
  seq.camera = render::DefaultCamera().Resized(320, 240);
  render::RenderOptions ro;
  ro.num_threads = 1;
  render::Renderer renderer(*seq.scene, seq.camera, ro);
  for (int i = 0; i < num_keyframes; ++i) {
    seq.poses.push_back((*poses)[size_t(i * stride)]);
    seq.frames.push_back(renderer.Render(seq.poses.back()));
  }
  return seq;
}

v1::CameraIntrinsics CameraProto(const PinholeCamera& K) {
  v1::CameraIntrinsics c;
  c.set_fx(K.fx);
  c.set_fy(K.fy);
  c.set_cx(K.cx);
  c.set_cy(K.cy);
  c.set_width(uint32_t(K.width));
  c.set_height(uint32_t(K.height));
  return c;
}

namespace {
void SetPose(const SE3& T, v1::Pose* p) {
  p->set_tx(T.translation().x());
  p->set_ty(T.translation().y());
  p->set_tz(T.translation().z());
  p->set_qx(T.quaternion().x());
  p->set_qy(T.quaternion().y());
  p->set_qz(T.quaternion().z());
  p->set_qw(T.quaternion().w());
}
}  // namespace

v1::ClientMessage KeyframeMessage(const Sequence& seq, size_t i, uint64_t id, bool with_depth) {
  v1::ClientMessage m;
  v1::Keyframe* kf = m.mutable_keyframe();
  kf->set_id(id);
  kf->set_timestamp(double(i) / 30.0);
  auto jpeg = EncodeJpeg(seq.frames[i].rgb, 90);
  EXPECT_TRUE(jpeg.ok());
  kf->mutable_image()->set_codec(v1::EncodedImage::CODEC_JPEG);
  kf->mutable_image()->set_data(*jpeg);
  kf->mutable_image()->set_width(uint32_t(seq.camera.width));
  kf->mutable_image()->set_height(uint32_t(seq.camera.height));
  SetPose(seq.poses[i], kf->mutable_pose());
  if (with_depth) {
    auto png = EncodePng16(DepthToU16(seq.frames[i].depth, 5000.0));
    EXPECT_TRUE(png.ok());
    kf->mutable_sensor_depth()->set_png16(*png);
    kf->mutable_sensor_depth()->set_scale(5000.0);
    kf->mutable_sensor_depth()->set_width(uint32_t(seq.camera.width));
    kf->mutable_sensor_depth()->set_height(uint32_t(seq.camera.height));
  }
  return m;
}

v1::ClientMessage WindowMessage(const Sequence& seq, size_t first, size_t last) {
  v1::ClientMessage m;
  for (size_t k = first; k <= last; ++k) {
    auto* member = m.mutable_window()->add_members();
    member->set_keyframe_id(k + 1);
    SetPose(seq.poses[k], member->mutable_pose());
  }
  return m;
}

std::vector<v1::ClientMessage> SessionMessages(const Sequence& seq) {
  std::vector<v1::ClientMessage> out;
  for (size_t i = 0; i < seq.frames.size(); ++i) {
    out.push_back(KeyframeMessage(seq, i, i + 1));
    const size_t first = i >= 6 ? i - 6 : 0;
    out.push_back(WindowMessage(seq, first, i));
    if (i >= 7) {
      v1::ClientMessage marg;
      marg.mutable_marginalized()->add_keyframe_ids(i - 7 + 1);
      out.push_back(marg);
    }
  }
  return out;
}

std::unique_ptr<v1::Mapping::Stub> Connect(int port) {
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(256 << 20);
  auto channel = grpc::CreateCustomChannel("127.0.0.1:" + std::to_string(port), grpc::InsecureChannelCredentials(), args);
  return v1::Mapping::NewStub(channel);
}

void SetToken(grpc::ClientContext* ctx, const std::string& token) { ctx->AddMetadata("tandem-session-token", token); }

const v1::KeyframeStatus* TrackResult::Last(uint64_t id, v1::KeyframeStatus::Code code) const {
  const v1::KeyframeStatus* found = nullptr;
  for (const auto& s : statuses) {
    if (s.keyframe_id() == id && s.code() == code) found = &s;
  }
  return found;
}

std::unique_ptr<TrackStream> OpenTrack(v1::Mapping::Stub* stub, grpc::ClientContext* ctx,
                                       const std::string& session_id, const std::string& token, bool* first_written) {
  if (!token.empty()) SetToken(ctx, token);
  std::unique_ptr<TrackStream> stream = stub->Track(ctx);
  *first_written = true;
  if (!session_id.empty()) {
    v1::ClientMessage first;
    first.set_session_id(session_id);
    *first_written = stream->Write(first);
  }
  return stream;
}

TrackResult RunTrack(v1::Mapping::Stub* stub, const std::string& session_id, const std::string& token,
                     const std::vector<v1::ClientMessage>& messages, bool paced) {
  TrackResult result;
  std::mutex mutex;
  std::condition_variable cv;
  std::map<uint64_t, size_t> map_answers;  // non-RECEIVED statuses per keyframe id
  bool ended = false;
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
  bool ok = true;
  auto stream = OpenTrack(stub, &ctx, session_id, token, &ok);
  std::thread reader([&] {
    v1::ServerMessage m;
    while (stream->Read(&m)) {
      std::lock_guard<std::mutex> lock(mutex);
      if (m.has_status()) {
        result.statuses.push_back(m.status());
        if (m.status().code() != v1::KeyframeStatus::CODE_RECEIVED) ++map_answers[m.status().keyframe_id()];
      }
      if (m.has_rendered_depth()) result.depths.push_back(m.rendered_depth());
      cv.notify_all();
    }
    std::lock_guard<std::mutex> lock(mutex);
    ended = true;
    cv.notify_all();
  });
  for (const auto& m : messages) {
    if (!ok) break;
    // A window is answered by a status of its reference (the second-newest
    // member); statuses of other keyframes (an earlier reference fused
    // later) do not count.
    const int n = m.has_window() ? m.window().members_size() : 0;
    const uint64_t ref = n >= 2 ? m.window().members(n - 2).keyframe_id() : n == 1 ? m.window().members(0).keyframe_id() : 0;
    size_t answered_before = 0;
    if (paced && n > 0) {
      std::lock_guard<std::mutex> lock(mutex);
      answered_before = map_answers[ref];
    }
    ok = stream->Write(m);
    if (paced && n > 0) {
      std::unique_lock<std::mutex> lock(mutex);
      cv.wait(lock, [&] { return ended || map_answers[ref] > answered_before; });
    }
  }
  stream->WritesDone();
  reader.join();
  result.status = stream->Finish();
  return result;
}

v1::SessionInfo DescribeSession(v1::Mapping::Stub* stub, const std::string& session_id, const std::string& token) {
  grpc::ClientContext ctx;
  SetToken(&ctx, token);
  v1::SessionRef ref;
  ref.set_session_id(session_id);
  v1::SessionInfo info;
  const grpc::Status st = stub->DescribeSession(&ctx, ref, &info);
  EXPECT_TRUE(st.ok()) << "DescribeSession " << session_id << ": " << st.error_message();
  return info;
}

grpc::Status CloseSession(v1::Mapping::Stub* stub, const std::string& session_id, const std::string& token,
                          bool discard, v1::CloseSessionResponse* resp) {
  grpc::ClientContext ctx;
  if (!token.empty()) SetToken(&ctx, token);
  v1::CloseSessionRequest req;
  req.set_session_id(session_id);
  req.set_discard(discard);
  v1::CloseSessionResponse ignored;
  return stub->CloseSession(&ctx, req, resp ? resp : &ignored);
}

Snapshot TakeSnapshot(v1::Mapping::Stub* stub, const std::string& session_id, const std::string& token) {
  Snapshot snap;
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(30));
  if (!token.empty()) SetToken(&ctx, token);
  v1::SubscribeMeshRequest req;
  req.set_session_id(session_id);
  auto reader = stub->SubscribeMesh(&ctx, req);
  v1::MeshUpdate u;
  bool complete = false;
  while (reader->Read(&u)) {
    ++snap.messages;
    EXPECT_TRUE(u.snapshot());
    for (const auto& b : u.blocks()) snap.blocks[{b.index().x(), b.index().y(), b.index().z()}] = b.draco();
    snap.generation = u.generation();
    if (u.last_of_snapshot()) {
      complete = true;
      break;
    }
  }
  if (complete) ctx.TryCancel();  // the stream goes on with deltas
  grpc::Status st = reader->Finish();
  snap.status = complete ? grpc::Status::OK : st;
  return snap;
}

TriangleMesh DecodeSnapshot(const Snapshot& snapshot, double voxel_size) {
  TriangleMesh all;
  const auto opt = mesh::CodecOptionsForVoxel(voxel_size);
  for (const auto& [index, bytes] : snapshot.blocks) {
    auto m = mesh::DecodeMesh(bytes, opt);
    EXPECT_TRUE(m.ok()) << m.status().ToString();
    if (m.ok()) all.Append(*m);
  }
  return all;
}

std::string ServerProcess::Log() const {
  auto text = ReadFile(log_path);
  return text.ok() ? *text : "";
}

bool ServerProcess::Alive() const {
  if (pid <= 0) return false;
  int status = 0;
  return waitpid(pid, &status, WNOHANG) == 0;
}

int ServerProcess::Terminate() {
  if (pid <= 0) return -1;
  kill(pid, SIGTERM);
  int status = 0;
  waitpid(pid, &status, 0);
  pid = -1;
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

ServerProcess LaunchServer(const std::string& exe, const std::string& store, const std::string& config_yaml,
                           const std::vector<std::string>& extra_args) {
  ServerProcess p;
  const std::string base = store + "_server";
  p.log_path = base + ".log";
  std::string config;
  if (!config_yaml.empty()) {
    config = base + ".yaml";
    EXPECT_TRUE(WriteFile(config, config_yaml).ok());
  }
  // The argument vector is built before fork(): the child only calls
  // async-signal-safe functions until execv.
  std::vector<std::string> args = {exe, "--listen", "127.0.0.1:0", "--store", store};
  if (!config.empty()) args.insert(args.end(), {"--config", config});
  args.insert(args.end(), extra_args.begin(), extra_args.end());
  std::vector<char*> argv;
  for (std::string& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  int out[2];
  EXPECT_EQ(pipe(out), 0);
  p.pid = fork();
  if (p.pid == 0) {
    dup2(out[1], STDOUT_FILENO);
    close(out[0]);
    close(out[1]);
    FILE* err = std::freopen(p.log_path.c_str(), "w", stderr);
    (void)err;
    execv(exe.c_str(), argv.data());
    _exit(127);
  }
  close(out[1]);
  FILE* f = fdopen(out[0], "r");
  char line[256];
  while (f && std::fgets(line, sizeof line, f)) {
    if (std::sscanf(line, "tandem_server: serving on port %d", &p.port) == 1) break;
  }
  if (f) std::fclose(f);
  return p;
}

std::unique_ptr<v1::Mapping::Stub> ConnectTls(int port, const std::string& ca_pem, const std::string& cert_pem,
                                              const std::string& key_pem) {
  grpc::SslCredentialsOptions o;
  o.pem_root_certs = ca_pem;
  o.pem_cert_chain = cert_pem;
  o.pem_private_key = key_pem;
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(256 << 20);
  return v1::Mapping::NewStub(
      grpc::CreateCustomChannel("127.0.0.1:" + std::to_string(port), grpc::SslCredentials(o), args));
}

TestPki MakeTestPki(const std::string& dir, std::string* why) {
  TestPki pki;
  if (std::system("openssl version > /dev/null 2>&1") != 0) {
    *why = "the openssl command is not installed (deploy/install-deps.sh installs it)";
    return pki;
  }
  std::filesystem::create_directories(dir);
  const std::string d = dir + "/";
  const std::string ext = d + "server.ext";
  EXPECT_TRUE(WriteFile(ext, "subjectAltName = IP:127.0.0.1, DNS:localhost\nextendedKeyUsage = serverAuth\n").ok());
  EXPECT_TRUE(WriteFile(d + "client.ext", "extendedKeyUsage = clientAuth\n").ok());
  const std::string q = " > " + d + "openssl.log 2>&1";
  const std::string cmds[] = {
      "openssl req -x509 -newkey rsa:2048 -nodes -days 2 -subj /CN=tandem-test-ca -keyout " + d + "ca.key -out " + d +
          "ca.pem",
      "openssl req -x509 -newkey rsa:2048 -nodes -days 2 -subj /CN=tandem-other-ca -keyout " + d + "other.key -out " +
          d + "other.pem",
      "openssl req -newkey rsa:2048 -nodes -subj /CN=localhost -keyout " + d + "server.key -out " + d + "server.csr",
      "openssl x509 -req -in " + d + "server.csr -CA " + d + "ca.pem -CAkey " + d + "ca.key -CAcreateserial -days 2 " +
          "-extfile " + ext + " -out " + d + "server.pem",
      "openssl req -newkey rsa:2048 -nodes -subj /CN=tandem-test-client -keyout " + d + "client.key -out " + d +
          "client.csr",
      "openssl x509 -req -in " + d + "client.csr -CA " + d + "ca.pem -CAkey " + d + "ca.key -CAcreateserial -days 2 " +
          "-extfile " + d + "client.ext -out " + d + "client.pem",
  };
  for (const std::string& c : cmds) {
    if (std::system((c + q).c_str()) != 0) {
      auto log = ReadFile(d + "openssl.log");
      *why = "openssl failed: " + c + ": " + (log.ok() ? *log : "");
      return pki;
    }
  }
  pki.dir = dir;
  pki.ca_cert = d + "ca.pem";
  pki.server_cert = d + "server.pem";
  pki.server_key = d + "server.key";
  pki.other_ca_cert = d + "other.pem";
  pki.client_cert = d + "client.pem";
  pki.client_key = d + "client.key";
  return pki;
}

}  // namespace tandem::service::testing
