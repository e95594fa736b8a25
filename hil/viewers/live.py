"""Live Foxglove view: a Foxglove WebSocket server fed by the Zenoh key space.

    hil foxglove                       # ws://127.0.0.1:8765, hil/bench1/**
    hil foxglove --vehicle bench2 --connect tcp/HOST:7447
    hil foxglove --all-vehicles        # every bench under hil/**

Zenoh side: one client session (``hil.telemetry.config``: multicast
scouting off, loopback endpoints unless told), a subscriber on
``<prefix>/<vehicle>/**`` (or ``<prefix>/*/**`` for every vehicle) and, once connected, a
``get`` of the latest values (run metadata, status ...). A session that
finds no router retries every second, as ``hil monitor`` does; it runs
anywhere the monitor runs.

Every Zenoh sample is checked by :class:`SampleValidator` before it is
forwarded: a plain key ``<prefix>/<vehicle>/<topic>`` of a topic the
telemetry schema defines, at most ``MAX_PAYLOAD_BYTES``, strict JSON (UTF-8;
no NaN/Infinity tokens, no number that overflows a double), a JSON object,
valid against the topic's schema. A sample
that fails is counted under its reason (:data:`REFUSAL_REASONS`) and
dropped; the server never raises for a sample. Accepted samples are
forwarded byte for byte on ``/<prefix>/<vehicle>/<topic>`` (JSON, with the
topic's schema, envelope included).

Derived channels per vehicle (the MCAP export writes the same ones):

* ``events`` (``foxglove.Log``, :class:`hil.viewers.events.EventLog`);
* ``controller/reference``: x_d, y_d and derivatives at every
  ``controller/internals.t_s``, from the scenario named by ``run/metadata``
  evaluated with the same function the controller uses (built-in scenarios
  only: a CSV path named by a remote sample is never opened);
* the 3D panel's (:mod:`hil.viewers.scene`, Foxglove's own schemas):
  ``tf`` and ``pose/estimate`` from ``state``, ``pose/truth`` from
  ``car/truth`` (a chain run), ``pose/reference`` from the derived
  reference, and ``scene``: the trails so far (bounded per vehicle, at most
  one update a second, and the last stretch on the server's 1 s timer);

and ``/viewer/stats`` (the counters, every second).

With one vehicle, its channels are made (advertised) at start, before any
sample, so a client subscribes before the bench runs and misses nothing.
For every vehicle, a channel is made with its first sample; foxglove-sdk
0.30 then races: a client that subscribes at once to a just-advertised
channel is refused ("unknown channel") about once in 100 (measured with a
loop of 200 new channels), and has to subscribe again.

The server speaks the Foxglove WebSocket protocol under its current
subprotocol name ``foxglove.sdk.v1`` (foxglove-sdk); a client that offers
only the former name ``foxglove.websocket.v1`` (the same protocol; older
Foxglove Studio and Lichtblick releases) is refused by foxglove-sdk with HTTP
400, and the server logs why (:class:`HandshakeExplainer`: foxglove-sdk's own
line says only "handshake failed").

The split: :class:`SampleValidator` and :class:`LiveForwarder` are pure
apart from the channel set they log to (a fake in the unit tests);
:class:`LiveServer` is the shell (WebSocket server, Zenoh thread).
"""
from __future__ import annotations

import functools
import itertools
import json
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

from hil.common.errors import UsageError
from hil.telemetry.config import ZenohOptions, build_config, describe
from hil.telemetry.keys import DEFAULT_PREFIX, check_chunks, split_key
from hil.telemetry.schema import definition as schema_definition
from hil.telemetry.schema import family_of

from . import scene, schemas
from .events import EventLog

logger = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765  # Foxglove's default WebSocket port
DEFAULT_BACKLOG = 1024  # messages buffered per client (foxglove-sdk default)
MAX_VEHICLES = 64  # vehicles served at once with --all-vehicles (the least recently heard goes)
MAX_PAYLOAD_BYTES = 1 << 20
STATS_TOPIC = "/viewer/stats"
STATS_PERIOD_S = 1.0
FIFO_CAPACITY = 65_536  # Zenoh samples waiting for the forwarder; full: zenoh waits
POLL_S = 0.002  # the forwarder looks this often when nothing is waiting
_BUS_FIELDS = frozenset({"bus_time_s", "wall_time_s", "seq"})
REFUSAL_REASONS = ("key", "unknown_topic", "too_large", "not_json", "bad_number",
                   "not_object", "schema", "too_many_topics", "internal")
