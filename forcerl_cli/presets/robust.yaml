# Training that survives the sim-to-real factors (docs/model.md, "Perturbations"): `fast`
# trained for 2,000 episodes with domain randomisation over the default robustness suite's
# ranges (experiments/suites/default.yaml).  Every episode draws each ranged factor
# uniformly from the run's generator, so training stays deterministic and resumable.
# `forcerl evaluate` tests the nominal task; `forcerl robustness RUN` sweeps the suite.
name: robust
seed: 0
wall:
  x1: 0.60
  gap_half: 0.10
  x2: 0.65
  stiffness: 1.0e4
  damping: 30.0
  side_walls: true
simulation:
  dt: 0.001
  step_duration: 0.5
learning:
  state: tool_position
  tool_bin_width: 0.10
  learning_rate: mean
  gamma: 0.9
  epsilon: 0.9
  epsilon_decay: 0.00035
  epsilon_min: 0.2
  success_bonus: 20.0
  terminal: absorb
episodes:
  count: 2000
  steps: 6
perturbation:
  wall_x_offset: [-0.05, 0.02]
  wall_tilt: [-10, 10]
  angle_noise: [0, 0.01]
  force_noise: [0, 1.0]
  delay: [0, 20]
  viscous_scale: [0.5, 2.0]
  wall_stiffness_scale: [0.1, 10]
  wall_friction: [0, 0.3]
