#include "pipeline_session.h"

#include <algorithm>
#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <mutex>
#include <thread>

#include "tandem/net/vo_link.h"

namespace tandem::apps {

using Clock = std::chrono::steady_clock;


void PrintStageTable(const service::StageTotals& t, const vo::VoStats& v) {
  auto per = [](double total, uint64_t n) { return n ? total / double(n) : 0.0; };
  auto row = [](const char* stage, const char* unit, double ms, uint64_t n) {
    std::printf("  %-26s %-10s %10.2f %8llu\n", stage, unit, ms, static_cast<unsigned long long>(n));
  };
  std::printf("  %-26s %-10s %10s %8s\n", "stage", "per", "ms", "count");
  row("coarse tracking", "frame", per(v.tracking_ms_total, v.frames_tracked), v.frames_tracked);
  row("tracker thread (all)", "frame", per(v.frame_ms_total, v.frames_tracked), v.frames_tracked);
  row("BA", "keyframe", per(v.ba_ms_total, v.keyframes), v.keyframes);
  row("MVS features", "keyframe", per(t.features_ms, t.keyframes), t.keyframes);
  row("MVS depth (cached feat.)", "window", per(t.depth_ms, t.depth_estimates), t.depth_estimates);
  row("fusion", "window", per(t.fusion_ms, t.fusions), t.fusions);
  row("ray-cast (+PNG)", "window", per(t.raycast_ms, t.raycasts), t.raycasts);
  row("  of which depth PNG", "window", per(t.depth_png_ms, t.raycasts), t.raycasts);
  row("meshing", "window", per(t.meshing_ms, t.map_jobs), t.map_jobs);
  row("Draco", "window", per(t.draco_ms, t.map_jobs), t.map_jobs);
  row("whole map job", "window", per(t.map_job_ms, t.map_jobs), t.map_jobs);
  if (t.depth_pixels_predicted > 0) {
    std::printf("  depth pixels fused: %llu of %llu predicted (%.1f %%; confidence mask and consistency filter, "
                "map.min_confidence / map.consistency_*); %llu references had no earlier prediction (fused a window "
                "later where the next one confirmed them)\n",
                (unsigned long long)t.depth_pixels_fused, (unsigned long long)t.depth_pixels_predicted,
                100.0 * double(t.depth_pixels_fused) / double(t.depth_pixels_predicted),
                (unsigned long long)t.unconfirmed_references);
  }
}

StatusOr<PipelineSessionResult> RunPipelineSession(const Dataset& dataset, const PipelineSessionOptions& o) {
  const PinholeCamera& K = dataset.camera();
  vo::app::RunConfig cfg = o.vo;
  if (o.feed_fps > 0) cfg.vo.real_time = true;
  TANDEM_ASSIGN_OR_RETURN(vo::PhotometricCalibration calib, vo::app::MakeCalibration(cfg, K, dataset.rectifier()));
  TANDEM_ASSIGN_OR_RETURN(std::unique_ptr<vo::VisualOdometry> vo, vo::VisualOdometry::Create(K, cfg.vo, calib));

  net::ClientOptions co;
  co.server_address = o.channel ? "in-process" : o.address;
  co.channel = o.channel;
  co.client_name = o.client_name;
  TANDEM_ASSIGN_OR_RETURN(std::unique_ptr<net::MappingClient> client, net::MappingClient::Create(co, K));
  TANDEM_RETURN_IF_ERROR(client->Open());

  PipelineSessionResult result;
  result.credentials = client->credentials();
  result.session_id = result.credentials.session_id;
  std::mutex mutex;  // guards the fields of `result` the callbacks fill
  std::condition_variable answered_cv;
  std::map<uint64_t, Clock::time_point> keyframe_time;
  // wait_for_map: the newest keyframe sent with a window, the newest whose
  // window was answered with its RenderedDepth.
  int64_t newest_sent = -1, newest_answered = -1;
  // Per map after the first: the time of the previous map's last frame.
  std::vector<double> map_starts_after;

  vo::VisualOdometry* vo_ptr = vo.get();
  auto frames = std::make_shared<net::RecentFrames>(64);
  net::VoLinkOptions link;
  link.send_sensor_depth = o.send_sensor_depth;
  link.on_keyframe_message = [&, vo_ptr](const vo::KeyframeMessage& m) {
    // A new map's first message comes from its initialisation, while the
    // tracker waits for it: the frames tracked so far are all the previous
    // maps' (the new map's first frames are recorded once it returns).
    const bool new_map = [&] {
      std::lock_guard<std::mutex> lock(mutex);
      return result.maps.empty() || result.maps.back().map_index != m.map_index;
    }();
    const Trajectory so_far = new_map ? vo_ptr->FrameTrajectory() : Trajectory{};
    std::lock_guard<std::mutex> lock(mutex);
    if (new_map) {
      PipelineMap map;
      map.map_index = m.map_index;
      map.first_keyframe_id = uint64_t(m.window.empty() ? m.keyframe_id : m.window.front().keyframe_id);
      if (!result.maps.empty()) map_starts_after.push_back(so_far.empty() ? -1e300 : so_far.back().timestamp);
      result.maps.push_back(std::move(map));
    }
    result.keyframe_frame[uint64_t(m.keyframe_id)] = m.frame_index;
    keyframe_time[uint64_t(m.keyframe_id)] = Clock::now();
    newest_sent = std::max(newest_sent, int64_t(m.keyframe_id));
  };
  net::LinkVisualOdometry(vo.get(), client.get(), frames, link);
  // The VO's depth callback, wrapped to time and keep what comes back.
  const bool keep = o.keep_rendered_depth;
  client->SetDepthCallback([&, vo_ptr, keep](uint64_t id, const SE3& T, DepthMap depth) {
    {
      std::lock_guard<std::mutex> lock(mutex);
      auto it = keyframe_time.find(id);
      if (it != keyframe_time.end()) {
        result.latency_ms.push_back(std::chrono::duration<double, std::milli>(Clock::now() - it->second).count());
        keyframe_time.erase(it);
      }
      if (keep) result.rendered.push_back({id, T, depth});
      newest_answered = std::max(newest_answered, int64_t(id));
    }
    answered_cv.notify_all();
    vo_ptr->SetDenseDepth(int(id), T, std::move(depth));
  });
  client->Start();

  const auto t0 = Clock::now();
  const size_t end = std::min(o.last, dataset.size());
  for (size_t i = o.first; i < end; ++i) {
    TANDEM_ASSIGN_OR_RETURN(Frame f, dataset.Load(i));
    if (o.feed_fps > 0) {
      std::this_thread::sleep_until(t0 + std::chrono::duration_cast<Clock::duration>(
                                             std::chrono::duration<double>(double(i - o.first) / o.feed_fps)));
    }
    if (o.wait_for_map) {
      // The window of the newest keyframe is answered before the VO gets
      // another frame. Offline, the VO emits a keyframe's window within
      // offline_keyframe_lag frames, so a window is never coalesced.
      const auto wait_start = Clock::now();
      std::unique_lock<std::mutex> lock(mutex);
      const bool answered =
          answered_cv.wait_for(lock, std::chrono::duration<double>(o.map_wait_timeout_s),
                               [&] { return newest_answered >= newest_sent; });
      if (!answered) {
        ++result.map_wait_timeouts;
        newest_answered = newest_sent;  // feed on; wait again for the next window only
      }
      result.map_wait_s += std::chrono::duration<double>(Clock::now() - wait_start).count();
    }
    frames->Put(i, std::make_shared<const ImageRgb>(std::move(f.rgb)),
                o.send_sensor_depth && !f.depth.empty() ? std::make_shared<const DepthMap>(std::move(f.depth)) : nullptr);
    vo->AddFrame(f.gray, f.timestamp, cfg.use_exposure ? f.exposure : 0.0, i);
    ++result.frames_fed;
  }
  vo->Finish();
  result.vo_wall_s = std::chrono::duration<double>(Clock::now() - t0).count();
  Status finished = client->Finish(o.finish_timeout_s);
  result.wall_s = std::chrono::duration<double>(Clock::now() - t0).count();
  result.trajectory = vo->FrameTrajectory();
  result.vo = vo->stats();
  result.client = client->stats();
  const std::vector<net::SessionCredentials> sessions = client->sessions();
  if (result.maps.empty()) result.maps.push_back({});  // the VO never initialised: one empty map
  for (size_t k = 0; k < result.maps.size(); ++k) {
    if (k < sessions.size()) result.maps[k].credentials = sessions[k];
  }
  for (const StampedPose& p : result.trajectory) {
    size_t k = 0;
    while (k < map_starts_after.size() && p.timestamp > map_starts_after[k]) ++k;
    result.maps[k].trajectory.push_back(p);
  }
  client.reset();  // joins the stream threads before `result` is returned
  if (!finished.ok()) return Status(finished.code(), "session " + result.session_id + ": " + finished.message());
  return result;
}

}  // namespace tandem::apps
