"""JSON Schemas of the Foxglove channels (MCAP files and the live view).

Every channel is JSON-encoded with a JSON Schema (``jsonschema``). Channel
topics are ``/<prefix>/<vehicle>/<topic>``:

* the live telemetry topics (``state``, ``command/traction`` ...) use the
  definitions of ``hil/telemetry/telemetry.schema.json``: with their
  envelope (``wall_time_s``, ``seq``) in the live view, without it in a file
  made from a run folder (nothing was published there);
* ``can/frames`` (every frame as recorded), ``can/<Message>`` (the DBC
  signals of every decodable frame), ``controller/sample``,
  ``controller/reference``, ``run/info``, ``run/metrics`` are defined
  here;
* the channels in Foxglove's well-known schemas (:data:`FOXGLOVE_TOPICS`:
  ``events`` as ``foxglove.Log``, the 3D panel's transforms, poses and
  scene) use foxglove-sdk's definitions, as JSON Schemas
  (:mod:`hil.viewers.foxglove_schemas`).

Pure: no zenoh, no bus; foxglove-sdk only to read its schema definitions.
"""
from __future__ import annotations

import copy
import functools
from typing import Any

from hil.telemetry.schema import definition as schema_definition
from hil.telemetry.schema import load_schema

SCHEMA_DRAFT = "https://json-schema.org/draft/2020-12/schema"
_NUMBER_OR_NULL = {"type": ["number", "null"]}

