# The thesis task in space: a 7-joint Franka Emika Panda (the package's MJCF, docs/model.md),
# gravity-compensated and torque-controlled, learns with a Q-table over 3-D tool-position bins
# to find a plate of unknown pose, the opening in it, and to press the recess floor below
# (docs/spatial.md).  The scene, controller and simulation are config/spatial.py's defaults;
# the action set and the learner are tuned for the table on seed 0 (docs/spatial.md,
# "Training"): 10 force directions of 20 N (a free tool moves about 1.7 cm per 0.05 s step),
# 4 cm bins, epsilon 0.05 (the zero-initialised table explores by its optimism), a
# count-based rate max(0.1, 1/n) (the mean rate 1/n stalled near 65 %), 40-step episodes.
# The opening's clearance is 3 cm (a 8.4 cm wide opening, 2 bins): at the default 6 mm the
# greedy table stalls on the plate's top (20 % on held-out seeds); at 3 cm it learns on every
# seed (docs/spatial.md, "Results").  A tight clearance is the peg-in-hole variant:
# forcerl train panda scene.clearance=0.002
name: panda
seed: 0
scene:
  model: builtin:panda
  tool_site: tool
  task: plate
  clearance: 0.03
control:
  actions: discrete
  n_actions: 10
  force: 20.0
learning:
  algorithm: q_learning
  tool_bin_width: 0.04
  learning_rate: count
  alpha: 0.1
  epsilon: 0.05
  epsilon_decay: 0.0
episodes:
  count: 3000
  steps: 40
evaluation:
  eval_every: 500
  eval_starts: 50
