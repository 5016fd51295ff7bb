# The thesis, chapter 5, as written (docs/model.md): Table 3.1 arm, wall 0.60 / +-0.10 / 0.65,
# 30 steps of 0.1 s, alpha 0.1, gamma 0.9, epsilon 0.9 fixed, the listing's `skip` terminal
# rule, no side walls, 1000 episodes.  Run literally it learns little (docs/model.md,
# "What the thesis setting achieves").
name: thesis
seed: 0
arm:          # Table 3.1, the direct-drive arm of Sabanci University
  m1: 17.9
  I1: 0.54
  J1: 0.167
  l1: 0.40
  lc1: 0.277
  B1: 3.0
  m2: 3.25
  I2: 0.04
  J2: 0.019
  l2: 0.28
  lc2: 0.09
  B2: 0.6
wall:
  x1: 0.60
  gap_half: 0.10
  x2: 0.65
  stiffness: 1.0e4
  damping: 30.0
  side_walls: false
control:
  force: 10.0
  n_actions: 37
simulation:
  dt: 0.001
  step_duration: 0.1
  integrator: semi_implicit_euler
learning:
  n_bins: 25
  alpha: 0.1
  learning_rate: constant
  gamma: 0.9
  epsilon: 0.9
  terminal: skip
episodes:
  count: 1000
  steps: 30