#: car-bus topics (``car_bus/<Message>`` ...) served per vehicle whose car's DBC is not
#: known here; beyond, ``too_many_topics`` (a client cannot make channels without end)
MAX_BUS_TOPICS = 256


class Refused(UsageError):
    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


def _reject_constant(name: str) -> Any:
    raise Refused("bad_number", f"{name} is not a JSON number")


def parse_json(raw: bytes) -> Any:
    """Strict JSON (see module doc); raises :class:`Refused`."""
    if len(raw) > MAX_PAYLOAD_BYTES:
        raise Refused("too_large", f"{len(raw)} bytes > {MAX_PAYLOAD_BYTES}")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise Refused("not_json", f"not UTF-8 ({exc.reason})") from None
    try:
        payload = json.loads(text, parse_constant=_reject_constant)  # NaN, Infinity tokens
    except Refused:
        raise
    except (ValueError, RecursionError) as exc:
        raise Refused("not_json", str(exc)[:80]) from None
    # a number too large for a double (1e999, a 400-digit mantissa) parses to inf; the
    # C encoder finds one anywhere (a per-number hook in the parser costs 10x more)
    try:
        json.dumps(payload, allow_nan=False)
    except ValueError:
        raise Refused("bad_number", "a number overflows a double") from None
    return payload


@functools.cache
def _compiled_definition(name: str, topic: str) -> Any:
    import jsonschema_rs

    return jsonschema_rs.validator_for(schemas.telemetry_schema(topic, envelope=True))


def _compiled(topic: str) -> Any:
    """One compiled validator per schema definition (the members of a topic family,
    ``car_bus/<Message>``, share their family's: a remote client naming new topics
    compiles nothing new)."""
    name = schema_definition(topic)
    family = family_of(topic)
    return _compiled_definition(name, topic if family is None else f"{family}/_")


def fast_schema_errors(topic: str, payload: Any) -> list[str]:
    """The topic's schema violations (at most 3), by jsonschema-rs: about 4 µs a
    valid sample where the ``jsonschema`` package takes about 2 ms (a live view
    of a bench at 20x real time sees ~5,000 samples/s). Agreement with
    ``hil.telemetry.schema.errors``: tests/unit/test_viewers_live.py."""
    validator = _compiled(topic)
    if validator.is_valid(payload):
        return []
    return [error.message for error in itertools.islice(validator.iter_errors(payload), 3)]


def default_schema_errors() -> Callable[[str, Any], list[str]]:
    try:
        import jsonschema_rs  # noqa: F401
    except ImportError:  # the reference validator, ~500x slower
        logger.warning("jsonschema-rs not installed: validating with jsonschema (slow)")
        from hil.telemetry.schema import errors

        return errors
    return fast_schema_errors


class SampleValidator:
    """``check(key, raw) -> (vehicle, topic, payload)`` or :class:`Refused`."""

    def __init__(self, prefix: str = DEFAULT_PREFIX, vehicle: str | None = None,
                 schema_errors: Callable[[str, Any], list[str]] | None = None) -> None:
        if schema_errors is None:
            schema_errors = default_schema_errors()
        self.prefix = prefix
        self.vehicle = vehicle
        self.schema_errors = schema_errors
        self.topics = frozenset(schemas.telemetry_topics())

    def check(self, key: str, raw: bytes) -> tuple[str, str, dict[str, Any]]:
        parts = split_key(key, self.prefix)
        if parts is None:
            raise Refused("key", f"{key[:80]!r} is not {self.prefix}/<vehicle>/<topic>")
        vehicle, topic = parts
        try:
            check_chunks(vehicle, "vehicle id", allow_slash=False)
            check_chunks(topic, "topic", allow_slash=True)
        except ValueError as exc:
            raise Refused("key", str(exc)[:120]) from None
        if self.vehicle is not None and vehicle != self.vehicle:
            raise Refused("key", f"vehicle {vehicle!r} is not {self.vehicle!r}")
        if topic not in self.topics and family_of(topic) is None:
            raise Refused("unknown_topic", f"{topic!r} is not a telemetry topic")
        payload = parse_json(raw)
        if not isinstance(payload, dict):
            raise Refused("not_object", f"a JSON {type(payload).__name__}, not an object")
        problems = self.schema_errors(topic, payload)
        if problems:
            raise Refused("schema", f"{topic}: {problems[0][:120]}")
        return vehicle, topic, payload


