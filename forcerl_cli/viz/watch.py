"""``forcerl watch``: a run's greedy policy acting, episode by episode, in the Rerun views.

The episodes are those of ``forcerl evaluate`` (``docs/model.md``, "Evaluation protocol"):
the same starts, horizon and policy, run past success to the horizon.  A table's are
simulated by the compiled protocol with their 1 ms record; an SB3 model acts through
``WallPushEnv`` (as ``evaluate`` runs it), and its actions are then replayed by the compiled
rollout for the record (the physics is deterministic, so it is the same simulation).

Each episode goes to the evaluation views of ``rerun_log`` (arm and wall, tool path,
contact force, x(t), y(t) under ``/eval/*/run_NNN``, a log line at its start and end), with
the commanded force as an arrow at the tool (``/world/command``), on timelines that run on
from one episode to the next.  It is sent in chunks of
``CHUNK_S`` simulated seconds, paced at ``speed`` x real time so that a live viewer shows it
as it happens; ``speed = 0`` sends everything at once.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.evaluation.outcomes import OUTCOME_TEXT
from forcerl_cli.evaluation.results import StartResult
from forcerl_cli.sim import layouts as lay

CHUNK_S = 0.05
"""simulated seconds sent at a time (20 updates a second at real time)"""
ARM_EVERY = 10
"""the arm and the commanded force are drawn every this many 1 ms samples"""

SAMPLE_COLUMNS = ("q1", "q2", "x", "y", "fx", "fy", "fcx", "fcy")
"""the record's columns that the views show (``layouts.RECORD``)"""

Show = Callable[[StartResult, lay.Rows], None]
"""receives each episode's outcome and its 1 ms record (``layouts.RECORD`` rows)"""


@dataclasses.dataclass(frozen=True, slots=True)
class Greedy:
    """The greedy policy of a run: a table's guide, or an SB3 model (``with_model``)."""

    cfg: ExperimentConfig
    learner: str
    """``table`` or the SB3 algorithm"""
    run_dir: Path
    guide: np.ndarray | None = None
    info: dict[str, Any] | None = None
    """an SB3 run's checked ``run.json``"""
    model: Any = None

    def with_model(self) -> Greedy:
        """Itself with an SB3 run's model loaded (imports torch: a few seconds)."""
        if self.info is None or self.model is not None:
            return self
        from forcerl_cli.learners import sb3_files

        return dataclasses.replace(
            self, model=sb3_files.load_model(self.run_dir, self.cfg, self.info))


def load_greedy(run_dir: Path, trust_pickles: bool = False) -> Greedy:
    """The run's config and greedy policy, checked as ``forcerl evaluate`` checks them (the
    checkpoint; an older SB3 run's pickles only with ``trust_pickles``; the model itself is
    loaded by ``with_model``)."""
    from forcerl_cli.learners import qtable, sb3_files

    if not sb3_files.is_sb3_run(run_dir):
        cfg, agent, _ = qtable.load_run(run_dir)
        return Greedy(cfg, "table", run_dir, guide=agent.guide)
    cfg, info = sb3_files.load_sb3_run(run_dir, trust_pickles)
    return Greedy(cfg, cfg.learning.algorithm, run_dir, info=info)


def play(greedy: Greedy, starts: np.ndarray, duration: float | None, show: Show) -> None:
    """Simulate the greedy episode from each start (shape (n, 2) [rad]), handing each to
    ``show`` as soon as it is simulated."""
    from forcerl_cli.evaluation.any_policy import evaluate_policy
    from forcerl_cli.evaluation.protocol import Policy, evaluate

    cfg = greedy.cfg
    if greedy.info is None:
        evaluate(cfg, Policy(kind="greedy"), guide=greedy.guide, starts=starts,
                 duration=duration, trace="all", on_start=lambda sr, tr: show(sr, tr.record))
        return
    n_total = round((cfg.evaluation.duration if duration is None else duration)
                    / cfg.simulation.dt)
    predict = greedy.with_model().model.predict
    for i, q in enumerate(np.asarray(starts, dtype=np.float64).reshape(-1, 2)):
        actions: list[int] = []
        act = functools.partial(_greedy_action, predict, actions)
        res = evaluate_policy(cfg, act, observation=cfg.learning.observation,
                              starts=q[None, :], duration=duration, name="greedy")
        show(dataclasses.replace(res.starts[0], index=i), replayed(cfg, q, actions, n_total))


def _greedy_action(predict: Any, actions: list[int], obs: Any) -> int:
    """SB3's deterministic action for ``obs``, also appended to ``actions``."""
    a = int(np.asarray(predict(obs, deterministic=True)[0]).reshape(-1)[0])
    actions.append(a)
    return a