#: foxglove.LogLevel
LOG_LEVELS = {"unknown": 0, "debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}

#: the reference columns of samples.csv (x_d, y_d and their derivatives), in this order
REFERENCE_FIELDS = ("x_d_m", "y_d_m", "vx_d_mps", "vy_d_mps", "ax_d_mps2", "ay_d_mps2")


def channel_topic(prefix: str, vehicle: str, topic: str) -> str:
    """The Foxglove topic of a key-space topic: ``/<prefix>/<vehicle>/<topic>``."""
    return f"/{prefix}/{vehicle}/{topic}"


def _object(title: str, description: str, properties: dict[str, Any],
            required: list[str] | None = None, additional: Any = None) -> dict[str, Any]:
    schema: dict[str, Any] = {"$schema": SCHEMA_DRAFT, "title": title, "description": description,
                              "type": "object", "properties": properties}
    if required:
        schema["required"] = required
    if additional is not None:
        schema["additionalProperties"] = additional
    return schema


def telemetry_schema(topic: str, envelope: bool = True) -> dict[str, Any]:
    """The telemetry schema's definition of ``topic`` as a self-contained
    schema; ``envelope=False`` drops the ``wall_time_s``/``seq`` requirement
    (payloads made from a run folder). KeyError for a topic it does not define
    (a family's member, ``car_bus/<Message>``, has the family's definition)."""
    root = load_schema()
    name = schema_definition(topic)
    definition = copy.deepcopy(root["$defs"][name])
    if not envelope and "allOf" in definition:
        definition["allOf"] = [part for part in definition["allOf"]
                               if part != {"$ref": "#/$defs/envelope"}]
        if not definition["allOf"]:
            del definition["allOf"]
    return {"$schema": root["$schema"], "title": f"hil.{name}", "type": "object",
            **definition, "$defs": root["$defs"]}


def telemetry_topics() -> tuple[str, ...]:
    return tuple(load_schema()["x-topics"])


#: channels in Foxglove's well-known schemas -> the schema (foxglove-sdk's definition)
FOXGLOVE_TOPICS = {
    "events": "foxglove.Log",  # the run's events (trigger events, faults, modes, safe state)
    "tf": "foxglove.FrameTransform",  # world -> vehicle (hil.viewers.scene)
    "pose/estimate": "foxglove.PoseInFrame",
    "pose/truth": "foxglove.PoseInFrame",
    "pose/reference": "foxglove.PoseInFrame",
    "scene": "foxglove.SceneUpdate",  # the paths
}


def foxglove_topic_schema(topic: str) -> dict[str, Any]:
    """The JSON Schema of a channel in a Foxglove well-known schema, derived
    from foxglove-sdk's own definition (:mod:`hil.viewers.foxglove_schemas`)."""
    from .foxglove_schemas import json_schema

    return json_schema(FOXGLOVE_TOPICS[topic])


CAN_FRAME_SCHEMA = _object(
    "hil.CanFrame",
    "One frame of the bus log as python-can read it (timestamp_s = the log's receive "
    "timestamp; message = its DBC message name, null if not in the CAN matrix)",
    {"timestamp_s": {"type": "number"},
     "arbitration_id": {"type": "integer", "minimum": 0},
     "id_hex": {"type": "string", "pattern": "^0x[0-9A-F]{3}([0-9A-F]{5})?$"},
     "is_extended": {"type": "boolean"}, "is_remote": {"type": "boolean"},
     "is_error": {"type": "boolean"}, "is_fd": {"type": "boolean"},
     "dlc": {"type": "integer", "minimum": 0},
     "data": {"type": "array", "items": {"type": "integer", "minimum": 0, "maximum": 255}},
     "data_hex": {"type": "string", "pattern": "^([0-9a-f]{2})*$"},
     "channel": {"type": ["string", "null"]},
     "message": {"type": ["string", "null"]}},
    required=["timestamp_s", "arbitration_id", "id_hex", "is_extended", "is_remote", "is_error",
              "is_fd", "dlc", "data", "data_hex", "channel", "message"])

CONTROLLER_SAMPLE_SCHEMA = _object(
    "hil.ControllerSample",
    "One row of samples.csv without its internal.* columns: t, state, reference, errors, "
    "held T/δ, sent flags, law values (non-finite values are null)",
    {"t_s": {"type": "number"}, "sample": {"type": "integer", "minimum": 0},
     "traction_sent": {"type": "boolean"}, "steering_sent": {"type": "boolean"}},
    required=["t_s", "sample"], additional=_NUMBER_OR_NULL)

REFERENCE_SCHEMA = _object(
    "hil.Reference",
    "The reference the controller tracked at its sample t_s: x_d, y_d and derivatives "
    "(file: the columns of samples.csv; live: the scenario of run/metadata evaluated at "
    "controller/internals.t_s)",
    {"t_s": {"type": "number"}, **{name: {"type": "number"} for name in REFERENCE_FIELDS}},
    required=["t_s", *REFERENCE_FIELDS])

#: car_commands.csv's columns that are flags (0/1 in the file, booleans on the channel)
CAR_COMMAND_FLAGS = ("engaged", "accel_frame", "accel_clamped", "steering_frame",
                     "steering_clamped")
CAR_COMMANDS_SCHEMA = _object(
    "hil.CarCommands",
    "A chain run's car_commands.csv, one row per car-side cycle: the T/δ the gateway holds, "
    "what it asks of the car and what the car port sends after its limits (the car's units: "
    "m/s² for acceleration; the steering request in the car's own quantity, a Tesla's "
    "steering-wheel angle [deg], a Ford's curvature [1/m]), whether a command frame went out "
    "and whether the port clamped it; t_s = the controller's scenario time of the cycle",
    {"t_s": {"type": "number"}, "now_s": {"type": "number"},
     **{flag: {"type": "boolean"} for flag in CAR_COMMAND_FLAGS}},
    required=["t_s", "now_s", *CAR_COMMAND_FLAGS], additional=_NUMBER_OR_NULL)
RUN_INFO_SCHEMA = _object("hil.RunInfo", "run.json: what ran (scenario, controller, mode, bus, "
                          "clock, wall time)", {})
RUN_METRICS_SCHEMA = _object("hil.RunMetrics", "metrics.json: the indices (72) of the run, the "
                             "keys of hil sim", {})
VIEWER_STATS_SCHEMA = _object(
    "hil.ViewerStats", "Counters of the live Foxglove server: samples forwarded, samples "
    "refused per reason, derived messages",
    {"forwarded": {"type": "integer", "minimum": 0},
     "refused": {"type": "object", "additionalProperties": {"type": "integer", "minimum": 0}}},
    required=["forwarded", "refused"])


@functools.cache
def dbc_schema(message: str) -> dict[str, Any]:
    """Schema of ``can/<message>``: the fields of the codec's frame (SI units,
    ranges and enumerations from the DBC) + ``counter`` + ``bus_time_s``."""
    from hil.common.codec import Codec

    codec = Codec()
    spec = codec.spec(message)
    properties: dict[str, Any] = {
        "bus_time_s": {"type": "number", "description": "the frame's receive timestamp [s]"},
        "counter": {"type": "integer", "minimum": 0, "maximum": 15,
                    "description": "4-bit alive counter (DBC AliveCounter)"}}
    for field, signal, kind in spec.fields:
        unit = f" [{signal.unit}]" if signal.unit else ""
        entry: dict[str, Any] = {"description": f"DBC signal {signal.name}{unit}"}
        if kind in ("float", "angle"):
            low, high = codec.limits(message, field)
            entry.update(type="number", minimum=low, maximum=high)
        elif kind == "bool":
            entry["type"] = "boolean"
        elif kind == "choice":
            entry["enum"] = sorted((signal.choices or {}).values())
        else:  # count
            low, high = codec.limits(message, field)
            entry.update(type="integer", minimum=int(low), maximum=int(high))
        properties[field] = entry
    return _object(f"hil.dbc.{message}",
                   f"DBC message {message} (0x{spec.frame_id:03X}, message class "
                   f"{spec.message_class}) decoded by hil.common.codec", properties,
                   required=list(properties))


def log_entry(time_ns: int, level: str, message: str, name: str) -> dict[str, Any]:
    """A ``foxglove.Log`` message."""
    return {"timestamp": {"sec": time_ns // 1_000_000_000, "nsec": time_ns % 1_000_000_000},
            "level": LOG_LEVELS[level], "message": message, "name": name, "file": "", "line": 0}
