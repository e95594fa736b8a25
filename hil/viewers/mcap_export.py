"""A run folder (or a bare bus log) as an MCAP file for Foxglove.

    from hil.viewers.mcap_export import write_mcap
    summary = write_mcap("runs/round", "runs/round/run.mcap")
    write_mcap("runs/car/car_bus.log", "car.mcap", dbc="tesla_model3_party")

Channels (``/<prefix>/<vehicle>/<topic>``, JSON with JSON Schemas, see
:mod:`hil.viewers.schemas` and docs/viewers.md):

from the bus log of the project's link (any format ``can.LogReader`` reads), one pass:

* ``can/frames`` — every frame as recorded (error, remote and FD frames too);
* ``can/<Message>`` — the DBC signals of every frame the codec decodes;
* ``state``, ``command/traction``, ``command/steering``, ``heartbeat``,
  ``status``, ``busload``, ``bridge/undecodable`` — what the live bridge
  would publish for these frames (the same :class:`hil.telemetry.bridge.
  Bridge` decodes them), without the Zenoh envelope;

from the car's buses of a chain run (``car_bus.log``, ``adas_bus.log``; or a
bare log with ``dbc=``), decoded with the car's opendbc DBC (its name is in
the car's profile, :mod:`hil.vehicle.cars`) or the DBC given
(:mod:`hil.viewers.dbcdecode`):

* ``<bus>/frames`` — every frame as recorded (``message``: its name in that DBC);
* ``<bus>/<Message>`` — the physical values of every frame the DBC decodes
  (``<bus>``: the log's file stem, ``car_bus``, ``adas_bus``);

from the controller's files:

* ``controller/sample`` (samples.csv without internals),
  ``controller/internals`` (its ``internal.*`` columns, as the live sink
  publishes them), ``controller/reference`` (x_d, y_d, derivatives),
  ``controller/trigger`` (triggers.csv), ``run/summary`` (the live sink's
  indices, once, final), ``run/info`` (run.json), ``run/metrics``
  (metrics.json);
* ``car/truth`` (a chain run: truth.csv, and the error of the estimate in
  samples.csv at the same sample, as the live chain publishes it);
  ``car/commands`` (car_commands.csv: what the gateway asks of the car and
  what the car port sends after its limits, every car-side cycle);
* ``events`` — ``foxglove.Log`` (:mod:`hil.viewers.events`);

on the 3D panel, in Foxglove's well-known schemas (:mod:`hil.viewers.scene`):
``tf`` (``foxglove.FrameTransform`` world → vehicle), ``pose/estimate``,
``pose/truth``, ``pose/reference`` (``foxglove.PoseInFrame``) and ``scene``
(``foxglove.SceneUpdate``: the whole paths, once, at the start of the file).

Time: every message's log time is on the bus clock of the log (the car's
buses are recorded on the same clock as the link). In an embedded run that is
the simulated clock, and the controller's sample time ``t_s`` is on it too
(offset 0). In a chain run and a multi-process run the controller's rows are
placed by the first command frame (offset = its timestamp − the first
triggers.csv row's ``t_s``; every row of triggers.csv is one command frame).
The offset is in the file's ``export`` metadata. Timestamps become integer
nanoseconds exactly (the nearest nanosecond of the float).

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
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from hil.common.errors import InputError
from hil.telemetry.payloads import json_safe

from . import scene, schemas
from .dbcdecode import ForeignDbc, Undecodable, bus_topic, resolve_dbc
from .events import EventLog

logger = logging.getLogger(__name__)

DEFAULT_PREFIX = "hil"
DEFAULT_VEHICLE = "bench1"
DEFAULT_BITRATE = 500_000  # bit/s: the bus-load windows when the run names no bitrate

#: bridge topics written from the bus log (bridge/stats goes into the file's metadata)
BRIDGE_TOPICS = ("state", "command/traction", "command/steering", "heartbeat", "status",
                 "busload", "bridge/undecodable")
LINK_GROUP = "can"  # the channel group of the project's link (can/frames, can/<Message>)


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


def file_schema(topic: str, foreign: dict[str, ForeignDbc] | None = None) -> dict[str, Any]:
    """The schema of a channel of a file made from a run folder; ``foreign``:
    the channel groups decoded with another DBC than the project's."""
    group, _, rest = topic.partition("/")
    if rest == "frames" and (group == LINK_GROUP or group in (foreign or {})):
        return schemas.CAN_FRAME_SCHEMA
    if foreign and group in foreign:
        return foreign[group].schema(rest)
    if group == LINK_GROUP:
        return schemas.dbc_schema(rest)
    fixed = {"controller/sample": schemas.CONTROLLER_SAMPLE_SCHEMA,
             "controller/reference": schemas.REFERENCE_SCHEMA,
             "car/commands": schemas.CAR_COMMANDS_SCHEMA,
             "run/info": schemas.RUN_INFO_SCHEMA,
             "run/metrics": schemas.RUN_METRICS_SCHEMA}
    if topic in fixed:
        return fixed[topic]
    if topic in schemas.FOXGLOVE_TOPICS:
        return schemas.foxglove_topic_schema(topic)
    return schemas.telemetry_schema(topic, envelope=False)


