# The default robustness suite (forcerl robustness RUN): one factor at a time over its
# levels, other factors nominal; then each named combination (its factors at the given
# levels at once, the others nominal); then all at once (each start draws every factor
# uniformly between its lowest and highest level).  Keys are those of the experiment's
# `perturbation` section (forcerl validate --explain).
name: default
factors:
  # m, the whole wall (x1 and x2); +5 cm would put the recess floor (x2 = 0.70 m) out of
  # the Table 3.1 arm's reach (0.68 m), so the suite stops at +2 cm
  wall_x_offset: [-0.05, -0.025, 0.0, 0.01, 0.02]
  wall_tilt: [-10, -5, 0, 5, 10]                      # deg, about (x1, 0)
  angle_noise: [0, 0.0025, 0.005, 0.01]               # rad, std on q1, q2 as measured
  force_noise: [0, 0.5, 1.0]                          # N, std on the measured contact force
  delay: [0, 5, 10, 20]                               # ms, command latency
  viscous_scale: [0.5, 1, 2]                          # x B1, B2 (drawn per joint in "all")
  wall_stiffness_scale: [0.1, 1, 10]                  # x k: 1e3 ... 1e5 N/m on the 1e4 wall
  wall_friction: [0, 0.1, 0.3]                        # Coulomb mu on every wall face
combinations:
  # each mixes the pose of the wall (offset, tilt), its contact (stiffness, friction, the
  # arm's viscous friction) and sensing (angle or force noise, delay); every level lies
  # inside the training ranges of experiments/robust.yaml
  tilted-soft-noisy: {wall_tilt: -10, wall_stiffness_scale: 0.1, angle_noise: 0.01}
  far-stiff-late: {wall_x_offset: 0.02, wall_stiffness_scale: 10, delay: 20}
  near-tilted-sticky: {wall_x_offset: -0.05, wall_tilt: 10, wall_friction: 0.3,
                       force_noise: 1.0}
  tilted-sluggish-late: {wall_tilt: 10, viscous_scale: 2, delay: 20, angle_noise: 0.005}
  far-tilted-loose-noisy: {wall_x_offset: 0.02, wall_tilt: -5, viscous_scale: 0.5,
                           wall_friction: 0.1, angle_noise: 0.01}
  stiff-sticky-tilted-late: {wall_x_offset: -0.025, wall_tilt: 5, wall_stiffness_scale: 10,
                             wall_friction: 0.3, delay: 10, angle_noise: 0.0025}
