# The synthetic "photometric" preset's known calibration (gamma 2.2, vignette 0.3).
photometric:
  gamma: 2.2
  vignette_strength: 0.3
