# Surface processing in space: the Panda of the preset panda holds a normal force of 10 N
# +- 10 % on a flat plate while sliding 10 cm along it (scene.task: surface; docs/spatial.md).
# The Q-table over 4 cm tool bins, 4 bins of the distance slid so far (2.5 cm each) and the
# latch (on this task: the last step's mean plate force was in the band) chooses among 10
# force directions of 18 N: one of them presses with 10.0 N and slides about 0.2 m/s
# (friction 0.3); straight down, then that direction, succeeds from every start of the box.
# Chosen on tuning seeds 0-1 (docs/spatial.md, "Results"): 26 directions of 15 N reached
# 0-14 %; 10 of 18 N 54-68 %, with the latch 84-94 %; the rate 1/n (mean) held it at 90-98 %
# to 3,000 episodes; 6 cm bins were no better on held-out seeds.  The slide bins, chosen on
# seeds 0-4 (evaluation.seed 4242, 100 starts: 4 bins 79.8 % mean, worst 70 %; 10 bins
# 79.2 %, worst 61 %), reach on fresh held-out seeds 30-34 (evaluation.seed 5353, 200
# starts) 83.3 %, worst seed 71.5 % (target 90 %; without them, seeds 20-24: 76.7 %, worst
# 65.5 %).
name: panda-surface
seed: 0
scene:
  model: builtin:panda
  tool_site: tool
  task: surface
  target_force: 10.0
  force_tolerance: 0.1
  slide_distance: 0.10
control:
  actions: discrete
  n_actions: 10
  force: 18.0
learning:
  algorithm: q_learning
  tool_bin_width: 0.04
  slide_bins: 4
  learning_rate: mean
  alpha: 0.1
  epsilon: 0.05
  epsilon_decay: 0.0
episodes:
  count: 3000
  steps: 60
evaluation:
  eval_every: 250
  eval_starts: 50
