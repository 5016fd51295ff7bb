"""``forcerl watch`` of a spatial run: its greedy policy acting in 3-D, episode by episode.

The episodes are those of the spatial test protocol (``evaluation.spatial``): the same
starts (drawn from ``evaluation.seed``, or ``--seed``), the same sensor-noise stream per
start ([seed, ``NOISE_TAG``, j]), the horizon ``evaluation.duration`` in whole learning
steps, each ended at success or blow-up, the outcome classified the same way.  They are
stepped through the face ``sim.spatial.SpatialArm`` (one copy, reset per episode), recorded
step by step (``io.spatial_trace.EpisodeRecorder``: the whole ``qpos``/``qvel``, the tool,
the commanded and contact forces, the floor force, latch, success, reward) and shown in the
3-D views of ``viz.rerun_spatial``; optionally written as a spatial trace as well, which
``forcerl replay`` shows again.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from forcerl_cli.io.spatial_trace import EpisodeRecorder, SpatialEpisode

Act = Callable[[np.ndarray], Any]
"""a policy: observations (1, n_obs) -> actions ((1,) index or (1, 3) force [N])"""


@dataclasses.dataclass(frozen=True)
class SpatialGreedy:
    """The greedy policy of a spatial run: a table's guide over its tool grid, or an SB3
    model."""

    cfg: Any
    learner: str
    """``table`` or the SB3 algorithm"""
    run_dir: Path
    act_for: Callable[[Any], Act]
    """the policy on an arm (``SpatialArm``: its observation's columns by name)"""


def load_spatial_greedy(run_dir: Path, trust_pickles: bool = False) -> SpatialGreedy:
    """The run's config and greedy policy, checked as ``forcerl evaluate`` checks them."""
    from forcerl_cli.errors import CheckpointError
    from forcerl_cli.learners import sb3_files, spatial_table

    run_dir = Path(run_dir)
    if sb3_files.is_sb3_run(run_dir):
        from forcerl_cli.learners.sb3_model import spatial_act

        cfg, info = sb3_files.load_sb3_run(run_dir, trust_pickles)
        act = spatial_act(cfg, sb3_files.load_model(run_dir, cfg, info))
        return SpatialGreedy(cfg, cfg.learning.algorithm, run_dir, lambda arm: act)
    cfg, learner = spatial_table.load_run(run_dir)
    if learner is None:
        raise CheckpointError(f"{run_dir}: a spatial {cfg.learning.algorithm} run without its "
                              "checkpoint; nothing to watch")
    guide, grid = learner.guide.copy(), learner.grid

    def table_act(arm: Any) -> Act:
        return spatial_table.table_policy(guide, grid, spatial_table.obs_columns(arm))

    return SpatialGreedy(cfg, "table", run_dir, table_act)


def starts_of(cfg: Any, n: int, seed: int | None) -> np.ndarray:
    """The first ``n`` evaluation starts (n, 3) [m] of ``seed`` (default ``evaluation.seed``)."""
    from forcerl_cli.evaluation.spatial import evaluation_starts

    return evaluation_starts(cfg, n, seed)


def sample(rec: EpisodeRecorder, arm: Any, t: float, reward: float = 0.0,
           success: bool = False, status: int = 0) -> None:
    """Copy 0 of ``arm`` now, into ``rec``."""
    from forcerl_cli.sim.layouts import SC_LATCH

    command, contact, floor = arm.last_forces(0)
    d = arm.datas[0]
    rec.add(t=t, qpos=d.qpos, qvel=d.qvel, tool=arm.tool_position(0), command=command,
            contact=contact, floor_force=floor, latch=arm.C[0, SC_LATCH] > 0.5,
            success=success, reward=reward, status=status)


@dataclasses.dataclass(frozen=True)
class Watched:
    """One watched episode: what happened (as the test protocol says it) and its record."""

    index: int
    start: np.ndarray
    outcome: str
    success_s: float | None
    episode: SpatialEpisode


def record(arm: Any, act: Act, start: np.ndarray, n_steps: int, *, policy: str = "greedy",
           index: int = 0, noise_seed: Any = None, stop: bool = True) -> SpatialEpisode:
    """Copy 0 of ``arm`` reset at ``start`` (its sensor noise from ``noise_seed``, if given)
    and stepped under ``act`` (observations (1, n_obs) -> the face's actions) for
    ``n_steps`` learning steps, ended at success or blow-up with ``stop``: the state at the
    start and after every step."""
    from forcerl_cli.sim.layouts import OK
    from forcerl_cli.sim.spatial_scene import quat_of

    if noise_seed is not None:
        arm.seed_noise(0, noise_seed)
    arm.reset(0, start)
    R, p = arm.plate(0)
    rec = EpisodeRecorder(start=start, plate=np.r_[p, quat_of(R)], policy=policy, index=index)
    sample(rec, arm, 0.0)
    obs = np.zeros((1, arm.n_obs))
    step_s = arm.cfg.simulation.step_duration
    for k in range(n_steps):
        arm.observe(obs)
        reward, success, status = arm.step(act(obs.copy()))
        sample(rec, arm, (k + 1) * step_s, float(reward[0]), bool(success[0]),
               int(status[0]))
        if stop and (status[0] != OK or success[0]):
            break
    return rec.episode()


def outcome_of(ep: SpatialEpisode) -> str:
    """The test protocol's outcome of a recorded episode (``evaluation.spatial``): from its
    steps, the start excluded."""
    from forcerl_cli.evaluation.outcomes import classify
    from forcerl_cli.evaluation.spatial import CONTACT_N
    from forcerl_cli.sim.layouts import OK

    c = {k: np.asarray(v)[1:] for k, v in ep.columns.items()}
    contact = np.stack([c["contact_x"], c["contact_y"], c["contact_z"]], axis=1)
    touched = (np.linalg.norm(contact, axis=1) > CONTACT_N) | (c["floor_force"] > CONTACT_N)
    return classify(blown_up=bool((c["status"] != OK).any()), success=bool(c["success"].any()),
                    recess=bool(c["latch"].any()), contact=bool(touched.any()))


def play(greedy: SpatialGreedy, starts: np.ndarray, duration: float | None, seed: int | None,
         show: Callable[[Watched], None], arm: Any = None) -> Any:
    """Each start's greedy episode (module docstring), handed to ``show`` as soon as it is
    simulated; returns the arm (its model is the scene's)."""
    from forcerl_cli.evaluation.spatial import (
        NOISE_TAG,
        checked_actions,
        spatial_draw,
        test_steps,
    )
    from forcerl_cli.sim.spatial import SpatialArm

    cfg = greedy.cfg
    ev_seed = cfg.evaluation.seed if seed is None else seed
    n_steps = test_steps(cfg, duration)
    arm = arm or SpatialArm(cfg, n_copies=1, draw=spatial_draw(cfg))
    policy = greedy.act_for(arm)

    def act(obs: np.ndarray) -> np.ndarray:
        return checked_actions(cfg, policy(obs), 1)

    for j, start in enumerate(np.asarray(starts, dtype=np.float64).reshape(-1, 3)):
        ep = record(arm, act, start, n_steps, index=j, noise_seed=[ev_seed, NOISE_TAG, j])
        outcome = outcome_of(ep)
        show(Watched(j, start, outcome, ep.success_time if outcome == "success" else None, ep))
    return arm


OUTCOME_TEXT = {
    "success": "success",
    "no_contact": "never touched the plate",
    "stage1_only": "touched the plate only",
    "recess_no_hold": "went through the opening without the press held",
    "blown_up": "simulation blew up",
}
"""the spatial protocol's outcomes (``evaluation.outcomes.OUTCOMES``) in words"""


def outcome_line(w: Watched) -> str:
    """``success at 1.35 s, peak floor force 12.0 N`` and the like."""
    what = OUTCOME_TEXT.get(w.outcome, w.outcome)
    if w.success_s is not None:
        what += f" at {w.success_s:.2f} s"
    floor = w.episode.columns["floor_force"]
    return f"{what}, peak floor force {float(np.max(floor)) if len(floor) else 0.0:.1f} N"
