"""The surface task's table knows how far the tool has slid (``learning.slide_bins``): the
bins enter the state on the surface task, the plate task's state stays as it was, and the
greedy policy's count from the observations agrees with the carry's counter."""

from __future__ import annotations

import numpy as np
import pytest

from forcerl_cli.config import load_experiment
from forcerl_cli.errors import ConfigError
from forcerl_cli.learners.spatial_table import obs_columns, table_policy
from forcerl_cli.rl.spatial_task import ToolGrid, table_shape
from forcerl_cli.sim.spatial import SpatialArm


def test_slide_bins_enter_the_surface_state_and_leave_the_plate_state_alone():
    plate = load_experiment("panda")
    grid = ToolGrid.of(plate)
    assert grid.slide_bins == 1 and grid.n_states == int(np.prod(grid.shape)) * 2
    assert table_shape(plate) == (*grid.shape, 2, plate.control.n_actions)
    pos = np.array([[0.5, 0.0, 0.2], [0.4, 0.1, 0.1]])
    _, ny, nz = grid.shape
    cell = np.floor((pos - np.asarray(grid.origin)) / grid.width).astype(np.int64)
    flat = (cell[:, 0] * ny + cell[:, 1]) * nz + cell[:, 2]
    assert np.array_equal(grid.index(pos, np.array([0, 1]), np.array([0.3, 0.3])),
                          flat * 2 + [0, 1])  # no slide in the state, whatever is given
    with pytest.raises(ConfigError, match=r"learning.slide_bins = 2: .*allowed: 1"):
        load_experiment("panda", ["learning.slide_bins=2"])
    with pytest.raises(ConfigError, match=r"learning.slide_bins = 0: must be >= 1"):
        load_experiment("panda-surface", ["learning.slide_bins=0"])
    surface = load_experiment("panda-surface", ["learning.slide_bins=4"])
    g4 = ToolGrid.of(surface)
    assert table_shape(surface) == (*g4.shape, 4, 2, surface.control.n_actions)
    without = load_experiment("panda-surface", ["learning.slide_bins=1"])
    assert g4.n_states == ToolGrid.of(without).n_states * 4
    assert table_shape(without) == (*g4.shape, 2, surface.control.n_actions)
    assert surface.fingerprint() != without.fingerprint()
    one = np.array([[0.55, 0.0, 0.0]] * 5)
    s = g4.index(one, np.ones(5), np.array([0.0, 0.024, 0.026, 0.09, 0.2]))  # 2.5 cm bins
    assert np.array_equal(s - s[0], [0, 0, 2, 6, 6])


def test_the_policy_counts_the_slide_as_the_carry_does():
    """Down until contact, then the in-band direction: at each step the distance the greedy
    policy counts from the observations lies within 1 mm of the carry's."""
    cfg = load_experiment("panda-surface", ["learning.slide_bins=4"])
    arm = SpatialArm(cfg, n_copies=1)
    normal = -arm.directions[:, 2] * arm.force
    slide = int(np.argmin(np.abs(normal - cfg.scene.target_force)))
    down = int(np.argmin(arm.directions[:, 2]))
    grid = ToolGrid.of(cfg)
    k, w = grid.slide_bins, grid.slide_width
    act = table_policy(np.arange(grid.n_states), grid, obs_columns(arm))  # action = state
    arm.reset(0, (0.55, 0.0, 0.28))
    obs = np.zeros((1, arm.n_obs))
    counted = []
    for a in [down] * 4 + [slide] * 10 + [down] * 2 + [slide] * 4:
        arm.observe(obs)
        slide_bin = (int(act(obs)[0]) // 2) % k
        slid = arm.carry(0)["slid"]
        counted.append(slid)
        near = {min(int(d // w), k - 1) for d in (max(slid - 1e-3, 0.0), slid + 1e-3)}
        assert slide_bin in near, (len(counted), slid, slide_bin)
        _, success, _ = arm.step(np.array([a]))
        if success[0]:
            break
    assert max(counted) > 2 * w and 0.0 in counted[5:]  # several bins, and a restart
