"""The fast reader of forcerl traces (``read_trace``): every chunk CRC checked, fixed-size
channels decoded in bulk by gathering bytes through the MCAP message indexes."""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from forcerl_cli.errors import TraceError
from forcerl_cli.io.trace_schemas import (
    MAGIC,
    MSG_HDR,
    NP_KINDS,
    PROFILE,
    SCHEMAS,
    TOPICS,
    TRACE_FORMAT,
    fixed_dtype,
    is_fixed,
    message_class,
    tags,
)


@dataclass
class Trace:
    """A forcerl trace read into numpy columns, per topic (plus ``log_time`` and
    ``sequence``)."""

    path: Path
    metadata: dict[str, dict[str, str]]
    topics: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)

    @property
    def kind(self) -> str:
        return self.metadata.get("forcerl.run", {}).get("kind", "")

    def count(self, topic: str) -> int:
        cols = self.topics.get(topic)
        return 0 if cols is None else len(cols["log_time"])

    def config(self) -> Any:
        """The experiment config the trace was written under."""
        from forcerl_cli import safe_yaml
        from forcerl_cli.config import ExperimentConfig

        try:
            text = self.metadata["forcerl.config"]["_yaml"]
        except KeyError:
            raise TraceError(f"{self.path}: the trace holds no experiment config") from None
        return ExperimentConfig.from_mapping(safe_yaml.loads(text, f"{self.path} (config)"),
                                             source=str(self.path))


def _corrupt(path: Path, why: object) -> TraceError:
    return TraceError(f"{path}: corrupt or truncated MCAP trace ({why}); it cannot be read")


def _not_mcap(path: Path, head: bytes) -> TraceError:
    """What a file that is not an MCAP trace is, and where the traces are."""
    where = ("forcerl replay reads the train*.mcap that forcerl train writes (--trace, on by "
             "default) and the eval.mcap of forcerl evaluate")
    run = path.parent
    if (run / "train.mcap").exists():
        where += f"; replay this run with: forcerl replay {run}"
    if head.startswith(b"PK") and path.suffix == ".npz":
        return TraceError(f"{path}: a checkpoint (the Q-table), not a trace; {where}")
    if head.startswith(b"PK") and path.suffix == ".zip":
        return TraceError(f"{path}: an SB3 model, not a trace (an SB3 run writes no "
                          "train.mcap; forcerl evaluate RUN writes its eval.mcap)")
    if head.startswith(b"RRF"):
        return TraceError(f"{path}: a Rerun recording, not a trace; open it with: rerun {path}")
    return TraceError(f"{path}: not an MCAP trace; {where}")


def read_trace(path: Path, topics: Iterable[str] | None = None) -> Trace:
    """Read a forcerl trace with every chunk CRC checked.

    Fixed-size channels are decoded in bulk through the message indexes; any message whose
    layout differs falls back to the protobuf decoder.  Raises ``TraceError`` on a missing,
    truncated, corrupt or foreign file.
    """
    path = Path(path)
    want = set(topics) if topics is not None else None
    try:
        f = open(path, "rb")  # noqa: SIM115
    except OSError as exc:
        raise TraceError(f"{path}: cannot open the trace ({exc.strerror})") from None
    with f:
        summary, metadata = _summary(f, path)
        channels = {cid: ch for cid, ch in summary.channels.items()
                    if ch.topic in TOPICS and (want is None or ch.topic in want)}
        parts = _read_channels(f, path, summary, channels)
    trace = Trace(path, metadata)
    for cid, ch in channels.items():
        got = parts[cid]
        trace.topics[ch.topic] = ({k: np.concatenate([g[k] for g in got]) for k in got[0]}
                                  if got else empty_columns(TOPICS[ch.topic]))
    return trace


def _summary(f: Any, path: Path) -> tuple[Any, dict[str, dict[str, str]]]:
    """The summary section and the metadata of a forcerl trace open as ``f``, checked."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    head = f.read(len(MAGIC))
    if head and not MAGIC.startswith(head):
        raise _not_mcap(path, head)
    f.seek(0)
    try:
        reader = make_reader(f, validate_crcs=True)
        header = reader.get_header()
        summary = reader.get_summary()
        if summary is None:
            raise _corrupt(path, "no summary section: the writer did not finish")
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    except TraceError:
        raise
    except (McapError, struct.error, EOFError, ValueError, OSError, KeyError,
            IndexError, zlib.error) as exc:
        raise _corrupt(path, exc) from None
    if header.profile != PROFILE or "forcerl.run" not in metadata:
        raise TraceError(f"{path}: not a forcerl trace (profile {header.profile!r}); "
                         "forcerl replays the train*.mcap and eval.mcap files it writes")
    fmt = metadata["forcerl.run"].get("trace_format")
    if fmt != TRACE_FORMAT:
        raise TraceError(f"{path}: trace format {fmt!r}; this forcerl reads format "
                         f"{TRACE_FORMAT}")
    return summary, metadata


def _read_channels(f: Any, path: Path, summary: Any, channels: dict[int, Any]
                   ) -> dict[int, list[dict[str, np.ndarray]]]:
    """Every chunk's messages of ``channels``, decoded in bulk, per channel id."""
    parts: dict[int, list[dict[str, np.ndarray]]] = {cid: [] for cid in channels}
    budget = _Budget(path)
    try:
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            ids = [cid for cid in ci.message_index_offsets if cid in channels]
            if not ids:
                continue
            data = _read_chunk(f, ci, budget)
            for cid in ids:
                offsets = _message_offsets(f, ci.message_index_offsets[cid])
                parts[cid].append(_decode(data, offsets, TOPICS[channels[cid].topic]))
    except TraceError:
        raise
    except (struct.error, EOFError, ValueError, OSError, zlib.error, IndexError) as exc:
        raise _corrupt(path, exc) from None
    return parts


