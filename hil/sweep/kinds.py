"""Kinds of sweep parameters: which object a name belongs to, its type and
default, and how the object reaches the closed loop.

A parameter is written ``KIND.NAME``:

``law.NAME``
    any flat field name of the controller's parameter dataclasses (the
    ``--param`` names of ``hil sim``: ``a_r``, ``k_r``, ``trigger_mode``, ...);
    the controller's *knowledge* of the vehicle (``law.mass_kg``) is a law
    parameter, the true vehicle is ``plant``.
``plant.NAME``
    any field of :class:`plant_emulator.model.VehicleParams` (``mass_kg``,
    ``yaw_inertia_kgm2``, ``cornering_front_npr``, ...).
``link.NAME``
    any field of :class:`hil.simulation.link.LinkParams` (``delay_s``,
    ``jitter_s``, ``drop_rate``, ``seed``): the command frames' way to the
    actuator.
``car.NAME``
    the ``car`` engine's emulated car (:class:`hil.sweep.car.CarUnderTest`:
    ``platform`` and the scale factors of its true mass, yaw inertia and
    cornering stiffnesses; the law keeps the port's nominal figures).

A new kind (e.g. an actuator model with a steering rate limit, passed to
``simulate(actuator=...)``) is one more entry of :data:`KINDS`:
``DataclassKind("actuator", ActuatorParams, "actuator")``.
"""
from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass
from typing import Any

from controller_app.law import CONTROLLER_NAMES, make_params
from hil.simulation.link import LinkParams
from hil.sweep.car import CarUnderTest
from plant_emulator.model import VehicleParams


@dataclass(frozen=True)
class FieldInfo:
    type_: Any  # declared type (float, int, bool, str, or Optional of one)
    default: Any


def _base_type(declared: Any) -> tuple[type, bool]:
    """(float | int | bool | str, optional?) of a declared field type."""
    optional = False
    origin = typing.get_origin(declared)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(declared) if a is not type(None)]
        optional = len(args) < len(typing.get_args(declared))
        declared = args[0] if len(args) == 1 else declared
    return declared, optional


def coerce(info: FieldInfo, value: Any, where: str) -> Any:
    """``value`` as the field's type; ValueError (one line) if it is not one."""
    base, optional = _base_type(info.type_)
    if optional and (value is None or (isinstance(value, str) and value.lower() == "none")):
        return None
    if base is bool:
        if isinstance(value, bool):
            return value
        raise ValueError(f"{where}: expected true or false, got {value!r}")
    if base is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = float(value)
            if not math.isfinite(value):
                raise ValueError(f"{where}: expected a finite number, got {value!r}")
            return value
        raise ValueError(f"{where}: expected a number, got {value!r}")
    if base is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise ValueError(f"{where}: expected an integer, got {value!r}")
    if base is str:
        if isinstance(value, str):
            return value
        raise ValueError(f"{where}: expected a string, got {value!r}")
    raise ValueError(f"{where}: fields of type {info.type_!r} cannot be swept")


def dataclass_fields(cls: type) -> dict[str, FieldInfo]:
    hints = typing.get_type_hints(cls)
    instance = cls()
    return {f.name: FieldInfo(hints[f.name], getattr(instance, f.name))
            for f in dataclasses.fields(cls)}


class DataclassKind:
    """Parameters that are the fields of one frozen dataclass, passed to
    ``simulate(**{simulate_arg: instance})``."""

    def __init__(self, name: str, cls: type, simulate_arg: str | None) -> None:
        self.name = name
        self.cls = cls
        self.simulate_arg = simulate_arg
        self._fields = dataclass_fields(cls)

    def fields(self, controller: str) -> dict[str, FieldInfo]:
        return self._fields

    def build(self, controller: str, values: dict[str, Any]) -> Any:
        return self.cls(**values)

    def resolved(self, controller: str, values: dict[str, Any]) -> dict[str, Any]:
        """Every field's value (defaults filled in): a run's full input."""
        return dataclasses.asdict(self.build(controller, values))


class LawKind:
    """The controller's parameters: flat names of its nested dataclasses."""

    name = "law"
    simulate_arg = None  # goes to make_controller(name, **overrides)

    def __init__(self) -> None:
        self._cache: dict[str, dict[str, FieldInfo]] = {}

    def fields(self, controller: str) -> dict[str, FieldInfo]:
        if controller not in self._cache:
            out: dict[str, FieldInfo] = {}

            def walk(obj: Any) -> None:
                hints = typing.get_type_hints(type(obj))
                for f in dataclasses.fields(obj):
                    value = getattr(obj, f.name)
                    if dataclasses.is_dataclass(value):
                        walk(value)
                    else:
                        out[f.name] = FieldInfo(hints[f.name], value)

            walk(make_params(controller))
            out.pop("composite", None)  # fixed by the controller's name
            self._cache[controller] = out
        return self._cache[controller]

    def build(self, controller: str, values: dict[str, Any]) -> Any:
        return make_params(controller, **values)

    def resolved(self, controller: str, values: dict[str, Any]) -> dict[str, Any]:
        return dataclasses.asdict(self.build(controller, values))


KINDS: dict[str, Any] = {
    "law": LawKind(),
    "plant": DataclassKind("plant", VehicleParams, "params"),
    "link": DataclassKind("link", LinkParams, "link"),
    "car": DataclassKind("car", CarUnderTest, None),
}
#: kinds resolved into every run's inputs whatever its engine (``car`` only on its engine)
ALWAYS_RESOLVED = ("law", "plant", "link")


def split_name(full: str, default_kind: str | None = None) -> tuple[str, str]:
    """``"plant.mass_kg"`` -> ("plant", "mass_kg"); a bare name is ``default_kind``'s."""
    kind, dot, name = full.partition(".")
    if not dot:
        if default_kind is None:
            raise ValueError(f"parameter {full!r} needs a kind: KIND.NAME with KIND one of "
                             f"{', '.join(KINDS)}")
        kind, name = default_kind, full
    if kind not in KINDS:
        raise ValueError(f"unknown parameter kind {kind!r} in {full!r}: use one of "
                         f"{', '.join(KINDS)}")
    if not name:
        raise ValueError(f"parameter {full!r} has no name after {kind!r}")
    return kind, name


def field_info(full: str, controller: str) -> FieldInfo:
    kind, name = split_name(full)
    fields = KINDS[kind].fields(controller)
    if name not in fields:
        raise ValueError(f"unknown parameter {full!r} for {controller}")
    return fields[name]


def known_controllers() -> tuple[str, ...]:
    return tuple(CONTROLLER_NAMES)

