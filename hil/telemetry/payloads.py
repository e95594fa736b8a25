"""CAN frames -> telemetry payload dicts (pure: no zenoh, no bus, no clock).

Field names and units follow ``telemetry.schema.json``. The envelope fields
(``wall_time_s``, ``seq``) are added by the publisher, not here.
"""
from __future__ import annotations

import math
from typing import Any

from hil.common.codec import (
    ControllerHeartbeat,
    HeadingUnwrapper,
    PlantMotion,
    PlantPose,
    PlantStatus,
    SteeringCommand,
    TractionCommand,
)


def json_safe(value: Any) -> Any:
    """Non-finite floats -> None (JSON has no NaN/inf), recursively; numpy
    scalars -> Python numbers; tuples -> lists."""
    if isinstance(value, bool) or value is None or isinstance(value, (int, str)):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if hasattr(value, "tolist"):  # numpy scalar or array
        return json_safe(value.tolist())
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")


def command_payload(frame: TractionCommand | SteeringCommand, bus_time_s: float,
                    counter_check: str) -> tuple[str, dict[str, Any]]:
    if isinstance(frame, TractionCommand):
        return "command/traction", {"bus_time_s": bus_time_s, "traction_n": frame.traction_n,
                                    "counter": frame.counter, "counter_check": counter_check}
    return "command/steering", {"bus_time_s": bus_time_s, "steering_rad": frame.steering_rad,
                                "counter": frame.counter, "counter_check": counter_check}


def heartbeat_payload(frame: ControllerHeartbeat, bus_time_s: float,
                      counter_check: str) -> dict[str, Any]:
    return {"bus_time_s": bus_time_s, "mode": frame.mode, "armed": bool(frame.armed),
            "trigger_mode": frame.trigger_mode, "counter": frame.counter,
            "counter_check": counter_check}


def status_payload(frame: PlantStatus, bus_time_s: float, counter_check: str) -> dict[str, Any]:
    return {"bus_time_s": bus_time_s, "safe_state": bool(frame.safe_state),
            "fault": frame.fault, "rejected_frames": int(frame.rejected_frames),
            "overruns": int(frame.overruns), "counter": frame.counter,
            "counter_check": counter_check}


#: the estimate's fields that ``car/truth`` compares with the truth (samples.csv names)
ESTIMATE_FIELDS = ("x_m", "y_m", "psi_rad", "u_mps", "v_mps", "r_radps")


def truth_payload(truth: dict[str, Any], estimate: dict[str, Any]) -> dict[str, Any]:
    """``car/truth``: a row of truth.csv (``hil.common.runfolder.TRUTH_COLUMNS``)
    and the error of the controller's estimate at the same sample (estimate −
    truth, heading wrapped to [−π, π], ``position_m`` the distance). The file
    export and the live chain run both build it here, from the same two rows."""
    error: dict[str, Any] = {}
    for name in ESTIMATE_FIELDS:
        try:
            difference = float(estimate[name]) - float(truth[name])
        except (KeyError, TypeError, ValueError):
            difference = math.nan
        if name == "psi_rad":
            difference = math.remainder(difference, 2 * math.pi) if math.isfinite(
                difference) else math.nan
        error[name] = difference if math.isfinite(difference) else None
    dx, dy = error["x_m"], error["y_m"]
    error["position_m"] = None if dx is None or dy is None else math.hypot(dx, dy)
    payload: dict[str, Any] = {"t_s": float(truth["t_s"])}
    for name in ("x_m", "y_m", "psi_rad", "u_mps", "v_mps", "r_radps", "traction_applied_n",
                 "steering_applied_rad"):
        payload[name] = float(truth[name])
    payload["car_engaged"] = bool(truth["car_engaged"])
    payload["estimate_error"] = {k: error[k] for k in ("x_m", "y_m", "position_m", "psi_rad",
                                                       "u_mps", "v_mps", "r_radps")}
    return payload


def undecodable_payload(msg: Any, reason: str, message: str, count: int) -> dict[str, Any]:
    data = bytes(msg.data or b"")
    return {"bus_time_s": float(msg.timestamp or 0.0),
            "arbitration_id": int(msg.arbitration_id),
            "is_extended": bool(msg.is_extended_id), "dlc": int(msg.dlc),
            "data_hex": data.hex(), "reason": reason, "message": message[:200],
            "count": count}


class StatePairer:
    """Pairs PlantPose and PlantMotion of one sample by their alive counter
    (they carry the same value) and unwraps ψ. ``add`` returns the state
    payload when a pair completes, else None. A frame whose partner never
    comes (the next frame of the same kind arrives first, or the other kind
    with another counter) is counted in ``unpaired``."""

    def __init__(self) -> None:
        self._pose: tuple[int, PlantPose] | None = None
        self._motion: tuple[int, PlantMotion, float] | None = None
        self._unwrap = HeadingUnwrapper()
        self.samples = 0
        self.unpaired = 0

    def add(self, frame: PlantPose | PlantMotion, bus_time_s: float) -> dict[str, Any] | None:
        if isinstance(frame, PlantPose):
            if self._pose is not None:
                self.unpaired += 1  # previous pose never got its motion
            self._pose = (frame.counter, frame)
        else:
            if self._motion is not None:
                self.unpaired += 1
            self._motion = (frame.counter, frame, bus_time_s)
        if self._pose is None or self._motion is None:
            return None
        if self._pose[0] != self._motion[0]:
            # the older of the two can no longer be paired
            self.unpaired += 1
            if isinstance(frame, PlantPose):
                self._motion = None
            else:
                self._pose = None
            return None
        pose = self._pose[1]
        motion = self._motion[1]
        self._pose = self._motion = None
        self.samples += 1
        return {"bus_time_s": bus_time_s, "counter": pose.counter, "x_m": pose.x_m,
                "y_m": pose.y_m, "psi_rad": self._unwrap.update(motion.psi_rad),
                "psi_wrapped_rad": motion.psi_rad, "u_mps": motion.u_mps,
                "v_mps": motion.v_mps, "r_radps": motion.r_radps, "sample": self.samples}
