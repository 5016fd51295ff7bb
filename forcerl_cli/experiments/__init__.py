"""Campaigns over runs: studies, sweeps and their cells, and the evaluation of run folders."""
