"""One schema-valid sample per telemetry topic (as the bridge and the sink
publish them), for the monitor and validation tests: ``sample(topic,
**fields)`` is the template with ``fields`` replaced."""
from __future__ import annotations

import copy
import json
from typing import Any

from tests.linkids import HEX_MOTION, HEX_POSE

_ENV = {"wall_time_s": 1797132670.97, "seq": 3}
_BUS = {"bus_time_s": 1797132670.96}
_LOAD = {"frames": 0, "bits": 0, "load": 0.0}
_QUEUE = {"published": 10, "queue_drops": 0, "no_session_drops": 0, "publish_errors": 0,
          "unmatched_puts": 0, "queue_depth": 0, "queue_capacity": 8192, "session_open": True,
          "session_opens": 1, "uptime_s": 1.5}

VALID: dict[str, dict[str, Any]] = {
    "state": {**_ENV, **_BUS, "counter": 7, "x_m": 19.9, "y_m": 0.0, "psi_rad": 0.1,
              "psi_wrapped_rad": 0.1, "u_mps": 1.0, "v_mps": 0.0, "r_radps": 0.0,
              "sample": 200},
    "command/traction": {**_ENV, **_BUS, "traction_n": 812.5, "counter": 1,
                         "counter_check": "ok"},
    "command/steering": {**_ENV, **_BUS, "steering_rad": 0.0123, "counter": 1,
                         "counter_check": "ok"},
    "heartbeat": {**_ENV, **_BUS, "mode": "running", "armed": True, "trigger_mode": "event",
                  "counter": 2, "counter_check": "ok"},
    "status": {**_ENV, **_BUS, "safe_state": False, "fault": "none", "rejected_frames": 0,
               "overruns": 0, "counter": 2, "counter_check": "ok"},
    "busload": {**_ENV, "window_s": 1.0, "start_s": 10.0, "end_s": 11.0, "bitrate": 500000,
                "mode": "exact", "partial": False, "frames": 200, "bits": 25000, "load": 0.05,
                "by_class": {"traction": dict(_LOAD), "steering": dict(_LOAD),
                               "heartbeat": dict(_LOAD), "state": {"frames": 200, "bits": 25000,
                                                                   "load": 0.05},
                               "status": dict(_LOAD), "other": dict(_LOAD)},
                "by_id": {HEX_POSE: {"frames": 100, "bits": 12500, "load": 0.025},
                          HEX_MOTION: {"frames": 100, "bits": 12500, "load": 0.025}},
                "error_frames": 0, "unsupported_frames": 0},
    "bridge/undecodable": {**_ENV, **_BUS, "arbitration_id": 0x123, "is_extended": False,
                           "dlc": 2, "data_hex": "abcd", "reason": "unknown_id",
                           "message": "unknown ID 0x123", "count": 1},
    "bridge/stats": {**_ENV, **_QUEUE, "frames_rx": 1260, "decoded": 1260, "undecodable": 0,
                     "undecodable_by_reason": {}, "state_samples": 600, "state_unpaired": 0,
                     "counter_anomalies": {}, "by_message": {"PlantPose": 600},
                     "busload_windows": 12, "busload_windows_skipped": 0},
    "controller/internals": {**_ENV, "t_s": 4.2, "distance_error_m": 0.123,
                             "heading_error_rad": -0.045, "nn_weight_norm_u": 1.5,
                             "saturated": False},
    "controller/trigger": {**_ENV, "t_s": 4.2, "command": "traction", "value": 812.5,
                           "law_value": 812.5, "inter_event_s": 0.05, "counter": 3,
                           "kind": "event"},
    "controller/fault": {**_ENV, "t_s": 0.9, "reason": "state_timeout"},
    "run/metadata": {**_ENV, "scenario": "round", "controller": "et-acc",
                     "trigger_mode": "event", "parameters": {"k_r": 5.0}, "embedded": True,
                     "time_scale": 1.0, "run_dir": "runs/x", "bus": "virtual"},
    "run/summary": {**_ENV, "samples": 100, "t_s": 1.0, "final": False,
                    "distance_error_rms_m": 0.2, "distance_error_max_m": 0.5,
                    "distance_error_iae_ms": 0.1, "heading_error_rms_rad": 0.01,
                    "heading_error_max_rad": 0.02, "triggers": {"traction": 17, "steering": 9},
                    "trigger_rate_hz": {"traction": 17.0, "steering": 9.0},
                    "mean_inter_event_s": {"traction": 0.06, "steering": None}, "faults": []},
    "sink/stats": {**_ENV, **_QUEUE, "serialise_errors": 0},
    "car/truth": {**_ENV, "t_s": 4.2, "x_m": 19.75, "y_m": 8.5, "psi_rad": 1.25, "u_mps": 9.5,
                  "v_mps": -0.125, "r_radps": 0.375, "traction_applied_n": 812.5,
                  "steering_applied_rad": 0.03125, "car_engaged": True,
                  "estimate_error": {"x_m": 0.05, "y_m": -0.02, "position_m": 0.0539,
                                     "psi_rad": 0.002, "u_mps": 0.01, "v_mps": None,
                                     "r_radps": 0.0}},
    "car/commands": {**_ENV, "t_s": 4.2, "now_s": 4.7, "engaged": True, "traction_held_n": 812.5,
                     "steering_held_rad": 0.03125, "accel_request_mps2": 0.5,
                     "accel_sent_mps2": 0.5, "accel_frame": False, "accel_clamped": False,
                     "steering_request": 12.5, "steering_sent": 10.0, "steering_frame": True,
                     "steering_clamped": True, "traction_sent_n": 812.5,
                     "steering_sent_rad": 0.025},
    "gateway/stats": {**_ENV, **_QUEUE, "car/commands": 470, "car/commands_lost": 0,
                      "origin_now_s": 0.48, "final": False,
                      "car_bus": {"published": 702, "skipped": 1151, "undecodable_by_reason": {},
                                  "first_bus_time_s": 1797132670.5,
                                  "last_bus_time_s": 1797132674.25},
                      "adas_bus": {"published": 269, "skipped": 421,
                                   "undecodable_by_reason": {}, "first_bus_time_s": None,
                                   "last_bus_time_s": None}},
}
#: members of the topic families (car_bus/<Message>, adas_bus/<Message>): a message of the
#: car's DBC (tesla_model3_party's DI_speed and SCCM_steeringAngleSensor)
FAMILY_VALID: dict[str, dict[str, Any]] = {
    "car_bus/DI_speed": {**_ENV, **_BUS, "DI_speedChecksum": 17, "DI_speedCounter": 3,
                         "DI_uiSpeed": 34, "DI_uiSpeedUnits": 1, "DI_vehicleSpeed": 34.5},
    "adas_bus/SCCM_steeringAngleSensor": {**_ENV, **_BUS, "SCCM_steeringAngle": -12.5},
}


def sample(topic: str, **fields: Any) -> dict[str, Any]:
    payload = copy.deepcopy(VALID[topic] if topic in VALID else FAMILY_VALID[topic])
    payload.update(fields)
    return payload


def raw(topic: str, **fields: Any) -> bytes:
    return json.dumps(sample(topic, **fields)).encode()
