"""Benchmark of the control core (a script, not a test; timing is noisy).

    .venv/bin/python benchmarks/bench_core.py [--repeats 7] [--json runs/bench_core.json]
        [--controllers et-acc ... stanley]

Every figure is the median and [min, max] of ``--repeats`` (at least 5)
repeats, in CPU seconds of this process (``time.process_time``: what other
processes on a shared machine do not inflate much) and in wall-clock seconds,
with the load average printed beside each block:
  * the whole 50 s round run, ``simulate()`` called and returned, per
    controller: as a sweep runs it (``record_internals=False``; issue 23
    target for ET-ACC: <= 50 ms of CPU) and as ``hil sim`` runs it (internals
    recorded); the car-grade laws (et-acc-car, stanley) on the plant
    emulator with the link's DBC envelope, their reference governor's
    set-up (once per run: the scenario's tables and the governed plan)
    included, and reported alone;
  * the law alone, µs per step: replaying the states and references of a
    recorded round run (the paper's laws: ET-ACC's run, so every one sees
    realistic inputs; a car-grade law: its own run, governed), compiled
    (numba) and the pure-Python reference (what ``HIL_NO_JIT=1`` runs);
  * the loop, µs per step: the same run with a trivial law (plant RK4,
    reference, logging), and each law's whole run per step;
  * one plant RK4 step [µs]: the fast path (rk4_advance, compiled when numba
    is there), its pure-Python twin and the numpy reference (rk4_step);
and checks that the compiled law's round run equals the Python law's, sample
for sample (states, commands, sent flags, internals). Writes the same as JSON.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from controller_app.law import make_controller, make_params, prepare_law
from controller_app.law.et_acc import EtAccController
from controller_app.law.et_acc_car import EtAccCarController
from controller_app.law.et_acc_smooth import EtAccSmoothController
from controller_app.law.reference import get_scenario
from controller_app.law.stanley import StanleyController
from controller_app.law.types import ControlOutput, Measurement, Reference
from hil.simulation.simulator import DEFAULT_PLANT_DT_S, simulate
from plant_emulator.model import (
    VehicleParams,
    jit_available,
    model_coefficients,
    rk4_advance,
    rk4_advance_python,
    rk4_step,
)

CONTROLLERS = ("et-acc", "et-dac", "et-acc-smooth", "rdc", "et-acc-car", "stanley")
RUN_TARGET_CPU_S = 0.050  # issue 23: a 50 s round ET-ACC run


def load() -> float:
    return os.getloadavg()[0]


def stats(values: list[float], scale: float = 1.0) -> dict:
    v = [x * scale for x in values]
    return {"median": statistics.median(v), "min": min(v), "max": max(v)}


def timed(fn, repeats: int) -> tuple[list[float], list[float]]:
    """(CPU s, wall s) of ``repeats`` calls of ``fn``."""
    cpu, wall = [], []
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        fn()
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    return cpu, wall


KERNEL_CLASSES = {"et-acc": EtAccController, "et-dac": EtAccController,
                  "et-acc-smooth": EtAccSmoothController, "et-acc-car": EtAccCarController,
                  "stanley": StanleyController}  # the laws that are kernels (rdc: Python)
CAR_LAWS = ("et-acc-car", "stanley")  # re-time their scenario (the reference governor)


def python_law(name: str):
    """The same law on its pure-Python path (the reference, HIL_NO_JIT's), or
    None where the law has none (rdc; a tree from before its kernel)."""
    if name not in KERNEL_CLASSES:
        return None
    try:
        return KERNEL_CLASSES[name](make_params(name), jit=False)
    except TypeError:  # no jit switch: an older tree, measured with this script
        return None


def has_kernel(name: str) -> bool:
    return getattr(make_controller(name), "compiled", False) and python_law(name) is not None


def whole_run(name: str, repeats: int, record_internals: bool) -> dict:
    scenario = get_scenario("round")
    cpu, wall = timed(lambda: simulate(make_controller(name), scenario,
                                       record_internals=record_internals), repeats)
    return {"cpu_s": stats(cpu), "wall_s": stats(wall)}


def prepared(law):
    """``law`` told the round scenario (a car-grade law re-times it: its governor)."""
    s = get_scenario("round")
    return prepare_law(law, s.reference, s.duration_s, s.initial_state)


def law_step(factory, inputs: list, repeats: int) -> dict:
    """µs per step of ``factory()``'s law replaying ``inputs``; the law is made
    (and its governor set up) before the clock starts."""
    cpu, wall = [], []
    for _ in range(repeats):
        step = prepared(factory()).step
        c0, w0 = time.process_time(), time.perf_counter()
        for t, m, r in inputs:
            step(t, m, r)
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    per = 1e6 / len(inputs)
    return {"cpu_us": stats(cpu, per), "wall_us": stats(wall, per)}


def governor_setup(factory, repeats: int) -> dict:
    """ms of CPU to tell a car-grade law its scenario (the governor's tables and plan)."""
    laws = [factory() for _ in range(repeats)]
    cpu, wall = timed(lambda: prepared(laws.pop()), repeats)
    return {"cpu_ms": stats(cpu, 1e3), "wall_ms": stats(wall, 1e3)}


def recorded_inputs(name: str) -> list:
    """(t, measurement, reference) of the compiled law's own 50 s round run."""
    run = simulate(make_controller(name), get_scenario("round"))
    return [(float(t), Measurement(*s), Reference(*r))
            for t, s, r in zip(run.t_s, run.state, run.reference)]


class _HeldLaw:
    """Constant commands, never transmitting: the loop's cost without a law."""

    def step(self, t_s, measurement, reference):
        return ControlOutput(850.0, 0.067, False, False, {})


def loop_step(repeats: int) -> dict:
    scenario = get_scenario("round")
    steps = round(scenario.duration_s / 0.01)
    cpu, wall = timed(lambda: simulate(_HeldLaw(), scenario), repeats)
    return {"cpu_us": stats(cpu, 1e6 / steps), "wall_us": stats(wall, 1e6 / steps),
            "run_cpu_s": stats(cpu)}


def same_run(name: str) -> bool:
    """The compiled law's 50 s round run equals the Python law's, exactly."""
    scenario = get_scenario("round")
    fast, python = make_controller(name), python_law(name)
    a, b = simulate(fast, scenario), simulate(python, scenario)
    fields = ("state", "traction_n", "steering_rad", "traction_sent", "steering_sent")
    rows = getattr(fast, "reference_rows", lambda: None)
    return (all(np.array_equal(getattr(a, f), getattr(b, f)) for f in fields)
            and list(a.internals) == list(b.internals)
            and all(np.array_equal(a.internals[k], b.internals[k]) for k in a.internals)
            and rows() == getattr(python, "reference_rows", lambda: None)())


def plant_step_us(repeats: int, n: int = 20000) -> dict:
    params = VehicleParams()
    coefficients = model_coefficients(params)
    state = (1.0, 2.0, 0.7, 6.0, 0.1, 0.2)
    arr = np.array(state)
    rk4_advance(state, 800.0, 0.05, 0.001, 1, coefficients)  # compile or load the cache
    fast, python, numpy_ref = [], [], []
    for _ in range(repeats):
        start = time.process_time()
        rk4_advance(state, 800.0, 0.05, 0.001, n, coefficients)
        fast.append((time.process_time() - start) / n * 1e6)
        start = time.process_time()
        rk4_advance_python(state, 800.0, 0.05, 0.001, n // 10, coefficients)
        python.append((time.process_time() - start) / (n // 10) * 1e6)
        start = time.process_time()
        for _ in range(n // 20):
            rk4_step(0.0, arr, 800.0, 0.05, 0.001, params)
        numpy_ref.append((time.process_time() - start) / (n // 20) * 1e6)
    return {"jit": jit_available(), "rk4_advance_cpu_us": stats(fast),
            "rk4_advance_python_cpu_us": stats(python), "rk4_step_numpy_cpu_us": stats(numpy_ref)}


def fmt(s: dict, unit: str, digits: int = 1) -> str:
    return f"{s['median']:.{digits}f} [{s['min']:.{digits}f}, {s['max']:.{digits}f}] {unit}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--repeats", type=int, default=7, help="repeats of every figure (>= 5)")
    parser.add_argument("--json", type=Path, default=Path("runs/bench_core.json"))
    parser.add_argument("--controllers", nargs="+", choices=CONTROLLERS, default=list(CONTROLLERS),
                        help="the laws to measure")
    args = parser.parse_args(argv)
    if args.repeats < 5:
        parser.error("--repeats must be >= 5 (medians and ranges)")

    jit = jit_available()
    first = make_controller("et-acc")
    report: dict = {"python": sys.version.split()[0], "machine": platform.machine(),
                    "cpus": os.cpu_count(), "repeats": args.repeats,
                    "plant_dt_s": DEFAULT_PLANT_DT_S, "plant_jit": jit,
                    "law_compiled": getattr(first, "compiled", False),
                    "loadavg_start": os.getloadavg(), "controllers": {}}
    scenario = get_scenario("round")
    simulate(first, scenario)  # warm: imports, numba caches
    recorded = simulate(make_controller("et-acc"), scenario)
    inputs = [(float(t), Measurement(*s), Reference(*r))
              for t, s, r in zip(recorded.t_s, recorded.state, recorded.reference)]
    print(f"50 s round run, plant step {DEFAULT_PLANT_DT_S} s, medians [min, max] of "
          f"{args.repeats}; plant compiled: {jit}, law compiled: {report['law_compiled']}; "
          f"{os.cpu_count()} CPUs, load {load():.2f}")
    steps = round(scenario.duration_s / 0.01)
    for name in args.controllers:
        kernel = has_kernel(name)
        law_inputs = recorded_inputs(name) if name in CAR_LAWS else inputs
        row = {"load_before": load(), "kernel": kernel,
               "run_sweep": whole_run(name, args.repeats, record_internals=False),
               "run_with_internals": whole_run(name, args.repeats, record_internals=True),
               "law": law_step(lambda n=name: make_controller(n), law_inputs, args.repeats),
               "law_python": (law_step(lambda n=name: python_law(n), law_inputs, args.repeats)
                              if kernel else None),
               "governor_setup": (governor_setup(lambda n=name: make_controller(n), args.repeats)
                                  if name in CAR_LAWS else None),
               "governor_setup_python": (
                   governor_setup(lambda n=name: python_law(n), args.repeats)
                   if name in CAR_LAWS and kernel else None),
               "compiled_equals_python": same_run(name) if kernel else None,
               "load_after": load()}
        row["run_sweep_per_step_cpu_us"] = stats(
            [row["run_sweep"]["cpu_s"]["median"]], 1e6 / steps)["median"]
        report["controllers"][name] = row
        print(f"\n{name} (load {row['load_before']:.2f} -> {row['load_after']:.2f})")
        print(f"  whole run, sweep (no internals): CPU {fmt(row['run_sweep']['cpu_s'], 's', 4)}"
              f", wall {fmt(row['run_sweep']['wall_s'], 's', 4)}"
              f" ({row['run_sweep_per_step_cpu_us']:.1f} µs a step)")
        print(f"  whole run, with internals:       CPU "
              f"{fmt(row['run_with_internals']['cpu_s'], 's', 4)}, wall "
              f"{fmt(row['run_with_internals']['wall_s'], 's', 4)}")
        label = "compiled:  " if kernel else "(Python):  "
        print(f"  law per step, {label}        CPU {fmt(row['law']['cpu_us'], 'µs')}, wall "
              f"{fmt(row['law']['wall_us'], 'µs')}")
        if kernel:
            print(f"  law per step, pure Python:       CPU "
                  f"{fmt(row['law_python']['cpu_us'], 'µs')}, wall "
                  f"{fmt(row['law_python']['wall_us'], 'µs')}")
        if row["governor_setup"] is not None:
            print(f"  governor set-up, once a run:     CPU "
                  f"{fmt(row['governor_setup']['cpu_ms'], 'ms')}"
                  + (f", pure Python {fmt(row['governor_setup_python']['cpu_ms'], 'ms')}"
                     if row["governor_setup_python"] else ""))
        if kernel:
            print("  compiled run == Python run, sample for sample: "
                  f"{row['compiled_equals_python']}")
    before = load()
    report["loop"] = loop_step(args.repeats)
    report["plant"] = plant_step_us(args.repeats)
    print(f"\nloop per step with a trivial law (plant, reference, logging; load {before:.2f}): "
          f"CPU {fmt(report['loop']['cpu_us'], 'µs')}, wall {fmt(report['loop']['wall_us'], 'µs')}")
    p = report["plant"]
    print(f"plant RK4 step, CPU: rk4_advance {fmt(p['rk4_advance_cpu_us'], 'µs', 3)}, pure Python "
          f"{fmt(p['rk4_advance_python_cpu_us'], 'µs', 2)}, numpy rk4_step "
          f"{fmt(p['rk4_step_numpy_cpu_us'], 'µs', 2)}")
    report["loadavg_end"] = os.getloadavg()
    et_acc = report["controllers"].get("et-acc")
    if et_acc is not None:
        cpu = et_acc["run_sweep"]["cpu_s"]["median"]
        met = cpu <= RUN_TARGET_CPU_S and bool(et_acc["compiled_equals_python"])
        report["target"] = {"et_acc_run_cpu_s": cpu, "limit_s": RUN_TARGET_CPU_S, "met": met}
        print(f"\ntarget: a 50 s round ET-ACC run <= {RUN_TARGET_CPU_S * 1e3:.0f} ms of CPU with "
              f"the compiled law equal to the Python law: {'met' if met else 'NOT met'} "
              f"({cpu * 1e3:.1f} ms; load {report['loadavg_start'][0]:.2f} -> "
              f"{report['loadavg_end'][0]:.2f})")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
