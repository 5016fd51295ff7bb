# fast's learning space (docs/sweeps.md): bin width, bonus, epsilon schedule, learning-rate
# mode, step duration and episodes, with episodes capped at 300.
learning.tool_bin_width: {low: 0.05, high: 0.16}
learning.success_bonus: {low: 2.0, high: 100.0, log: true}
learning.epsilon: {low: 0.3, high: 1.0}
learning.epsilon_decay: {low: 0.0005, high: 0.01, log: true}
learning.epsilon_min: {low: 0.0, high: 0.3}
learning.learning_rate: {choices: [mean, count, constant]}
learning.alpha: {low: 0.05, high: 0.5, log: true}
simulation.step_duration: {choices: [0.25, 0.3, 0.5, 0.6, 0.75]}
episodes.steps: {low: 4, high: 12}
episodes.count: {low: 100, high: 300, step: 25}
