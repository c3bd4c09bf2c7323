# Preset for tandem_vo_run / tandem_bench_vo (the client's direct sparse VO).
# Every key is optional; absent keys keep the library defaults shown here.
# Unknown keys are errors. Pixel values refer to 640x480 images.

depth_mode: combined       # tracker depth: sparse (DSO) | combined (sparse first, dense elsewhere; TANDEM) | dense
                           # combined is the default: with no dense map it tracks exactly as sparse; with ground-truth
                           # depth handed in (stand-in for the server) ATE is that of sparse at normal speed (seed 1: 1.9-2.2 mm) and
                           # tracking survives 3x faster motion where sparse-only resets (seed 3: 7 mm vs 0.61 m). Not yet
                           # measured with the server's real ray-cast depth. Costs ~1.5x coarse tracking time with a map.
real_time: false           # true: never block the tracker, drop frames when behind (live camera)
input_queue_capacity: 2    # frames waiting for the tracker
offline_keyframe_lag: 2    # offline: frames tracked against the old reference while a keyframe is optimized (0 = wait at once;
                           # -1 = never wait: threaded, no frame dropped, runs differ through thread timing)
smooth_input: true         # 3x3 binomial pre-filter (removes aliasing of rendered images)
verbose: true              # log initialisation, keyframes, tracking loss

tracker:                   # coarse-to-fine direct alignment against the newest keyframe
  pyramid_levels: 5        # 640x480 -> 40x30
  max_points_per_level: 3000  # cap of reference pixels per level (dense pixels thinned first)
  min_dense_gradient: 3.0  # dense-depth pixels need this gradient (intensity/px)
  huber_threshold: 9.0     # Huber width (intensity units)
  outlier_threshold: 30.0  # residuals above this are outliers
  max_iterations: 12       # LM iterations per level
  retrack_factor: 1.5      # hypothesis retrial threshold (DSO's reTrackThreshold)
  affine_prior_weight: 0.0 # pull of the brightness transfer towards its guess (0 = free)

points:                    # candidate selection per keyframe
  target_points: 1500      # immature candidates per keyframe
  region_size_px: 32       # blocks of the adaptive gradient threshold
  gradient_threshold_add: 7.0  # threshold = block median gradient + this

tracer:                    # epipolar search of immature points
  max_search_px: 30.0      # longest search segment
  min_quality: 3.0         # second-best / best energy needed to activate
  max_interval_px: 8.0     # search interval needed to activate

window:                    # windowed photometric bundle adjustment (inverse depths eliminated first, Schur complement)
  solver: ceres            # ceres (Ceres Solver, the default) | lm (the project's own Levenberg-Marquardt, for comparison)
  ceres_linear_solver: dense_schur  # dense_schur | sparse_schur (both eliminate the inverse depths first)
  max_keyframes: 7         # keyframes in the window
  target_active_points: 2000  # active points over the window
  max_iterations: 6        # solver iterations per keyframe (accepted or rejected)
  max_solver_time_s: 0.25  # time limit per optimization (real-time mode only; offline runs are iteration-limited)
  huber_threshold: 9.0     # per pattern pixel
  num_threads: 1           # Ceres threads (the own LM is single-threaded); in real time the tracker owns the other core

keyframe:                  # DSO's keyframe criteria
  translation_flow_px: 25.0  # translation-only RMS flow that alone makes a keyframe
  flow_px: 50.0            # full RMS flow that alone makes a keyframe
  log_brightness: 0.5      # |log brightness ratio| that alone makes a keyframe
  rmse_factor: 2.0         # residual growth over the first frame against the keyframe

initializer:               # two-view initialisation
  min_parallax_px: 18.0    # median de-rotated corner flow needed
  max_frames: 45           # frames tried before restarting from a later frame
  num_features: 500        # corners tracked

photometric:               # optional photometric calibration of the input
  gamma: 1.0               # response x^(1/gamma) (synthetic photometric preset: 2.2)
  vignette_strength: 0.0   # cos^4 vignette strength (synthetic photometric preset: 0.3)
  response_file: ""        # DSO pcalib.txt (256 inverse-response values); overrides gamma
  vignette_file: ""        # vignette PNG; overrides vignette_strength
  use_exposure: false      # use the dataset's exposure times in the brightness model
