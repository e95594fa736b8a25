"""The supported platforms and their static facts (pure data, no opendbc).

A :class:`CarProfile` says what a car's port sends (the command messages,
their bus, cadence and how long the emulated ECU tolerates their absence),
where its stock ADAS sits (the bus the harness cuts), what the port's
``get_params`` looks for in the fingerprint, and which extra messages the
pose estimator reads. Per-car behaviour (sensors, emulated ECUs) lives in
``hil.vehicle.tesla`` / ``hil.vehicle.ford``; :func:`get_profile` imports it.

Cadence figures are those the car port's ``apply()`` produces (measured by
tests/unit/test_vehicle_carport.py); the tolerated gap is ours: 2.5 periods,
the usual "two missed frames" receive timeout of a periodic CAN signal (a
real ECU's value is not public; the panda drops controls only after 10
periods or 1 s of a *received* message).
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any

#: missed periods after which an emulated ECU treats a command message as lost
COMMAND_TIMEOUT_PERIODS = 2.5

ANGLE = "angle"  # steering-wheel angle command (Tesla)
CURVATURE = "curvature"  # path-curvature command (Ford)


@dataclass(frozen=True)
class CommandSpec:
    """A message the car port sends that the emulated car monitors."""

    name: str
    address: int
    bus: int  # opendbc bus number
    period_s: float  # cadence of the port's apply() [s]
    monitored: bool = True  # the emulated ECU faults when it is missing

    @property
    def timeout_s(self) -> float:
        return COMMAND_TIMEOUT_PERIODS * self.period_s


@dataclass(frozen=True)
class CarProfile:
    platform: str  # opendbc platform name
    dbc: str  # opendbc DBC of the car bus
    steering: str  # ANGLE or CURVATURE
    car_bus: int  # opendbc bus number of the car's ECUs
    adas_bus: int  # bus of the stock ADAS ECU behind the harness
    commands: tuple[CommandSpec, ...]
    # addresses per bus whose presence the port's get_params inspects (the
    # fingerprint of a car of this kind; a real car gives its own)
    fingerprint: dict[int, dict[int, int]] = field(default_factory=dict)
    # messages the estimator reads beyond CarState: (name, frequency Hz, bus)
    estimator_messages: tuple[tuple[str, int, int], ...] = ()
    track_width_m: float | None = None  # rear track, wheel-speed yaw rate [m]
    max_curvature_per_m: float | None = None  # |κ| the port allows [1/m]
    module: str = ""  # per-car module (sensors, emulated ECUs)

    def command(self, name: str) -> CommandSpec:
        for spec in self.commands:
            if spec.name == name:
                return spec
        raise KeyError(f"{self.platform} has no command message {name!r}")

    def behaviour(self) -> Any:
        """The per-car module (``hil.vehicle.tesla`` / ``hil.vehicle.ford``)."""
        return importlib.import_module(self.module)


TESLA_MODEL_3 = CarProfile(
    platform="TESLA_MODEL_3",
    dbc="tesla_model3_party",
    steering=ANGLE,
    car_bus=0,  # "party" bus
    adas_bus=2,  # "autopilot party": the Autopilot ECU's side of the harness
    commands=(
        CommandSpec("DAS_steeringControl", 0x488, 0, 0.02),
        CommandSpec("APS_eacMonitor", 0x27D, 0, 0.1),
        CommandSpec("DAS_control", 0x2B9, 0, 0.04),
    ),
    # DAS_settings (0x293) on the Autopilot side: present on a Model 3 (the
    # port reads Autosteer's setting from it; absent on a Model X / HW2.5)
    fingerprint={2: {0x293: 8}},
    estimator_messages=(("ESP_wheelSpeeds", 50, 0),),
    # published track of the Model 3 (front and rear ~1.58 m); verify on the car
    track_width_m=1.58,
    module="hil.vehicle.tesla",
)

FORD_ESCAPE_MK4 = CarProfile(
    platform="FORD_ESCAPE_MK4",
    dbc="ford_lincoln_base_pt",
    steering=CURVATURE,
    car_bus=0,  # powertrain CAN ("main")
    adas_bus=2,  # the IPMA camera's side of the harness
    commands=(
        CommandSpec("LateralMotionControl", 0x3D3, 0, 0.05),
        CommandSpec("Lane_Assist_Data1", 0x3CA, 0, 0.03),
        CommandSpec("ACCDATA", 0x186, 0, 0.02),
        CommandSpec("ACCDATA_3", 0x18A, 0, 0.2, monitored=False),  # cluster UI
        CommandSpec("IPMA_Data", 0x3D8, 0, 1.0, monitored=False),  # cluster UI
    ),
    # Gear_Shift_by_Wire_FD1 (0x5A) on the main bus: the port reads it as
    # "automatic transmission" (else manual, min enable speed 20 mph)
    fingerprint={0: {0x5A: 8}},
    estimator_messages=(("Accel_Data_FD1", 100, 0),),
    max_curvature_per_m=0.02,  # port and panda: |κ| <= 0.02 1/m (R >= 50 m)
    module="hil.vehicle.ford",
)

PROFILES: dict[str, CarProfile] = {p.platform: p for p in (TESLA_MODEL_3, FORD_ESCAPE_MK4)}


def get_profile(platform: str) -> CarProfile:
    try:
        return PROFILES[platform]
    except KeyError:
        raise KeyError(f"unsupported car {platform!r}: supported are "
                       f"{', '.join(sorted(PROFILES))}") from None


