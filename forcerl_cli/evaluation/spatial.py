"""The test protocol of a spatial experiment (``docs/spatial.md``, "Evaluation and
robustness").

``evaluate_spatial_policy`` drives copies of the spatial arm (``sim.spatial.SpatialArm``)
with any policy ``act(obs) -> actions``, batched over the copies: ``obs`` is the face's
observation array (n, n_obs) (``SpatialArm.obs_names``), the actions are direction indices
(n,) for discrete control or forces (n, 3) [N] for continuous control.  The protocol is the
planar one carried over:

- the starts are drawn from the scene's start box by their own generator, seeded by
  ``evaluation.seed`` (or ``seed``), so every policy meets the same starts, and start j's
  sensor noise comes from its own stream, seeded by [that seed, ``NOISE_TAG``, j];
- every start runs ``evaluation.duration`` seconds (whole learning steps) or until it
  succeeds or blows up;
- each start's outcome is one of ``evaluation.outcomes.OUTCOMES`` (``classify``): success;
  recess_no_hold (the tool went through the opening, the latch set, without the press held);
  stage1_only (it touched the plate only); no_contact; blown_up;
- the success rate comes with its 95 % Wilson interval, beside the median time to success
  and the floor's normal force at each start's end (at success, or at the horizon).

A perturbation ``draw`` (``spatial_draw``: one value per factor of the ``perturbation``
section) moves and tilts the plate, scales friction and stiffness, delays the command and
adds sensor noise to the observations (the face applies it); ``draws`` gives each start a
draw of its own (the robustness suite's "all at once").

``evaluate_spatial_suite`` runs a robustness suite (``evaluation.robustness``: the suite
file format, its conditions and checks are the planar ones; the factors are the spatial
``perturbation`` section's, the shipped suite ``suites/spatial.yaml``).
"""

from __future__ import annotations

import dataclasses
import math
import statistics
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from forcerl_cli.config.spatial import SpatialConfig, SpatialPerturbationParams
from forcerl_cli.errors import EvaluationError
from forcerl_cli.evaluation.outcomes import classify
from forcerl_cli.evaluation.results import Outcomes
from forcerl_cli.evaluation.robustness import (
    ConditionResult,
    Suite,
    check_suite,
    condition_config,
    load_suite,
    perturbation_streams,
)
from forcerl_cli.sim.layouts import OK, SC_LATCH

Act = Callable[[np.ndarray], Any]
"""a policy: observations (n, n_obs) -> actions, (n,) indices or (n, 3) forces [N]"""
CHUNK = 128
"""copies of the arm stepped together (one compiled call per step)"""
RANDOM_TAG = 0x5EA
"""mixed into the random policy's seed: [evaluation seed, RANDOM_TAG]"""
NOISE_TAG = 0x5EB
"""mixed into start j's sensor-noise stream: [evaluation seed, NOISE_TAG, j]"""
CONTACT_N = 1e-6
"""a contact force on the tool above this [N] counts as a touch"""


# -- perturbation draws ------------------------------------------------------------------------
def factor_names() -> list[str]:
    """The factors of a spatial experiment's ``perturbation`` section, in field order."""
    return [f.name for f in dataclasses.fields(SpatialPerturbationParams)]


def spatial_draw(cfg: SpatialConfig, rng: np.random.Generator | None = None) -> dict[str, float]:
    """One draw of ``cfg.perturbation``: with ``rng``, ``sim.spatial.sample_draw`` (each
    ranged factor uniform in its range); without, each fixed factor's value and each ranged
    one at its nominal value (the section's default), as the planar protocol tests a
    domain-randomised run on the nominal task."""
    if rng is not None:
        from forcerl_cli.sim.spatial import sample_draw

        return sample_draw(cfg, rng)
    out: dict[str, float] = {}
    for name in factor_names():
        f = getattr(cfg.perturbation, name)
        nominal = SpatialPerturbationParams.__dataclass_fields__[name].default
        out[name] = float(nominal[0] if f.ranged else f.lo)
    return out


# -- results -----------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True, kw_only=True)
class SpatialStart:
    """One test: where the tool started, what happened, when, and the floor's force."""

    index: int
    start: tuple[float, float, float]
    """the tool's start position, world [m]"""
    outcome: str
    success_s: float | None
    """time to success [s] (the end of the learning step that reached it), None without"""
    floor_force_n: float
    """the floor's normal force at the end of the test (success or horizon) [N]"""
    peak_floor_force_n: float
    steps: int
    """learning steps simulated"""

    def row(self) -> dict[str, Any]:
        x, y, z = self.start
        return {"start": self.index, "x_m": x, "y_m": y, "z_m": z, "outcome": self.outcome,
                "success_s": self.success_s, "floor_force_n": self.floor_force_n,
                "peak_floor_force_n": self.peak_floor_force_n, "steps": self.steps}


