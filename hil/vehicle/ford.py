"""Ford Escape Mk4 (opendbc ``FORD_ESCAPE_MK4``, DBC ``ford_lincoln_base_pt``).

A curvature-steered car with a yaw-rate sensor. Buses: 0 = the powertrain
CAN ("main": PSCM, ABS, PCM, RCM, cluster); 2 = the IPMA camera's side of the
harness (the stock lane centering and ACC, replaced by the port's frames).

What the car port sends (its ``apply()``): LateralMotionControl 0x3D3 at
20 Hz (path curvature; no counter, no checksum on this CAN platform),
Lane_Assist_Data1 0x3CA at 33 Hz (an empty keep-alive the PSCM needs for
lane centering), ACCDATA 0x186 at 50 Hz (propulsion and brake acceleration
requests; no counter, no checksum), the cluster UI messages ACCDATA_3 at
5 Hz and IPMA_Data at 1 Hz. The PSCM must be configured for lane centering
(Forscan: TJA/LCA), see docs/vehicle.md.

Limits (facts from opendbc's ford/values.py, carcontroller.py and
safety/modes/ford.h): |κ| <= 0.02 1/m (R >= 50 m); curvature steps
0.00045 1/m per 20 Hz frame up to 5 m/s falling to 0.0001 at 25 m/s; above
9 m/s the command stays within 0.002 1/m of the measured curvature r/u;
acceleration -3.5 .. 2.0 m/s² (brake), gas -0.5 .. 2.0 m/s² or inactive -5.

Counters and checksums of the car's own frames: opendbc's parser checks
neither for Ford; the panda checks BrakeSysFeatures (0x415) and Yaw_Data_FD1
(0x91), whose checksum definitions (255 minus the byte sum of the covered
signals) are public in its safety code, and are emulated here. The other
``*_No_Cs`` signals have no public definition: they are sent as 0 (nothing
on the port's side reads them); every ``*_No_Cnt`` counter runs.

Emulated ECUs (:class:`EmulatedCar`):

* **PSCM**: with ``LatCtl_D_Rq`` != 0 follows the curvature as the PSCM is
  described in opendbc's values.py: its curvature rate limited to 0.009 1/m/s
  at 7 m/s falling to 0.002 at 35 m/s, |κ| <= 2.0 m/s² / u²; δ = atan(κ L)
  (kinematic bicycle, the inverse of the port-side conversion). Faults
  (``EPAS_Failure`` = 1, the port's ``steerFaultTemporary``): a 0x3D3 or
  0x3CA gap beyond 2.5 periods while in control, |κ| > 0.02, a lane-keeping
  action in Lane_Assist_Data1, a wrong length. Released by 0.1 s of
  ``LatCtl_D_Rq`` = 0.
* **ABS/PCM (ACC)**: with the driver's cruise on and ``Cmbb_B_Enbl``: the
  brake request ``AccBrkTot_A_Rq`` when ``AccBrkDecel_B_Rq`` is set, else the
  propulsion request ``AccPrpl_A_Rq`` (inactive at -5: coast), as T = m·a.
  Faults (``CcStat_D_Actl`` = 1 "Denied", the port's ``accFaulted``): a gap
  beyond 50 ms while engaged, requests outside the panda's ranges. Released
  when the driver switches the cruise on again.

Sensors: yaw rate ``VehYaw_W_Actl`` (0.0002 rad/s LSB) and lateral
acceleration ``VehLat2_A_Actl`` (0.01 m/s² LSB) in SAE axes (right +, as the
port's ``current_curvature = -yawRate / v`` shows for the yaw rate; the same
axes are assumed for the acceleration), speed ``Veh_V_ActlBrk`` (0.01 km/h).
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from opendbc.can import CANPacker
from opendbc.can.dbc import DBC

from hil.vehicle.car_emulator import (
    CommandMonitor,
    DriverInputs,
    EmulatedCarBase,
    EmulatorConfig,
    FrameSchedule,
    Motion,
    rate_limited,
)
from hil.vehicle.carport import CanFrame, CarPortParams, CarSensors, CommandReadback
from hil.vehicle.dbcview import FrameView, saturate, signal_range

if TYPE_CHECKING:
    from hil.vehicle.cars import CarProfile

KPH_PER_MPS = 3.6
DBC_NAME = "ford_lincoln_base_pt"

MAX_CURVATURE_PER_M = 0.02  # port and panda [1/m]
PSCM_RATE_SPEEDS_MPS = (7.0, 35.0)  # the PSCM's curvature rate limit ...
PSCM_RATE_PER_M_S = (0.009, 0.002)  # ... falls with speed [1/m/s]
PSCM_MAX_LAT_ACCEL_MPS2 = 2.0  # the PSCM's curvature limit as a lateral acceleration [m/s²]
ACCEL_MIN_MPS2, ACCEL_MAX_MPS2 = -3.5, 2.0  # AccBrkTot_A_Rq range (panda) [m/s²]
GAS_MIN_MPS2, GAS_INACTIVE_MPS2 = -0.5, -5.0  # AccPrpl_A_Rq active minimum, inactive value

CC_DENIED, CC_STANDBY, CC_ACTIVE = 1, 3, 5  # CcStat_D_Actl
TRN_DRIVE, TRN_PARK = 3, 0  # TrnRng_D_Rq
QUALITY_OK = 3  # every *_D_Qf

# the frames the emulated car sends: (name, opendbc bus, cycle time s): the
# DBC's GenMsgCycleTime where it has one, else the panda's receive-check rate
# (Yaw_Data_FD1 100 Hz), else ours.
FRAMES = (
    ("SteeringPinion_Data", 0, 0.01),
    ("BrakeSysFeatures", 0, 0.02),
    ("Yaw_Data_FD1", 0, 0.01),
    ("Accel_Data_FD1", 0, 0.01),
    ("DesiredTorqBrk", 0, 0.02),
    ("EngVehicleSpThrottle", 0, 0.01),
    ("EngVehicleSpThrottle2", 0, 0.02),
    ("BrakeSnData_4", 0, 0.02),
    ("EngBrakeData", 0, 0.02),
    ("EPAS_INFO", 0, 0.02),
    ("Cluster_Info1_FD1", 0, 0.1),
    ("INSTRUMENT_PANEL", 0, 0.5),
    ("BCM_Lamp_Stat_FD1", 0, 0.1),
    ("Steering_Data_FD1", 0, 0.1),
    ("BodyInfo_3_FD1", 0, 0.1),
    ("RCMStatusMessage2_FD1", 0, 0.1),
    ("PowertrainData_10", 0, 0.1),
    ("Gear_Shift_by_Wire_FD1", 0, 0.1),
    ("ACCDATA_3", 2, 0.2),  # the stock IPMA's, behind the harness
    ("ACCDATA_2", 2, 0.02),
    ("IPMA_Data", 2, 1.0),
)

_LMC = FrameView.of(DBC_NAME, "LateralMotionControl")
_LKA = FrameView.of(DBC_NAME, "Lane_Assist_Data1")
_ACC = FrameView.of(DBC_NAME, "ACCDATA")
_BUTTONS = FrameView.of(DBC_NAME, "Steering_Data_FD1")
_ACCEL = FrameView.of(DBC_NAME, "Accel_Data_FD1")


_YAW = FrameView.of(DBC_NAME, "Yaw_Data_FD1")
_YAW_RANGE = signal_range(_YAW.signal("VehYaw_W_Actl"))
_LAT_RANGE = signal_range(_ACCEL.signal("VehLat2_A_Actl"))


def unsaturated(value: float, bounds: tuple[float, float], lsb: float) -> float | None:
    """None for a reading at the end of its signal's range (a saturated sensor)."""
    return None if value <= bounds[0] + lsb or value >= bounds[1] - lsb else value


