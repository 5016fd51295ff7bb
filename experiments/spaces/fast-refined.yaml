# second sweep: around the first sweep's best region, with the bounds it pressed against
# (episodes.steps 12, tool_bin_width 0.16) opened up; 300 episodes fixed.
learning.tool_bin_width: {low: 0.12, high: 0.22}
learning.success_bonus: {low: 1.0, high: 10.0, log: true}
learning.epsilon: {low: 0.4, high: 0.9}
learning.epsilon_decay: {low: 0.0005, high: 0.003, log: true}
learning.epsilon_min: {low: 0.05, high: 0.3}
learning.learning_rate: {choices: [mean, constant]}
learning.alpha: {low: 0.2, high: 0.6}
simulation.step_duration: {choices: [0.5, 0.6, 0.75]}
episodes.steps: {low: 10, high: 18}
