// Reading the map work's keys of a server preset (configs/server/server.yaml):
// the top-level depth_source, the map: section and the mvs: section, into
// service::MapDefaults. Shared by tandem_server and the one-process
// commands (tandem_run, tandem_bench_service) so all read one format.
#pragma once

#include "tandem/common/config.h"
#include "tandem/service/session.h"

namespace tandem::apps {

/// Reads depth_source, map.* and mvs.* of `cfg` (absent keys keep the
/// defaults). The caller calls cfg.Finish() for the keys it reads itself.
Status ReadMapConfig(ConfigReader& cfg, service::MapDefaults* map);

/// Reads only the scheduler: section (num_workers, max_ordered_per_lane).
Status ReadSchedulerConfig(ConfigReader& cfg, service::SchedulerOptions* scheduler);

}  // namespace tandem::apps
