"""``hil monitor``: a terminal view of one or more benches, through Zenoh.

Split like the rest of the project: :class:`MonitorModel` is pure (samples
in with their receive time, text lines out, time passed in); :func:`run`
is the thin shell (session with retry, subscriber, initial ``get``, redraw
with plain ANSI escapes). The monitor may start before or after the bench
(a ``get`` on start fills in the latest values; a client session that finds
no router retries every second) and copes with either going away (zenoh
clients reconnect by themselves; every value shows its age, and a bench
whose samples stop is flagged STALE).
"""
from __future__ import annotations

import collections
import json
import logging
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, TextIO

from .config import ZenohOptions, build_config, describe
from .keys import DEFAULT_PREFIX, split_key

logger = logging.getLogger(__name__)

TRIGGER_RATE_WINDOW_S = 5.0  # trigger rate = events in the last 5 s / 5 s
STALE_S = 2.0  # no sample from a bench for this long: STALE
HEARTBEAT_LOST_S = 0.5  # heartbeat older than this: LOST (DBC cycle 0.1 s)


@dataclass
class VehicleView:
    latest: dict[str, tuple[float, dict[str, Any]]] = field(default_factory=dict)
    trigger_times: dict[str, collections.deque] = field(default_factory=dict)
    trigger_counts: dict[str, int] = field(default_factory=dict)
    busload: dict[float, tuple[float, dict[str, Any]]] = field(default_factory=dict)
    last_rx: float = -math.inf
    samples: int = 0
    invalid: int = 0


