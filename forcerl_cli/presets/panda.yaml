# The thesis task in space: a 7-joint Franka Emika Panda (the package's MJCF, docs/model.md),
# gravity-compensated and torque-controlled, learns with a Q-table over 3-D tool-position bins
# to find a plate of unknown pose, the opening in it, and to press the recess floor below
# (docs/spatial.md).  The values below are the defaults of config/spatial.py, written out.
name: panda
seed: 0
scene:
  model: builtin:panda
  tool_site: tool
  task: plate
control:
  actions: discrete
  n_actions: 26
  force: 10.0
learning:
  algorithm: q_learning
episodes:
  count: 3000
  steps: 60
