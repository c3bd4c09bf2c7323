#include "bench_report.h"

#include <algorithm>
#include <cmath>
#include <cstdio>

namespace tandem::bench {

double Percentile(std::vector<double> v, double p) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const double pos = std::clamp(p, 0.0, 100.0) / 100.0 * double(v.size() - 1);
  const size_t i = size_t(pos);
  const double f = pos - double(i);
  return i + 1 < v.size() ? v[i] * (1 - f) + v[i + 1] * f : v[i];
}

StatusOr<std::vector<int>> ParseSessionCounts(const std::string& s) {
  std::vector<int> out;
  size_t pos = 0;
  while (true) {
    const size_t comma = s.find(',', pos);
    const std::string item = s.substr(pos, comma == std::string::npos ? std::string::npos : comma - pos);
    size_t used = 0;
    int n = 0;
    try {
      n = std::stoi(item, &used);
    } catch (const std::exception&) {
      used = 0;
    }
    if (item.empty() || used != item.size() || n < 1 || n > 64) {
      return InvalidArgument("session counts '" + s + "': '" + item + "' is not a count in [1, 64]");
    }
    out.push_back(n);
    if (comma == std::string::npos) break;
    pos = comma + 1;
  }
  return out;
}

void AddStageTotals(service::StageTotals* a, const service::StageTotals& b) {
  a->keyframes += b.keyframes;
  a->features_ms += b.features_ms;
  a->map_jobs += b.map_jobs;
  a->depth_estimates += b.depth_estimates;
  a->depth_ms += b.depth_ms;
  a->fusions += b.fusions;
  a->fusion_ms += b.fusion_ms;
  a->meshing_ms += b.meshing_ms;
  a->draco_ms += b.draco_ms;
  a->raycasts += b.raycasts;
  a->raycast_ms += b.raycast_ms;
  a->map_job_ms += b.map_job_ms;
  a->draco_blocks += b.draco_blocks;
  a->draco_bytes += b.draco_bytes;
  a->draco_triangles += b.draco_triangles;
}

std::vector<StageRow> ServerStageRows(const service::StageTotals& t) {
  auto per = [](double total, uint64_t n) { return n ? total / double(n) : 0.0; };
  return {
      {"MVS features", "keyframe", per(t.features_ms, t.keyframes), t.keyframes},
      {"MVS depth (cached feat.)", "window", per(t.depth_ms, t.depth_estimates), t.depth_estimates},
      {"fusion", "window", per(t.fusion_ms, t.fusions), t.fusions},
      {"ray-cast (+PNG)", "window", per(t.raycast_ms, t.raycasts), t.raycasts},
      {"meshing", "window", per(t.meshing_ms, t.map_jobs), t.map_jobs},
      {"Draco", "window", per(t.draco_ms, t.map_jobs), t.map_jobs},
      {"whole map job", "window", per(t.map_job_ms, t.map_jobs), t.map_jobs},
  };
}

void PrintStageRows(const std::vector<StageRow>& rows) {
  std::printf("  %-26s %-10s %10s %8s\n", "stage", "per", "ms", "count");
  for (const StageRow& r : rows) {
    std::printf("  %-26s %-10s %10.2f %8llu\n", r.stage.c_str(), r.per.c_str(), r.ms,
                static_cast<unsigned long long>(r.count));
  }
}

