"""Heartbeat supervision and the plant's latched safe state (pure; time passed in).

States of :class:`HeartbeatSupervisor`:

``waiting``  no heartbeat seen yet. Commands are not applied (T = 0 N,
             δ = 0 rad held). If no heartbeat arrives within
             ``never_armed_timeout_s`` of the plant's start -> ``safe``
             with fault ``never_armed``.
``active``   the controller is alive and armed (heartbeat mode ``running``,
             armed flag set). Commands are applied (zero-order hold).
             -> ``safe`` when no valid heartbeat for ``missed_periods``
             heartbeat periods (fault ``heartbeat_lost``) or when a heartbeat
             says the controller stops or faulted (mode ``stopping``/``fault``,
             or armed cleared: fault ``controller_stopping``/``controller_fault``).
``safe``     latched. Commands are ignored; T ramps from the held value to a
             bounded braking force (``SafeStateParams``) until the vehicle
             stands still, then 0 N; δ is held at its last valid value.
             Released only by a **re-arm**: after entering ``safe`` the plant
             must see a heartbeat that is *not* (running and armed) followed
             by one that is (for ``never_armed`` an idle heartbeat just before
             the latch counts). A controller that merely keeps sending "running"
             (e.g. after a bus glitch) does not release it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

WAITING = "waiting"
ACTIVE = "active"
SAFE = "safe"


@dataclass(frozen=True)
class SafeStateParams:
    brake_force_n: float = 3000.0  # bounded braking force held in the safe state (|T|) [N] (~0.2 g)
    ramp_rate_nps: float = 6000.0  # rate at which T moves to -brake_force_n [N/s]
    standstill_speed_mps: float = 0.01  # below this the vehicle counts as stopped [m/s]

    def __post_init__(self) -> None:
        for name in ("brake_force_n", "ramp_rate_nps", "standstill_speed_mps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"SafeStateParams.{name} must be finite and >= 0, got {value!r}")


def safe_traction_n(held_traction_n: float, speed_mps: float, dt_s: float,
                    params: SafeStateParams) -> float:
    """One step of the safe-state traction ramp: from the currently applied
    T towards -brake_force_n at ramp_rate_nps; 0 N once stopped."""
    if speed_mps <= params.standstill_speed_mps:
        return 0.0
    target = -params.brake_force_n
    step = params.ramp_rate_nps * dt_s
    if held_traction_n > target + step:
        return held_traction_n - step
    if held_traction_n < target - step:  # braking harder than the bound: relax to it
        return held_traction_n + step
    return target


class HeartbeatSupervisor:
    """Supervises ControllerHeartbeat frames; owns the latched safe state."""

    def __init__(self, start_s: float, heartbeat_period_s: float, missed_periods: int = 3,
                 never_armed_timeout_s: float | None = None) -> None:
        if heartbeat_period_s <= 0 or missed_periods < 1:
            raise ValueError("heartbeat period must be > 0 and missed_periods >= 1")
        self.timeout_s = heartbeat_period_s * missed_periods  # [s]
        self.never_armed_timeout_s = (self.timeout_s if never_armed_timeout_s is None
                                      else never_armed_timeout_s)  # [s]
        self.start_s = start_s
        self.state = WAITING
        self.fault = "none"
        self.last_heartbeat_s: float | None = None
        self._seen_not_running_since_safe = False
        self.transitions: list[tuple[float, str, str]] = []  # (t, new state, fault)
        self.heartbeats = 0
        self._last_heartbeat_running: bool | None = None

    def _enter(self, now_s: float, state: str, fault: str) -> None:
        self.state = state
        self.fault = fault
        self.transitions.append((now_s, state, fault))
        if state == SAFE:
            # a controller that was alive but idle when "never_armed" latched
            # arms with its next running heartbeat (that is an arming edge)
            self._seen_not_running_since_safe = (
                fault == "never_armed" and self._last_heartbeat_running is False)

    @property
    def commands_applied(self) -> bool:
        return self.state == ACTIVE

    @property
    def safe_state(self) -> bool:
        return self.state == SAFE

    def on_heartbeat(self, now_s: float, mode: str, armed: bool) -> None:
        self.heartbeats += 1
        self.last_heartbeat_s = now_s
        running = mode == "running" and bool(armed)
        self._last_heartbeat_running = running
        if self.state == WAITING:
            if running:
                self._enter(now_s, ACTIVE, "none")
        elif self.state == ACTIVE:
            if not running:
                self._enter(now_s, SAFE, "controller_fault" if mode == "fault" else "controller_stopping")
        else:  # SAFE: released only by the re-arm edge
            if not running:
                self._seen_not_running_since_safe = True
            elif self._seen_not_running_since_safe:
                self._enter(now_s, ACTIVE, "none")

    def poll(self, now_s: float) -> None:
        if self.state == WAITING and now_s - self.start_s > self.never_armed_timeout_s:
            self._enter(now_s, SAFE, "never_armed")
        elif self.state == ACTIVE and self.last_heartbeat_s is not None \
                and now_s - self.last_heartbeat_s > self.timeout_s:
            self._enter(now_s, SAFE, "heartbeat_lost")