SUBPROTOCOL = "foxglove.sdk.v1"
LEGACY_SUBPROTOCOL = "foxglove.websocket.v1"
SDK_SERVER_LOGGER = "foxglove.websocket.server"


class HandshakeExplainer(logging.Filter):
    """A filter on foxglove-sdk's server logger: after its "Dropping client
    ADDR: handshake failed", one WARNING of ours that says what the server
    speaks (rate-limited: one line per ``period_s``, the rest counted)."""

    def __init__(self, period_s: float = 5.0) -> None:
        super().__init__()
        self.period_s = period_s
        self.refused = 0
        self._last = -math.inf

    def filter(self, record: logging.LogRecord) -> bool:
        try:
            text = record.getMessage()
        except Exception:  # noqa: BLE001 - never break foxglove-sdk's logging
            return True
        if "handshake failed" in text:
            self.refused += 1
            now = time.monotonic()
            if now - self._last >= self.period_s:
                self._last = now
                client = (text.split("Dropping client ", 1)[1].split(": handshake")[0]
                          if "Dropping client " in text else "?")
                logger.warning("Foxglove client %s refused in the WebSocket handshake "
                               "(HTTP 400): this server speaks subprotocol %s only; a client "
                               "that offers only %s (the same protocol under its former "
                               "name: older Foxglove Studio and Lichtblick releases) or no "
                               "subprotocol is refused: connect with the Foxglove app or a "
                               "client that offers %s [refused so far: %d]", client,
                               SUBPROTOCOL, LEGACY_SUBPROTOCOL, SUBPROTOCOL, self.refused)
        return True


def car_dbc(car: Any) -> Any:
    """The opendbc DBC (:class:`hil.viewers.dbcdecode.ForeignDbc`) of a car platform
    named by ``--car`` or by a vehicle's ``run/metadata`` (the car's profile names
    it), None when the name is no car profile here or its DBC cannot be read (no
    opendbc). A name from a remote sample only selects a profile: no path is opened."""
    if not isinstance(car, str) or len(car) > 64:
        return None
    return _car_dbc(car)


@functools.lru_cache(maxsize=16)
def _car_dbc(car: str) -> Any:
    from hil.common.errors import InputError
    from hil.vehicle.cars import get_profile

    from .dbcdecode import resolve_dbc

    try:
        name = get_profile(car).dbc
    except (KeyError, ValueError):
        return None
    try:
        return resolve_dbc(name)
    except (InputError, ImportError) as exc:
        logger.info("car %s: its DBC %s cannot be read here (%s): its car-bus channels use "
                    "the telemetry schema", car, name, exc)
        return None


@functools.lru_cache(maxsize=1024)
def bus_message_schema(table: Any, topic: str) -> dict[str, Any]:
    """The channel schema of ``car_bus/<Message>`` live: the file's
    (:meth:`hil.viewers.dbcdecode.ForeignDbc.schema`, same title
    ``dbc.<dbc>.<Message>``) plus the Zenoh envelope (``wall_time_s``, ``seq``)."""
    import copy

    schema = copy.deepcopy(table.schema(topic.partition("/")[2]))
    envelope = schemas.load_schema()["$defs"]["envelope"]
    schema["properties"].update(copy.deepcopy(envelope["properties"]))
    schema["required"] = [*schema["required"], *envelope["required"]]
    return schema


def live_schema(topic: str) -> dict[str, Any]:
    if topic in schemas.FOXGLOVE_TOPICS:  # events, tf, pose/*, scene
        return schemas.foxglove_topic_schema(topic)
    if topic == "controller/reference":
        return schemas.REFERENCE_SCHEMA
    if topic == "viewer/stats":
        return schemas.VIEWER_STATS_SCHEMA
    return schemas.telemetry_schema(topic, envelope=True)


