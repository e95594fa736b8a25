"""What survives the CAN matrix: round states and commands to the DBC's scaling.

For the offline simulator's ``--quantise`` flag (comparison of the paper's
indices with and without the bus's resolution). Every number comes from the
DBC via :class:`hil_common.codec.Codec` (scale, offset, min/max of each
signal), nothing is hard-coded here; a unit test checks that each function
equals an actual encode/decode through the codec, bit for bit.

Values outside the DBC range are clamped to the nearest representable value
(the real codec would refuse to encode them: :class:`~hil_common.codec.FrameError`
"range") and a warning is logged once per signal; NaN/inf raise ValueError.
ψ is handled as on the bus: wrapped to [-π, π), quantised, and unwrapped again
by the receiver, i.e. the continuous ψ keeps its turns and only gets the
wire's rounding error.
"""
from __future__ import annotations

import logging
import math
from functools import lru_cache

from controller_app.law.types import Measurement
from hil_common.codec import Codec, SignalSpec, wrap_angle

log = logging.getLogger(__name__)

_warned: set[str] = set()


@lru_cache(maxsize=1)
def _codec() -> Codec:
    return Codec()


@lru_cache(maxsize=None)
def _spec(message: str, field: str) -> SignalSpec:
    return _codec().signal_spec(message, field)


def _quantise(message: str, field: str, value: float) -> float:
    if not math.isfinite(value):
        raise ValueError(f"cannot quantise {message}.{field}={value!r} (NaN/inf)")
    spec = _spec(message, field)
    if not spec.minimum <= value <= spec.maximum and field not in _warned:
        _warned.add(field)
        log.warning("%s.%s=%g is outside the DBC range [%g, %g] %s: clamped (the bus codec "
                    "would reject it); further clamps of this signal are not logged",
                    message, field, value, spec.minimum, spec.maximum, spec.unit)
    return spec.quantise(value)


def quantise_traction(traction_n: float) -> float:
    """T as the plant receives it from a TractionCommand frame [N]."""
    return _quantise("TractionCommand", "traction_n", traction_n)


def quantise_steering(steering_rad: float) -> float:
    """δ as the plant receives it from a SteeringCommand frame [rad]."""
    return _quantise("SteeringCommand", "steering_rad", steering_rad)


def quantise_commands(traction_n: float, steering_rad: float) -> tuple[float, float]:
    """(T, δ) as the plant receives them."""
    return quantise_traction(traction_n), quantise_steering(steering_rad)


def quantise_heading(psi_rad: float) -> float:
    """Continuous ψ after wrap -> PlantMotion frame -> receiver unwrap [rad]."""
    if not math.isfinite(psi_rad):
        raise ValueError(f"cannot quantise PlantMotion.psi_rad={psi_rad!r} (NaN/inf)")
    wrapped = wrap_angle(psi_rad)
    return psi_rad + (_quantise("PlantMotion", "psi_rad", wrapped) - wrapped)


def quantise_measurement(m: Measurement) -> Measurement:
    """The state as the controller decodes it from PlantPose + PlantMotion."""
    return Measurement(
        x_m=_quantise("PlantPose", "x_m", m.x_m),
        y_m=_quantise("PlantPose", "y_m", m.y_m),
        psi_rad=quantise_heading(m.psi_rad),
        u_mps=_quantise("PlantMotion", "u_mps", m.u_mps),
        v_mps=_quantise("PlantMotion", "v_mps", m.v_mps),
        r_radps=_quantise("PlantMotion", "r_radps", m.r_radps),
    )


def resolution() -> dict[str, float]:
    """Quantisation step of every quantised quantity (SI units), from the DBC."""
    fields = (("TractionCommand", "traction_n"), ("SteeringCommand", "steering_rad"),
              ("PlantPose", "x_m"), ("PlantPose", "y_m"), ("PlantMotion", "psi_rad"),
              ("PlantMotion", "u_mps"), ("PlantMotion", "v_mps"), ("PlantMotion", "r_radps"))
    return {field: _spec(message, field).scale for message, field in fields}
