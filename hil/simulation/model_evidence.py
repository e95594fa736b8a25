"""Which reading of model (5) reproduces Table 3? (docs/model.md)

    hil study model-evidence [--controllers rdc,et-acc]

For each reading (sign of the C_f δ (v + a r)/u term of u̇, tyre speed floor,
sign of a²C_f in the yaw damping) prints the steady T, δ on the round circle
and the closed-loop MCI-T, MCI-δ and MTE-L_e of the round run per controller.
Table 3: MCI-T 859.486 N, MCI-δ 0.067 rad (ET-ACC).
"""
from __future__ import annotations

import math

from controller_app.law import make_controller
from controller_app.law.reference import get_scenario
from hil.simulation.simulator import SimulationDiverged, simulate
from hil.simulation.steady_state import steady_circle
from plant_emulator.model import VehicleParams

READINGS = {
    "default: sign -1, floor 5, yaw +": {},
    "sign +1 (printed), floor 5, yaw +": {"steer_term_sign": 1.0},
    "sign -1, floor 5, yaw - (printed)": {"yaw_damping_front_sign": -1.0},
    "sign -1, floor 0.5, yaw +": {"tyre_speed_floor_mps": 0.5},
    "printed: sign +1, floor 0.5, yaw -": {"steer_term_sign": 1.0, "tyre_speed_floor_mps": 0.5,
                                           "yaw_damping_front_sign": -1.0},
}


def evidence_table(names: list[str]) -> str:
    """For each reading of model (5): the steady circle and each law's MCI-T,
    MCI-δ and MTE-L_e on the round (docs/model.md's evidence)."""
    speed = 2.0 * math.pi * 10.0 / 50.0
    scenario = get_scenario("round")
    lines = [f"{'reading':38s} {'steady T':>9s} {'steady δ':>9s}  " +
             "  ".join(f"{n + ' MCI-T/MCI-δ/MTE-Le':>32s}" for n in names)]
    for label, overrides in READINGS.items():
        params = VehicleParams(**overrides)
        s = steady_circle(10.0, speed, params)
        cells = []
        for name in names:
            try:
                m = simulate(make_controller(name), scenario, params=params).metrics()
                cells.append(f"{m['mci_t_n']:10.1f} {m['mci_delta_rad']:8.4f} {m['mte_le_m']:8.3f}")
            except (SimulationDiverged, ArithmeticError) as exc:
                cells.append(f"{'diverged: ' + str(exc)[:20]:>28s}")
        lines.append(f"{label:38s} {s.traction_n:9.1f} {s.steering_rad:9.4f}  " +
                     "  ".join(f"{c:>32s}" for c in cells))
    return "\n".join(lines)