def read_sensors(cs, extra_parsers, params: CarPortParams) -> CarSensors:
    """u from BrakeSysFeatures, r from Yaw_Data_FD1, a_y from Accel_Data_FD1
    (SAE right + turned into the paper's left +), δ from the pinion angle;
    a saturated yaw rate or acceleration counts as not measured."""
    lateral_sae = extra_parsers[0].vl["Accel_Data_FD1"]["VehLat2_A_Actl"]
    yaw = unsaturated(cs.yawRate, _YAW_RANGE, 0.0002)
    lateral = unsaturated(lateral_sae, _LAT_RANGE, 0.01)
    return CarSensors(speed_mps=cs.vEgoRaw, yaw_rate_radps=None if yaw is None else -yaw,
                      lateral_accel_mps2=None if lateral is None else -lateral,
                      road_wheel_angle_rad=math.radians(cs.steeringAngleDeg) / params.steer_ratio)


def requested_accel(values: dict[str, float]) -> float:
    """The acceleration an ACCDATA frame asks for (the port's encoding: the
    brake request when AccBrkDecel_B_Rq is set, else the propulsion request;
    an inactive propulsion request asks for nothing: 0)."""
    if values["AccBrkDecel_B_Rq"] >= 0.5:
        return values["AccBrkTot_A_Rq"]
    gas = values["AccPrpl_A_Rq"]
    return 0.0 if gas <= GAS_INACTIVE_MPS2 + 0.5 * _ACC.lsb("AccPrpl_A_Rq") else gas


