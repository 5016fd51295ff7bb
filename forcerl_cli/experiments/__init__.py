"""Training runs, seed groups, studies and the evaluation of run folders."""
