"""The plant's safe-state outputs (pure; time passed in).

What the emulated actuators do while the link's supervision
(:class:`hil.link.supervision.HeartbeatSupervisor`) says so: the safe state, and
the re-arm handshake that follows it until every command is fresh.
:func:`safe_traction_n` and :func:`safe_steering_rad` never add energy: T is
≤ 0 from the first step on (propulsion removed at once), then a braking force
builds up at a bounded rate to a bounded value until the vehicle stands
still, then 0 N; δ is held or returns to 0 at a bounded rate.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

STEERING_RULES = ("hold", "return")


@dataclass(frozen=True)
class SafeStateParams:
    brake_force_n: float = 3000.0  # bounded braking force held in the safe state (|T|) [N] (~0.2 g)
    # braking force builds up (or relaxes to the bound) at this rate [N/s]
    brake_rate_nps: float = 6000.0
    standstill_speed_mps: float = 0.01  # below this the vehicle counts as stopped [m/s]
    # "hold": δ stays at the value applied when the safe state was entered (the
    # path's curvature is kept while braking); "return": δ ramps to 0 rad at
    # steering_return_rate_radps. Either way δ never moves away from 0.
    steering_rule: str = "hold"
    steering_return_rate_radps: float = 0.1  # |dδ/dt| of the "return" rule [rad/s]

    def __post_init__(self) -> None:
        for name in ("brake_force_n", "brake_rate_nps", "standstill_speed_mps",
                     "steering_return_rate_radps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"SafeStateParams.{name} must be finite and >= 0, got {value!r}")
        if self.steering_rule not in STEERING_RULES:
            raise ValueError(f"SafeStateParams.steering_rule must be one of {STEERING_RULES}, "
                             f"got {self.steering_rule!r}")


def safe_traction_n(previous_n: float, speed_mps: float, dt_s: float,
                    params: SafeStateParams) -> float:
    """One step of the safe-state traction: never > 0.

    From ``previous_n`` (the T applied in the step before; the first safe step
    passes the commanded value), positive propulsion is removed at once, then
    the braking force moves towards ``-brake_force_n`` by at most
    ``brake_rate_nps * dt_s`` per step (a harder braking than the bound relaxes
    to it at the same rate); 0 N once the vehicle stands still."""
    if speed_mps <= params.standstill_speed_mps:
        return 0.0
    start = min(previous_n, 0.0)
    target = -params.brake_force_n
    step = params.brake_rate_nps * dt_s
    if start > target + step:
        return start - step
    if start < target - step:
        return start + step
    return target


def safe_steering_rad(previous_rad: float, dt_s: float, params: SafeStateParams) -> float:
    """One step of the safe-state steering (``params.steering_rule``)."""
    if params.steering_rule == "hold":
        return previous_rad
    step = params.steering_return_rate_radps * dt_s
    if previous_rad > step:
        return previous_rad - step
    if previous_rad < -step:
        return previous_rad + step
    return 0.0


def standstill(state: tuple[float, ...]) -> tuple[float, ...]:
    """The vehicle held at rest where it is: brakes and friction stop it, they do
    not reverse it (model (5) alone would roll backwards under the rolling
    resistance, and move the pose with the negative u of the RK4 stages)."""
    return (state[0], state[1], state[2], 0.0, 0.0, 0.0)