class ChannelSet:
    """Foxglove channels of one context, made when first used (schema by topic)."""

    def __init__(self, context: Any, schema_for: Callable[[str], dict[str, Any]]) -> None:
        self.context = context
        self.schema_for = schema_for
        self.channels: dict[str, Any] = {}
        self.counts: dict[str, int] = {}

    def channel(self, name: str, topic: str, schema: dict[str, Any] | None = None) -> Any:
        """The channel ``name`` (made with ``schema``, else ``schema_for(topic)``,
        the first time)."""
        channel = self.channels.get(name)
        if channel is None:
            import foxglove

            channel = foxglove.Channel(name, schema=schema or self.schema_for(topic),
                                       context=self.context,
                                       metadata={"hil_topic": topic})
            self.channels[name] = channel
        return channel

    def log(self, name: str, topic: str, data: bytes, log_time_ns: int | None) -> None:
        self.channel(name, topic).log(data, log_time=log_time_ns)
        self.counts[name] = self.counts.get(name, 0) + 1

    def close_under(self, prefix: str) -> int:
        """Close (unadvertise) and forget every channel whose name starts with
        ``prefix``; returns how many."""
        names = [name for name in self.channels if name.startswith(prefix)]
        for name in names:
            channel = self.channels.pop(name)
            self.counts.pop(name, None)
            close = getattr(channel, "close", None)
            if close is not None:
                close()
        return len(names)


# ----------------------------------------------------------------------- run folder
def find_bus_log(run_dir: Path) -> Path | None:
    from hil.busload.report import BUS_LOG_NAMES

    for name in BUS_LOG_NAMES:
        if (run_dir / name).is_file():
            return run_dir / name
    return None


def _read_json(path: Path) -> dict[str, Any]:
    """A JSON object of the run folder (run.json, metrics.json)."""
    try:
        value = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError) as exc:
        raise ExportError(f"{path}: not readable JSON ({exc})") from None
    if not isinstance(value, dict):
        raise ExportError(f"{path}: not a JSON object (a {type(value).__name__})")
    return value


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


def read_truth(path: Path) -> list[dict[str, float]]:
    """truth.csv (a chain run) as rows of floats by column (errors name the line)."""
    from hil.common.runfolder import TRUTH_COLUMNS

    with open(path, newline="") as handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        if header is None or tuple(header[:len(TRUTH_COLUMNS)]) != TRUTH_COLUMNS:
            raise ExportError(f"{path}: not a truth.csv header ({', '.join(TRUTH_COLUMNS)})")
        rows = []
        for line, row in enumerate(reader, 2):
            if len(row) != len(header):
                raise ExportError(f"{path}:{line}: {len(row)} fields, the header has "
                                  f"{len(header)}")
            rows.append({name: _float(value, f"{path}:{line}")
                         for name, value in zip(header, row)})
    return rows


def read_car_commands(folder: Path, run_info: dict[str, Any],
                      notes: list[str]) -> list[dict[str, Any]]:
    """car_commands.csv (a chain run) as ``car/commands`` payloads, with the
    controller's ``t_s`` of each cycle (:func:`hil.common.runfolder.load_car_commands`);
    [] and a note when it cannot be placed in time."""
    from hil.common.runfolder import CAR_COMMAND_COLUMNS, load_car_commands

    try:
        time_scale = float(run_info.get("time_scale") or 1.0)
        data = load_car_commands(folder, time_scale=time_scale)
    except (OSError, ValueError, KeyError) as exc:
        notes.append(f"car_commands.csv not exported: {exc}")
        return []
    names = [name for name in ("t_s", *CAR_COMMAND_COLUMNS) if name in data]
    columns = [data[name].tolist() for name in names]
    rows = []
    for values in zip(*columns):
        row = dict(zip(names, values))
        for flag in schemas.CAR_COMMAND_FLAGS:
            if flag in row:
                row[flag] = bool(row[flag])
        rows.append(row)
    return rows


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
    from hil.common.codec import Codec

    codec = Codec()
    ids = {codec.frame_id("TractionCommand"), codec.frame_id("SteeringCommand")}
    from hil.busload.logfile import iter_log

    reader = iter_log(log)  # a damaged or cut log: one LogFileError, never a traceback
    try:
        for msg in reader:
            if msg.arbitration_id in ids and not msg.is_extended_id \
                    and not msg.is_error_frame and not msg.is_remote_frame:
                return float(msg.timestamp)
    finally:
        reader.close()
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


