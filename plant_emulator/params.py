"""The plant's physical parameters by name: what ``--plant-param NAME=VALUE``
sets on ``hil run`` and ``hil plant`` (and ``hil sim``): a field of model (5)
(:class:`~plant_emulator.model.VehicleParams`: mass_kg, yaw_inertia_kgm2,
cornering_front_npr, ...) or of the steering actuator
(:class:`~plant_emulator.actuator.ActuatorParams`: steering_rate_limit_radps).

Pure: names and numbers in, frozen parameter dataclasses out; the law's own
parameters are never touched (a perturbed plant is a plant the law does not know).
"""
from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from plant_emulator.actuator import ActuatorParams
from plant_emulator.model import VehicleParams

VEHICLE_FIELDS = tuple(f.name for f in dataclasses.fields(VehicleParams))
ACTUATOR_FIELDS = tuple(f.name for f in dataclasses.fields(ActuatorParams))


def plant_parameters(values: Mapping[str, Any]) -> tuple[VehicleParams, ActuatorParams]:
    """(model (5) parameters, steering actuator) with ``values`` (name -> number)
    over the defaults. ValueError (one line) on an unknown name, a value that is
    not a number, or one the dataclass refuses (e.g. a rate limit <= 0)."""
    vehicle: dict[str, float] = {}
    actuator: dict[str, float] = {}
    for name, value in values.items():
        if name in VEHICLE_FIELDS:
            target = vehicle
        elif name in ACTUATOR_FIELDS:
            target = actuator
        else:
            raise ValueError(f"unknown plant parameter {name!r}; choose a VehicleParams field "
                             f"({', '.join(sorted(VEHICLE_FIELDS))}) or an actuator field "
                             f"({', '.join(sorted(ACTUATOR_FIELDS))})")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"plant parameter {name} must be a number, got {value!r}")
        target[name] = float(value)
    return VehicleParams(**vehicle), ActuatorParams(**actuator)
