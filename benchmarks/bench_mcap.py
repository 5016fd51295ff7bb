"""Speed of forcerl's bulk MCAP writer and reader against the mcap library's own writer
and decoder, on /eval/sim samples (ArmSample, the biggest topic).

    PYTHONPATH=$PWD python benchmarks/bench_mcap.py [--rows 200000]

Prints messages per second of each and the ratios.  Both write the same protobuf
messages with zstd chunks.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from forcerl_cli.io.mcap_reader import read_trace
from forcerl_cli.io.mcap_writer import TraceWriter
from forcerl_cli.io.trace_schemas import (
    PROFILE,
    TRACE_FORMAT,
    descriptor_set,
    encode_message,
)
from forcerl_cli.io.trace_sinks import sample_columns
from forcerl_cli.sim import layouts as lay


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=200_000)
    n = ap.parse_args().rows
    rng = np.random.default_rng(0)
    rec = rng.standard_normal((n, lay.N_REC))
    rec[:, lay.R_ACTION] = rng.integers(0, 37, n)
    rec[:, lay.R_IN_RECESS] = rng.integers(0, 2, n)
    rec[:, lay.R_HOLD] = rng.integers(0, 200, n)
    cols = sample_columns(rec, 0)
    t_ns = np.arange(n, dtype=np.int64) * 1_000_000
    md = {"forcerl.run": {"trace_format": TRACE_FORMAT, "kind": "eval"}}
    with tempfile.TemporaryDirectory() as tmp:
        ours = Path(tmp) / "ours.mcap"
        t0 = time.perf_counter()
        with TraceWriter(ours, md) as w:
            w.write_rows("/eval/sim", cols, t_ns)
        t_ours = time.perf_counter() - t0

        from mcap.writer import CompressionType, Writer

        m = min(n, 50_000)  # mcap's writer message by message: a sample is enough
        rows = [{k: (v[i] if isinstance(v, np.ndarray) else v) for k, v in cols.items()}
                for i in range(m)]
        theirs = Path(tmp) / "theirs.mcap"
        t0 = time.perf_counter()
        with theirs.open("wb") as f:
            wr = Writer(f, compression=CompressionType.ZSTD)
            wr.start(profile=PROFILE, library="bench")
            sid = wr.register_schema("forcerl.ArmSample", "protobuf", descriptor_set())
            cid = wr.register_channel("/eval/sim", "protobuf", sid)
            for i, row in enumerate(rows):
                wr.add_message(cid, log_time=int(t_ns[i]), data=encode_message("ArmSample", row),
                               publish_time=int(t_ns[i]), sequence=i)
            wr.finish()
        t_theirs = (time.perf_counter() - t0) * n / m

        t0 = time.perf_counter()
        tr = read_trace(ours)
        t_read = time.perf_counter() - t0
        assert tr.count("/eval/sim") == n

        from mcap.reader import make_reader

        from forcerl_cli.io.trace_schemas import message_class

        cls = message_class("ArmSample")
        t0 = time.perf_counter()
        with theirs.open("rb") as f:
            got = [cls.FromString(msg.data).fx
                   for _, _, msg in make_reader(f).iter_messages(topics=["/eval/sim"])]
        t_their_read = (time.perf_counter() - t0) * n / m
        assert len(got) == m
    print(f"write {n:,} ArmSample messages: forcerl {n / t_ours:,.0f} msg/s, mcap Writer "
          f"{n / t_theirs:,.0f} msg/s (timed on {m:,}), ratio {t_theirs / t_ours:.1f}x")
    print(f"read them back: forcerl read_trace (CRC checked, bulk decode) {n / t_read:,.0f} "
          f"msg/s, mcap reader + protobuf decode {n / t_their_read:,.0f} msg/s, ratio "
          f"{t_their_read / t_read:.1f}x")


if __name__ == "__main__":
    main()
