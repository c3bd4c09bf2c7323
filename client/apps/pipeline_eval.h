// tandem_run's evaluation of a run against the ground truth of a synthetic
// sequence, map by map. After a tracking reset the VO starts a new map in
// its own world frame and scale, and its keyframes go to a new session
// (<name>-N); a run then has several maps (PipelineSessionResult::maps),
// and each is evaluated on its own: ATE of its frames after their own
// Sim(3) alignment, depth of its keyframes scaled by that alignment, and its
// session's mesh aligned by it.
#pragma once

#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "pipeline_session.h"
#include "tandem/common/mesh.h"
#include "tandem/eval/depth_metrics.h"
#include "tandem/eval/mesh_metrics.h"
#include "tandem/eval/trajectory_metrics.h"

namespace tandem::apps {

/// MVS depth as a session fused it (MapDefaults::depth_observer).
struct FusedDepth {
  uint64_t keyframe_id = 0;
  DepthMap depth;  ///< VO scale; confidence mask and consistency filter applied
  PinholeCamera camera;
};

/// What a server's depth observer saw, by session (thread-safe; copies
/// share the log). A reference's pixels that are confirmed and fused a
/// window later join its depth.
class FusedDepthLog {
 public:
  service::DepthObserver Observer() const;
  std::vector<FusedDepth> Of(const std::string& session_id) const;

 private:
  struct State {
    mutable std::mutex mutex;
    std::vector<std::pair<std::string, FusedDepth>> fused;
  };
  std::shared_ptr<State> state_ = std::make_shared<State>();
};

/// The mean rotation left between the Sim(3)-aligned estimate's
/// orientations and the ground truth's (the alignment fits positions only,
/// which leave the rotation about a short path loose), and the alignment
/// with it removed (about the ground-truth centroid of the frames).
struct OrientationResidual {
  double angle_deg = 0;
  Sim3 refined;  ///< T_gt_vo with the residual rotation applied
  size_t frames = 0;
};
OrientationResidual ResidualRotation(const Trajectory& gt, const Trajectory& est, const Sim3& T_gt_vo);

struct MapEvalOptions {
  /// Points sampled on each mesh (a fixed budget keeps the evaluation to
  /// seconds on 2 cores: about 1 sample per 2 cm^2 of a 6 x 6 m room).
  size_t mesh_samples = 300000;
};

/// One map's (= one session's) evaluation.
struct MapEvaluation {
  size_t number = 1;           ///< map N (1-based) of the run
  std::string session_id;      ///< "" when no session took it
  size_t frames = 0, keyframes = 0;
  double first_timestamp = 0, last_timestamp = 0;
  std::optional<eval::TrajectoryEvaluation> trajectory;  ///< ATE (Sim(3)); empty: trajectory_error says why
  std::string trajectory_error;
  double scale = 0;  ///< the alignment's scale (0 without an ATE)
  OrientationResidual residual;
  eval::DepthMetricsAccumulator mvs_depth, raycast_depth;
  size_t mesh_triangles = 0;
  std::optional<eval::MeshMetrics> mesh, mesh_refined;  ///< empty: mesh_note says why
  std::string mesh_note;
  TriangleMesh mesh_aligned;  ///< the mesh in the ground-truth frame (when evaluated)
};

/// Evaluates map `index` of `run`: its frames against the dataset's
/// ground truth, its keyframes' fused depth (`fused`: its session's) and
/// ray-cast depth against the dataset's depth, and `mesh` (its session's,
/// VO frame) against `gt_mesh` (null or empty: no mesh evaluation).
MapEvaluation EvaluateMap(const Dataset& dataset, const PipelineSessionResult& run, size_t index,
                          const std::vector<FusedDepth>& fused, const TriangleMesh& mesh,
                          const TriangleMesh* gt_mesh, const MapEvalOptions& options = {});

/// The evaluation's lines (stdout), headed by the session and map they
/// cover ("session 2 of 2: <id>, map 2 (after VO reset 1): ...").
void PrintMapEvaluation(const MapEvaluation& e, size_t num_maps);

/// Frames over all maps and the RMSE of their ATE errors, each map aligned
/// on its own (maps without an ATE left out); the maps that had one.
struct CombinedAte {
  size_t frames = 0, maps = 0;
  double rmse_m = 0;
};
CombinedAte CombineAte(const std::vector<MapEvaluation>& maps);

/// Sums per-session stage totals (the stage table of a run with several sessions).
void AddStageTotals(const service::StageTotals& t, service::StageTotals* sum);

}  // namespace tandem::apps
