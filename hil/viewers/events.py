"""The run's events as ``foxglove.Log`` messages, from telemetry payloads.

One :class:`EventLog` per vehicle; ``events(topic, payload, time_ns)``
returns the log messages that payload makes (often none). The same rules
serve the MCAP export (payloads made from the run folder) and the live view
(payloads from Zenoh), so the ``events`` channel says the same in both:

* ``controller/trigger``: INFO, one per command frame the controller sent
  (kind ``trigger``; the stop sequence's ``neutral`` commands too);
* ``controller/fault``: ERROR;
* ``heartbeat``: the controller's mode when it changes (WARNING into
  ``fault``, INFO otherwise);
* ``status``: the plant entering (WARNING) or leaving (INFO) its safe
  state, or a new plant fault;
* ``bridge/undecodable``: WARNING, one per refused frame;
* ``car/truth`` (a chain run): the car engaging or disengaging (INFO; why
  is in the gateway's summary and log).

Pure (time passed in); payload values are only formatted, never trusted:
a missing or odd field shows as ``?``.
"""
from __future__ import annotations

import math
from typing import Any

from hil.telemetry.monitor import PLANNED_STOP

from .schemas import log_entry

_UNITS = {"traction": ("T", "N", 1), "steering": ("δ", "rad", 4)}


def _number(value: Any, digits: int) -> str:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return "?"
    return f"{value:.{digits}f}"


class EventLog:
    def __init__(self) -> None:
        self._mode: Any = None
        self._plant: tuple[Any, Any] | None = None  # (safe_state, fault)
        self._engaged: Any = None  # the car's car_engaged (chain runs)

    def events(self, topic: str, payload: dict[str, Any], time_ns: int) -> list[dict[str, Any]]:
        if topic == "controller/trigger":
            command = payload.get("command")
            symbol, unit, digits = _UNITS.get(str(command), ("value", "", 4))
            inter = payload.get("inter_event_s")
            after = ("first event" if inter is None
                     else f"{_number(inter, 3)} s after the previous")
            kind = payload.get("kind", "trigger")
            what = "event" if kind == "trigger" else f"{kind} command"
            return [log_entry(time_ns, "info",
                              f"{command} {what}: {symbol} = "
                              f"{_number(payload.get('value'), digits)}"
                              f" {unit} (law {_number(payload.get('law_value'), digits)} {unit}), "
                              f"{after}, t = {_number(payload.get('t_s'), 2)} s", "controller")]
        if topic == "controller/fault":
            return [log_entry(time_ns, "error",
                              f"controller fault: {payload.get('reason', '?')} at t = "
                              f"{_number(payload.get('t_s'), 3)} s", "controller")]
        if topic == "heartbeat":
            mode = payload.get("mode")
            if mode == self._mode:
                return []
            self._mode = mode
            armed = "armed" if payload.get("armed") else "not armed"
            return [log_entry(time_ns, "warning" if mode == "fault" else "info",
                              f"controller heartbeat: mode {mode} ({armed}, "
                              f"{payload.get('trigger_mode', '?')} triggering)", "controller")]
        if topic == "status":
            now = (payload.get("safe_state"), payload.get("fault"))
            before, self._plant = self._plant, now
            if before is None and not now[0]:
                return []  # the first status of a healthy plant says nothing new
            if before == now:
                return []
            if now[0] and now[1] == PLANNED_STOP:  # the controller's stop sequence: the end
                return [log_entry(time_ns, "info", "plant stopped: the controller's planned "
                                  "stop (safe state until it re-arms)", "plant")]
            if now[0]:
                return [log_entry(time_ns, "warning",
                                  f"plant SAFE STATE: fault {now[1]}", "plant")]
            return [log_entry(time_ns, "info", f"plant running (fault {now[1]})", "plant")]
        if topic == "car/truth":
            engaged = payload.get("car_engaged")
            before, self._engaged = self._engaged, engaged
            if engaged == before or (before is None and not engaged):
                return []  # no change, or a car not engaged yet says nothing new
            return [log_entry(time_ns, "info",
                              f"car {'engaged' if engaged else 'disengaged'} at t = "
                              f"{_number(payload.get('t_s'), 2)} s", "car")]
        if topic == "bridge/undecodable":
            arbitration_id = payload.get("arbitration_id")
            ident = (f"0x{arbitration_id:03X}" if isinstance(arbitration_id, int)
                     and not isinstance(arbitration_id, bool) else "?")
            return [log_entry(time_ns, "warning",
                              f"undecodable frame {ident}: {payload.get('reason', '?')}: "
                              f"{payload.get('message', '')}", "bridge")]
        return []
