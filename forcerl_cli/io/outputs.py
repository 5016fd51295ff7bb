"""``OutputOptions``: which output sinks a training or evaluation run feeds, in one frozen
object that travels from the command line to the sinks (MCAP traces, Rerun recordings)."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from forcerl_cli.errors import TraceError


# -- which training episodes get a full 1 ms trace ------------------------------------------
@dataclass(frozen=True)
class EpisodeSelection:
    """Parsed ``trace_episodes``: numbers (from 1), ranges ``a-b``, ``last``, ``every:K``,
    ``all`` or ``none``, comma-separated; ``last`` is the session's last episode."""

    numbers: frozenset[int] = frozenset()
    ranges: tuple[tuple[int, int], ...] = ()
    every: int = 0
    last: bool = False
    all: bool = False

    @classmethod
    def parse(cls, spec: str | None) -> EpisodeSelection:
        numbers: set[int] = set()
        ranges: list[tuple[int, int]] = []
        every, last, all_ = 0, False, False
        for item in (spec or "none").replace(" ", "").lower().split(","):
            if item in ("", "none"):
                continue
            if item == "last":
                last = True
            elif item == "all":
                all_ = True
            elif m := re.fullmatch(r"every:?(\d+)", item):
                every = int(m.group(1))
            elif m := re.fullmatch(r"(\d+)-(\d+)", item):
                ranges.append((int(m.group(1)), int(m.group(2))))
            elif item.isdigit():
                numbers.add(int(item))
            else:
                raise TraceError(
                    f"trace_episodes {spec!r}: cannot read {item!r}; expected episode "
                    "numbers from 1, ranges such as 10-20, 'last', 'every:K', 'all' or 'none' "
                    "(e.g. 1,500,last)")
        if every < 0 or 0 in numbers or any(a < 1 or b < a for a, b in ranges) or (
                spec and "every" in spec and every == 0):
            raise TraceError(f"trace_episodes {spec!r}: episodes count from 1 and every:K "
                             "needs K >= 1")
        return cls(frozenset(numbers), tuple(ranges), every, last, all_)

    def unreached(self, first: int, n: int) -> list[str]:
        """The items that select none of the episodes ``first + 1 .. first + n`` (a session
        that starts after ``first`` episodes and trains ``n``), as written."""
        lo, hi = first + 1, first + n
        out = [str(k) for k in sorted(self.numbers) if not lo <= k <= hi]
        out += [f"{a}-{b}" for a, b in self.ranges if b < lo or a > hi]
        if self.every > 0 and hi // self.every < lo / self.every:  # no multiple of K in it
            out.append(f"every:{self.every}")
        return out

    def wants(self, episode: int) -> bool:
        return (self.all or episode in self.numbers
                or (self.every > 0 and episode % self.every == 0)
                or any(a <= episode <= b for a, b in self.ranges))


@dataclass(frozen=True, slots=True, kw_only=True)
class OutputOptions:
    """The output sinks of a run; the defaults write the MCAP trace and nothing else."""

    trace: bool = True
    """write ``train.mcap`` (one message per learning step and per episode)"""
    trace_episodes: str = "none"
    """training episodes whose full 1 ms simulation goes into the trace
    (``EpisodeSelection`` syntax: numbers from 1, ranges a-b, last, every:K, all, none)"""
    eval_trace: tuple[int, ...] | str = ()
    """evaluation starts whose 1 ms simulation goes into ``eval.mcap``, or ``"all"``"""
    rerun: bool = False
    """stream to a running Rerun viewer (or record to an .rrd in the run folder)"""
    rerun_save: Path | None = None
    """record the Rerun views to this .rrd file"""
    rerun_spawn: bool = False
    """start a Rerun viewer and stream to it"""

    def __post_init__(self) -> None:
        self.episodes  # noqa: B018 (parsing raises TraceError naming the value)

    @property
    def wants_rerun(self) -> bool:
        return bool(self.rerun or self.rerun_save or self.rerun_spawn)

    @property
    def episodes(self) -> EpisodeSelection:
        return EpisodeSelection.parse(self.trace_episodes)


NO_OUTPUTS = OutputOptions(trace=False)
"""no trace, no Rerun (seed groups and studies without ``--trace-episodes``)"""
