"""``hil monitor``: a terminal view of one or more benches, through Zenoh.

Split like the rest of the project: :class:`MonitorModel` is pure (samples
in with their receive time, text lines out, time passed in); :func:`run`
is the thin shell (session with retry, subscriber, initial ``get``, redraw
with plain ANSI escapes). The monitor may start before or after the bench
(a ``get`` on start fills in the latest values; a client session that finds
no router retries every second) and copes with either going away (zenoh
clients reconnect by themselves; every value shows its age, and a bench
whose samples stop is flagged STALE).

Every sample, subscribed or queried, goes through
:class:`hil.telemetry.validate.SampleValidator` before the model keeps
it: whatever another zenoh client puts on the key space (not JSON, NaN,
1e400, a 400-digit integer, a list where an object belongs, megabytes) is
counted by reason and skipped, shown next to its bench, and never reaches
the text. Memory is bounded (``MAX_VEHICLES`` benches, the schema's topics,
``MAX_BUSLOAD_WINDOWS`` window lengths, ``MAX_TRIGGER_TIMES`` event times).
"""
from __future__ import annotations

import collections
import logging
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any, TextIO

from .config import ZenohOptions, build_config, describe
from .keys import DEFAULT_PREFIX, TOPIC_FAMILIES, is_plain_chunk, split_key
from .validate import MAX_PAYLOAD_BYTES, Rejected, SampleValidator

logger = logging.getLogger(__name__)

TRIGGER_RATE_WINDOW_S = 5.0  # trigger rate = events in the last 5 s / 5 s
STALE_S = 2.0  # no sample from a bench for this long: STALE
SAMPLE_BACKLOG = 65_536  # subscribed samples waiting for the monitor; full: zenoh waits
POLL_S = 0.01  # how often the monitor looks for samples while none arrive [s]
HEARTBEAT_LOST_S = 0.5  # heartbeat older than this: LOST (DBC cycle 0.1 s)
MAX_VEHICLES = 64  # benches shown; a further one takes the place of the least recently heard
MAX_BUSLOAD_WINDOWS = 8  # distinct bus-load window lengths kept per bench
MAX_TRIGGER_TIMES = 20_000  # event times kept per command (4 kHz for 5 s)
SHOWN_CHARS = 60  # longest string shown from a sample
#: PlantStatus.Fault of the controller's planned stop (hil.link.supervision.PLANNED_STOP;
#: the telemetry layer does not import the link, a test keeps the two equal)
PLANNED_STOP = "controller_stopping"


@dataclass
class VehicleView:
    latest: dict[str, tuple[float, dict[str, Any]]] = field(default_factory=dict)
    trigger_times: dict[str, collections.deque] = field(default_factory=dict)
    trigger_counts: dict[str, int] = field(default_factory=dict)
    busload: dict[float, tuple[float, dict[str, Any]]] = field(default_factory=dict)
    last_rx: float = -math.inf
    samples: int = 0  # valid samples kept
    rejected: collections.Counter = field(default_factory=collections.Counter)  # reason -> n

    @property
    def invalid(self) -> int:
        return sum(self.rejected.values())


#: reasons of the key, not the payload (the payload's: validate.REASONS)
KEY_REASONS = ("outside_prefix", "bad_vehicle_id", "too_many_vehicles", "internal_error")