def read_commands(frames: list[CanFrame], profile: CarProfile) -> CommandReadback:
    """Curvature [1/m, left +] and acceleration [m/s²] in the port's frames; the
    acceleration's resolution is that of the signal it was read from (the brake
    request's 0.0039 m/s² when flagged, else the propulsion request's 0.01)."""
    curvature = accel = None
    accel_lsb = _ACC.lsb("AccPrpl_A_Rq")
    for frame in frames:
        if frame.bus != profile.car_bus:
            continue
        if frame.address == _LMC.address:
            curvature = -_LMC.value(frame.data, "LatCtlCurv_No_Actl")
        elif frame.address == _ACC.address:
            values = _ACC.decode(frame.data)
            accel = requested_accel(values)
            if values["AccBrkDecel_B_Rq"] >= 0.5:
                accel_lsb = _ACC.lsb("AccBrkTot_A_Rq")
    return CommandReadback(curvature, _LMC.lsb("LatCtlCurv_No_Actl"), accel, accel_lsb)


def brake_sys_checksum(raw_speed: int, quality: int, counter: int) -> int:
    """VehVActlBrk_No_Cs: 255 minus the byte sum of the speed, its quality
    flag and counter (the definition in opendbc's panda safety, ford.h)."""
    total = (raw_speed >> 8) + (raw_speed & 0xFF) + quality + counter
    return 0xFF - (total & 0xFF)


def yaw_data_checksum(raw_roll: int, raw_yaw: int, counter: int, roll_quality: int,
                      yaw_quality: int) -> int:
    """VehRollYawW_No_Cs: 255 minus the byte sum of roll and yaw rates, the
    counter and both quality flags (panda safety, ford.h)."""
    total = ((raw_roll >> 8) + (raw_roll & 0xFF) + (raw_yaw >> 8) + (raw_yaw & 0xFF)
             + counter + roll_quality + yaw_quality)
    return 0xFF - (total & 0xFF)


def _raw(signal, value: float) -> int:
    """The packer's rounding of a physical value (opendbc CANPacker.pack)."""
    raw = int(math.floor((value - signal.offset) / signal.factor + 0.5))
    return raw & ((1 << signal.size) - 1)