LoadRow SummarizeSessions(int sessions, const std::vector<SessionMeasurement>& measured,
                          const std::vector<std::string>& errors, const RealTimeCriteria& criteria) {
  LoadRow row;
  row.sessions = sessions;
  if (!errors.empty()) row.error = errors.front();
  service::StageTotals totals;
  std::vector<double> latency;
  double fed = 0, tracked = 0, feed_wall = 0, e2e = 0, up = 0, down = 0;
  for (const SessionMeasurement& m : measured) {
    AddStageTotals(&totals, m.stages);
    latency.insert(latency.end(), m.latency_ms.begin(), m.latency_ms.end());
    row.fused += m.fused;
    row.skipped += m.skipped;
    fed += double(m.frames_fed);
    tracked += double(m.frames_tracked);
    feed_wall += m.feed_wall_s;
    const double wall = std::max(1e-9, m.wall_s);
    e2e += double(m.frames_fed) / wall;
    up += double(m.bytes_up) / wall;
    down += double(m.bytes_down) / wall;
  }
  const double n = std::max<double>(1, double(measured.size()));
  row.fed_fps = fed / std::max(1e-9, feed_wall);
  row.tracked_fps = tracked / std::max(1e-9, feed_wall);
  row.tracked_share = fed > 0 ? tracked / fed : 0;
  row.e2e_fps = e2e / n;
  row.p50 = Percentile(latency, 50);
  row.p95 = Percentile(latency, 95);
  row.depths = latency.size();
  const double finals = double(row.fused + row.skipped);
  row.skip = finals > 0 ? double(row.skipped) / finals : 0;
  row.up = up / n;
  row.down = down / n;
  row.draco_bpt = totals.draco_triangles ? double(totals.draco_bytes) / double(totals.draco_triangles) : 0;
  row.real_time = row.error.empty() && !latency.empty() && row.p95 <= criteria.max_p95_ms &&
                  row.skip <= criteria.max_skip && row.tracked_share >= criteria.min_tracked_share;
  return row;
}

void PrintLoadTable(const std::vector<LoadRow>& rows, const RealTimeCriteria& c, bool with_tracking) {
  std::printf("\n%8s %9s", "sessions", "fed fps");
  if (with_tracking) std::printf(" %9s", "tracked");
  std::printf(" %8s %9s %9s %11s %11s %11s %9s %9s\n", "e2e fps", "lat p50", "lat p95", "skip", "up B/s",
              "down B/s", "Draco B/t", "realtime");
  for (const LoadRow& r : rows) {
    std::printf("%8d %9.2f", r.sessions, r.fed_fps);
    if (with_tracking) std::printf(" %8.0f%%", 100 * r.tracked_share);
    char skip[32];
    std::snprintf(skip, sizeof(skip), "%.0f%% %llu/%llu", 100 * r.skip, (unsigned long long)r.skipped,
                  (unsigned long long)(r.fused + r.skipped));
    std::printf(" %8.2f %7.0fms %7.0fms %11s %11.0f %11.0f %9.2f %9s\n", r.e2e_fps, r.p50, r.p95, skip, r.up,
                r.down, r.draco_bpt, r.real_time ? "yes" : "no");
  }
  std::printf("(fed fps and up/down B/s per session; latency keyframe -> rendered depth over all sessions; skip: "
              "windows skipped by latest-wins / final statuses; realtime: p95 <= %.0f ms, skip <= %.0f %%",
              c.max_p95_ms, 100 * c.max_skip);
  if (with_tracking) std::printf(", >= %.0f %% of fed frames tracked", 100 * c.min_tracked_share);
  std::printf(", no session error)\n");
  for (const LoadRow& r : rows) {
    if (!r.error.empty()) std::printf("  %d sessions: error: %s\n", r.sessions, r.error.c_str());
  }
  std::printf("sessions kept in real time: %d\n", SessionsKeptInRealTime(rows));
}

int SessionsKeptInRealTime(const std::vector<LoadRow>& rows) {
  int kept = 0;
  for (const LoadRow& r : rows) {
    if (r.real_time) kept = std::max(kept, r.sessions);
  }
  return kept;
}

DepthMap ResampleToCamera(const DepthMap& gt, const PinholeCamera& K, const PinholeCamera& camera) {
  DepthMap out(camera.width, camera.height, 0.0f);
  for (int y = 0; y < camera.height; ++y) {
    const int v = int(std::lround((y - camera.cy) / camera.fy * K.fy + K.cy));
    for (int x = 0; x < camera.width; ++x) {
      const int u = int(std::lround((x - camera.cx) / camera.fx * K.fx + K.cx));
      if (gt.inside(u, v)) out(x, y) = gt(u, v);
    }
  }
  return out;
}

}  // namespace tandem::bench