@dataclass(frozen=True, slots=True)
class PolicyName:
    """A policy's name (``greedy``, ``random``, ``constant:K``, ...) and its file-name form."""

    name: str

    @property
    def slug(self) -> str:
        return self.name.replace(":", "")


@dataclass(frozen=True, slots=True, kw_only=True)
class SpatialResult(Outcomes):
    """One policy over a set of starts of a spatial experiment (the planar
    ``EvaluationResult``'s summary and rows, so ``protocol.write_evaluation`` and
    ``protocol.format_table`` write and show it)."""

    policy: PolicyName
    duration_s: float
    evaluation_seed: int | None
    """seed of the starts; None for given starts"""
    starts: tuple[SpatialStart, ...]

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary (``summary.json``, ``--json``)."""
        times = [s.success_s for s in self.starts if s.success_s is not None]
        final = [s.floor_force_n for s in self.starts]
        peaks = [s.peak_floor_force_n for s in self.starts]
        lo, hi = self.success_ci95
        return {"policy": self.policy.name, "n_starts": self.n_starts,
                "successes": self.successes, "success_rate": self.success_rate,
                "success_ci95": [lo, hi],
                "median_time_to_success_s": statistics.median(times) if times else None,
                "median_final_floor_force_n": statistics.median(final) if final else None,
                "mean_final_floor_force_n": statistics.fmean(final) if final else None,
                "median_peak_force_n": statistics.median(peaks) if peaks else None,
                "max_peak_force_n": max(peaks, default=None),
                "outcomes": self.outcome_counts(), "duration_s": self.duration_s,
                "evaluation_seed": self.evaluation_seed}


# -- the protocol ------------------------------------------------------------------------------
def test_steps(cfg: SpatialConfig, duration: float | None = None) -> int:
    """Learning steps of one test: ``duration`` (default ``evaluation.duration``) in whole
    steps of ``simulation.step_duration``, at least one."""
    d = cfg.evaluation.duration if duration is None else duration
    if not (math.isfinite(d) and d > 0):
        raise EvaluationError(f"duration {d!r}: must be a finite number > 0 [s]",
                              field="duration")
    return max(1, round(d / cfg.simulation.step_duration))


def evaluation_starts(cfg: SpatialConfig, n: int, seed: int | None = None) -> np.ndarray:
    """``n`` tool starts (n, 3) [m] from the scene's start box, drawn by a generator seeded
    by ``seed`` (default ``evaluation.seed``): the same for every policy and condition."""
    from forcerl_cli.sim.spatial import SpatialArm

    rng = np.random.Generator(np.random.PCG64(cfg.evaluation.seed if seed is None else seed))
    arm = SpatialArm(cfg, n_copies=1)
    return np.array([arm.sample_start(rng) for _ in range(n)], dtype=np.float64).reshape(n, 3)


def checked_actions(cfg: SpatialConfig, actions: Any, n: int) -> np.ndarray:
    """The policy's answer as the face takes it, refused in one line when it is not."""
    a = np.asarray(actions)
    if cfg.control.actions == "discrete":
        a = a.reshape(-1) if a.size == n else a
        ok = (a.shape == (n,) and np.issubdtype(a.dtype, np.integer)
              and bool(np.all((a >= 0) & (a < cfg.control.n_actions))))
        if not ok:
            raise EvaluationError(f"policy: gave {a.dtype} actions of shape {a.shape}; "
                                  f"discrete control takes ({n},) direction indices in "
                                  f"[0, {cfg.control.n_actions})", field="policy")
        return np.ascontiguousarray(a, dtype=np.int64)
    a = a.reshape(n, 3) if a.size == 3 * n else a
    if a.shape != (n, 3) or not np.issubdtype(a.dtype, np.number) or not np.all(np.isfinite(a)):
        raise EvaluationError(f"policy: gave actions of shape {a.shape}; continuous control "
                              f"takes ({n}, 3) finite forces [N]", field="policy")
    return np.ascontiguousarray(a, dtype=np.float64)


