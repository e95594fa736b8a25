"""The interface the gateway's link side calls on the car side.

The link side (phase 2: the project's DBC, E2E checks, heartbeat
supervision, state frames) holds the last T and δ the controller sent and,
every 10 ms::

    frames = car_side.step(t_s, held_traction_n, held_steering_rad, engaged)
    estimate = car_side.estimate()          # -> the state frames for the controller

``engaged`` is the link side's verdict (heartbeat armed, E2E good). The car
side engages the car only on a rising edge of ``engaged`` while the car
allows it (CarState valid, cruise on, no fault, driver not braking, ...:
:func:`hil.vehicle.carport.engagement_blockers`); any blocker or ``engaged``
going False disengages it in the same call (the port's disengage path), and
it stays disengaged until ``engaged`` falls and rises again (re-arming never
resumes on its own). ``step`` never raises on bad input: non-finite commands
disengage (reason ``non_finite_command``).

:class:`FakeCarSide` is the in-memory stand-in (model (5) without a car
port, no frames) for testing the link side without opendbc.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

from controller_app.law.types import Measurement
from hil.common.codec import STATE_PERIOD_S
from plant_emulator.model import VehicleParams, rk4_advance


@dataclass(frozen=True)
class CarSideStatus:
    t_s: float  # time of the last step [s]
    engaged: bool  # the car is under control (lateral and longitudinal active)
    car_state_valid: bool  # CarState canValid and no timeout
    blockers: tuple[str, ...]  # why the car may not be engaged now (empty: it may)
    disengage_reason: str | None  # why it was last disengaged
    engagements: int  # rising edges that engaged the car
    clamps: dict[str, float | int] = field(default_factory=dict)  # ClampCounters.as_dict()


@runtime_checkable
class CarSideInterface(Protocol):
    platform: str

    def step(self, t_s: float, held_traction_n: float, held_steering_rad: float,
             engaged: bool, now_s: float | None = None) -> list[Any]:
        """One 10 ms cycle, the cycle of instant ``t_s`` (run at clock time
        ``now_s``, later when the loop woke late): read the car as received by
        ``t_s``, estimate at ``t_s``, send the car's command frames. Returns the
        python-can messages sent."""

    def estimate(self) -> Any:
        """The latest :class:`hil.vehicle.estimator.PoseEstimate` (``as_measurement()``
        gives the controller's Measurement)."""

    def set_external_pose(self, t_s: float, x_m: float, y_m: float,
                          psi_rad: float | None = None) -> None:
        """A GNSS/INS pose replacing dead reckoning (ValueError if not finite)."""

    def status(self) -> CarSideStatus:
        ...


class _FakeEstimate:
    """Minimal PoseEstimate stand-in (same fields)."""

    def __init__(self, t_s: float, state: tuple[float, ...]) -> None:
        self.t_s = t_s
        self.x_m, self.y_m, self.psi_rad, self.u_mps, self.v_mps, self.r_radps = state
        self.valid = True
        self.source = "truth"
        self.pose_age_s = None

    def as_measurement(self) -> Measurement:
        return Measurement(self.x_m, self.y_m, self.psi_rad, self.u_mps, self.v_mps, self.r_radps)


class FakeCarSide:
    """Model (5) driven by the held commands while engaged; no car, no frames.
    Engagement follows the same edge rule as the real car side; disengaged,
    T is a bounded braking force until standstill and δ is held. One ``step``
    covers ``period_s``: the gateway steps a car side once per state sample."""

    platform = "FAKE"

    def __init__(self, initial_state: tuple[float, ...], params: VehicleParams | None = None,
                 period_s: float = STATE_PERIOD_S, disengage_force_n: float = 1500.0) -> None:
        self.params = params or VehicleParams()
        self.period_s = period_s
        self.disengage_force_n = abs(disengage_force_n)
        self.state = tuple(float(s) for s in initial_state)
        self.t_s = 0.0
        self.active = False
        self._engaged_prev = False
        self._armed = False
        self.reason: str | None = None
        self.engagements = 0
        self._held_steering = 0.0

    def step(self, t_s: float, held_traction_n: float, held_steering_rad: float,
             engaged: bool, now_s: float | None = None) -> list[Any]:
        finite = math.isfinite(held_traction_n) and math.isfinite(held_steering_rad)
        if engaged and not self._engaged_prev:
            self._armed = True
        if not engaged:
            self._armed = False
            if self.active:
                self.active, self.reason = False, "link_disengaged"
        if self.active and not finite:
            self.active, self.reason, self._armed = False, "non_finite_command", False
        if not self.active and self._armed and finite:
            self.active = True
            self.engagements += 1
        self._engaged_prev = engaged
        if self.active:
            traction, self._held_steering = held_traction_n, held_steering_rad
        else:
            traction = -self.disengage_force_n if self.state[3] > 0.01 else 0.0
        state = rk4_advance(self.state, traction, self._held_steering, 0.001,
                            round(self.period_s / 0.001), self.params)
        if state[3] < 0.0:
            state = (state[0], state[1], state[2], 0.0, 0.0, 0.0)
        self.state = tuple(state)
        self.t_s = t_s
        return []

    def estimate(self) -> _FakeEstimate:
        return _FakeEstimate(self.t_s, self.state)

    def set_external_pose(self, t_s: float, x_m: float, y_m: float,
                          psi_rad: float | None = None) -> None:
        values = (x_m, y_m) if psi_rad is None else (x_m, y_m, psi_rad)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"external pose must be finite, got {values!r}")

    def status(self) -> CarSideStatus:
        return CarSideStatus(self.t_s, self.active, True, (), self.reason, self.engagements)
