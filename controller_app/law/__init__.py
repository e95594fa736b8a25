"""The control laws: ET-ACC (the paper's scheme), ET-DAC and RDC (its
comparisons), ET-ACC-smooth (ET-ACC with a steering command a real actuator
accepts; docs/controller.md), and for real cars ET-ACC-car (event-triggered,
within the car's actuator envelope, path-frame errors, re-timed reference)
and Stanley (its periodic baseline; docs/vehicle.md). Pure math: no can,
zenoh or clock imports.

    controller = make_controller("et-acc", trigger_mode="event", k_r=5.0)
    out = controller.step(t_s, measurement, reference)   # every 0.01 s

Overrides are flat keyword names of any field of the parameter dataclasses
(see params.py, et_acc.EtAccParams, rdc.RdcParams,
et_acc_smooth.EtAccSmoothParams, et_acc_car.EtAccCarParams,
stanley.StanleyParams — the car's envelope is ``envelope.ActuatorEnvelope``'s
fields); an unknown name is a ValueError. docs/controller.md and
docs/vehicle.md document every equation and choice.

A law that re-times its reference (``prepare_reference(reference, duration_s,
initial_state)``, the car-grade ones) is told the scenario by the run
(:func:`prepare_law`); without it, it tracks the reference it is given.
"""
from __future__ import annotations

import dataclasses
from typing import Any

from controller_app.law.et_acc import EtAccController, EtAccParams
from controller_app.law.et_acc_car import EtAccCarController, EtAccCarParams
from controller_app.law.et_acc_smooth import (
    EtAccSmoothController,
    EtAccSmoothParams,
    default_smooth_params,
)
from controller_app.law.rdc import RdcController, RdcParams
from controller_app.law.stanley import StanleyController, StanleyParams
from controller_app.law.types import ControlOutput, Measurement, Reference

CONTROLLER_NAMES = ("et-acc", "et-dac", "rdc", "et-acc-smooth", "et-acc-car", "stanley")
#: the laws that drive within an actuator envelope (envelope.ActuatorEnvelope)
ENVELOPE_CONTROLLERS = ("et-acc-car", "stanley")

__all__ = [
    "CONTROLLER_NAMES",
    "ENVELOPE_CONTROLLERS",
    "ControlOutput",
    "EtAccCarController",
    "EtAccCarParams",
    "EtAccController",
    "EtAccParams",
    "EtAccSmoothController",
    "EtAccSmoothParams",
    "Measurement",
    "RdcController",
    "RdcParams",
    "Reference",
    "StanleyController",
    "StanleyParams",
    "make_controller",
    "make_params",
    "prepare_law",
]


def _apply_overrides(obj: Any, overrides: dict[str, Any], used: set[str]) -> Any:
    """Replace fields of a (nested) frozen dataclass by flat keyword name."""
    changes = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            changes[f.name] = _apply_overrides(value, overrides, used)
        elif f.name in overrides:
            changes[f.name] = overrides[f.name]
            used.add(f.name)
    return dataclasses.replace(obj, **changes)


def make_params(name: str, **overrides: Any) -> Any:
    if name not in CONTROLLER_NAMES:
        raise ValueError(f"unknown controller {name!r}; choose one of {CONTROLLER_NAMES}")
    base: Any
    if name == "rdc":
        base = RdcParams()
    elif name == "et-acc-car":
        base = EtAccCarParams()
    elif name == "stanley":
        base = StanleyParams()
    else:
        base = (default_smooth_params() if name == "et-acc-smooth"
                else EtAccParams(composite=(name == "et-acc")))
        if "composite" in overrides:
            raise ValueError("'composite' is fixed by the controller name")
    used: set[str] = set()
    params = _apply_overrides(base, overrides, used)
    unknown = set(overrides) - used
    if unknown:
        raise ValueError(f"unknown parameter(s) for {name}: {sorted(unknown)}")
    return params


def make_controller(name: str, **overrides: Any) -> Any:
    """A fresh controller. ``trigger_mode="event"`` (ET-ACC/ET-DAC/ET-ACC-smooth/
    ET-ACC-car default) or ``"periodic"`` (every sample; RDC and Stanley default)."""
    params = make_params(name, **overrides)
    if isinstance(params, RdcParams):
        return RdcController(params)
    if isinstance(params, EtAccCarParams):
        return EtAccCarController(params)
    if isinstance(params, StanleyParams):
        return StanleyController(params)
    if isinstance(params, EtAccSmoothParams):
        return EtAccSmoothController(params)
    return EtAccController(params)


def prepare_law(law: Any, reference: Any, duration_s: float,
                initial_state: tuple[float, ...]) -> Any:
    """Tell ``law`` the scenario it will track, if it re-times references
    (the car-grade laws); returns the law."""
    prepare = getattr(law, "prepare_reference", None)
    if prepare is not None:
        prepare(reference, duration_s, tuple(initial_state))
    return law
