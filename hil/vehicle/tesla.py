"""Tesla Model 3 (opendbc ``TESLA_MODEL_3``, DBC ``tesla_model3_party``).

Buses (opendbc numbering): 0 = the vehicle "party" bus (drive inverter DI,
ESP, EPAS, UI); 2 = the Autopilot ECU's side of the harness (DAS, SCCM),
which the harness separates so that the port's DAS_steeringControl and
DAS_control replace the stock ones.

What the car port sends (measured by its ``apply()``): DAS_steeringControl
0x488 at 50 Hz (steering-wheel angle, 4-bit counter, checksum), the keep-alive
APS_eacMonitor 0x27D at 10 Hz, DAS_control 0x2B9 at 25 Hz (acceleration
band, jerk limits, 3-bit counter, checksum). The checksum is opendbc's
``tesla_checksum`` (address bytes + data bytes, mod 256).

Limits (facts from opendbc's tesla/values.py and safety/modes/tesla.h, not
their code): steering-wheel angle |θ| <= 360° ("EPAS faults above"), angle
steps of 5°/frame by the port ("EPS faults at 12 at a standstill"), lateral
acceleration 3.6 m/s² and jerk 3.6 m/s³ through a vehicle model; acceleration
-3.48 .. 2.0 m/s², jerk ±4.9 m/s³ ("ACC faults at 5.0").

Emulated ECUs (this module, :class:`EmulatedCar`):

* **EPAS**: follows DAS_steeringControl in ANGLE_CONTROL as an ideal angle
  servo (δ = θ / steerRatio from the frame on). Faults (latched, reported as
  ``EPAS3S_eacStatus`` = EAC_INHIBITED, which the port reads as
  ``steerFaultTemporary``): a frame with a wrong checksum or a counter that
  is not the previous + 1 (error code EAC_EXTERNAL_MONITOR_INHIBIT), a
  0x488/0x27D gap longer than 2.5 periods while in control (same code), an
  angle beyond 360° (EAC_ERROR_HIGH_ANGLE_REQ), a step beyond 12° per 20 ms
  frame (EAC_ERROR_HIGH_ANGLE_RATE_REQ), ANGLE_CONTROL without a recent
  ``APS_eacAllow``. Released by 0.1 s of requests with control type NONE.
  While not in control the wheel stays where it is (the driver holds it).
* **DI (ACC)**: with the driver's cruise on, follows DAS_control's
  ``DAS_accelMin`` (the port's request: accelMin = a, accelMax = max(a, 0))
  at the frame's jerk limits, as a force T = m·a. Faults (``DI_cruiseState`` =
  FAULT, the port's ``accFaulted``): bad checksum/counter, a gap beyond
  100 ms, accelerations outside -3.48 .. 2.0 m/s², jerk limits beyond
  ±5 m/s³, an AEB request. Faulted or cruise off, the car coasts (T = 0).
  ACC_CANCEL_GENERIC_SILENT puts the cruise in standby. A fault is released
  when the driver switches the cruise on again (``set_driver``).

Sensors: the DBCs have no yaw rate and no lateral acceleration. The estimator
takes the yaw rate from the rear wheel speeds of ESP_wheelSpeeds (0x175,
0.04 km/h LSB): r = (v_RR − v_RL) / track, and u from their mean; at a 1.58 m
track one LSB of speed difference is 0.0070 rad/s of yaw rate.
"""
from __future__ import annotations

import math
from typing import Any

from opendbc.can import CANPacker

from hil.vehicle.car_emulator import (
    CommandMonitor,
    DriverInputs,
    EmulatedCarBase,
    EmulatorConfig,
    FrameSchedule,
    Motion,
)
from hil.vehicle.carport import CanFrame, CarPortParams, CarSensors, CommandReadback
from hil.vehicle.cars import CarProfile, get_profile
from hil.vehicle.dbcview import FrameView, saturate

KPH_PER_MPS = 3.6

STEER_ANGLE_MAX_DEG = 360.0  # EPAS faults above this steering-wheel angle [deg]
EPS_FAULT_STEP_DEG = 12.0  # angle step per 20 ms frame at which the EPS faults [deg]
ACCEL_MIN_MPS2 = -3.48  # panda/port limit [m/s²]
ACCEL_MAX_MPS2 = 2.0  # [m/s²]
JERK_FAULT_MPS3 = 5.0  # the ACC faults beyond this jerk limit [m/s³]