class EmulatedCar(EmulatedCarBase):
    """PSCM + ACC of an Escape Mk4 and every frame the port's CarState reads."""

    def __init__(self, profile: CarProfile, port: CarPortParams, driver: DriverInputs,
                 config: EmulatorConfig) -> None:
        super().__init__(profile, port, driver, config)
        self.packer = CANPacker(profile.dbc)
        self.schedule = FrameSchedule(FRAMES)
        self._msgs = DBC(profile.dbc).name_to_msg
        self._counters: dict[str, int] = {}
        self.lmc_mon = CommandMonitor(profile.command("LateralMotionControl"), _LMC)
        self.lka_mon = CommandMonitor(profile.command("Lane_Assist_Data1"), _LKA)
        self.acc_mon = CommandMonitor(profile.command("ACCDATA"), _ACC)
        self.curvature_cmd = 0.0
        self.curvature_applied = 0.0
        self.pscm_limited = 0  # cycles the PSCM's own rate/lateral limits acted
        self.accel_request = 0.0

    # ------------------------------------------------------------ receive
    def receive(self, t_s: float, frame: CanFrame) -> None:
        if frame.bus != self.car_bus:
            return
        if frame.address == _LMC.address:
            self._receive_lateral(t_s, frame.data)
        elif frame.address == _LKA.address:
            reason = self.lka_mon.check(t_s, frame.data)
            if reason is None and self.lka_mon.view.value(frame.data, "LkaActvStats_D2_Req") != 0:
                reason = "lka_action"
            if reason is not None:
                self.reject(f"Lane_Assist_Data1_{reason}")
                self.fail_eps(t_s, f"Lane_Assist_Data1 {reason}")
        elif frame.address == _ACC.address:
            self._receive_acc(t_s, frame.data)
        elif frame.address == _BUTTONS.address and len(frame.data) == _BUTTONS.size:
            values = _BUTTONS.decode(frame.data)
            if values["CcAslButtnCnclPress"] >= 0.5:
                self.cruise_on = False
                self.driver.cruise_engaged = False
            if values["TjaButtnOnOffPress"] >= 0.5:
                self.driver.stock_lane_keeping = False  # the stock lane centering toggles off

    def _receive_lateral(self, t_s: float, data: bytes) -> None:
        reason = self.lmc_mon.check(t_s, data)
        if reason is not None:
            self.reject(f"LateralMotionControl_{reason}")
            self.fail_eps(t_s, f"LateralMotionControl {reason}")
            return
        values = _LMC.decode(data)
        if int(values["LatCtl_D_Rq"]) == 0:
            self.inactive_steering_request(t_s)
            return
        self.active_steering_request()
        if self.eps_fault.active:
            return
        curvature = -values["LatCtlCurv_No_Actl"]  # Ford's sign: right +
        if abs(curvature) > MAX_CURVATURE_PER_M + 0.5 * _LMC.lsb("LatCtlCurv_No_Actl"):
            self.reject("curvature_range")
            self.fail_eps(t_s, f"curvature {curvature:.5f} 1/m beyond 0.02")
            return
        if self.lka_mon.last_good_s is None:
            self.fail_eps(t_s, "no Lane_Assist_Data1")
            return
        self.eps_active = True
        self.curvature_cmd = curvature

    def _receive_acc(self, t_s: float, data: bytes) -> None:
        reason = self.acc_mon.check(t_s, data)
        if reason is not None:
            self.reject(f"ACCDATA_{reason}")
            self.fail_acc(t_s, f"ACCDATA {reason}")
            return
        values = _ACC.decode(data)
        half = 0.5 * _ACC.lsb("AccBrkTot_A_Rq")
        brake, gas = values["AccBrkTot_A_Rq"], values["AccPrpl_A_Rq"]
        gas_inactive = abs(gas - GAS_INACTIVE_MPS2) <= 0.5 * _ACC.lsb("AccPrpl_A_Rq")
        if not (ACCEL_MIN_MPS2 - half <= brake <= ACCEL_MAX_MPS2 + half):
            self.reject("accel_range")
            self.fail_acc(t_s, f"AccBrkTot_A_Rq {brake:.3f} m/s² out of range")
            return
        if not gas_inactive and not (GAS_MIN_MPS2 - 0.005 <= gas <= ACCEL_MAX_MPS2 + 0.005):
            self.reject("gas_range")
            self.fail_acc(t_s, f"AccPrpl_A_Rq {gas:.2f} m/s² out of range")
            return
        if values["Cmbb_B_Enbl"] < 0.5:
            self.following = False
            return
        self.accel_request = requested_accel(values)
        self.following = True

    # -------------------------------------------------------- supervision
    @property
    def _delta(self) -> float:
        return math.atan(self.curvature_applied * self.port.wheelbase_m)

    def supervise(self, t_s: float, state: tuple[float, ...]) -> None:
        self.supervise_driver()
        self.supervise_commands(t_s, (self.lmc_mon, self.lka_mon), self.acc_mon)

    def actuation(self, t_s: float, state: tuple[float, ...], dt_s: float) -> tuple[float, float]:
        u = state[3]
        if self.eps_active:
            rate = float(np.interp(u, PSCM_RATE_SPEEDS_MPS, PSCM_RATE_PER_M_S)) * dt_s
            limit = min(MAX_CURVATURE_PER_M, PSCM_MAX_LAT_ACCEL_MPS2 / max(u, 1.0) ** 2)
            target = min(max(self.curvature_cmd, -limit), limit)
            new = rate_limited(target, self.curvature_applied, -rate, rate)
            if abs(new - self.curvature_cmd) > 1e-12:
                self.pscm_limited += 1
            self.curvature_applied = new
        accel = self.follow_acceleration(self.accel_request)
        return self.port.traction_force(accel), self._delta

    # -------------------------------------------------------------- send
    def _values(self, name: str, m: Motion) -> dict[str, float]:
        d = self.driver
        speed_kph = max(m.u_mps, 0.0) * KPH_PER_MPS
        if name == "SteeringPinion_Data":
            return {"StePinComp_An_Est": math.degrees(m.steering_rad) * self.port.steer_ratio}
        if name == "BrakeSysFeatures":
            return {"Veh_V_ActlBrk": speed_kph}
        if name == "Yaw_Data_FD1":
            return {"VehYaw_W_Actl": -m.r_radps, "VehRol_W_Actl": 0.0}
        if name == "Accel_Data_FD1":
            return {"VehLat2_A_Actl": -m.lateral_accel_mps2,
                    "VehLong2_A_Actl": m.longitudinal_accel_mps2, "VehVert2_A_Actl": 0.0}
        if name == "DesiredTorqBrk":
            return {"VehStop_D_Stat": 1 if m.u_mps < self.config.standstill_speed_mps else 0}
        if name == "EngVehicleSpThrottle":
            return {"ApedPos_Pc_ActlArb": 0.0}
        if name == "EngVehicleSpThrottle2":
            return {"Veh_V_ActlEng": speed_kph}
        if name == "BrakeSnData_4":
            return {"BrkTot_Tq_Actl": 0.0}
        if name == "EngBrakeData":
            status = (CC_DENIED if self.acc_fault.active else
                      CC_ACTIVE if self.cruise_on else CC_STANDBY)
            return {"BpedDrvAppl_D_Actl": 2 if d.brake_pressed else 1, "CcStat_D_Actl": status,
                    "Veh_V_DsplyCcSet": 0}
        if name == "EPAS_INFO":
            return {"EPAS_Failure": 1 if self.eps_fault.active else 0, "SteeringColumnTorque": 0.0}
        if name == "Cluster_Info1_FD1":
            return {"DrvSlipCtlMde_D_Rq": 0, "AccEnbl_B_RqDrv": 1}
        if name == "INSTRUMENT_PANEL":
            return {"METRIC_UNITS": 1}
        if name == "BodyInfo_3_FD1":
            return {"DrStatDrv_B_Actl": int(d.door_open)}
        if name == "RCMStatusMessage2_FD1":
            return {"FirstRowBuckleDriver": 1 if d.seatbelt_latched else 2}
        if name == "PowertrainData_10":
            return {"TrnRng_D_Rq": TRN_DRIVE if d.in_drive else TRN_PARK}
        if name == "ACCDATA_3":
            return {"Tja_D_Stat": 1 if d.stock_lane_keeping else 0}
        if name in ("BCM_Lamp_Stat_FD1", "Steering_Data_FD1", "Gear_Shift_by_Wire_FD1",
                    "ACCDATA_2", "IPMA_Data"):
            return {}
        raise KeyError(name)

    def _pack(self, name: str, bus: int, values: dict[str, float]) -> CanFrame:
        msg = self._msgs[name]
        for sig_name in msg.sigs:
            if sig_name.endswith(("_D_Qf", "_D_QF")):
                values.setdefault(sig_name, QUALITY_OK)
        for sig_name, sig in msg.sigs.items():
            if sig_name.endswith("_No_Cnt"):
                count = self._counters.get(sig_name, -1) + 1
                count %= 1 << sig.size
                self._counters[sig_name] = count
                values[sig_name] = count
        if name == "BrakeSysFeatures":
            values["VehVActlBrk_No_Cs"] = brake_sys_checksum(
                _raw(msg.sigs["Veh_V_ActlBrk"], values["Veh_V_ActlBrk"]),
                int(values["VehVActlBrk_D_Qf"]), int(values["VehVActlBrk_No_Cnt"]))
        elif name == "Yaw_Data_FD1":
            values["VehRollYawW_No_Cs"] = yaw_data_checksum(
                _raw(msg.sigs["VehRol_W_Actl"], values["VehRol_W_Actl"]),
                _raw(msg.sigs["VehYaw_W_Actl"], values["VehYaw_W_Actl"]),
                int(values["VehRollYaw_No_Cnt"]), int(values["VehRolWActl_D_Qf"]),
                int(values["VehYawWActl_D_Qf"]))
        address, data, _ = self.packer.make_can_msg(name, bus, values)
        return CanFrame(address, bytes(data), bus)

    def _saturated(self, name: str, values: dict[str, float]) -> dict[str, float]:
        return saturate(self.profile.dbc, name, values)

    def frames(self, t_s: float, m: Motion) -> list[CanFrame]:
        return [self._pack(name, bus, self._saturated(name, self._values(name, m)))
                for name, bus in self.schedule.due(t_s)]

    def status(self) -> dict[str, Any]:
        state = "fault" if self.eps_fault.active else "active" if self.eps_active else "available"
        return self.status_of({"state": state, "curvature_applied_per_m": self.curvature_applied,
                               "pscm_limited_cycles": self.pscm_limited})


