# The suite on which the robust preset's settings were chosen (benchmarks/robust_claim.py
# --suite): the default suite's hardest levels (those a seed of the earlier preset fell
# below 90 % at), each factor's nominal level, and all six combinations of the default suite;
# 20 conditions, half the cost of the default suite.  Not for claims: the default suite is.
name: robust-tuning
factors:
  wall_x_offset: [0.0, 0.02]
  wall_tilt: [-10, 0, 10]
  viscous_scale: [0.5, 1, 2]
  wall_stiffness_scale: [1, 10]
  wall_friction: [0, 0.3]
combinations:
  tilted-soft-noisy: {wall_tilt: -10, wall_stiffness_scale: 0.1, angle_noise: 0.01}
  far-stiff-late: {wall_x_offset: 0.02, wall_stiffness_scale: 10, delay: 20}
  near-tilted-sticky: {wall_x_offset: -0.05, wall_tilt: 10, wall_friction: 0.3,
                       force_noise: 1.0}
  tilted-sluggish-late: {wall_tilt: 10, viscous_scale: 2, delay: 20, angle_noise: 0.005}
  far-tilted-loose-noisy: {wall_x_offset: 0.02, wall_tilt: -5, viscous_scale: 0.5,
                           wall_friction: 0.1, angle_noise: 0.01}
  stiff-sticky-tilted-late: {wall_x_offset: -0.025, wall_tilt: 5, wall_stiffness_scale: 10,
                             wall_friction: 0.3, delay: 10, angle_noise: 0.0025}
