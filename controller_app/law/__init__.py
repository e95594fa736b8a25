"""The control laws: ET-ACC (the paper's scheme), ET-DAC and RDC (its
comparisons), and ET-ACC-smooth (ET-ACC with a steering command a real
actuator accepts; docs/controller.md). Pure math: no can, zenoh or clock imports.

    controller = make_controller("et-acc", trigger_mode="event", k_r=5.0)
    out = controller.step(t_s, measurement, reference)   # every 0.01 s

Overrides are flat keyword names of any field of the parameter dataclasses
(see params.py, et_acc.EtAccParams, rdc.RdcParams,
et_acc_smooth.EtAccSmoothParams); an unknown name is a ValueError. docs/controller.md documents every equation and choice.
"""
from __future__ import annotations

import dataclasses
from typing import Any

from controller_app.law.et_acc import EtAccController, EtAccParams
from controller_app.law.et_acc_smooth import (EtAccSmoothController, EtAccSmoothParams,
                                              default_smooth_params)
from controller_app.law.rdc import RdcController, RdcParams
from controller_app.law.types import ControlOutput, Measurement, Reference

CONTROLLER_NAMES = ("et-acc", "et-dac", "rdc", "et-acc-smooth")

__all__ = ["CONTROLLER_NAMES", "ControlOutput", "EtAccController", "EtAccParams",
           "EtAccSmoothController", "EtAccSmoothParams", "Measurement", "RdcController", "RdcParams", "Reference", "make_controller",
           "make_params"]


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


def make_params(name: str, **overrides: Any) -> EtAccParams | RdcParams:
    if name not in CONTROLLER_NAMES:
        raise ValueError(f"unknown controller {name!r}; choose one of {CONTROLLER_NAMES}")
    base: EtAccParams | RdcParams
    if name == "rdc":
        base = RdcParams()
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


def make_controller(name: str, **overrides: Any) -> EtAccController | RdcController:
    """A fresh controller. ``trigger_mode="event"`` (ET-ACC/ET-DAC/ET-ACC-smooth
    default) or ``"periodic"`` (every sample; RDC default)."""
    params = make_params(name, **overrides)
    if isinstance(params, RdcParams):
        return RdcController(params)
    if isinstance(params, EtAccSmoothParams):
        return EtAccSmoothController(params)
    return EtAccController(params)
