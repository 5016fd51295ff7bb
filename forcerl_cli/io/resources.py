"""Memory estimates, checked before anything large is allocated.

``training_estimate`` adds up what a training process holds at its peak: the Q-table,
visit counts and guide table, the per-step log of the largest chunk of episodes
(``learning.train`` caps a chunk at 100,000 episodes), the episode rows pending between
two checkpoints (a million at most), the replay store of transitions
(``learning.replay_sweeps`` > 0: every transition of the run, copied once as it grows),
the trace buffers and a DQN's replay buffer (``sb3.buffer_size`` transitions, allocated
whole and written whole by every checkpoint).
``evaluation_estimate`` does the same for ``forcerl evaluate`` (one 1 ms record per traced
start held in memory, or one at a time when the starts stream to the trace file, whose
size ``check_trace_disk`` bounds by the free disk space).  ``check`` refuses an estimate
above the limit with one line giving the size, the biggest part and the key that controls
it.

The limit: ``FORCERL_MEMORY_LIMIT`` (bytes, with an optional K/M/G/T suffix, e.g. ``8G``,
or a fraction of the available memory such as ``0.9``), set by ``--memory-limit`` too;
default ``DEFAULT_FRACTION`` of ``MemAvailable`` in ``/proc/meminfo``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

from forcerl_cli.config.spatial import is_spatial
from forcerl_cli.errors import ForcerlError

ENV = "FORCERL_MEMORY_LIMIT"
DEFAULT_FRACTION = 0.5
MAX_CHUNK_EPISODES = 100_000  # learning.train's cap on one chunk
PENDING_ROWS = 1_000_000
N_LOG, N_TRANS, N_REC, N_EPISODE_COLUMNS = 13, 5, 16, 7
TRACE_BYTES_PER_STEP = 200  # the MCAP sink's columns of one step, encoded and buffered
RESULT_BYTES_PER_START = 1_000  # one StartResult and its summary row


class ResourceError(ForcerlError):
    """An experiment or request would need more memory than the limit allows."""


@dataclass(frozen=True)
class Estimate:
    """Bytes per part (name -> (bytes, the key that controls it))."""

    parts: dict[str, tuple[int, str]]

    @property
    def total(self) -> int:
        return sum(b for b, _ in self.parts.values())

    def biggest(self) -> tuple[str, int, str]:
        name = max(self.parts, key=lambda k: self.parts[k][0])
        return name, *self.parts[name]

    def describe(self) -> str:
        inner = ", ".join(f"{k} {human(b)}" for k, (b, _) in self.parts.items() if b)
        return f"{human(self.total)} ({inner})"


def human(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} PiB"


def available_memory() -> int:
    """``MemAvailable`` of ``/proc/meminfo`` in bytes (physical pages where unknown)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError):
        return 8 << 30


def parse_limit(text: str) -> int:
    """``'8G'``, ``'512M'``, ``'1000000'`` (bytes) or ``'0.8'`` (of the available memory)."""
    t = text.strip().upper().removesuffix("B").removesuffix("I")
    mult = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}
    try:
        if t and t[-1] in mult:
            value = float(t[:-1]) * mult[t[-1]]
        else:
            value = float(t)
            if 0 < value <= 1 and "." in t:
                value *= available_memory()
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or value <= 0:
        raise ResourceError(f"{ENV} / --memory-limit = {text!r}: must be a size such as 8G, "
                            "512M or a byte count, or a fraction of the available memory "
                            "such as 0.8")
    return int(value)


def limit() -> tuple[int, str]:
    """The limit in bytes and where it comes from."""
    text = os.environ.get(ENV, "").strip()
    if text:
        return parse_limit(text), f"{ENV}={text}"
    return int(DEFAULT_FRACTION * available_memory()), (
        f"{DEFAULT_FRACTION:.0%} of the available memory")


def training_estimate(cfg, n_episodes: int) -> Estimate:  # cfg: ExperimentConfig
    if is_spatial(cfg):
        return spatial_training_estimate(cfg, n_episodes)
    n_s, n_a = cfg.n_states, cfg.control.n_actions
    lr, steps = cfg.learning, cfg.episodes.steps
    bins_key = ("learning.velocity_bins" if lr.velocity_bins else
                "learning.tool_bin_width" if lr.state == "tool_position" else "learning.n_bins")
    chunk = min(max(n_episodes, 1), MAX_CHUNK_EPISODES)
    parts = {
        # Q (float64) and visits (int64), plus the guide; a checkpoint writes them once more
        "Q-table": (2 * n_s * n_a * 8 * 2 + n_s * 8 * 2, bins_key),
        "step log": (chunk * steps * N_LOG * 8 * 2, "episodes.steps"),
        # rows pending between two checkpoints (--checkpoint-seconds; a million at most)
        "episode rows": (min(n_episodes, PENDING_ROWS) * N_EPISODE_COLUMNS * 8 * 2,
                         "--checkpoint-seconds"),
        "trace buffers": (chunk * steps * TRACE_BYTES_PER_STEP, "episodes.steps"),
    }
    buffer = replay_buffer_bytes(cfg)
    if buffer:
        # held, and read once more when a resume loads it from sb3_checkpoint.npz
        parts["replay buffer"] = (2 * buffer, "sb3.buffer_size")
    if lr.replay_sweeps:
        parts["transition store"] = (2 * n_episodes * steps * N_TRANS * 8,
                                     "learning.replay_sweeps (0 = no store) or episodes.count")
    return Estimate(parts)