def replayed(cfg: ExperimentConfig, q: np.ndarray, actions: list[int], n_total: int
             ) -> lay.Rows:
    """The 1 ms record of the episode from rest at ``q`` under one action per step, cut at
    ``n_total`` substeps, or after the substep that blew up."""
    from forcerl_cli.sim.compiled import CompiledArm, start_state

    record = CompiledArm(cfg).replay(start_state(q), np.asarray(actions, dtype=np.int64)).record
    assert record is not None
    return record.head(n_total)


def outcome_line(sr: StartResult) -> str:
    """``success at 2.35 s, peak force 14.2 N`` and the like."""
    what = OUTCOME_TEXT.get(sr.outcome, sr.outcome)
    if sr.success_s is not None:
        what += f" at {sr.success_s:.2f} s"
    return f"{what}, peak force {sr.peak_force_n:.1f} N"


class RerunEpisodes:
    """``Show`` for a recording: each episode into the evaluation views, paced at ``speed``
    x real time (0: at once)."""

    def __init__(self, rec: Any, cfg: ExperimentConfig, speed: float,
                 sleep: Callable[[float], None] = time.sleep,
                 clock: Callable[[], float] = time.monotonic):
        from forcerl_cli.viz.rerun_log import log_static

        self.rec, self.cfg, self.speed = rec, cfg, speed
        self.sleep, self.clock = sleep, clock
        self.dt_ns = round(cfg.simulation.dt * 1e9)
        self.k0 = 0  # substeps of the episodes before this one (the timelines run on)
        self.shown = 0
        log_static(rec, cfg, "eval")
        import rerun as rr

        rec.log("/world/command", rr.Arrows2D.from_fields(radii=0.006, colors=[255, 140, 0]),
                static=True)

    def __call__(self, sr: StartResult, record: lay.Rows) -> None:
        import rerun as rr

        from forcerl_cli.viz.rerun_log import log_samples

        rec, n = self.rec, len(record)
        name = f"run_{sr.index:03d}"
        k = self.k0 + np.arange(n, dtype=np.int64)
        cols = {c: record[c] for c in SAMPLE_COLUMNS}
        cols |= {"sequence": k, "log_time": k * self.dt_ns}
        self._text(self.k0, f"{name}: start q = ({sr.q0[0]:.3f}, {sr.q0[1]:.3f}) rad, tool at "
                   f"({sr.tool0[0]:.3f}, {sr.tool0[1]:.3f}) m")
        chunk = max(1, round(CHUNK_S / self.cfg.simulation.dt)) if self.speed > 0 else n
        began = self.clock()
        path = np.stack([cols["x"], -cols["y"]], axis=1)  # y negated, as the arm's
        for lo in range(0, n, chunk):
            hi = min(n, lo + chunk)
            if self.speed > 0:  # this chunk is shown when its simulated time has come
                self.sleep(max(0.0, began + hi * self.cfg.simulation.dt / self.speed
                               - self.clock()))
            part = {c: v[lo:hi] for c, v in cols.items()}
            log_samples(rec, self.cfg, part, "/eval", name, arm_every=ARM_EVERY)
            self._command(part)
            rec.set_time("step", sequence=int(k[hi - 1]))
            rec.set_time("sim_time", duration=float(k[hi - 1]) * self.cfg.simulation.dt)
            rec.log(f"/world/eval/{name}/path",
                    rr.LineStrips2D([path[:hi]], radii=0.003, colors=[0, 200, 255]))
        self._text(self.k0 + n - 1, f"{name}: {outcome_line(sr)}")
        self.k0 += n
        self.shown += 1

    def _command(self, part: dict[str, np.ndarray]) -> None:
        """The commanded force as an arrow at the tool, with the arm's samples (y negated);
        ``control.force`` draws 0.1 m long."""
        import rerun as rr

        sel = slice(None, None, ARM_EVERY)
        scale = 0.1 / self.cfg.control.force
        t = part["log_time"][sel] * 1e-9
        origins = np.stack([part["x"][sel], -part["y"][sel]], axis=1)
        vectors = scale * np.stack([part["fcx"][sel], -part["fcy"][sel]], axis=1)
        index = [rr.TimeColumn("step", sequence=part["sequence"][sel]),
                 rr.TimeColumn("sim_time", duration=t)]
        self.rec.send_columns("/world/command", indexes=index,
                              columns=rr.Arrows2D.columns(origins=origins, vectors=vectors))

    def _text(self, k: int, text: str) -> None:
        import rerun as rr

        self.rec.set_time("step", sequence=int(k))
        self.rec.set_time("sim_time", duration=k * self.cfg.simulation.dt)
        self.rec.log("/log", rr.TextLog(text))
