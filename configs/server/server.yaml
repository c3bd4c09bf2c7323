# tandem_server preset (server/service, ServerOptions). Every key is optional;
# unknown keys are errors. Units: seconds, bytes; map sizes in the session's
# pose units (metres or VO scale).
max_sessions: 16                  # open sessions; OpenSession beyond: RESOURCE_EXHAUSTED
idle_timeout_s: 600               # no stream and no call this long: saved, then closed
max_receive_message_bytes: 16777216   # larger client messages: RESOURCE_EXHAUSTED
mesh_batch_bytes: 65536           # Draco bytes per MeshUpdate message (about)
max_keyframes_in_flight: 4        # per Track stream: reading pauses beyond (flow control)
log_events: true                  # one line per session event on stderr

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
  max_blocks: 200000              # TSDF blocks (6 KiB each); caps the client's MapParameters.max_blocks
  max_bytes_per_s: 64000000       # received keyframe bytes per second (0 = unlimited)
  burst_s: 2.0                    # rate bucket size, in seconds of max_bytes_per_s
  max_window: 32                  # members of a WindowUpdate

map:                              # defaults for MapParameters fields the client leaves at 0
  voxel_size_m: 0.01
  truncation_m: 0.04
  max_weight: 64
  min_depth_m: 0.05
  max_depth_m: 10.0
  budget_policy: evict_farthest   # or: refuse (when a session reaches max_blocks)
  map_threads: 1                  # CPU threads per map job
  mesh_steps_per_voxel: 256       # Draco lattice: step = voxel / this
  min_confidence: 0.5             # predicted depth below this confidence is not fused

dds:                              # mesh blocks over DDS (server/dds; Cyclone DDS)
  enabled: false                  # true: publish every session's blocks (keyed per session + block, reliable, transient-local)
  domain_id: 0                    # DDS domain, 0..230
  topic: tandem/mesh_blocks       # topic name; viewers: tandem_viewer --dds
  network_interface: ""           # "" = Cyclone's own config (CYCLONEDDS_URI); "127.0.0.1" = this host only
