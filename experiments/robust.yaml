# Training that survives the sim-to-real factors (docs/model.md, "Perturbations"): `fast`
# trained for 12,000 episodes (epsilon 0.9 -> 0 over them) with domain randomisation over
# ranges wider than the default robustness suite's (experiments/suites/default.yaml), so
# that every level the suite tests lies inside the training range, not at its edge, and a
# success credited to the step in which the hold began (learning.success_credit: hold_start).
# Every episode draws each ranged factor uniformly from the run's generator, so training
# stays deterministic and resumable.  `forcerl evaluate` tests the nominal task; `forcerl
# robustness RUN` runs the suite (docs/robustness.md).
#
# Chosen on training seeds 0-9 with evaluation starts of evaluation.seed = 1001 (100 per
# condition), on the suite's hardest levels and its six combinations (robust-tuning.yaml):
# the suite's own ranges at 2,000 episodes (the earlier preset) left 30 of 38 conditions
# below 90 % on some seed (worst 40 %); wider ranges at 6,000 episodes 9 of 20 (worst 70 %);
# friction up to 0.6 and 12,000 episodes 2 of 20 (worst 58 %, one seed on
# stiff-sticky-tilted-late; held out on seeds 300-309 it left 10 of 38 conditions with a
# seed below 90 %, lowest 53.5 %, so 300-309 became tuning seeds too); 24,000 episodes 3 of
# 20 (worst 64 %); that with hold_start 3 of 20 (worst 54 %), and with epsilon down to 0 as
# well 3 of 20 (worst 59 %); with stiffness up to x40 and friction up to 0.8 as well (this
# file) 2 of 20, worst 87 % (far-tilted-loose-noisy), stiff-sticky-tilted-late 91 %.
# Held out (training seeds 700-709, evaluation.seed = 515151, 200 starts per condition,
# the default suite):
#   python benchmarks/robust_claim.py --seeds 700-709 --eval-seed 515151
# mean of the seeds: nominal 99.6 %, all at once 96.4 %, every level and combination >= 92 %;
# but the worst seed falls below 90 % in 3 of the 38 conditions (stiff-sticky-tilted-late
# 67.5 %, seed 700, and 72 %, seed 703; tilted-soft-noisy 87.5 %, seed 703; viscous x0.5
# 88.5 %, seed 708), and 7 of the 10 seeds keep 90 % everywhere: the per-seed bar is NOT met
# (docs/robustness.md, "The robust preset, on held-out seeds").  Training: 12,000 episodes,
# 72.5 s per run on average on 2 shared cores (load 9-17).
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
  epsilon_decay: 0.000075
  epsilon_min: 0.0
  success_bonus: 20.0
  terminal: absorb
  success_credit: hold_start
episodes:
  count: 12000
  steps: 6
perturbation:
  wall_x_offset: [-0.06, 0.025]     # suite: -0.05 ... 0.02 m
  wall_tilt: [-15, 15]              # suite: -10 ... 10 deg
  angle_noise: [0, 0.01]
  force_noise: [0, 1.0]
  delay: [0, 20]
  viscous_scale: [0.4, 2.5]         # suite: 0.5 ... 2
  wall_stiffness_scale: [0.05, 40]  # suite: 0.1 ... 10
  wall_friction: [0, 0.8]           # suite: 0 ... 0.3
