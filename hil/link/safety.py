"""The controller end's safety rules (pure; time passed in).

* **Arming** (:func:`check_arming`): command frames go only to a test bus
  (python-can ``virtual``, SocketCAN ``vcan*``) unless ``--arm`` is given,
  and on any other bus only with a SecOC key (an authenticated link).
* **Command limits** (:class:`CommandLimiter`): every T and δ is saturated
  and rate-limited *before* it is sent, on every bus. The rate limit is
  measured against the previously *sent* value of the command and the time
  since it was sent (event-triggered commands may be silent for seconds).
  If limiting changes a value, the frame carries (and the plant applies)
  the limited value; the control law is not told (its own "last
  transmitted" state keeps the unlimited value). The default limits do not
  bind on the paper's scenarios (see docs/hil-runtime.md); every limited
  value is counted.
* **State plausibility** (:func:`implausibility`): a state sample may reach the
  law only if it is finite, in range, and consistent with the sample one
  period before it: velocity steps within what the vehicle can do in one
  period, and position and heading steps equal to what the two samples'
  velocities and yaw rates integrate to (trapezoid rule), within a tolerance
  built from an error model (:class:`Plausibility`). The bounds are those of
  *one* sample period: they never grow with a gap in the counter (after lost
  samples the next sample is a new reference, not a delivered sample).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from hil.common.bus import is_test_bus
from hil.common.codec import STATE_PERIOD_S, lsb_of
from hil.common.errors import RefusedError


class ArmingRefused(RefusedError, RuntimeError):
    """Command frames would go to a bus that may reach a vehicle, without --arm."""


def check_arming(interface: str | None, channel: object, arm: bool,
                 authenticated: bool | None = None) -> None:
    """Raise :class:`ArmingRefused` unless the bus is a test bus, or ``arm`` is
    set and (when ``authenticated`` is given) the link has a SecOC key."""
    if is_test_bus(interface, channel):
        return
    if arm and authenticated is False:
        raise ArmingRefused(
            f"refusing to arm on interface={interface!r} channel={channel!r} without a SecOC "
            "key: anyone on that bus could drive. Give --secoc-key-file FILE or $HIL_SECOC_KEY "
            "(32 hex digits; the same key at the vehicle end).")
    if arm:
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
    def vehicle(cls) -> CommandLimits:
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
               ) -> CommandLimits:
        """These limits, narrowed to what the frames can carry (DBC ranges)."""
        steering_max = min(self.steering_max_rad, -steering_range_rad[0], steering_range_rad[1])
        return CommandLimits(max(self.traction_min_n, traction_range_n[0]),
                             min(self.traction_max_n, traction_range_n[1]),
                             self.traction_rate_nps, steering_max, self.steering_rate_radps)

    def bounds(self, command: str) -> tuple[float, float, float]:
        """(low, high, rate) of one command ("traction" or "steering")."""
        if command == "traction":
            return self.traction_min_n, self.traction_max_n, self.traction_rate_nps
        if command == "steering":
            return -self.steering_max_rad, self.steering_max_rad, self.steering_rate_radps
        raise ValueError(f"unknown command {command!r}")


class CommandLimiter:
    """Saturation + rate limit per command, against the last sent value."""

    def __init__(self, limits: CommandLimits, initial_traction_n: float = 0.0,
                 initial_steering_rad: float = 0.0) -> None:
        self.limits = limits
        self._initial = {"traction": initial_traction_n, "steering": initial_steering_rad}
        self.last_value = dict(self._initial)
        self.last_time_s: dict[str, float | None] = {"traction": None, "steering": None}
        self.saturated = {"traction": 0, "steering": 0}
        self.rate_limited = {"traction": 0, "steering": 0}

    def limit(self, command: str, value: float, t_s: float, dt_first_s: float) -> float:
        """The value to send for ``command`` at ``t_s``. ``dt_first_s`` is the
        time allowed for the first value (from the initial value)."""
        low, high, rate = self.limits.bounds(command)
        out = min(max(value, low), high)
        if out != value:
            self.saturated[command] += 1
        last_t = self.last_time_s[command]
        dt = dt_first_s if last_t is None else max(t_s - last_t, 0.0)
        max_step = rate * dt
        previous = self.last_value[command]
        if out > previous + max_step:
            out = previous + max_step
            self.rate_limited[command] += 1
        elif out < previous - max_step:
            out = previous - max_step
            self.rate_limited[command] += 1
        return out

    def commit(self, command: str, value: float, t_s: float) -> None:
        """Record that ``value`` was sent at ``t_s``."""
        self.last_value[command] = value
        self.last_time_s[command] = t_s

    def reset(self) -> None:
        """Forget what was sent (a re-arm): the next value is limited from the
        initial value, as at the start; nothing from before is carried over."""
        self.last_value = dict(self._initial)
        self.last_time_s = {"traction": None, "steering": None}


class StateSample(NamedTuple):
    """One state sample as the controller end checks it (ψ continuous)."""

    x_m: float  # x [m]
    y_m: float  # y [m]
    psi_rad: float  # ψ, unwrapped [rad]
    u_mps: float  # u [m/s]
    v_mps: float  # v [m/s]
    r_radps: float  # r [rad/s]


@dataclass(frozen=True)
class Plausibility:
    """Physical bounds of one sample period, and the resolution of the frames.

    The defaults bound model (5) with Table 1 under the DBC's command ranges
    (|T| ≤ 20 kN, |δ| ≤ 1 rad) and tyre-speed floor (5 m/s); docs/reliability.md
    derives them ("State plausibility"). A real vehicle stays far inside them.
    """

    sample_period_s: float = STATE_PERIOD_S  # Δt of consecutive samples (DBC cycle time) [s]
    max_speed_mps: float = 45.0  # |u|, |v| beyond this: implausible [m/s]
    # |u̇|, |v̇| bound (model (5): C_f·δ·(v + a r)/(m u) and (C_f+C_r) v/(m u) at the floor)
    max_accel_mps2: float = 400.0  # [m/s²]
    max_yaw_accel_radps2: float = 250.0  # |ṙ| bound [rad/s²]
    # jump of the acceleration when both commands reverse over their full range
    # within one sample (ΔT = 40 kN, Δδ = 2 rad): it breaks the trapezoid rule
    max_accel_jump_mps2: float = 400.0  # [m/s²]
    max_yaw_accel_jump_radps2: float = 130.0  # [rad/s²]
    # rate of change of the accelerations between command changes: |λ|·|accel|
    # with |λ| ≈ (C_f + C_r)/(m·u_floor) ≈ 31 1/s
    max_jerk_mps3: float = 12500.0  # [m/s³]
    max_yaw_jerk_radps3: float = 7800.0  # [rad/s³]
    # resolution of the state frames (DBC scaling): half an LSB on each value
    position_lsb_m: float = max(lsb_of("PlantPose", "PosX"), lsb_of("PlantPose", "PosY"))  # [m]
    heading_lsb_rad: float = lsb_of("PlantMotion", "Heading")  # [rad]
    speed_lsb_mps: float = max(lsb_of("PlantMotion", "LongVelocity"),
                               lsb_of("PlantMotion", "LatVelocity"))  # [m/s]
    yaw_rate_lsb_radps: float = lsb_of("PlantMotion", "YawRate")  # [rad/s]

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"Plausibility.{name} must be finite and > 0, got {value!r}")

    @property
    def position_tolerance_m(self) -> float:
        """Largest |Δx − Δt·(ẋ_k + ẋ_{k+1})/2| genuine samples give [m]:
        trapezoid error with one acceleration jump (J Δt²/8) and the smooth
        part (jerk·Δt³/12), the two positions' half LSBs, and the velocity
        terms' half LSBs (u, v and the heading's effect u·Δψ) over Δt."""
        dt = self.sample_period_s
        velocity_error = self.speed_lsb_mps + self.max_speed_mps * self.heading_lsb_rad / 2.0
        return (self.max_accel_jump_mps2 * dt * dt / 8.0 + self.max_jerk_mps3 * dt ** 3 / 12.0
                + self.position_lsb_m + dt * velocity_error)

    @property
    def heading_tolerance_rad(self) -> float:
        """Largest |Δψ − Δt·(r_k + r_{k+1})/2| genuine samples give [rad]."""
        dt = self.sample_period_s
        return (self.max_yaw_accel_jump_radps2 * dt * dt / 8.0
                + self.max_yaw_jerk_radps3 * dt ** 3 / 12.0
                + self.heading_lsb_rad + dt * self.yaw_rate_lsb_radps)


def _earth_velocity(sample: StateSample) -> tuple[float, float]:
    c, s = math.cos(sample.psi_rad), math.sin(sample.psi_rad)
    return (sample.u_mps * c - sample.v_mps * s, sample.u_mps * s + sample.v_mps * c)


def static_implausibility(sample: StateSample, rules: Plausibility) -> str | None:
    """Why one sample on its own cannot be a vehicle state, or None."""
    if not all(math.isfinite(value) for value in sample):
        return "nan_state"
    if abs(sample.u_mps) > rules.max_speed_mps or abs(sample.v_mps) > rules.max_speed_mps:
        return "speed_out_of_range"
    return None


def implausibility(previous: StateSample | None, current: StateSample, rules: Plausibility,
                   saturated: frozenset[str] = frozenset()) -> str | None:
    """Why ``current`` cannot follow ``previous`` one sample period later, or
    None if it can. ``previous`` None: only the checks of one sample.
    ``saturated`` names the velocity fields ("u_mps", "v_mps", "r_radps") that
    sit at their DBC range limit in either sample (a saturated sensor does not
    know the true value): the consistency checks that use them are skipped,
    their step bounds still apply."""
    why = static_implausibility(current, rules)
    if why is not None or previous is None:
        return why
    dt = rules.sample_period_s
    accel_step = rules.max_accel_mps2 * dt
    if abs(current.u_mps - previous.u_mps) > accel_step or \
            abs(current.v_mps - previous.v_mps) > accel_step:
        return "speed_jump"
    if abs(current.r_radps - previous.r_radps) > rules.max_yaw_accel_radps2 * dt:
        return "yaw_rate_jump"
    if "u_mps" not in saturated and "v_mps" not in saturated:
        vx0, vy0 = _earth_velocity(previous)
        vx1, vy1 = _earth_velocity(current)
        tolerance = rules.position_tolerance_m
        if abs(current.x_m - previous.x_m - dt * (vx0 + vx1) / 2.0) > tolerance or \
                abs(current.y_m - previous.y_m - dt * (vy0 + vy1) / 2.0) > tolerance:
            return "position_jump"
    else:  # |ẋ|, |ẏ| ≤ |(u, v)| ≤ √2 · max_speed
        step = math.sqrt(2.0) * rules.max_speed_mps * dt
        if abs(current.x_m - previous.x_m) > step or abs(current.y_m - previous.y_m) > step:
            return "position_jump"
    if "r_radps" not in saturated:
        if abs(current.psi_rad - previous.psi_rad - dt * (previous.r_radps + current.r_radps)
               / 2.0) > rules.heading_tolerance_rad:
            return "heading_jump"
    return None
