"""forcerl: learned robotic force control with tabular Q-learning.

A simulated 2-link planar elbow manipulator learns, knowing nothing of its dynamics or of
the wall, to find a two-stage wall and push steadily into its recess (see README.md).

Importing this package is cheap: numba, mcap, rerun and gymnasium load only where they are
used.  It registers the Gymnasium environment ``forcerl/WallPush-v0`` (``envs/``).
"""

import sys as _sys

if _sys.argv and (_sys.argv[0] == "-m" or _sys.argv[0].replace("\\", "/").rsplit("/", 1)[-1]
                  .removesuffix(".exe") == "forcerl"):
    # the command line, not a library import: Ctrl-C while it still imports (before the
    # command's own handling) is one line and exit 130, not a KeyboardInterrupt traceback
    def _interrupted_hook(kind, value, tb, _default=_sys.excepthook):  # type: ignore[no-untyped-def]
        if issubclass(kind, KeyboardInterrupt):
            import os

            _sys.stderr.write("error: interrupted (Ctrl-C) while starting; nothing was done\n")
            _sys.stderr.flush()
            os._exit(130)
        _default(kind, value, tb)

    _sys.excepthook = _interrupted_hook

from forcerl_cli.config import ExperimentConfig, load_experiment  # noqa: E402
from forcerl_cli.registration import register_on_import  # noqa: E402

register_on_import()  # forcerl/WallPush-v0, without importing gymnasium now

__version__ = "0.1.0"
__all__ = ["ExperimentConfig", "__version__", "load_experiment"]