def builtin_reference(scenario: Any) -> Callable[[float], Any] | None:
    """The reference function of a built-in scenario name, else None."""
    from controller_app.law.reference import SCENARIOS

    found = SCENARIOS.get(scenario) if isinstance(scenario, str) else None
    return None if found is None else found.reference


class LiveForwarder:
    """Validated Zenoh samples -> Foxglove channels, plus the derived channels.
    ``channels``: anything with ``log(name, topic, data, log_time_ns)`` (a
    :class:`hil.viewers.mcap_export.ChannelSet`, or a fake)."""

    def __init__(self, channels: Any, validator: SampleValidator,
                 reference_for: Callable[[Any], Callable[[float], Any] | None] = builtin_reference,
                 max_vehicles: int = MAX_VEHICLES, pinned: tuple[str, ...] = (),
                 car: str | None = None,
                 dbc_for: Callable[[Any], Any] = car_dbc) -> None:
        """``car``: the car platform every vehicle drives (``hil foxglove --car``), else
        learned per vehicle from its ``run/metadata``; ``dbc_for(car)`` -> its DBC."""
        self.channels = channels
        self.validator = validator
        self.car = car
        self.dbc_for = dbc_for
        self._dbc: dict[str, Any] = {}  # vehicle -> the DBC of its car (None: unknown)
        self._bus_topics: dict[str, set[str]] = {}  # vehicle -> car-bus topics served
        # every vehicle served: at most ``max_vehicles``; a further one takes the
        # place of the least recently heard (its channels closed), never a pinned one
        self.max_vehicles = max_vehicles
        self.pinned = frozenset(pinned)
        self._last_seen: dict[str, int] = {}  # vehicle -> last sample [ns]
        self.evicted = 0
        self.reference_for = reference_for
        self.forwarded = 0
        self.derived = 0
        self.refused: dict[str, int] = {}
        self.by_topic: dict[str, int] = {}
        self.reference_unavailable: dict[str, str] = {}  # vehicle -> scenario
        self._events: dict[str, EventLog] = {}
        self._references: dict[str, Callable[[float], Any] | None] = {}
        self._trails: dict[str, scene.LiveTrails] = {}  # per vehicle: the 3D paths so far
        self._last_refusal = ""
        self._warned = 0.0
        self._lock = threading.Lock()

    def name(self, vehicle: str, topic: str) -> str:
        return schemas.channel_topic(self.validator.prefix, vehicle, topic)

    def handle(self, key: str, raw: bytes, now_ns: int) -> bool:
        """One Zenoh sample; True if forwarded. Never raises."""
        with self._lock:
            try:
                vehicle, topic, payload = self.validator.check(key, raw)
            except Refused as exc:
                self._refuse(exc.reason, f"{key[:80]}: {exc.detail}")
                return False
            except Exception as exc:  # noqa: BLE001 - nothing in a sample stops the server
                self._refuse("internal", f"{key[:80]}: {type(exc).__name__}: {exc}")
                return False
            if not self._admit(vehicle, now_ns):
                self._refuse("too_many_vehicles", f"{key[:80]}: every slot is pinned")
                return False
            if family_of(topic) is not None:
                try:
                    self._check_bus_message(vehicle, topic, payload)
                except Refused as exc:
                    self._refuse(exc.reason, f"{key[:80]}: {exc.detail}")
                    return False
            elif topic == "run/metadata" and self.car is None:
                self._dbc[vehicle] = self.dbc_for(payload.get("car"))
            try:
                self.channels.log(self.name(vehicle, topic), topic, bytes(raw), now_ns)
                self.forwarded += 1
                self.by_topic[topic] = self.by_topic.get(topic, 0) + 1
                self._derive(vehicle, topic, payload, now_ns)
            except Exception as exc:  # noqa: BLE001
                self._refuse("internal", f"{key[:80]}: {type(exc).__name__}: {exc}")
                return False
            return True

    def dbc_of(self, vehicle: str) -> Any:
        if self.car is not None:
            return self.dbc_for(self.car)
        return self._dbc.get(vehicle)

    def _check_bus_message(self, vehicle: str, topic: str, payload: dict[str, Any]) -> None:
        """A car-bus sample against the vehicle's car's DBC when it is known (the
        message one of the DBC's, every signal one of that message's), else
        bounded in number; the channel made with the file's schema."""
        table = self.dbc_of(vehicle)
        name = self.name(vehicle, topic)
        if table is not None:
            message = topic.partition("/")[2]
            info = table.by_name(message)
            if info is None:
                raise Refused("unknown_topic", f"{message!r} is not a message of {table.label}")
            signals = {signal.name for signal in info.signals}
            extra = [k for k in payload if k not in signals and k not in _BUS_FIELDS]
            if extra:
                raise Refused("schema", f"{topic}: {extra[0][:40]!r} is not a signal of "
                                        f"{message} in {table.label}")
            make = getattr(self.channels, "channel", None)
            if make is not None:
                make(name, topic, schema=bus_message_schema(table, topic))
            return
        served = self._bus_topics.setdefault(vehicle, set())
        if topic not in served:
            if len(served) >= MAX_BUS_TOPICS:
                raise Refused("too_many_topics", f"{len(served)} car-bus topics of {vehicle} "
                                                 "already (its car's DBC is not known here)")
            served.add(topic)

    def _admit(self, vehicle: str, now_ns: int) -> bool:
        if vehicle not in self._last_seen and len(self._last_seen) >= self.max_vehicles:
            candidates = [v for v in self._last_seen if v not in self.pinned]
            if not candidates:
                return False
            oldest = min(candidates, key=self._last_seen.__getitem__)
            del self._last_seen[oldest]
            self._events.pop(oldest, None)
            self._references.pop(oldest, None)
            self._dbc.pop(oldest, None)
            self._bus_topics.pop(oldest, None)
            self.reference_unavailable.pop(oldest, None)
            close = getattr(self.channels, "close_under", None)
            if close is not None:
                close(self.name(oldest, ""))
            self.evicted += 1
        self._last_seen[vehicle] = now_ns
        return True

    def _derive(self, vehicle: str, topic: str, payload: dict[str, Any], now_ns: int) -> None:
        from .mcap_export import encode

        events = self._events.setdefault(vehicle, EventLog())
        for entry in events.events(topic, payload, now_ns):
            self.channels.log(self.name(vehicle, "events"), "events", encode(entry), now_ns)
            self.derived += 1
        self._derive_scene(vehicle, topic, payload, now_ns)
        if topic == "run/metadata":
            scenario = payload.get("scenario")
            function = self.reference_for(scenario)
            self._references[vehicle] = function
            if function is None:
                self.reference_unavailable[vehicle] = str(scenario)[:80]
                logger.info("no controller/reference for %s: scenario %r is not built in",
                            vehicle, scenario)
            else:
                self.reference_unavailable.pop(vehicle, None)
        elif topic == "controller/internals":
            function = self._references.get(vehicle)
            t_s = payload.get("t_s")
            if function is not None and isinstance(t_s, (int, float)):
                ref = function(float(t_s))
                reference = {"t_s": t_s, **dict(zip(schemas.REFERENCE_FIELDS, ref))}
                self.channels.log(self.name(vehicle, "controller/reference"),
                                  "controller/reference", encode(reference), now_ns)
                self.derived += 1
                self._derive_scene(vehicle, "controller/reference", reference, now_ns)

    def _derive_scene(self, vehicle: str, topic: str, payload: dict[str, Any],
                      now_ns: int) -> None:
        """The 3D panel's messages of one payload (state, car/truth, reference)."""
        from .mcap_export import encode

        if topic not in scene.PATH_OF_TOPIC:
            return
        for derived, message in scene.derive(topic, payload, now_ns):
            self.channels.log(self.name(vehicle, derived), derived, encode(message), now_ns)
            self.derived += 1
        trails = self._trails.get(vehicle)
        if trails is None:
            trails = self._trails[vehicle] = scene.LiveTrails()
        update = trails.add(topic, payload, now_ns)
        if update is not None:
            self.channels.log(self.name(vehicle, "scene"), "scene", encode(update), now_ns)
            self.derived += 1

    def tick(self, now_ns: int) -> int:
        """The trails that changed since their last ``scene`` update, sent once
        their period has passed (the server calls this every second: the last
        stretch of a run is sent although no sample follows). Returns the
        number of updates sent."""
        from .mcap_export import encode

        sent = 0
        with self._lock:
            for vehicle, trails in self._trails.items():
                update = trails.pending(now_ns)
                if update is not None:
                    try:
                        self.channels.log(self.name(vehicle, "scene"), "scene",
                                          encode(update), now_ns)
                    except Exception as exc:  # noqa: BLE001 - never stops the server
                        self._refuse("internal", f"scene of {vehicle}: "
                                                 f"{type(exc).__name__}: {exc}")
                        continue
                    self.derived += 1
                    sent += 1
        return sent

    def _refuse(self, reason: str, detail: str) -> None:
        self.refused[reason] = self.refused.get(reason, 0) + 1
        self._last_refusal = detail[:200]
        now = time.monotonic()
        if now - self._warned >= 5.0:  # rate-limited: a flood of bad samples is one line / 5 s
            self._warned = now
            logger.warning("refused a Zenoh sample (%s): %s [refused so far: %s]", reason,
                           detail[:200], self.refused)

    def stats(self) -> dict[str, Any]:
        with self._lock:
            return {"forwarded": self.forwarded, "derived": self.derived,
                    "refused": dict(self.refused), "by_topic": dict(self.by_topic),
                    "vehicles": len(self._last_seen), "evicted_vehicles": self.evicted,
                    "last_refusal": self._last_refusal,
                    "reference_unavailable": dict(self.reference_unavailable)}


