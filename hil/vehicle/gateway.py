"""The vehicle gateway: the link's vehicle end towards the controller, a car port
towards the car (docs/vehicle.md).

Built from the same part as the plant emulator,
:class:`hil.link.vehicle_end.VehicleEnd` (the controller cannot tell the two
apart: E2E checks, heartbeat supervision with the re-arm handshake, fresh
commands, state and status frames), and the car side,
:class:`hil.vehicle.carside.CarSide` (opendbc's car port: the car's frames at the
car's cadence, its counters, checksums and limits; CarState; the pose
estimator). One :meth:`GatewayNode.step` is one 10 ms cycle:

1. the link: receive and check the controller's frames, supervise;
2. the car: ``engaged`` = the link applies commands (arming done, fresh T and
   δ held); the car side engages on its rising edge when the car allows it,
   and sends the car's command frames (the held values, or the port's
   disengage path: lateral and longitudinal inactive, a braking request);
3. the estimate: X, Y, ψ, u, v, r from the car's sensors, sent as the state
   sample while it is valid (and the car could be engaged); the status every
   status period.

Time: a cycle is the cycle of its nominal instant t_n = start + n·10 ms,
whenever the loop gets to run it (:class:`hil.common.nodeloop.PeriodicTask`
with ``at_instant``): it takes the link's and the car's frames received at or
before t_n (:mod:`hil.common.arrivals`; later ones wait for the next cycle),
supervises at t_n, steps the car side and the estimator at t_n and sends the
estimate of t_n. A late cycle therefore sends the sample an on-time one would
have sent, only later: consecutive samples are one state period apart in
the vehicle's motion, as the controller's one-period plausibility check
assumes (the plant emulator's rule, docs/hil-runtime.md "Time model"). The
state's alive counter counts instants, not transmissions: an instant without
a sample (no valid estimate, or skipped when the loop restarted its
deadlines after falling far behind) is a lost sample to the controller, never
a sample that seems to follow the previous one by one period.

Safety: the car is engaged only while the link is active and the car port
allows it; the link's safe state (heartbeat lost, controller fault or stop,
bus fault) disengages the car in the same cycle, and the port's next command
frame carries it (the deadline: the heartbeat timeout, + one cycle, + the
car's command period). A car-side disengage while the link is active (a
blocker: driver override, EPS/ACC fault, CarState invalid) puts the link in
its safe state (fault ``car_disengaged``): the controller faults and must
re-arm, and the car re-engages only on a new rising edge.
"""
from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from hil.common.arrivals import ArrivalQueue
from hil.common.e2e import COUNTER_MODULO
from hil.common.port import BusPort
from hil.link.vehicle_end import VehicleEnd, VehicleEndConfig

if TYPE_CHECKING:
    import can

    from hil.common.codec import Codec

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class GatewayConfig:
    # the link: cycle times from the DBC; a car takes ~0.5-1 s before its CarState
    # is valid (opendbc's parser, the slowest message's rate), so the controller is
    # given longer than the plant emulator's 0.3 s to arm
    link: VehicleEndConfig = field(
        default_factory=lambda: VehicleEndConfig(never_armed_timeout_s=5.0))

    @classmethod
    def from_codec(cls, codec: Codec, **overrides: Any) -> GatewayConfig:
        values = {"never_armed_timeout_s": 5.0, **{k: v for k, v in overrides.items()
                                                   if v is not None}}
        return cls(link=VehicleEndConfig.from_codec(codec, **values))


