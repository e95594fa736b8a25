"""The plant-side steering actuator: what a real steering system does with the
commanded road-wheel angle before model (5) sees it.

Pure math: no can, zenoh or clock imports; the time step is passed in. A
real electric power steering moves the road wheels at a bounded rate, so a
command that jumps is followed along a ramp (opendbc's angle-controlled ports
bound it per frame: Tesla 5° of steering wheel per 20 ms, ≈ 0.35 rad/s of
road wheel at a 12:1 ratio). ``steering_actuator_step`` advances the applied
angle by one time step towards the held command; the offline simulator calls
it at the plant's RK4 step, the real-time plant node can call it once per
period. With the default parameters (no limit) the applied angle is the
command itself.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ActuatorParams:
    """The steering actuator between the command frames and model (5)."""

    # largest |dδ/dt| of the road-wheel angle [rad/s]; inf = the command is applied at once
    steering_rate_limit_radps: float = math.inf

    def __post_init__(self) -> None:
        rate = self.steering_rate_limit_radps
        if math.isnan(rate) or rate <= 0.0:
            raise ValueError(f"ActuatorParams.steering_rate_limit_radps must be > 0 rad/s "
                             f"(inf: no limit), got {rate!r}")


def steering_actuator_step(applied_rad: float, command_rad: float, dt_s: float,
                           params: ActuatorParams) -> float:
    """The road-wheel angle [rad] after ``dt_s`` [s] that starts at
    ``applied_rad`` and follows the held ``command_rad``, moving at most
    ``steering_rate_limit_radps·dt_s``; it lands exactly on the command when
    the command is within that reach."""
    if not (math.isfinite(applied_rad) and math.isfinite(command_rad)):
        raise ValueError(f"non-finite steering angle: applied {applied_rad!r}, "
                         f"command {command_rad!r}")
    if not (math.isfinite(dt_s) and dt_s >= 0.0):
        raise ValueError(f"actuator time step must be finite and >= 0 s, got {dt_s!r}")
    reach = params.steering_rate_limit_radps * dt_s
    if command_rad > applied_rad + reach:
        return applied_rad + reach
    if command_rad < applied_rad - reach:
        return applied_rad - reach
    return command_rad
