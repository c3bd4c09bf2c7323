#include "tandem/vo/visual_odometry.h"

#include <atomic>
#include <cstdarg>
#include <chrono>
#include <condition_variable>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <map>
#include <mutex>
#include <optional>
#include <thread>

#include "tandem/vo/bounded_queue.h"

namespace tandem::vo {

Status VoOptions::Validate() const {
  TANDEM_RETURN_IF_ERROR(tracker.Validate());
  TANDEM_RETURN_IF_ERROR(points.Validate());
  TANDEM_RETURN_IF_ERROR(tracer.Validate());
  TANDEM_RETURN_IF_ERROR(window.Validate());
  TANDEM_RETURN_IF_ERROR(initializer.Validate());
  if (input_queue_capacity < 1) return InvalidArgument("input_queue_capacity must be >= 1");
  if (offline_keyframe_lag < -1 || offline_keyframe_lag > 30)
    return InvalidArgument("offline_keyframe_lag must lie in [-1, 30]");
  if (!(kf_translation_flow_px > 0 && kf_flow_px > 0 && kf_log_brightness > 0))
    return InvalidArgument("keyframe.* thresholds must be > 0");
  if (!(kf_rmse_factor > 1)) return InvalidArgument("keyframe.rmse_factor must be > 1");
  if (!(lost_rmse_factor > 1)) return InvalidArgument("lost_rmse_factor must be > 1");
  return Status::Ok();
}

namespace {

using Clock = std::chrono::steady_clock;
std::string Ms(double ms) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.0f ms", ms);
  return buf;
}
double MsSince(Clock::time_point t) { return std::chrono::duration<double, std::milli>(Clock::now() - t).count(); }
double ThreadCpuMs() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return 1e3 * double(ts.tv_sec) + 1e-6 * double(ts.tv_nsec);
}

struct InputFrame {
  ImageF gray;
  double timestamp = 0, exposure = 0;
  size_t index = 0;
};

/// What the tracker tracks against; built by the mapper.
struct Reference {
  int keyframe_id = -1;
  SE3 T_world_kf;
  AffineLight light;
  double exposure = 0;
  TrackingReference tracking;
  std::map<int, SE3> keyframe_poses;  // snapshot, to re-express the last frame's pose
  std::vector<SparseDepthPoint> sparse_depth;  // what `tracking` was built from, kept for dense rebuilds
  int dense_keyframe_id = -1;                  // keyframe whose rendered depth it uses (-1: none)
};

/// A dense depth map from outside and the pose it was rendered at.
struct DenseInput {
  int keyframe_id = -1;
  bool has_pose = false;  // false: the keyframe's own pose (looked up when processed)
  SE3 T_world_render;
  DepthMap depth;
};

struct FrameRecord {
  size_t index;
  double timestamp;
  int ref_id;
  SE3 T_ref_frame;
};

enum class JobType { kTrace, kKeyframe, kInit, kReset, kDenseDepth };

struct MapperJob {
  JobType type = JobType::kTrace;
  FramePyramid pyramid;
  ImageF image;
  size_t index = 0;
  double timestamp = 0, exposure = 0;
  int ref_id = -1;
  SE3 T_ref_frame;
  AffineTransfer transfer;  // I_frame ~ alpha I_ref + beta
  // Initialisation: first frame and result.
  FramePyramid first_pyramid;
  ImageF first_image;
  size_t first_index = 0;
  double first_timestamp = 0, first_exposure = 0;
  InitializerResult init;
};

}  // namespace

struct VisualOdometry::Impl {
  PinholeCamera camera;
  VoOptions opt;
  PhotometricCalibration calib;
  CoarseTracker tracker{TrackerOptions{}};
  Window window{WindowOptions{}};
  std::unique_ptr<Initializer> initializer;

  std::unique_ptr<BoundedQueue<InputFrame>> input;
  BoundedQueue<MapperJob> jobs{3};
  std::thread tracker_thread, mapper_thread;
  std::atomic<int> mapper_pending{0};
  std::mutex idle_mutex;
  std::condition_variable idle_cv;

  // Shared state.
  mutable std::mutex state_mutex;
  std::shared_ptr<const Reference> reference;
  std::map<int, SE3> keyframe_poses;
  std::map<int, double> keyframe_stamps;
  std::vector<FrameRecord> records;
  std::optional<DenseInput> pending_dense;  // the newest map handed in, not yet taken by the mapper
  int min_dense_keyframe_id = 0;            // maps of older keyframes predate the last reset
  KeyframeCallback keyframe_cb;
  DenseDepthProvider dense_provider;
  VoStats stats;
  bool initialized = false;
  int next_keyframe_id = 0;

