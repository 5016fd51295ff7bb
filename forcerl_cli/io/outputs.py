"""``OutputOptions``: which output sinks a training or evaluation run feeds, in one frozen
object that travels from the command line to the sinks (MCAP traces, Rerun recordings)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from forcerl_cli.io.trace_sinks import EpisodeSelection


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
        EpisodeSelection.parse(self.trace_episodes)  # raises TraceError naming the value

    @property
    def wants_rerun(self) -> bool:
        return bool(self.rerun or self.rerun_save or self.rerun_spawn)

    @property
    def episodes(self) -> EpisodeSelection:
        return EpisodeSelection.parse(self.trace_episodes)


NO_OUTPUTS = OutputOptions(trace=False)
"""no trace, no Rerun (seed groups and studies without ``--trace-episodes``)"""
