"""The task as Gymnasium environments: one arm (WallPushEnv) and a compiled vector of arms.

``import forcerl_cli`` registers ``forcerl/WallPush-v0`` (``forcerl_cli/registration.py``)
without importing gymnasium or numba; the classes load on first use.
"""

from __future__ import annotations

from typing import Any

from forcerl_cli.registration import ENV_ID

__all__ = ["ENV_ID", "WallPushEnv", "WallPushVectorEnv"]


def __getattr__(name: str) -> Any:
    if name == "WallPushEnv":
        from forcerl_cli.envs.wallpush import WallPushEnv

        return WallPushEnv
    if name == "WallPushVectorEnv":
        from forcerl_cli.envs.vector import WallPushVectorEnv

        return WallPushVectorEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
