"""Does model (5) gain kinetic energy in the safe state? A probe.

From a state reached after 1 s of T = +20 kN at a steering angle δ (the worst
held command), the safe state's outputs (``plant_emulator.safety``: T ≤ 0,
bounded braking, δ held) drive model (5) to standstill; the script counts the
1 ms steps in which E = ½m(u² + v²) + ½I r² grew, and prints the stop time
and the distance.

    .venv/bin/python benchmarks/safe_state_energy.py
"""
from __future__ import annotations

import math

from plant_emulator.loop import standstill
from plant_emulator.model import VehicleParams, rk4_advance
from plant_emulator.safety import SafeStateParams, safe_steering_rad, safe_traction_n

STEP_S = 0.001


def probe(u0_mps: float, delta_rad: float, params: VehicleParams, safe: SafeStateParams
          ) -> dict[str, float]:
    state = rk4_advance((0.0, 0.0, 0.0, u0_mps, 0.0, 0.0), 20000.0, delta_rad, STEP_S, 1000,
                        params)

    def energy(s: tuple[float, ...]) -> float:
        return 0.5 * params.mass_kg * (s[3] ** 2 + s[4] ** 2) \
            + 0.5 * params.yaw_inertia_kgm2 * s[5] ** 2

    traction, steering, steps, gains, travel = 20000.0, delta_rad, 0, 0, 0.0
    max_traction = -math.inf
    entry_speed = state[3]
    while state[3] > safe.standstill_speed_mps and steps < 600_000:
        traction = safe_traction_n(traction, state[3], STEP_S, safe)
        steering = safe_steering_rad(steering, STEP_S, safe)
        max_traction = max(max_traction, traction)
        new = rk4_advance(state, traction, steering, STEP_S, 1, params)
        new = standstill(state) if new[3] < 0.0 else new
        gains += energy(new) > energy(state) + 1e-9
        travel += math.hypot(new[0] - state[0], new[1] - state[1])
        state, steps = new, steps + 1
    return {"u0_mps": u0_mps, "delta_rad": delta_rad, "u_at_entry_mps": entry_speed,
            "steps": steps, "energy_gains": gains, "max_T_n": max_traction,
            "stop_s": steps * STEP_S, "travel_m": travel}


def main() -> None:
    params, safe = VehicleParams(), SafeStateParams()
    print(f"{'u0':>5} {'delta':>6} {'u entry':>8} {'stop [s]':>9} {'travel [m]':>11} "
          f"{'max T [N]':>10} {'steps with E up':>16}")
    for u0, delta in ((1.26, 0.1), (5.0, 0.1), (10.0, 0.05), (10.0, 0.5), (20.0, 0.1),
                      (20.0, 0.02), (30.0, 0.05)):
        row = probe(u0, delta, params, safe)
        print(f"{row['u0_mps']:5.2f} {row['delta_rad']:6.2f} {row['u_at_entry_mps']:8.2f} "
              f"{row['stop_s']:9.2f} {row['travel_m']:11.1f} {row['max_T_n']:10.1f} "
              f"{row['energy_gains']:6d} of {row['steps']}")


if __name__ == "__main__":
    main()
