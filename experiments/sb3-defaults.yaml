# PPO with Stable-Baselines3's own default hyperparameters (nothing tuned: the sb3 section
# sets back every key that forcerl's tuned defaults change) on the env's default task,
# `fast-progress` (fast's task, the progress reward, gamma 0.99).  About 100,000 env steps
# at most (20,000 episodes of up to 6 steps; episodes end at success).  For DQN or A2C, set
# learning.algorithm and replace the sb3 section by that algorithm's SB3 defaults
# (dqn: learning_rate 1e-4, buffer_size 1000000, learning_starts 100, batch_size 32,
# train_freq 4, target_update_interval 10000, exploration_fraction 0.1,
# exploration_final_eps 0.05, net_arch [64, 64]; a2c: n_envs 1, learning_rate 7e-4,
# n_steps 5, ent_coef 0.0, net_arch [64, 64]; both gamma 0.99).
#   forcerl train experiments/sb3-defaults.yaml
#   python benchmarks/sb3_defaults.py   # the three agents built by SB3 itself, 3 seeds
name: sb3-defaults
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
  algorithm: ppo
  state: tool_position
  tool_bin_width: 0.10
  gamma: 0.99
  success_bonus: 1.0
  reward: progress
episodes:
  count: 20000
  steps: 6
sb3:
  n_envs: 1
  learning_rate: 3.0e-4
  n_steps: 2048
  batch_size: 64
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  ent_coef: 0.0
  policy_kwargs:
    net_arch: [64, 64]
