"""MCAP traces of training and evaluation: writing, fast reading, and the training sink.

Encoding (the rerun-mcap notes, section 8): **protobuf with a descriptor built at run time**
(proto2, package ``forcerl``, no ``protoc``), zstd chunks, ``index_types = CHUNK | MESSAGE |
METADATA`` (the set that passes ``pymcap-cli doctor``).  One message per sample, so Foxglove's
Plot panel plots any field against time and Rerun's MCAP importer decodes every channel
(reflection).  Every field of the sample schemas is fixed-size and always written, so the
messages of one channel have one byte layout: the writer encodes a whole chunk of rows with
numpy, and ``read_trace`` decodes millions of messages by gathering bytes through the MCAP
message indexes instead of parsing message by message.

=================  =====================  ===============================================
topic              schema                 one message per
=================  =====================  ===============================================
/train/step        forcerl.TrainStep      executed learning step
/train/episode     forcerl.TrainEpisode   training episode (the ``episodes.csv`` row)
/train/sim         forcerl.ArmSample      1 ms substep of a traced training episode
/eval/sim          forcerl.ArmSample      1 ms substep of a traced evaluation run
/eval/event        forcerl.Event          first contact, recess entered, success, hand-over
/eval/run          forcerl.EvalRun        evaluation run (one start)
=================  =====================  ===============================================

Clock: ``log_time = publish_time`` is simulated time in ns.  In a training trace it is the
run's cumulative training time (global learning step x step duration, continued across
resumes), so ``/train/step`` message *n* (``sequence`` = global step) sits at the end of its
step and ``/train/sim`` samples inside it.  In an evaluation trace it is the time since the
start of the trace, the traced runs laid one after another (run *r* starts where run *r - 1*
ended; the field ``t`` is the time within the run).  Episodes are numbered from 1 (as in
``episodes.csv``), steps within an episode from 0.

Metadata records: ``forcerl.run`` (trace format, kind, forcerl version, fingerprint, first
episode of the session, session number), ``forcerl.config`` (the resolved experiment, one
dotted key per value, plus ``_yaml``) and, at the end, ``forcerl.session`` (status, episodes
and messages written).

Resume writes a **second file**: ``train.mcap`` for the first session, then ``train.2.mcap``,
``train.3.mcap``...; earlier files are never touched.  A file is written to a hidden
temporary name and renamed when it is closed, so a killed run leaves no half-written trace
(a stale temporary file is deleted by the next session in that folder).
"""

from __future__ import annotations

import contextlib
import os
import re
import struct
import zlib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from forcerl_cli.errors import ForcerlError

TRACE_FORMAT = "1"
PROFILE = "forcerl"
TRAIN_FILE, EVAL_FILE = "train.mcap", "eval.mcap"


class TraceError(ForcerlError):
    """A trace file is missing, corrupt, truncated or not a forcerl trace, or a trace option
    is invalid."""


