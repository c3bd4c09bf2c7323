// tandem_client: runs the client VO over a dataset or a live camera and
// streams it to a tandem_server session (keyframes, window poses,
// marginalisation notices; rendered depth comes back into the VO). Writes
// the frame trajectory.
#include <atomic>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "tandem/common/io.h"
#ifdef TANDEM_HAVE_LIVE_CAMERA
#include "tandem/dataset/live_camera.h"
#endif
#include "tandem/net/mapping_client.h"
#include "tandem/net/vo_link.h"
#include "vo_app_common.h"

using namespace tandem;

namespace {

void Usage() {
  std::fprintf(
      stderr,
      "usage: tandem_client --server HOST:PORT (--dataset DIR | --camera INDEX|URL|FILE --camera-calib FILE)\n"
      "                     [--config configs/client/vo.yaml] [--send-depth]\n"
      "                     [--out traj.txt] [--session-file FILE] [--keyframes-out FILE] [--depth-mode M]\n"
      "                     [--voxel-size V] [--real-time] [--first N] [--last N] [--rates-every S]\n"
      "                     [--finish-timeout S] [--quiet] [--camera-size WxH] [--camera-fps F]\n"
      "                     [--tls-ca FILE [--tls-cert FILE --tls-key FILE] [--tls-server-name NAME]]\n"
      "  --server         the tandem_server to stream to\n"
      "  --dataset        EuRoC / TUM RGB-D / synthetic folder\n"
      "  --camera         a live source instead of a dataset (OpenCV VideoCapture): a device index (0, 1, ...),\n"
      "                   a stream URL or a video file. The VO runs in real-time mode: when it is slower than\n"
      "                   the camera, frames are dropped (only the newest is kept), never queued. Stops at the\n"
      "                   end of the stream, at --last N frames, or on SIGINT/SIGTERM.\n"
      "  --camera-calib   the camera's calibration, EuRoC/Kalibr sensor.yaml keys: resolution [w, h],\n"
      "                   intrinsics [fu, fv, cu, cv], camera_model pinhole, distortion_model\n"
      "                   (radial-tangential | equidistant | none), distortion_coefficients. Frames are\n"
      "                   undistorted to a pinhole camera as the EuRoC reader does (largest valid crop)\n"
      "  --camera-size    size of the undistorted frames the VO gets (default: the calibration's resolution)\n"
      "  --camera-fps     video files: deliver frames at this rate, as a camera would (default: the rate the\n"
      "                   file reports; 0 = as fast as they decode)\n"
      "  --send-depth     send the dataset's depth with every keyframe (rescaled to VO scale), for a server\n"
      "                   with depth_source: sensor; a cva_mvsnet server predicts depth from the images and\n"
      "                   the mean sparse VO depth every keyframe carries.\n"
      "  --out            frame trajectory (TUM format, VO scale)\n"
      "  --session-file   keeps the session id and tokens: created on first run, resumed when it exists\n"
      "                   (a restarted client replays the dataset and sends only what the server lacks);\n"
      "                   the session of map N (after a VO reset, below) is kept in FILE-N likewise\n"
      "  --keyframes-out  the keyframe ids of this run, one per line\n"
      "  --depth-mode     sparse | combined | dense: how the tracker uses the rendered depth coming back\n"
      "  --voxel-size     the session's TSDF voxel in VO units (0 = server default)\n"
      "  --rates-every    seconds between rate lines on stderr (0 = none; default 1); they count keyframes\n"
      "                   the server refused for now (its byte-rate limit) and the client retried\n"
      "  --tls-ca         connect with TLS: the CA that signed the server's certificate (else insecure)\n"
      "  --tls-cert/--tls-key  client certificate + key, for a server that requires them (tls.client_ca_file)\n"
      "  --tls-server-name the name in the server's certificate, when it is not the --server host\n"
      "Connection: a dropped stream or a restarted server is resumed with back-off (same session; what the\n"
      "server did not acknowledge is resent). A keyframe over the session's byte rate is kept and resent\n"
      "after a growing back-off, never dropped; one the server rejects as bad input is reported once.\n"
      "VO reset: when tracking is lost the VO re-initialises a new map in a new, unrelated frame and scale.\n"
      "Its keyframes go to a NEW session, named \"<client name>-N\" for map N = 2, 3, ...: the previous\n"
      "session is finished (all its keyframes acknowledged and answered), saved on the server and left\n"
      "open for its viewers until the server closes it when idle; its map is never mixed with the new one.\n"
      "Each new session is printed (\"new map after a VO reset: session ID ...\"); --out holds the frames of\n"
      "all maps, each in its own frame.\n");
}

std::atomic<bool> g_stop{false};
void OnSignal(int) { g_stop = true; }

struct CameraArgs {
  std::string source, calib_file;
  int width = 0, height = 0;
  double fps = -1;  // < 0: files at their own rate
};

// The live source: calibration first (so that a missing one is reported
// without touching the camera), then the stream.
StatusOr<std::unique_ptr<FrameSource>> OpenCameraSource(const CameraArgs& a) {
#ifdef TANDEM_HAVE_LIVE_CAMERA
  if (a.calib_file.empty()) {
    return InvalidArgument("--camera needs --camera-calib FILE (EuRoC sensor.yaml: resolution, intrinsics, "
                           "distortion_model, distortion_coefficients)");
  }
  auto calib = ReadEurocSensorYaml(a.calib_file);
  if (!calib.ok()) return InvalidArgument("--camera-calib: " + calib.status().message());
  LiveCameraOptions o;
  o.source = a.source;
  o.calibration = calib->camera;
  o.width = a.width;
  o.height = a.height;
  o.keep_all_frames = false;
  std::error_code ec;
  const bool is_file = std::filesystem::is_regular_file(a.source, ec);
  o.playback_fps = is_file ? a.fps : (a.fps > 0 ? a.fps : 0);
  TANDEM_ASSIGN_OR_RETURN(std::unique_ptr<LiveCamera> cam, LiveCamera::Open(o));
  return std::unique_ptr<FrameSource>(std::move(cam));
#else
  (void)a;
  return Status(StatusCode::kUnimplemented, "this build has no live camera (tandem_dataset_live needs OpenCV's videoio)");
#endif
}

size_t CameraDroppedFrames(const FrameSource* source) {
#ifdef TANDEM_HAVE_LIVE_CAMERA
  if (auto* cam = dynamic_cast<const LiveCamera*>(source)) return cam->dropped_frames();
#endif
  (void)source;
  return 0;
}

StatusOr<net::SessionCredentials> ReadSessionFile(const std::string& path) {
  TANDEM_ASSIGN_OR_RETURN(std::string text, ReadFile(path));
  std::istringstream in(text);
  net::SessionCredentials c;
  std::string key, value;
  while (in >> key >> value) {
    if (key == "session_id") c.session_id = value;
    else if (key == "token") c.token = value;
    else if (key == "viewer_token") c.viewer_token = value;
  }
  if (c.session_id.empty() || c.token.empty()) return DataLoss(path + ": needs session_id and token lines");
  return c;
}

Status WriteSessionFile(const std::string& path, const net::SessionCredentials& c) {
  const std::string tmp = path + ".tmp";
  TANDEM_RETURN_IF_ERROR(WriteFile(tmp, "session_id " + c.session_id + "\ntoken " + c.token + "\nviewer_token " +
                                            c.viewer_token + "\n"));
  std::error_code ec;
  std::filesystem::rename(tmp, path, ec);
  if (ec) return InvalidArgument("cannot write " + path + ": " + ec.message());
  return Status::Ok();
}

void PrintRates(const net::ClientStats& s, const net::ClientStats& prev, size_t frames, size_t prev_frames,
                double dt, double t) {
  std::string retries;
  if (s.keyframe_refusals > 0) {
    char buf[96];
    std::snprintf(buf, sizeof buf, "  retries %llu (+%llu, back-off %.2f s)",
                  static_cast<unsigned long long>(s.keyframe_refusals),
                  static_cast<unsigned long long>(s.keyframe_refusals - prev.keyframe_refusals), s.retry_delay_s_last);
    retries = buf;
  }
  std::fprintf(stderr,
               "[%6.1fs] %5.1f frames/s  %4.1f keyframes/s  depth rtt %5.0f ms (mean %5.0f)  up %s/s  down %s/s  "
               "acked %llu/%llu  fused %llu%s  %s%s%s\n",
               t, double(frames - prev_frames) / dt, double(s.keyframes_added - prev.keyframes_added) / dt,
               s.depth_rtt_ms_last, s.depth_rtt_ms_mean, net::HumanBytes(double(s.bytes_up - prev.bytes_up) / dt).c_str(),
               net::HumanBytes(double(s.bytes_down - prev.bytes_down) / dt).c_str(),
               static_cast<unsigned long long>(s.keyframes_acknowledged + s.keyframes_already_stored),
               static_cast<unsigned long long>(s.keyframes_added + s.keyframes_already_stored),
               static_cast<unsigned long long>(s.fused), retries.c_str(), s.connected ? "connected" : "DISCONNECTED",
               s.reconnects ? (" (reconnects " + std::to_string(s.reconnects) + ")").c_str() : "",
               s.sessions > 1 ? ("  session " + std::to_string(s.sessions)).c_str() : "");
}

}  // namespace

