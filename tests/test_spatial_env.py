"""The spatial task as Gymnasium environments: Gymnasium's conventions, the vector env equal
to its single envs, the spaces each config asks for, an episode's end."""

import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import SyncVectorEnv

import forcerl_cli  # noqa: F401  (registers the envs)
from forcerl_cli import load_experiment
from forcerl_cli.errors import ConfigError, EvaluationError
from forcerl_cli.registration import PLATE_ENV_ID, SURFACE_ENV_ID

pytest.importorskip("mujoco")

from forcerl_cli.envs.spatial import SpatialEnv, SpatialVectorEnv, forces  # noqa: E402

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]
CONTINUOUS = ["control.actions=continuous", "learning.algorithm=ppo"]


def above_opening(cfg, height: float = 0.03) -> np.ndarray:
    """A tool position ``height`` above the opening's centre (an untilted plate) [m]."""
    sc = cfg.scene
    return np.array([sc.plate_x + sc.opening_u, sc.plate_y + sc.opening_v,
                     sc.plate_z + sc.tool_radius + height])


def test_registering_imports_neither_gymnasium_nor_mujoco():
    code = ("import sys, forcerl_cli\n"
            "print(sorted(m for m in ('gymnasium', 'mujoco', 'numba') if m in sys.modules))\n"
            "import gymnasium\n"
            "print(all(i in gymnasium.registry for i in ('forcerl/PandaPlate-v0', "
            "'forcerl/PandaSurface-v0')), 'mujoco' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, check=True)
    assert out.stdout.split("\n")[:2] == ["[]", "True False"]


@pytest.mark.parametrize("overrides", [[], CONTINUOUS], ids=["discrete", "continuous"])
def test_check_env_passes(overrides):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # not even a warning
        env = gym.make(PLATE_ENV_ID, overrides=overrides)
        check_env(env.unwrapped)


def test_spaces_follow_the_config():
    env = SpatialEnv("panda", overrides=["control.n_actions=14"])
    assert env.action_space == gym.spaces.Discrete(14)
    assert env.arm.directions.shape == (14, 3)
    assert env.observation_space.shape == (env.arm.n_obs,) == (len(env.obs_names),)
    box = SpatialEnv("panda", overrides=CONTINUOUS).action_space
    assert box == gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    # the norm is clipped, so that every direction reaches the same largest force
    f = forces([[1.0, 1.0, 1.0], [0.5, 0.0, 0.0], [-3.0, 0.0, 0.0]], 3, 10.0)
    assert np.allclose(np.linalg.norm(f, axis=1), [10.0, 5.0, 10.0])
    assert np.allclose(f[0], 10.0 / np.sqrt(3.0))


def test_bad_experiments_are_one_line_errors():
    with pytest.raises(ConfigError, match="planar"):
        SpatialEnv("fast")
    with pytest.raises(ConfigError, match="perturbation.friction_scale"):
        SpatialEnv("panda", overrides=["perturbation.friction_scale=[0.5, 1.5]"])
    with pytest.raises(ConfigError, match="did you mean"):
        gym.make(PLATE_ENV_ID, overrides=["control.n_actoins=14"])
    with pytest.raises(EvaluationError, match="start"):
        SpatialEnv().reset(options={"start": (0.5, "x")})


def test_reset_seed_decides_the_episode():
    a, b = SpatialEnv(), SpatialEnv()
    oa, _ = a.reset(seed=7)
    ob, _ = b.reset(seed=7)
    assert np.array_equal(oa, ob)
    for action in (1, 3, 5):  # any preset has at least 6 directions
        assert all(np.array_equal(x, y) for x, y in zip(a.step(action)[:4], b.step(action)[:4],
                                                         strict=True))
    assert not np.array_equal(b.reset(seed=8)[0], oa)
    assert np.array_equal(b.reset(seed=7)[0], oa)


@pytest.mark.parametrize("threads", [1, 2])
def test_vector_env_equals_sync_vector_env_of_single_envs(threads):
    # short episodes, all started above the opening, two pushing down: both episode ends
    # (success, truncation) and next-step autoresets from random starts happen in the steps
    cfg = load_experiment("panda", ["episodes.steps=5"])
    n = 4
    vec = SpatialVectorEnv(cfg, n, threads=threads)
    ser = SyncVectorEnv([lambda: SpatialEnv(cfg) for _ in range(n)])
    assert vec.metadata["autoreset_mode"] == ser.metadata["autoreset_mode"]
    options = {"start": above_opening(cfg)}
    o1, _ = vec.reset(seed=11, options=options)
    o2, _ = ser.reset(seed=11, options=options)
    assert np.array_equal(o1, o2)
    down = int(np.argmin(vec.arm.directions[:, 2]))
    rng = np.random.default_rng(0)
    ended = np.zeros(n, np.bool_)
    for _ in range(13):
        a = rng.integers(0, cfg.control.n_actions, n)
        a[:2] = down
        r1, r2 = vec.step(a), ser.step(a)
        for x, y in zip(r1[:4], r2[:4], strict=True):
            assert np.array_equal(x, y)
        assert np.array_equal(r1[4]["is_success"], r2[4]["is_success"])
        ended |= r1[2] | r1[3]
    assert ended.all()


def test_pushing_down_above_the_opening_succeeds():
    env = gym.make(PLATE_ENV_ID)
    cfg = env.unwrapped.cfg
    down = int(np.argmin(env.unwrapped.arm.directions[:, 2]))
    env.reset(seed=0, options={"start": above_opening(cfg)})
    terminated = truncated = False
    while not (terminated or truncated):
        _, _, terminated, truncated, info = env.step(down)
    assert terminated and info["is_success"] and not info["blown_up"] and not truncated
    env = SpatialEnv(overrides=CONTINUOUS)  # the same with a continuous force
    env.reset(seed=0, options={"start": above_opening(cfg)})
    for _ in range(cfg.episodes.steps):
        _, _, terminated, _, info = env.step(np.array([0.0, 0.0, -1.0], np.float32))
        if terminated:
            break
    assert info["is_success"]


def test_truncated_after_episodes_steps():
    env = SpatialEnv("panda", overrides=["episodes.steps=3"])
    up = int(np.argmax(env.arm.directions[:, 2]))
    env.reset(seed=0)
    flags = [env.step(up)[2:4] for _ in range(3)]
    assert flags == [(False, False), (False, False), (False, True)]


def test_the_surface_env_is_registered():
    assert SURFACE_ENV_ID in gym.registry
    if "panda-surface" not in forcerl_cli.config.preset_names():
        pytest.skip("no panda-surface preset yet")
    env = gym.make(SURFACE_ENV_ID)
    assert env.unwrapped.cfg.scene.task == "surface"
