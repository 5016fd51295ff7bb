"""Tabular Q-learning of the contact task (``docs/model.md``, section "Q-learning").

``AgentState`` holds everything that training changes: the Q-table, visit counts, the
guide (greedy-action) table, the random-number generator, the episode counter and the
learning-curve filters.  ``train`` runs the compiled kernel in chunks and yields one
``TrainingChunk`` per chunk; it does no IO.  Between two chunks the state is consistent, so
a consumer may stop (Ctrl-C) and save a checkpoint there.

``reference_train`` is the readable, pure-Python version of the same loop, drawing the
same random numbers in the same order; tests compare the two.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from forcerl_cli.config import ExperimentConfig
from forcerl_cli.errors import SimulationError
from forcerl_cli.rl.task import sample_start, state_index
from forcerl_cli.sim import layouts as lay
from forcerl_cli.sim.perturbation import effective_config, measured_joints, sample
from forcerl_cli.sim.simulation import ArmState, reference_step


@dataclass
class AgentState:
    """What training changes; ``Q`` is stored flat as (n_states, n_actions)."""

    Q: np.ndarray
    visits: np.ndarray
    guide: np.ndarray
    rng: np.random.Generator
    episodes_done: int = 0
    filtered: float = 0.0
    filtered_heavy: float = 0.0
    substeps: int = 0
    transitions: np.ndarray = field(default_factory=lambda: lay.TRANSITIONS.zeros(0))
    """the replay store (``layouts.TRANSITIONS``), filled only with ``replay_sweeps`` > 0"""

    @classmethod
    def new(cls, cfg: ExperimentConfig, seed: int | None = None) -> AgentState:
        """Zero Q-table and a guide table of random actions (the listing's initialisation)."""
        rng = np.random.Generator(np.random.PCG64(cfg.seed if seed is None else seed))
        n_s, n_a = cfg.n_states, cfg.control.n_actions
        guide = rng.integers(0, n_a, size=n_s).astype(np.int64)
        return cls(Q=np.zeros((n_s, n_a)), visits=np.zeros((n_s, n_a), np.int64), guide=guide,
                   rng=rng)


@dataclass
class TrainingChunk:
    """Episodes ``first .. first + n - 1`` as columns (``layouts.EPISODES``), plus the step
    log (``layouts.STEP_LOG``)."""

    episodes: dict[str, np.ndarray]
    step_log: np.ndarray
    substeps: int
    seconds: float

    @property
    def n(self) -> int:
        return len(self.episodes["episode"])


# -- reference ---------------------------------------------------------------------------
def argmax_first(row: np.ndarray) -> int:
    """Index of the largest entry, the first on ties."""
    return int(np.argmax(row))


def exploit_action(cfg: ExperimentConfig, agent: AgentState, s: int) -> int:
    """Training's greedy action in state ``s``: the guide's; with
    ``learning.greedy_confidence`` c > 0 the rule of ``greedy_action`` with c = 0, so the
    term shapes only the guide table that is tested and saved (a state never updated: its
    guide action)."""
    if cfg.learning.greedy_confidence == 0.0 or not agent.visits[s].any():
        return int(agent.guide[s])
    return _best_action(cfg, agent, s, 0.0)


def greedy_action(cfg: ExperimentConfig, agent: AgentState, s: int) -> int:
    """The guide action of state ``s``: the first argmax of Q(s, a) - c / sqrt(max(1, n(s,
    a))) (c = ``learning.greedy_confidence``, n the updates of the pair) over the actions
    updated at least ``learning.greedy_min_visits`` times; of Q(s, .) over all actions when
    none is (or both keys are 0)."""
    return _best_action(cfg, agent, s, cfg.learning.greedy_confidence)


def _best_action(cfg: ExperimentConfig, agent: AgentState, s: int, c: float) -> int:
    m = cfg.learning.greedy_min_visits
    row = agent.Q[s]
    enough = agent.visits[s] >= m
    if (m <= 0 and c == 0.0) or not enough.any():
        return argmax_first(row)
    score = row - c / np.sqrt(np.maximum(1.0, agent.visits[s]))
    return argmax_first(np.where(enough, score, -np.inf))


def q_update(cfg: ExperimentConfig, agent: AgentState, s: int, a: int, r: float, s_next: int,
             success: bool) -> tuple[bool, bool]:
    """Eq. 4.3, Q(s,a) <- (1 - alpha) Q(s,a) + alpha (r + gamma max_a' Q(s',a')).

    The success transition follows ``learning.terminal``: skip (no update), terminal
    (target r), absorb (target r / (1 - gamma)) or continue (the plain update, no end).
    Returns (updated, episode done).
    """
    lr = cfg.learning
    done = success and lr.terminal != "continue"
    if done and lr.terminal == "skip":
        return False, True
    if done and lr.terminal == "terminal":
        target = r
    elif done and lr.terminal == "absorb":
        target = r / (1.0 - lr.gamma)
    else:
        target = r + lr.gamma * agent.Q[s_next].max()
    agent.visits[s, a] += 1
    alpha = step_size(cfg, int(agent.visits[s, a]))
    agent.Q[s, a] = (1.0 - alpha) * agent.Q[s, a] + alpha * target
    agent.guide[s] = greedy_action(cfg, agent, s)
    return True, done


def step_size(cfg: ExperimentConfig, n: int) -> float:
    """The learning rate alpha of the ``n``-th update of a pair (``learning.learning_rate``)."""
    lr = cfg.learning
    if lr.learning_rate == "count":
        return max(lr.alpha, 1.0 / n)
    if lr.learning_rate == "mean":
        return 1.0 / n
    return lr.alpha


@dataclass(frozen=True)
class Previous:
    """The episode's last updated step: its pair, reward and Q(s, a) before the update."""

    s: int
    a: int
    r: float
    q_before: float


def credit_previous(cfg: ExperimentConfig, agent: AgentState, prev: Previous) -> None:
    """``learning.success_credit: hold_start``: a success step that began with the tool
    already holding is not learned; the episode's previous update, the step in which the
    hold began, is redone as the success transition (target ``terminal_target`` of its
    reward plus ``success_bonus``), and so is its stored transition when it is the last."""
    r = prev.r + cfg.learning.success_bonus
    alpha = step_size(cfg, int(agent.visits[prev.s, prev.a]))
    agent.Q[prev.s, prev.a] = (1.0 - alpha) * prev.q_before + alpha * terminal_target(cfg, r)
    agent.guide[prev.s] = greedy_action(cfg, agent, prev.s)
    if cfg.learning.replay_sweeps:
        agent.transitions[-1, lay.T_R], agent.transitions[-1, lay.T_DONE] = r, 1.0


def terminal_target(cfg: ExperimentConfig, r: Any) -> Any:
    """Target of a success transition that ends the episode (``terminal`` or ``absorb``)."""
    return r / (1.0 - cfg.learning.gamma) if cfg.learning.terminal == "absorb" else r


def replay_sweeps(cfg: ExperimentConfig, agent: AgentState) -> None:
    """Dyna-Q with the stored samples as the model (``learning.replay_sweeps`` sweeps).

    Each sweep: V(x) = max_a Q(x, a) for all states, then every visited
    Q(s, a) = mean over its transitions of r + gamma V(s') (the terminal target when the
    transition ended the episode).  Afterwards the guide of every visited state is its
    greedy action (``greedy_action``).  Unvisited pairs keep their value.
    """
    if len(agent.transitions) == 0:
        return
    t = lay.TRANSITIONS.rows(agent.transitions)
    s, a = t["s"].astype(np.int64), t["a"].astype(np.int64)
    s2, r = t["s2"].astype(np.int64), t["r"]
    done = t["done"] != 0
    n_a = agent.Q.shape[1]
    pair = s * n_a + a
    uniq, inverse, counts = np.unique(pair, return_inverse=True, return_counts=True)
    for _ in range(cfg.learning.replay_sweeps):
        V = agent.Q.max(axis=1)
        target = np.where(done, terminal_target(cfg, r), r + cfg.learning.gamma * V[s2])
        sums = np.zeros(len(uniq))
        for i, t in zip(inverse, target, strict=True):  # in order, like the kernel
            sums[i] += t
        agent.Q.reshape(-1)[uniq] = sums / counts
    for x in np.unique(s):
        agent.guide[x] = greedy_action(cfg, agent, int(x))


def epsilon_greedy(cfg: ExperimentConfig, agent: AgentState, s: int, epsilon: float) -> int:
    """Greedy action (``exploit_action``) when u > epsilon, else uniform; two draws at most."""
    n_actions = cfg.control.n_actions
    if agent.rng.random() > epsilon:
        return exploit_action(cfg, agent, s)
    return min(n_actions - 1, int(agent.rng.random() * n_actions))


def reference_train(cfg: ExperimentConfig, agent: AgentState, n_episodes: int) -> TrainingChunk:
    """Pure-Python training loop; mirrors ``kernels.train_episodes`` draw for draw."""
    rows = []
    t0 = time.perf_counter()
    for i in range(n_episodes):
        ep = agent.episodes_done + i
        eps = cfg.learning.epsilon_at(ep)
        # domain randomisation: one draw of the ranged factors per episode, before the start
        ecfg = effective_config(cfg, sample(cfg, agent.rng) if cfg.perturbation.randomised
                                else None)
        state = ArmState(sample_start(ecfg, agent.rng), np.zeros(2))
        s = state_index(ecfg, *measured_joints(ecfg, state.q, state.dq, agent.rng))
        rewards, succeeded = [], False
        prev: Previous | None = None
        for _ in range(cfg.episodes.steps):
            carried = cfg.learning.success_credit == "hold_start" and state.hold > 0
            a = epsilon_greedy(cfg, agent, s, eps)
            r, success = reference_step(ecfg, state, a)
            _check_state(cfg, state.dq, ep)
            s_next = state_index(ecfg, *measured_joints(ecfg, state.q, state.dq, agent.rng))
            r_learn = r + cfg.learning.success_bonus if success else r
            if success and carried and prev is not None:
                credit_previous(cfg, agent, prev)
                updated, done = False, True
            else:
                q_before = float(agent.Q[s, a])
                updated, done = q_update(cfg, agent, s, a, r_learn, s_next, success)
                if updated:
                    prev = Previous(s, a, r, q_before)
            if cfg.learning.replay_sweeps and updated:
                row = lay.TRANSITIONS.zeros(1)
                row[0, [lay.T_S, lay.T_A, lay.T_R, lay.T_S2, lay.T_DONE]] = (
                    s, a, r_learn, s_next, float(done))
                agent.transitions = np.concatenate([agent.transitions, row])
            rewards.append(r)
            succeeded |= success
            s = s_next
            if done:
                break
        row_out = lay.EPISODE_OUT.zeros(1)[0]
        row_out[lay.EO_MEAN_REWARD], row_out[lay.EO_STEPS] = float(np.mean(rewards)), len(rewards)
        row_out[lay.EO_SUCCESS], row_out[lay.EO_EPSILON] = float(succeeded), eps
        rows.append(row_out)
        if cfg.learning.replay_sweeps:
            replay_sweeps(cfg, agent)
        agent.substeps += len(rewards) * cfg.simulation.substeps_per_step
    ep_out = np.array(rows).reshape(-1, lay.N_EP_OUT)
    return _finish_chunk(cfg, agent, ep_out, lay.STEP_LOG.zeros(0), 0, time.perf_counter() - t0)


def _check_state(cfg: ExperimentConfig, dq: np.ndarray, episode: int) -> None:
    if not np.all(np.abs(dq) <= cfg.simulation.max_joint_speed):
        raise SimulationError(_blow_up_message(cfg, episode))


def _blow_up_message(cfg: ExperimentConfig, episode: int) -> str:
    s, w = cfg.simulation, cfg.wall
    return (
        f"the simulation blew up in episode {episode + 1} (a joint speed became NaN or exceeded "
        f"simulation.max_joint_speed = {s.max_joint_speed:g} rad/s): the wall is too stiff for "
        f"the time step (wall.stiffness = {w.stiffness:g} N/m, simulation.dt = {s.dt:g} s). "
        f"Lower wall.stiffness (e.g. 1e4) or simulation.dt (e.g. {s.dt / 10:g}); nothing of "
        "the failed episodes was kept"
    )


def _finish_chunk(cfg: ExperimentConfig, agent: AgentState, ep_out: np.ndarray,
                  step_log: np.ndarray, substeps: int, seconds: float) -> TrainingChunk:
    """Apply the learning-curve filters and advance the episode counter."""
    n = len(ep_out)
    lam, lam_h = cfg.episodes.filter_lambda, cfg.episodes.filter_lambda_heavy
    filtered, heavy = np.empty(n), np.empty(n)
    f, fh = agent.filtered, agent.filtered_heavy
    for i, r in enumerate(lay.EPISODE_OUT.rows(ep_out)["mean_reward"]):
        f = r * lam + f * (1 - lam)
        fh = r * lam_h + fh * (1 - lam_h)
        filtered[i], heavy[i] = f, fh
    agent.filtered, agent.filtered_heavy = f, fh
    out = lay.EPISODE_OUT.columns(ep_out)
    episodes = {
        "episode": np.arange(agent.episodes_done, agent.episodes_done + n) + 1,
        "mean_reward": out["mean_reward"],
        "filtered": filtered,
        "filtered_heavy": heavy,
        "epsilon": out["epsilon"],
        "steps": out["steps"],
        "success": out["success"].astype(np.int64),
    }
    agent.episodes_done += n
    return TrainingChunk(episodes=episodes, step_log=step_log, substeps=substeps, seconds=seconds)


# -- compiled ----------------------------------------------------------------------------
def train(cfg: ExperimentConfig, agent: AgentState, n_episodes: int,
          chunk_seconds: float = 0.2, call_substeps: int | None = None
          ) -> Iterator[TrainingChunk]:
    """Train ``n_episodes`` more episodes with the compiled kernel, yielding chunks.

    The state is consistent after every yield.  Raises ``SimulationError`` if the
    integrator blows up; the Q-table is then unusable and must not be saved.  An episode
    of more than ``call_substeps`` (default ``compiled.CALL_SUBSTEPS``) substeps is trained
    in calls of at most that many (``_train_long``), with a chunk of no episodes after each,
    so a signal stops it.
    """
    from forcerl_cli.sim import kernels
    from forcerl_cli.sim.compiled import CALL_SUBSTEPS

    call_substeps = CALL_SUBSTEPS if call_substeps is None else call_substeps
    long = cfg.episodes.steps * cfg.simulation.substeps_per_step > call_substeps
    if long and getattr(cfg.simulation, "engine", "native") == "native":
        yield from _train_long(cfg, agent, n_episodes, call_substeps)
        return
    p = kernels.pack(cfg)
    steps = cfg.episodes.steps
    chunk = 4
    left = n_episodes
    episodes = _episodes_kernel(cfg, None, p)
    # load (or compile) the kernel before the clock starts: train_seconds is the loop alone
    episodes(p, agent.Q, agent.visits, agent.guide, agent.rng, 0, 0,
                           lay.EPISODE_OUT.zeros(0), lay.STEP_LOG.zeros(0), agent.transitions, 0,
                           kernels.integrator_arg(p))
    replay = cfg.learning.replay_sweeps > 0
    if replay:  # over no transitions: changes nothing
        kernels.replay_sweeps(p, agent.Q, agent.visits, agent.guide, agent.transitions, 0,
                              np.zeros(len(agent.Q)), np.zeros_like(agent.Q),
                              np.zeros_like(agent.Q))
    while left > 0:
        n = min(chunk, left)
        ep_out = lay.EPISODE_OUT.zeros(n)
        log = lay.STEP_LOG.zeros(n * steps)
        n_trans = len(agent.transitions)
        trans = agent.transitions
        if replay:  # room for every transition of the chunk
            trans = np.concatenate([trans, lay.TRANSITIONS.zeros(n * steps)])
        t0 = time.perf_counter()
        status, done, substeps, n_trans = _run_kernel(cfg, p, agent, n, ep_out, log, trans,
                                                      n_trans, episodes)
        seconds = time.perf_counter() - t0
        agent.transitions = trans[:n_trans]
        if status != lay.OK:
            raise SimulationError(_blow_up_message(cfg, agent.episodes_done + done))
        agent.substeps += substeps
        used = lay.EPISODE_OUT.rows(ep_out)["steps"].astype(np.int64)
        mask = (np.arange(steps)[None, :] < used[:, None]).ravel()
        yield _finish_chunk(cfg, agent, ep_out, log[mask], substeps, seconds)
        left -= n
        # aim each chunk at ``chunk_seconds`` so progress and Ctrl-C stay responsive
        rate = n / max(seconds, 1e-6)
        chunk = int(min(max(1, rate * chunk_seconds), 10 * chunk + 1, 100_000))


def _run_kernel(cfg: ExperimentConfig, p: np.ndarray, agent: AgentState, n: int,
                ep_out: np.ndarray, log: np.ndarray, trans: np.ndarray,
                n_trans: int, episodes: Any = None) -> tuple[int, int, int, int]:
    """``n`` episodes of ``kernels.train_episodes``; one call per episode with ranged
    perturbation factors (with the parameters of that episode's draw, from ``agent.rng``)
    or with replay sweeps (``kernels.replay_sweeps`` after each episode).  ``episodes``:
    ``_episodes_kernel``'s choice for the unperturbed config."""
    from forcerl_cli.sim import kernels

    episodes = _episodes_kernel(cfg, None, p) if episodes is None else episodes

    replay = cfg.learning.replay_sweeps > 0
    if not (cfg.perturbation.randomised or replay):
        return episodes(p, agent.Q, agent.visits, agent.guide, agent.rng,
                                      agent.episodes_done, n, ep_out, log, trans, n_trans,
                                      kernels.integrator_arg(p))
    if replay:  # the sweeps' scratch: V(x), and the sum and count of each (s, a)'s targets
        V, acc, cnt = np.zeros(len(agent.Q)), np.zeros_like(agent.Q), np.zeros_like(agent.Q)
    steps, total = cfg.episodes.steps, 0
    for i in range(n):
        draw = sample(cfg, agent.rng) if cfg.perturbation.randomised else None
        pe = p if draw is None else kernels.pack(cfg, draw)
        run = episodes if draw is None else _episodes_kernel(cfg, draw, pe)
        status, _, sub, n_trans = run(
            pe, agent.Q, agent.visits, agent.guide, agent.rng, agent.episodes_done + i, 1,
            ep_out[i:i + 1], log[i * steps:(i + 1) * steps], trans, n_trans,
            kernels.integrator_arg(pe))
        total += sub
        if status != kernels.OK:
            return status, i, total, n_trans
        if replay:
            kernels.replay_sweeps(pe, agent.Q, agent.visits, agent.guide, trans, n_trans, V,
                                  acc, cnt)
    return kernels.OK, n, total, n_trans


def _episodes_kernel(cfg: ExperimentConfig, draw: Any, p: np.ndarray) -> Any:
    """``kernels.train_episodes``, or its MuJoCo twin for ``simulation.engine: mujoco``
    (``sim.mujoco_engine``, built for ``draw`` and its packed ``p``)."""
    if cfg.simulation.engine == "mujoco":
        from forcerl_cli.sim.mujoco_engine import MujocoArm

        return MujocoArm(cfg, draw, params=p).train_episodes
    from forcerl_cli.sim import kernels

    return kernels.train_episodes


def _train_long(cfg: ExperimentConfig, agent: AgentState, n_episodes: int,
                call_substeps: int) -> Iterator[TrainingChunk]:
    """``n_episodes`` episodes, each in calls of ``kernels.train_steps`` of at most
    ``call_substeps`` substeps: the same draws and results as ``train_episodes``.  An
    episode works on copies of the table and the generator, taken over by ``agent`` when
    it ends: after a chunk of no episodes (between two calls) ``agent`` still holds the
    state before the episode, the checkpoint a stopped run saves."""
    import copy

    from forcerl_cli.sim import kernels

    p0 = kernels.pack(cfg)
    steps, replay = cfg.episodes.steps, cfg.learning.replay_sweeps > 0
    per_call = max(1, call_substeps // cfg.simulation.substeps_per_step)
    nothing = (lay.EPISODE_OUT.zeros(0), lay.STEP_LOG.zeros(0))
    for _ in range(n_episodes):
        Q, visits, guide = agent.Q.copy(), agent.visits.copy(), agent.guide.copy()
        rng = copy.deepcopy(agent.rng)
        draw = sample(cfg, rng) if cfg.perturbation.randomised else None
        p = p0 if draw is None else kernels.pack(cfg, draw)
        n_trans = len(agent.transitions)
        trans = np.concatenate([agent.transitions, lay.TRANSITIONS.zeros(steps)]) if replay \
            else agent.transitions
        st, carry = lay.STATE.zeros(1)[0], lay.EPISODE_CARRY.zeros(1)[0]
        ep_out, logs, t, substeps = lay.EPISODE_OUT.zeros(1), [], 0, 0
        while True:
            log = lay.STEP_LOG.zeros(min(per_call, steps - t))
            t0 = time.perf_counter()
            status, k, sub, n_trans, ended = kernels.train_steps(
                p, Q, visits, guide, rng, agent.episodes_done, t, per_call, st, carry,
                ep_out[0], log, trans, n_trans, kernels.integrator_arg(p))
            if status == lay.OK and ended and replay:
                kernels.replay_sweeps(p, Q, visits, guide, trans, n_trans, np.zeros(len(Q)),
                                      np.zeros_like(Q), np.zeros_like(Q))
            seconds = time.perf_counter() - t0
            if status != lay.OK:
                raise SimulationError(_blow_up_message(cfg, agent.episodes_done))
            logs.append(log[:k])
            t, substeps = t + k, substeps + sub
            if ended:
                break
            yield _finish_chunk(cfg, agent, *nothing, 0, seconds)  # agent: before the episode
        for mine, done in ((agent.Q, Q), (agent.visits, visits), (agent.guide, guide)):
            mine[...] = done
        agent.rng.bit_generator.state = rng.bit_generator.state
        agent.transitions = trans[:n_trans]
        agent.substeps += substeps
        yield _finish_chunk(cfg, agent, ep_out, np.concatenate(logs), substeps, seconds)


def table_view(cfg: ExperimentConfig, flat: np.ndarray) -> np.ndarray:
    """A flat (n_states, ...) array reshaped to the table's bins (n_bins, n_bins[, nv, nv])."""
    return flat.reshape(cfg.table_shape[:-1] + flat.shape[1:])