  // Mapper-thread state: the map the keyframes belong to (one more after
  // each reset) and the newest dense map taken (bounded: one map).
  int map_index = 0;
  std::optional<DenseInput> latest_dense;

  // Tracker-thread state.
  bool init_started = false;
  FramePyramid init_first_pyramid;
  ImageF init_first_image;
  size_t init_first_index = 0;
  double init_first_timestamp = 0, init_first_exposure = 0;
  std::vector<std::pair<size_t, double>> init_frames;  // frames given to the initializer (index, stamp)
  std::vector<SE3> init_T_between;                     // their poses once it succeeded (T_frame_first)
  std::shared_ptr<const Reference> tracked_ref;
  SE3 T_last_ref, T_last_prev;
  AffineTransfer last_transfer;
  double last_rmse = -1, first_rmse = -1;
  bool have_last = false;
  int kf_wait_countdown = -1;  // offline: frames until the pending keyframe is waited for
  bool kf_unadopted = false;   // threaded offline: a keyframe whose reference has not arrived yet

  void Log(const char* fmt, ...) __attribute__((format(printf, 2, 3))) {
    if (!opt.verbose) return;
    va_list args;
    va_start(args, fmt);
    std::fprintf(stderr, "[vo] ");
    std::vfprintf(stderr, fmt, args);
    std::fprintf(stderr, "\n");
    va_end(args);
  }

  void PushJob(MapperJob job, bool must) {
    const JobType type = job.type;
    ++mapper_pending;
    bool pushed = true;
    if (must || !opt.real_time) {
      jobs.Push(std::move(job));
    } else {
      pushed = jobs.TryPush(std::move(job));
    }
    if (!pushed) --mapper_pending;
    // No new keyframe until this one's reference is taken: a busy mapper
    // would otherwise get keyframes from every frame (tiny baselines).
    if (pushed && type == JobType::kKeyframe) kf_unadopted = true;
    // Offline: trace jobs run beside the tracking of the next frames (they
    // touch only the mapper's immature points); a keyframe is waited for
    // keyframe_lag frames later (tracking goes on against the previous
    // reference meanwhile), at a fixed frame, so runs stay repeatable.
    // offline_keyframe_lag < 0: never waited for (threaded, not repeatable).
    if (!opt.real_time && type != JobType::kTrace) {
      if (type == JobType::kKeyframe && opt.offline_keyframe_lag > 0)
        kf_wait_countdown = opt.offline_keyframe_lag;
      else if (type == JobType::kKeyframe && opt.offline_keyframe_lag < 0)
        ;  // threaded: taken when ready
      else
        WaitMapperIdle();
    }
  }
  void WaitMapperIdle() {
    std::unique_lock<std::mutex> lock(idle_mutex);
    idle_cv.wait(lock, [&] { return mapper_pending.load() == 0; });
  }

  // ---------------- tracking thread ----------------
  void TrackerLoop() {
    while (auto f = input->Pop()) ProcessFrame(std::move(*f));
    jobs.Close();
  }

  void StartInit(const InputFrame& f, FramePyramid pyr) {
    initializer->Reset(f.gray);
    init_first_pyramid = std::move(pyr);
    init_first_image = f.gray;
    init_first_index = f.index;
    init_first_timestamp = f.timestamp;
    init_first_exposure = f.exposure;
    init_started = true;
    init_frames.clear();
  }

