# The chapter 5 task with the changes that make it learn (docs/model.md, "What the thesis
# setting achieves"): side walls on, the `absorb` terminal rule, count-based learning rate,
# and 6 steps of 0.5 s per episode (the same 3 s), for 10,000 episodes.  The built-in default of `forcerl train`.
name: recommended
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
  alpha: 0.1
  learning_rate: count
  gamma: 0.9
  epsilon: 0.9
  terminal: absorb
episodes:
  count: 10000
  steps: 6