# DBC value tables (tesla_model3_party)
EAC_INHIBITED, EAC_AVAILABLE, EAC_ACTIVE = 0, 1, 2
EAC_ERROR_IDLE = 0
EAC_ERROR_HIGH_ANGLE_REQ = 6
EAC_ERROR_HIGH_ANGLE_RATE_REQ = 7
EAC_EXTERNAL_MONITOR_INHIBIT = 14
CRUISE_STANDBY, CRUISE_ENABLED, CRUISE_STANDSTILL, CRUISE_FAULT = 1, 2, 3, 5
GEAR_P, GEAR_D = 1, 4
STEER_NONE, STEER_ANGLE_CONTROL = 0, 1
ACC_ON, ACC_CANCEL_GENERIC_SILENT = 4, 13
AUTOPARK_STANDBY = 1
ESP_NOT_APPLIED, ESP_DRIVER_APPLYING = 1, 2

# the frames the emulated car sends: (name, opendbc bus, cycle time s). The
# panda's receive checks give the rates of the safety-relevant ones (DI_speed
# 50, ESP_B 50, EPAS3S_sysStatus 100, DI_systemStatus 100, ESP_status 50,
# DI_state 10, UI_warning 10 Hz); the others are ours (the DBC has no cycle times).
FRAMES = (
    ("DI_speed", 0, 0.02),
    ("DI_systemStatus", 0, 0.01),
    ("ESP_status", 0, 0.02),
    ("EPAS3S_sysStatus", 0, 0.01),
    ("DI_state", 0, 0.1),
    ("ESP_B", 0, 0.02),
    ("UI_warning", 0, 0.1),
    ("ESP_wheelSpeeds", 0, 0.02),
    ("SCCM_steeringAngleSensor", 2, 0.01),
    ("DAS_status", 2, 0.1),
    ("DAS_settings", 2, 0.5),
    ("DAS_control", 2, 0.04),  # the stock Autopilot's, behind the harness
    ("DAS_steeringControl", 2, 0.02),
)


def read_sensors(cs, extra_parsers, params: CarPortParams) -> CarSensors:
    """u and r from the rear wheel speeds, δ from the EPAS angle."""
    track = get_profile(params.platform).track_width_m
    wheels = extra_parsers[0].vl["ESP_wheelSpeeds"]
    rear_left = wheels["ESP_wheelSpeedReL"] / KPH_PER_MPS
    rear_right = wheels["ESP_wheelSpeedReR"] / KPH_PER_MPS
    return CarSensors(speed_mps=0.5 * (rear_left + rear_right),
                      yaw_rate_radps=(rear_right - rear_left) / track,
                      lateral_accel_mps2=None,
                      road_wheel_angle_rad=math.radians(cs.steeringAngleDeg) / params.steer_ratio)


def wheel_speeds(u_mps: float, v_mps: float, r_radps: float, steering_rad: float,
                 track_m: float, cg_to_front_m: float) -> tuple[float, float, float, float]:
    """Rolling speeds FL, FR, RL, RR [m/s] of the rigid body (u, v, r): a
    wheel rolls with the velocity of its contact point along its heading (the
    fronts are steered by δ, the rears are not: u ∓ r·track/2). Wheel-speed
    sensors measure magnitudes: clipped at 0 (the car does not reverse)."""
    half_track = 0.5 * track_m
    cos_d, sin_d = math.cos(steering_rad), math.sin(steering_rad)
    lateral_front = v_mps + cg_to_front_m * r_radps
    speeds = []
    for side in (-1.0, 1.0):  # left, right
        speeds.append((u_mps + side * half_track * r_radps) * cos_d + lateral_front * sin_d)
    for side in (-1.0, 1.0):
        speeds.append(u_mps + side * half_track * r_radps)
    front_left, front_right, rear_left, rear_right = (max(s, 0.0) for s in speeds)
    return front_left, front_right, rear_left, rear_right


_STEER = FrameView.of("tesla_model3_party", "DAS_steeringControl")
_CONTROL = FrameView.of("tesla_model3_party", "DAS_control")
_WHEELS = FrameView.of("tesla_model3_party", "ESP_wheelSpeeds")


def read_commands(frames: list[CanFrame], profile: CarProfile) -> CommandReadback:
    """What the port put in its frames: steering-wheel angle [deg, left +] and
    the acceleration request DAS_accelMin [m/s²]."""
    steering = accel = None
    for frame in frames:
        if frame.bus != profile.car_bus:
            continue
        if frame.address == _STEER.address:
            steering = -_STEER.value(frame.data, "DAS_steeringAngleRequest")
        elif frame.address == _CONTROL.address:
            accel = _CONTROL.value(frame.data, "DAS_accelMin")
    return CommandReadback(steering, _STEER.lsb("DAS_steeringAngleRequest"),
                           accel, _CONTROL.lsb("DAS_accelMin"))


