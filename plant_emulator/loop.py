"""The plant emulator node: model (5) in (simulated) real time on a CAN bus.

Built from the link's vehicle end (:class:`link.vehicle_end.VehicleEnd`:
command and heartbeat checks, E2E validity, supervision with the re-arm
handshake, held fresh commands, state and status frames), shared with the
vehicle gateway, plus the physics: model (5) by RK4 with the held inputs, and
the plant's safe-state outputs (``plant_emulator/safety.py``).

One :meth:`PlantNode.step` is one integration step (1 kHz by default) and
does that step's non-blocking work, in this order:

1. receive: drain the bus, check and act on every frame (the vehicle end);
2. supervise: heartbeat lost after 3 missed periods, never armed, no fresh
   command while arming -> the latched safe state;
3. on a state-sample instant (every ``state_period_s``, the DBC cycle time):
   send the state sample; every ``status_period_s`` the status;
4. one RK4 step of model (5) with the held inputs (or the safe-state outputs).

The same node runs in its own process on a :class:`MonotonicClock`
(:func:`run_realtime`: absolute deadlines, lag counted) or interleaved
with the controller on one :class:`SimulatedClock` (``hil run`` on the
``virtual`` bus). A command received during step k is applied from step
k+1 on: the emulated transport delay is one integration step (1 ms) plus
whatever the bus adds.

Standstill hold: while the plant is not commanded (waiting for the first
armed heartbeat, re-arming, or in the safe state), friction and brakes stop
the vehicle, they do not reverse it: when a step would make u negative, the
vehicle stays where it was with u = v = r = 0 (model (5) on its own would roll
backwards under the rolling-resistance term). While commanded, model (5) runs
as printed, exactly as in the offline simulator (u may become negative there too).
"""
from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import can
import numpy as np

from hil_common.codec import Codec
from hil_common.looptiming import LoopTimer
from hil_common.port import BusPort
from link.vehicle_end import VehicleEnd, VehicleEndConfig
from plant_emulator.model import VehicleParams, rk4_advance
from plant_emulator.safety import SafeStateParams, safe_steering_rad, safe_traction_n

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class PlantConfig:
    step_s: float = 0.001  # RK4 integration step (1 kHz) [s]
    link: VehicleEndConfig = field(default_factory=VehicleEndConfig)  # cycle times, checks
    safe: SafeStateParams = field(default_factory=SafeStateParams)
    # while NOT commanded the vehicle is held at standstill (see the module doc);
    # while commanded, model (5) runs as printed, as in the offline simulator
    standstill_hold: bool = True

    def __post_init__(self) -> None:
        if not (self.step_s > 0 and math.isfinite(self.step_s)):
            raise ValueError(f"step_s must be > 0, got {self.step_s!r}")
        for name in ("state_period_s", "status_period_s"):
            ratio = getattr(self.link, name) / self.step_s
            if ratio < 1 or abs(ratio - round(ratio)) > 1e-6:
                raise ValueError(f"{name} must be a whole multiple of step_s ({self.step_s} s)")

    @classmethod
    def from_codec(cls, codec: Codec, **overrides: Any) -> "PlantConfig":
        """Cycle times from the DBC (the single source); ``overrides`` win, by
        field name of this class or of :class:`VehicleEndConfig`."""
        link_fields = {f.name for f in dataclasses.fields(VehicleEndConfig)}
        link = {k: v for k, v in overrides.items() if k in link_fields}
        own = {k: v for k, v in overrides.items() if k not in link_fields and v is not None}
        return cls(link=VehicleEndConfig.from_codec(codec, **link), **own)


