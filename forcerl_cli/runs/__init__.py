"""Training runs: the run folder that owns them, the one training loop, seed groups."""
