"""forcerl: learned robotic force control with tabular Q-learning.

A simulated 2-link planar elbow manipulator learns, knowing nothing of its dynamics or of
the wall, to find a two-stage wall and push steadily into its recess (see README.md).

Importing this package is cheap: numba, mcap, rerun and gymnasium load only where they are
used.  It registers the Gymnasium environment ``forcerl/WallPush-v0`` (``envs/``).
"""

from forcerl_cli.config import ExperimentConfig, load_experiment
from forcerl_cli.registration import register_on_import

register_on_import()  # forcerl/WallPush-v0, without importing gymnasium now

__version__ = "0.1.0"
__all__ = ["ExperimentConfig", "__version__", "load_experiment"]
