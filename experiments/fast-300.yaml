# `fast` for 300 episodes: 26 x 0.5 s steps, 0.14 m tool bins, 26 replay sweeps, epsilon from
# 0.55 down to 0 by episode 276, a success credited to the step in which the hold began
# (learning.success_credit: hold_start) (docs/sweeps.md, "fast-300: chosen on the worst seed").
# How it was chosen: sweep 3's pick (trial 53 of 'fast-300-robust', found on seeds 0-14 and
# picked on 20-39) had seeds at 60 % on seeds 0-29; a search by hand that ranked variants by
# their worst seed (tuning seeds 0-29, then 30-59; the default evaluation starts, seed
# 20250401) changed four of its keys: tool_bin_width 0.167 -> 0.14, episodes.steps 17 -> 26,
# gamma 0.778 -> 0.85, epsilon_decay 0.00345 -> 0.002.  Those settings missed the per-seed
# target on held-out seeds 500-519 (worst 44.5 %), so these seeds are tuning seeds too; on
# tuning seeds 0-119 and 500-519 (default starts) success_credit hold_start with
# epsilon_min 0 gave 98.4 % mean, worst seed 90.5 % (seed 519), none below 90 %, and beat
# every variant of it tried there (success_bonus 8 / 20, episodes.steps 22, epsilon 0.7,
# gamma 0.87, epsilon_decay 0.0022: 1-4 seeds below 90 %, the worst at 76.5-89 %):
#   B="learning.success_credit=hold_start learning.epsilon_min=0"   # what the file now holds
#   python benchmarks/seed_search.py experiments/fast-300.yaml --seeds 0-119,500-519 "$B" \
#       "$B learning.success_bonus=20" "$B learning.success_bonus=8" "$B episodes.steps=22" \
#       "$B learning.epsilon=0.7" "$B learning.gamma=0.87" "$B learning.epsilon_decay=0.0022"
# What it achieves, on held-out training seeds 600-619 and evaluation starts never used
# (evaluation.seed=73073, 200 each), after 300 episodes:
#   python benchmarks/claims.py --only fast-300
# 97.3 % mean (95 % t-interval 95.5-99.1 %), worst seed 83.5 % (seed 602; the other 19 at
# 92-100 %): the mean target (>= 95 %) is met, the per-seed one (every seed >= 90 %) is NOT.
# Training: 3,120 env steps per run on average, 9.7 s per run on a machine at load ~20.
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