  void ProcessFrame(InputFrame f) {
    if (kf_wait_countdown == 0) WaitMapperIdle();
    const bool kf_pending = kf_wait_countdown > 0;
    if (kf_wait_countdown >= 0) --kf_wait_countdown;
    const auto t0 = Clock::now();
    const double cpu0 = ThreadCpuMs();
    ImageF img = calib.Apply(f.gray);
    if (opt.smooth_input) img = SmoothBinomial3(img);
    FramePyramid pyr = FramePyramid::Build(img, camera, opt.tracker.pyramid_levels);
    {
      std::lock_guard<std::mutex> lock(state_mutex);
      ++stats.frames_in;
    }
    if (!tracked_ref) {
      std::shared_ptr<const Reference> ref;
      {
        std::lock_guard<std::mutex> lock(state_mutex);
        ref = reference;
      }
      if (!ref) {
        Initialise(f, std::move(pyr));
        return;
      }
      tracked_ref = ref;
    }
    // A newer reference from the mapper: re-express the last pose against it.
    {
      std::shared_ptr<const Reference> ref;
      {
        std::lock_guard<std::mutex> lock(state_mutex);
        ref = reference;
      }
      // The mapper finished without a new reference (nothing to wait for).
      if (kf_unadopted && ref == tracked_ref && mapper_pending.load() == 0) kf_unadopted = false;
      // Offline, a pending keyframe's reference is taken only at its fixed frame.
      if (ref && ref != tracked_ref && !kf_pending && ref->keyframe_id == tracked_ref->keyframe_id) {
        // The same keyframe with a new depth buffer (dense depth arrived):
        // same pose and brightness, only the points changed.
        tracked_ref = ref;
        first_rmse = -1;
        last_rmse = -1;
      } else if (ref && ref != tracked_ref && !kf_pending) {
        auto it = ref->keyframe_poses.find(tracked_ref->keyframe_id);
        const SE3 T_w_old = it != ref->keyframe_poses.end() ? it->second : tracked_ref->T_world_kf;
        // T_frame_new = T_frame_old * T_old_world * T_world_new.
        T_last_ref = T_last_ref * T_w_old.inverse() * ref->T_world_kf;
        const AffineTransfer to_new = TransferFromTo(tracked_ref->light, tracked_ref->exposure, ref->light, ref->exposure);
        // frame ~ a_l (old) + b_l, old = (new - b)/a  ->  frame ~ a_l/a new + b_l - a_l b / a
        last_transfer = {last_transfer.alpha / to_new.alpha,
                         last_transfer.beta - last_transfer.alpha * to_new.beta / to_new.alpha};
        tracked_ref = ref;
        kf_unadopted = false;
        first_rmse = -1;
        last_rmse = -1;
      }
    }
    const Reference& ref = *tracked_ref;
    const auto tt = Clock::now();
    const double cpu_t = ThreadCpuMs();
    AffineTransfer guess = last_transfer;
    const TrackResult r = tracker.TrackWithHypotheses(ref.tracking, pyr, MotionHypotheses(T_last_ref, T_last_prev),
                                                      guess, last_rmse);
    const double track_ms = MsSince(tt);
    const double track_cpu_ms = ThreadCpuMs() - cpu_t;
    const bool lost = !r.ok || (first_rmse > 0 && r.rmse > opt.lost_rmse_factor * first_rmse && r.rmse > opt.lost_min_rmse);
    if (lost) {
      Log("TRACKING LOST at frame %zu (rmse %.1f, inliers %.0f%%, first rmse %.1f); resetting and re-initialising",
          f.index, r.rmse, 100 * r.inlier_ratio, first_rmse);
      if (!opt.real_time) WaitMapperIdle();
      MapperJob reset;
      reset.type = JobType::kReset;
      PushJob(std::move(reset), true);
      WaitMapperIdle();
      {
        std::lock_guard<std::mutex> lock(state_mutex);
        reference.reset();
        initialized = false;
        ++stats.resets;
      }
      tracked_ref.reset();
      have_last = false;
      init_started = false;
      kf_wait_countdown = -1;
      kf_unadopted = false;
      StartInit(f, std::move(pyr));
      return;
    }
    if (first_rmse < 0) first_rmse = r.rmse;
    T_last_prev = r.T_frame_ref * T_last_ref.inverse();
    T_last_ref = r.T_frame_ref;
    last_transfer = r.transfer;
    last_rmse = r.rmse;
    {
      std::lock_guard<std::mutex> lock(state_mutex);
      records.push_back({f.index, f.timestamp, ref.keyframe_id, r.T_frame_ref.inverse()});
      ++stats.frames_tracked;
      stats.tracking_ms_total += track_ms;
      stats.tracking_cpu_ms_total += track_cpu_ms;
    }
    // Keyframe decision (DSO): optical flow, translation-only flow, brightness change.
    const double norm = (camera.width + camera.height) / 1120.0;
    const double score = r.flow_translation_px / (opt.kf_translation_flow_px * norm) +
                         r.flow_px / (opt.kf_flow_px * norm) + std::abs(std::log(r.transfer.alpha)) / opt.kf_log_brightness;
    // The rmse criterion has a floor: right after a keyframe the residual of
    // near-noise-free images is tiny and would trigger it at once.
    const bool make_kf =
        !kf_pending && !kf_unadopted && (score >= 1.0 || r.rmse > opt.kf_rmse_factor * std::max(first_rmse, 4.0));
    MapperJob job;
    job.type = make_kf ? JobType::kKeyframe : JobType::kTrace;
    job.pyramid = std::move(pyr);
    if (make_kf) job.image = f.gray;
    job.index = f.index;
    job.timestamp = f.timestamp;
    job.exposure = f.exposure;
    job.ref_id = ref.keyframe_id;
    job.T_ref_frame = r.T_frame_ref.inverse();
    job.transfer = r.transfer;
    {
      std::lock_guard<std::mutex> lock(state_mutex);
      stats.frame_ms_total += MsSince(t0);
      stats.frame_cpu_ms_total += ThreadCpuMs() - cpu0;
    }
    if (make_kf) {
      // Real time: a keyframe waits only if the mapper has a free slot.
      if (opt.real_time && jobs.size() >= 2) return;
      PushJob(std::move(job), false);
    } else if (!opt.real_time || jobs.size() == 0) {
      PushJob(std::move(job), false);
    }
  }

