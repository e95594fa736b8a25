"""An INS on the emulated car (``hil run --car --ins``, the sweep's
``car.ins_*``): one pose fix per car-side cycle, the emulator's true pose plus
independent Gaussian errors of the given 1σ, from a generator seeded by a
number (the same run, the same fixes). Pure: no can, no clock."""
from __future__ import annotations

import math
import random
from typing import Any


class EmulatedIns:
    def __init__(self, sigma_position_m: float, sigma_heading_rad: float, seed: int = 0) -> None:
        for name, value, top in (("sigma_position_m", sigma_position_m, 10.0),
                                 ("sigma_heading_rad", sigma_heading_rad, 1.0)):
            if not (math.isfinite(value) and 0.0 < value <= top):
                raise ValueError(f"{name} must be in (0, {top:g}], got {value!r}")
        self.sigma_position_m = float(sigma_position_m)
        self.sigma_heading_rad = float(sigma_heading_rad)
        self._gauss = random.Random(f"hil-ins-{seed}").gauss

    def fix(self, truth: Any) -> tuple[float, float, float, float, float]:
        """(X, Y, ψ, σ_position, σ_heading) for ``truth`` (t, X, Y, ψ, ...:
        ``hil.vehicle.car_emulator.VehicleTruth``)."""
        draw, sp, sh = self._gauss, self.sigma_position_m, self.sigma_heading_rad
        return (truth[1] + draw(0.0, sp), truth[2] + draw(0.0, sp), truth[3] + draw(0.0, sh),
                sp, sh)
