"""Does the CAN matrix's resolution change the paper's indices? (run on demand)

    .venv/bin/python benchmarks/quantise_effect.py [--scenario round sudden]
        [--controller et-acc et-dac rdc] [--only x_m y_m] [--factors 0.01 0.1 1]
        [--json OUT.json]

Runs the offline closed loop (``hil.simulation.simulator.simulate``) of each
scenario and controller in four variants and prints each index of (72) with
its relative change against the unquantised run:

* ``plain``   no quantisation;
* ``fine``    rounding to a grid 100x finer than the DBC (no clamping): a
              sensitivity baseline -- how much the indices move for a
              perturbation far below the bus's resolution;
* ``round``   rounding to the DBC grid only (no range clamping): the effect of
              the resolution alone;
* ``dbc``     rounding and clamping to the DBC ranges: what the bus delivers
              (``hil sim --quantise``).

If ``round`` moves the indices by no more than ``fine`` does, the resolution
is not what changes them (an event-triggered loop is sensitive to any
perturbation: trigger instants shift by a sample). ``dbc`` differing from
``round`` means the loop left the DBC ranges (commands that the controller
should saturate, or states beyond the frame ranges). Extra rows: ``late_*``
= mean |L_e| and |ψ_e| from 20 s on (after the initial transient, where an
unsaturated loop is chaotic), and the largest |T| and |δ| of the run.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import sys

import numpy as np

from hil.common.quantise import Quantisation

INDICES = ("mte_le_m", "mte_psi_rad", "mci_t_n", "mci_delta_rad", "tst_t", "tst_delta",
           "late_le_m", "late_psi_rad", "max_abs_t_n", "max_abs_delta_rad")
LATE_FROM_S = 20.0  # the late_* indices: mean |L_e|, |ψ_e| from 20 s on (after the transient)
VARIANTS = {"plain": None, "fine": {"step_factor": 0.01, "clamp": False},
            "round": {"step_factor": 1.0, "clamp": False},
            "dbc": {"step_factor": 1.0, "clamp": True}}


def _restricted(q: Quantisation, only: set[str] | None) -> tuple:
    """(measurement, commands) functions of ``q`` that round only the fields in ``only``."""
    if not only:
        return q.measurement, q.commands

    def measurement(m):
        qm = q.measurement(m)
        return m._replace(**{f: getattr(qm, f) for f in m._fields if f in only})

    def commands(traction_n: float, steering_rad: float) -> tuple[float, float]:
        return (q.traction(traction_n) if "traction_n" in only else traction_n,
                q.steering(steering_rad) if "steering_rad" in only else steering_rad)

    return measurement, commands


def _run(scenario_name: str, controller_name: str, variant: dict | None,
         only: set[str] | None = None) -> dict[str, float]:
    from controller_app.law import make_controller
    from controller_app.law.reference import get_scenario
    from hil.simulation.simulator import Quantiser, SimulationDiverged, simulate

    quantiser = None
    if variant is not None:
        quantiser = Quantiser(*_restricted(Quantisation(**variant), only))
    scenario = get_scenario(scenario_name)
    try:
        result = simulate(make_controller(controller_name), scenario, quantise=quantiser,
                          controller_name=controller_name)
    except SimulationDiverged as exc:
        return {"diverged_at_s": exc.result.diverged_at_s}
    except (ValueError, ArithmeticError) as exc:  # a non-finite state inside the model
        return {"diverged_at_s": float("nan"), "error": str(exc)}
    metrics = result.metrics()
    out = {k: float(metrics[k]) for k in INDICES if metrics.get(k) is not None}
    late = result.t_s >= LATE_FROM_S
    out["late_le_m"] = float(np.mean(np.abs(result.distance_error_m[late])))
    out["late_psi_rad"] = float(np.mean(np.abs(result.heading_error_rad[late])))
    out["max_abs_t_n"] = float(np.max(np.abs(result.traction_n)))
    out["max_abs_delta_rad"] = float(np.max(np.abs(result.steering_rad)))
    return out


def _rel(value: float | None, ref: float | None) -> str:
    if value is None or ref is None or not math.isfinite(value) or ref == 0:
        return "    n/a"
    return f"{100.0 * (value - ref) / abs(ref):+7.2f}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", nargs="+", default=["round", "sudden"])
    parser.add_argument("--controller", nargs="+", default=["et-acc", "et-dac", "rdc"])
    parser.add_argument("--only", nargs="+", metavar="FIELD",
                        choices=["x_m", "y_m", "psi_rad", "u_mps", "v_mps", "r_radps",
                                 "traction_n", "steering_rad"],
                        help="round only these quantities (default: all)")
    parser.add_argument("--factors", nargs="+", type=float, metavar="F",
                        help="instead of fine/round/dbc: unclamped grids F times the DBC's "
                             "(e.g. 0.01 0.1 0.25 0.5 1)")
    parser.add_argument("--json", help="also write all figures to this JSON file")
    args = parser.parse_args()
    variants = dict(VARIANTS)
    if args.factors:
        variants = {"plain": None}
        variants.update({f"grid×{f:g}": {"step_factor": f, "clamp": False} for f in args.factors})
    only = set(args.only) if args.only else None
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    everything: dict[str, dict[str, dict[str, dict[str, float]]]] = {}
    for scenario in args.scenario:
        for controller in args.controller:
            runs = {name: _run(scenario, controller, variant, only)
                    for name, variant in variants.items()}
            everything.setdefault(scenario, {})[controller] = runs
            print(f"\n{scenario} / {controller}")
            print(f"  {'index':<17}{'plain':>12}" + "".join(f"{v:>12}{'Δ%':>8}"
                                                          for v in list(variants)[1:]))
            for diverged in (n for n, r in runs.items() if "diverged_at_s" in r):
                print(f"  {diverged}: diverged at {runs[diverged]['diverged_at_s']} s "
                      f"{runs[diverged].get('error', '')}")
            for index in INDICES:
                ref = runs["plain"].get(index)
                row = f"  {index:<17}{ref if ref is not None else float('nan'):>12.5g}"
                for name in list(variants)[1:]:
                    value = runs[name].get(index)
                    row += f"{value if value is not None else float('nan'):>12.5g}"
                    row += f"{_rel(value, ref):>8}"
                print(row)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(everything, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