def frame_payload(msg: Any, codec: Any, name: str | None = None) -> dict[str, Any]:
    """A ``<bus>/frames`` payload; ``message`` is the frame's name in the
    project's DBC (``codec``), or ``name`` when ``codec`` is None."""
    data = bytes(msg.data or b"")
    arbitration_id = int(msg.arbitration_id)
    width = 8 if msg.is_extended_id else 3
    return {"timestamp_s": float(msg.timestamp), "arbitration_id": arbitration_id,
            "id_hex": f"0x{arbitration_id:0{width}X}", "is_extended": bool(msg.is_extended_id),
            "is_remote": bool(msg.is_remote_frame), "is_error": bool(msg.is_error_frame),
            "is_fd": bool(msg.is_fd), "dlc": int(msg.dlc), "data": list(data),
            "data_hex": data.hex(), "channel": None if msg.channel is None else str(msg.channel),
            "message": (name if codec is None
                        else None if msg.is_extended_id else codec.name_of(arbitration_id))}


class _Reader:
    """The frames of a log (``can.LogReader`` through
    :func:`hil.busload.logfile.iter_log`), stopped however the iteration ends."""

    def __init__(self, log: Path) -> None:
        from hil.busload.logfile import iter_log

        self.log = log
        # checked first (a cut log is refused); any parser failure on damaged bytes
        # (a BLF container's zlib.error, ...) is one LogFileError naming the file
        self.reader = iter_log(log)

    def __iter__(self) -> Iterator[Any]:
        try:
            for msg in self.reader:
                if msg.timestamp is None:
                    raise ExportError(f"{self.log}: a frame without a timestamp")
                yield msg
        finally:
            self.reader.close()


@dataclass
class BusExport:
    """One bus log of the export: its channel group and how it is decoded."""

    log: Path
    group: str  # channel group: "can" (the project's link), "car_bus", "adas_bus" ...
    table: ForeignDbc | None  # None: frames only (no DBC for it)
    frames: int = 0
    decoded: int = 0
    undecodable_by_reason: dict[str, int] = field(default_factory=dict)

    def describe(self) -> dict[str, Any]:
        return {"log": self.log.name,
                "dbc": "project" if self.group == LINK_GROUP and self.table is None
                else (self.table.origin if self.table is not None else None),
                "parser": self.table.parser if self.table is not None else None,
                "frames": self.frames, "decoded": self.decoded,
                "undecodable_by_reason": dict(self.undecodable_by_reason)}


def foreign_bus_messages(bus: BusExport) -> Iterator[tuple[str, float, dict[str, Any]]]:
    """(topic, time_s, payload) of a log decoded with another DBC: every frame
    on ``<group>/frames``, the physical values on ``<group>/<Message>``;
    frames the DBC does not decode are counted per reason (the raw frame is
    still written)."""
    table = bus.table
    for msg in _Reader(bus.log):
        t = float(msg.timestamp)
        bus.frames += 1
        info = table.message(msg) if table is not None else None
        yield (f"{bus.group}/frames", t,
               frame_payload(msg, None, info.name if info is not None else None))
        if table is None:
            continue
        try:
            info, values = table.decode(msg)
        except Undecodable as exc:
            bus.undecodable_by_reason[exc.reason] = bus.undecodable_by_reason.get(exc.reason,
                                                                                  0) + 1
            continue
        bus.decoded += 1
        yield f"{bus.group}/{info.name}", t, {"bus_time_s": t, **values}