  void Initialise(const InputFrame& f, FramePyramid pyr) {
    if (!init_started) {
      StartInit(f, std::move(pyr));
      return;
    }
    InitializerResult res;
    std::string msg;
    const Initializer::State s = initializer->AddFrame(f.gray, &res, &msg);
    if (s == Initializer::State::kCollecting) {
      init_frames.emplace_back(f.index, f.timestamp);
      return;
    }
    if (s == Initializer::State::kFailed) {
      Log("initialisation failed from frame %zu: %s; retrying from frame %zu", init_first_index, msg.c_str(), f.index);
      {
        std::lock_guard<std::mutex> lock(state_mutex);
        ++stats.init_failures;
      }
      StartInit(f, std::move(pyr));
      return;
    }
    Log("initialised from frames %zu and %zu (%zu points)", init_first_index, f.index, res.points.size());
    MapperJob job;
    job.type = JobType::kInit;
    job.pyramid = std::move(pyr);
    job.image = f.gray;
    job.index = f.index;
    job.timestamp = f.timestamp;
    job.exposure = f.exposure;
    job.first_pyramid = std::move(init_first_pyramid);
    job.first_image = std::move(init_first_image);
    job.first_index = init_first_index;
    job.first_timestamp = init_first_timestamp;
    job.first_exposure = init_first_exposure;
    init_T_between = res.T_intermediate_first;
    job.init = std::move(res);
    init_started = false;
    PushJob(std::move(job), true);
    WaitMapperIdle();  // the first reference is needed before tracking
    std::lock_guard<std::mutex> lock(state_mutex);
    tracked_ref = reference;
    T_last_ref = SE3();
    T_last_prev = SE3();
    last_transfer = {};
    first_rmse = last_rmse = -1;
    if (tracked_ref) {
      // The first keyframe, the frames in between (their initialisation
      // poses, PnP against the first keyframe) and the second keyframe.
      const int first_id = tracked_ref->keyframe_id - 1;
      records.push_back({init_first_index, init_first_timestamp, first_id, SE3()});
      for (size_t k = 0; k < init_frames.size() && k < init_T_between.size(); ++k)
        records.push_back({init_frames[k].first, init_frames[k].second, first_id, init_T_between[k].inverse()});
      records.push_back({f.index, f.timestamp, tracked_ref->keyframe_id, SE3()});
      stats.frames_tracked += 2 + std::min(init_frames.size(), init_T_between.size());
    }
    init_frames.clear();
  }

  // ---------------- mapping thread ----------------
  void MapperLoop() {
    while (auto job = jobs.Pop()) {
      switch (job->type) {
        case JobType::kTrace: TraceJob(*job); break;
        case JobType::kKeyframe: KeyframeJob(*job); break;
        case JobType::kInit: InitJob(*job); break;
        case JobType::kReset: ResetJob(); break;
        case JobType::kDenseDepth: break;  // a wake-up: the pending map is taken below
      }
      // Dense depth that arrived meanwhile, before this job counts as done
      // (offline runs that hand maps in from the keyframe callback stay
      // repeatable: the tracker's wait includes the rebuild).
      TakePendingDense();
      {
        std::lock_guard<std::mutex> lock(idle_mutex);
        --mapper_pending;
      }
      idle_cv.notify_all();
    }
  }

  void ResetJob() {
    window = Window(opt.window);
    ++map_index;
    latest_dense.reset();
    std::lock_guard<std::mutex> lock(state_mutex);
    pending_dense.reset();
    min_dense_keyframe_id = next_keyframe_id;
  }

