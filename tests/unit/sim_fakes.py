"""A tiny proportional tracking law with the controllers' step interface, so
the simulator, metrics and plots can be tested without the real ET-ACC."""
from __future__ import annotations

import math

from controller_app.law.types import ControlOutput, Measurement, Reference


class ProportionalLaw:
    """T from a speed error, δ from the heading error towards the target;
    channel ``c`` transmits when its continuous value moved by more than
    ``deadband[c]`` since its last transmission (a crude event trigger)."""

    def __init__(self, deadband_t_n: float = 0.0, deadband_delta_rad: float = 0.0) -> None:
        self.deadband = (deadband_t_n, deadband_delta_rad)
        self.held = (0.0, 0.0)
        self.first = True

    def step(self, t_s: float, m: Measurement, ref: Reference) -> ControlOutput:
        x_e, y_e = ref.x_m - m.x_m, ref.y_m - m.y_m
        distance = math.hypot(x_e, y_e)
        heading_error = (m.psi_rad - math.atan2(y_e, x_e) + math.pi) % (2 * math.pi) - math.pi
        target_speed = math.hypot(ref.vx_mps, ref.vy_mps) + 0.5 * distance * math.cos(heading_error)
        traction = 1480.0 * 2.0 * (target_speed - m.u_mps) + 30.0
        steering = max(-0.5, min(0.5, -0.8 * heading_error))
        sent_t = self.first or abs(traction - self.held[0]) > self.deadband[0]
        sent_d = self.first or abs(steering - self.held[1]) > self.deadband[1]
        self.first = False
        self.held = (traction if sent_t else self.held[0], steering if sent_d else self.held[1])
        return ControlOutput(self.held[0], self.held[1], sent_t, sent_d,
                             {"distance_error_m": distance, "heading_error_rad": heading_error,
                              "omega_u": traction, "omega_r": steering})
