"""Issue 22's comparison of the laws on the emulated cars, and ET-ACC-car on
the paper's plant emulator beside Tables 3 and 4 (run on demand):

    hil study car-laws chain [--laws ...] [--cars ...] [--scenarios ...] [--out DIR]
    hil study car-laws plant                                      # hil sim: round, sudden

``chain`` runs the embedded chain (``hil run --car CAR --scenario S
--controller LAW``: deterministic, the simulated clock) for every law × car
× scenario and tabulates, on the car emulator's ground truth (the run
folder's ``metrics.json``): MTE-L_e (72), cross-track mean and max and
along-track mean against the path (hil.simulation.metrics), the command frames
on the link against the periodic link's (two per sample), the port's clamps
(``car_clamps``: frames it changed / command frames), the road-wheel angle's
peak-to-peak over the steady 1 s windows (``hil.vehicle.evaluation``), the
estimator's position RMS, and the lost-path verdict. ``plant`` runs ``hil
sim``'s offline loop (model (5), Table 1) with the paper's figures beside.
The tables of docs/vehicle.md ("The laws compared") were made with it.
"""
from __future__ import annotations

import json
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

LAWS = ("et-acc", "et-acc-smooth", "et-acc-car", "stanley")
CARS = ("TESLA_MODEL_3", "FORD_ESCAPE_MK4")
SCENARIOS = ("round-smooth", "round-r60", "round", "lane-change")
PLANT_LAWS = ("et-acc", "et-acc-smooth", "et-acc-car")
PLANT_SCENARIOS = ("round", "sudden")
SHORT = {"TESLA_MODEL_3": "Tesla", "FORD_ESCAPE_MK4": "Ford"}


def chain_figures(run_dir: Path, car: str, scenario: str) -> dict[str, Any]:
    """The figures of one finished chain run folder."""
    from controller_app.law.reference import get_scenario
    from hil.common.runfolder import load_samples
    from hil.vehicle.evaluation import car_run_indices, link_and_clamps

    metrics = json.loads((run_dir / "metrics.json").read_text())
    samples, truth = load_samples(run_dir), load_samples(run_dir, "truth.csv")
    plan = run_dir / "reference_governor.csv"
    ours = car_run_indices(samples["t_s"], truth, get_scenario(scenario).reference,
                           samples["x_d_m"], samples["y_d_m"],
                           load_samples(run_dir, plan.name) if plan.exists() else None)
    link = link_and_clamps(samples, metrics.get("car_clamps") or {})
    return {
        "mte_le_m": metrics.get("mte_le_m"),
        "cross_track_mean_m": metrics.get("cross_track_mean_m"),
        "cross_track_max_m": metrics.get("cross_track_max_m"),
        "along_track_mean_m": metrics.get("along_track_mean_m"),
        "command_frames": link["command_frames"], "periodic_frames": link["periodic_frames"],
        "command_share": link["command_share"],
        "steering_clamped_share": link.get("steering_clamped_share"),
        "accel_clamped_share": link.get("accel_clamped_share"),
        "steer_p2p_steady_max_rad": ours["steer_p2p_steady_max_rad"],
        "estimator_position_rms_m": metrics.get("estimator_position_rms_m"),
        "diverged_at_s": metrics.get("diverged_at_s"),
        "fault": metrics.get("fault"),
    }


def run_chain_once(car: str, scenario: str, law: str, run_dir: Path) -> dict[str, Any]:
    from hil.runner.chain import run_chain
    from hil.runner.finalize import finalize_run
    from hil.runner.options import RunOptions

    start = time.perf_counter()
    info = run_chain(RunOptions(scenario=scenario, controller=law, run_dir=run_dir, car=car))
    finalize_run(run_dir, info, plots=False)
    out = chain_figures(run_dir, car, scenario)
    out["wall_s"] = time.perf_counter() - start
    return out


