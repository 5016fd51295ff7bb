"""Registering ``forcerl/WallPush-v0`` with Gymnasium, without making ``import forcerl_cli``
pay for importing gymnasium (about 90 ms, most of it numpy; the CLI needs neither).  The
spatial envs ``forcerl/PandaPlate-v0`` and ``forcerl/PandaSurface-v0`` (``envs/spatial.py``)
are registered alongside; their experiments are read, and MuJoCo imported, only at ``make``.

If gymnasium is already imported, ``register_envs`` runs at once; otherwise a one-shot
import hook runs it right after gymnasium's own import, so
``import forcerl_cli; import gymnasium; gymnasium.make("forcerl/WallPush-v0")`` works.
Gymnasium 1.x loads no plugins by itself; ``gymnasium.make("forcerl_cli:forcerl/WallPush-v0")``
(module prefix) also imports this package first.

The registered spec carries the episode limit of the env's default experiment
(``max_episode_steps``), so that ``gymnasium.make`` wraps the env in its ``TimeLimit``, as
for Gymnasium's own environments; ``gymnasium.make(..., max_episode_steps=N)`` replaces it.
"""

from __future__ import annotations

import importlib.abc
import importlib.util
import sys
from typing import Any

ENV_ID = "forcerl/WallPush-v0"
ENTRY_POINT = "forcerl_cli.envs.wallpush:WallPushEnv"
VECTOR_ENTRY_POINT = "forcerl_cli.envs.vector:WallPushVectorEnv"
DEFAULT_EXPERIMENT = "fast-progress"
"""the env's experiment when given none: ``fast``'s task with the progress reward at gamma
0.99, which agents learn with their own default settings (the class docstring of
``WallPushEnv`` says why)"""
DEFAULT_MAX_EPISODE_STEPS = 6
"""the registered ``max_episode_steps``: ``episodes.steps`` of ``DEFAULT_EXPERIMENT`` (a test
checks that they agree; reading the preset here would cost every ``import gymnasium``)"""

PLATE_ENV_ID = "forcerl/PandaPlate-v0"
SURFACE_ENV_ID = "forcerl/PandaSurface-v0"
SPATIAL_ENTRY_POINT = "forcerl_cli.envs.spatial:SpatialEnv"
SPATIAL_VECTOR_ENTRY_POINT = "forcerl_cli.envs.spatial:SpatialVectorEnv"
PLATE_EXPERIMENT = "panda"
"""the experiment of ``forcerl/PandaPlate-v0`` when given none"""
SURFACE_EXPERIMENT = "panda-surface"
"""the experiment of ``forcerl/PandaSurface-v0``: read at ``make``, so that registering it
costs nothing"""


def register_envs() -> None:
    """Register ``forcerl/WallPush-v0`` and the spatial envs (single and vector entry
    points); idempotent.  The spatial envs truncate at their experiment's ``episodes.steps``
    themselves, so their specs hold no ``max_episode_steps``."""
    from gymnasium.envs.registration import register, registry

    if ENV_ID not in registry:
        register(id=ENV_ID, entry_point=ENTRY_POINT, vector_entry_point=VECTOR_ENTRY_POINT,
                 max_episode_steps=DEFAULT_MAX_EPISODE_STEPS, disable_env_checker=False)
    for env_id, experiment in ((PLATE_ENV_ID, PLATE_EXPERIMENT),
                               (SURFACE_ENV_ID, SURFACE_EXPERIMENT)):
        if env_id not in registry:
            register(id=env_id, entry_point=SPATIAL_ENTRY_POINT,
                     vector_entry_point=SPATIAL_VECTOR_ENTRY_POINT, kwargs={"cfg": experiment},
                     disable_env_checker=False)


class _AfterGymnasium(importlib.abc.MetaPathFinder):
    """Finds nothing itself; wraps gymnasium's loader so that registration follows it."""

    def find_spec(self, name: str, path: Any, target: Any = None) -> Any:
        if name != "gymnasium":
            return None
        sys.meta_path.remove(self)  # one shot; also keeps the lookup below from recursing
        spec = importlib.util.find_spec(name)  # what the other finders would have found
        if spec is None or spec.loader is None:
            return spec
        exec_module = spec.loader.exec_module

        def exec_then_register(module: Any) -> None:
            exec_module(module)
            register_envs()

        spec.loader.exec_module = exec_then_register  # type: ignore[method-assign]
        return spec


def register_on_import() -> None:
    """Register now if gymnasium is loaded, else right after it is imported."""
    if "gymnasium" in sys.modules:
        register_envs()
    elif not any(isinstance(f, _AfterGymnasium) for f in sys.meta_path):
        sys.meta_path.insert(0, _AfterGymnasium())
