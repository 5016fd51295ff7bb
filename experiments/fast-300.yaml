# Found by forcerl sweep (docs/sweeps.md, "What the sweep found", sweep 3): on held-out seeds 100-109,
# evaluated on other starts (evaluation.seed=777), 98.4 % mean greedy success after its 300
# episodes (95 % t-interval 97.2-99.7 %, per seed 94.0-100 %); 95 % first reached at 150
# episodes, and at least 97.6 % at every 25 episodes from 200 on.
# best trial 53 of sweep 'fast-300-robust': objective 0.96658, mean greedy success 97.9% over seeds [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14]
# episodes to 95 %: 200; trial folder /tmp/sweep3-runs/sweeps/fast-300-robust/trials/0053
# searched: learning.tool_bin_width=0.1674, learning.success_bonus=13.85, learning.epsilon=0.5509, learning.epsilon_decay=0.00345, learning.epsilon_min=0.05386, learning.learning_rate=mean, learning.alpha=0.6203, learning.gamma=0.7782, learning.replay_sweeps=26, learning.terminal=absorb, simulation.step_duration=0.5, episodes.steps=17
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
  tool_bin_width: 0.1674221853420033
  velocity_bins: 0
  velocity_limit: 1.0
  alpha: 0.620333904042553
  learning_rate: mean
  gamma: 0.7782373785789326
  epsilon: 0.5508501587505857
  epsilon_decay: 0.0034504988305325505
  epsilon_min: 0.053857150171662135
  success_bonus: 13.846029512344444
  replay_sweeps: 26
  terminal: absorb
episodes:
  count: 300
  steps: 17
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