class MonitorModel:
    """Latest telemetry per vehicle; ``render(now)`` -> lines of text."""

    def __init__(self, prefix: str = DEFAULT_PREFIX,
                 validate: Callable[[str, Any], list[str]] | None = None) -> None:
        self.prefix = prefix
        self.vehicles: dict[str, VehicleView] = {}
        self.validate = validate
        self.session_text = "not connected"
        self.ignored = 0
        self._lock = threading.Lock()

    def ingest(self, key: str, raw: bytes, now_s: float, from_query: bool = False,
               wall_now_s: float | None = None) -> None:
        """One sample (subscriber or ``get`` reply) received at ``now_s``. A
        reply is the latest *stored* sample: with ``wall_now_s`` its age comes
        from its ``wall_time_s`` (same wall clock assumed)."""
        parts = split_key(key, self.prefix)
        if parts is None:
            self.ignored += 1
            return
        vehicle, topic = parts
        try:
            payload = json.loads(raw)
            if not isinstance(payload, dict):
                raise ValueError("payload is not a JSON object")
        except ValueError:
            with self._lock:
                self.vehicles.setdefault(vehicle, VehicleView()).invalid += 1
            return
        if from_query and wall_now_s is not None:
            stamped = payload.get("wall_time_s")
            if isinstance(stamped, (int, float)) and math.isfinite(stamped):
                now_s -= max(0.0, wall_now_s - float(stamped))
        with self._lock:
            view = self.vehicles.setdefault(vehicle, VehicleView())
            if self.validate is not None and self.validate(topic, payload):
                view.invalid += 1
            view.samples += 1
            if not from_query:
                view.last_rx = now_s
            if topic == "busload":
                window = payload.get("window_s")
                if isinstance(window, (int, float)):
                    view.busload[float(window)] = (now_s, payload)
                return
            if topic == "controller/trigger" and not from_query:
                command = str(payload.get("command"))
                view.trigger_counts[command] = view.trigger_counts.get(command, 0) + 1
                view.trigger_times.setdefault(command, collections.deque()).append(now_s)
            view.latest[topic] = (now_s, payload)

    def has_live_sample(self) -> bool:
        """Has any bench sent a subscribed (not queried) sample yet?"""
        with self._lock:
            return any(math.isfinite(view.last_rx) for view in self.vehicles.values())

    # ----------------------------------------------------------------- text
    def render(self, now_s: float) -> list[str]:
        with self._lock:
            lines = [f"hil monitor  {self.session_text}"]
            if not self.vehicles:
                lines.append(f"  waiting for telemetry on {self.prefix}/*/** ...")
            for vehicle in sorted(self.vehicles):
                lines.extend(self._render_vehicle(vehicle, self.vehicles[vehicle], now_s))
            return lines

    def _render_vehicle(self, name: str, view: VehicleView, now: float) -> list[str]:
        def get(topic: str) -> tuple[float | None, dict[str, Any]]:
            entry = view.latest.get(topic)
            return (None, {}) if entry is None else (now - entry[0], entry[1])

        age_all = now - view.last_rx
        flag = "LIVE" if age_all < STALE_S else (
            "STALE: no live sample yet" if not math.isfinite(age_all)
            else f"STALE: nothing for {age_all:.1f} s")
        out = [f"── {name} ── {flag}" + (f"  ({view.invalid} invalid samples)"
                                          if view.invalid else "")]
        age, state = get("state")
        if state:
            out.append(f"  state     x={_f(state.get('x_m'), 8, 2)} m  y={_f(state.get('y_m'), 8, 2)}"
                       f" m  ψ={_f(state.get('psi_rad'), 7, 3)} rad  u={_f(state.get('u_mps'), 6, 2)}"
                       f" m/s  r={_f(state.get('r_radps'), 6, 3)} rad/s  sample {state.get('sample')}"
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
        summary_triggers = summary.get("triggers") if isinstance(summary.get("triggers"),
                                                                   dict) else {}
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
            by_channel = load.get("by_channel") or {}
            parts = "  ".join(f"{ch} {100 * float(v.get('load', 0.0)):.1f}%"
                              for ch, v in by_channel.items() if v.get("frames"))
            out.append(f"  bus load  {100 * float(load.get('load', 0.0)):5.1f} % of "
                       f"{load.get('bitrate')} bit/s ({window:g} s window, {_age(now - rx)})"
                       f"  {parts}")
        else:
            out.append("  bus load  -")
        age, hb = get("heartbeat")
        if hb:
            lost = age is not None and age > HEARTBEAT_LOST_S
            out.append(f"  heartbeat {hb.get('mode')}  armed={'yes' if hb.get('armed') else 'no'}"
                       f"  {hb.get('trigger_mode')}  age {_age(age)}  "
                       f"{'LOST' if lost else 'ok'}")
        else:
            out.append("  heartbeat -")
        age, status = get("status")
        if status:
            out.append(f"  plant     safe_state={'YES' if status.get('safe_state') else 'no'}"
                       f"  fault={status.get('fault')}  rejected={status.get('rejected_frames')}"
                       f"  overruns={status.get('overruns')}  ({_age(age)})")
        else:
            out.append("  plant     -")
        age, fault = get("controller/fault")
        if fault:
            out.append(f"  CONTROLLER FAULT: {fault.get('reason')} at t={fault.get('t_s')}")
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


def _age(age: float | None) -> str:
    if age is None:
        return "-"
    return f"{age * 1000:.0f} ms" if age < 1.0 else f"{age:.1f} s"


# ------------------------------------------------------------------- shell
CLEAR = "\x1b[H\x1b[2J"


def run(options: ZenohOptions, prefix: str = DEFAULT_PREFIX, vehicle: str | None = None, *,
        refresh_s: float = 0.5, duration_s: float | None = None, once: bool = False,
        plain: bool = False, validate: bool = False, out: TextIO = sys.stdout,
        retry_s: float = 1.0) -> int:
    """Subscribe and redraw until interrupted (or ``duration_s``)."""
    import zenoh

    validator = None
    if validate:
        from .schema import errors as validator  # needs jsonschema
    model = MonitorModel(prefix, validator)
    config = build_config(options, "client")
    selector = f"{prefix}/{vehicle or '*'}/**"
    stop = threading.Event()

    def on_signal(*_: Any) -> None:
        stop.set()

    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, on_signal)
    session = subscriber = None
    start = time.monotonic()
    next_open = 0.0
    opened_at = 0.0
    try:
        while not stop.is_set():
            now = time.monotonic()
            if duration_s is not None and now - start >= duration_s:
                break
            if session is None and now >= next_open:
                try:
                    session = zenoh.open(config)
                except Exception as exc:  # noqa: BLE001 - no router (yet): retry
                    model.session_text = (f"waiting for zenoh ({describe(config)}): {exc}"
                                          .split(" at /")[0])
                    next_open = now + retry_s
                else:
                    opened_at = time.monotonic()
                    subscriber = session.declare_subscriber(
                        selector, lambda s: model.ingest(str(s.key_expr), s.payload.to_bytes(),
                                                         time.monotonic()))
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
                if session is None and time.monotonic() - start < 5.0:
                    stop.wait(0.2)
                    continue
                # the get answered with the latest values; give a live bench up to
                # STALE_S to send a subscribed sample, so LIVE/STALE is a real verdict
                if session is not None and not model.has_live_sample() \
                        and time.monotonic() - opened_at < STALE_S:
                    stop.wait(0.05)
                    continue
                out.write("\n".join(model.render(time.monotonic())) + "\n")
                out.flush()
                return 0 if model.vehicles else 1
            lines = model.render(time.monotonic())
            out.write(("\n" if plain else CLEAR) + "\n".join(lines) + "\n")
            out.flush()
            stop.wait(refresh_s)
    except KeyboardInterrupt:
        pass
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        if subscriber is not None:
            subscriber.undeclare()
        if session is not None:
            session.close()
    return 0
