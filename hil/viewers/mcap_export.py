"""A run folder (or a bare bus log) as an MCAP file for Foxglove.

    from hil.viewers.mcap_export import write_mcap
    summary = write_mcap("runs/round", "runs/round/run.mcap")

Channels (``/<prefix>/<vehicle>/<topic>``, JSON with JSON Schemas, see
:mod:`hil.viewers.schemas` and docs/viewers.md):

from the bus log (any format ``can.LogReader`` reads), one pass:

* ``can/frames`` — every frame as recorded (error, remote and FD frames too);
* ``can/<Message>`` — the DBC signals of every frame the codec decodes;
* ``state``, ``command/traction``, ``command/steering``, ``heartbeat``,
  ``status``, ``busload``, ``bridge/undecodable`` — what the live bridge
  would publish for these frames (the same :class:`hil.telemetry.bridge.
  Bridge` decodes them), without the Zenoh envelope;

from the controller's files:

* ``controller/sample`` (samples.csv without internals),
  ``controller/internals`` (its ``internal.*`` columns, as the live sink
  publishes them), ``controller/reference`` (x_d, y_d, derivatives),
  ``controller/trigger`` (triggers.csv), ``run/summary`` (the live sink's
  indices, once, final), ``run/info`` (run.json), ``run/metrics``
  (metrics.json);
* ``events`` — ``foxglove.Log`` (:mod:`hil.viewers.events`).

Time: every message's log time is on the bus clock of the log. In an
embedded run that is the simulated clock, and the controller's sample time
``t_s`` is on it too (offset 0). In a multi-process run the bus clock is the
wall clock: the controller's rows are placed by the first command frame
(offset = its timestamp − the first triggers.csv row's ``t_s``; every row of
triggers.csv is one command frame). The offset is in the file's ``export``
metadata. Timestamps become integer nanoseconds exactly (the nearest
nanosecond of the float).

Written with foxglove-sdk's MCAP writer into ``FILE.partial``, renamed to
``FILE`` when complete: a failed export leaves no truncated file.
"""
from __future__ import annotations

import csv
import json
import logging
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, TextIO

from hil.telemetry.payloads import json_safe

from . import schemas
from .events import EventLog
from hil.common.errors import InputError

logger = logging.getLogger(__name__)

DEFAULT_PREFIX = "hil"
DEFAULT_VEHICLE = "bench1"
DEFAULT_BITRATE = 500_000  # bit/s: the bus-load windows when the run names no bitrate

#: bridge topics written from the bus log (bridge/stats goes into the file's metadata)
BRIDGE_TOPICS = ("state", "command/traction", "command/steering", "heartbeat", "status",
                 "busload", "bridge/undecodable")


class ExportError(InputError):
    """The run folder cannot be exported (clear one-line message)."""


def time_ns(t_s: float) -> int:
    """The nearest integer nanosecond of a float time (exact: whole seconds and
    the fraction are converted apart, so 1.8e9 s keeps its sub-µs digits)."""
    if not math.isfinite(t_s) or t_s < 0:
        raise ExportError(f"timestamp {t_s!r} cannot be an MCAP log time (needs >= 0)")
    seconds = math.floor(t_s)
    return seconds * 1_000_000_000 + round((t_s - seconds) * 1e9)


def encode(payload: dict[str, Any]) -> bytes:
    """Compact JSON; non-finite floats become null (as the live publisher sends them)."""
    try:  # most payloads hold no NaN: skip the recursive copy (most of the export's time)
        return json.dumps(payload, allow_nan=False, separators=(",", ":")).encode()
    except (ValueError, TypeError):
        return json.dumps(json_safe(payload), allow_nan=False, separators=(",", ":")).encode()


def file_schema(topic: str) -> dict[str, Any]:
    """The schema of a channel of a file made from a run folder."""
    if topic == "can/frames":
        return schemas.CAN_FRAME_SCHEMA
    if topic.startswith("can/"):
        return schemas.dbc_schema(topic[len("can/"):])
    fixed = {"controller/sample": schemas.CONTROLLER_SAMPLE_SCHEMA,
             "controller/reference": schemas.REFERENCE_SCHEMA,
             "events": schemas.FOXGLOVE_LOG_SCHEMA,
             "run/info": schemas.RUN_INFO_SCHEMA,
             "run/metrics": schemas.RUN_METRICS_SCHEMA}
    if topic in fixed:
        return fixed[topic]
    return schemas.telemetry_schema(topic, envelope=False)


