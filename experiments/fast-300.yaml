# Found by forcerl sweep (README "What the sweep found"): held-out seeds 100-109 on other starts
# reach 95 % mean greedy success at 275 episodes (96.8 %), 94.4 % at 300.
# best trial 139 of sweep 'fast-300-refined': objective 0.97210, mean greedy success 97.2% over seeds [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
# episodes to 95 %: 200; trial folder /tmp/sweep-runs/sweeps/fast-300-refined/trials/0139
# searched: learning.tool_bin_width=0.1698, learning.success_bonus=8.76, learning.epsilon=0.6048, learning.epsilon_decay=0.001908, learning.epsilon_min=0.2952, learning.learning_rate=mean, learning.alpha=0.5976, simulation.step_duration=0.6, episodes.steps=14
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
  step_duration: 0.6
  integrator: semi_implicit_euler
  success_hold: 0.1
  max_joint_speed: 200.0
learning:
  state: tool_position
  n_bins: 25
  tool_bin_width: 0.16976978247059676
  velocity_bins: 0
  velocity_limit: 1.0
  alpha: 0.5975906169531429
  learning_rate: mean
  gamma: 0.9
  epsilon: 0.604816219638369
  epsilon_decay: 0.0019082061389592358
  epsilon_min: 0.2952103776808831
  success_bonus: 8.759607985519628
  replay_sweeps: 0
  terminal: absorb
episodes:
  count: 300
  steps: 14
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
