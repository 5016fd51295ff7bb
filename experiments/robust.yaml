# Training that survives the sim-to-real factors (docs/model.md, "Perturbations"): `fast`
# with 5 cm tool bins instead of 10, trained for 24,000 episodes (epsilon 0.9 -> 0 over
# them) with domain randomisation over ranges wider than the default robustness suite's
# (experiments/suites/default.yaml), so that every level the suite tests lies inside the
# training range, not at its edge, and a success credited to the step in which the hold
# began (learning.success_credit: hold_start).  Every episode draws each ranged factor
# uniformly from the run's generator, so training stays deterministic and resumable.
# `forcerl evaluate` tests the nominal task; `forcerl robustness RUN` runs the suite.
#
# Chosen on training seeds 0-9 and 700-709 (evaluation.seed 1001, robust-tuning.yaml);
# every step of the choice, with its figures and commands, is in docs/robustness.md ("How
# the settings were chosen").  Held out on training seeds 1100-1109, evaluation.seed
# 737373, 200 starts per condition of the default suite:
#   python benchmarks/robust_claim.py --seeds 1100-1109 --eval-seed 737373
# nominal 99.4 %, all at once 97.0 %, every factor alone >= 91.5 % on every seed; the worst
# seed is below 90 % in 2 of the 38 conditions, both far-wall combinations (lowest 87.0 %),
# so the per-seed bar is NOT met (docs/robustness.md, "The robust preset, on held-out
# seeds").  Training: 24,000 episodes, 45 s per run on average on 2 shared cores.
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
  tool_bin_width: 0.05
  learning_rate: mean
  gamma: 0.9
  epsilon: 0.9
  epsilon_decay: 0.0000375
  epsilon_min: 0.0
  success_bonus: 20.0
  terminal: absorb
  success_credit: hold_start
episodes:
  count: 24000
  steps: 6
perturbation:
  wall_x_offset: [-0.06, 0.025]     # suite: -0.05 ... 0.02 m
  wall_tilt: [-15, 15]              # suite: -10 ... 10 deg
  angle_noise: [0, 0.015]           # suite: 0 ... 0.01 rad
  force_noise: [0, 1.5]             # suite: 0 ... 1 N
  delay: [0, 30]                    # suite: 0 ... 20 ms
  viscous_scale: [0.4, 2.5]         # suite: 0.5 ... 2
  wall_stiffness_scale: [0.05, 40]  # suite: 0.1 ... 10
  wall_friction: [0, 0.8]           # suite: 0 ... 0.3
