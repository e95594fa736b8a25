"""Pose estimator of the car side: the state model (5)'s law needs, from what
a car measures. Pure: no can, no clock; time passed in.

A car gives speed, yaw rate (or wheel speeds), lateral acceleration and the
steering angle — not X, Y, ψ or v. :class:`PoseEstimator` provides them:

* **v, r**: a Kalman filter over the car's linear single-track model
  ``ẋ = A(u) x + B w``, x = [v, r]: opendbc's matrices
  (``opendbc.car.vehicle_model.create_dyn_state_matrices`` with the car port's
  mass, inertia, CG position and axle cornering stiffnesses) plus the drive
  force's T·δ coupling, exactly the model the car emulator moves by
  (``hil.vehicle.car_model``): no tyre speed floor, and the prediction over
  each sample interval is the exact zero-order-hold solution
  x⁺ = x_ss + e^{A dt}(x − x_ss), in closed form and regular down to
  standstill (at low speed it converges to the kinematic single track).
  Inputs w = [δ, T·δ]: the drive force T, where the car side knows it.
  Measurements: the yaw rate r and, where the car has it and above
  ``lateral_accel_min_speed_mps``, the lateral acceleration a_y = v̇ + u r
  (below that speed its 1/u row is ill-conditioned and the lateral state is
  at its kinematic steady state within milliseconds anyway). (With r alone v
  is observable through the A[1,0] coupling, C_f a − C_r b ≠ 0.)
* **u**: the car's speed.
* **X, Y, ψ**: dead reckoning from a local origin, trapezoidal in time:
  ψ integrates the measured r, (X, Y) integrate u cos ψ − v sin ψ and
  u sin ψ + v cos ψ.
* an **external pose** replaces X, Y (and ψ when given) whenever it arrives
  (:meth:`PoseEstimator.set_external_pose`: a pose known exactly, e.g. a
  reset); dead reckoning continues from it.
* **pose fixes** (GNSS/INS, :meth:`PoseEstimator.fuse_pose_fix`) are fused
  with dead reckoning by a Kalman filter over (X, Y, ψ, b), b the bias of the
  yaw rate ψ integrates: the covariance grows with the dead reckoning's error
  densities (``EstimatorParams.pose_*``) and shrinks at each fix by its own
  σ; a fix whose innovation fails the χ² gate (3 degrees of freedom, 99.9 %)
  is refused and counted. The filter takes each correction whole; the pose
  the estimate reports follows it at most ``fix_slew_*`` per sample, so that
  consecutive states stay consistent with their velocities (the controller's
  plausibility check, hil.link.safety, refuses a position that jumps by more
  than a few millimetres in one sample). Without fixes nothing of this acts:
  b stays 0 and the pose is dead reckoning's.

Drift (dead reckoning without an external pose): a yaw-rate bias b_r gives a
heading error b_r·t (0.1°/s = 1.745e-3 rad/s: 0.105 rad after one minute) and,
driving straight at speed u, a lateral position error u·b_r·t²/2 (31 m after a
minute at 10 m/s); a relative speed-scale error ε gives ε·(distance
travelled) along the path. docs/vehicle.md lists each car's sensor
resolutions and the resulting bounds.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np

from controller_app.law.types import Measurement
from hil.vehicle import car_model
from hil.vehicle.car_model import CarModelParams


@dataclass(frozen=True)
class EstimatorParams:
    mass_kg: float  # m [kg]
    yaw_inertia_kgm2: float  # I_z [kg·m²]
    wheelbase_m: float  # L [m]
    center_to_front_m: float  # a [m]
    tire_stiffness_front_npr: float  # C_f, axle [N/rad]
    tire_stiffness_rear_npr: float  # C_r, axle [N/rad]
    # a_y is used as a measurement from this speed on (module docstring) [m/s]
    lateral_accel_min_speed_mps: float = 1.0
    # process noise: what the linear single-track model leaves out of the car
    # (the error of the assumed T, parameter errors, the road), as white
    # accelerations [m/s² per sqrt(s)], [rad/s² per sqrt(s)]
    process_noise_v: float = 0.5
    process_noise_r: float = 0.5
    yaw_rate_noise_radps: float = 0.003  # σ of the yaw-rate measurement [rad/s]
    lateral_accel_noise_mps2: float = 0.05  # σ of the lateral-acceleration measurement [m/s²]
    # pose fixes (module docstring): dead reckoning's error densities between fixes —
    # along-track (speed scale, rounding) [m/√s], cross-track [m/√s], heading [rad/√s],
    # and the yaw-rate bias's random walk [rad/s/√s] (it moves as the wheel speeds
    # cross their rounding steps)
    pose_along_noise: float = 0.01
    pose_cross_noise: float = 0.002
    pose_heading_noise: float = 0.001
    pose_bias_walk: float = 1e-4
    pose_bias_initial_radps: float = 0.004  # σ of b before the first fix [rad/s]
    fix_gate_chi2: float = 16.27  # χ²(3) at 99.9 %: a fix beyond it is refused
    # the reported pose follows the filter's at most this much per sample [m], [rad]
    fix_slew_m: float = 0.002
    fix_slew_rad: float = 0.0005

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not (isinstance(value, float | int) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"EstimatorParams.{name} must be finite and > 0, got {value!r}")

    @classmethod
    def from_port(cls, port_params: Any, **overrides: Any) -> EstimatorParams:
        """From :class:`hil.vehicle.carport.CarPortParams` (the car port's figures)."""
        base = cls(mass_kg=port_params.mass_kg, yaw_inertia_kgm2=port_params.yaw_inertia_kgm2,
                   wheelbase_m=port_params.wheelbase_m,
                   center_to_front_m=port_params.center_to_front_m,
                   tire_stiffness_front_npr=port_params.tire_stiffness_front_npr,
                   tire_stiffness_rear_npr=port_params.tire_stiffness_rear_npr)
        return replace(base, **overrides)

    def model_params(self) -> CarModelParams:
        """The single-track model's parameters (``hil.vehicle.car_model``)."""
        return CarModelParams(
            mass_kg=self.mass_kg, yaw_inertia_kgm2=self.yaw_inertia_kgm2,
            cg_to_front_m=self.center_to_front_m,
            cg_to_rear_m=self.wheelbase_m - self.center_to_front_m,
            cornering_front_npr=self.tire_stiffness_front_npr,
            cornering_rear_npr=self.tire_stiffness_rear_npr)


class PoseEstimate(NamedTuple):
    t_s: float  # time of the last sensor sample [s]
    x_m: float  # X from the local origin [m]
    y_m: float  # Y [m]
    psi_rad: float  # ψ, continuous [rad]
    u_mps: float  # u [m/s]
    v_mps: float  # v [m/s]
    r_radps: float  # r [rad/s]
    valid: bool  # initialised and fed by valid sensor samples
    # "dead_reckoning", "external" (an external pose was applied) or "fused" (pose fixes)
    source: str
    pose_age_s: float | None  # time since the last external pose or fix (None: never)

    def as_measurement(self) -> Measurement:
        """The controller's measurement (model (5) state)."""
        return Measurement(self.x_m, self.y_m, self.psi_rad, self.u_mps, self.v_mps, self.r_radps)


_I2 = np.eye(2)


def _inv2(m: np.ndarray) -> np.ndarray:
    (a, b), (c, d) = m
    det = a * d - b * c
    return np.array(((d, -b), (-c, a))) / det


class PoseEstimator:
    """Dead reckoning + bicycle-model observer (see the module docstring)."""

    def __init__(self, params: EstimatorParams, origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
                 ) -> None:
        self.params = params
        self._c = car_model.coefficients(params.model_params())
        self._q_rate = np.diag([params.process_noise_v ** 2, params.process_noise_r ** 2])
        self.reset(origin)

    def reset(self, origin: tuple[float, float, float] = (0.0, 0.0, 0.0), t_s: float | None = None
              ) -> None:
        x, y, psi = (float(v) for v in origin)
        if not all(math.isfinite(v) for v in (x, y, psi)):
            raise ValueError(f"origin must be finite, got {origin!r}")
        self.x, self.y, self.psi = x, y, psi
        self.u = 0.0
        self.state = np.zeros(2)  # [v, r]
        self.cov = np.diag([0.1 ** 2, 0.01 ** 2])
        self.t_s = t_s
        self._delta = 0.0
        self._traction = 0.0
        self._r_dr = 0.0  # yaw rate used by dead reckoning at the last sample
        self._rates = (0.0, 0.0)  # (Ẋ, Ẏ) at the last sample
        self.samples = 0
        self.valid = False
        self.external_t_s: float | None = None
        self.source = "dead_reckoning"
        # pose fixes: the filter's covariance of (X, Y, ψ, b), b, the part of the
        # corrections the reported pose has not followed yet, the counts
        self.pose_cov = np.diag([0.0, 0.0, 0.0, self.params.pose_bias_initial_radps ** 2])
        self.bias = 0.0
        self._lag = np.zeros(3)
        self.fixes = {"fused": 0, "gated": 0, "bad_value": 0}

    # ----------------------------------------------------------------- model
    def matrices(self, u_mps: float) -> tuple[np.ndarray, np.ndarray]:
        """Continuous (A, B) at speed u > 0, inputs [δ, T·δ]: opendbc's
        single-track model (``create_dyn_state_matrices``, no speed floor) and
        the drive force's coupling T·δ (1/m in v̇, a/I in ṙ)."""
        c = self._c
        inv_u = 1.0 / u_mps
        a_mat = np.array(((c.a11 * inv_u, c.a12_m * inv_u - u_mps),
                          (c.a21 * inv_u, c.a22 * inv_u)))
        b = np.array(((c.cf * c.inv_m, c.inv_m), (c.a * c.cf * c.inv_i, c.a * c.inv_i)))
        return a_mat, b

    def _predict(self, u_mps: float, dt_s: float, delta_rad: float, traction_n: float
                 ) -> np.ndarray:
        """The exact zero-order-hold prediction of [v, r] over dt (u, δ, T held);
        returns the transition matrix Φ = e^{A dt} (0 at standstill)."""
        c = self._c
        u = max(u_mps, 0.0)
        v, r = (float(x) for x in self.state)
        v, r = car_model.lateral_step(v, r, u, traction_n, delta_rad, dt_s, c)
        self.state = np.array((v, r))
        if u <= car_model.FROZEN_SPEED_MPS:
            return np.zeros((2, 2))
        p00, p01, p10, p11 = car_model.transition(u, dt_s, c)
        return np.array(((p00, p01), (p10, p11)))

    # ------------------------------------------------------------------ step
    def step(self, t_s: float, speed_mps: float, yaw_rate_radps: float | None,
             lateral_accel_mps2: float | None, road_wheel_angle_rad: float,
             sensors_valid: bool = True, traction_n: float = 0.0) -> PoseEstimate:
        """One sensor sample at ``t_s``; ``traction_n``: the drive force now
        applied, where known (the car side passes m times the acceleration it
        asked for). Non-finite inputs are treated as missing (a finite speed
        and δ are required to advance)."""
        if not math.isfinite(traction_n):
            traction_n = 0.0
        def finite(value: float | None) -> float | None:
            return value if value is not None and math.isfinite(value) else None

        yaw = finite(yaw_rate_radps)
        lat = finite(lateral_accel_mps2)
        if not (math.isfinite(speed_mps) and math.isfinite(road_wheel_angle_rad)):
            self.valid = False
            return self.estimate()
        if self.t_s is None:
            self.t_s = t_s
            self.u = speed_mps
            self._delta = road_wheel_angle_rad
            self._traction = traction_n
            if yaw is not None:
                self.state[1] = yaw
            self._r_dr = yaw if yaw is not None else float(self.state[1])
            self._rates = self._velocity()
            self.samples = 1
            self.valid = sensors_valid
            return self.estimate()
        dt = t_s - self.t_s
        if not dt > 0.0:
            return self.estimate()
        # observer: predict over [t_prev, t] with the held δ, then measure
        phi = self._predict(self.u, dt, self._delta, self._traction)
        q = self._q_rate * dt
        self.cov = phi @ self.cov @ phi.T + q
        rows, values, noise = [], [], []
        if yaw is not None:
            rows.append([0.0, 1.0])
            values.append(yaw)
            noise.append(self.params.yaw_rate_noise_radps ** 2)
        if lat is not None and speed_mps >= self.params.lateral_accel_min_speed_mps:
            # a_y = v̇ + u r = A[0]·x + B[0] w + u r
            a_now, b_now = self.matrices(speed_mps)
            rows.append([a_now[0, 0], a_now[0, 1] + speed_mps])
            values.append(lat - (b_now[0, 0] + b_now[0, 1] * traction_n) * road_wheel_angle_rad)
            noise.append(self.params.lateral_accel_noise_mps2 ** 2)
        if rows:
            h = np.array(rows)
            innovation = np.array(values) - h @ self.state
            s_mat = h @ self.cov @ h.T + np.diag(noise)
            gain = self.cov @ h.T @ (_inv2(s_mat) if len(rows) == 2 else 1.0 / s_mat)
            self.state = self.state + gain @ innovation
            self.cov = (_I2 - gain @ h) @ self.cov
        # dead reckoning, trapezoidal between the previous and this sample
        r_dr = yaw if yaw is not None else float(self.state[1])
        psi_before = self.psi
        self.psi += 0.5 * dt * (self._r_dr + r_dr) - dt * self.bias
        self.u = speed_mps
        self._delta = road_wheel_angle_rad
        self._traction = traction_n
        self._r_dr = r_dr
        rates = self._velocity()
        dx = 0.5 * dt * (self._rates[0] + rates[0])
        dy = 0.5 * dt * (self._rates[1] + rates[1])
        self.x += dx
        self.y += dy
        self._rates = rates
        self._propagate_pose_cov(dt, dx, dy, 0.5 * (psi_before + self.psi))
        self.t_s = t_s
        self.samples += 1
        self.valid = sensors_valid
        return self.estimate()

    def _velocity(self) -> tuple[float, float]:
        v = float(self.state[0])
        c, s = math.cos(self.psi), math.sin(self.psi)
        return (self.u * c - v * s, self.u * s + v * c)

    def set_external_pose(self, t_s: float, x_m: float, y_m: float,
                          psi_rad: float | None = None) -> None:
        """An external pose known exactly replaces X, Y (and ψ when given): the
        reported pose is it at once, and the pose filter takes it as certain
        (their variances 0). Raises ValueError on non-finite values (nothing is
        changed). Noisy GNSS/INS fixes: :meth:`fuse_pose_fix`."""
        values = (x_m, y_m) if psi_rad is None else (x_m, y_m, psi_rad)
        if not all(isinstance(v, float | int) and math.isfinite(v) for v in values):
            raise ValueError(f"external pose must be finite, got {values!r}")
        self.x, self.y = float(x_m), float(y_m)
        replaced = [0, 1] if psi_rad is None else [0, 1, 2]
        if psi_rad is not None:
            self.psi = float(psi_rad)
        self._lag[replaced] = 0.0
        self.pose_cov[replaced, :] = 0.0
        self.pose_cov[:, replaced] = 0.0
        self._rates = self._velocity()
        self.external_t_s = float(t_s)
        self.source = "external"

    # ------------------------------------------------------------ pose fixes
    def _propagate_pose_cov(self, dt: float, dx: float, dy: float, psi: float) -> None:
        """P ← F P Fᵀ + Q over one sample: ψ and b move the position by the
        step's (dx, dy) turned, b the heading; Q from the error densities,
        along- and cross-track turned into X, Y."""
        p = self.params
        f = np.eye(4)
        f[0, 2], f[1, 2], f[2, 3] = -dy, dx, -dt
        c, s = math.cos(psi), math.sin(psi)
        rot = np.array(((c, -s), (s, c)))
        q = np.zeros((4, 4))
        q[:2, :2] = rot @ np.diag([p.pose_along_noise ** 2, p.pose_cross_noise ** 2]) @ rot.T
        q[2, 2] = p.pose_heading_noise ** 2
        q[3, 3] = p.pose_bias_walk ** 2
        self.pose_cov = f @ self.pose_cov @ f.T + q * dt
        # release to the reported pose what the slew bound allows this sample
        step = np.array((p.fix_slew_m, p.fix_slew_m, p.fix_slew_rad))
        self._lag -= np.clip(self._lag, -step, step)

    def fuse_pose_fix(self, t_s: float, x_m: float, y_m: float, psi_rad: float,
                      sigma_position_m: float, sigma_heading_rad: float) -> bool:
        """One pose fix (GNSS/INS) at the time of the last sensor sample, with
        its 1σ errors: the Kalman update of (X, Y, ψ, b) (module docstring).
        False (nothing changed, counted) for a non-finite fix, σ ≤ 0, or one the
        χ² gate refuses."""
        values = (x_m, y_m, psi_rad, sigma_position_m, sigma_heading_rad)
        if not all(isinstance(v, float | int) and math.isfinite(v) for v in values) or \
                sigma_position_m <= 0.0 or sigma_heading_rad <= 0.0:
            self.fixes["bad_value"] += 1
            return False
        heading_innovation = math.remainder(psi_rad - self.psi, math.tau)
        innovation = np.array((x_m - self.x, y_m - self.y, heading_innovation))
        h = np.zeros((3, 4))
        h[0, 0] = h[1, 1] = h[2, 2] = 1.0
        r = np.diag([sigma_position_m ** 2, sigma_position_m ** 2, sigma_heading_rad ** 2])
        s_mat = h @ self.pose_cov @ h.T + r
        s_inv = np.linalg.inv(s_mat)
        if float(innovation @ s_inv @ innovation) > self.params.fix_gate_chi2:
            self.fixes["gated"] += 1
            return False
        gain = self.pose_cov @ h.T @ s_inv
        correction = gain @ innovation
        self.x += float(correction[0])
        self.y += float(correction[1])
        self.psi += float(correction[2])
        self.bias += float(correction[3])
        self._lag += correction[:3]
        i_kh = np.eye(4) - gain @ h
        self.pose_cov = i_kh @ self.pose_cov @ i_kh.T + gain @ r @ gain.T  # Joseph form
        self._rates = self._velocity()
        self.fixes["fused"] += 1
        self.external_t_s = float(t_s)
        self.source = "fused"
        return True

    def estimate(self) -> PoseEstimate:
        t = self.t_s if self.t_s is not None else 0.0
        age = None if self.external_t_s is None else t - self.external_t_s
        lag_x, lag_y, lag_psi = (float(v) for v in self._lag)
        return PoseEstimate(t, self.x - lag_x, self.y - lag_y, self.psi - lag_psi, self.u,
                            float(self.state[0]), float(self._r_dr) - self.bias,
                            self.valid and self.samples > 0, self.source, age)