def bus_messages(log: Path, codec: Any, bitrate: int, bridge_stats: dict[str, Any]
                 ) -> Iterator[tuple[str, float, dict[str, Any]]]:
    """(topic, time_s, payload) of the bus log: raw frames, DBC signals, the
    bridge's topics. ``bridge_stats`` is filled with the bridge's counters."""
    from hil.common.codec import FrameError
    from hil.telemetry.bridge import Bridge

    collected = _Collected()
    bridge = Bridge(collected, codec, bitrate=bitrate)  # type: ignore[arg-type]

    def drain() -> Iterator[tuple[str, float, dict[str, Any]]]:
        for topic, payload in collected.out:
            yield topic, float(payload["end_s"] if topic == "busload"
                               else payload["bus_time_s"]), payload
        collected.out.clear()

    for msg in _Reader(log):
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
    bridge.flush_busload()
    yield from drain()
    bridge_stats.update(bridge.stats())


# ----------------------------------------------------------------------- buses
def car_table(car: Any, notes: list[str]) -> ForeignDbc | None:
    """The opendbc DBC of the car a chain run drove (its profile names it);
    None (frames only, with a note) when it cannot be read here."""
    from hil.vehicle.cars import get_profile

    try:
        name = get_profile(str(car)).dbc
    except KeyError:
        notes.append(f"car {car!r} has no profile here: its buses are exported as frames only "
                     "(give their DBC with --dbc)")
        return None
    try:
        return resolve_dbc(name)
    except InputError as exc:
        notes.append(f"car buses exported as frames only: {exc}")
        return None


def plan_buses(source: Path, folder: Path | None, log: Path | None, run_info: dict[str, Any],
               dbc: str | Path | None, notes: list[str]) -> list[BusExport]:
    """The logs to export and their tables (see :func:`write_mcap`)."""
    from hil.common.runfolder import CAR_LOGS, RUN_INFO

    car_names = {f"{name}.log" for name in CAR_LOGS.values()}
    if folder is None:  # a bare log
        assert log is not None
        if dbc is not None:
            table = resolve_dbc(dbc)  # None: the project's DBC
            return [BusExport(log, LINK_GROUP, None) if table is None
                    else BusExport(log, bus_topic(log), table)]
        car = None
        if log.name in car_names and (log.parent / RUN_INFO).is_file():
            info = _read_json(log.parent / RUN_INFO)
            car = info.get("car") if isinstance(info, dict) else None
        if not car:
            return [BusExport(log, LINK_GROUP, None)]
        table = car_table(car, notes)
        if table is not None:
            notes.append(f"{log.name}: decoded with {car}'s DBC {table.label} (run.json "
                         "beside it); --dbc chooses another")
        return [BusExport(log, bus_topic(log), table)]
    buses = [BusExport(log, LINK_GROUP, None)] if log is not None else []
    car_logs = [folder / name for name in sorted(car_names) if (folder / name).is_file()]
    if not car_logs:
        if dbc is not None:
            raise ExportError(f"--dbc applies to a bus log or to the car buses of a chain run "
                              f"(hil run --car); {source} has neither")
        return buses
    if dbc is not None:
        table = resolve_dbc(dbc)
        if table is None:
            raise ExportError("--dbc: the car buses of a chain run speak the car's DBC, not "
                              "the project's")
    else:
        car = run_info.get("car")
        table = car_table(car, notes) if car else None
        if not car:
            notes.append("car bus logs without a car in run.json: frames only (give their DBC "
                         "with --dbc)")
    return buses + [BusExport(path, bus_topic(path), table) for path in car_logs]


# ----------------------------------------------------------------------- writer
@dataclass
class ExportSummary:
    path: Path
    messages: int
    by_topic: dict[str, int]
    time_offset_s: float
    bus_log: str | None
    notes: list[str] = field(default_factory=list)
    buses: dict[str, dict[str, Any]] = field(default_factory=dict)  # group -> BusExport info


