"""forcerl: learned robotic force control with tabular Q-learning.

A simulated 2-link planar elbow manipulator learns, knowing nothing of its dynamics or of
the wall, to find a two-stage wall and push steadily into its recess (see README.md).

Importing this package is cheap: numba, mcap and rerun load only where they are used.
"""

from forcerl_cli.config import ExperimentConfig, load_experiment

__version__ = "0.1.0"
__all__ = ["ExperimentConfig", "__version__", "load_experiment"]