class MonitorModel:
    """Latest telemetry per vehicle; ``render(now)`` -> lines of text.

    ``ingest`` validates every sample and never raises: a refused sample is
    counted per reason on its bench (``VehicleView.rejected``) when that bench
    is shown, else in ``rejected`` (with the :data:`KEY_REASONS`). Only a
    valid sample adds a bench."""

    def __init__(self, prefix: str = DEFAULT_PREFIX, validator: SampleValidator | None = None,
                 max_vehicles: int = MAX_VEHICLES, pinned: tuple[str, ...] = ()) -> None:
        self.prefix = prefix
        self.vehicles: dict[str, VehicleView] = {}
        self.pinned = frozenset(pinned)  # never evicted (the vehicle the user named)
        self.evicted = 0  # benches dropped for newer ones (the least recently heard)
        self.validator = validator or SampleValidator()
        self.max_vehicles = max_vehicles
        self.session_text = "not connected"
        self.rejected: collections.Counter = collections.Counter()
        self.render_errors = 0
        self._lock = threading.Lock()

    def ingest(self, key: str, raw: bytes, now_s: float, from_query: bool = False,
               wall_now_s: float | None = None) -> str | None:
        """One sample (subscriber or ``get`` reply) received at ``now_s``;
        returns None if kept, else the reason it was skipped. A reply is the
        latest *stored* sample: with ``wall_now_s`` its age comes from its
        ``wall_time_s`` (same wall clock assumed)."""
        try:
            return self._ingest(key, raw, now_s, from_query, wall_now_s)
        except Exception:  # noqa: BLE001 - a bug here must not stop the monitor
            logger.exception("monitor: sample on %r not handled", key[:200])
            with self._lock:
                self.rejected["internal_error"] += 1
            return "internal_error"

    def _vehicle(self, vehicle: str) -> VehicleView | None:
        """The bench's view; a new bench when all slots are taken replaces the
        least recently heard one that is not pinned (so fake vehicle ids can
        never hide a live bench for good, and memory stays bounded)."""
        view = self.vehicles.get(vehicle)
        if view is None:
            if len(self.vehicles) >= self.max_vehicles:
                candidates = [name for name in self.vehicles if name not in self.pinned]
                if not candidates:
                    return None
                oldest = min(candidates, key=lambda name: self.vehicles[name].last_rx)
                del self.vehicles[oldest]
                self.evicted += 1
            view = self.vehicles[vehicle] = VehicleView()
        return view

    def _ingest(self, key: str, raw: bytes, now_s: float, from_query: bool,
                wall_now_s: float | None) -> str | None:
        parts = split_key(key, self.prefix)
        reason = None
        if parts is None:
            reason = "outside_prefix"
        elif not is_plain_chunk(parts[0]):
            reason = "bad_vehicle_id"
        if reason is not None:
            with self._lock:
                self.rejected[reason] += 1
            return reason
        vehicle, topic = parts  # type: ignore[misc]
        try:
            payload = self.validator.check(topic, raw)
        except Rejected as exc:
            # counted on its bench if that bench exists (only a valid sample makes
            # one: junk cannot fill the MAX_VEHICLES slots), else without a bench
            with self._lock:
                view = self.vehicles.get(vehicle)
                (view.rejected if view is not None else self.rejected)[exc.reason] += 1
            logger.debug("monitor: skipped %r: %s", key[:200], exc)
            return exc.reason
        if from_query and wall_now_s is not None:
            now_s -= max(0.0, wall_now_s - float(payload["wall_time_s"]))
        with self._lock:
            view = self._vehicle(vehicle)
            if view is None:
                self.rejected["too_many_vehicles"] += 1
                return "too_many_vehicles"
            view.samples += 1
            if not from_query:
                view.last_rx = now_s
            if topic == "busload":
                window = float(payload["window_s"])
                if window not in view.busload and len(view.busload) >= MAX_BUSLOAD_WINDOWS:
                    del view.busload[min(view.busload, key=lambda w: view.busload[w][0])]
                view.busload[window] = (now_s, payload)
                return None
            if topic == "controller/trigger" and not from_query:
                command = payload["command"]
                view.trigger_counts[command] = view.trigger_counts.get(command, 0) + 1
                view.trigger_times.setdefault(
                    command, collections.deque(maxlen=MAX_TRIGGER_TIMES)).append(now_s)
            if "/" in topic and topic.partition("/")[0] in TOPIC_FAMILIES:
                return None  # car_bus/<Message>: counted, not shown (and not kept: any name)
            view.latest[topic] = (now_s, payload)
        return None

    def has_live_sample(self) -> bool:
        """Has any bench sent a subscribed (not queried) sample yet?"""
        with self._lock:
            return any(math.isfinite(view.last_rx) for view in self.vehicles.values())

    # ----------------------------------------------------------------- text
    def render(self, now_s: float) -> list[str]:
        with self._lock:
            lines = [f"hil monitor  {self.session_text}"]
            if self.rejected:
                lines.append(f"  rejected samples not shown on any bench: "
                             f"{_counts(self.rejected)}")
            if not self.vehicles:
                lines.append(f"  waiting for telemetry on {self.prefix}/*/** ...")
            for vehicle in sorted(self.vehicles):
                try:
                    lines.extend(self._render_vehicle(vehicle, self.vehicles[vehicle], now_s))
                except Exception:  # noqa: BLE001 - defence in depth: keep drawing the rest
                    self.render_errors += 1
                    logger.exception("monitor: cannot render %s", vehicle)
                    lines.append(f"── {vehicle} ── (display error {self.render_errors}; "
                                 "see the log)")
            return lines

    def _render_vehicle(self, name: str, view: VehicleView, now: float) -> list[str]:
        def get(topic: str) -> tuple[float | None, dict[str, Any]]:
            entry = view.latest.get(topic)
            return (None, {}) if entry is None else (now - entry[0], entry[1])

        age_all = now - view.last_rx
        _, last_hb = get("heartbeat")
        _, last_status = get("status")
        # the controller's stop sequence: its last heartbeats say "stopping" and the
        # plant latches with fault controller_stopping; silence after it is the end
        stopped = last_hb.get("mode") == "stopping" or (
            last_status.get("fault") == PLANNED_STOP and bool(last_status.get("safe_state")))
        flag = "LIVE" if age_all < STALE_S else (
            "STALE: no live sample yet" if not math.isfinite(age_all)
            else f"STOPPED {age_all:.1f} s ago" if stopped
            else f"STALE: nothing for {age_all:.1f} s")
        out = [f"── {name} ── {flag}" + (
            f"  ({view.invalid} invalid samples: {_counts(view.rejected)})"
            if view.invalid else "")]
        age, state = get("state")
        if state:
            out.append(f"  state     x={_f(state.get('x_m'), 8, 2)} m"
                       f"  y={_f(state.get('y_m'), 8, 2)} m"
                       f"  ψ={_f(state.get('psi_rad'), 7, 3)} rad"
                       f"  u={_f(state.get('u_mps'), 6, 2)} m/s"
                       f"  r={_f(state.get('r_radps'), 6, 3)} rad/s  sample {state.get('sample')}"
                       f"  ({_age(age)})")
        else:
            out.append("  state     -")
        age, internals = get("controller/internals")
        if internals:
            out.append(f"  errors    L_e={_f(internals.get('distance_error_m'), 8, 3)} m  "
                       f"ψ_e={_f(internals.get('heading_error_rad'), 7, 3)} rad  "
                       f"t={_f(internals.get('t_s'), 7, 2)} s  ({_age(age)})")
        else:
            out.append("  errors    - (no controller/internals)")
        _, summary = get("run/summary")
        summary_triggers = summary.get("triggers") or {}
        for channel, topic, field_name, unit, digits in (
                ("traction", "command/traction", "traction_n", "N", 1),
                ("steering", "command/steering", "steering_rad", "rad", 4)):
            age, cmd = get(topic)
            times = view.trigger_times.get(channel, collections.deque())
            while times and now - times[0] > TRIGGER_RATE_WINDOW_S:
                times.popleft()
            count = max(view.trigger_counts.get(channel, 0),
                        int(summary_triggers.get(channel) or 0))
            value = (f"{_f(cmd.get(field_name), 10, digits)} {unit:3s} age {_age(age)}"
                     if cmd else "      -        ")
            out.append(f"  {channel:9s} {value}  triggers {count:6d}  "
                       f"rate {len(times) / TRIGGER_RATE_WINDOW_S:5.1f} Hz")
        window = 1.0 if 1.0 in view.busload else (max(view.busload) if view.busload else None)
        if window is not None:
            rx, load = view.busload[window]
            by_class = load.get("by_class") or {}
            parts = "  ".join(f"{ch} {100 * float(v.get('load', 0.0)):.1f}%"
                              for ch, v in by_class.items() if v.get("frames"))
            out.append(f"  bus load  {100 * float(load.get('load', 0.0)):5.1f} % of "
                       f"{load.get('bitrate')} bit/s ({window:g} s window, {_age(now - rx)})"
                       f"  {parts}")
        else:
            out.append("  bus load  -")
        age, hb = get("heartbeat")
        if hb:
            lost = age is not None and age > HEARTBEAT_LOST_S
            verdict = ("stopped" if hb.get("mode") == "stopping" else "LOST") if lost else "ok"
            out.append(f"  heartbeat {_s(hb.get('mode'))}  armed="
                       f"{'yes' if hb.get('armed') else 'no'}"
                       f"  {_s(hb.get('trigger_mode'))}  age {_age(age)}  {verdict}")
        else:
            out.append("  heartbeat -")
        age, status = get("status")
        if status and status.get("safe_state") and status.get("fault") == PLANNED_STOP:
            out.append(f"  plant     stopped (the controller's planned stop; safe state until "
                       f"it re-arms)  rejected={status.get('rejected_frames')}"
                       f"  overruns={status.get('overruns')}  ({_age(age)})")
        elif status:
            out.append(f"  plant     safe_state={'YES' if status.get('safe_state') else 'no'}"
                       f"  fault={_s(status.get('fault'))}"
                       f"  rejected={status.get('rejected_frames')}"
                       f"  overruns={status.get('overruns')}  ({_age(age)})")
        else:
            out.append("  plant     -")
        age, fault = get("controller/fault")
        if fault:
            out.append(f"  CONTROLLER FAULT: {_s(fault.get('reason'))} at t={fault.get('t_s')}")
        age, stats = get("bridge/stats")
        if stats:
            out.append(f"  bridge    frames {stats.get('frames_rx')}  undecodable "
                       f"{stats.get('undecodable')}  queue drops {stats.get('queue_drops')}"
                       f"  no-session drops {stats.get('no_session_drops')}  ({_age(age)})")
        age, sink = get("sink/stats")
        if sink:
            out.append(f"  sink      published {sink.get('published')}  queue drops "
                       f"{sink.get('queue_drops')}  ({_age(age)})")
        if summary:
            out.append(f"  summary   samples {summary.get('samples')}  L_e rms "
                       f"{_f(summary.get('distance_error_rms_m'), 7, 3)} m  max "
                       f"{_f(summary.get('distance_error_max_m'), 7, 3)} m"
                       + ("  (final)" if summary.get("final") else ""))
        return out


