// What the service benchmarks (tandem_bench_service: client VO + server;
// tandem_bench_server: ground-truth poses + server) measure per session and
// the tables they print, so both report the same quantities the same way.
//
// Per session count N: SessionMeasurement of each session ->
// SummarizeSessions -> one LoadRow; PrintLoadTable prints all rows, and
// PrintStageRows the per-stage table (ServerStageRows after the caller's
// client rows, if any).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "tandem/common/camera.h"
#include "tandem/common/image.h"
#include "tandem/common/status.h"
#include "tandem/service/session.h"

namespace tandem::bench {

/// p-th percentile (0..100) of `values` (linear interpolation; 0 when empty).
double Percentile(std::vector<double> values, double p);

/// "1,2,4,8" -> {1, 2, 4, 8}; each count in [1, 64].
StatusOr<std::vector<int>> ParseSessionCounts(const std::string& list);

/// a += b, field by field.
void AddStageTotals(service::StageTotals* a, const service::StageTotals& b);

/// One line of the per-stage table: mean milliseconds per `per` over `count`.
struct StageRow {
  std::string stage, per;
  double ms = 0;
  uint64_t count = 0;
};
/// The server's stages: MVS features per keyframe; MVS depth, fusion,
/// ray-cast, meshing, Draco and the whole map job per window.
std::vector<StageRow> ServerStageRows(const service::StageTotals& totals);
/// To stdout, with a header line.
void PrintStageRows(const std::vector<StageRow>& rows);

/// One session of a run, as the benchmarks record it.
struct SessionMeasurement {
  service::StageTotals stages;     ///< MappingServer::SessionStageTotals
  std::vector<double> latency_ms;  ///< keyframe handed to the client -> its rendered depth arrived
  uint64_t fused = 0, skipped = 0; ///< final keyframe statuses the client received
  uint64_t bytes_up = 0, bytes_down = 0;  ///< Track stream payload bytes
  size_t frames_fed = 0;
  size_t frames_tracked = 0;       ///< by the VO; frames_fed where there is none
  double feed_wall_s = 0;          ///< first frame to the last one fed (and the VO finished)
  double wall_s = 0;               ///< first frame to the end of the stream
};

/// When N sessions count as real time.
struct RealTimeCriteria {
  double max_p95_ms = 3000;        ///< keyframe -> rendered depth p95
  double max_skip = 0.5;           ///< share of windows skipped by latest-wins
  double min_tracked_share = 0.9;  ///< of the fed frames (VO benchmark only)
};

/// One session count's results.
struct LoadRow {
  int sessions = 0;
  double fed_fps = 0;        ///< frames fed per second, per session
  double tracked_fps = 0;    ///< frames tracked per second, per session
  double tracked_share = 0;  ///< tracked / fed
  double e2e_fps = 0;        ///< frames fed / (first frame -> end of stream), mean over sessions
  double p50 = 0, p95 = 0;   ///< latency (ms) over all sessions' keyframes
  size_t depths = 0;         ///< latency samples
  uint64_t fused = 0, skipped = 0;
  double skip = 0;           ///< skipped / (fused + skipped)
  double up = 0, down = 0;   ///< bytes/s per session (mean)
  double draco_bpt = 0;      ///< Draco bytes per triangle over all sessions
  bool real_time = false;
  std::string error;         ///< the first session's error, if any
};

/// Aggregates the sessions that finished; `errors` are the others' messages
/// (any error makes the row not real time).
LoadRow SummarizeSessions(int sessions, const std::vector<SessionMeasurement>& measured,
                          const std::vector<std::string>& errors, const RealTimeCriteria& criteria);

/// The load table (one row per session count) and the line "sessions kept
/// in real time: N". `with_tracking` adds the VO's tracked-frames column.
void PrintLoadTable(const std::vector<LoadRow>& rows, const RealTimeCriteria& criteria, bool with_tracking);
/// The largest session count whose row is real time (0 if none).
int SessionsKeptInRealTime(const std::vector<LoadRow>& rows);

/// Ground-truth depth `gt` (camera K) sampled at the pixels of `camera` (a
/// scaled / cropped version of K, as the MVS input is): nearest pixel along
/// the same ray; 0 outside K's image.
DepthMap ResampleToCamera(const DepthMap& gt, const PinholeCamera& K, const PinholeCamera& camera);

}  // namespace tandem::bench
