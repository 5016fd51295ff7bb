# The appendix listing's parameters (q_learning_ke_parat.m): a light arm with two equal
# links, wall at 0.40 with a 0.05 hole (gap_half 0.025); the listing has no second stage,
# so the recess floor is assumed at 0.45.  The listing's k = 100 N/m is replaced by the
# docs/model.md's 1e4 N/m (100 mm of penetration at 10 N would make the recess meaningless).
name: thesis-appendix
seed: 0
arm:
  m1: 2.5
  I1: 1.6666666666666666e-4   # m (w^2 + h^2) / 12 with w = h = 0.02 m
  J1: 0.0
  l1: 0.3
  lc1: 0.15
  B1: 0.1
  m2: 2.5
  I2: 1.6666666666666666e-4
  J2: 0.0
  l2: 0.3
  lc2: 0.15
  B2: 0.1
wall:
  x1: 0.40
  gap_half: 0.025
  x2: 0.45
  stiffness: 1.0e4
  damping: 30.0
simulation:
  dt: 0.001
  step_duration: 0.1
learning:
  alpha: 0.1
  gamma: 0.9
  epsilon: 0.9
  terminal: skip
episodes:
  count: 1000
  steps: 30