def _f(value: Any, width: int, digits: int) -> str:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return "-".rjust(width)
    return f"{value:{width}.{digits}f}"


def _s(value: Any) -> str:
    """A string from a sample, safe on a terminal: control characters (ANSI
    escapes, newlines) shown as '?', at most SHOWN_CHARS characters."""
    text = str(value)
    if not text.isprintable():
        text = "".join(c if c.isprintable() else "?" for c in text)
    return text if len(text) <= SHOWN_CHARS else text[:SHOWN_CHARS - 1] + "…"


def _counts(counter: collections.Counter) -> str:
    return ", ".join(f"{reason} {n}" for reason, n in sorted(counter.items()))


def _age(age: float | None) -> str:
    if age is None:
        return "-"
    return f"{age * 1000:.0f} ms" if age < 1.0 else f"{age:.1f} s"


# ------------------------------------------------------------------- shell
CLEAR = "\x1b[H\x1b[2J"


def run(options: ZenohOptions, prefix: str = DEFAULT_PREFIX, vehicle: str | None = None, *,
        refresh_s: float = 0.5, duration_s: float | None = None, once: bool = False,
        plain: bool = False, out: TextIO | None = None, err: TextIO | None = None,
        retry_s: float = 1.0, connect_wait_s: float = 5.0) -> int:
    """Subscribe and redraw until interrupted (or ``duration_s``).

    Exit status 0; 1 if zenoh was never reached (``--once``: within
    ``connect_wait_s``; with ``duration_s``: within it), with one line on
    ``err``, or if ``--once`` found no bench. Without a duration the monitor
    waits for its router as long as it runs."""
    import zenoh

    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    model = MonitorModel(prefix, pinned=(vehicle,) if vehicle else ())
    config = build_config(options, "client")
    selector = f"{prefix}/{vehicle or '*'}/**"
    stop = threading.Event()

    def on_signal(*_: Any) -> None:
        stop.set()

    def ingest(sample: Any) -> None:
        try:
            key = str(sample.key_expr)
            # a payload over the limit is counted as too_large without copying it (zenoh
            # itself reassembles messages up to transport/link/rx/max_message_size)
            raw = sample.payload.to_bytes() if len(sample.payload) <= MAX_PAYLOAD_BYTES \
                else bytes(MAX_PAYLOAD_BYTES + 1)
        except Exception:  # noqa: BLE001 - never let a sample stop the subscriber
            logger.exception("monitor: unreadable sample")
            with model._lock:  # noqa: SLF001
                model.rejected["internal_error"] += 1
            return
        model.ingest(key, raw, time.monotonic())

    def pump(until: float) -> None:
        """Take the subscribed samples as they come until ``until`` (monotonic)."""
        while not stop.is_set():
            drained = 0
            if subscriber is not None:
                while drained < 10_000 and (sample := subscriber.try_recv()) is not None:
                    ingest(sample)
                    drained += 1
            remaining = until - time.monotonic()
            if remaining <= 0:
                return
            if not drained:
                stop.wait(min(POLL_S, remaining))

    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, on_signal)
    session = subscriber = None
    start = time.monotonic()
    next_open = 0.0
    opened_at = 0.0
    last_error = ""
    timed_out = False  # --duration or --once ended the loop (not a signal)
    try:
        while not stop.is_set():
            now = time.monotonic()
            if duration_s is not None and now - start >= duration_s:
                timed_out = True
                break
            if session is None and now >= next_open:
                try:
                    session = zenoh.open(config)
                except Exception as exc:  # noqa: BLE001 - no router (yet): retry
                    last_error = str(exc).split(" at /")[0].strip()
                    model.session_text = f"waiting for zenoh ({describe(config)}): {last_error}"
                    next_open = now + retry_s
                else:
                    opened_at = time.monotonic()
                    # a FIFO handler drained by this thread, not a Python callback:
                    # a zenoh thread calling into Python while the interpreter exits
                    # aborts the process
                    subscriber = session.declare_subscriber(
                        selector, zenoh.handlers.FifoChannel(SAMPLE_BACKLOG))
                    try:
                        for reply in session.get(selector, timeout=2.0):
                            if reply.ok is not None:
                                model.ingest(str(reply.ok.key_expr),
                                             reply.ok.payload.to_bytes(), time.monotonic(),
                                             from_query=True, wall_now_s=time.time())
                    except Exception as exc:  # noqa: BLE001
                        logger.warning("initial get failed: %s", exc)
            if session is not None:
                routers = [str(z)[:8] for z in session.info.routers_zid()]
                peers = [str(z)[:8] for z in session.info.peers_zid()]
                model.session_text = (f"{selector}  {describe(config)}  routers={routers} "
                                      f"peers={peers}")
            if once:
                if session is None:
                    if time.monotonic() - start < connect_wait_s:
                        stop.wait(0.2)
                        continue
                    timed_out = True
                    break
                # the get answered with the latest values; give a live bench up to
                # STALE_S to send a subscribed sample, so LIVE/STALE is a real verdict
                if not model.has_live_sample() and time.monotonic() - opened_at < STALE_S:
                    pump(time.monotonic() + 0.05)
                    continue
                out.write("\n".join(model.render(time.monotonic())) + "\n")
                out.flush()
                return 0 if model.vehicles else 1
            lines = model.render(time.monotonic())
            try:
                out.write(("\n" if plain else CLEAR) + "\n".join(lines) + "\n")
                out.flush()
            except BrokenPipeError:  # e.g. piped into head: the reader is done
                return 0
            pump(time.monotonic() + refresh_s)
    except KeyboardInterrupt:
        pass
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        if subscriber is not None:
            subscriber.undeclare()
        if session is not None:
            session.close()
    if session is None and timed_out:
        err.write(f"hil monitor: cannot reach zenoh ({describe(config)}): "
                  f"{last_error or 'not tried'}\n")
        err.flush()
        return 1
    return 0