class GatewayNode:
    """VehicleEnd (link) + CarSide (car); one :meth:`step` per 10 ms."""

    def __init__(self, link_bus: can.BusABC, codec: Codec, car_side: Any,
                 config: GatewayConfig | None = None, start_s: float = 0.0,
                 on_applied: Callable[[float, str, float], None] | None = None) -> None:
        self.codec = codec
        self.config = config or GatewayConfig.from_codec(codec)
        self.port = BusPort(link_bus, "gateway", log_interval_s=self.config.link.log_interval_s,
                            logger_=logger)
        self.link = VehicleEnd(self.port, codec, self.config.link, start_s,
                               on_applied=on_applied)
        self.supervisor = self.link.supervisor
        self.car = car_side
        period = self.config.link.state_period_s
        self._steps_per_status = round(self.config.link.status_period_s / period)
        self.step_index = 0
        self.state_samples = 0
        self.withheld_samples = 0  # cycles without a valid estimate or with car blockers
        self.car_disengages = 0
        self.disengaged_at_s: float | None = None  # the last time the car went off
        self._was_engaged = False
        self._period_s = period
        self._link_arrivals = ArrivalQueue()  # the controller's frames by receive time
        self._last_instant_s: float | None = None
        self.skipped_instants = 0  # instants the loop never ran (a resync): lost samples
        self._lost_instants = 0  # instants without a sample since the last one sent

    def use_clock(self, clock: Any) -> None:
        """Receive times on ``clock`` (a node on its own clock: bus stamps mapped
        by ``clock.from_bus_timestamp``), for the link and the car side."""
        self._link_arrivals.use(clock.from_bus_timestamp, clock.bus_time_lead_s)
        use = getattr(self.car, "use_bus_time", None)
        if use is not None:
            use(clock.from_bus_timestamp, clock.bus_time_lead_s)

    def step(self, instant_s: float, now_s: float | None = None) -> None:
        """The cycle of instant ``instant_s``, run at clock time ``now_s`` (default
        the instant itself; later when the loop woke late): see the module
        docstring, "Time"."""
        now = instant_s if now_s is None else now_s
        link = self.link
        self._count_instant(instant_s)
        arrivals = self._link_arrivals
        for msg in self.port.receive(instant_s):
            arrivals.add(msg, msg.timestamp, now)
        for msg in arrivals.due(instant_s):
            link.handle(msg, instant_s)
        link.supervise(instant_s)
        engaged = link.commands_applied
        traction = link.held_traction_n if engaged else 0.0
        steering = link.held_steering_rad if engaged else 0.0
        self.car.step(instant_s, traction, steering, engaged, now_s=now)
        status = self.car.status()
        if self._was_engaged and not status.engaged:
            self.car_disengages += 1
            self.disengaged_at_s = instant_s
            if link.commands_applied:  # the car went off on its own: the link follows
                link.fault(instant_s, "car_disengaged")
        self._was_engaged = status.engaged
        estimate = self.car.estimate()
        if estimate.valid and status.car_state_valid and all(
                math.isfinite(v) for v in tuple(estimate)[1:7]):
            self._skip_lost_counters()
            link.send_state(instant_s, tuple(estimate)[1:7])
            self.state_samples += 1
        else:
            self._lost_instants += 1  # this instant's sample is lost, not moved
            self.withheld_samples += 1
        if self.step_index % self._steps_per_status == 0:
            link.send_status(instant_s)
        self.step_index += 1

    def _count_instant(self, instant_s: float) -> None:
        """Instants between the last cycle and this one that never ran (the loop
        restarted its deadlines) skip their sample counters."""
        last = self._last_instant_s
        self._last_instant_s = instant_s
        if last is None:
            return
        missed = round((instant_s - last) / self._period_s) - 1
        if missed > 0:
            self.skipped_instants += missed
            self._lost_instants += missed

    def _skip_lost_counters(self) -> None:
        """The sample about to be sent follows lost ones: its counter says so,
        by skipping one value per lost sample, up to half the 4-bit range (7
        lost: a step of 8). More cannot be said without ambiguity (16 lost read
        as a repeat, 15 as the next sample, and the frames after a large step
        fall back into the receiver's old window): the step is then 8, past
        any E2E window below half the range, which the controller reads as a
        new sequence (wrong sequence, resync, then a reference) and never as a
        sample one period after the last one."""
        lost = self._lost_instants
        if lost == 0:
            return
        self.link.sample_counter.skip(min(lost, COUNTER_MODULO // 2 - 1))
        self._lost_instants = 0

    def summary(self) -> dict[str, Any]:
        arrivals = self._link_arrivals
        return {"node": "gateway", "steps": self.step_index,
                "state_samples": self.state_samples, "withheld_samples": self.withheld_samples,
                "skipped_instants": self.skipped_instants,
                "link_frames_held_back": arrivals.held_back,
                "link_rx_time_clamped": arrivals.clamped,
                "car_disengages": self.car_disengages, "disengaged_at_s": self.disengaged_at_s,
                **self.link.summary(), "car_side": self.car.summary()}


def open_car_side(platform: Any, buses: Mapping[int, can.BusABC], origin: tuple[float, ...]
                  ) -> Any:
    """The car side of ``platform`` (a name or a resolved car,
    :func:`hil.vehicle.carport.resolve_car`) on ``buses`` (opendbc bus number -> bus)."""
    from hil.vehicle.carside import CarSide, CarSideConfig

    return CarSide(platform, buses, CarSideConfig(origin=(origin[0], origin[1], origin[2])))


def run_realtime(node: GatewayNode, clock: Any, should_stop: Callable[[], bool],
                 duration_s: float | None = None, tuning: Any = None,
                 on_step: Callable[[float], None] | None = None,
                 on_ready: Callable[[], None] | None = None) -> dict[str, Any]:
    """The gateway's process loop: :meth:`GatewayNode.step` every state period
    at the cycle's nominal instant (then ``on_step(instant)``, e.g. the
    car-command record) in the one deadline loop
    (:func:`hil.common.nodeloop.run_periodic` with ``at_instant``: absolute
    deadlines, a late cycle caught up, more than 0.1 s behind the deadlines
    restart at now, counted as resyncs), receive times on ``clock``."""
    from hil.common.nodeloop import run_periodic

    node.use_clock(clock)

    def step(instant_s: float, now_s: float) -> None:
        node.step(instant_s, now_s)
        if on_step is not None:
            on_step(instant_s)

    return run_periodic(step, clock, node.config.link.state_period_s, should_stop,
                        duration_s=duration_s, tuning=tuning, on_ready=on_ready,
                        at_instant=True)
