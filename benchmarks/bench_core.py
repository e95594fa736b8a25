"""Benchmark of the control core (a script, not a test; timing is noisy).

    .venv/bin/python benchmarks/bench_core.py [--repeats 7] [--json runs/bench_core.json]

Prints medians over ``--repeats`` runs of:
  * ct_s: wall-clock of the 50 s round closed loop per controller (the
    paper's CT; issue 2 target: ET-ACC < 0.15 s), at the default offline plant
    step and at 0.001 s;
  * the loop's own cost (plant, reference, logging) with a trivial law;
  * one controller step [µs] (replaying the states/references of a recorded
    round run, so every controller sees realistic inputs);
  * one plant RK4 step [µs]: the fast path (rk4_advance, numba-compiled when
    numba is installed) and the numpy reference (rk4_step), and one 0.01 s
    control sample at the default step;
and writes the same figures as JSON.
"""
from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from controller_app.law import CONTROLLER_NAMES, make_controller
from controller_app.law.reference import get_scenario
from controller_app.law.types import ControlOutput, Measurement, Reference
from plant_emulator.model import (VehicleParams, jit_available, model_coefficients, rk4_advance,
                                  rk4_advance_python, rk4_step)
from hil.simulation.simulator import CONTROL_PERIOD_S, DEFAULT_PLANT_DT_S, simulate


def median_ct(name: str, plant_dt_s: float, repeats: int) -> tuple[float, dict]:
    scenario = get_scenario("round")
    times, metrics = [], {}
    for _ in range(repeats):
        result = simulate(make_controller(name), scenario, plant_dt_s=plant_dt_s,
                          controller_name=name)
        times.append(result.ct_s)
        metrics = result.metrics()
    return statistics.median(times), metrics


def controller_step_us(name: str, repeats: int) -> float:
    recorded = simulate(make_controller(name), get_scenario("round"), controller_name=name)
    inputs = [(float(t), Measurement(*s), Reference(*r))
              for t, s, r in zip(recorded.t_s, recorded.state, recorded.reference)]
    per_step = []
    for _ in range(repeats):
        controller = make_controller(name)
        step = controller.step
        start = time.perf_counter()
        for t, m, r in inputs:
            step(t, m, r)
        per_step.append((time.perf_counter() - start) / len(inputs) * 1e6)
    return statistics.median(per_step)


class _HeldLaw:
    """Constant commands, never transmitting: the loop's cost without a law."""

    def step(self, t_s, measurement, reference):
        return ControlOutput(850.0, 0.067, False, False, {})


def loop_without_law_s(repeats: int) -> float:
    """ct of the 50 s round loop with a trivial law: plant, reference, logging."""
    scenario = get_scenario("round")
    return statistics.median(simulate(_HeldLaw(), scenario).ct_s for _ in range(repeats))


def plant_step_us(repeats: int, n: int = 20000) -> dict[str, float]:
    params = VehicleParams()
    coefficients = model_coefficients(params)
    state = (1.0, 2.0, 0.7, 6.0, 0.1, 0.2)
    arr = np.array(state)
    rk4_advance(state, 800.0, 0.05, 0.001, 1, coefficients)  # JIT compile/load
    fast, python, numpy_ref, sample = [], [], [], []
    substeps = round(CONTROL_PERIOD_S / DEFAULT_PLANT_DT_S)
    for _ in range(repeats):
        start = time.perf_counter()
        rk4_advance(state, 800.0, 0.05, 0.001, n, coefficients)
        fast.append((time.perf_counter() - start) / n * 1e6)
        start = time.perf_counter()
        rk4_advance_python(state, 800.0, 0.05, 0.001, n // 10, coefficients)
        python.append((time.perf_counter() - start) / (n // 10) * 1e6)
        start = time.perf_counter()
        for _ in range(n // 10):
            rk4_step(0.0, arr, 800.0, 0.05, 0.001, params)
        numpy_ref.append((time.perf_counter() - start) / (n // 10) * 1e6)
        start = time.perf_counter()
        for _ in range(n // 10):
            rk4_advance(state, 800.0, 0.05, DEFAULT_PLANT_DT_S, substeps, coefficients)
        sample.append((time.perf_counter() - start) / (n // 10) * 1e6)
    return {"jit": jit_available(), "rk4_advance_step_us": statistics.median(fast),
            "rk4_advance_python_step_us": statistics.median(python),
            "rk4_step_numpy_us": statistics.median(numpy_ref),
            f"control_sample_{substeps}x{DEFAULT_PLANT_DT_S}s_us": statistics.median(sample)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--json", type=Path, default=Path("runs/bench_core.json"))
    args = parser.parse_args(argv)

    report: dict = {"python": sys.version.split()[0], "machine": platform.machine(),
                    "processor": platform.processor() or platform.machine(),
                    "repeats": args.repeats, "default_plant_dt_s": DEFAULT_PLANT_DT_S,
                    "controllers": {}}
    for name in CONTROLLER_NAMES:
        ct_default, metrics = median_ct(name, DEFAULT_PLANT_DT_S, args.repeats)
        report["controllers"][name] = {
            "ct_s": ct_default, "controller_step_us": controller_step_us(name, args.repeats),
            "mte_le_m": metrics["mte_le_m"], "tst_t": metrics["tst_t"],
            "tst_delta": metrics["tst_delta"]}
    report["plant"] = plant_step_us(args.repeats)
    report["loop_without_law_s"] = loop_without_law_s(args.repeats)

    print(f"50 s round run, medians of {args.repeats} (plant step {DEFAULT_PLANT_DT_S} s "
          "unless noted)")
    print(f"{'controller':10s} {'ct_s':>8s} {'law_step_us':>12s}")
    for name, row in report["controllers"].items():
        print(f"{name:10s} {row['ct_s']:8.3f} {row['controller_step_us']:12.1f}")
    print(f"loop without a law (plant, reference, logging): {report['loop_without_law_s']:.3f} s")
    print("plant [µs]: " + ", ".join(f"{k} = {v:.2f}" for k, v in report["plant"].items()
                                     if k != "jit") + f" (numba JIT: {report['plant']['jit']})")
    target = report["controllers"]["et-acc"]["ct_s"]
    print(f"target ET-ACC ct_s < 0.15 s: {'met' if target < 0.15 else 'NOT met'} ({target:.3f} s)")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