# -- schemas -------------------------------------------------------------------------------
# (field, kind, doc); kinds: f64 = double, u32 = fixed32, bool, str (variable-size schemas only)
SCHEMAS: dict[str, list[tuple[str, str, str]]] = {
    "TrainStep": [
        ("episode", "u32", "training episode, from 1"),
        ("step", "u32", "learning step within the episode, from 0"),
        ("state", "u32", "discrete state index"),
        ("q1_bin", "u32", "first position bin: q1, or tool x with state tool_position"),
        ("q2_bin", "u32", "second position bin: q2, or tool y with state tool_position"),
        ("action", "u32", "action index"),
        ("force_angle", "f64", "direction of the commanded force [rad]"),
        ("reward", "f64", "reward of the step: largest tool x over its substeps [m]"),
        ("epsilon", "f64", "exploration rate of the episode"),
        ("q_value", "f64", "Q(state, action) after the update"),
        ("success", "bool", "the step ended in success"),
        ("x", "f64", "tool x at the step's end [m]"),
        ("y", "f64", "tool y at the step's end [m]"),
        ("q1", "f64", "joint 1 angle at the step's start [rad]"),
        ("q2", "f64", "joint 2 angle at the step's start [rad]"),
    ],
    "TrainEpisode": [
        ("episode", "u32", "training episode, from 1"),
        ("mean_reward", "f64", "mean reward over the executed steps [m]"),
        ("filtered", "f64", "exponentially filtered mean reward (filter_lambda)"),
        ("filtered_heavy", "f64", "heavier filtered mean reward (filter_lambda_heavy)"),
        ("epsilon", "f64", "exploration rate"),
        ("steps", "u32", "learning steps executed"),
        ("success", "bool", "the episode ended in success"),
    ],
    "ArmSample": [
        ("run", "u32", "training episode (from 1) or evaluation run number (see /eval/run)"),
        ("t", "f64", "time since the start of the episode or run [s]"),
        ("q1", "f64", "joint 1 angle [rad]"),
        ("q2", "f64", "joint 2 angle [rad]"),
        ("dq1", "f64", "joint 1 speed [rad/s]"),
        ("dq2", "f64", "joint 2 speed [rad/s]"),
        ("x", "f64", "tool x [m]"),
        ("y", "f64", "tool y [m]"),
        ("vx", "f64", "tool speed x [m/s]"),
        ("vy", "f64", "tool speed y [m/s]"),
        ("fx", "f64", "contact force the tool applies to the wall, x (wall normal, >= 0) [N]"),
        ("fy", "f64", "contact force the tool applies to the wall, y (side walls) [N]"),
        ("fcx", "f64", "commanded force x [N]"),
        ("fcy", "f64", "commanded force y [N]"),
        ("action", "u32", "action index in force"),
        ("in_recess", "bool", "the tool is inside the recess"),
        ("hold", "u32", "success counter: substeps pressed on the recess floor"),
    ],
    "Event": [
        ("run", "u32", "evaluation run number (see /eval/run)"),
        ("t", "f64", "time since the start of the run [s]"),
        ("kind", "str", "first_contact, recess_entered, success or hand_over"),
        ("value", "f64", "contact force at the event [N]"),
    ],
    "EvalRun": [
        ("run", "u32", "evaluation run number in this file, from 0"),
        ("start", "u32", "start index of the evaluation, from 0"),
        ("policy", "str", "policy evaluated"),
        ("traced", "bool", "the 1 ms samples of this run are on /eval/sim"),
        ("success", "bool", "the run succeeded"),
        ("category", "str", "outcome category"),
        ("first_contact", "f64", "time of first contact [s], -1 = never"),
        ("recess_entered", "f64", "time of entering the recess [s], -1 = never"),
        ("success_time", "f64", "time of success [s], -1 = never"),
        ("peak_force", "f64", "peak contact force [N]"),
        ("final_force", "f64", "final contact force [N]"),
        ("q1_start", "f64", "start angle q1 [rad]"),
        ("q2_start", "f64", "start angle q2 [rad]"),
    ],
}
TOPICS = {"/train/step": "TrainStep", "/train/episode": "TrainEpisode",
          "/train/sim": "ArmSample", "/eval/sim": "ArmSample", "/eval/event": "Event",
          "/eval/run": "EvalRun"}
_WIRE = {"f64": 1, "u32": 5, "bool": 0, "str": 2}
_NP = {"f64": "<f8", "u32": "<u4", "bool": "u1"}


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def is_fixed(schema: str) -> bool:
    return all(kind != "str" for _, kind, _ in SCHEMAS[schema])


def fixed_dtype(schema: str) -> np.dtype:
    """Byte layout of one message of a fixed-size schema: (tag, value) per field."""
    parts = []
    for i, (name, kind, _) in enumerate(SCHEMAS[schema], start=1):
        tag = _varint((i << 3) | _WIRE[kind])
        parts += [(f"_tag{i}", f"S{len(tag)}"), (name, _NP[kind])]
    return np.dtype(parts)


def _tags(schema: str) -> dict[str, bytes]:
    return {f"_tag{i}": _varint((i << 3) | _WIRE[kind])
            for i, (_, kind, _) in enumerate(SCHEMAS[schema], start=1)}


def descriptor_set() -> bytes:
    """The ``FileDescriptorSet`` of all forcerl schemas (the MCAP schema data)."""
    from google.protobuf import descriptor_pb2

    fd = descriptor_pb2.FileDescriptorProto(name="forcerl.proto", package="forcerl",
                                            syntax="proto2")
    FDP = descriptor_pb2.FieldDescriptorProto
    kinds = {"f64": FDP.TYPE_DOUBLE, "u32": FDP.TYPE_FIXED32, "bool": FDP.TYPE_BOOL,
             "str": FDP.TYPE_STRING}
    for name, fields_ in SCHEMAS.items():
        msg = fd.message_type.add(name=name)
        for i, (fname, kind, _) in enumerate(fields_, start=1):
            msg.field.add(name=fname, number=i, type=kinds[kind], label=FDP.LABEL_OPTIONAL)
    return descriptor_pb2.FileDescriptorSet(file=[fd]).SerializeToString()


_CLASSES: dict[str, Any] = {}


def message_class(schema: str) -> Any:
    """The protobuf message class of ``schema`` (built once from ``descriptor_set``)."""
    if not _CLASSES:
        from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

        pool = descriptor_pool.DescriptorPool()
        fds = descriptor_pb2.FileDescriptorSet.FromString(descriptor_set())
        for fd in fds.file:
            pool.Add(fd)
        for name in SCHEMAS:
            _CLASSES[name] = message_factory.GetMessageClass(
                pool.FindMessageTypeByName(f"forcerl.{name}"))
    return _CLASSES[schema]


