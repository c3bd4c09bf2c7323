# tandem_server preset (server/service, ServerOptions). Every key is optional;
# unknown keys are errors. Units: seconds, bytes; map sizes in the session's
# pose units (metres or VO scale).
max_sessions: 16                  # open sessions; OpenSession beyond: RESOURCE_EXHAUSTED
idle_timeout_s: 600               # no stream and no call this long: saved, then closed
max_receive_message_bytes: 16777216   # larger client messages: RESOURCE_EXHAUSTED
mesh_batch_bytes: 65536           # Draco bytes per MeshUpdate message (about)
max_keyframes_in_flight: 4        # per Track stream: reading pauses beyond (flow control)
log_events: true                  # one line per session event on stderr
gpus: all                         # GPUs sessions are placed on: all (every visible CUDA device) or a list, e.g. [0, 1];
                                  # each session goes to the one with the fewest sessions, then the fewest accounted bytes,
                                  # then the lowest index, and runs its CUDA map and CVA-MVSNet there (one engine per GPU).
                                  # No GPU in use: sessions run on the CPU (the list is then ignored, logged)
gpu_memory_limit_mib: 0           # per GPU, 0 = no limit: MVS engine (measured after warm-up) + per session its block budget
                                  # x 6272 B + 32 B per camera pixel + 32 MiB + the MVS features of mvs.num_views + 1 keyframes
                                  # must fit, else OpenSession/LoadSession: RESOURCE_EXHAUSTED; with a limit a CUDA map
                                  # allocates its block budget at open and never grows (a full map follows map.budget_policy).
                                  # Needs session.max_blocks > 0; CPU sessions are not bound by it
depth_source: cva_mvsnet          # what each session fuses: cva_mvsnet (CVA-MVSNet on the keyframe window; needs a
                                  # LibTorch build, else the server refuses to start and says so) or sensor (the depth
                                  # the client sends with each keyframe, tandem_client --send-depth)

tls:                              # TLS of the gRPC port; all three empty = insecure (plain text; logged at start)
  cert_file: ""                   # PEM certificate chain of the server (with key_file: TLS on)
  key_file: ""                    # PEM private key of cert_file
  client_ca_file: ""              # optional PEM CA: clients must then present a certificate it signed (mutual TLS)
                                  # paths are relative to the server's working directory

scheduler:
  num_workers: 2                  # map-work threads shared by all sessions (CPU path)
  max_ordered_per_lane: 32        # queued messages/calls per session

session:                          # per-session limits
  max_keyframes: 10000
  max_blocks: 200000              # TSDF blocks (6 KiB each); caps the client's MapParameters.max_blocks, and a loaded
                                  # session's saved budget; a saved map holding more blocks than this is not loaded
                                  # (LoadSession: FAILED_PRECONDITION with both numbers; raise the limit to load it)
  max_bytes_per_s: 64000000       # received keyframe bytes per second (0 = unlimited)
  burst_s: 2.0                    # rate bucket size, in seconds of max_bytes_per_s (also the largest keyframe accepted)
  max_window: 32                  # members of a WindowUpdate