def spatial_training_estimate(cfg, n_episodes: int) -> Estimate:  # cfg: SpatialConfig
    """A spatial run: the table over 3-D tool bins (``rl.spatial_task``) and the pending
    episode rows (an SB3 agent's networks and buffers are not counted yet)."""
    parts = {"episode rows": (min(n_episodes, PENDING_ROWS) * N_EPISODE_COLUMNS * 8 * 2,
                              "--checkpoint-seconds")}
    if cfg.learning.algorithm == "q_learning":
        from forcerl_cli.rl.spatial_task import table_shape

        *bins, n_a = table_shape(cfg)
        n_s = math.prod(bins)
        parts["Q-table"] = (2 * n_s * n_a * 8 * 2 + n_s * 8 * 2, "learning.tool_bin_width")
    return Estimate(parts)


OBS_COLUMNS = 13  # the continuous observation's columns (envs.wallpush.observation_space)


def replay_buffer_bytes(cfg) -> int:  # cfg: ExperimentConfig
    """The bytes of an off-policy SB3 agent's replay buffer (a DQN's): SB3 allocates all of
    ``sb3.buffer_size`` transitions at once (observation and next observation, the action,
    reward, done and timeout), however few the run fills, and ``sb3_checkpoint.npz`` holds
    its filled rows (all of them once it is full); 0 for the table and the on-policy
    agents."""
    if cfg.learning.algorithm != "dqn":
        return 0
    size = int((cfg.sb3 or {}).get("buffer_size", 0) or 0)
    obs = 8 if cfg.learning.observation == "discrete" else 4 * OBS_COLUMNS
    return int(min(size * (2 * obs + 8 + 3 * 4), 2**62))


def evaluation_estimate(cfg, n_starts: int, duration: float, n_traced: int,
                        streamed: bool = False) -> Estimate:
    """``streamed``: each traced start goes to the trace file as soon as it is simulated
    (``trace_sinks.EvalTraceWriter``), so one start's record (its copy and its MCAP
    columns) is held at a time, however many starts are traced."""
    n_sub = duration / cfg.simulation.dt
    held = 2 * min(n_traced, 1) if streamed else n_traced
    return Estimate({
        "1 ms records": (int(min(n_sub * N_REC * 8 * (2 + held), 2**62)),
                         "--duration or --trace (fewer traced starts)"),
        "results": (int(min(n_starts * RESULT_BYTES_PER_START, 2**62)), "--starts"),
    })


def check(estimate: Estimate, what: str) -> None:
    """Refuse ``estimate`` above the limit: one line with the size and the key to change."""
    cap, source = limit()
    if estimate.total <= cap:
        return
    name, size, key = estimate.biggest()
    raise ResourceError(
        f"{what} needs about {human(estimate.total)} of memory, more than the limit "
        f"{human(cap)} ({source}); the {name} alone takes {human(size)}: lower {key}, or "
        f"raise the limit with --memory-limit or {ENV}")


EVAL_SAMPLE_BYTES = 100
"""bytes of one 1 ms sample in ``eval.mcap`` (zstd chunks; 120 MB for 1.2 million samples)"""


def free_disk(folder):  # folder: pathlib.Path -> (pathlib.Path, int | None)
    """``folder``, or its nearest existing parent, and the bytes free on its file system
    (None where the OS does not say)."""
    import shutil
    from pathlib import Path

    where = Path(folder).absolute()
    while not where.exists() and where != where.parent:
        where = where.parent
    try:
        return where, shutil.disk_usage(where).free
    except OSError:
        return where, None


def check_trace_disk(folder, n_samples: int) -> None:  # folder: pathlib.Path
    """Refuse a streamed evaluation trace of ``n_samples`` 1 ms samples that would not fit
    in the free space of ``folder``'s file system: memory no longer bounds it."""
    _check_disk(int(min(n_samples * EVAL_SAMPLE_BYTES, 2**62)), folder,
                "this evaluation's trace", "lower --starts or --duration, or trace fewer "
                "starts (--trace)")


def _check_disk(need: int, folder, what: str, advice: str, purpose: str = "") -> None:
    """Refuse ``need`` bytes that would not fit in the free space of ``folder``'s file
    system, in one line naming ``what`` needs them (``purpose``: for what) and ``advice``."""
    where, free = free_disk(folder)
    if free is not None and need > free:
        raise ResourceError(f"{what} needs about {human(need)} of disk{purpose}, more than "
                            f"the {human(free)} free in {where}: {advice}")


def checkpoint_bytes(cfg) -> int:  # cfg: ExperimentConfig
    """The bytes one run's checkpoint writes at most: the Q-table, its visit counts and
    guide (uncompressed), or a DQN's replay buffer."""
    n_s, n_a = cfg.n_states, cfg.control.n_actions
    return int(min(2 * n_s * n_a * 8 + n_s * 8 + replay_buffer_bytes(cfg), 2**62))


def check_runs(cfg, n_episodes: int, n_runs: int, folder, what: str) -> None:
    """``check`` of one run's training estimate, and the disk: ``n_runs`` checkpoints of
    ``cfg`` must fit in the free space of ``folder``'s file system (a sweep trial, a study
    cell, before it allocates anything)."""
    check(training_estimate(cfg, n_episodes), what)
    _check_disk(checkpoint_bytes(cfg) * max(n_runs, 1), folder, what,
                "lower the table's bins (learning.n_bins, learning.velocity_bins, "
                "learning.tool_bin_width) or sb3.buffer_size", " for its checkpoints")
