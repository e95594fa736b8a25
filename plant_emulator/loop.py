"""The plant emulator node: model (5) in (simulated) real time on a CAN bus.

Built from the link's vehicle end (:class:`hil.link.vehicle_end.VehicleEnd`:
command and heartbeat checks, E2E validity, supervision with the re-arm
handshake, held fresh commands, state and status frames), shared with the
vehicle gateway, plus the physics: model (5) by RK4 with the held inputs, and
the plant's safe-state outputs (``plant_emulator/safety.py``).

Plant time is a grid of *instants* t_k = start + k·h (h = ``step_s``, 1 ms).
The physics is a function of the frames received and of their receive
times only, never of when the loop happens to run (docs/hil-runtime.md, "Time
model"). At each instant, in this order:

1. *open*: handle the frames received since the previous instant
   (t_{k-1} < t_rx ≤ t_k, and any that came in after their instant had
   passed), supervise at t_k (heartbeat lost after 3 missed periods, never
   armed, no fresh command while arming -> the latched safe state), and send
   the frames due at t_k: the state sample x(t_k) every ``state_period_s``,
   the status every ``status_period_s`` (the DBC's cycle times);
2. *close*: handle what arrived at t_k itself after the sends (on a simulated
   clock: the controller's answer to x(t_k)), then one step of the steering
   actuator towards the δ command, then one RK4 step of model (5) from t_k to
   t_{k+1} with the held T and the applied δ (or the safe-state outputs).

The steering actuator (:mod:`plant_emulator.actuator`, ``PlantConfig.actuator``)
sits between the δ command and model (5) in every supervision state: the
road-wheel angle moves towards the command by at most
``steering_rate_limit_radps·step_s`` per sub-step, the offline simulator's
actuator step for step. The command is the held δ while active, the safe
state's steering rule while the safe-state outputs act (it starts from the
road-wheel angle at the entry, so ``hold`` stops the wheels where they are and
never carries on towards the value commanded before the fault), 0 rad while
waiting. Without a limit (the default, inf) the applied δ is the command, bit
for bit. With a limit, every state period's mean applied δ goes to the applied
record as a ``steering_applied`` row (see :meth:`PlantNode.summary` for the
actuator's counters).

So a command is applied from the first instant at or after its receive
timestamp (``msg.timestamp`` mapped to plant time: the bus's time base, see
:mod:`hil.common.clock`): exactly at it on a simulated clock, less than one
sub-step after it on a real one. A loop that wakes late processes the
instants it missed, in order, with the same frames at the same instants: the
state frames go out late, the trajectory is the same.

The same node runs in its own process on a :class:`MonotonicClock`
(:class:`PlantTask` in the one deadline loop of every node,
:mod:`hil.common.nodeloop`: it wakes for the send instants only, the state
frame being the one hard deadline) or interleaved with the controller on one
:class:`SimulatedClock` (``hil run`` on the ``virtual`` bus: ``begin_step``,
the controller, ``end_step(receive=True)`` every 1 ms; no transport delay, as
offline).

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
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from hil.common.looptiming import Reservoir
from hil.common.nodeloop import DeadlineLoop
from hil.common.port import BusPort
from hil.link.vehicle_end import VehicleEnd, VehicleEndConfig
from plant_emulator.actuator import ActuatorParams, steering_actuator_step
from plant_emulator.model import VehicleParams, model_coefficients, rk4_advance
from plant_emulator.safety import SafeStateParams, safe_steering_rad, safe_traction_n, standstill

if TYPE_CHECKING:
    import can

    from hil.common.codec import Codec
    from hil.common.rttuning import LoopTuning

logger = logging.getLogger(__name__)

# a receive time within this of an instant is at that instant [sub-steps]; far
# below any clock's resolution, far above the rounding of k * step_s
_GRID_TOLERANCE = 1e-6


@dataclass(frozen=True)
class PlantConfig:
    step_s: float = 0.001  # RK4 integration sub-step h (1 kHz) [s]
    link: VehicleEndConfig = field(default_factory=VehicleEndConfig)  # cycle times, checks
    safe: SafeStateParams = field(default_factory=SafeStateParams)
    # the steering actuator between the δ command and model (5); default: no rate limit
    actuator: ActuatorParams = field(default_factory=ActuatorParams)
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
    def from_codec(cls, codec: Codec, **overrides: Any) -> PlantConfig:
        """Cycle times from the DBC (the single source); ``overrides`` win, by
        field name of this class or of :class:`VehicleEndConfig`."""
        link_fields = {f.name for f in dataclasses.fields(VehicleEndConfig)}
        link = {k: v for k, v in overrides.items() if k in link_fields}
        own = {k: v for k, v in overrides.items() if k not in link_fields and v is not None}
        return cls(link=VehicleEndConfig.from_codec(codec, **link), **own)


class PlantNode:
    """Model (5) behind the vehicle end of the link, integrated on the instant grid."""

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
        self._coefficients = model_coefficients(self.params)  # once, not every sub-step
        # warm-up: the integrator may be JIT-compiled on first use (seconds); never
        # inside the deadline loop
        rk4_advance(self.state, 0.0, 0.0, 1e-3, 1, self._coefficients)
        self.port = BusPort(bus, "plant", log_interval_s=self.config.link.log_interval_s,
                            logger_=logger)
        self._on_applied = on_applied
        self.link = VehicleEnd(self.port, codec, self.config.link, start_s,
                               on_applied=self._command_applied)
        self.supervisor = self.link.supervisor
        self.start_s = start_s
        self.step_index = 0  # sub-steps integrated: ``state`` is x(time_s)
        self._opened = False  # the instant time_s is opened (handled, supervised, sent)
        self._steps_per_state = round(self.config.link.state_period_s / self.config.step_s)
        self._steps_per_status = round(self.config.link.status_period_s / self.config.step_s)
        self.applied_traction_n = 0.0  # T actually applied in the last sub-step
        self.applied_steering_rad = 0.0  # road-wheel angle δ model (5) got in the last sub-step
        self.steering_command_rad = 0.0  # δ command at the actuator's input in that sub-step
        # the safe state's steering command (None: the safe-state outputs are not acting)
        self._safe_steering_rad: float | None = None
        self._steering_limited = math.isfinite(self.config.actuator.steering_rate_limit_radps)
        # the applied δ of the current state period (recorded with a rate limit only)
        self._period_steering: list[float] = []
        self._period_start_s = 0.0
        self.steering_limited_steps = 0  # sub-steps in which the command was out of reach
        self.steering_max_step_rad = 0.0  # largest |change of the applied δ| in one sub-step
        self.steering_max_lag_rad = 0.0  # largest |command - applied δ| after a sub-step
        self.overruns = 0  # set by the real-time shell (PlantStatus.Overruns)
        # receive times: msg.timestamp -> plant seconds (None: the stamps are plant
        # time, as on a simulated clock); stamps further than bus_time_lead_s ahead
        # of the time the node was given are not believed (clamped, counted)
        self.bus_time: Callable[[float], float] | None = None
        self.bus_time_lead_s = 0.0
        # an instant is closed by ``advance`` only this long after it [plant s]:
        # every frame stamped at or before it has arrived by then
        self.bus_delivery_s = 0.0
        self._pending: deque[tuple[int, float, can.Message]] = deque()  # (instant, t_rx, msg)
        self._last_rx_s = -math.inf  # receive times never go back in arrival order
        self._handling_rx_s = 0.0
        self.rx_time_clamped = 0  # frames whose stamp was not believed
        # command application time error: instant applied - receive time [plant s]
        self.application_error = Reservoir()
        self.commands_late = 0  # commands applied after the instant of their receive time
        self.on_state_sent: Callable[[float], None] | None = None  # (nominal instant)

    # ------------------------------------------------------------ time
    @property
    def time_s(self) -> float:
        """Plant time of the integrated state, the instant being processed [s]."""
        return self.start_s + self.step_index * self.config.step_s

    @property
    def held_traction_n(self) -> float | None:
        return self.link.held_traction_n

    @property
    def held_steering_rad(self) -> float | None:
        return self.link.held_steering_rad

    def next_send_time(self) -> float:
        """The next instant at which a frame is due (state or status) that has
        not been opened yet [plant s]: what the real-time loop waits for."""
        k = self.step_index + (1 if self._opened else 0)
        due = min(-(-k // n) * n for n in (self._steps_per_state, self._steps_per_status))
        return self.start_s + due * self.config.step_s

    # ------------------------------------------------------------ stepping
    def advance(self, now_s: float) -> None:
        """The real-time call: take what the bus has received, then process every
        instant up to ``now_s`` (opened; closed when before ``now_s``): frames
        due by then are sent, late if ``now_s`` is late."""
        self._receive(now_s)
        self._process(now_s, close_at_now=False)

    def begin_step(self, now_s: float) -> None:
        """Receive, then open the instant at ``now_s`` (handle, supervise, send
        the frames due); the instants before it are closed first."""
        self.advance(now_s)

    def end_step(self, now_s: float, receive: bool = False) -> None:
        """(Optionally receive again, then) close the instant at ``now_s``:
        handle what arrived at it and integrate one sub-step.

        The embedded run calls ``begin_step``, lets the controller answer the
        state frames, and calls ``end_step(receive=True)``: the command computed
        from x(t_k), stamped t_k, is applied from t_k on, as in the offline
        simulator. With ``receive=False`` it is taken at the next instant: a
        transport delay of one sub-step (``run_embedded(transport_delay=True)``)."""
        if receive:
            self._receive(now_s)
        self._process(now_s, close_at_now=True)

    def step(self, now_s: float) -> None:
        """One whole instant at ``now_s``: :meth:`begin_step` then :meth:`end_step`."""
        self.begin_step(now_s)
        self.end_step(now_s)

    def use_clock(self, clock: Any, epoch_s: float = 0.0) -> None:
        """Receive times from ``clock``'s mapping of bus timestamps, minus
        ``epoch_s`` (the clock's reading at plant time 0)."""
        to_clock = clock.from_bus_timestamp
        self.bus_time = (lambda stamp: to_clock(stamp) - epoch_s) if epoch_s else to_clock
        self.bus_time_lead_s = clock.bus_time_lead_s
        # below half a sub-step, so that the instant due at a deadline is opened then
        self.bus_delivery_s = min(clock.bus_delivery_s * getattr(clock, "time_scale", 1.0),
                                  0.5 * self.config.step_s)

    # ------------------------------------------------------------ internals
    def _receive(self, now_s: float) -> None:
        """Drain the bus; each frame gets its receive time and its instant."""
        step = self.config.step_s
        limit = now_s + self.bus_time_lead_s
        bus_time = self.bus_time
        pending = self._pending
        # the port's own clock (health, rate-limited logs) runs on the instants
        for msg in self.port.receive(self.time_s):
            stamp = msg.timestamp
            rx = stamp if bus_time is None else bus_time(stamp)
            effective = rx
            if not effective <= limit:  # also NaN: a stamp from another time base
                self.rx_time_clamped += 1
                effective = now_s
                if not math.isfinite(rx):
                    rx = now_s
            if effective < self._last_rx_s:
                effective = self._last_rx_s
            self._last_rx_s = effective
            pending.append((math.ceil((effective - self.start_s) / step - _GRID_TOLERANCE),
                            rx, msg))

    def _process(self, now_s: float, close_at_now: bool) -> None:
        tolerance = _GRID_TOLERANCE * self.config.step_s
        open_until = now_s + tolerance
        # ``advance`` leaves open the instant at now_s (a simulated clock's frames
        # stamped now_s may still come) and those still within the delivery time
        close_before = now_s + tolerance if close_at_now else \
            now_s - max(tolerance, self.bus_delivery_s)
        while True:
            t = self.time_s
            if t > open_until:
                return
            if not self._opened:
                self._open(t)
            if t >= close_before:
                return
            self._close(t)

    def _handle_due(self, t: float) -> None:
        pending = self._pending
        k = self.step_index
        while pending and pending[0][0] <= k:
            _, rx, msg = pending.popleft()
            self._handling_rx_s = rx
            self.link.handle(msg, t)

    def _command_applied(self, now_s: float, command: str, value: float) -> None:
        error = now_s - self._handling_rx_s
        self.application_error.add(error)
        if error >= self.config.step_s * (1.0 - _GRID_TOLERANCE):
            self.commands_late += 1
        if self._on_applied is not None:
            self._on_applied(now_s, command, value)

    def _open(self, t: float) -> None:
        self._handle_due(t)
        self.link.supervise(t)
        k = self.step_index
        if k % self._steps_per_state == 0:
            self.link.send_state(t, self.state)
            if self.on_state_sent is not None:
                self.on_state_sent(t)
        if k % self._steps_per_status == 0:
            self.link.send_status(t, self.overruns)
        self._opened = True

    def _inputs(self) -> tuple[float, float]:
        """(T applied, δ command at the actuator's input) for the next sub-step."""
        link = self.link
        if link.commands_applied:
            self._safe_steering_rad = None
            traction_n, steering_rad = link.held_traction_n, link.held_steering_rad
            assert traction_n is not None and steering_rad is not None, "applied: both held"
            return traction_n, steering_rad
        if link.safe_outputs:
            safe, dt = self.config.safe, self.config.step_s
            # the rule acts on its own command, from the road-wheel angle at the entry
            previous = self.applied_steering_rad if self._safe_steering_rad is None \
                else self._safe_steering_rad
            self._safe_steering_rad = safe_steering_rad(previous, dt, safe)
            return (safe_traction_n(self.applied_traction_n, float(self.state[3]), dt, safe),
                    self._safe_steering_rad)
        self._safe_steering_rad = None
        return 0.0, 0.0  # waiting for the first armed controller

    def _steer(self, t: float, command: float) -> float:
        """One sub-step of the steering actuator: the road-wheel angle model (5) gets."""
        previous = self.applied_steering_rad
        steering = steering_actuator_step(previous, command, self.config.step_s,
                                          self.config.actuator)
        if not self._steering_limited:
            return steering  # the command itself
        if steering != command:
            self.steering_limited_steps += 1
        self.steering_max_step_rad = max(self.steering_max_step_rad, abs(steering - previous))
        self.steering_max_lag_rad = max(self.steering_max_lag_rad, abs(command - steering))
        period = self._period_steering
        if self.step_index % self._steps_per_state == 0:
            period.clear()
            self._period_start_s = t
        period.append(steering)
        if (self.step_index + 1) % self._steps_per_state == 0:
            # the mean over the period, as the offline simulator records it (an
            # unchanged angle as it is, bit for bit)
            mean = period[0] if period.count(period[0]) == len(period) else \
                math.fsum(period) / len(period)
            if self._on_applied is not None:
                self._on_applied(self._period_start_s, "steering_applied", mean)
        return steering

    def _close(self, t: float) -> None:
        self._handle_due(t)
        traction, command = self._inputs()
        steering = self._steer(t, command)
        self.applied_traction_n, self.applied_steering_rad = traction, steering
        self.steering_command_rad = command
        new_state = rk4_advance(self.state, traction, steering, self.config.step_s, 1,
                                self._coefficients)
        if new_state[3] < 0.0 and self.config.standstill_hold \
                and not self.link.commands_applied:
            new_state = standstill(self.state)
        if not all(math.isfinite(value) for value in new_state):
            # cannot happen with finite bounded inputs; never propagate NaN
            self.port.log.warning("nan_state", t, "plant state became non-finite; held")
        else:
            self.state = new_state
        self.step_index += 1
        self._opened = False

    # --------------------------------------------------------- summary
    def summary(self) -> dict[str, Any]:
        return {
            "node": "plant",
            "time_s": self.time_s,
            "steps": self.step_index,
            **self.link.summary(),
            "overruns": self.overruns,
            "command_application": {
                "error_ms": self.application_error.percentiles(),
                "exact": self.application_error.zeros,
                "late": self.commands_late,
                "sub_step_ms": self.config.step_s * 1e3,
                "rx_time_clamped": self.rx_time_clamped,
            },
            "steering_actuator": self._actuator_summary(),
            "final_state": dict(zip(("x_m", "y_m", "psi_rad", "u_mps", "v_mps", "r_radps"),
                                    self.state)),
        }

    def _actuator_summary(self) -> dict[str, Any]:
        last = {"applied_rad": self.applied_steering_rad, "command_rad": self.steering_command_rad}
        if not self._steering_limited:
            return {"rate_limit_radps": None, **last}  # the applied δ is the command
        return {"rate_limit_radps": self.config.actuator.steering_rate_limit_radps,
                "limited_steps": self.steering_limited_steps,
                "max_step_rad": self.steering_max_step_rad,
                "max_lag_rad": self.steering_max_lag_rad, **last}


class PlantTask:
    """The plant node as a task of :class:`hil.common.nodeloop.DeadlineLoop`: it
    wakes only for the instants at which frames are due (the state frame,
    100 Hz, is the one hard deadline), integrates up to them ahead of time
    (``prepare``) and at them takes the last frames and sends.

    Plant time is the clock's time minus its reading when the loop starts (so
    a node built before its loop starts at its own t = 0); bus timestamps map
    to it through ``clock.from_bus_timestamp``. A late wake-up sends late and
    processes every missed instant in order: nothing is skipped, the
    trajectory does not change (the loop's catch-up rule, with no resync)."""

    def __init__(self, node: PlantNode, duration_s: float | None = None) -> None:
        self.node = node
        self.duration_s = duration_s
        self.epoch = 0.0
        self._last = math.inf
        self._loop: Any = None

    def begin(self, loop: Any) -> None:
        node, clock = self.node, loop.clock
        self._loop = loop
        self.epoch = clock.now() - node.time_s
        node.use_clock(clock, self.epoch)
        epoch = self.epoch
        node.on_state_sent = lambda instant: loop.sent(epoch + instant)
        # with a duration: the instants before node.time_s + duration_s, none after
        # (a late last wake-up must not process more)
        if self.duration_s is not None:
            self._last = node.time_s + self.duration_s - 0.5 * node.config.step_s

    def next_deadline(self, now: float) -> float | None:
        due = self.node.next_send_time()
        return None if due > self._last else self.epoch + due

    def prepare(self, now: float) -> None:
        self.node.advance(min(now - self.epoch, self._last))

    def due(self, now: float, deadline: float) -> None:
        self.node.advance(min(now - self.epoch, self._last))
        self.node.overruns = self._loop.timer.overruns

    def end(self) -> None:
        self.node.on_state_sent = None


def run_realtime(node: PlantNode, clock: Any, should_stop: Callable[[], bool],
                 duration_s: float | None = None, tuning: LoopTuning | None = None,
                 on_ready: Callable[[], None] | None = None) -> dict[str, Any]:
    """The plant's process loop: :class:`PlantTask` in the one deadline loop
    (:class:`hil.common.nodeloop.DeadlineLoop`; ``tuning``: its gc policy,
    ``prepare_s``, SCHED_FIFO, mlock). Returns the timing report."""
    loop = DeadlineLoop(clock, node.config.link.state_period_s, tuning=tuning,
                        should_stop=should_stop, max_catch_up_s=None, on_ready=on_ready)
    task = PlantTask(node, duration_s)
    try:
        report = loop.run(task)
    finally:
        task.end()
    report["sub_step_ms"] = node.config.step_s * 1e3
    return report