#: the port lowers a falling acceleration request by at most this (its
#: carcontroller's literal: "even 3.5 m/s^3 causes some overshoot") [m/s³]
PORT_BRAKE_JERK_MPS3 = 3.5


def actuator_envelope(car_params: Any, port: CarPortParams) -> Any:
    """What the port lets the law ask for (``controller_app.law.envelope``), from
    opendbc's ford/values.py CarControllerParams, its carcontroller and the
    DBC's resolutions: acceleration −3.5 … 2.0 m/s², falling at most 3.5 m/s³
    (ACCDATA every 20 ms, 0.01 m/s² LSB of the propulsion request); |κ| ≤ 0.02
    1/m, κ steps of 0.00045 (≤ 5 m/s) to 0.0001 (≥ 25 m/s) per 50 ms frame (the
    smaller, wind-up table), within 0.002 1/m of the measured r/u above 9 m/s;
    the PSCM's 2 m/s² of lateral acceleration (LateralMotionControl every 50 ms,
    2·10⁻⁵ 1/m LSB); curvatures as road-wheel angles δ = atan(κ L)."""
    from opendbc.car.ford.values import CarControllerParams as P

    from controller_app.law.envelope import ActuatorEnvelope
    from hil.vehicle.envelope import slip_factor

    L = port.wheelbase_m
    frame_s = P.STEER_STEP * 0.01
    (speed_lo, speed_hi), (step_lo, step_hi) = P.ANGLE_LIMITS.ANGLE_RATE_LIMIT_UP
    return ActuatorEnvelope(
        curvature_steered=True,
        mass_kg=port.mass_kg, wheelbase_m=L, slip_factor_s2pm2=slip_factor(car_params),
        cg_to_front_m=port.center_to_front_m, cornering_rear_npr=port.tire_stiffness_rear_npr,
        accel_min_mps2=P.ACCEL_MIN, accel_max_mps2=P.ACCEL_MAX,
        jerk_down_max_mps3=PORT_BRAKE_JERK_MPS3,
        accel_frame_s=P.ACC_CONTROL_STEP * 0.01, accel_resolution_mps2=_ACC.lsb("AccPrpl_A_Rq"),
        steer_max_rad=math.atan(P.ANGLE_LIMITS.STEER_ANGLE_MAX * L),
        steer_rate_speed_low_mps=float(speed_lo), steer_rate_at_low_radps=step_lo / frame_s * L,
        steer_rate_speed_high_mps=float(speed_hi), steer_rate_at_high_radps=step_hi / frame_s * L,
        lat_accel_max_mps2=PSCM_MAX_LAT_ACCEL_MPS2, steer_frame_s=frame_s,
        steer_resolution_rad=_LMC.lsb("LatCtlCurv_No_Actl") * L,
        curvature_error_max_per_m=P.CURVATURE_ERROR, curvature_error_speed_mps=9.0,
        yaw_rate_resolution_radps=_YAW.lsb("VehYaw_W_Actl"))