MAX_CHUNK_BYTES = 64 << 20
"""the largest decompressed chunk read (``McapWriter`` writes chunks of about 1 MiB)"""


class _Budget:
    """The decompressed bytes of a trace, bounded before each chunk is allocated: a chunk
    at most ``MAX_CHUNK_BYTES``, and all of them (the decoded columns take about as much
    again) within the memory limit (``resources.limit``).  A 54 KB zstd bomb claiming
    gigabytes is refused from its header, not discovered after the allocation."""

    def __init__(self, path: Path) -> None:
        self.path, self.total = path, 0

    def take(self, usize: int) -> None:
        from forcerl_cli.io import resources

        if usize > MAX_CHUNK_BYTES:
            raise ValueError(f"a chunk claims {resources.human(usize)} decompressed, more "
                             f"than the {resources.human(MAX_CHUNK_BYTES)} forcerl writes")
        self.total += usize
        resources.check(resources.Estimate({
            "decompressed trace": (2 * self.total, "the trace (replay fewer sessions)")}),
            f"reading {self.path}")


def empty_columns(schema: str) -> dict[str, np.ndarray]:
    cols = {"log_time": np.zeros(0, np.int64), "sequence": np.zeros(0, np.int64)}
    for name, kind, _ in SCHEMAS[schema]:
        cols[name] = np.zeros(0, object if kind == "str" else NP_KINDS[kind])
    return cols


def _read_chunk(f: Any, ci: Any, budget: _Budget) -> np.ndarray:
    f.seek(ci.chunk_start_offset)
    raw = f.read(ci.chunk_length)
    if len(raw) != ci.chunk_length or raw[0] != 0x06:
        raise EOFError("chunk cut short")
    usize, crc = struct.unpack_from("<QI", raw, 9 + 16)
    clen = struct.unpack_from("<I", raw, 9 + 28)[0]
    comp = raw[9 + 32:9 + 32 + clen].decode()
    pos = 9 + 32 + clen
    rlen = struct.unpack_from("<Q", raw, pos)[0]
    body = raw[pos + 8:pos + 8 + rlen]
    budget.take(usize)
    try:  # never more than usize + 1 bytes out, whatever the frame says of itself
        if comp == "zstd":
            import zstandard

            with zstandard.ZstdDecompressor().stream_reader(body) as reader:
                pieces, got = [], 0
                while got <= usize:
                    piece = reader.read(usize + 1 - got)
                    if not piece:
                        break
                    pieces.append(piece)
                    got += len(piece)
                data = b"".join(pieces)
        elif comp == "lz4":
            import lz4.frame

            data = lz4.frame.LZ4FrameDecompressor().decompress(body, max_length=usize + 1)
        elif comp == "":
            data = body
        else:
            raise ValueError(f"unknown chunk compression {comp!r}")
    except ValueError:
        raise
    except Exception as exc:  # zstandard.ZstdError, lz4's RuntimeError
        raise ValueError(f"chunk does not decompress: {exc}") from None
    if len(data) > usize:
        raise ValueError(f"a chunk decompresses to more than the {usize} bytes its header "
                         "says (stopped there)")
    if len(data) != usize or (crc != 0 and zlib.crc32(data) != crc):
        raise ValueError("chunk CRC mismatch: the file was damaged")
    return np.frombuffer(data, np.uint8)


def _message_offsets(f: Any, offset: int) -> np.ndarray:
    f.seek(offset)
    head = f.read(15)
    if len(head) != 15 or head[0] != 0x07:
        raise EOFError("message index cut short")
    n = struct.unpack_from("<I", head, 11)[0]
    pairs = np.frombuffer(f.read(n), "<u8")
    if len(pairs) * 8 != n:
        raise EOFError("message index cut short")
    return pairs.reshape(-1, 2)[:, 1].astype(np.int64)


def _gather(data: np.ndarray, starts: np.ndarray, size: int) -> np.ndarray:
    return data[starts[:, None] + np.arange(size)]


