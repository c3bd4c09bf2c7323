#include "map_config.h"

namespace tandem::apps {

Status ReadMapConfig(ConfigReader& cfg, service::MapDefaults* m) {
  std::string source = service::DepthSourceKindName(m->depth_source);
  TANDEM_RETURN_IF_ERROR(cfg.GetChoice("depth_source", &source, {"sensor", "cva_mvsnet"}));
  TANDEM_ASSIGN_OR_RETURN(m->depth_source, service::ParseDepthSourceKind(source));

  ConfigReader map = cfg.Section("map");
  tsdf::TsdfOptions& t = m->tsdf;
  TANDEM_RETURN_IF_ERROR(map.Get("voxel_size_m", &t.voxel_size_m, 1e-4, 1.0));
  TANDEM_RETURN_IF_ERROR(map.Get("truncation_m", &t.truncation_m, 1e-4, 10.0));
  TANDEM_RETURN_IF_ERROR(map.Get("max_weight", &t.max_weight, 1.0, 1e6));
  TANDEM_RETURN_IF_ERROR(map.Get("min_depth_m", &t.min_depth_m, 0.0, 1e3));
  TANDEM_RETURN_IF_ERROR(map.Get("max_depth_m", &t.max_depth_m, 1e-3, 1e3));
  std::string policy = tsdf::BudgetPolicyName(t.budget_policy);
  TANDEM_RETURN_IF_ERROR(map.GetChoice("budget_policy", &policy, {"evict_farthest", "refuse"}));
  t.budget_policy = policy == "refuse" ? tsdf::BudgetPolicy::kRefuse : tsdf::BudgetPolicy::kEvictFarthest;
  TANDEM_RETURN_IF_ERROR(map.Get("map_threads", &m->map_threads, 1, 256));
  TANDEM_RETURN_IF_ERROR(map.Get("encode_threads", &m->encode_threads, 0, 256));
  TANDEM_RETURN_IF_ERROR(map.Get("mesh_interval_s", &m->mesh_interval_s, 0.0, 3600.0));
  TANDEM_RETURN_IF_ERROR(map.Get("mesh_min_change_voxels", &m->mesh_min_change_voxels, 0.0, 8.0));
  TANDEM_RETURN_IF_ERROR(map.Get("mesh_steps_per_voxel", &m->mesh_steps_per_voxel, 1, 4096));
  TANDEM_RETURN_IF_ERROR(map.Get("min_confidence", &m->min_confidence, 0.0, 1.0));
  TANDEM_RETURN_IF_ERROR(map.Get("consistency_views", &m->consistency.num_views, 0, 16));
  TANDEM_RETURN_IF_ERROR(map.Get("consistency_min_views", &m->consistency.min_consistent_views, 1, 16));
  TANDEM_RETURN_IF_ERROR(map.Get("consistency_max_rel_diff", &m->consistency.max_relative_difference, 1e-6, 0.999));
  TANDEM_RETURN_IF_ERROR(map.Get("raycast_downsample", &m->raycast_downsample, 0, 16));
  std::string device = service::MapDeviceName(m->device);
  TANDEM_RETURN_IF_ERROR(map.GetChoice("device", &device, {"auto", "cpu", "cuda"}));
  TANDEM_ASSIGN_OR_RETURN(m->device, service::ParseMapDevice(device));

  ConfigReader mvs = cfg.Section("mvs");
  service::MvsDepthOptions& o = m->mvs;
  TANDEM_RETURN_IF_ERROR(mvs.Get("weights", &o.weights_path));
  TANDEM_RETURN_IF_ERROR(mvs.Get("device", &o.device));
  TANDEM_RETURN_IF_ERROR(mvs.Get("cpu_width", &o.cpu_width, 32, 8192));
  TANDEM_RETURN_IF_ERROR(mvs.Get("cpu_height", &o.cpu_height, 32, 8192));
  TANDEM_RETURN_IF_ERROR(mvs.Get("cuda_width", &o.cuda_width, 0, 8192));
  TANDEM_RETURN_IF_ERROR(mvs.Get("cuda_height", &o.cuda_height, 0, 8192));
  TANDEM_RETURN_IF_ERROR(mvs.Get("num_views", &o.num_views, 2, 32));
  TANDEM_RETURN_IF_ERROR(mvs.Get("cuda_fp16", &o.cuda_fp16));
  TANDEM_RETURN_IF_ERROR(mvs.Get("depth_min_m", &o.depth_min_m, 1e-6, 1e3));
  TANDEM_RETURN_IF_ERROR(mvs.Get("initial_sparse_factor", &o.initial_sparse_factor, 1.0, 1e3));
  TANDEM_RETURN_IF_ERROR(mvs.Get("follow_factor", &o.follow_factor, 1.0, 1e3));
  TANDEM_RETURN_IF_ERROR(mvs.Get("fallback_mean_sparse_depth", &o.fallback_mean_sparse_depth, 0.0, 1e3));
  Status valid = o.Validate();
  if (!valid.ok()) return InvalidArgument(cfg.Where("mvs") + ": " + valid.message());
  return Status::Ok();
}

Status ReadSchedulerConfig(ConfigReader& cfg, service::SchedulerOptions* s) {
  ConfigReader sched = cfg.Section("scheduler");
  TANDEM_RETURN_IF_ERROR(sched.Get("num_workers", &s->num_workers, 1, 256));
  int per_lane = int(s->max_ordered_per_lane);
  TANDEM_RETURN_IF_ERROR(sched.Get("max_ordered_per_lane", &per_lane, 1, 100000));
  s->max_ordered_per_lane = size_t(per_lane);
  return Status::Ok();
}

}  // namespace tandem::apps