  /// Any thread: keeps `in` as the pending map (latest wins) and wakes the mapper.
  void HandInDense(DenseInput in) {
    {
      std::lock_guard<std::mutex> lock(state_mutex);
      ++stats.dense_maps_in;
      if (in.keyframe_id < min_dense_keyframe_id || (pending_dense && pending_dense->keyframe_id > in.keyframe_id)) {
        ++stats.dense_maps_dropped;
        return;
      }
      if (pending_dense) ++stats.dense_maps_dropped;  // replaced before the mapper took it
      pending_dense = std::move(in);
    }
    WakeMapperForDense();
  }

  /// Wakes the mapper for a pending dense map; never blocks (if the queue
  /// is full the mapper takes the map after its current job anyway).
  void WakeMapperForDense() {
    ++mapper_pending;
    MapperJob job;
    job.type = JobType::kDenseDepth;
    if (jobs.TryPush(std::move(job))) return;
    {
      std::lock_guard<std::mutex> lock(idle_mutex);
      --mapper_pending;
    }
    idle_cv.notify_all();
  }

  Keyframe* WindowKeyframe(int id) {
    for (auto& kf : window.keyframes())
      if (kf->id == id) return kf.get();
    return nullptr;
  }

  /// The latest dense map in the camera of `kf` (empty when there is none):
  /// as rendered when it was rendered at that pose, else warped.
  DepthMap DenseFor(const Keyframe& kf, bool* warped) {
    *warped = false;
    if (!latest_dense || opt.depth_mode == DepthMode::kSparse) return {};
    const SE3 T_kf_render = kf.T_world_cam().inverse() * latest_dense->T_world_render;
    if (T_kf_render.Log().norm() < 1e-9) return latest_dense->depth;
    *warped = true;
    return WarpDepth(latest_dense->depth, camera, T_kf_render);
  }

  std::shared_ptr<Reference> MakeReference(const Keyframe& kf, std::vector<SparseDepthPoint> sparse) {
    auto ref = std::make_shared<Reference>();
    ref->keyframe_id = kf.id;
    ref->T_world_kf = kf.T_world_cam();
    ref->light = kf.affine();
    ref->exposure = kf.exposure;
    ref->sparse_depth = std::move(sparse);
    bool warped = false;
    const DepthMap dense = DenseFor(kf, &warped);
    if (!dense.empty()) ref->dense_keyframe_id = latest_dense->keyframe_id;
    ref->tracking = TrackingReference::Build(
        kf.pyramid, MakeDepthBuffer(camera.width, camera.height, ref->sparse_depth, dense, opt.depth_mode), opt.tracker);
    std::lock_guard<std::mutex> lock(state_mutex);
    ++stats.references_built;
    stats.reference_sparse_px_total += ref->tracking.num_sparse_level0();
    stats.reference_dense_px_total += ref->tracking.num_dense_level0();
    if (!dense.empty()) ++(warped ? stats.dense_warped : stats.dense_same_keyframe);
    return ref;
  }

  /// Takes the pending dense map (if any) and rebuilds the current
  /// reference with it.
  void TakePendingDense() {
    std::optional<DenseInput> in;
    std::shared_ptr<const Reference> cur;
    {
      std::lock_guard<std::mutex> lock(state_mutex);
      if (!pending_dense) return;
      in.swap(pending_dense);
      cur = reference;
      auto drop = [&] {
        ++stats.dense_maps_dropped;
        in.reset();
      };
      if (opt.depth_mode == DepthMode::kSparse || in->depth.width() != camera.width ||
          in->depth.height() != camera.height || (latest_dense && latest_dense->keyframe_id > in->keyframe_id)) {
        drop();
      } else if (!in->has_pose) {
        auto it = keyframe_poses.find(in->keyframe_id);
        if (it == keyframe_poses.end()) {
          drop();
        } else {
          in->T_world_render = it->second;
          in->has_pose = true;
        }
      }
    }
    if (!in) return;
    latest_dense = std::move(*in);
    if (!cur) return;
    const Keyframe* kf = WindowKeyframe(cur->keyframe_id);
    if (!kf) return;
    const auto t0 = Clock::now();
    std::shared_ptr<Reference> ref = MakeReference(*kf, cur->sparse_depth);
    // The pose snapshot and the pose itself stay those of `cur`: the
    // tracker's frame poses are relative to it.
    ref->T_world_kf = cur->T_world_kf;
    ref->light = cur->light;
    ref->keyframe_poses = cur->keyframe_poses;
    std::lock_guard<std::mutex> lock(state_mutex);
    if (reference == cur) reference = ref;
    ++stats.reference_rebuilds;
    stats.reference_rebuild_ms_total += MsSince(t0);
  }

