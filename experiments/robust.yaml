# Training that survives the sim-to-real factors (docs/model.md, "Perturbations"): `fast`
# with 5 cm tool bins instead of 10, trained for 24,000 episodes (epsilon 0.9 -> 0 over
# them) with domain randomisation over ranges wider than the default robustness suite's
# (experiments/suites/default.yaml), so that every level the suite tests lies inside the
# training range, not at its edge, and a success credited to the step in which the hold
# began (learning.success_credit: hold_start).  Every episode draws each ranged factor
# uniformly from the run's generator, so training stays deterministic and resumable.
# `forcerl evaluate` tests the nominal task; `forcerl robustness RUN` runs the suite
# (docs/robustness.md).
#
# Chosen with evaluation starts of evaluation.seed = 1001 (100 per condition), on the
# suite's hardest levels and its six combinations (robust-tuning.yaml), by the worst seed
# over the 20 conditions, on training seeds 0-9: the suite's own ranges at 2,000 episodes
# (the earlier preset) 30 of 38 conditions below 90 % on some seed (worst 40 %); wider
# ranges, friction up to 0.6, 12,000 episodes 2 of 20 (worst 58 %; held out on seeds
# 300-309 it left 10 of 38 conditions with a seed below 90 %, so 300-309 became tuning
# seeds too); with hold_start, epsilon down to 0, stiffness up to x40 and friction up to 0.8,
# 2 of 20 (worst 87 %; held out on seeds 700-709, evaluation.seed 515151, 3 of 38, lowest
# 67.5 %, so 700-709 became tuning seeds too); the same with 5 cm bins and 24,000 episodes,
# 0 of 20, worst 90 % (held out on seeds 900-909, evaluation.seed 626262, 3 of 38, lowest
# 85.0 %, all combinations).  Then on training seeds 0-9 and 700-709 together: that preset
# 2 of 20, worst 73 % (far-stiff-late: 20 ms of delay, the edge of its training range);
# delay up to 30 ms, angle noise up to 0.015 rad and force noise up to 1.5 N (this file)
# 2 of 20, worst 89 %; the same with 36,000 episodes 2 of 20, worst 89 %; with delay up to
# 40 ms 2 of 20, worst 65 %.  Held out: training seeds 1100-1109, evaluation.seed 737373,
# 200 starts per condition, the default suite:
#   python benchmarks/robust_claim.py --seeds 1100-1109 --eval-seed 737373
# mean of the seeds: nominal 99.4 %, all at once 97.0 %, every level and combination >= 92 %,
# every factor alone >= 91.5 % on every seed; but the worst seed falls below 90 % in 2 of the
# 38 conditions, both combinations with the wall 2 cm further away (far-stiff-late 87.0 %,
# seed 1106; far-tilted-loose-noisy 88.5 %, seed 1109, and 89.0 %, seed 1105), and 7 of the
# 10 seeds keep 90 % everywhere: the per-seed bar is NOT met (docs/robustness.md, "The
# robust preset, on held-out seeds").  Training: 24,000 episodes, 45 s per run on average
# on 2 shared cores.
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