def write_mcap(run_dir: str | Path, path: str | Path, *, prefix: str = DEFAULT_PREFIX,
               vehicle: str = DEFAULT_VEHICLE, bitrate: int | None = None,
               dbc: str | Path | None = None) -> ExportSummary:
    """Write the MCAP file of ``run_dir`` (a run folder, or a bus log file).

    ``dbc`` (``--dbc``: a project DBC name, an opendbc DBC name or a .dbc
    file, :func:`hil.viewers.dbcdecode.resolve_dbc`) decodes a bare log, or
    the car buses of a chain run instead of the car's own DBC. A bare
    ``car_bus.log`` / ``adas_bus.log`` beside its chain run's run.json is
    decoded with that car's DBC."""
    import foxglove
    from foxglove.mcap import MCAPWriteOptions

    from hil.common.codec import Codec
    from hil.common.runfolder import CAR_COMMANDS, TRUTH
    from hil.telemetry.keys import check_chunks
    from hil.telemetry.payloads import truth_payload
    from hil.telemetry.sink import RunSummary

    check_chunks(prefix, "prefix", allow_slash=True)
    check_chunks(vehicle, "vehicle id", allow_slash=False)
    source = Path(run_dir)
    notes: list[str] = []
    folder: Path | None
    log: Path | None
    if source.is_file():
        folder, log = None, source
    elif source.is_dir():
        folder, log = source, find_bus_log(source)
        if log is None:
            notes.append("no bus log: no CAN channels")
    else:
        raise ExportError("no such run folder or bus log")

    def optional(name: str, wanted: bool = True) -> Path | None:
        if folder is None or not (folder / name).is_file():
            if folder is not None and wanted:
                notes.append(f"no {name}")
            return None
        return folder / name

    info_path, metrics_path = optional("run.json"), optional("metrics.json")
    samples_path, triggers_path = optional("samples.csv"), optional("triggers.csv")
    run_info = _read_json(info_path) if info_path else {}
    if not isinstance(run_info, dict):
        raise ExportError(f"{info_path}: not a JSON object")
    truth_path = optional(TRUTH, wanted=bool(run_info.get("car")))
    metrics = _read_json(metrics_path) if metrics_path else None
    header, rows = read_samples(samples_path) if samples_path else ([], [])
    triggers = read_triggers(triggers_path) if triggers_path else []
    truth = read_truth(truth_path) if truth_path else []
    commands_path = optional(CAR_COMMANDS, wanted=bool(run_info.get("car")))
    commands = read_car_commands(folder, run_info, notes) if commands_path and folder else []
    if truth and rows and len(truth) != len(rows):
        raise ExportError(f"{truth_path}: {len(truth)} rows, samples.csv has {len(rows)}")
    buses = plan_buses(source, folder, log, run_info, dbc, notes)
    link = next((b for b in buses if b.group == LINK_GROUP), None)
    foreign = {b.group: b.table for b in buses if b.table is not None}
    if bitrate is None:
        bus = run_info.get("bus")
        bitrate = int((bus if isinstance(bus, dict) else {}).get("bitrate") or DEFAULT_BITRATE)

    # a run on the simulated clock states its log's epoch offset (run.json)
    offset = float(run_info.get("log_time_offset_s") or 0.0)
    if run_info.get("mode") != "embedded" and link is not None and triggers:
        first = first_command_time(link.log)
        if first is not None:
            offset = first - triggers[0]["t_s"]
    codec = Codec()
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    partial = target.with_name(target.name + ".partial")
    context = foxglove.Context()
    writer = foxglove.open_mcap(partial, allow_overwrite=True, context=context,
                                writer_options=MCAPWriteOptions(compression_threads=0))
    channels = ChannelSet(context, lambda topic: file_schema(topic, foreign))
    events = EventLog()
    summary = RunSummary()
    bridge_stats: dict[str, Any] = {}
    times: list[float] = []
    paths: dict[str, list[tuple[float, float]]] = {name: [] for name in scene.PATHS}

    def log_message(topic: str, log_time: int, payload: dict[str, Any]) -> None:
        channels.log(schemas.channel_topic(prefix, vehicle, topic), topic, encode(payload),
                     log_time)

    def put(topic: str, t_s: float, payload: dict[str, Any]) -> None:
        log_time = time_ns(t_s)
        log_message(topic, log_time, payload)
        for entry in events.events(topic, payload, log_time):
            log_message("events", log_time, entry)
        if topic in scene.PATH_OF_TOPIC:  # state, car/truth, controller/reference
            for derived, message in scene.derive(topic, payload, log_time):
                log_message(derived, log_time, message)
            planar = scene.planar_pose(topic, payload)
            if planar is not None:
                paths[scene.PATH_OF_TOPIC[topic]].append(planar[:2])

    try:
        for bus in buses:
            messages = (bus_messages(bus.log, codec, bitrate, bridge_stats)
                        if bus.group == LINK_GROUP else foreign_bus_messages(bus))
            first_s: float | None = None
            for topic, t_s, payload in messages:
                put(topic, t_s, payload)
                if first_s is None:
                    first_s = t_s
                if bus.group == LINK_GROUP and topic == "can/frames":
                    bus.frames += 1
            if first_s is not None:
                times.append(first_s)
            if bus.group == LINK_GROUP:
                bus.decoded = int(bridge_stats.get("decoded", 0))
                bus.undecodable_by_reason = dict(bridge_stats.get("undecodable_by_reason", {}))
            elif bus.table is not None and bus.undecodable_by_reason:
                notes.append(f"{bus.log.name}: {bus.frames} frames, {bus.decoded} decoded with "
                             f"{bus.table.label}, not decoded: {bus.undecodable_by_reason}")
        t_index = header.index("t_s") if header else 0
        for k, row in enumerate(rows):
            sample, internals, reference = sample_payloads(header, row)
            t_s = sample["t_s"] + offset
            put("controller/sample", t_s, sample)
            put("controller/internals", t_s, internals)
            put("controller/reference", t_s, reference)
            summary.add_internals(json_safe(internals))
            if truth:
                put("car/truth", t_s, _truth_of(truth[k], sample, truth_path, k, truth_payload))
        if truth and not rows:
            for k, row_truth in enumerate(truth):
                put("car/truth", row_truth["t_s"] + offset,
                    _truth_of(row_truth, {}, truth_path, k, truth_payload))
        for command in commands:
            put("car/commands", command["t_s"] + offset, command)
        for trigger in triggers:
            put("controller/trigger", trigger["t_s"] + offset, trigger)
            if trigger["kind"] == "trigger":  # the live sink publishes trigger events only
                summary.add_trigger(json_safe(trigger))
        start_s = min([*times, *(r[t_index] + offset for r in rows[:1])], default=0.0)
        end_s = max([start_s, *(r[t_index] + offset for r in rows[-1:])])
        if rows:
            summary.final = True
            put("run/summary", end_s, summary.as_dict())
        if run_info:
            put("run/info", start_s, run_info)
        if metrics is not None:
            put("run/metrics", end_s, metrics)
        if any(paths.values()):  # the whole paths, once, at the start (see hil.viewers.scene)
            log_message("scene", time_ns(start_s), scene.path_scene(time_ns(start_s), paths))
        export = {"source": str(source), "bus_log": link.log.name if link else "",
                  "time_offset_s": repr(offset), "bitrate": str(bitrate),
                  "prefix": prefix, "vehicle": vehicle,
                  "bridge_stats": json.dumps(json_safe(bridge_stats)),
                  "buses": json.dumps({b.group: b.describe() for b in buses}),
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
                         link.log.name if link else (buses[0].log.name if buses else None),
                         notes, {b.group: b.describe() for b in buses})


