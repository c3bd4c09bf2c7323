// One tracking session of the whole pipeline, shared by tandem_run (one
// process, in-process channel) and tandem_bench_service (sessions over
// loopback TCP): the client VO on a dataset streaming to a mapping server
// through net::MappingClient and net::LinkVisualOdometry (the same code
// as tandem_client), recording what the evaluation needs: the trajectory,
// keyframe -> frame index, keyframe-to-rendered-depth latencies and
// (optionally) the rendered depth maps. A tracking reset starts a new map
// and session; the result then holds each map with its session and frames
// (PipelineSessionResult::maps; pipeline_eval.h evaluates them one by one).
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "tandem/common/status.h"
#include "tandem/dataset/dataset.h"
#include "tandem/net/mapping_client.h"
#include "tandem/service/session.h"
#include "tandem/vo/visual_odometry.h"
#include "vo_app_common.h"

namespace tandem::apps {

struct PipelineSessionOptions {
  std::shared_ptr<grpc::Channel> channel;  ///< in-process channel, or null to connect to `address`
  std::string address;                     ///< "host:port" when channel is null
  std::string client_name = "tandem_run";
  vo::app::RunConfig vo;
  size_t first = 0, last = SIZE_MAX;       ///< frames [first, last)
  /// Frames per second to feed (0 = as fast as the VO takes them). With a
  /// rate the VO runs in real-time mode (it drops frames it cannot keep up with).
  double feed_fps = 0;
  bool keep_rendered_depth = false;  ///< keep every RenderedDepth (for evaluation)
  /// Send the dataset's depth with the keyframes (a server fusing sensor
  /// depth, net::VoLinkOptions::send_sensor_depth); tandem_run sends none.
  bool send_sensor_depth = false;
  double finish_timeout_s = 600;
  /// Every window mapped (evaluation, the one-process demo): before each
  /// frame the feeder waits until the server has answered the window of the
  /// newest keyframe (its RenderedDepth came back), so at most one window is
  /// ever in flight and neither the client's nor the server's latest-wins
  /// coalescing drops one. Off (the real-time client's behaviour): frames
  /// are fed regardless and the server maps the newest window it can.
  bool wait_for_map = false;
  /// wait_for_map: longest wait for one answer before feeding on (a window
  /// whose map job sends no depth, e.g. a rejected window, must not stall
  /// the run); counted in PipelineSessionResult::map_wait_timeouts.
  double map_wait_timeout_s = 60;
};

struct RenderedSample {
  uint64_t keyframe_id = 0;
  SE3 T_world_cam;  ///< VO frame
  DepthMap depth;   ///< VO scale
};

/// One map of the VO and the session it went to. A tracking reset starts a
/// new map in an unrelated world frame and scale (KeyframeMessage::
/// map_index); its keyframes go to a new session (net::LinkVisualOdometry).
struct PipelineMap {
  int map_index = 0;                    ///< the VO's (0, 1, ...)
  net::SessionCredentials credentials;  ///< its session (empty if none was opened)
  uint64_t first_keyframe_id = 0;       ///< its oldest keyframe; later maps' ids are larger
  Trajectory trajectory;                ///< its frames (this map's frame and scale)
};

struct PipelineSessionResult {
  net::SessionCredentials credentials;  ///< the first session
  std::string session_id;               ///< the first session's
  Trajectory trajectory;                ///< every frame (after a reset: maps in unrelated frames), VO scale
  /// The maps in order, one per session (one unless the VO reset); their
  /// trajectories split `trajectory` at the resets.
  std::vector<PipelineMap> maps;
  vo::VoStats vo;
  net::ClientStats client;
  std::map<uint64_t, size_t> keyframe_frame;  ///< keyframe id -> dataset frame index
  std::vector<double> latency_ms;             ///< keyframe (VO callback) -> its RenderedDepth arrived
  std::vector<RenderedSample> rendered;       ///< when keep_rendered_depth
  size_t frames_fed = 0;
  double map_wait_s = 0;          ///< wait_for_map: time the feeder waited for the server
  size_t map_wait_timeouts = 0;   ///< wait_for_map: waits that gave up after map_wait_timeout_s
  double wall_s = 0;     ///< first frame to the end of the stream
  double vo_wall_s = 0;  ///< first frame to the VO's finish
};

/// Runs one session (opens it, streams, finishes the stream; the session
/// stays open on the server). Fails on a dataset, VO or connection error.
StatusOr<PipelineSessionResult> RunPipelineSession(const Dataset& dataset, const PipelineSessionOptions& options);

/// The paper-style per-stage table (client VO per frame / keyframe, server
/// stages per keyframe / window), to stdout.
void PrintStageTable(const service::StageTotals& server, const vo::VoStats& client);

}  // namespace tandem::apps
