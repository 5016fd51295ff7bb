# Surface processing in space: the Panda of the preset panda holds a normal force of 10 N
# +- 10 % on a flat plate while sliding 10 cm along it (scene.task: surface; docs/spatial.md).
# The Q-table over 3-D tool bins chooses among 26 force directions of 15 N: two of them
# press with 9.0 and 10.2 N, inside the band, and slide (friction 0.3).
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
  n_actions: 26
  force: 15.0
learning:
  algorithm: q_learning
  tool_bin_width: 0.04
  learning_rate: count
  alpha: 0.1
  epsilon: 0.05
  epsilon_decay: 0.0
episodes:
  count: 2000
  steps: 60
evaluation:
  eval_every: 250
  eval_starts: 50
