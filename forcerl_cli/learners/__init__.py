"""Learners behind one seam (``base.Learner``): the Q-table and SB3 agents."""
