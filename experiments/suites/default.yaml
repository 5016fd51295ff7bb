# The default robustness suite (forcerl robustness RUN): one factor at a time over its
# levels, other factors nominal, then all at once (each start draws every factor uniformly
# between its lowest and highest level).  Keys are those of the experiment's `perturbation`
# section (forcerl validate --explain).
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
