# The env's default experiment (gymnasium.make("forcerl/WallPush-v0") with no arguments):
# `fast`'s task (arm, wall with side walls, 37 force directions of 10 N, 6 x 0.5 s steps,
# the tool-position state) with a reward that agents with their own default settings learn:
#   - learning.reward progress: a cost of 0.1 per step, success_bonus at success (which
#     ends the episode) and the potential-based shaping gamma Phi(s') - Phi(s), Phi = minus
#     the tool's distance to the centre of the recess floor [m], 0 after the last step.
#     Finishing is worth more than never finishing for every gamma; with `fast`'s reward
#     (the step's furthest x, about 0.6 m every step) never finishing is worth about
#     0.6 / (1 - gamma) = 60 at gamma 0.99, more than success (docs/environment.md);
#   - learning.gamma 0.99, the discount of the shaping: most agents' default (SB3's);
#   - learning.success_bonus 1, ten times the step cost.  A larger bonus lifts SB3's A2C
#     with its defaults (seed 2 at 100,000 steps: 81 % at bonus 1, 98.5 % at bonus 10) but
#     breaks its DQN (seed 10: 100 % at bonus 1, 74 % at bonus 3): docs/environment.md,
#     "The reward".
# The tabular learner learns only the thesis's reward (furthest_x): train this task with
# learning.algorithm dqn, ppo or a2c, e.g. experiments/sb3-defaults.yaml.
name: fast-progress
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
  gamma: 0.99
  success_bonus: 1.0
  reward: progress
episodes:
  count: 1000
  steps: 6