  SE3 WorldPoseOf(const MapperJob& job) {
    for (auto& kf : window.keyframes())
      if (kf->id == job.ref_id) return kf->T_world_cam() * job.T_ref_frame;
    std::lock_guard<std::mutex> lock(state_mutex);
    auto it = keyframe_poses.find(job.ref_id);
    return (it != keyframe_poses.end() ? it->second : SE3()) * job.T_ref_frame;
  }
  AffineLight LightOf(const MapperJob& job) {
    AffineLight ref;
    double ref_exp = 0;
    for (auto& kf : window.keyframes())
      if (kf->id == job.ref_id) {
        ref = kf->affine();
        ref_exp = kf->exposure;
      }
    const double ratio = (ref_exp > 0 && job.exposure > 0) ? job.exposure / ref_exp : 1.0;
    const AffineLight light{ref.a + std::log(job.transfer.alpha / ratio), job.transfer.beta + job.transfer.alpha * ref.b};
    // A diverged brightness estimate of the tracker (alpha <= 0, inf, or a
    // change beyond any plausible exposure step) must not reach the BA.
    if (!std::isfinite(light.a) || !std::isfinite(light.b) || std::abs(light.a - ref.a) > 2.0 ||
        std::abs(light.b - ref.b) > 100.0)
      return ref;
    return light;
  }

  void TraceAll(const FramePyramid& pyr, const SE3& T_world_frame, const AffineLight& light, double exposure) {
    const SE3 T_fw = T_world_frame.inverse();
    for (auto& kf : window.keyframes()) {
      const SE3 T_fh = T_fw * kf->T_world_cam();
      const AffineTransfer tr = TransferFromTo(kf->affine(), kf->exposure, light, exposure);
      for (ImmaturePoint& p : kf->immature) TracePoint(&p, camera, pyr, T_fh, tr, opt.tracer);
    }
  }

  void TraceJob(const MapperJob& job) {
    if (window.keyframes().empty()) return;
    const auto t0 = Clock::now();
    TraceAll(job.pyramid, WorldPoseOf(job), LightOf(job), job.exposure);
    std::lock_guard<std::mutex> lock(state_mutex);
    stats.trace_ms_total += MsSince(t0);
    ++stats.trace_jobs;
  }

  std::unique_ptr<Keyframe> MakeKeyframe(const FramePyramid& pyr, const ImageF& image, size_t index, double stamp,
                                         double exposure, const SE3& T_world_cam, const AffineLight& light) {
    auto kf = std::make_unique<Keyframe>();
    {
      std::lock_guard<std::mutex> lock(state_mutex);
      kf->id = next_keyframe_id++;
    }
    kf->frame_index = index;
    kf->timestamp = stamp;
    kf->exposure = exposure;
    kf->pyramid = pyr;
    kf->image = image;
    kf->SetPose(T_world_cam);
    kf->light = {light.a, light.b};
    for (const Eigen::Vector2f& p : SelectPoints(kf->pyramid, opt.points)) {
      ImmaturePoint ip;
      if (ip.Init(kf->pyramid, p.x(), p.y())) kf->immature.push_back(ip);
    }
    return kf;
  }

  void InitJob(const MapperJob& job) {
    window = Window(opt.window);
    auto kf0 = MakeKeyframe(job.first_pyramid, job.first_image, job.first_index, job.first_timestamp,
                            job.first_exposure, SE3(), {});
    auto kf1 = MakeKeyframe(job.pyramid, job.image, job.index, job.timestamp, job.exposure, job.init.T_cur_first.inverse(), {});
    // The triangulated corners become traced points with a tight interval.
    for (const auto& p : job.init.points) {
      ImmaturePoint ip;
      if (!ip.Init(kf0->pyramid, std::round(p.u), std::round(p.v))) continue;
      ip.idepth_min = 0.95f / p.depth;
      ip.idepth_max = 1.05f / p.depth;
      ip.status = TraceStatus::kGood;
      ip.quality = 10;
      ip.interval_px = 1;
      ip.num_good_traces = 1;
      kf0->immature.push_back(ip);
    }
    const SE3 T_10 = job.init.T_cur_first;
    // The first search spans the whole initialisation parallax.
    TracerOptions first_trace = opt.tracer;
    first_trace.max_search_px = std::max(opt.tracer.max_search_px, 4.0 * opt.initializer.min_parallax_px);
    for (ImmaturePoint& p : kf0->immature)
      if (p.status == TraceStatus::kUninitialized) TracePoint(&p, camera, kf1->pyramid, T_10, {}, first_trace);
    window.Add(std::move(kf0));
    window.Add(std::move(kf1));
    FinishKeyframe(Clock::now(), ThreadCpuMs(), {});
  }