class ChannelSet:
    """Foxglove channels of one context, made when first used (schema by topic)."""

    def __init__(self, context: Any, schema_for: Callable[[str], dict[str, Any]]) -> None:
        self.context = context
        self.schema_for = schema_for
        self.channels: dict[str, Any] = {}
        self.counts: dict[str, int] = {}

    def channel(self, name: str, topic: str) -> Any:
        channel = self.channels.get(name)
        if channel is None:
            import foxglove

            channel = foxglove.Channel(name, schema=self.schema_for(topic), context=self.context,
                                       metadata={"hil_topic": topic})
            self.channels[name] = channel
        return channel

    def log(self, name: str, topic: str, data: bytes, log_time_ns: int | None) -> None:
        self.channel(name, topic).log(data, log_time=log_time_ns)
        self.counts[name] = self.counts.get(name, 0) + 1


# ----------------------------------------------------------------------- run folder
def find_bus_log(run_dir: Path) -> Path | None:
    from hil.busload.report import BUS_LOG_NAMES

    for name in BUS_LOG_NAMES:
        if (run_dir / name).is_file():
            return run_dir / name
    return None


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ExportError(f"{path}: not readable JSON ({exc})") from None


def _float(text: str, where: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ExportError(f"{where}: {text!r} is not a number") from None


def read_samples(path: Path) -> tuple[list[str], list[list[float]]]:
    """samples.csv: the header and every row as floats (errors name the line)."""
    with open(path, newline="") as handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        if not header or "t_s" not in header or "sample" not in header:
            raise ExportError(f"{path}: no samples.csv header with t_s and sample")
        rows = []
        for line, row in enumerate(reader, 2):
            if len(row) != len(header):
                raise ExportError(f"{path}:{line}: {len(row)} fields, the header has "
                                  f"{len(header)}")
            rows.append([_float(value, f"{path}:{line}") for value in row])
    return header, rows


def read_triggers(path: Path) -> list[dict[str, Any]]:
    """triggers.csv rows as the live sink's ``controller/trigger`` payloads (+ kind)."""
    events = []
    with open(path, newline="") as handle:
        for line, row in enumerate(csv.DictReader(handle), 2):
            where = f"{path}:{line}"
            try:
                events.append({"t_s": _float(row["t_s"], where), "command": row["command"],
                               "value": _float(row["value"], where),
                               "law_value": _float(row["law_value"], where),
                               "inter_event_s": _float(row["inter_event_s"], where),
                               "counter": int(row["counter"]), "kind": row["kind"]})
            except (KeyError, TypeError, ValueError) as exc:
                if isinstance(exc, ExportError):
                    raise
                raise ExportError(f"{where}: not a triggers.csv row ({exc!r})") from None
    return events


def sample_payloads(header: list[str], row: list[float]
                    ) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """One samples.csv row as (controller/sample, controller/internals,
    controller/reference)."""
    sample: dict[str, Any] = {}
    internals: dict[str, Any] = {"t_s": row[header.index("t_s")]}
    for name, value in zip(header, row):
        if name.startswith("internal."):
            internals[name[len("internal."):]] = value
        elif name == "sample":
            sample[name] = int(value)
        elif name.endswith("_sent"):
            sample[name] = bool(value)
        else:
            sample[name] = value
    reference = {"t_s": sample["t_s"], **{name: sample.get(name, math.nan)
                                          for name in schemas.REFERENCE_FIELDS}}
    return sample, internals, reference


def first_command_time(log: Path) -> float | None:
    """Timestamp of the first TractionCommand/SteeringCommand frame of the log."""
    import can

    from hil.common.codec import Codec

    codec = Codec()
    ids = {codec.frame_id("TractionCommand"), codec.frame_id("SteeringCommand")}
    reader = can.LogReader(str(log))
    try:
        for msg in reader:
            if msg.arbitration_id in ids and not msg.is_extended_id \
                    and not msg.is_error_frame and not msg.is_remote_frame:
                return float(msg.timestamp)
    finally:
        stop = getattr(reader, "stop", None)
        if stop is not None:
            stop()
    return None


# ----------------------------------------------------------------------- frames
class _Collected:
    """The publisher side of :class:`hil.telemetry.bridge.Bridge`, in memory:
    what the bridge submits is collected, its periodic/query hooks are unused."""

    def __init__(self) -> None:
        self.out: list[tuple[str, dict[str, Any]]] = []

    def submit(self, topic: str, payload: dict[str, Any]) -> bool:
        self.out.append((topic, payload))
        return True

    def add_periodic(self, *_: Any, **__: Any) -> None:
        return None

    def add_query_handler(self, *_: Any, **__: Any) -> None:
        return None

    def stats(self) -> dict[str, Any]:
        return {}


def frame_payload(msg: Any, codec: Any) -> dict[str, Any]:
    data = bytes(msg.data or b"")
    arbitration_id = int(msg.arbitration_id)
    width = 8 if msg.is_extended_id else 3
    return {"timestamp_s": float(msg.timestamp), "arbitration_id": arbitration_id,
            "id_hex": f"0x{arbitration_id:0{width}X}", "is_extended": bool(msg.is_extended_id),
            "is_remote": bool(msg.is_remote_frame), "is_error": bool(msg.is_error_frame),
            "is_fd": bool(msg.is_fd), "dlc": int(msg.dlc), "data": list(data),
            "data_hex": data.hex(), "channel": None if msg.channel is None else str(msg.channel),
            "message": None if msg.is_extended_id else codec.name_of(arbitration_id)}


def bus_messages(log: Path, codec: Any, bitrate: int, bridge_stats: dict[str, Any]
                 ) -> Iterator[tuple[str, float, dict[str, Any]]]:
    """(topic, time_s, payload) of the bus log: raw frames, DBC signals, the
    bridge's topics. ``bridge_stats`` is filled with the bridge's counters."""
    import can

    from hil.common.codec import FrameError
    from hil.telemetry.bridge import Bridge

    collected = _Collected()
    bridge = Bridge(collected, codec, bitrate=bitrate)  # type: ignore[arg-type]

    def drain() -> Iterator[tuple[str, float, dict[str, Any]]]:
        for topic, payload in collected.out:
            yield topic, float(payload["end_s"] if topic == "busload"
                               else payload["bus_time_s"]), payload
        collected.out.clear()

    reader = can.LogReader(str(log))
    try:
        for msg in reader:
            if msg.timestamp is None:
                raise ExportError(f"{log}: a frame without a timestamp")
            t = float(msg.timestamp)
            yield "can/frames", t, frame_payload(msg, codec)
            try:
                frame = codec.decode(msg)
            except FrameError:
                frame = None  # the bridge publishes it on bridge/undecodable
            except Exception:  # noqa: BLE001 - a codec bug must not stop the export
                logger.exception("codec failed on a frame at %s s", t)
                frame = None
            if frame is not None:
                yield (f"can/{codec.name_of_frame(frame)}", t,
                       {"bus_time_s": t, **frame._asdict()})
            bridge.handle(msg)
            yield from drain()
    finally:
        stop = getattr(reader, "stop", None)
        if stop is not None:
            stop()
    bridge.flush_busload()
    yield from drain()
    bridge_stats.update(bridge.stats())


# ----------------------------------------------------------------------- writer
@dataclass
class ExportSummary:
    path: Path
    messages: int
    by_topic: dict[str, int]
    time_offset_s: float
    bus_log: str | None
    notes: list[str] = field(default_factory=list)


def write_mcap(run_dir: str | Path, path: str | Path, *, prefix: str = DEFAULT_PREFIX,
               vehicle: str = DEFAULT_VEHICLE, bitrate: int | None = None) -> ExportSummary:
    """Write the MCAP file of ``run_dir`` (a run folder, or a bus log file)."""
    import foxglove
    from foxglove.mcap import MCAPWriteOptions

    from hil.common.codec import Codec
    from hil.telemetry.keys import check_chunks
    from hil.telemetry.sink import RunSummary

    check_chunks(prefix, "prefix", allow_slash=True)
    check_chunks(vehicle, "vehicle id", allow_slash=False)
    source = Path(run_dir)
    notes: list[str] = []
    if source.is_file():
        folder, log = None, source
    elif source.is_dir():
        folder, log = source, find_bus_log(source)
        if log is None:
            notes.append("no bus log: no CAN channels")
    else:
        raise ExportError("no such run folder or bus log")

    def optional(name: str) -> Path | None:
        if folder is None or not (folder / name).is_file():
            if folder is not None:
                notes.append(f"no {name}")
            return None
        return folder / name

    info_path, metrics_path = optional("run.json"), optional("metrics.json")
    samples_path, triggers_path = optional("samples.csv"), optional("triggers.csv")
    run_info = _read_json(info_path) if info_path else {}
    metrics = _read_json(metrics_path) if metrics_path else None
    header, rows = read_samples(samples_path) if samples_path else ([], [])
    triggers = read_triggers(triggers_path) if triggers_path else []
    if bitrate is None:
        bus = run_info.get("bus") if isinstance(run_info, dict) else None
        bitrate = int((bus or {}).get("bitrate") or DEFAULT_BITRATE)

    offset = 0.0
    if run_info.get("mode") != "embedded" and log is not None and triggers:
        first = first_command_time(log)
        if first is not None:
            offset = first - triggers[0]["t_s"]
    codec = Codec()
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    partial = target.with_name(target.name + ".partial")
    context = foxglove.Context()
    writer = foxglove.open_mcap(partial, allow_overwrite=True, context=context,
                                writer_options=MCAPWriteOptions(compression_threads=0))
    channels = ChannelSet(context, file_schema)
    events = EventLog()
    summary = RunSummary()
    bridge_stats: dict[str, Any] = {}
    times: list[float] = []

    def put(topic: str, t_s: float, payload: dict[str, Any]) -> None:
        log_time = time_ns(t_s)
        channels.log(schemas.channel_topic(prefix, vehicle, topic), topic, encode(payload),
                     log_time)
        for entry in events.events(topic, payload, log_time):
            channels.log(schemas.channel_topic(prefix, vehicle, "events"), "events",
                         encode(entry), log_time)

    try:
        if log is not None:
            for topic, t_s, payload in bus_messages(log, codec, bitrate, bridge_stats):
                put(topic, t_s, payload)
                if not times:
                    times.append(t_s)
        for row in rows:
            sample, internals, reference = sample_payloads(header, row)
            t_s = sample["t_s"] + offset
            put("controller/sample", t_s, sample)
            put("controller/internals", t_s, internals)
            put("controller/reference", t_s, reference)
            summary.add_internals(json_safe(internals))
        for trigger in triggers:
            put("controller/trigger", trigger["t_s"] + offset, trigger)
            if trigger["kind"] == "trigger":  # the live sink publishes trigger events only
                summary.add_trigger(json_safe(trigger))
        start_s = min([*times[:1], *(r[header.index("t_s")] + offset for r in rows[:1])],
                      default=0.0)
        end_s = max([start_s, *(r[header.index("t_s")] + offset for r in rows[-1:])])
        if rows:
            summary.final = True
            put("run/summary", end_s, summary.as_dict())
        if run_info:
            put("run/info", start_s, run_info)
        if metrics is not None:
            put("run/metrics", end_s, metrics)
        export = {"source": str(source), "bus_log": log.name if log else "",
                  "time_offset_s": repr(offset), "bitrate": str(bitrate),
                  "prefix": prefix, "vehicle": vehicle,
                  "bridge_stats": json.dumps(json_safe(bridge_stats)),
                  "notes": "; ".join(notes)}
        writer.write_metadata("export", export)
        if run_info:
            writer.write_metadata("run", {str(k): v if isinstance(v, str) else json.dumps(
                json_safe(v)) for k, v in run_info.items()})
        writer.close()
    except BaseException:
        try:
            writer.close()
        finally:
            partial.unlink(missing_ok=True)
        raise
    os.replace(partial, target)
    return ExportSummary(target, sum(channels.counts.values()), dict(channels.counts), offset,
                         log.name if log else None, notes)


def export_run(run_dir: str | Path, path: str | Path, *, prefix: str = DEFAULT_PREFIX,
               vehicle: str = DEFAULT_VEHICLE, bitrate: int | None = None,
               label: str = "hil export", out: TextIO | None = None,
               err: TextIO | None = None) -> int:
    """:func:`write_mcap` for a command line: one line of result (or of error),
    notes on ``err``; returns 0 (written), 1 (could not write), 2 (bad input)."""
    out = out or sys.stdout
    err = err or sys.stderr
    try:
        summary = write_mcap(run_dir, path, prefix=prefix, vehicle=vehicle, bitrate=bitrate)
    except ImportError as exc:  # foxglove-sdk not installed
        print(f"{label}: MCAP export needs the viewers extra (pip install "
              f"'hil-can-stack[viewers]'): {exc}", file=err)
        return 2
    except ValueError as exc:  # ExportError, a bad prefix/vehicle, a log python-can refuses
        print(f"{label}: MCAP export of {run_dir}: {exc}", file=err)
        return 2
    except OSError as exc:
        print(f"{label}: MCAP export: {exc}", file=err)
        return 1
    for note in summary.notes:
        print(f"{label}: note: {note}", file=err)
    print(f"wrote {summary.path}: {summary.messages} messages on {len(summary.by_topic)} "
          f"channels (bus log {summary.bus_log or '-'}, time offset {summary.time_offset_s} s)",
          file=out)
    return 0
