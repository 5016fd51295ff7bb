# `fast` for 300 episodes: 26 x 0.5 s steps, 0.14 m tool bins, 26 replay sweeps, epsilon from
# 0.55 down to 0.054 by episode 248 (docs/sweeps.md, "fast-300: chosen on the worst seed").
# How it was chosen: sweep 3's pick (trial 53 of 'fast-300-robust', found on seeds 0-14 and
# picked on 20-39) had seeds at 60 % on seeds 0-29; a search by hand that ranked variants by
# their worst seed (tuning seeds 0-29, then 30-59; the default evaluation starts, seed
# 20250401) changed four of its keys: tool_bin_width 0.167 -> 0.14, episodes.steps 17 -> 26,
# gamma 0.778 -> 0.85, epsilon_decay 0.00345 -> 0.002.  On the tuning seeds 0-59: 98.5 %
# mean, worst seed 92.5 %; on seeds 60-119 (checked after the choice): 98.5 %, worst 75 %
# (one seed below 90 %):
#   python benchmarks/seed_search.py experiments/fast-300.yaml --seeds 0-59
# What it achieves, on held-out training seeds 500-519 and evaluation starts never used
# (evaluation.seed=61061, 200 each), after 300 episodes:
#   python benchmarks/claims.py --only fast-300
# 94.7 % mean (95 % t-interval 88.8-100 %), worst seed 44.5 % (seed 509; one more at 81 %,
# the other 18 at 94.5-100 %): the target (mean >= 95 %, every seed >= 90 %) is NOT met.
# Sweep 3's settings on the same seeds and starts: 95.4 % (93.2-97.6 %), worst 83 %, five
# seeds below 90 %.  Training: 3,213 env steps per run on average (trial 53: 2,583), 2.2 s
# per run on a loaded machine (load 11-15).
name: fast-300
seed: 0
arm:
  m1: 17.9
  I1: 0.54
  J1: 0.167
  l1: 0.4
  lc1: 0.277
  B1: 3.0
  Fc1: 0.0
  m2: 3.25
  I2: 0.04
  J2: 0.019
  l2: 0.28
  lc2: 0.09
  B2: 0.6
  Fc2: 0.0
  gravity: 0.0
wall:
  x1: 0.6
  gap_half: 0.1
  x2: 0.65
  stiffness: 10000.0
  damping: 30.0
  side_walls: true
control:
  force: 10.0
  n_actions: 37
simulation:
  dt: 0.001
  step_duration: 0.5
  integrator: semi_implicit_euler
  success_hold: 0.1
  max_joint_speed: 200.0
learning:
  state: tool_position
  n_bins: 25
  tool_bin_width: 0.14
  velocity_bins: 0
  velocity_limit: 1.0
  alpha: 0.620333904042553
  learning_rate: mean
  gamma: 0.85
  epsilon: 0.5508501587505857
  epsilon_decay: 0.002
  epsilon_min: 0.053857150171662135
  success_bonus: 13.846029512344444
  replay_sweeps: 26
  terminal: absorb
episodes:
  count: 300
  steps: 26
  start_x_min: 0.1
  filter_lambda: 0.01
  filter_lambda_heavy: 0.001
evaluation:
  duration: 6.0
  starts: 200
  seed: 20250401
  lookup: step
  hold_kp: 1.0
  hold_ki: 10.0
  hold_damping: 900.0
  hold_tangential_damping: 100.0
  hold_force_limit: 30.0
  settle_band: 0.02
  eval_every: 0
  eval_starts: 20
