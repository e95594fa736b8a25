"""The controller's safety rules (pure; time passed in).

* **Arming** (:func:`check_arming`): command frames go only to a test bus
  (python-can ``virtual``, SocketCAN ``vcan*``) unless ``--arm`` is given.
* **Command limits** (:class:`CommandLimiter`): every T and δ is saturated
  and rate-limited *before* it is sent, on every bus. The rate limit is
  measured against the previously *sent* value of the channel and the time
  since it was sent (event-triggered channels may be silent for seconds).
  If limiting changes a value, the frame carries (and the plant applies)
  the limited value; the control law is not told (its own "last
  transmitted" state keeps the unlimited value). The default limits do not
  bind on the paper's scenarios (see docs/hil-runtime.md); every limited
  value is counted.
* **State plausibility** (:func:`implausibility`): non-finite values, jumps
  of position, heading or speed that the vehicle cannot make in the time
  between two samples, speeds beyond ``max_speed_mps``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from controller_app.law.types import Measurement
from hil_common.bus import is_test_bus


class ArmingRefused(RuntimeError):
    """Command frames would go to a bus that may reach a vehicle, without --arm."""


def check_arming(interface: str | None, channel: object, arm: bool) -> None:
    """Raise :class:`ArmingRefused` unless the bus is a test bus or ``arm`` is set."""
    if arm or is_test_bus(interface, channel):
        return
    raise ArmingRefused(
        f"refusing to transmit command frames on interface={interface!r} channel={channel!r}: "
        "it is not a test bus (python-can 'virtual' or socketcan 'vcan*'); this could move a "
        "real vehicle. Pass --arm to allow it (T and δ stay saturated and rate-limited).")


@dataclass(frozen=True)
class CommandLimits:
    # Test-bus defaults: the DBC ranges, and rates that still allow a full-range
    # reversal within one 10 ms sample: they bound what a corrupt or diverging law
    # can send and do not change the paper's closed loop (which steps T by more
    # than 30 kN within one sample in its start transient), so HIL runs stay
    # comparable with ``hil sim``. On a bus that may reach a vehicle the command
    # line uses :meth:`vehicle` instead unless limits are given explicitly.
    traction_min_n: float = -20000.0  # most negative T sent (braking) [N]
    traction_max_n: float = 20000.0  # largest T sent [N]
    traction_rate_nps: float = 4.0e6  # |dT/dt| between two sent values [N/s] (40 kN per 10 ms)
    steering_max_rad: float = 1.0  # |δ| sent [rad]
    steering_rate_radps: float = 200.0  # |dδ/dt| between sent values [rad/s] (2 rad per 10 ms)

    @classmethod
    def vehicle(cls) -> "CommandLimits":
        """Conservative defaults for an armed non-test bus (a real vehicle):
        ±5 kN (≈ 0.34 g for 1480 kg) at 20 kN/s, |δ| ≤ 0.5 rad at 1 rad/s."""
        return cls(-5000.0, 5000.0, 20000.0, 0.5, 1.0)

    def __post_init__(self) -> None:
        values = (self.traction_min_n, self.traction_max_n, self.traction_rate_nps,
                  self.steering_max_rad, self.steering_rate_radps)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"command limits must be finite: {self}")
        if not self.traction_min_n < self.traction_max_n:
            raise ValueError("traction_min_n must be < traction_max_n")
        if self.steering_max_rad <= 0 or self.traction_rate_nps <= 0 or \
                self.steering_rate_radps <= 0:
            raise ValueError("steering_max_rad and the rate limits must be > 0")

    def within(self, traction_range_n: tuple[float, float], steering_range_rad: tuple[float, float]
               ) -> "CommandLimits":
        """These limits, narrowed to what the frames can carry (DBC ranges)."""
        steering_max = min(self.steering_max_rad, -steering_range_rad[0], steering_range_rad[1])
        return CommandLimits(max(self.traction_min_n, traction_range_n[0]),
                             min(self.traction_max_n, traction_range_n[1]),
                             self.traction_rate_nps, steering_max, self.steering_rate_radps)


class CommandLimiter:
    """Saturation + rate limit per channel, against the last sent value."""

    def __init__(self, limits: CommandLimits, initial_traction_n: float = 0.0,
                 initial_steering_rad: float = 0.0) -> None:
        self.limits = limits
        self.last_value = {"traction": initial_traction_n, "steering": initial_steering_rad}
        self.last_time_s: dict[str, float | None] = {"traction": None, "steering": None}
        self.saturated = {"traction": 0, "steering": 0}
        self.rate_limited = {"traction": 0, "steering": 0}

    def limit(self, channel: str, value: float, t_s: float, dt_first_s: float) -> float:
        """The value to send for ``channel`` at ``t_s``. ``dt_first_s`` is the
        time allowed for the first value (from the initial value)."""
        lim = self.limits
        if channel == "traction":
            low, high, rate = lim.traction_min_n, lim.traction_max_n, lim.traction_rate_nps
        else:
            low, high, rate = -lim.steering_max_rad, lim.steering_max_rad, lim.steering_rate_radps
        out = min(max(value, low), high)
        if out != value:
            self.saturated[channel] += 1
        last_t = self.last_time_s[channel]
        dt = dt_first_s if last_t is None else max(t_s - last_t, 0.0)
        max_step = rate * dt
        previous = self.last_value[channel]
        if out > previous + max_step:
            out = previous + max_step
            self.rate_limited[channel] += 1
        elif out < previous - max_step:
            out = previous - max_step
            self.rate_limited[channel] += 1
        return out

    def commit(self, channel: str, value: float, t_s: float) -> None:
        """Record that ``value`` was sent at ``t_s``."""
        self.last_value[channel] = value
        self.last_time_s[channel] = t_s


@dataclass(frozen=True)
class Plausibility:
    max_speed_mps: float = 45.0  # |u|, |v| beyond this: implausible [m/s]
    max_position_step_m: float = 1.0  # |Δx|, |Δy| per sample period [m] (100 m/s)
    max_heading_step_rad: float = 0.2  # |Δψ| per sample period [rad] (20 rad/s)
    # model (5) with DBC-bounded T, δ reaches ~250 m/s² (C_f δ and 1/u terms at the
    # tyre-speed floor): 5 m/s per 10 ms is beyond it, i.e. corrupt data, not physics
    max_speed_step_mps: float = 5.0  # |Δu|, |Δv| per sample period [m/s]


def implausibility(previous: Measurement | None, current: Measurement, periods: int,
                   rules: Plausibility) -> str | None:
    """Why ``current`` cannot follow ``previous`` after ``periods`` sample
    periods, or None if it is plausible."""
    if not all(math.isfinite(value) for value in current):
        return "nan_state"
    if abs(current.u_mps) > rules.max_speed_mps or abs(current.v_mps) > rules.max_speed_mps:
        return "speed_out_of_range"
    if previous is None:
        return None
    n = max(periods, 1)
    if abs(current.x_m - previous.x_m) > rules.max_position_step_m * n or \
            abs(current.y_m - previous.y_m) > rules.max_position_step_m * n:
        return "position_jump"
    if abs(current.psi_rad - previous.psi_rad) > rules.max_heading_step_rad * n:
        return "heading_jump"
    if abs(current.u_mps - previous.u_mps) > rules.max_speed_step_mps * n or \
            abs(current.v_mps - previous.v_mps) > rules.max_speed_step_mps * n:
        return "speed_jump"
    return None
