"""The learning task (states, rewards, success) and tabular Q-learning."""