class PlantNode:
    """Model (5) behind the vehicle end of the link."""

    def __init__(self, bus: can.BusABC, codec: Codec, initial_state: Any,
                 params: VehicleParams | None = None, config: PlantConfig | None = None,
                 start_s: float = 0.0,
                 on_applied: Callable[[float, str, float], None] | None = None) -> None:
        self.codec = codec
        self.params = params or VehicleParams()
        self.config = config or PlantConfig.from_codec(codec)
        state = np.asarray(initial_state, dtype=float)
        if state.shape != (6,) or not np.all(np.isfinite(state)):
            raise ValueError(f"initial_state must be 6 finite numbers, got {initial_state!r}")
        self.state: tuple[float, ...] = tuple(float(value) for value in state)  # x, y, ψ, u, v, r
        # warm-up: the integrator may be JIT-compiled on first use (seconds); never
        # inside the deadline loop
        rk4_advance(self.state, 0.0, 0.0, 1e-3, 1, self.params)
        self.port = BusPort(bus, "plant", log_interval_s=self.config.link.log_interval_s,
                            logger_=logger)
        self.link = VehicleEnd(self.port, codec, self.config.link, start_s,
                               on_applied=on_applied)
        self.supervisor = self.link.supervisor
        self.start_s = start_s
        self.step_index = 0
        self._steps_per_state = round(self.config.link.state_period_s / self.config.step_s)
        self._steps_per_status = round(self.config.link.status_period_s / self.config.step_s)
        self.applied_traction_n = 0.0  # T actually applied in the last step
        self.applied_steering_rad = 0.0
        self.overruns = 0  # set by the real-time shell

    # ------------------------------------------------------------ time
    @property
    def time_s(self) -> float:
        """Plant (simulated) time of the state about to be integrated [s]."""
        return self.start_s + self.step_index * self.config.step_s

    @property
    def held_traction_n(self) -> float | None:
        return self.link.held_traction_n

    @property
    def held_steering_rad(self) -> float | None:
        return self.link.held_steering_rad

    # ------------------------------------------------------------ step
    def _inputs(self) -> tuple[float, float]:
        link = self.link
        if link.commands_applied:
            return link.held_traction_n, link.held_steering_rad
        if link.safe_outputs:
            safe, dt = self.config.safe, self.config.step_s
            return (safe_traction_n(self.applied_traction_n, float(self.state[3]), dt, safe),
                    safe_steering_rad(self.applied_steering_rad, dt, safe))
        return 0.0, 0.0  # waiting for the first armed controller

    def step(self, now_s: float) -> None:
        """One integration step's work (non-blocking): :meth:`begin_step` then
        :meth:`end_step`."""
        self.begin_step(now_s)
        self.end_step(now_s)

    def begin_step(self, now_s: float) -> None:
        """Receive and check frames, supervise, send the frames due now."""
        self.link.receive(now_s)
        self.link.supervise(now_s)
        if self.step_index % self._steps_per_state == 0:
            self.link.send_state(now_s, self.state)
        if self.step_index % self._steps_per_status == 0:
            self.link.send_status(now_s, self.overruns)

    def end_step(self, now_s: float, receive: bool = False) -> None:
        """(Optionally receive again, then) integrate one step with the held inputs.

        The embedded run calls ``begin_step``, lets the controller answer the
        state frames, and calls ``end_step(receive=True)``: the command computed
        from x(t_k) is applied from t_k on, as in the offline simulator (no
        transport delay). The process loop calls :meth:`step`: a command is
        applied from the step after the one in which it arrived."""
        if receive:
            self.link.receive(now_s)
        traction, steering = self._inputs()
        self.applied_traction_n, self.applied_steering_rad = traction, steering
        new_state = rk4_advance(self.state, traction, steering, self.config.step_s, 1,
                                self.params)
        if new_state[3] < 0.0 and self.config.standstill_hold \
                and not self.link.commands_applied:
            new_state = standstill(self.state)
        if not all(math.isfinite(value) for value in new_state):
            # cannot happen with finite bounded inputs; never propagate NaN
            self.port.log.warning("nan_state", now_s, "plant state became non-finite; held")
        else:
            self.state = new_state
        self.step_index += 1

    # --------------------------------------------------------- summary
    def summary(self) -> dict[str, Any]:
        return {
            "node": "plant",
            "time_s": self.time_s,
            "steps": self.step_index,
            **self.link.summary(),
            "overruns": self.overruns,
            "final_state": dict(zip(("x_m", "y_m", "psi_rad", "u_mps", "v_mps", "r_radps"),
                                    self.state)),
        }


def standstill(state: tuple[float, ...]) -> tuple[float, ...]:
    """The vehicle held at rest where it is: brakes and friction stop it, they do
    not reverse it (model (5) alone would roll backwards under the rolling
    resistance, and move the pose with the negative u of the RK4 stages)."""
    return (state[0], state[1], state[2], 0.0, 0.0, 0.0)


def run_realtime(node: PlantNode, clock: Any, should_stop: Callable[[], bool],
                 duration_s: float | None = None, resync_after_s: float = 0.1) -> dict[str, Any]:
    """The plant process's loop: one ``step`` per integration step on absolute deadlines of
    ``clock`` (a :class:`~hil_common.clock.MonotonicClock`). A late cycle is
    caught up (the next ones do not sleep), so simulated time does not drift;
    a cycle starting more than one period late is an overrun (counted, also in
    PlantStatus). More than ``resync_after_s`` behind: the deadlines are reset
    to now (counted as a resync). Returns the timing report."""
    import gc

    step = node.config.step_s
    timer = LoopTimer(clock.wall_seconds(step))
    gc.collect()
    gc.freeze()  # what exists now is never scanned again: shorter collector pauses
    deadline = clock.now()
    resyncs = 0
    end = None if duration_s is None else deadline + duration_s
    while not should_stop():
        if end is not None and deadline >= end:
            break
        clock.sleep_until(deadline)
        start_wall = time.monotonic()
        now = clock.now()
        timer.record(start_wall, clock.wall_deadline(deadline))
        node.overruns = timer.overruns
        node.step(now)
        deadline += step
        if now - deadline > resync_after_s:
            resyncs += 1
            logger.warning("plant loop %.1f ms behind: deadlines reset (resync %d)",
                           (now - deadline) * 1e3, resyncs)
            deadline = now
    report = timer.report()
    report["resyncs"] = resyncs
    report["time_scale"] = getattr(clock, "time_scale", 1.0)
    return report
