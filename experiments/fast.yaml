# Beyond the thesis: learn the chapter 5 task reliably within 1,000 episodes of
# 6 x 0.5 s.  Same arm, wall (side walls on, as in `recommended`), 37 force directions of
# 10 N.  What changes, each measured in docs/experiments.md's ablation table:
#   - the state bins the tool position fk(q) on a 0.10 m grid with a random per-seed offset
#     (the thesis's reward already measures tool x; no grid line knows where the wall is);
#   - a success bonus of 20 on top of the step's max x, so that pressing the corner of the
#     recess floor and a side wall no longer pays as much as a steady push on the floor;
#   - sample-mean learning rate 1/n(s, a);
#   - epsilon decaying linearly from 0.9 to 0.2 over the 1,000 episodes.
# Replay sweeps (learning.replay_sweeps, Dyna-Q over the stored samples) are offered too but
# measured no gain on top of these (docs/experiments.md), so they stay off here.
name: fast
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
  learning_rate: mean
  gamma: 0.9
  epsilon: 0.9
  epsilon_decay: 0.0007
  epsilon_min: 0.2
  success_bonus: 20.0
  terminal: absorb
episodes:
  count: 1000
  steps: 6
