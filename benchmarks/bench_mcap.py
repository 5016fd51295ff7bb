"""Speed of forcerl's bulk MCAP writer and reader against the mcap library's own writer
and decoder, on /eval/sim samples (ArmSample, the biggest topic).

    PYTHONPATH=$PWD python benchmarks/bench_mcap.py [--rows 200000] [--seconds 1] [--repeats 5]

Prints messages per second of each and the ratios, sustained (``sustained.py``: the median
of ``--repeats`` windows of at least ``--seconds``, the four in turn, the load beside them).
Both write the same protobuf messages with zstd chunks.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import sustained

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
    sustained.add_arguments(ap)
    args = ap.parse_args()
    sustained.check_arguments(ap, args)
    with sustained.Contention(args.contention) as contention:
        print(contention.text())
        measure(args.rows, args.seconds, args.repeats)


def measure(n: int, seconds: float, repeats: int) -> None:
    rng = np.random.default_rng(0)
    rec = rng.standard_normal((n, lay.N_REC))
    rec[:, lay.R_ACTION] = rng.integers(0, 37, n)
    rec[:, lay.R_IN_RECESS] = rng.integers(0, 2, n)
    rec[:, lay.R_HOLD] = rng.integers(0, 200, n)
    cols = sample_columns(rec, 0)
    t_ns = np.arange(n, dtype=np.int64) * 1_000_000
    md = {"forcerl.run": {"trace_format": TRACE_FORMAT, "kind": "eval"}}
    m = min(n, 50_000)  # mcap's writer message by message: a sample is enough
    rows = [{k: (v[i] if isinstance(v, np.ndarray) else v) for k, v in cols.items()}
            for i in range(m)]
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    from forcerl_cli.io.trace_schemas import message_class

    cls = message_class("ArmSample")
    with tempfile.TemporaryDirectory() as tmp:
        ours, theirs = Path(tmp) / "ours.mcap", Path(tmp) / "theirs.mcap"

        def write_ours(k: int) -> int:
            for _ in range(k):
                with TraceWriter(ours, md) as w:
                    w.write_rows("/eval/sim", cols, t_ns)
            return k * n

        def write_theirs(k: int) -> int:
            for _ in range(k):
                with theirs.open("wb") as f:
                    wr = Writer(f, compression=CompressionType.ZSTD)
                    wr.start(profile=PROFILE, library="bench")
                    sid = wr.register_schema("forcerl.ArmSample", "protobuf", descriptor_set())
                    cid = wr.register_channel("/eval/sim", "protobuf", sid)
                    for i, row in enumerate(rows):
                        wr.add_message(cid, log_time=int(t_ns[i]),
                                       data=encode_message("ArmSample", row),
                                       publish_time=int(t_ns[i]), sequence=i)
                    wr.finish()
            return k * m

        def read_ours(k: int) -> int:
            for _ in range(k):
                assert read_trace(ours).count("/eval/sim") == n
            return k * n

        def read_theirs(k: int) -> int:
            for _ in range(k):
                with theirs.open("rb") as f:
                    got = [cls.FromString(msg.data).fx
                           for _, _, msg in make_reader(f).iter_messages(topics=["/eval/sim"])]
                assert len(got) == m
            return k * m

        write_ours(1), write_theirs(1)  # the files the readers read
        f = sustained.measure({"write_ours": write_ours, "write_theirs": write_theirs,
                               "read_ours": read_ours, "read_theirs": read_theirs},
                              seconds, repeats)
    print(f"messages per second, median of {repeats} windows >= {seconds:g} s:")
    print(f"write {n:,} ArmSample messages: forcerl {f['write_ours'].median:,.0f} msg/s "
          f"({f['write_ours'].load_text()}), mcap Writer {f['write_theirs'].median:,.0f} msg/s "
          f"(on {m:,}), ratio {sustained.ratio_text(f['write_ours'], f['write_theirs'])}")
    print(f"read them back: forcerl read_trace (CRC checked, bulk decode) "
          f"{f['read_ours'].median:,.0f} msg/s ({f['read_ours'].load_text()}), mcap reader + "
          f"protobuf decode {f['read_theirs'].median:,.0f} msg/s, ratio "
          f"{sustained.ratio_text(f['read_ours'], f['read_theirs'])}")


if __name__ == "__main__":
    main()
