"""Physics: the arm's dynamics, the wall law, integrators and the readable reference step."""