def chain_table(laws=LAWS, cars=CARS, scenarios=SCENARIOS, out_dir: Path | None = None,
                progress: Callable[[str], None] | None = None) -> dict[str, dict[str, Any]]:
    """{"LAW|CAR|SCENARIO": figures} of every combination."""
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(out_dir) if out_dir is not None else Path(tmp)
        for car in cars:
            for scenario in scenarios:
                for law in laws:
                    key = f"{law}|{car}|{scenario}"
                    run_dir = root / f"{SHORT.get(car, car).lower()}-{scenario}-{law}"
                    results[key] = run_chain_once(car, scenario, law, run_dir)
                    if progress is not None:
                        progress(f"{key}: {results[key]['wall_s']:.1f} s")
    return results


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None:
        return "—"
    if isinstance(value, str):
        return value
    if isinstance(value, int):
        return f"{value:,}"
    if value == 0.0:
        return "0"
    return f"{value:.{digits}g}"


def chain_markdown(results: dict[str, dict[str, Any]], laws=LAWS, cars=CARS,
                   scenarios=SCENARIOS) -> str:
    head = ("| car, scenario | law | MTE-L_e [m] | cross-track mean / max [m] | along-track "
            "mean [m] | command frames (share of periodic) | port clamps steering / accel | "
            "δ p-p steady 1 s [rad] | estimator RMS [m] | lost the path at |")
    lines = [head, "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for car in cars:
        for scenario in scenarios:
            for law in laws:
                r = results.get(f"{law}|{car}|{scenario}")
                if r is None:
                    continue
                share = r["command_share"]
                clamps = (f"{_fmt(100 * r['steering_clamped_share'], 2)} % / "
                          f"{_fmt(100 * r['accel_clamped_share'], 2)} %"
                          if r["steering_clamped_share"] is not None else "—")
                lost = "—" if r["diverged_at_s"] is None else f"{r['diverged_at_s']:.1f} s"
                lines.append(
                    f"| {SHORT.get(car, car)}, `{scenario}` | {law} | {_fmt(r['mte_le_m'])} | "
                    f"{_fmt(r['cross_track_mean_m'])} / {_fmt(r['cross_track_max_m'])} | "
                    f"{_fmt(r['along_track_mean_m'])} | {r['command_frames']:,} "
                    f"({100 * share:.1f} %) | {clamps} | "
                    f"{_fmt(r['steer_p2p_steady_max_rad'])} | "
                    f"{_fmt(r['estimator_position_rms_m'])} | {lost} |")
    return "\n".join(lines)


def plant_table(laws=PLANT_LAWS, scenarios=PLANT_SCENARIOS) -> dict[str, dict[str, Any]]:
    """``hil sim`` (model (5), Table 1): {"LAW|SCENARIO": metrics}."""
    from controller_app.law import make_controller
    from controller_app.law.reference import get_scenario
    from hil.simulation.simulator import simulate

    out = {}
    for scenario in scenarios:
        for law in laws:
            result = simulate(make_controller(law), get_scenario(scenario), controller_name=law)
            metrics = result.metrics()
            metrics.pop("ct_s", None)
            out[f"{law}|{scenario}"] = metrics
    return out


def plant_markdown(results: dict[str, dict[str, Any]], laws=PLANT_LAWS,
                   scenarios=PLANT_SCENARIOS) -> str:
    from hil.simulation.paper import paper_values

    keys = (("mte_le_m", "MTE-L_e [m]"), ("mte_psi_rad", "MTE-ψ_e [rad]"),
            ("mci_t_n", "MCI-T [N]"), ("mci_delta_rad", "MCI-δ [rad]"),
            ("tst_t", "TST-T"), ("tst_delta", "TST-δ"))
    lines = ["| scenario | law | " + " | ".join(t for _, t in keys) + " |",
             "|---|---|" + "---:|" * len(keys)]
    for scenario in scenarios:
        paper = paper_values(scenario)
        for law in laws:
            r = results[f"{law}|{scenario}"]
            cells = [_fmt(r[k], 4) if not isinstance(r[k], int) else str(r[k]) for k, _ in keys]
            lines.append(f"| `{scenario}` | {law} | " + " | ".join(cells) + " |")
        if paper is not None:
            name, table = paper
            row = table.get("et-acc", {})
            cells = ["—" if row.get(k) is None else _fmt(row[k], 4) for k, _ in keys]
            lines.append(f"| `{scenario}` | paper's ET-ACC ({name}) | " + " | ".join(cells) + " |")
    return "\n".join(lines)


__all__ = ["CARS", "LAWS", "SCENARIOS", "chain_figures", "chain_markdown", "chain_table",
           "plant_markdown", "plant_table", "run_chain_once"]