def _run_chunk(cfg: SpatialConfig, act: Act, draws: Sequence[dict[str, float]],
               starts: np.ndarray, first: int, n_steps: int, seed: int) -> list[SpatialStart]:
    """Starts ``first ..`` (the rows of ``starts``, under ``draws``, one each) on one arm of
    len(starts) copies; start j's sensor noise from the stream [seed, NOISE_TAG, j]."""
    from forcerl_cli.sim.sharing import default_threads
    from forcerl_cli.sim.spatial import SpatialArm

    n = len(starts)
    arm = SpatialArm(cfg, n_copies=n, draw=draws[0], threads=default_threads(n))
    for i in range(n):
        if draws[i] is not draws[0]:
            arm.set_draw(i, draws[i])
        arm.seed_noise(i, [seed, NOISE_TAG, first + i])
        arm.reset(i, starts[i])
    obs = np.zeros((n, arm.n_obs), dtype=np.float64)
    active = np.ones(n, dtype=bool)
    success_k = np.full(n, -1, dtype=np.int64)
    blown = np.zeros(n, dtype=bool)
    latched = np.zeros(n, dtype=bool)
    touched = np.zeros(n, dtype=bool)
    floor = np.zeros(n)
    peak = np.zeros(n)
    steps = np.zeros(n, dtype=np.int64)
    for k in range(n_steps):
        arm.observe(obs)
        actions = checked_actions(cfg, act(obs.copy()), n)
        _, success, status = arm.step(actions, active)  # the finished ones stay put
        for i in np.flatnonzero(active):
            steps[i] = k + 1
            _, contact, f_floor = arm.last_forces(i)
            latched[i] |= arm.C[i, SC_LATCH] > 0.5
            touched[i] |= float(np.linalg.norm(contact)) > CONTACT_N or f_floor > CONTACT_N
            floor[i] = f_floor
            peak[i] = max(peak[i], f_floor)
            if status[i] != OK:
                blown[i], active[i] = True, False
            elif success[i]:
                success_k[i], active[i] = k, False
        if not active.any():
            break
    step_s = cfg.simulation.step_duration
    return [SpatialStart(
        index=first + i, start=(float(starts[i, 0]), float(starts[i, 1]), float(starts[i, 2])),
        outcome=classify(blown_up=bool(blown[i]), success=bool(success_k[i] >= 0),
                         recess=bool(latched[i]), contact=bool(touched[i])),
        success_s=(success_k[i] + 1) * step_s if success_k[i] >= 0 else None,
        floor_force_n=float(floor[i]), peak_floor_force_n=float(peak[i]),
        steps=int(steps[i])) for i in range(n)]


