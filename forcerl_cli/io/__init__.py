"""Run folders, checkpoints and MCAP traces."""
