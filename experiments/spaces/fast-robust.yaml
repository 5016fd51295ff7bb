# third sweep (docs/sweeps.md, "What the sweep found"): sweep 2's region widened, plus the learning keys
# sweeps 1-2 left fixed (replay sweeps, gamma, the success transition); 300 episodes fixed.
# Run on 15 seeds with --objective lower95, so that one bad seed costs a trial its rank.
learning.tool_bin_width: {low: 0.10, high: 0.22}
learning.success_bonus: {low: 1.0, high: 30.0, log: true}
learning.epsilon: {low: 0.3, high: 0.9}
learning.epsilon_decay: {low: 0.0005, high: 0.005, log: true}
learning.epsilon_min: {low: 0.0, high: 0.3}
learning.learning_rate: {choices: [mean, count, constant]}
learning.alpha: {low: 0.1, high: 0.7}
learning.gamma: {low: 0.6, high: 0.97}
learning.replay_sweeps: {low: 0, high: 30}
learning.terminal: {choices: [absorb, terminal, continue]}
simulation.step_duration: {choices: [0.5, 0.6, 0.75]}
episodes.steps: {low: 8, high: 18}
