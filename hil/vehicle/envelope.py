"""The actuator envelope of a car, for the car-grade laws (``et-acc-car``, ``stanley``).

:func:`car_envelope` builds :class:`controller_app.law.envelope.ActuatorEnvelope`
from the opendbc port of the car: its CarParams (mass, wheelbase, CG,
cornering stiffness, steer ratio, the slip factor of its ``VehicleModel``) and
the limits its carcontroller applies (each car's module,
``hil.vehicle.tesla.actuator_envelope`` / ``hil.vehicle.ford.actuator_envelope``).
:func:`law_knowledge` is what a run hands to ``make_controller``: for the
car-grade laws the envelope's fields (flat names, as ``--param`` takes them),
for the paper's laws the vehicle they know (m, I, a, C_f).
"""
from __future__ import annotations

import dataclasses
from typing import Any

from controller_app.law.envelope import ActuatorEnvelope

#: the laws that take an ActuatorEnvelope (controller_app.law)
ENVELOPE_LAWS = ("et-acc-car", "stanley")


def slip_factor(car_params: Any) -> float:
    """K of opendbc's ``calc_slip_factor`` for CarParams [s²/m²]."""
    from opendbc.car.vehicle_model import VehicleModel, calc_slip_factor

    return float(calc_slip_factor(VehicleModel(car_params)))


def car_envelope(platform: Any) -> ActuatorEnvelope:
    """The envelope of ``platform``'s opendbc port (module docstring); a name or
    a car resolved once (:func:`hil.vehicle.carport.resolve_car`)."""
    from hil.vehicle.carport import resolve_car

    car = resolve_car(platform)
    return car.profile.behaviour().actuator_envelope(car.car_params, car.params)


def paper_knowledge(params: Any) -> dict[str, float]:
    """What the paper's laws know of the vehicle: the car port's m, I, a, C_f
    (:class:`hil.vehicle.carport.CarPortParams`)."""
    p = params
    return {"mass_kg": p.mass_kg, "yaw_inertia_kgm2": p.yaw_inertia_kgm2,
            "cg_to_front_m": p.center_to_front_m,
            "cornering_front_npr": p.tire_stiffness_front_npr}


def law_knowledge(controller: str, platform: Any) -> dict[str, Any]:
    """The ``make_controller`` overrides that tell ``controller`` the car it
    drives: the envelope's fields that differ from the defaults (the plant
    emulator's) for the car-grade laws, else :func:`paper_knowledge`.
    ``platform``: a name or a resolved car (then opendbc is not asked again)."""
    from hil.vehicle.carport import resolve_car

    car = resolve_car(platform)
    if controller in ENVELOPE_LAWS:
        env = car_envelope(car)
        default = ActuatorEnvelope()
        return {f.name: getattr(env, f.name) for f in dataclasses.fields(env)
                if getattr(env, f.name) != getattr(default, f.name)}
    return paper_knowledge(car.params)


__all__ = ["ENVELOPE_LAWS", "car_envelope", "law_knowledge", "paper_knowledge", "slip_factor"]
