# The robustness suite of a spatial experiment (forcerl robustness RUN of a spatial run): one
# factor at a time over its levels, other factors nominal; then each named combination (its
# factors at the given levels at once, the others nominal); then all at once (each start
# draws every factor uniformly between its lowest and highest level).  Keys are those of a
# spatial experiment's `perturbation` section (forcerl validate panda --explain), the same
# file format as the planar suite (suites/default.yaml).
name: spatial
factors:
  # the plate's pose: along its normal, along world x and y, extra tilt about world x and y;
  # the opening moves with the plate, so a shift beyond the clearance (6 mm in panda) is a
  # plate of unknown pose the policy must find again
  plate_offset: [-0.02, -0.01, 0.0, 0.01, 0.02]        # m, along the plate's normal
  plate_shift_x: [-0.03, -0.01, 0.0, 0.01, 0.03]       # m
  plate_shift_y: [-0.03, -0.01, 0.0, 0.01, 0.03]       # m
  plate_tilt_x: [-10, -5, 0, 5, 10]                    # deg
  plate_tilt_y: [-10, -5, 0, 5, 10]                    # deg
  # contact
  friction_scale: [0, 0.5, 1, 2]                       # x mu
  stiffness_scale: [0.1, 1, 10]                        # x k
  # sensing: noise on what the policy observes (joint angles, speeds, the wrist F/T)
  joint_noise: [0, 0.005, 0.01]                        # rad, std
  velocity_noise: [0, 0.05, 0.1]                       # rad/s, std
  ft_noise: [0, 0.5, 1.0, 2.0]                         # N, std
  # actuation: the commanded force starts this late in each step (multiples of dt)
  delay: [0, 0.01, 0.02, 0.04]                         # s
combinations:
  # each mixes the plate's pose, its contact and sensing or actuation
  shifted-tilted-noisy: {plate_shift_x: 0.01, plate_tilt_y: 5, ft_noise: 1.0}
  high-soft-late: {plate_offset: 0.01, stiffness_scale: 0.1, delay: 0.02}
  low-sticky-noisy: {plate_offset: -0.01, friction_scale: 2, joint_noise: 0.005}
  tilted-stiff-late-noisy: {plate_tilt_x: -5, stiffness_scale: 10, delay: 0.01,
                            velocity_noise: 0.05}
