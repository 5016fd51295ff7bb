# DQN's hyperparameters (sb3.NAME keys: the keywords of stable_baselines3.DQN), for
#   forcerl sweep fast learning.algorithm=dqn --space experiments/spaces/dqn.yaml
sb3.learning_rate: {low: 1.0e-4, high: 3.0e-3, log: true}
sb3.gamma: {low: 0.8, high: 0.99}
sb3.batch_size: {choices: [32, 64, 128]}
sb3.target_update_interval: {low: 100, high: 1000, step: 50}