def check_host(host: str, allow_wildcard: bool) -> None:
    """Refuse a listen address that binds every interface unless allowed (the
    project's one listen check, :func:`hil.common.listen.check_listen_host`)."""
    from hil.common.listen import check_listen_host

    check_listen_host(host, allow_wildcard=allow_wildcard, what="--host")


class LiveServer:
    """The shell: foxglove-sdk's WebSocket server + a Zenoh session thread."""

    def __init__(self, options: ZenohOptions | None = None, *, prefix: str = DEFAULT_PREFIX,
                 vehicle: str | None = None, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
                 backlog: int = DEFAULT_BACKLOG, allow_wildcard: bool = False,
                 retry_s: float = 1.0, name: str = "hil foxglove",
                 server_listener: Any = None, car: str | None = None) -> None:
        """``server_listener``: a ``foxglove.websocket.ServerListener`` (client
        subscribe/unsubscribe callbacks; tests wait on them). ``car``: the car
        platform of a chain run (``--car``): its DBC gives the car-bus channels
        their schemas and checks their samples, and the channels its layout
        names are advertised at start (else the car is learned from each
        vehicle's ``run/metadata``)."""
        check_chunks(prefix, "prefix", allow_slash=True)
        if vehicle is not None:
            check_chunks(vehicle, "vehicle id", allow_slash=False)
        check_host(host, allow_wildcard)
        if car is not None:
            from .layout import CAR_PANELS

            if car not in CAR_PANELS:
                raise ValueError(f"--car {car}: not a car of the layouts "
                                 f"({', '.join(sorted(CAR_PANELS))})")
        self.car = car
        if not 0 <= port <= 65535:
            raise ValueError(f"--port {port} is not a TCP port")
        if backlog < 1:
            raise ValueError(f"--backlog {backlog} must be at least 1")
        self.config = build_config(options, "client")  # refused configs fail here
        self.config_text = describe(self.config)
        self.prefix, self.vehicle = prefix, vehicle
        self.host, self.requested_port, self.backlog, self.name = host, port, backlog, name
        self.retry_s = retry_s
        self.server_listener = server_listener
        self.selector = f"{prefix}/{vehicle or '*'}/**"
        self.session_text = "not connected"
        self._stop = threading.Event()
        self._subscribed = threading.Event()
        self._thread: threading.Thread | None = None
        self._server: Any = None
        self.forwarder: LiveForwarder | None = None
        self.handshakes: HandshakeExplainer | None = None  # set by start()

    def start(self) -> LiveServer:
        import foxglove

        from .mcap_export import ChannelSet

        context = foxglove.Context()
        channels = ChannelSet(context, live_schema)
        self.forwarder = LiveForwarder(channels, SampleValidator(self.prefix, self.vehicle),
                                       car=self.car)
        self._channels = channels
        if self.vehicle is not None:  # advertised before any sample: clients subscribe early
            for topic in (*schemas.telemetry_topics(), "events", "controller/reference",
                          *scene.DERIVED_TOPICS):
                channels.channel(self.forwarder.name(self.vehicle, topic), topic)
            car = self.car
            table = car_dbc(car) if car is not None else None
            if car is not None and table is not None:  # the car layout's car-bus channels
                from .layout import car_bus_topics  # (with the file's schemas)

                for topic in car_bus_topics(car):
                    channels.channel(self.forwarder.name(self.vehicle, topic), topic,
                                     schema=bus_message_schema(table, topic))
        channels.channel(STATS_TOPIC, "viewer/stats")
        self.handshakes = HandshakeExplainer()
        logging.getLogger(SDK_SERVER_LOGGER).addFilter(self.handshakes)
        try:
            self._server = foxglove.start_server(
                name=self.name, host=self.host, port=self.requested_port, context=context,
                message_backlog_size=self.backlog, server_listener=self.server_listener)
        except BaseException:
            logging.getLogger(SDK_SERVER_LOGGER).removeFilter(self.handshakes)
            raise
        self._thread = threading.Thread(target=self._zenoh_loop, name="foxglove-zenoh",
                                        daemon=True)
        self._thread.start()
        return self

    @property
    def port(self) -> int:
        return int(self._server.port) if self._server is not None else self.requested_port

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    def wait_subscribed(self, timeout_s: float) -> bool:
        """True once the Zenoh subscriber is declared (and the first get answered)."""
        return self._subscribed.wait(timeout_s)

    def _zenoh_loop(self) -> None:
        import zenoh

        assert self.forwarder is not None
        forwarder = self.forwarder
        session = subscriber = None
        next_stats = 0.0
        try:
            while not self._stop.is_set():
                if session is None:
                    try:
                        session = zenoh.open(self.config)
                    except Exception as exc:  # noqa: BLE001 - no router (yet): retry
                        self.session_text = f"waiting for zenoh ({describe(self.config)}): {exc}"
                        self._stop.wait(self.retry_s)
                        continue
                    # a FIFO handler, not a Python callback: no zenoh thread ever calls
                    # into Python (one that did while the interpreter exited aborted the
                    # process: "FATAL: exception not rethrown")
                    subscriber = session.declare_subscriber(
                        self.selector, zenoh.handlers.FifoChannel(FIFO_CAPACITY))
                    try:
                        for reply in session.get(self.selector, timeout=2.0):
                            if reply.ok is not None:
                                forwarder.handle(str(reply.ok.key_expr),
                                                 reply.ok.payload.to_bytes(), time.time_ns())
                    except Exception as exc:  # noqa: BLE001
                        logger.warning("initial get failed: %s", exc)
                    self.session_text = f"{self.selector}  {describe(self.config)}"
                    self._subscribed.set()
                drained = 0
                assert subscriber is not None, "declared with the session"
                while drained < 10_000:
                    sample = subscriber.try_recv()
                    if sample is None:
                        break
                    forwarder.handle(str(sample.key_expr), sample.payload.to_bytes(),
                                     time.time_ns())
                    drained += 1
                now = time.monotonic()
                if now >= next_stats:
                    next_stats = now + STATS_PERIOD_S
                    forwarder.tick(time.time_ns())
                    self._publish_stats()
                if not drained:
                    self._stop.wait(POLL_S)
        finally:
            if subscriber is not None:
                subscriber.undeclare()
            if session is not None:
                session.close()

    def _publish_stats(self) -> None:
        from .mcap_export import encode

        if self.forwarder is not None:
            self._channels.log(STATS_TOPIC, "viewer/stats", encode(self.forwarder.stats()),
                               time.time_ns())

    def stop(self) -> dict[str, Any]:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(10)
        if self._server is not None:
            self._publish_stats()
            self._server.stop()
            self._server = None
        handshakes = self.handshakes
        if handshakes is not None:
            logging.getLogger(SDK_SERVER_LOGGER).removeFilter(handshakes)
        stats = self.forwarder.stats() if self.forwarder is not None else {}
        if handshakes is not None and handshakes.refused:
            stats["handshakes_refused"] = handshakes.refused
        return stats

    def __enter__(self) -> LiveServer:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()