  void KeyframeJob(const MapperJob& job) {
    if (window.keyframes().empty()) return;
    const auto t0 = Clock::now();
    const double cpu0 = ThreadCpuMs();
    const SE3 T_wf = WorldPoseOf(job);
    const AffineLight light = LightOf(job);
    TraceAll(job.pyramid, T_wf, light, job.exposure);
    window.Add(MakeKeyframe(job.pyramid, job.image, job.index, job.timestamp, job.exposure, T_wf, light));
    FinishKeyframe(t0, cpu0, {});
  }

  void FinishKeyframe(Clock::time_point t0, double cpu0, std::vector<int> marginalized) {
    window.ActivatePoints(opt.tracer);
    const OptimizationStats os = window.Optimize();
    const int active_after_ba = window.num_active_points();
    for (int idx : [&] { auto v = window.SelectForMarginalization(); std::reverse(v.begin(), v.end()); return v; }()) {
      const int id = window.keyframes()[idx]->id;
      window.Marginalize(idx);
      marginalized.push_back(id);
    }
    Keyframe& newest = *window.newest();
    KeyframeMessage msg;
    msg.keyframe_id = newest.id;
    msg.map_index = map_index;
    msg.frame_index = newest.frame_index;
    msg.timestamp = newest.timestamp;
    msg.image = newest.image;
    msg.camera = camera;
    msg.T_world_cam = newest.T_world_cam();
    msg.light = newest.affine();
    msg.exposure = newest.exposure;
    for (auto& kf : window.keyframes()) msg.window.push_back({kf->id, kf->T_world_cam(), kf->affine()});
    msg.marginalized_ids = marginalized;
    msg.sparse_depth = window.DepthsInNewest();
    // The new tracking reference: sparse depth first, dense elsewhere (a
    // provider's map for this keyframe, else the latest map handed in,
    // warped into this keyframe).
    DenseDepthProvider provider;
    {
      std::lock_guard<std::mutex> lock(state_mutex);
      provider = dense_provider;
    }
    if (opt.depth_mode != DepthMode::kSparse && provider) {
      DepthMap d = provider(msg);
      if (d.width() == camera.width && d.height() == camera.height)
        latest_dense = DenseInput{newest.id, true, newest.T_world_cam(), std::move(d)};
    }
    std::shared_ptr<Reference> ref = MakeReference(newest, msg.sparse_depth);
    KeyframeCallback cb;
    {
      std::lock_guard<std::mutex> lock(state_mutex);
      for (auto& kf : window.keyframes()) {
        keyframe_poses[kf->id] = kf->T_world_cam();
        keyframe_stamps[kf->id] = kf->timestamp;
      }
      ref->keyframe_poses = keyframe_poses;
      reference = ref;
      initialized = true;
      ++stats.keyframes;
      stats.active_points_total += size_t(active_after_ba);
      stats.ba_ms_total += os.solve_ms;
      stats.ba_cpu_ms_total += os.solve_cpu_ms;
      stats.mapping_kf_ms_total += MsSince(t0);
      stats.mapping_kf_cpu_ms_total += ThreadCpuMs() - cpu0;
      cb = keyframe_cb;
    }
    if (opt.verbose)
      Log("keyframe %d (frame %zu): %d points, %d residuals, %.1f%% outliers, cost/res %.1f -> %.1f (%d it)%s, "
          "jump %.3f (%.1f%% of depth) %.2f deg, a %.3f -> %.3f, b %.1f -> %.1f, energy th %.0f, BA %.0f ms, "
          "window %zu%s",
          newest.id, newest.frame_index, os.num_points, os.num_residuals,
          100.0 * os.num_outliers_removed / std::max(1, os.num_residuals),
          os.initial_cost / std::max(1, os.num_residuals), os.final_cost / std::max(1, os.num_residuals),
          os.iterations, os.rolled_back ? " ROLLED BACK" : "", os.newest_jump, 100 * os.newest_jump_fraction,
          os.newest_rotation_deg, os.newest_light_before.a, os.newest_light_after.a, os.newest_light_before.b,
          os.newest_light_after.b, os.newest_energy_threshold, os.solve_ms, window.keyframes().size(),
          opt.window.solver == BaSolver::kCeres
              ? (" (ceres: preprocess " + Ms(os.ceres_preprocess_ms) + ", jacobians " + Ms(os.ceres_jacobian_ms) +
                 ", residuals " + Ms(os.ceres_residual_ms) + ", linear " + Ms(os.ceres_linear_ms) + ")")
                    .c_str()
              : "");
    if (cb) cb(msg);
  }
};