def _truth_of(row: dict[str, float], sample: dict[str, Any], path: Path | None, k: int,
              truth_payload: Callable[..., dict[str, Any]]) -> dict[str, Any]:
    """``car/truth`` of truth.csv's row k and samples.csv's row k (same t_s)."""
    if sample and sample["t_s"] != row["t_s"]:
        raise ExportError(f"{path}:{k + 2}: t_s {row['t_s']!r}, samples.csv's row has "
                          f"{sample['t_s']!r}")
    estimate = {name: (math.nan if sample.get(name) is None else sample[name])
                for name in ("x_m", "y_m", "psi_rad", "u_mps", "v_mps", "r_radps")}
    return truth_payload(row, estimate)


def export_run(run_dir: str | Path, path: str | Path, *, prefix: str = DEFAULT_PREFIX,
               vehicle: str = DEFAULT_VEHICLE, bitrate: int | None = None,
               dbc: str | Path | None = None, label: str = "hil export",
               out: TextIO | None = None, err: TextIO | None = None) -> int:
    """:func:`write_mcap` for a command line: one line of result (or of error),
    notes on ``err``; returns 0 (written), 1 (could not write), 2 (bad input)."""
    out = out or sys.stdout
    err = err or sys.stderr
    try:
        summary = write_mcap(run_dir, path, prefix=prefix, vehicle=vehicle, bitrate=bitrate,
                             dbc=dbc)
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
    logs = ", ".join(f"{info['log']}" + (f" ({info['dbc']})" if group != LINK_GROUP else "")
                     for group, info in summary.buses.items()) or "-"
    print(f"wrote {summary.path}: {summary.messages} messages on {len(summary.by_topic)} "
          f"channels (bus log {logs}, time offset {summary.time_offset_s} s)", file=out)
    return 0