map:                              # defaults for MapParameters fields the client leaves at 0
  voxel_size_m: 0.01
  truncation_m: 0.04
  max_weight: 64
  min_depth_m: 0.05
  max_depth_m: 10.0
  budget_policy: evict_farthest   # or: refuse (when a session reaches max_blocks)
  map_threads: 1                  # CPU threads per map job
  encode_threads: 0               # threads Draco-coding a window's changed blocks (0 = all hardware threads)
  mesh_interval_s: 1.0            # seconds between a session's mesh updates to viewers (meshing + Draco of the blocks changed
                                  # since the last one; a block changed by several windows is coded once); 0 = every window.
                                  # A keyframe's fusion changes ~7400 blocks, ~950k triangles at 1 cm: Draco ~0.56 s of one
                                  # core (tandem_bench_mesh_codec), so coding every window does not keep 8 sessions in real time
  mesh_min_change_voxels: 0.1     # a changed block goes to viewers when a vertex moved by more than this (voxels), its triangles
                                  # changed or a colour moved by > 8/255, against what they hold (so they never drift further);
                                  # the end of a client's stream, DownloadMesh and save/close send every difference. 0 = every
                                  # changed block. 12 keyframes 4 frames apart: 52 % of the changed blocks sent at the sixth,
                                  # 37 % at the twelfth (tandem_bench_mesh_codec)
  mesh_steps_per_voxel: 256       # Draco lattice: step = voxel / this
  min_confidence: 0.5             # predicted depth below this confidence is not fused (TANDEM's confidence mask; with the
                                  # committed weights the stage-3 confidence is >= 0.95 almost everywhere, so it drops little)
  consistency_views: 2            # cva_mvsnet depth: multi-view consistency before fusion (MVSNet-style depth-map fusion): a
  consistency_min_views: 1        # pixel is fused only if, reprojected into >= consistency_min_views of the session's last
  consistency_max_rel_diff: 0.02  # consistency_views predicted depth maps, its depth agrees within this share of theirs;
                                  # pixels it leaves are checked once more against the next prediction (the first reference
                                  # has nothing before it). 0 views = off. Demo (CPU, 160x128, 90 frames): 60 % of the pixels
                                  # fused, abs-rel 0.095 -> 0.067, mesh accuracy 42 -> 16 cm (floaters gone), ratio 31 -> 18 %
  raycast_downsample: 0           # depth sent to the tracker: ray-cast at the camera size / this, upsampled to the camera
                                  # size (bilinear on smooth surfaces, nearest at edges); 0 = auto: about the resolution of the
                                  # depth the map is fused from (camera / fused size): 4 with CVA-MVSNet on the CPU at 160x128
                                  # (640x480 -> 160x120; as accurate as full size there), 1 on CUDA (640x480) and for sensor depth
  device: auto                    # TSDF map: auto = CUDA (CudaTsdfMap) when built with CUDA and a GPU is present,
                                  # else the CPU (TsdfMap); cpu; cuda (start fails without a GPU). Logged at start.

mvs:                              # CVA-MVSNet (server/mvs), used when depth_source is cva_mvsnet
  weights: ""                     # weight file; "" = $TANDEM_MVS_WEIGHTS, else the committed weights for the device:
                                  # CUDA: server/mvs/weights/cva_mvsnet_gpu640x480_seed1_step3000.safetensors (trained at 640x480),
                                  # CPU: server/mvs/weights/cva_mvsnet_cpu160x128_seed1_step1274.safetensors (trained at 160x128,
                                  # better at that size); a missing file is an error at start naming the path
  device: auto                    # auto = CUDA when LibTorch has CUDA and a GPU is present, else cpu; cpu; cuda[:N]
  cpu_width: 160                  # network input on the CPU (multiples of 32): the camera is scaled to cover it and
  cpu_height: 128                 # centre-cropped, intrinsics adjusted (640x480 -> x4/15 = 171x128 -> 5 columns off left, 6 right);
                                  # the CPU weights were trained at 160x128 (abs-rel 0.16 there vs 0.51 at 320x224)
  cuda_width: 0                   # network input on CUDA; 0 = the camera size cropped to multiples of 32 (640x480 as is)
  cuda_height: 0
  num_views: 7                    # reference (second-newest keyframe) + up to 6 sources of the window (TANDEM: 7)
  cuda_fp16: true                 # half-precision network on CUDA (fp32 geometry, softmax and regression)
  depth_min_m: 0.01               # depth range rule (TANDEM): d_min
  initial_sparse_factor: 10.0     # first d_max = 10 x the keyframe's mean sparse VO depth (Keyframe.mean_sparse_depth)
  follow_factor: 1.5              # later d_max = 1.5 x the previous window's largest predicted depth
  fallback_mean_sparse_depth: 0   # used when a client sends no mean sparse depth; 0 = such a window is an error

dds:                              # mesh blocks over DDS (server/dds; Cyclone DDS)
  enabled: false                  # true: publish every session's blocks (keyed per session + block, reliable, transient-local)
  domain_id: 0                    # DDS domain, 0..230
  topic: tandem/mesh_blocks       # topic name; viewers: tandem_viewer --dds
  network_interface: ""           # "" = Cyclone's own config (CYCLONEDDS_URI); "127.0.0.1" = this host only