int main(int argc, char** argv) {
  std::string server, dataset_dir, config, out, session_file, kf_out, depth_mode;
  bool send_depth = false, real_time = false, quiet = false;
  double voxel = 0, rates_every = 1.0, finish_timeout = 60;
  size_t first = 0, last = SIZE_MAX;
  CameraArgs camera;
  net::ChannelSecurity security;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "tandem_client: %s needs a value\n", a.c_str());
        std::exit(2);
      }
      return argv[++i];
    };
    try {
      if (a == "--server") server = next();
      else if (a == "--dataset") dataset_dir = next();
      else if (a == "--camera") camera.source = next();
      else if (a == "--camera-calib") camera.calib_file = next();
      else if (a == "--camera-fps") camera.fps = std::stod(next());
      else if (a == "--camera-size") {
        const std::string v = next();
        char x = 0, rest = 0;
        if (std::sscanf(v.c_str(), "%d%c%d%c", &camera.width, &x, &camera.height, &rest) != 3 || x != 'x' ||
            camera.width <= 0 || camera.height <= 0) {
          throw std::invalid_argument(v);
        }
      }
      else if (a == "--config") config = next();
      else if (a == "--out") out = next();
      else if (a == "--session-file") session_file = next();
      else if (a == "--keyframes-out") kf_out = next();
      else if (a == "--depth-mode") depth_mode = next();
      else if (a == "--tls-ca") security.ca_file = next();
      else if (a == "--tls-cert") security.cert_file = next();
      else if (a == "--tls-key") security.key_file = next();
      else if (a == "--tls-server-name") security.server_name = next();
      else if (a == "--send-depth") send_depth = true;
      else if (a == "--real-time") real_time = true;
      else if (a == "--quiet") quiet = true;
      else if (a == "--voxel-size") voxel = std::stod(next());
      else if (a == "--rates-every") rates_every = std::stod(next());
      else if (a == "--finish-timeout") finish_timeout = std::stod(next());
      else if (a == "--first") first = std::stoul(next());
      else if (a == "--last") last = std::stoul(next());
      else if (a == "--help" || a == "-h") {
        Usage();
        return 0;
      } else {
        std::fprintf(stderr, "tandem_client: unknown argument %s\n", a.c_str());
        Usage();
        return 2;
      }
    } catch (const std::exception&) {
      std::fprintf(stderr, "tandem_client: bad value for %s\n", a.c_str());
      return 2;
    }
  }
  if (server.empty() || dataset_dir.empty() == camera.source.empty()) {
    if (!dataset_dir.empty()) std::fprintf(stderr, "tandem_client: --dataset and --camera exclude each other\n");
    Usage();
    return 2;
  }
  const bool live = !camera.source.empty();
  if (!live && (!camera.calib_file.empty() || camera.width > 0 || camera.fps >= 0)) {
    std::fprintf(stderr, "tandem_client: --camera-calib, --camera-size and --camera-fps need --camera\n");
    return 2;
  }
  if (live && send_depth) {
    std::fprintf(stderr, "tandem_client: --send-depth needs a dataset with depth; a camera has none\n");
    return 2;
  }
  if (live && first > 0) {
    std::fprintf(stderr, "tandem_client: --first applies to datasets (a camera starts now)\n");
    return 2;
  }
  auto cfg = vo::app::LoadRunConfig(config);
  if (!cfg.ok()) {
    std::fprintf(stderr, "tandem_client: %s\n", cfg.status().ToString().c_str());
    return 2;
  }
  if (!depth_mode.empty()) {
    auto m = vo::ParseDepthMode(depth_mode);
    if (!m.ok()) {
      std::fprintf(stderr, "tandem_client: --depth-mode: %s\n", m.status().message().c_str());
      return 2;
    }
    cfg->vo.depth_mode = *m;
  }
  // A live source cannot wait for the VO: real time, frames dropped.
  if (real_time || live) cfg->vo.real_time = true;
  if (quiet) cfg->vo.verbose = false;
  std::unique_ptr<FrameSource> source;
  if (live) {
    auto cam = OpenCameraSource(camera);
    if (!cam.ok()) {
      std::fprintf(stderr, "tandem_client: %s\n", cam.status().ToString().c_str());
      return 2;
    }
    source = std::move(*cam);
    std::printf("camera %s: %dx%d undistorted, VO in real-time mode\n", camera.source.c_str(),
                source->camera().width, source->camera().height);
  } else {
    auto ds = OpenDataset(dataset_dir);
    if (!ds.ok()) {
      std::fprintf(stderr, "tandem_client: %s\n", ds.status().ToString().c_str());
      return 2;
    }
    std::shared_ptr<const Dataset> dataset(std::move(*ds));
    source = MakeDatasetSource(dataset, first, last);
  }
  const PinholeCamera K = source->camera();
  auto calib = vo::app::MakeCalibration(*cfg, K, source->rectifier());
  if (!calib.ok()) {
    std::fprintf(stderr, "tandem_client: %s\n", calib.status().ToString().c_str());
    return 2;
  }
  auto vo_or = vo::VisualOdometry::Create(K, cfg->vo, *calib);
  if (!vo_or.ok()) {
    std::fprintf(stderr, "tandem_client: %s\n", vo_or.status().ToString().c_str());
    return 2;
  }
  std::unique_ptr<vo::VisualOdometry> vo = std::move(*vo_or);

  net::ClientOptions co;
  co.server_address = server;
  co.voxel_size = voxel;
  co.security = security;
  std::printf("connecting to %s: %s\n", server.c_str(), security.Describe().c_str());
  co.client_name = "tandem_client " + (live ? "camera " + camera.source
                                            : std::filesystem::path(dataset_dir).filename().string());
  auto client_or = net::MappingClient::Create(co, K);
  if (!client_or.ok()) {
    std::fprintf(stderr, "tandem_client: %s\n", client_or.status().ToString().c_str());
    return 2;
  }
  std::unique_ptr<net::MappingClient> client = std::move(*client_or);
  Status opened;
  bool resumed = false;
  if (!session_file.empty() && std::filesystem::exists(session_file)) {
    auto saved = ReadSessionFile(session_file);
    if (!saved.ok()) {
      std::fprintf(stderr, "tandem_client: %s\n", saved.status().ToString().c_str());
      return 2;
    }
    opened = client->Open(&*saved);
    resumed = true;
  } else {
    opened = client->Open();
  }
  if (!opened.ok()) {
    std::fprintf(stderr, "tandem_client: %s\n", opened.ToString().c_str());
    return 1;
  }
  const net::SessionCredentials creds = client->credentials();
  if (!session_file.empty()) {
    Status w = WriteSessionFile(session_file, creds);
    if (!w.ok()) std::fprintf(stderr, "tandem_client: %s\n", w.ToString().c_str());
    client->SetCredentialsCallback([session_file](const net::SessionCredentials& c) {
      (void)WriteSessionFile(session_file, c);
    });
  }
  std::printf("session %s %s (viewer token %s)%s\n", creds.session_id.c_str(), resumed ? "resumed" : "opened",
              creds.viewer_token.c_str(),
              resumed ? (", server holds " + std::to_string(client->acknowledged_at_open().size()) + " keyframes").c_str()
                      : "");
  std::fflush(stdout);

  // Once per thing worth knowing (on the client's stream threads).
  std::atomic<bool> retry_reported{false};
  client->SetEventCallback([&retry_reported](const net::ClientEvent& e) {
    using Kind = net::ClientEvent::Kind;
    switch (e.kind) {
      case Kind::kKeyframeRejected:
        std::fprintf(stderr, "tandem_client: keyframe %llu rejected by the server (not resent): %s\n",
                     static_cast<unsigned long long>(e.keyframe_id), e.message.c_str());
        break;
      case Kind::kKeyframeRetry:
        if (!retry_reported.exchange(true) || e.attempt == 10) {
          std::fprintf(stderr,
                       "tandem_client: keyframe %llu refused for now (%d time%s): %s; kept, resent after %.2f s "
                       "(the rates line counts retries)\n",
                       static_cast<unsigned long long>(e.keyframe_id), e.attempt, e.attempt == 1 ? "" : "s",
                       e.message.c_str(), e.delay_s);
        }
        break;
      case Kind::kWindowRetry:
        if (!retry_reported.exchange(true)) {
          std::fprintf(stderr, "tandem_client: window (reference keyframe %llu) refused for now: %s; resent after %.2f s\n",
                       static_cast<unsigned long long>(e.keyframe_id), e.message.c_str(), e.delay_s);
        }
        break;
      case Kind::kSessionSaved:
        std::printf("session %s finished and saved: %s\n", e.session.session_id.c_str(), e.message.c_str());
        std::fflush(stdout);
        break;
      case Kind::kSessionStarted:
        std::printf("new map after a VO reset: session %s \"%s\" (viewer token %s)\n", e.session.session_id.c_str(),
                    e.message.c_str(), e.session.viewer_token.c_str());
        std::fflush(stdout);
        break;
    }
  });

  auto frames = std::make_shared<net::RecentFrames>(64);
  std::mutex ids_mutex;
  std::vector<uint64_t> kf_ids;
  net::VoLinkOptions link;
  link.send_sensor_depth = send_depth;
  link.on_keyframe = [&](uint64_t id) {
    std::lock_guard<std::mutex> lock(ids_mutex);
    kf_ids.push_back(id);
  };
  if (!session_file.empty()) {
    // Map N's session in FILE-N: a restarted client replaying the dataset
    // resumes each map's session when its VO resets at the same place.
    link.next_session = [session_file](int map_number) {
      net::NextSession next;
      const std::string path = session_file + "-" + std::to_string(map_number);
      if (std::filesystem::exists(path)) {
        auto saved = ReadSessionFile(path);
        if (saved.ok()) next.resume = *saved;
        else std::fprintf(stderr, "tandem_client: %s (a new session instead)\n", saved.status().ToString().c_str());
      }
      next.on_credentials = [path](const net::SessionCredentials& c) {
        Status w = WriteSessionFile(path, c);
        if (!w.ok()) std::fprintf(stderr, "tandem_client: %s\n", w.ToString().c_str());
      };
      return next;
    };
  }
  net::LinkVisualOdometry(vo.get(), client.get(), frames, link);
  client->Start();

  std::signal(SIGINT, OnSignal);
  std::signal(SIGTERM, OnSignal);
  const auto t0 = std::chrono::steady_clock::now();
  auto last_print = t0;
  net::ClientStats prev = client->stats();
  size_t fed = 0, prev_fed = 0;
  bool missing_depth_warned = false;
  Frame frame;
  while (!g_stop && (!live || fed < last)) {
    auto more = source->Next(&frame);
    if (!more.ok()) {
      std::fprintf(stderr, "tandem_client: %s\n", more.status().ToString().c_str());
      return 1;
    }
    if (!*more) break;
    Frame* f = &frame;
    const size_t i = f->index;
    if (send_depth && f->depth.empty() && !missing_depth_warned) {
      std::fprintf(stderr, "tandem_client: --send-depth, but frame %zu has no depth\n", i);
      missing_depth_warned = true;
    }
    frames->Put(i, std::make_shared<const ImageRgb>(std::move(f->rgb)),
                f->depth.empty() ? nullptr : std::make_shared<const DepthMap>(std::move(f->depth)));
    vo->AddFrame(f->gray, f->timestamp, cfg->use_exposure ? f->exposure : 0.0, i);
    ++fed;
    const auto now = std::chrono::steady_clock::now();
    const double dt = std::chrono::duration<double>(now - last_print).count();
    if (rates_every > 0 && dt >= rates_every) {
      const net::ClientStats s = client->stats();
      PrintRates(s, prev, fed, prev_fed, dt, std::chrono::duration<double>(now - t0).count());
      prev = s;
      prev_fed = fed;
      last_print = now;
    }
  }
  vo->Finish();
  const double vo_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  Status finished = client->Finish(finish_timeout);
  const double total_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const net::ClientStats s = client->stats();
  int rc = 0;
  if (!out.empty()) {
    Status w = WriteTumTrajectory(out, vo->FrameTrajectory());
    if (!w.ok()) {
      std::fprintf(stderr, "tandem_client: %s\n", w.ToString().c_str());
      rc = 1;
    }
  }
  if (!kf_out.empty()) {
    std::ostringstream text;
    for (uint64_t id : kf_ids) text << id << "\n";
    Status w = WriteFile(kf_out, text.str());
    if (!w.ok()) rc = 1;
  }
  std::printf("frames %zu in %.1f s (%.1f frames/s); keyframes %llu new + %llu already stored, acknowledged %llu, "
              "resent %llu, rejected %llu, dropped %llu; retries %llu (longest back-off %.2f s); windows %llu "
              "(coalesced %llu), fused %llu, skipped %llu; final status %llu of %llu keyframes; depths %llu, rtt mean "
              "%.0f ms; up %s (%s/s), down %s (%s/s); reconnects %llu; sessions %llu\n",
              fed, vo_s, double(fed) / vo_s, static_cast<unsigned long long>(s.keyframes_added),
              static_cast<unsigned long long>(s.keyframes_already_stored),
              static_cast<unsigned long long>(s.keyframes_acknowledged),
              static_cast<unsigned long long>(s.keyframes_resent), static_cast<unsigned long long>(s.keyframes_rejected),
              static_cast<unsigned long long>(s.keyframes_dropped),
              static_cast<unsigned long long>(s.keyframes_retried), s.retry_delay_s_max,
              static_cast<unsigned long long>(s.windows_added),
              static_cast<unsigned long long>(s.windows_coalesced), static_cast<unsigned long long>(s.fused),
              static_cast<unsigned long long>(s.skipped),
              static_cast<unsigned long long>(s.keyframes_with_final_status),
              static_cast<unsigned long long>(s.keyframes_added + s.keyframes_already_stored),
              static_cast<unsigned long long>(s.depths_received),
              s.depth_rtt_ms_mean, net::HumanBytes(double(s.bytes_up)).c_str(),
              net::HumanBytes(double(s.bytes_up) / total_s).c_str(), net::HumanBytes(double(s.bytes_down)).c_str(),
              net::HumanBytes(double(s.bytes_down) / total_s).c_str(), static_cast<unsigned long long>(s.reconnects),
              static_cast<unsigned long long>(s.sessions));
  if (live) {
    const vo::VoStats vs = vo->stats();
    std::printf("camera: %zu frames to the VO, %zu dropped by the camera source and %zu by the VO (slower than "
                "the camera)\n",
                fed, CameraDroppedFrames(source.get()), vs.frames_dropped);
  }
  if (!finished.ok()) {
    std::fprintf(stderr, "tandem_client: %s\n", finished.ToString().c_str());
    return 1;
  }
  return g_stop ? 130 : rc;
}
