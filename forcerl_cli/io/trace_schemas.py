"""The forcerl MCAP trace format: schemas, topics, the protobuf wire layout, file names.

Encoding: **protobuf with a descriptor built at run time**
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
/spatial/sim       forcerl.SpatialSample  learning step of a traced spatial episode
/spatial/run       forcerl.SpatialRun     spatial episode (one start)
=================  =====================  ===============================================

A spatial trace (kind ``spatial``, the 3-D tasks) holds one ``/spatial/sim`` message per
learning step of each episode, the first at the episode's start (step 0, t = 0), and one
``/spatial/run`` per episode.  Its ``qpos_*``/``qvel_*`` fields are the scene model's whole
``qpos``/``qvel`` (``nq`` and ``nv`` in the ``forcerl.run`` metadata; the fields past them
are 0), from which a replay recomputes every body's pose with the scene's model; the
metadata record ``forcerl.draw`` holds the perturbation draw the scene was built with
(empty: none).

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

from collections.abc import Mapping
from typing import Any

import numpy as np

from forcerl_cli.sim import layouts as lay

TRACE_FORMAT = "1"
PROFILE = "forcerl"
TRAIN_FILE, EVAL_FILE = "train.mcap", "eval.mcap"
MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])
"""the MCAP magic bytes, at both ends of a file"""
MSG_HDR = 1 + 8 + 2 + 4 + 8 + 8
"""bytes of a Message record before its data: opcode, length, channel, sequence, log_time,
publish_time"""


# -- schemas -------------------------------------------------------------------------------
# (field, kind, doc); kinds: f64 = double, u32 = fixed32, bool, str (variable-size schemas only)
def _log(name: str) -> tuple[str, str, str]:
    return lay.STEP_LOG.schema_fields()[lay.STEP_LOG.index(name)]


SCHEMAS: dict[str, list[tuple[str, str, str]]] = {
    "TrainStep": [
        ("episode", "u32", "training episode, from 1"),
        _log("step"), _log("state"),
        ("q1_bin", "u32", "first position bin: q1, or tool x with state tool_position"),
        ("q2_bin", "u32", "second position bin: q2, or tool y with state tool_position"),
        _log("action"),
        ("force_angle", "f64", "direction of the commanded force [rad]"),
        _log("reward"),
        ("epsilon", "f64", "exploration rate of the episode"),
        _log("q_value"), _log("success"), _log("x"), _log("y"), _log("q1"), _log("q2"),
    ],
    "TrainEpisode": lay.EPISODES.schema_fields(),
    "ArmSample": [
        ("run", "u32", "training episode (from 1) or evaluation run number (see /eval/run)"),
        *lay.RECORD.schema_fields(),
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
# -- spatial traces ------------------------------------------------------------------------------
SPATIAL_KIND = "spatial"
"""the ``kind`` of a spatial trace (``forcerl.run`` metadata)"""
SPATIAL_MAX_NQ = 16
"""the most ``qpos`` (and ``qvel``) entries a spatial trace holds: a model with more is refused"""


def _vector(prefix: str, n: int, unit: str, what: str) -> list[lay.Field]:
    return [lay.Field(f"{prefix}_{i}", "f64", unit, f"{what}[{i}] (0 past its size)")
            for i in range(n)]


SPATIAL_SAMPLE = lay.Layout("spatial trace sample", (
    lay.Field("step", "i64", "", "learning steps done in the episode (0: its start)"),
    lay.Field("t", "f64", "s", "time since the start of the episode"),
    *_vector("qpos", SPATIAL_MAX_NQ, "rad", "the model's qpos (m for a slide joint)"),
    *_vector("qvel", SPATIAL_MAX_NQ, "rad/s", "the model's qvel (m/s for a slide joint)"),
    lay.Field("tool_x", "f64", "m", "tool position, world x"),
    lay.Field("tool_y", "f64", "m", "tool position, world y"),
    lay.Field("tool_z", "f64", "m", "tool position, world z"),
    lay.Field("cmd_x", "f64", "N", "commanded tool force, world x"),
    lay.Field("cmd_y", "f64", "N", "commanded tool force, world y"),
    lay.Field("cmd_z", "f64", "N", "commanded tool force, world z"),
    lay.Field("contact_x", "f64", "N", "contact force on the tool, world x"),
    lay.Field("contact_y", "f64", "N", "contact force on the tool, world y"),
    lay.Field("contact_z", "f64", "N", "contact force on the tool, world z"),
    lay.Field("floor_force", "f64", "N", "normal force on the recess floor (surface task: on "
              "the plate)"),
    lay.Field("latch", "bool", "", "the tool is in the opening (the observation's latch)"),
    lay.Field("success", "bool", "", "the episode has succeeded by this step"),
    lay.Field("reward", "f64", "", "reward of the step (0 at the start)"),
    lay.Field("status", "i64", "", "the step's status code (0 = running)"),
))
"""the fields of one ``/spatial/sim`` message after ``run`` (``SpatialSample``)"""

SCHEMAS["SpatialSample"] = [
    ("run", "u32", "episode number in this file, from 0 (see /spatial/run)"),
    *SPATIAL_SAMPLE.schema_fields(),
]
SCHEMAS["SpatialRun"] = [
    ("run", "u32", "episode number in this file, from 0"),
    ("start", "u32", "start index of the evaluation, from 0"),
    ("policy", "str", "policy that acted"),
    ("success", "bool", "the episode succeeded"),
    ("steps", "u32", "learning steps simulated"),
    ("success_time", "f64", "time of success [s], -1 = never"),
    ("start_x", "f64", "tool start, world x [m]"),
    ("start_y", "f64", "tool start, world y [m]"),
    ("start_z", "f64", "tool start, world z [m]"),
    ("peak_floor_force", "f64", "peak floor normal force [N]"),
    ("plate_x", "f64", "the plate's top-face centre, world x [m]"),
    ("plate_y", "f64", "the plate's top-face centre, world y [m]"),
    ("plate_z", "f64", "the plate's top-face centre, world z [m]"),
    ("plate_qw", "f64", "the plate's orientation, quaternion w"),
    ("plate_qx", "f64", "the plate's orientation, quaternion x"),
    ("plate_qy", "f64", "the plate's orientation, quaternion y"),
    ("plate_qz", "f64", "the plate's orientation, quaternion z"),
]

TOPICS = {"/train/step": "TrainStep", "/train/episode": "TrainEpisode",
          "/train/sim": "ArmSample", "/eval/sim": "ArmSample", "/eval/event": "Event",
          "/eval/run": "EvalRun", "/spatial/sim": "SpatialSample",
          "/spatial/run": "SpatialRun"}
_WIRE = {"f64": 1, "u32": 5, "bool": 0, "str": 2}
NP_KINDS = {"f64": "<f8", "u32": "<u4", "bool": "u1"}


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
        parts += [(f"_tag{i}", f"S{len(tag)}"), (name, NP_KINDS[kind])]
    return np.dtype(parts)


def tags(schema: str) -> dict[str, bytes]:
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
    for k, v in tags(schema).items():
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