def _decode(data: np.ndarray, offsets: np.ndarray, schema: str) -> dict[str, np.ndarray]:
    if len(offsets) and (offsets.max() + MSG_HDR > len(data) or offsets.min() < 0):
        raise ValueError("message index points outside its chunk")
    hdr = _gather(data, offsets, MSG_HDR)
    if len(offsets) and not np.all(hdr[:, 0] == 0x05):
        raise ValueError("message index does not point at messages")
    length = hdr[:, 1:9].copy().view("<u8").ravel().astype(np.int64)
    cols: dict[str, np.ndarray] = {
        "sequence": hdr[:, 11:15].copy().view("<u4").ravel().astype(np.int64),
        "log_time": hdr[:, 15:23].copy().view("<u8").ravel().astype(np.int64),
    }
    size = length - (MSG_HDR - 9)
    if is_fixed(schema):
        dt = fixed_dtype(schema)
        if len(offsets) and np.all(size == dt.itemsize):
            rows = _gather(data, offsets + MSG_HDR, dt.itemsize).copy().view(dt).ravel()
            if all(np.all(rows[k] == v) for k, v in tags(schema).items()):
                for name, kind, _ in SCHEMAS[schema]:
                    cols[name] = rows[name].astype(bool) if kind == "bool" else rows[name].copy()
                return cols
    from google.protobuf.message import DecodeError

    cls = message_class(schema)
    msgs = []
    raw = data.tobytes() if len(offsets) else b""
    for o, s in zip(offsets.tolist(), size.tolist(), strict=True):
        try:
            msgs.append(cls.FromString(raw[o + MSG_HDR:o + MSG_HDR + s]))
        except DecodeError as exc:  # a valid MCAP record holding no valid message
            raise ValueError(f"a {schema} message is not valid protobuf: {exc}") from None
    for name, kind, _ in SCHEMAS[schema]:
        vals = [getattr(m, name) for m in msgs]
        cols[name] = np.array(vals, dtype=object if kind == "str" else
                              bool if kind == "bool" else NP_KINDS[kind])
    return cols


def join_sessions(traces: list[Trace], warn: Callable[[str], None] | None = None) -> Trace:
    """The training traces of one run's sessions (``train.mcap``, ``train.2.mcap``, ...) as
    one trace, in session order: their steps and episodes already carry the run's global
    step and episode numbers, so the timelines continue across the resumes.

    Raises ``TraceError`` unless every trace is a training trace of the same run (same
    fingerprint and seed) and no two sessions overlap; ``warn`` is told of every gap (a
    session trained with ``--no-trace``).
    """
    if len(traces) == 1:
        return traces[0]
    ordered = _sessions_of_one_run(traces)
    _check_continuity(ordered, warn)
    parts: dict[str, dict[str, list[np.ndarray]]] = {}
    for t in ordered:
        for name, cols in t.topics.items():
            for k, v in cols.items():
                parts.setdefault(name, {}).setdefault(k, []).append(v)
    return Trace(ordered[0].path, ordered[0].metadata,
                 {name: {k: np.concatenate(v) for k, v in cols.items()}
                  for name, cols in parts.items()})


def _run_meta(t: Trace, key: str) -> str:
    return t.metadata.get("forcerl.run", {}).get(key, "")


def _sessions_of_one_run(traces: list[Trace]) -> list[Trace]:
    """``traces`` by first episode, checked to be training traces of one run."""
    def first_episode(t: Trace) -> int:
        if t.kind != "train":
            raise TraceError(f"{t.path}: a {t.kind or 'foreign'} trace among the training "
                             "traces; replay it on its own")
        try:
            return int(_run_meta(t, "first_episode"))
        except ValueError:
            raise TraceError(f"{t.path}: the trace does not say its first episode") from None

    ordered = sorted(traces, key=first_episode)
    head = ordered[0]
    for t, key in ((t, k) for t in ordered[1:] for k in ("fingerprint", "seed", "experiment")):
        if _run_meta(t, key) != _run_meta(head, key):
            raise TraceError(f"{t.path}: {key} {_run_meta(t, key)!r} differs from "
                             f"{head.path.name}'s {_run_meta(head, key)!r}: not one run")
    return ordered


def _check_continuity(ordered: list[Trace], warn: Callable[[str], None] | None) -> None:
    """No session's episodes overlap an earlier one's; ``warn`` of each gap."""
    last = 0
    for t in ordered:
        eps = t.topics.get("/train/episode")
        if eps is None or not len(eps["episode"]):
            continue
        first = int(eps["episode"][0])
        if first <= last:
            raise TraceError(f"{t.path}: its episodes start at {first}, but an earlier "
                             f"session reached episode {last}")
        if first > last + 1 and warn is not None:
            warn(f"episodes {last + 1}-{first - 1} have no trace (trained with --no-trace?); "
                 "the recording skips them")
        last = int(eps["episode"][-1])
