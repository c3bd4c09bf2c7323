# Preset for tandem_render_sequence (synthetic indoor sequences).
# Every key is optional; absent keys keep the library defaults shown here.
# Unknown keys are errors. Lengths in metres, angles in degrees.

# Photometric preset used when --preset is not given: "clean" (no effects;
# the photometric section below is then checked but not applied) or
# "photometric" (apply the photometric section).
preset: clean

camera:
  width: 640        # image width (px); --width/--height rescale the intrinsics
  height: 480       # image height (px)
  fx: 420.0         # focal length x (px)
  fy: 420.0         # focal length y (px)
  cx: 319.5         # principal point x (px; pixel centres at integers)
  cy: 239.5         # principal point y (px)

scene:
  room_min_size_m: [4.0, 4.0, 2.5]  # lower bounds of room length, width, height
  room_max_size_m: [8.0, 8.0, 3.2]  # upper bounds (each drawn uniformly)
  min_objects: 6                    # number of objects drawn in [min, max]
  max_objects: 15
  object_min_size_m: 0.25           # smallest object extent
  object_max_size_m: 1.2            # largest horizontal object extent
  min_lights: 1                     # point lights near the ceiling, in [min, max]
  max_lights: 3
  curved_segments: 48               # tessellation of cylinders and spheres
  room_cell_m: 0.5                  # floor/wall/ceiling triangle grid size
  path_clearance_m: 0.5             # horizontal gap between objects and the camera band

trajectory:
  num_frames: 300     # frames to render (--frames overrides)
  fps: 30.0           # frame rate; timestamps are index / fps
  speed_mps: 0.45     # mean camera speed
  speed_scale: 1.0    # multiplies the speed and the wobble frequencies
  max_roll_deg: 3.0   # amplitude of the slow roll jitter
  clearance_m: 0.3    # minimum camera distance to every surface (checked)

render:
  num_threads: 0      # render threads; 0 = all cores (--threads overrides)
  near_plane_m: 0.05  # near clipping distance

# Applied with preset "photometric" (values of the built-in preset).
photometric:
  exposure_log_amplitude: 0.3     # smooth log-gain variation amplitude (0 = off)
  exposure_period_s: 6.0          # main period of the smooth variation
  exposure_step_probability: 0.01 # chance per frame of a sudden exposure step
  exposure_step_max_log: 0.3      # largest |log factor| of one step
  vignetting_strength: 0.3        # 0 = none, 1 = full cos^4 falloff
  gamma: 2.2                      # response curve x^(1/gamma); 1 = linear
  noise_sigma: 2.0                # Gaussian noise std-dev (8-bit levels)
  motion_blur_samples: 5          # views averaged per frame; 1 = no blur
  shutter_fraction: 0.5           # shutter time as a fraction of the frame interval