class EmulatedCar(EmulatedCarBase):
    """EPAS + DI of a Model 3 and every frame the port's CarState reads."""

    def __init__(self, profile: CarProfile, port: CarPortParams, driver: DriverInputs,
                 config: EmulatorConfig) -> None:
        super().__init__(profile, port, driver, config)
        if profile.track_width_m is None:
            raise ValueError(f"{profile.platform}: the emulator needs the car's track width")
        self.track_width_m: float = profile.track_width_m
        self.packer = CANPacker(profile.dbc)
        self.schedule = FrameSchedule(FRAMES)
        self.steer_mon = CommandMonitor(profile.command("DAS_steeringControl"), _STEER)
        self.allow_mon = CommandMonitor(profile.command("APS_eacMonitor"),
                                        FrameView.of(profile.dbc, "APS_eacMonitor"))
        self.control_mon = CommandMonitor(profile.command("DAS_control"), _CONTROL)
        # EPAS
        self.eps_error = EAC_ERROR_IDLE
        self.eac_allow = False
        self.wheel_deg = 0.0  # steering-wheel angle, left + [deg]
        self.wheel_rate_dps = 0.0
        self._wheel_prev = 0.0
        self.request_deg = 0.0
        self.request_t: float | None = None
        # DI / ACC
        self.accel_target = 0.0
        self.jerk_min, self.jerk_max = -JERK_FAULT_MPS3, JERK_FAULT_MPS3
        self.set_speed_kph = 0.0

    # ------------------------------------------------------------ receive
    def fail_eps(self, t_s: float, reason: str, code: int = EAC_EXTERNAL_MONITOR_INHIBIT) -> None:
        if not self.eps_fault.active:
            self.eps_error = code
        super().fail_eps(t_s, reason)

    def receive(self, t_s: float, frame: CanFrame) -> None:
        if frame.bus != self.car_bus:
            return
        if frame.address == _STEER.address:
            self._receive_steering(t_s, frame.data)
        elif frame.address == self.allow_mon.view.address:
            reason = self.allow_mon.check(t_s, frame.data)
            if reason is not None:
                self.reject(f"APS_eacMonitor_{reason}")
                self.fail_eps(t_s, f"APS_eacMonitor {reason}")
                return
            self.eac_allow = self.allow_mon.view.value(frame.data, "APS_eacAllow") == 1
        elif frame.address == _CONTROL.address:
            self._receive_control(t_s, frame.data)

    def _receive_steering(self, t_s: float, data: bytes) -> None:
        reason = self.steer_mon.check(t_s, data)
        if reason is not None:
            self.reject(f"DAS_steeringControl_{reason}")
            self.fail_eps(t_s, f"DAS_steeringControl {reason}")
            return
        values = _STEER.decode(data)
        request = -values["DAS_steeringAngleRequest"]  # the car's sign is right +
        half_lsb = 0.5 * _STEER.lsb("DAS_steeringAngleRequest")
        if int(values["DAS_steeringControlType"]) != STEER_ANGLE_CONTROL:
            if self.inactive_steering_request(t_s):
                self.eps_error = EAC_ERROR_IDLE
            return
        self.active_steering_request()
        if self.eps_fault.active:
            return  # inhibited: ignored until released
        if not self.eac_allow or self.allow_mon.gap_exceeded(t_s):
            self.fail_eps(t_s, "no APS_eacAllow")
            return
        if abs(request) > STEER_ANGLE_MAX_DEG + half_lsb:
            self.reject("angle_range")
            self.fail_eps(t_s, "angle beyond 360 deg", EAC_ERROR_HIGH_ANGLE_REQ)
            return
        period = self.steer_mon.spec.period_s
        if self.eps_active and self.request_t is not None:
            frames = max(1, round((t_s - self.request_t) / period))
            reference = self.request_deg
        else:
            frames, reference = 1, self.wheel_deg  # taking over the wheel where it is
        if abs(request - reference) > EPS_FAULT_STEP_DEG * frames + half_lsb:
            self.reject("angle_rate")
            self.fail_eps(t_s, "angle step beyond 12 deg/frame", EAC_ERROR_HIGH_ANGLE_RATE_REQ)
            return
        self.eps_active = True
        self.request_deg, self.request_t = request, t_s
        self.wheel_deg = request

    def _receive_control(self, t_s: float, data: bytes) -> None:
        reason = self.control_mon.check(t_s, data)
        if reason is not None:
            self.reject(f"DAS_control_{reason}")
            self.fail_acc(t_s, f"DAS_control {reason}")
            return
        values = _CONTROL.decode(data)
        half_lsb = 0.5 * _CONTROL.lsb("DAS_accelMin")
        if int(values["DAS_aebEvent"]) != 0:
            self.reject("aeb_request")
            self.fail_acc(t_s, "AEB requested by DAS_control")
            return
        for name in ("DAS_accelMin", "DAS_accelMax"):
            if not (ACCEL_MIN_MPS2 - half_lsb <= values[name] <= ACCEL_MAX_MPS2 + half_lsb):
                self.reject("accel_range")
                self.fail_acc(t_s, f"{name} {values[name]:.2f} m/s² out of range")
                return
        if values["DAS_jerkMax"] > JERK_FAULT_MPS3 or values["DAS_jerkMin"] < -JERK_FAULT_MPS3:
            self.reject("jerk_range")
            self.fail_acc(t_s, "jerk limits beyond 5 m/s³")
            return
        state = int(values["DAS_accState"])
        if state == ACC_CANCEL_GENERIC_SILENT:
            self.cruise_on = False
            self.following = False
            return
        if state != ACC_ON:
            self.following = False
            return
        self.accel_target = values["DAS_accelMin"]
        self.jerk_min, self.jerk_max = values["DAS_jerkMin"], values["DAS_jerkMax"]
        self.set_speed_kph = values["DAS_setSpeed"]
        self.following = True

    # -------------------------------------------------------- supervision
    def supervise(self, t_s: float, state: tuple[float, ...]) -> None:
        self.supervise_driver()
        self.supervise_commands(t_s, (self.steer_mon, self.allow_mon), self.control_mon)

    def actuation(self, t_s: float, state: tuple[float, ...], dt_s: float) -> tuple[float, float]:
        accel = self.follow_acceleration(self.accel_target, self.jerk_min * dt_s,
                                         self.jerk_max * dt_s)
        self.wheel_rate_dps = (self.wheel_deg - self._wheel_prev) / dt_s
        self._wheel_prev = self.wheel_deg
        return (self.port.traction_force(accel),
                math.radians(self.wheel_deg / self.port.steer_ratio))

    # -------------------------------------------------------------- send
    def cruise_state(self, standstill: bool) -> int:
        if self.acc_fault.active:
            return CRUISE_FAULT
        if not self.cruise_on:
            return CRUISE_STANDBY
        return CRUISE_STANDSTILL if standstill else CRUISE_ENABLED

    def eac_status(self) -> int:
        if self.eps_fault.active:
            return EAC_INHIBITED
        return EAC_ACTIVE if self.eps_active else EAC_AVAILABLE

    def _values(self, name: str, m: Motion) -> dict[str, float]:
        driver = self.driver
        standstill = m.u_mps < self.config.standstill_speed_mps
        speed_kph = max(m.u_mps, 0.0) * KPH_PER_MPS
        if name == "DI_speed":
            return {"DI_vehicleSpeed": speed_kph, "DI_uiSpeed": min(round(speed_kph), 254),
                    "DI_uiSpeedUnits": 1}
        if name == "DI_systemStatus":
            return {"DI_gear": GEAR_D if driver.in_drive else GEAR_P, "DI_accelPedalPos": 0.0,
                    "DI_systemState": 5}
        if name == "ESP_status":
            return {"ESP_driverBrakeApply": ESP_DRIVER_APPLYING if driver.brake_pressed
                    else ESP_NOT_APPLIED}
        if name == "EPAS3S_sysStatus":
            return {"EPAS3S_internalSAS": -self.wheel_deg, "EPAS3S_handsOnLevel": 0,
                    "EPAS3S_torsionBarTorque": 0.0, "EPAS3S_eacStatus": self.eac_status(),
                    "EPAS3S_eacErrorCode": self.eps_error, "EPAS3S_internalSASQF": 1}
        if name == "DI_state":
            return {"DI_cruiseState": self.cruise_state(standstill), "DI_speedUnits": 1,
                    "DI_autoparkState": AUTOPARK_STANDBY,
                    "DI_digitalSpeed": min(max(self.set_speed_kph, 0.0), 255.0)}
        if name == "ESP_B":
            return {"ESP_vehicleSpeed": speed_kph, "ESP_vehicleStandstillSts": int(standstill),
                    "ESP_wheelSpeedsQF": 1}
        if name == "UI_warning":
            return {"buckleStatus": int(driver.seatbelt_latched),
                    "anyDoorOpen": int(driver.door_open)}
        if name == "ESP_wheelSpeeds":
            return {f"ESP_wheelSpeed{k}": v * KPH_PER_MPS
                    for k, v in zip(("FrL", "FrR", "ReL", "ReR"), self.wheel_speeds(m))}
        if name == "SCCM_steeringAngleSensor":
            return {"SCCM_steeringAngle": -self.wheel_deg,
                    "SCCM_steeringAngleSpeed": -self.wheel_rate_dps,
                    "SCCM_steeringAngleValidity": 1, "SCCM_steeringAngleSensorStatus": 0}
        if name == "DAS_status":
            return {"DAS_autopilotState": 2}  # AVAILABLE, no blind-spot warnings
        if name == "DAS_settings":
            return {"DAS_autosteerEnabled": int(driver.stock_lane_keeping)}
        if name == "DAS_control":
            return {"DAS_accState": 0, "DAS_aebEvent": 0}
        if name == "DAS_steeringControl":
            return {"DAS_steeringControlType": STEER_NONE, "DAS_steeringAngleRequest": 0.0}
        raise KeyError(name)

    def wheel_speeds(self, m: Motion) -> tuple[float, float, float, float]:
        return wheel_speeds(m.u_mps, m.v_mps, m.r_radps, m.steering_rad,
                            self.track_width_m, self.port.center_to_front_m)

    def frames(self, t_s: float, m: Motion) -> list[CanFrame]:
        out = []
        for name, bus in self.schedule.due(t_s):
            values = saturate(self.profile.dbc, name, self._values(name, m))
            address, data, _ = self.packer.make_can_msg(name, bus, values)
            out.append(CanFrame(address, bytes(data), bus))
        return out

    def status(self) -> dict[str, Any]:
        state = ("inhibited" if self.eps_fault.active else
                 "active" if self.eps_active else "available")
        return self.status_of({"state": state, "error_code": self.eps_error})


