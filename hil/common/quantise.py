"""What survives the CAN matrix: round states and commands to the DBC's scaling.

For the offline simulator's ``--quantise`` flag (comparison of the paper's
indices with and without the bus's resolution). Every number comes from the
DBC via :class:`hil.common.codec.Codec` (scale, offset, min/max of each
signal), nothing is hard-coded here; unit tests check that each function
equals an actual encode/decode through the codec, bit for bit.

Values outside the DBC range are clamped to the nearest representable value
(the codec refuses to encode them, :class:`~hil.common.codec.FrameError`
"range"; a plant saturating its measured values with ``Codec.saturate``
sends exactly this) and a warning is logged once per signal; NaN/inf raise
ValueError. ψ is handled as on the bus: wrapped to [-π, π), quantised, and
unwrapped again by the receiver, i.e. the continuous ψ keeps its turns and
only gets the wire's rounding error.

:class:`Quantisation` also offers the knobs of the resolution study
(``benchmarks/quantise_effect.py``): a grid ``step_factor`` times the DBC's
(e.g. 0.01 = a 100x finer grid, as a sensitivity baseline) and ``clamp=False``
(rounding only, no range limits). The module functions use the DBC as is.
"""
from __future__ import annotations

import logging
import math
from functools import lru_cache
from typing import TYPE_CHECKING, Any, Protocol, Self, TypeVar

from hil.common.codec import TAU, Codec, SignalSpec, turns_of, wrap_angle

if TYPE_CHECKING:  # no runtime import: hil.common must not pull in the control law
    from controller_app.law.types import Measurement  # noqa: F401

class _StateLike(Protocol):
    """A Measurement-like NamedTuple: x_m, y_m, psi_rad, u_mps, v_mps, r_radps."""

    @property
    def x_m(self) -> float: ...
    @property
    def y_m(self) -> float: ...
    @property
    def psi_rad(self) -> float: ...
    @property
    def u_mps(self) -> float: ...
    @property
    def v_mps(self) -> float: ...
    @property
    def r_radps(self) -> float: ...

    def _replace(self, *args: Any, **changes: Any) -> Self: ...


M = TypeVar("M", bound=_StateLike)

log = logging.getLogger(__name__)

# (message, NamedTuple field) of every quantised quantity
QUANTISED_FIELDS = (("TractionCommand", "traction_n"), ("SteeringCommand", "steering_rad"),
                    ("PlantPose", "x_m"), ("PlantPose", "y_m"), ("PlantMotion", "psi_rad"),
                    ("PlantMotion", "u_mps"), ("PlantMotion", "v_mps"),
                    ("PlantMotion", "r_radps"))


@lru_cache(maxsize=1)
def _codec() -> Codec:
    return Codec()


class _Grid:
    """One signal's grid: phys = offset + raw·scale, raw in [raw_min, raw_max]."""

    __slots__ = (
        "clamp",
        "maximum",
        "minimum",
        "name",
        "offset",
        "raw_max",
        "raw_min",
        "scale",
        "unit",
        "warned",
    )

    def __init__(self, name: str, spec: SignalSpec, step_factor: float, clamp: bool) -> None:
        self.name = name
        self.scale = spec.scale * step_factor
        self.offset = spec.offset
        self.minimum, self.maximum, self.unit = spec.minimum, spec.maximum, spec.unit
        self.raw_min = math.ceil((spec.minimum - spec.offset) / self.scale - 1e-6)
        self.raw_max = math.floor((spec.maximum - spec.offset) / self.scale + 1e-6)
        self.clamp = clamp
        self.warned = False

    def __call__(self, value: float) -> float:
        if not math.isfinite(value):
            raise ValueError(f"cannot quantise {self.name}={value!r} (NaN/inf)")
        raw = round((value - self.offset) / self.scale)  # as cantools rounds
        if self.clamp and not self.raw_min <= raw <= self.raw_max:
            if not self.warned:
                self.warned = True
                log.warning("%s=%g is outside the DBC range [%g, %g] %s: clamped (the bus "
                            "codec would reject it); further clamps of this signal are not "
                            "logged", self.name, value, self.minimum, self.maximum, self.unit)
            raw = min(max(raw, self.raw_min), self.raw_max)
        return raw * self.scale + self.offset


