# TSDF map parameters (server/tsdf, TsdfOptions). Units follow the poses:
# metres for ground truth, VO scale for a running session.
voxel_size_m: 0.01        # voxel edge; blocks are 8^3 voxels (8 cm at 1 cm)
truncation_m: 0.04        # TANDEM's fusion code: 4 voxels (its paper quotes 0.1)
max_weight: 64            # running-average weight cap
min_depth_m: 0.05         # depth outside [min, max] is not fused
max_depth_m: 10.0
max_blocks: 0             # memory budget in blocks of 6 KiB (0 = unlimited)
budget_policy: evict_farthest   # or: refuse
num_threads: 0            # CPU threads (0 = all cores)