def actuator_envelope(car_params: Any, port: CarPortParams) -> Any:
    """What the port lets the law ask for (``controller_app.law.envelope``), from
    opendbc's tesla/values.py CarControllerParams and the DBC's resolutions:
    acceleration −3.48 … 2.0 m/s² at ±4.9 m/s³ (DAS_control every 40 ms, 0.04
    m/s² LSB); steering-wheel angle ≤ 360° and ≤ 5° per 20 ms frame, lateral
    acceleration and jerk ≈ 3.59 through the vehicle model (DAS_steeringControl
    every 20 ms, 0.1° LSB), all as road-wheel angles (÷ steerRatio)."""
    from opendbc.car.tesla.values import CarControllerParams as P

    from controller_app.law.envelope import ActuatorEnvelope
    from hil.vehicle.envelope import slip_factor

    limits = P.ANGLE_LIMITS
    ratio = port.steer_ratio
    frame_s = P.STEER_STEP * 0.01
    track_m = get_profile(port.platform).track_width_m
    if track_m is None:
        raise ValueError(f"{port.platform}: the envelope needs the car's track width")
    return ActuatorEnvelope(
        mass_kg=port.mass_kg, wheelbase_m=port.wheelbase_m,
        slip_factor_s2pm2=slip_factor(car_params), cg_to_front_m=port.center_to_front_m,
        cornering_rear_npr=port.tire_stiffness_rear_npr,
        accel_min_mps2=P.ACCEL_MIN, accel_max_mps2=P.ACCEL_MAX,
        jerk_up_max_mps3=P.JERK_LIMIT_MAX, jerk_down_max_mps3=-P.JERK_LIMIT_MIN,
        accel_frame_s=0.04, accel_resolution_mps2=_CONTROL.lsb("DAS_accelMin"),
        steer_max_rad=math.radians(limits.STEER_ANGLE_MAX) / ratio,
        steer_rate_max_radps=math.radians(limits.MAX_ANGLE_RATE) / ratio / frame_s,
        lat_accel_max_mps2=limits.MAX_LATERAL_ACCEL, lat_jerk_max_mps3=limits.MAX_LATERAL_JERK,
        steer_frame_s=frame_s,
        steer_resolution_rad=math.radians(_STEER.lsb("DAS_steeringAngleRequest")) / ratio,
        yaw_rate_resolution_radps=(_WHEELS.lsb("ESP_wheelSpeedReR") / KPH_PER_MPS
                                   / track_m))
