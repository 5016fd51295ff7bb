"""The fast bulk MCAP writer of forcerl traces (``TraceWriter``).

Every message of a fixed-size schema has one byte layout (``trace_schemas.fixed_dtype``),
so whole columns become MCAP Message records in one numpy pass and go into zstd chunks with
their message indexes; the summary is the one ``mcap.writer.Writer`` writes.  About ten
times faster than encoding message by message (``benchmarks/bench_outputs.py``).
"""

from __future__ import annotations

import contextlib
import os
import struct
import zlib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from forcerl_cli.io.trace_schemas import (
    MAGIC,
    MSG_HDR,
    PROFILE,
    TOPICS,
    descriptor_set,
    encode_array,
    encode_message,
)


def _message_records(cid: int, log_ns: np.ndarray, seq: np.ndarray,
                     payload: np.ndarray) -> bytes:
    """MCAP Message records for equal-size payloads ``payload`` (n, size) uint8, in bulk."""
    n, size = payload.shape
    dt = np.dtype([("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"),
                   ("log", "<u8"), ("pub", "<u8"), ("data", f"V{size}")])
    rec = np.empty(n, dt)
    rec["op"], rec["len"], rec["ch"] = 0x05, MSG_HDR - 9 + size, cid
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
        with contextlib.suppress(FileNotFoundError):  # a stale one of a reused PID, or a
            os.unlink(self.tmp)  # planted link: removed itself, its target never written
        self._f = open(self.tmp, "xb")  # noqa: SIM115 (closed in close/abort; never a link)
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
        self._f.write(MAGIC)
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
        size = payload.shape[1] + MSG_HDR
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
        self._f.write(MAGIC)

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