class Quantisation:
    """Rounding of states and commands to the DBC's grid (or a scaled copy of it)."""

    def __init__(self, step_factor: float = 1.0, clamp: bool = True,
                 codec: Codec | None = None) -> None:
        if not (math.isfinite(step_factor) and step_factor > 0.0):
            raise ValueError(f"step_factor must be > 0, got {step_factor!r}")
        codec = codec or _codec()
        self.step_factor = step_factor
        self.clamp = clamp
        self._grid = {field: _Grid(f"{message}.{field}", codec.signal_spec(message, field),
                                   step_factor, clamp)
                      for message, field in QUANTISED_FIELDS}
        g = self._grid
        self._t, self._d = g["traction_n"], g["steering_rad"]
        self._x, self._y, self._psi = g["x_m"], g["y_m"], g["psi_rad"]
        self._u, self._v, self._r = g["u_mps"], g["v_mps"], g["r_radps"]

    def traction(self, traction_n: float) -> float:
        """T as the plant receives it from a TractionCommand frame [N]."""
        return self._t(traction_n)

    def steering(self, steering_rad: float) -> float:
        """δ as the plant receives it from a SteeringCommand frame [rad]."""
        return self._d(steering_rad)

    def commands(self, traction_n: float, steering_rad: float) -> tuple[float, float]:
        """(T, δ) as the plant receives them."""
        return self._t(traction_n), self._d(steering_rad)

    def heading(self, psi_rad: float) -> float:
        """Continuous ψ after wrap -> PlantMotion frame -> receiver unwrap [rad]."""
        if not math.isfinite(psi_rad):
            raise ValueError(f"cannot quantise PlantMotion.psi_rad={psi_rad!r} (NaN/inf)")
        wrapped = wrap_angle(psi_rad)
        return self._psi(wrapped) + TAU * turns_of(psi_rad, wrapped)  # as unwrap_angle

    def measurement(self, m: M) -> M:
        """The state as the controller decodes it from PlantPose + PlantMotion
        (same type as ``m``, e.g. :class:`controller_app.law.types.Measurement`)."""
        return m._replace(x_m=self._x(m.x_m), y_m=self._y(m.y_m),
                          psi_rad=self.heading(m.psi_rad), u_mps=self._u(m.u_mps),
                          v_mps=self._v(m.v_mps), r_radps=self._r(m.r_radps))

    def resolution(self) -> dict[str, float]:
        """Grid step of every quantised quantity (SI units)."""
        return {field: grid.scale for field, grid in self._grid.items()}


@lru_cache(maxsize=1)
def _dbc() -> Quantisation:
    return Quantisation()


def quantise_traction(traction_n: float) -> float:
    """T as the plant receives it from a TractionCommand frame [N]."""
    return _dbc().traction(traction_n)


def quantise_steering(steering_rad: float) -> float:
    """δ as the plant receives it from a SteeringCommand frame [rad]."""
    return _dbc().steering(steering_rad)


def quantise_commands(traction_n: float, steering_rad: float) -> tuple[float, float]:
    """(T, δ) as the plant receives them."""
    return _dbc().commands(traction_n, steering_rad)


def quantise_heading(psi_rad: float) -> float:
    """Continuous ψ after wrap -> PlantMotion frame -> receiver unwrap [rad]."""
    return _dbc().heading(psi_rad)


def quantise_measurement(m: M) -> M:
    """The state as the controller decodes it from PlantPose + PlantMotion."""
    return _dbc().measurement(m)


def resolution() -> dict[str, float]:
    """Quantisation step of every quantised quantity (SI units), from the DBC."""
    return _dbc().resolution()