VisualOdometry::VisualOdometry() : impl_(new Impl) {}

VisualOdometry::~VisualOdometry() { Finish(); }

StatusOr<std::unique_ptr<VisualOdometry>> VisualOdometry::Create(const PinholeCamera& camera, const VoOptions& options,
                                                                 PhotometricCalibration calibration) {
  TANDEM_RETURN_IF_ERROR(camera.Validate());
  TANDEM_RETURN_IF_ERROR(options.Validate());
  std::unique_ptr<VisualOdometry> vo(new VisualOdometry());
  Impl& s = *vo->impl_;
  s.camera = camera;
  s.opt = options;
  // Offline runs are iteration-limited only, so that they are repeatable.
  s.opt.window.use_time_limit = options.real_time;
  s.calib = std::move(calibration);
  s.tracker = CoarseTracker(options.tracker);
  s.window = Window(s.opt.window);
  s.initializer = std::make_unique<Initializer>(camera, options.initializer);
  s.input = std::make_unique<BoundedQueue<InputFrame>>(size_t(options.input_queue_capacity));
  s.tracker_thread = std::thread([&s] { s.TrackerLoop(); });
  s.mapper_thread = std::thread([&s] { s.MapperLoop(); });
  return vo;
}

void VisualOdometry::SetKeyframeCallback(KeyframeCallback cb) {
  std::lock_guard<std::mutex> lock(impl_->state_mutex);
  impl_->keyframe_cb = std::move(cb);
}
void VisualOdometry::SetDenseDepthProvider(DenseDepthProvider provider) {
  std::lock_guard<std::mutex> lock(impl_->state_mutex);
  impl_->dense_provider = std::move(provider);
}
void VisualOdometry::SetDenseDepth(int keyframe_id, const SE3& T_world_render, DepthMap depth) {
  impl_->HandInDense(DenseInput{keyframe_id, true, T_world_render, std::move(depth)});
}

void VisualOdometry::SetDenseDepth(int keyframe_id, DepthMap depth) {
  impl_->HandInDense(DenseInput{keyframe_id, false, SE3(), std::move(depth)});
}

void VisualOdometry::AddFrame(const ImageF& gray, double timestamp, double exposure, size_t index) {
  InputFrame f{gray, timestamp, exposure, index == SIZE_MAX ? impl_->stats.frames_in : index};
  if (impl_->opt.real_time) {
    const int dropped = impl_->input->PushDropOldest(std::move(f));
    std::lock_guard<std::mutex> lock(impl_->state_mutex);
    impl_->stats.frames_dropped += size_t(dropped);
  } else {
    impl_->input->Push(std::move(f));
  }
}

void VisualOdometry::Finish() {
  if (!impl_->tracker_thread.joinable()) return;
  impl_->input->Close();
  impl_->tracker_thread.join();
  impl_->mapper_thread.join();
}

Trajectory VisualOdometry::FrameTrajectory() const {
  std::lock_guard<std::mutex> lock(impl_->state_mutex);
  Trajectory t;
  for (const FrameRecord& r : impl_->records) {
    auto it = impl_->keyframe_poses.find(r.ref_id);
    if (it == impl_->keyframe_poses.end()) continue;
    t.push_back({r.timestamp, it->second * r.T_ref_frame});
  }
  return t;
}

Trajectory VisualOdometry::KeyframeTrajectory() const {
  std::lock_guard<std::mutex> lock(impl_->state_mutex);
  Trajectory t;
  for (const auto& [id, T] : impl_->keyframe_poses) t.push_back({impl_->keyframe_stamps.at(id), T});
  return t;
}

VoStats VisualOdometry::stats() const {
  std::lock_guard<std::mutex> lock(impl_->state_mutex);
  return impl_->stats;
}

bool VisualOdometry::initialized() const {
  std::lock_guard<std::mutex> lock(impl_->state_mutex);
  return impl_->initialized;
}

}  // namespace tandem::vo