def encode_array(schema: str, columns: Mapping[str, Any], n: int) -> np.ndarray:
    """Encode ``n`` rows of a fixed-size schema at once: (n, message size) uint8."""
    dt = fixed_dtype(schema)
    arr = np.empty(n, dt)
    for k, v in _tags(schema).items():
        arr[k] = v
    for name, _kind, _ in SCHEMAS[schema]:
        arr[name] = columns[name]
    return arr.view(np.uint8).reshape(n, dt.itemsize)


def encode_message(schema: str, values: Mapping[str, Any]) -> bytes:
    """Encode one message of any schema (the slow, general path)."""
    cls = message_class(schema)
    msg = cls()
    for name, kind, _ in SCHEMAS[schema]:
        v = values[name]
        setattr(msg, name, str(v) if kind == "str" else bool(v) if kind == "bool"
                else int(v) if kind == "u32" else float(v))
    return msg.SerializeToString()


def flatten(mapping: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """Nested mapping -> {dotted.key: str(value)} (MCAP metadata values must be str)."""
    out: dict[str, str] = {}
    for k, v in mapping.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        else:
            out[key] = repr(v) if isinstance(v, float) else str(v)
    return out


# -- writing ---------------------------------------------------------------------------------
_MSG_HDR = 1 + 8 + 2 + 4 + 8 + 8  # opcode, length, channel, sequence, log_time, publish_time


def _message_records(cid: int, log_ns: np.ndarray, seq: np.ndarray,
                     payload: np.ndarray) -> bytes:
    """MCAP Message records for equal-size payloads ``payload`` (n, size) uint8, in bulk."""
    n, size = payload.shape
    dt = np.dtype([("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"),
                   ("log", "<u8"), ("pub", "<u8"), ("data", f"V{size}")])
    rec = np.empty(n, dt)
    rec["op"], rec["len"], rec["ch"] = 0x05, _MSG_HDR - 9 + size, cid
    rec["seq"] = seq & 0xFFFFFFFF
    rec["log"] = rec["pub"] = log_ns
    rec["data"] = np.ascontiguousarray(payload).view(f"V{size}").ravel()
    return rec.tobytes()


class TraceWriter:
    """An MCAP file written under a temporary name and renamed on ``close``.

    ``write_rows`` takes whole columns (one message per row, fixed-size schemas) and builds
    the Message records with numpy; ``write`` takes one message of any schema.  Records are
    buffered into zstd chunks of about ``chunk_size`` bytes, each followed by its message
    indexes; the summary (schemas, channels, statistics, chunk and metadata indexes, summary
    offsets) is the one ``mcap.writer.Writer`` writes with ``index_types = CHUNK | MESSAGE |
    METADATA``.  Records are serialised with mcap's own record classes.
    """

    def __init__(self, path: Path, metadata: Mapping[str, Mapping[str, str]] = (),
                 chunk_size: int = 1 << 20):
        from mcap.data_stream import RecordBuilder
        from mcap.records import Header

        from forcerl_cli import __version__

        self.path = Path(path)
        self.tmp = self.path.parent / f".{self.path.name}.pid{os.getpid()}.tmp"
        self._f = open(self.tmp, "wb")  # noqa: SIM115 (closed in close/abort)
        self._rb = RecordBuilder()
        self._chunk_size = chunk_size
        self._schemas: dict[str, Any] = {}
        self._channels: dict[str, Any] = {}
        self._seq: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self._pending: list[tuple[int, np.ndarray, bytes, np.ndarray]] = []
        self._pending_bytes = 0
        self._chunk_indexes: list[Any] = []
        self._metadata_indexes: list[Any] = []
        self._t_min: int | None = None
        self._t_max = 0
        self._desc = descriptor_set()
        self._f.write(_MAGIC)
        Header(PROFILE, f"forcerl {__version__}").write(self._rb)
        self._flush_records()
        for name, data in dict(metadata).items():
            self.add_metadata(name, data)
        self.closed = False

    def _flush_records(self) -> None:
        self._f.write(self._rb.end())

    def _channel(self, topic: str) -> int:
        from mcap.records import Channel, Schema

        ch = self._channels.get(topic)
        if ch is None:
            name = TOPICS[topic]
            schema = self._schemas.get(name)
            if schema is None:
                schema = Schema(id=len(self._schemas) + 1, name=f"forcerl.{name}",
                                encoding="protobuf", data=self._desc)
                self._schemas[name] = schema
                schema.write(self._rb)
            ch = Channel(id=len(self._channels) + 1, schema_id=schema.id, topic=topic,
                         message_encoding="protobuf", metadata={})
            ch.write(self._rb)
            self._flush_records()
            self._channels[topic] = ch
            self.counts[topic] = 0
            self._seq[topic] = 0
        return ch.id

    def _add(self, cid: int, log_ns: np.ndarray, records: bytes, sizes: np.ndarray) -> None:
        self._pending.append((cid, log_ns, records, sizes))
        self._pending_bytes += len(records)
        lo, hi = int(log_ns.min()), int(log_ns.max())
        self._t_min = lo if self._t_min is None else min(self._t_min, lo)
        self._t_max = max(self._t_max, hi)
        if self._pending_bytes >= self._chunk_size:
            self._finish_chunk()

    def write_rows(self, topic: str, columns: Mapping[str, Any], log_time_ns: np.ndarray,
                   sequence: np.ndarray | None = None) -> None:
        """One message per row of ``columns`` (a fixed-size schema), at ``log_time_ns``."""
        log_ns = np.asarray(log_time_ns, np.int64)
        n = len(log_ns)
        if n == 0:
            return
        cid = self._channel(topic)
        if sequence is None:
            sequence = np.arange(self._seq[topic], self._seq[topic] + n)
        seq = np.asarray(sequence, np.int64)
        payload = encode_array(TOPICS[topic], columns, n)
        size = payload.shape[1] + _MSG_HDR
        step = max(1, self._chunk_size // size)
        for i in range(0, n, step):
            j = min(n, i + step)
            recs = _message_records(cid, log_ns[i:j], seq[i:j], payload[i:j])
            self._add(cid, log_ns[i:j], recs, np.full(j - i, size, np.int64))
        self._seq[topic] = int(seq[-1]) + 1
        self.counts[topic] += n

    def write(self, topic: str, values: Mapping[str, Any], log_time_ns: int,
              sequence: int | None = None) -> None:
        """One message of any schema."""
        cid = self._channel(topic)
        seq = self._seq[topic] if sequence is None else int(sequence)
        data = np.frombuffer(encode_message(TOPICS[topic], values), np.uint8)[None, :]
        t = np.array([int(log_time_ns)], np.int64)
        recs = _message_records(cid, t, np.array([seq]), data)
        self._add(cid, t, recs, np.array([len(recs)], np.int64))
        self._seq[topic] = seq + 1
        self.counts[topic] += 1

    def _finish_chunk(self) -> None:
        import zstandard
        from mcap.records import Chunk, ChunkIndex

        if not self._pending:
            return
        data = b"".join(p[2] for p in self._pending)
        offsets: dict[int, list[np.ndarray]] = {}
        times: dict[int, list[np.ndarray]] = {}
        pos = 0
        t_lo, t_hi = None, 0
        for cid, log_ns, recs, sizes in self._pending:
            offs = pos + np.concatenate([[0], np.cumsum(sizes)[:-1]])
            offsets.setdefault(cid, []).append(offs)
            times.setdefault(cid, []).append(log_ns)
            pos += len(recs)
            lo, hi = int(log_ns.min()), int(log_ns.max())
            t_lo = lo if t_lo is None else min(t_lo, lo)
            t_hi = max(t_hi, hi)
        self._pending.clear()
        self._pending_bytes = 0
        compressed = zstandard.compress(data)
        chunk = Chunk(compression="zstd", data=compressed, message_start_time=t_lo or 0,
                      message_end_time=t_hi, uncompressed_crc=zlib.crc32(data),
                      uncompressed_size=len(data))
        start = self._f.tell()
        chunk.write(self._rb)
        length = self._rb.count
        self._flush_records()
        index_start = self._f.tell()
        blob, where = [], {}
        at = index_start
        for cid in sorted(offsets):
            pairs = np.stack([np.concatenate(times[cid]).astype("<u8"),
                              np.concatenate(offsets[cid]).astype("<u8")], axis=1)
            body = struct.pack("<HI", cid, pairs.nbytes) + pairs.tobytes()
            rec = struct.pack("<BQ", 0x07, len(body)) + body
            where[cid] = at
            at += len(rec)
            blob.append(rec)
        self._f.write(b"".join(blob))
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=chunk.message_start_time, message_end_time=t_hi,
            chunk_start_offset=start, chunk_length=length, message_index_offsets=where,
            message_index_length=at - index_start, compression="zstd",
            compressed_size=len(compressed), uncompressed_size=len(data)))

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A metadata record (values must be str), indexed in the summary."""
        from mcap.records import Metadata, MetadataIndex

        offset = self._f.tell()
        Metadata(name=name, metadata={str(k): str(v) for k, v in dict(data).items()}).write(
            self._rb)
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=self._rb.count,
                                                    name=name))
        self._flush_records()

    def _finish(self) -> None:
        from mcap.data_stream import RecordBuilder
        from mcap.opcode import Opcode
        from mcap.records import DataEnd, Footer, Statistics, SummaryOffset

        self._finish_chunk()
        DataEnd(0).write(self._rb)
        self._flush_records()
        summary_start = self._f.tell()
        sb = RecordBuilder()
        groups = []

        def group(opcode: int, records: Iterable[Any]) -> None:
            g0 = sb.count
            for r in records:
                r.write(sb)
            groups.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + g0,
                                        group_length=sb.count - g0))

        stats = Statistics(
            message_count=sum(self.counts.values()), schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=0,
            metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
            message_start_time=self._t_min or 0, message_end_time=self._t_max,
            channel_message_counts={self._channels[t].id: c for t, c in self.counts.items()})
        group(Opcode.SCHEMA, self._schemas.values())
        group(Opcode.CHANNEL, self._channels.values())
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        offset_start = summary_start + sb.count
        for g in groups:
            g.write(sb)
        summary = sb.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offset_start),
                         crc)
        self._f.write(summary)
        Footer(summary_start=summary_start, summary_offset_start=offset_start,
               summary_crc=crc).write(self._rb)
        self._flush_records()
        self._f.write(_MAGIC)

    def close(self) -> Path:
        """Finish the file, fsync it and rename it to its final name."""
        if self.closed:
            return self.path
        self.closed = True
        try:
            self._finish()
            self._f.flush()
            os.fsync(self._f.fileno())
            self._f.close()
            os.replace(self.tmp, self.path)
        except BaseException:
            self.abort()
            raise
        return self.path

    def abort(self) -> None:
        """Drop the temporary file (nothing reaches the final name)."""
        self.closed = True
        with contextlib.suppress(OSError):
            self._f.close()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.tmp)

    def __enter__(self) -> TraceWriter:
        return self

    def __exit__(self, exc_type: object, *rest: object) -> None:
        if exc_type is None or exc_type is KeyboardInterrupt:
            self.close()
        else:
            self.abort()


_MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])


def next_trace_path(run_dir: Path, name: str = TRAIN_FILE) -> Path:
    """``train.mcap`` if free, else ``train.2.mcap``, ``train.3.mcap``, ...; deletes the
    temporary files of sessions whose process is provably dead (never a live one's)."""
    from forcerl_cli.io.lock import sweep_stale_temporaries

    run_dir = Path(run_dir)
    stem = name.removesuffix(".mcap")
    sweep_stale_temporaries(run_dir)
    path, i = run_dir / name, 1
    while path.exists():
        i += 1
        path = run_dir / f"{stem}.{i}.mcap"
    return path


def trace_files(run_dir: Path, name: str = TRAIN_FILE) -> list[Path]:
    """The trace files of a run folder in session order."""
    stem = name.removesuffix(".mcap")
    found = [p for p in Path(run_dir).glob(f"{stem}*.mcap")
             if re.fullmatch(rf"{re.escape(stem)}(\.\d+)?\.mcap", p.name)]
    return sorted(found, key=lambda p: int(p.name.split(".")[1]) if p.name.count(".") == 2 else 1)


# -- which training episodes get a full 1 ms trace ------------------------------------------
@dataclass(frozen=True)
class EpisodeSelection:
    """Parsed ``--trace-episodes``: numbers (from 1), ranges ``a-b``, ``last``, ``every:K``,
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
                    f"--trace-episodes {spec!r}: cannot read {item!r}; expected episode "
                    "numbers from 1, ranges such as 10-20, 'last', 'every:K', 'all' or 'none' "
                    "(e.g. 1,500,last)")
        if every < 0 or 0 in numbers or any(a < 1 or b < a for a, b in ranges) or (
                spec and "every" in spec and every == 0):
            raise TraceError(f"--trace-episodes {spec!r}: episodes count from 1 and every:K "
                             "needs K >= 1")
        return cls(frozenset(numbers), tuple(ranges), every, last, all_)

    def wants(self, episode: int) -> bool:
        return (self.all or episode in self.numbers
                or (self.every > 0 and episode % self.every == 0)
                or any(a <= episode <= b for a, b in self.ranges))


def rebuild_episode(cfg: Any, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The exact 1 ms simulation of one training episode from its step-log rows.

    Physics is deterministic: ``kernels.rollout`` replays the episode's actions from the
    state at its first step (at rest, outside the recess).  Returns the ``R_*`` rows, one per
    substep (state at the substep's start), and the final state [q1, q2, dq1, dq2, in_recess,
    hold] after the last substep.
    """
    from forcerl_cli import kernels

    p = kernels.pack(cfg)
    nsub = cfg.simulation.substeps_per_step
    n = len(rows) * nsub
    st = np.array([rows[0, kernels.L_Q1], rows[0, kernels.L_Q2], rows[0, kernels.L_DQ1],
                   rows[0, kernels.L_DQ2], 0.0, 0.0])
    actions = rows[:, kernels.L_ACTION].astype(np.int64)
    rec = np.zeros((n, kernels.N_REC))
    kernels.rollout(p, st, n, kernels.POLICY_SEQUENCE, np.zeros(cfg.n_states, np.int64), 0,
                    actions, False, np.random.default_rng(0), rec, True)
    return rec, st


def sample_columns(rec: np.ndarray, run: int | np.ndarray) -> dict[str, Any]:
    """``kernels.rollout`` R_* rows -> ArmSample columns."""
    from_cols = ("t", "q1", "q2", "dq1", "dq2", "x", "y", "vx", "vy", "fx", "fy", "fcx",
                 "fcy", "action", "in_recess", "hold")
    cols: dict[str, Any] = {name: rec[:, i] for i, name in enumerate(from_cols)}
    cols["action"] = rec[:, 13].astype(np.uint32)
    cols["in_recess"] = rec[:, 14] != 0
    cols["hold"] = rec[:, 15].astype(np.uint32)
    cols["run"] = run
    return cols


def training_columns(cfg: Any, chunk: Any, agent: Any
                     ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """A ``learning.TrainingChunk`` as /train/step and /train/episode columns.

    Both get ``sequence`` (global step, episode number) and ``log_time`` [ns]; the episode
    columns also ``sequence_step``, the global step of the episode's last step.
    """
    from forcerl_cli import kernels

    log = chunk.step_log
    nsub = cfg.simulation.substeps_per_step
    step_ns = round(cfg.simulation.step_duration * 1e9)
    base = (agent.substeps - chunk.substeps) // nsub  # global steps before the chunk
    seq = np.arange(base, base + len(log), dtype=np.int64)
    ep0 = log[:, kernels.L_EPISODE].astype(np.int64)  # 0-based
    ep = chunk.episodes
    first_ep = int(ep["episode"][0]) - 1 if chunk.n else 0
    lr = cfg.learning
    state = log[:, kernels.L_STATE].astype(np.int64)
    pos = state // (lr.velocity_bins ** 2) if lr.velocity_bins else state
    action = log[:, kernels.L_ACTION]
    m = (cfg.control.n_actions - 1) / 2
    steps = {
        "episode": ep0 + 1, "step": log[:, kernels.L_STEP], "state": state,
        "q1_bin": pos // cfg.position_bins, "q2_bin": pos % cfg.position_bins,
        "action": action,
        "force_angle": (action - m) * np.pi / m,
        "reward": log[:, kernels.L_REWARD], "epsilon": ep["epsilon"][ep0 - first_ep],
        "q_value": log[:, kernels.L_QVALUE], "success": log[:, kernels.L_SUCCESS] != 0,
        "x": log[:, kernels.L_X], "y": log[:, kernels.L_Y],
        "q1": log[:, kernels.L_Q1], "q2": log[:, kernels.L_Q2],
        "sequence": seq, "log_time": (seq + 1) * step_ns,
    }
    ends = base + np.cumsum(ep["steps"])
    episodes = dict(ep) | {"sequence": ep["episode"].astype(np.int64),
                           "log_time": ends * step_ns, "sequence_step": ends - 1}
    return steps, episodes


# -- the training sink ---------------------------------------------------------------------------
class McapSink:
    """``runner.Sink`` writing ``train.mcap`` (or ``train.N.mcap`` on resume) in the run folder."""

    def __init__(self, run_dir: Path, cfg: Any, first_episode: int, n_episodes: int,
                 trace_episodes: str | EpisodeSelection = "last", command: str = ""):
        from forcerl_cli import __version__

        self.cfg = cfg
        self.select = (trace_episodes if isinstance(trace_episodes, EpisodeSelection)
                       else EpisodeSelection.parse(trace_episodes))
        self.first, self.n = first_episode, n_episodes
        self.path = next_trace_path(run_dir)
        session = 1 if self.path.name == TRAIN_FILE else int(self.path.name.split(".")[1])
        sim = cfg.simulation
        self.nsub = sim.substeps_per_step
        self.step_ns = round(sim.step_duration * 1e9)
        self.dt_ns = round(sim.dt * 1e9)
        run_md = {"trace_format": TRACE_FORMAT, "kind": "train", "forcerl_version": __version__,
                  "experiment": cfg.name, "seed": str(cfg.seed),
                  "fingerprint": cfg.fingerprint(), "session": str(session),
                  "first_episode": str(first_episode + 1),
                  "planned_episodes": str(n_episodes), "command": command,
                  "trace_episodes": str(trace_episodes)}
        config_md = flatten(cfg.to_mapping()) | {"_yaml": cfg.to_yaml()}
        self.writer = TraceWriter(self.path, {"forcerl.run": run_md, "forcerl.config": config_md})
        self._last: tuple[np.ndarray, int] | None = None
        self._traced: set[int] = set()
        self.episodes_written = 0

    def chunk(self, cfg: Any, chunk: Any, agent: Any) -> None:
        steps, ep = training_columns(cfg, chunk, agent)
        self.writer.write_rows("/train/step", steps, steps["log_time"], steps["sequence"])
        self.writer.write_rows("/train/episode", ep, ep["log_time"], ep["sequence"])
        self.episodes_written += chunk.n
        log = chunk.step_log
        base = int(steps["sequence"][0]) if len(log) else 0
        ends = ep["sequence_step"] + 1
        starts = ends - ep["steps"]
        for i, e in enumerate(ep["episode"].tolist()):
            if self.select.wants(e):
                self._trace(log[starts[i] - base:ends[i] - base], e, int(starts[i]))
        if chunk.n:
            self._last = (log[starts[-1] - base:].copy(), int(starts[-1]))

    def _trace(self, rows: np.ndarray, episode: int, first_step: int) -> None:
        if episode in self._traced:
            return
        self._traced.add(episode)
        rec, _ = rebuild_episode(self.cfg, rows)
        k0 = first_step * self.nsub
        k = np.arange(k0, k0 + len(rec))
        self.writer.write_rows("/train/sim", sample_columns(rec, episode),
                               first_step * self.step_ns + (k - k0) * self.dt_ns, k)

    def close(self, status: str) -> None:
        if self.select.last and self._last is not None:
            rows, first_step = self._last
            self._trace(rows, int(rows[0, 0]) + 1, first_step)
        self.writer.add_metadata("forcerl.session", {
            "status": status, "episodes": str(self.episodes_written),
            **{f"messages{t.replace('/', '.')}": str(c) for t, c in self.writer.counts.items()}})
        self.writer.close()


# -- reading -----------------------------------------------------------------------------------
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


def read_trace(path: Path, topics: Iterable[str] | None = None) -> Trace:
    """Read a forcerl trace with every chunk CRC checked.

    Fixed-size channels are decoded in bulk through the message indexes; any message whose
    layout differs falls back to the protobuf decoder.  Raises ``TraceError`` on a missing,
    truncated, corrupt or foreign file.
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    path = Path(path)
    want = set(topics) if topics is not None else None
    try:
        f = open(path, "rb")  # noqa: SIM115
    except OSError as exc:
        raise TraceError(f"{path}: cannot open the trace ({exc.strerror})") from None
    with f:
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
        channels = {cid: ch for cid, ch in summary.channels.items()
                    if ch.topic in TOPICS and (want is None or ch.topic in want)}
        parts: dict[int, list[dict[str, np.ndarray]]] = {cid: [] for cid in channels}
        try:
            for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
                ids = [cid for cid in ci.message_index_offsets if cid in channels]
                if not ids:
                    continue
                data = _read_chunk(f, ci)
                for cid in ids:
                    offsets = _message_offsets(f, ci.message_index_offsets[cid])
                    parts[cid].append(_decode(data, offsets, TOPICS[channels[cid].topic]))
        except TraceError:
            raise
        except (struct.error, EOFError, ValueError, OSError, zlib.error, IndexError) as exc:
            raise _corrupt(path, exc) from None
    trace = Trace(path, metadata)
    for cid, ch in channels.items():
        got = parts[cid]
        schema = TOPICS[ch.topic]
        if got:
            trace.topics[ch.topic] = {k: np.concatenate([g[k] for g in got]) for k in got[0]}
        else:
            trace.topics[ch.topic] = _empty(schema)
    return trace


def _empty(schema: str) -> dict[str, np.ndarray]:
    cols = {"log_time": np.zeros(0, np.int64), "sequence": np.zeros(0, np.int64)}
    for name, kind, _ in SCHEMAS[schema]:
        cols[name] = np.zeros(0, object if kind == "str" else _NP[kind])
    return cols


def _read_chunk(f: Any, ci: Any) -> np.ndarray:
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
    try:
        if comp == "zstd":
            import zstandard

            data = zstandard.ZstdDecompressor().decompress(body, max_output_size=usize)
        elif comp == "lz4":
            import lz4.frame

            data = lz4.frame.decompress(body)
        elif comp == "":
            data = body
        else:
            raise ValueError(f"unknown chunk compression {comp!r}")
    except ValueError:
        raise
    except Exception as exc:  # zstandard.ZstdError, lz4's RuntimeError
        raise ValueError(f"chunk does not decompress: {exc}") from None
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
    if len(offsets) and (offsets.max() + _MSG_HDR > len(data) or offsets.min() < 0):
        raise ValueError("message index points outside its chunk")
    hdr = _gather(data, offsets, _MSG_HDR)
    if len(offsets) and not np.all(hdr[:, 0] == 0x05):
        raise ValueError("message index does not point at messages")
    length = hdr[:, 1:9].copy().view("<u8").ravel().astype(np.int64)
    cols: dict[str, np.ndarray] = {
        "sequence": hdr[:, 11:15].copy().view("<u4").ravel().astype(np.int64),
        "log_time": hdr[:, 15:23].copy().view("<u8").ravel().astype(np.int64),
    }
    size = length - (_MSG_HDR - 9)
    if is_fixed(schema):
        dt = fixed_dtype(schema)
        if len(offsets) and np.all(size == dt.itemsize):
            rows = _gather(data, offsets + _MSG_HDR, dt.itemsize).copy().view(dt).ravel()
            if all(np.all(rows[k] == v) for k, v in _tags(schema).items()):
                for name, kind, _ in SCHEMAS[schema]:
                    cols[name] = rows[name].astype(bool) if kind == "bool" else rows[name].copy()
                return cols
    cls = message_class(schema)
    msgs = []
    raw = data.tobytes() if len(offsets) else b""
    for o, s in zip(offsets.tolist(), size.tolist(), strict=True):
        msgs.append(cls.FromString(raw[o + _MSG_HDR:o + _MSG_HDR + s]))
    for name, kind, _ in SCHEMAS[schema]:
        vals = [getattr(m, name) for m in msgs]
        cols[name] = np.array(vals, dtype=object if kind == "str" else
                              bool if kind == "bool" else _NP[kind])
    return cols


# -- evaluation traces ---------------------------------------------------------------------------
EVENT_KINDS = (("first_contact_s", "first_contact"), ("recess_s", "recess_entered"),
               ("success_s", "success"), ("handover_s", "hand_over"))


def write_eval_trace(path: Path, cfg: Any, results: list[Any], labels: list[str] | None = None,
                     command: str = "") -> Path:
    """Write ``eval.mcap``: per evaluation run an ``/eval/run`` summary; for each traced run
    its 1 ms samples (``/eval/sim``) and events (``/eval/event``).

    ``results`` are ``evaluation.EvaluationResult`` objects (main policy first).
    """
    from forcerl_cli import __version__

    dt_ns = round(cfg.simulation.dt * 1e9)
    run_md = {"trace_format": TRACE_FORMAT, "kind": "eval", "forcerl_version": __version__,
              "experiment": cfg.name, "seed": str(cfg.seed), "fingerprint": cfg.fingerprint(),
              "command": command}
    config_md = flatten(cfg.to_mapping()) | {"_yaml": cfg.to_yaml()}
    path = Path(path)
    with TraceWriter(path, {"forcerl.run": run_md, "forcerl.config": config_md}) as w:
        run, t0 = 0, 0
        for k, res in enumerate(results):
            label = labels[k] if labels else res.policy.name
            for sr in res.starts:
                tr = res.traces.get(sr.index)
                n = 0 if tr is None else len(tr.record)

                def opt(v: float | None) -> float:
                    return -1.0 if v is None else float(v)

                w.write("/eval/run", {
                    "run": run, "start": sr.index, "policy": label, "traced": tr is not None,
                    "success": sr.outcome == "success", "category": sr.outcome,
                    "first_contact": opt(sr.first_contact_s), "recess_entered": opt(sr.recess_s),
                    "success_time": opt(sr.success_s), "peak_force": sr.peak_force_n,
                    "final_force": sr.final_force_n, "q1_start": sr.q0[0],
                    "q2_start": sr.q0[1]}, t0)
                this, run = run, run + 1
                if tr is None:
                    continue
                rec = tr.record
                w.write_rows("/eval/sim", sample_columns(rec, this), t0 + np.arange(n) * dt_ns)
                force = np.hypot(rec[:, 9], rec[:, 10])
                for key, kind in EVENT_KINDS:
                    t = tr.events.get(key)
                    if t is None:
                        continue
                    i = min(n - 1, max(0, round(t / cfg.simulation.dt)))
                    w.write("/eval/event", {"run": this, "t": t, "kind": kind,
                                            "value": float(force[i])}, t0 + round(t * 1e9))
                t0 += n * dt_ns
    return path