def evaluate_spatial_policy(cfg: SpatialConfig, act: Act, n_starts: int | None = None,
                            draw: dict[str, float] | None = None, seed: int | None = None, *,
                            starts: np.ndarray | None = None,
                            draws: Sequence[dict[str, float]] | None = None,
                            duration: float | None = None, name: str = "policy",
                            chunk: int = CHUNK) -> SpatialResult:
    """The test protocol (module docstring) of ``act`` on ``cfg``.

    ``n_starts`` (default ``evaluation.starts``) starts from ``seed`` (default
    ``evaluation.seed``), or the given ``starts`` (n, 3) [m]; ``draw``: one perturbation
    draw for every start (None: ``spatial_draw(cfg)``, ranges at their nominal value), or
    ``draws``: one per start; ``duration`` [s] (default
    ``evaluation.duration``).  Deterministic: the same arguments give the same result.
    """
    if draw is not None and draws is not None:
        raise EvaluationError("give draw (one for every start) or draws (one per start), "
                              "not both")
    ev_seed = cfg.evaluation.seed if seed is None else seed
    if starts is None:
        n = cfg.evaluation.starts if n_starts is None else n_starts
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise EvaluationError(f"n_starts = {n!r}: must be an integer >= 1",
                                  field="n_starts")
        points = evaluation_starts(cfg, int(n), ev_seed)
    else:
        points = np.asarray(starts, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3 or not np.all(np.isfinite(points)):
            raise EvaluationError(f"starts: shape {points.shape}: must be (n, 3) finite tool "
                                  "positions [m]", field="start")
    n = len(points)
    if draws is not None and len(draws) != n:
        raise EvaluationError(f"draws: {len(draws)} given for {n} starts")
    if draws is None:
        one = spatial_draw(cfg) if draw is None else dict(draw)
        draws = [one] * n
    n_steps = test_steps(cfg, duration)
    out: list[SpatialStart] = []
    for lo in range(0, n, chunk):
        out += _run_chunk(cfg, act, draws[lo:lo + chunk], points[lo:lo + chunk], lo, n_steps,
                          ev_seed)
    return SpatialResult(policy=PolicyName(name), duration_s=n_steps * cfg.simulation.step_duration,
                         evaluation_seed=ev_seed if starts is None else None,
                         starts=tuple(out))


# -- built-in policies -------------------------------------------------------------------------
def down_direction(directions: np.ndarray) -> int:
    """The index of the force direction nearest to straight down (-z)."""
    return int(np.argmin(np.asarray(directions)[:, 2]))


def builtin_policy(cfg: SpatialConfig, text: str, seed: int | None = None) -> tuple[str, Act]:
    """``random`` (a uniform direction every step, from a generator seeded by ``seed``,
    default ``evaluation.seed``) or ``constant:K`` (always direction K, ``SpatialArm``'s
    ``directions``; ``constant:down``: the one nearest -z); for continuous control the force
    is ``control.force`` along that direction.  Returns (name, act)."""
    from forcerl_cli.sim.spatial import sphere_directions

    directions = sphere_directions(cfg.control.n_actions)  # SpatialArm.directions
    n_dir = len(directions)
    kind, _, arg = text.strip().partition(":")
    discrete = cfg.control.actions == "discrete"
    force = cfg.control.force
    if kind == "random" and not arg:
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(
            [cfg.evaluation.seed if seed is None else seed, RANDOM_TAG])))

        def random_act(obs: np.ndarray) -> np.ndarray:
            idx = rng.integers(0, n_dir, size=len(obs))
            return idx if discrete else force * directions[idx]

        return "random", random_act
    if kind == "constant":
        k = down_direction(directions) if arg.strip() == "down" else _index(arg, n_dir)
        if k is not None:
            def constant_act(obs: np.ndarray) -> np.ndarray:
                if discrete:
                    return np.full(len(obs), k, dtype=np.int64)
                return np.tile(force * directions[k], (len(obs), 1))

            return f"constant:{k}", constant_act
    raise EvaluationError(f"policy {text!r}: a spatial experiment takes greedy (a run's), "
                          f"random or constant:K (direction K of 0 to {n_dir - 1}; "
                          "constant:down: the one nearest -z)", field="policy")


def _index(text: str, n: int) -> int | None:
    try:
        k = int(text)
    except ValueError:
        return None
    return k if 0 <= k < n else None


# -- robustness ----------------------------------------------------------------------------------
ActFor = Callable[[SpatialConfig], Act]
"""a policy for a suite: the experiment of a condition -> a fresh ``act`` for it (a random
policy starts its stream again, so every condition meets the same policy)"""


def spatial_suite_path() -> Path:
    """The suite shipped for spatial experiments (``suites/spatial.yaml``)."""
    return Path(str(resources.files("forcerl_cli") / "suites" / "spatial.yaml"))


def load_spatial_suite(path: str | Path | None = None) -> Suite:
    """A suite file for a spatial experiment (default: the shipped one): its factors are
    the keys of a spatial ``perturbation`` section (``factor_names``)."""
    return load_suite(spatial_suite_path() if path is None else path, names=factor_names())


def evaluate_spatial_suite(cfg: SpatialConfig, act_for: ActFor, suite: Suite,
                           progress: Callable[[str, float | None], None] | None = None
                           ) -> list[ConditionResult]:
    """Every condition of ``suite`` (nominal, one factor at a time, the combinations, all
    at once) for the policy ``act_for`` gives, on the same starts (``evaluation.seed``);
    in "all at once" each start draws every factor from its own perturbation stream
    (``robustness.perturbation_streams``), the same for every policy."""
    check_suite(cfg, suite)
    n = cfg.evaluation.starts
    starts = evaluation_starts(cfg, n)
    results = []
    for condition in suite.conditions():
        ccfg = condition_config(cfg, suite, condition)
        if progress:
            progress(condition.name, condition.level)
        draws = None
        if ccfg.perturbation.randomised:
            draws = [spatial_draw(ccfg, rng) for rng in perturbation_streams(cfg, n)]
        r = evaluate_spatial_policy(ccfg, act_for(ccfg), starts=starts, draws=draws)
        counts = {o: c for o, c in r.outcome_counts().items() if c}
        results.append(ConditionResult(condition.name, condition.level, n, counts,
                                       condition.kind, condition.levels))
    return results
