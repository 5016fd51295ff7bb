"""Files: atomic writes, run.json and episodes.csv, the checks of what is read back, MCAP
traces."""
