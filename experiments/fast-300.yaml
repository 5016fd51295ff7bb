# `fast` for 300 episodes: 26 x 0.5 s steps, 0.14 m tool bins, 26 replay sweeps, epsilon from
# 0.55 down to 0 by episode 276, a success credited to the step in which the hold began
# (learning.success_credit: hold_start), and a greedy table read out by confidence
# (learning.greedy_confidence: 15, argmax Q - 15 / sqrt(n)) (docs/sweeps.md, "fast-300:
# chosen on the worst seed").
# How it was chosen: sweep 3's pick (trial 53 of 'fast-300-robust', found on seeds 0-14 and
# picked on 20-39) had seeds at 60 % on seeds 0-29; a search by hand that ranked variants by
# their worst seed (tuning seeds 0-29, then 30-59; the default evaluation starts, seed
# 20250401) changed four of its keys: tool_bin_width 0.167 -> 0.14, episodes.steps 17 -> 26,
# gamma 0.778 -> 0.85, epsilon_decay 0.00345 -> 0.002.  Those settings missed the per-seed
# target on held-out seeds 500-519 (worst 44.5 %); success_credit hold_start with
# epsilon_min 0 (chosen on 0-119 and 500-519) missed it on held-out seeds 600-619
# (evaluation.seed 73073: 97.3 % mean, worst 83.5 %, seed 602), so all of these are tuning
# seeds now.  Seed 602 failed on a near-tie: in the cell below the recess mouth the greedy
# action, +x from 11 samples, beat 50 degrees from 59 by 0.6, and from rest +x presses
# stage 1 forever.  greedy_confidence c leaves training as it is and reads the tested table
# out as argmax Q(s, a) - c / sqrt(n(s, a)); on the 160 tuning seeds 0-119, 500-519 and
# 600-619 (default starts, 200 each) c = 0 / 2 / 5 / 7 / 10 / 15 / 25 gave a mean of
# 98.30 / 98.41 / 98.43 / 98.45 / 98.41 / 98.35 / 98.15 % and a worst seed of
# 90.0 / 89.0 / 89.5 / 89.5 / 90.0 / 91.0 / 91.0 %; c = 15 is the preset:
#   python benchmarks/seed_search.py experiments/fast-300.yaml --seeds 0-119,500-519,600-619 \
#       learning.greedy_confidence=0 learning.greedy_confidence=2 learning.greedy_confidence=5 \
#       learning.greedy_confidence=7 learning.greedy_confidence=10 "" learning.greedy_confidence=25
# What it achieves, on held-out training seeds 800-819 and evaluation starts never used
# (evaluation.seed=90909, 200 each), after 300 episodes:
#   python benchmarks/claims.py --only fast-300
# 98.7 % mean (95 % t-interval 98.1-99.3 %), worst seed 95.5 % (seed 804), every seed at
# 95.5-100 %: both targets (mean >= 95 %, every seed >= 90 %) are met.
# Training: 3,205 env steps per run on average, 2.6 s per run on a machine at load ~5.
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
  epsilon_min: 0.0
  success_bonus: 13.846029512344444
  replay_sweeps: 26
  success_credit: hold_start
  greedy_confidence: 15.0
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
