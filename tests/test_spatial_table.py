"""The spatial table: its 3-D tool-position grid, its update rule, its determinism, and that
it learns the plate task."""

import numpy as np
import pytest

from forcerl_cli.config import load_experiment
from forcerl_cli.rl.spatial_task import ToolGrid, grid_box, q_update, table_shape

pytest.importorskip("mujoco")


@pytest.fixture
def cfg():
    return load_experiment("panda")


def test_the_grid_covers_the_start_box_and_the_plate_with_a_seeded_offset(cfg):
    grid = ToolGrid.of(cfg)
    lo, hi = grid_box(cfg)
    sc = cfg.scene
    start_lo = np.array([sc.start_x - sc.start_half_x, sc.start_y - sc.start_half_y,
                         sc.start_z - sc.start_half_z])
    floor = np.array([sc.plate_x + sc.opening_u, sc.plate_y + sc.opening_v,
                      sc.plate_z - sc.recess_depth])
    assert np.all(lo < start_lo) and np.all(lo < floor) and np.all(hi > start_lo)
    origin = np.array(grid.origin)
    w = cfg.learning.tool_bin_width
    assert np.all(origin <= lo) and np.all(origin > lo - w)  # moved by less than a bin
    assert np.all(origin + np.array(grid.shape) * w >= hi)
    other = ToolGrid.of(load_experiment("panda", ["seed=1"]))
    assert other.origin != grid.origin and other.shape[0] >= grid.shape[0] - 1
    assert table_shape(cfg) == (*grid.shape, 2, cfg.control.n_actions)
    # one bin per cube, the latch doubles the states, a tool outside falls in the edge bin
    pts = np.array([floor, floor + [w, 0, 0], floor + [0, 0, w], [10.0, -10.0, 10.0]])
    s = grid.index(pts, np.zeros(4))
    assert len(set(s[:3].tolist())) == 3 and s.min() >= 0 and s.max() < grid.n_states
    assert s[3] == grid.index(np.array([[hi[0] + 1, lo[1] - 1, hi[2] + 1]]), [0])[0]
    assert np.array_equal(grid.index(pts, np.ones(4)), s + 1)


def test_the_update_takes_the_success_rule_and_the_mean_rate(cfg):
    Q, visits, guide = np.zeros((3, 4)), np.zeros((3, 4), np.int64), np.zeros(3, np.int64)
    Q[2] = [0.0, 2.0, 0.0, 0.0]
    q_update(cfg, Q, visits, guide, 0, 1, -1.0, 2, False)  # mean rate: 1/1
    assert Q[0, 1] == -1.0 + cfg.learning.gamma * 2.0 and visits[0, 1] == 1
    q_update(cfg, Q, visits, guide, 0, 1, 3.0, 2, False)  # the mean of the two targets
    assert Q[0, 1] == pytest.approx((-1.0 + 3.0) / 2 + cfg.learning.gamma * 2.0)
    q_update(cfg, Q, visits, guide, 1, 3, 0.5, 2, True)  # absorb: r / (1 - gamma)
    assert Q[1, 3] == pytest.approx(0.5 / (1 - cfg.learning.gamma)) and guide[1] == 3
    skip = load_experiment("panda", ["learning.terminal=skip"])
    q_update(skip, Q, visits, guide, 1, 0, 9.0, 2, True)
    assert Q[1, 0] == 0.0 and visits[1, 0] == 0
    term = load_experiment("panda", ["learning.terminal=terminal"])
    q_update(term, Q, visits, guide, 1, 0, 9.0, 2, True)
    assert Q[1, 0] == 9.0


def _trained(cfg, steps):
    from forcerl_cli.learners.spatial_table import SpatialTableLearner

    learner = SpatialTableLearner(cfg)
    learner.start(None)
    for _ in range(steps):
        learner._step()
    return learner


def test_the_same_seed_gives_the_same_table_bit_for_bit(cfg):
    short = load_experiment("panda", ["episodes.steps=2"])
    a, b = _trained(short, 5), _trained(short, 5)
    assert a.episodes_done == 0 and len(a.pending) == 2 * 16  # two episodes per copy ended
    assert np.array_equal(a.Q, b.Q) and np.array_equal(a.visits, b.visits)
    assert np.array_equal(a.carry, b.carry) and np.array_equal(a.pending, b.pending)
    assert a.visits.sum() == 5 * 16 and a.Q.any()
    other = _trained(load_experiment("panda", ["episodes.steps=2", "seed=1"]), 5)
    assert not np.array_equal(other.pending, a.pending)


ABOVE_THE_OPENING = ("scene.start_x=0.58", "scene.start_y=-0.02", "scene.start_z=0.29",
                     "scene.start_half_x=0.004", "scene.start_half_y=0.004",
                     "scene.start_half_z=0.01", "scene.clearance=0.006")
"""starts in a 8 x 8 x 20 mm box 4 cm above a narrow (6 mm clearance) opening: the table need
only learn down, the recess's walls guiding it onto the floor"""


@pytest.mark.slow
def test_the_table_learns_to_press_the_floor_from_above_the_opening(tmp_path):
    import json

    from clirun import invoke

    res = invoke("train", "panda", *ABOVE_THE_OPENING, "episodes.count=160", "episodes.steps=30",
                 "evaluation.eval_every=160", "evaluation.eval_starts=16",
                 "evaluation.duration=1.5", "--runs-dir", tmp_path, "--json", "-q")
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["greedy_n_starts"] == 16 and summary["greedy_success"] >= 0.9
