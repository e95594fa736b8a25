"""Issue 12's targets for ET-ACC-smooth, with ET-ACC side by side (run on demand).

    hil study smooth-targets targets     [--runs 7]   # offline, both scenarios
    hil study smooth-targets bus         [--runs 7]   # hil run, embedded virtual bus
    hil study smooth-targets robustness  [--runs 7]   # plant ±20 %, law unchanged
    hil study smooth-targets rate-limit  [--rate 0.35]  # plant steering rate limit
    hil study smooth-targets ablation    [--runs 7]   # what each part of the design does
    hil study smooth-targets all --markdown tables.md --json tables.json

Every figure is the median and [min, max] over ``--runs`` runs with
ψ(0) = 45° + k·10⁻⁹ rad, k = −3…3 for 7 runs (the trigger counts of ET-ACC are
chaotic; k = 0 is exactly what ``hil sim`` / ``hil run`` print). A target is
met when the median meets it; the range is printed next to it. The tables in
docs/controller.md ("ET-ACC-smooth") were made with this module.

Extra columns (diagnostics, not targets): ``chatter_no_jump`` is
delta_chatter_rad of (73) with the 10 s after the jump left out
([20, 50) and [60, 100) s), ``mte_psi_jump`` is the part of MTE-ψ_e that
[50, 51) s alone contributes (the first second after the 10 m jump).
"""
from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from controller_app.law import make_controller
from controller_app.law.reference import SCENARIOS, SUDDEN_STEP_TIME_S, Scenario, get_scenario
from hil.simulation.metrics import peak_to_peak_max
from hil.simulation.simulator import simulate
from plant_emulator.actuator import ActuatorParams
from plant_emulator.model import VehicleParams

PSI_PERTURBATION_RAD = 1e-9  # ψ(0) step between the runs [rad]
DEFAULT_RUNS = 7
# a real actuator's road-wheel rate (opendbc Tesla ≈ 5°/20 ms at 12:1)
DEFAULT_RATE_LIMIT_RADPS = 0.35
LAWS = ("et-acc", "et-acc-smooth")
SCENARIO_NAMES = ("round", "sudden")
INDEX_KEYS = ("mte_le_m", "mte_psi_rad", "mci_t_n", "mci_delta_rad", "tst_t", "tst_delta",
              "delta_chatter_rad", "delta_max_step_rad")
EXTRA_KEYS = ("chatter_no_jump", "mte_psi_jump")

# (key, label, test of the median) — issue 12, item 4
Target = tuple[str, str, Callable[[float], bool]]
ROUND_TARGETS: tuple[Target, ...] = (
    ("mte_le_m", "MTE-L_e ≤ 0.103 m", lambda v: v <= 0.103),
    ("mte_psi_rad", "MTE-ψ_e ≤ 0.042 rad", lambda v: v <= 0.042),
    ("mci_t_n", "MCI-T within 15 % of 859.5 N", lambda v: abs(v / 859.486 - 1.0) <= 0.15),
    ("mci_delta_rad", "MCI-δ within 15 % of 0.067 rad", lambda v: abs(v / 0.067 - 1.0) <= 0.15),
    ("tst_t", "TST-T ≤ 163", lambda v: v <= 163),
    ("tst_delta", "TST-δ ≤ 357", lambda v: v <= 357),
    ("delta_chatter_rad", "δ 1 s peak-to-peak ≤ 0.01 rad", lambda v: v <= 0.01),
    ("delta_max_step_rad", "δ step ≤ 0.01 rad", lambda v: v <= 0.01),
)
SUDDEN_TARGETS: tuple[Target, ...] = (
    ("mte_le_m", "MTE-L_e ≤ 0.424 m", lambda v: v <= 0.424),
    ("mte_psi_rad", "MTE-ψ_e ≤ 0.0168 rad", lambda v: v <= 0.0168),
    ("mci_delta_rad", "MCI-δ ≤ 0.03 rad", lambda v: v <= 0.03),
    ("tst_delta", "TST-δ < 20 % of the samples (2000)", lambda v: v < 2000),
    ("delta_chatter_rad", "δ 1 s peak-to-peak ≤ 0.01 rad", lambda v: v <= 0.01),
    ("delta_max_step_rad", "δ step ≤ 0.01 rad", lambda v: v <= 0.01),
)
TARGETS = {"round": ROUND_TARGETS, "sudden": SUDDEN_TARGETS}

# robustness: one plant parameter at a time, ±20 %, the law unchanged
ROBUST_FIELDS = ("mass_kg", "yaw_inertia_kgm2", "cornering_front_npr", "cornering_rear_npr")
ROBUST_FACTORS = (0.8, 1.2)

# ablation rows of ET-ACC-smooth: (label, overrides of its defaults)
ABLATION: tuple[tuple[str, dict[str, Any]], ...] = (
    ("defaults", {}),
    ("no yaw-demand estimate (γ_θ = 0)", {"yaw_demand_rate": 0.0}),
    ("γ_θ = 5 / s", {"yaw_demand_rate": 5.0}),
    ("γ_θ = 20 / s", {"yaw_demand_rate": 20.0}),
    ("LOS from the CG (p = 0)", {"pursuit_origin_back_m": 0.0}),
    ("p = 0.5 m", {"pursuit_origin_back_m": 0.5}),
    ("p = b = 1.63 m (rear axle)", {"pursuit_origin_back_m": 1.63}),
    ("paper's thresholds (a_r, b_r) = (0.1, 0.1)", {"a_r": 0.1, "b_r": 0.1}),
    ("b_s = 0.002 rad", {"b_r": 0.002}),
    ("b_s = 0.005 rad", {"b_r": 0.005}),
    ("a_s = 0.05", {"a_r": 0.05}),
    ("no σ floor (σ_min = 0)", {"law_sigma_floor": 0.0}),
    ("σ_min = 0.25", {"law_sigma_floor": 0.25}),
    ("no bounded speed demand (L_s = 0)", {"distance_sat_m": 0.0}),
    ("L_s = 1 m", {"distance_sat_m": 1.0}),
    ("step limit from t = 0", {"step_limit_from_s": 0.0}),
    ("Δ = 0.01 rad", {"steer_step_max_rad": 0.01}),
    ("no step limit", {"steer_step_max_rad": 1e9}),
    ("periodic (every sample)", {"trigger_mode": "periodic"}),
)


def perturbed(scenario: str | Scenario, k: int) -> Scenario:
    """The scenario with ψ(0) moved by k·PSI_PERTURBATION_RAD."""
    base = get_scenario(scenario) if isinstance(scenario, str) else scenario
    state = list(base.initial_state)
    state[2] += k * PSI_PERTURBATION_RAD
    return dataclasses.replace(base, name=f"{base.name}{k:+d}e-9" if k else base.name,
                               initial_state=tuple(state))


def run_ks(runs: int) -> list[int]:
    """k = −(runs//2) … so that 7 runs are k = −3…3 (k = 0 included)."""
    return list(range(-(runs // 2), runs - runs // 2))


def extra_indices(t_s: np.ndarray, heading_error_rad: np.ndarray, steering_rad: np.ndarray,
                  scenario_name: str) -> dict[str, float | None]:
    """``chatter_no_jump`` and ``mte_psi_jump`` (module docstring); None on the round."""
    if not scenario_name.startswith("sudden"):
        return {"chatter_no_jump": None, "mte_psi_jump": None}
    jump = SUDDEN_STEP_TIME_S
    before, after = t_s < jump, t_s >= jump + 10.0
    parts = [peak_to_peak_max(t_s[before], steering_rad[before]) if before.sum() > 1 else None,
             peak_to_peak_max(t_s[after], steering_rad[after], from_s=jump + 10.0)
             if after.sum() > 1 else None]
    dt = float(np.median(np.diff(t_s)))
    first = (t_s >= jump) & (t_s < jump + 1.0)
    span = t_s[-1] + dt - 5.0
    return {"chatter_no_jump": max((p for p in parts if p is not None), default=None),
            "mte_psi_jump": float(np.sum(np.abs(heading_error_rad[first])) * dt / span)}


def offline_run(controller: str, scenario: str, k: int, overrides: dict[str, Any] | None = None,
                vehicle: VehicleParams | None = None,
                actuator: ActuatorParams | None = None) -> dict[str, Any]:
    """The indices (72) + smoothness + extras of one offline run."""
    result = simulate(make_controller(controller, **(overrides or {})), perturbed(scenario, k),
                      params=vehicle, actuator=actuator, controller_name=controller)
    metrics = result.metrics()
    metrics.update(extra_indices(result.t_s, result.heading_error_rad, result.steering_rad,
                                 scenario))
    return metrics


@contextlib.contextmanager
def _registered(scenario: Scenario) -> Iterator[str]:
    """Register a perturbed scenario by name for the time of one ``hil run``
    (the embedded run looks scenarios up by name, in this process)."""
    SCENARIOS[scenario.name] = scenario
    try:
        yield scenario.name
    finally:
        if scenario.name not in ("round", "sudden", "sudden-smooth"):
            del SCENARIOS[scenario.name]


def bus_run(controller: str, scenario: str, k: int) -> dict[str, Any]:
    """``hil run --scenario … --controller …`` on the embedded virtual bus (the
    DBC's ranges and resolution on every frame), its metrics.json + extras."""
    from hil.common.runfolder import load_samples
    from hil.runner.embedded import run_embedded
    from hil.runner.finalize import finalize_run
    from hil.runner.options import RunOptions

    with tempfile.TemporaryDirectory(prefix="smooth-bus-") as tmp, \
            _registered(perturbed(scenario, k)) as name:
        out = Path(tmp) / "run"
        info = run_embedded(RunOptions(scenario=name, controller=controller, run_dir=out))
        metrics = finalize_run(out, info, plots=False)
        samples = load_samples(out)
        metrics["status"] = 0 if metrics.get("fault") is None else 1
        metrics.update(extra_indices(samples["t_s"], samples["heading_error_rad"],
                                     samples["steering_rad"], scenario))
        summary = json.loads((out / "controller_summary.json").read_text())
        metrics["frames_sent"] = summary.get("frames_sent")
    return metrics


def summarize(runs: list[dict[str, Any]]) -> dict[str, tuple[float, float, float] | None]:
    """key -> (median, min, max) over the runs (None if a run lacks the value)."""
    out: dict[str, tuple[float, float, float] | None] = {}
    for key in INDEX_KEYS + EXTRA_KEYS:
        values = [r.get(key) for r in runs]
        if not values or any(v is None for v in values):
            out[key] = None
            continue
        arr = np.asarray(values, dtype=float)
        out[key] = (float(np.median(arr)), float(arr.min()), float(arr.max()))
    return out


def judge(scenario: str, summary: dict[str, Any]) -> list[tuple[str, tuple | None, bool | None]]:
    """(label, (median, min, max), met?) for every target of the scenario."""
    rows = []
    for key, label, test in TARGETS[scenario]:
        stats = summary.get(key)
        rows.append((label, stats, None if stats is None else bool(test(stats[0]))))
    return rows


def fmt(stats: tuple[float, float, float] | None, digits: int = 4) -> str:
    if stats is None:
        return "—"
    med, lo, hi = stats
    if all(float(v).is_integer() for v in stats) and abs(med) >= 10:
        return f"{med:.0f} [{lo:.0f}, {hi:.0f}]"
    return f"{med:.{digits}g} [{lo:.{digits}g}, {hi:.{digits}g}]"


def _progress(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def series(label: str, fn: Callable[[int], dict[str, Any]], runs: int) -> dict[str, Any]:
    results = []
    for k in run_ks(runs):
        results.append(fn(k))
    _progress(f"  {label}: done ({runs} runs)")
    return {"runs": results, "summary": summarize(results)}


# ------------------------------------------------------------------ tables
def targets_table(runs: int, bus: bool = False) -> tuple[str, dict[str, Any]]:
    """Targets of ET-ACC-smooth (and ET-ACC's values next to them)."""
    data: dict[str, Any] = {}
    lines = []
    where = "bus (hil run, embedded virtual bus)" if bus else "offline (hil sim)"
    for scenario in SCENARIO_NAMES:
        for law in LAWS:
            fn = (lambda k, law=law, s=scenario: bus_run(law, s, k)) if bus else \
                 (lambda k, law=law, s=scenario: offline_run(law, s, k))
            data[f"{scenario}/{law}"] = series(f"{where} {scenario} {law}", fn, runs)
        lines += [f"\n{scenario}, {where}, median [min, max] of {runs} runs\n",
                  "| target | ET-ACC-smooth | met | ET-ACC |", "| --- | ---: | :---: | ---: |"]
        smooth = judge(scenario, data[f"{scenario}/et-acc-smooth"]["summary"])
        paper = judge(scenario, data[f"{scenario}/et-acc"]["summary"])
        for (label, stats, met), (_, stats_p, _) in zip(smooth, paper):
            lines.append(f"| {label} | {fmt(stats)} | {'✔' if met else '✘'} | {fmt(stats_p)} |")
        extra = data[f"{scenario}/et-acc-smooth"]["summary"]
        if scenario == "sudden":
            lines.append("| (diagnostic) δ 1 s p-p without [50, 60) s | "
                         f"{fmt(extra['chatter_no_jump'])} "
                         f"| | {fmt(data[f'{scenario}/et-acc']['summary']['chatter_no_jump'])} |")
            lines.append("| (diagnostic) MTE-ψ_e part of [50, 51) s | "
                         f"{fmt(extra['mte_psi_jump'])} "
                         f"| | {fmt(data[f'{scenario}/et-acc']['summary']['mte_psi_jump'])} |")
    return "\n".join(lines), data


def robustness_table(runs: int) -> tuple[str, dict[str, Any]]:
    data: dict[str, Any] = {}
    rows = [("nominal", VehicleParams())]
    for name in ROBUST_FIELDS:
        for factor in ROBUST_FACTORS:
            value = getattr(VehicleParams(), name) * factor
            rows.append((f"{name} ×{factor:g}",
                         dataclasses.replace(VehicleParams(), **{name: value})))
    lines = []
    for scenario in SCENARIO_NAMES:
        keys = [t[0] for t in TARGETS[scenario]]
        labels = [t[1] for t in TARGETS[scenario]]
        diagnostic = scenario == "sudden"
        lines += [f"\n{scenario}, ET-ACC-smooth (law unchanged), plant perturbed, "
                  f"median [min, max] "
                  f"of {runs} runs; ✘ marks a missed target\n",
                  "| plant | " + " | ".join(labels)
                  + (" | (diagnostic) δ 1 s p-p without [50, 60) s" if diagnostic else "") + " |",
                  "| --- |" + " ---: |" * (len(labels) + diagnostic)]
        for label, vehicle in rows:
            res = series(f"robustness {scenario} {label}",
                         functools.partial(offline_run, "et-acc-smooth", scenario,
                                           vehicle=vehicle), runs)
            data[f"{scenario}/{label}"] = res
            cells = []
            for key, (_, _, test) in zip(keys, TARGETS[scenario]):
                stats = res["summary"][key]
                cells.append(fmt(stats, 3) + ("" if stats and test(stats[0]) else " ✘"))
            if diagnostic:
                cells.append(fmt(res["summary"]["chatter_no_jump"], 3))
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines), data


def rate_limit_table(runs: int, rate_radps: float) -> tuple[str, dict[str, Any]]:
    actuator = ActuatorParams(steering_rate_limit_radps=rate_radps)
    data: dict[str, Any] = {}
    lines = []
    for scenario in SCENARIO_NAMES:
        lines += [f"\n{scenario}, steering rate limit {rate_radps:g} rad/s at the plant (δ = the "
                  f"applied road-wheel angle), median [min, max] of {runs} runs\n",
                  "| index | ET-ACC | ET-ACC-smooth | ET-ACC, no limit | ET-ACC-smooth, no limit |",
                  "| --- | ---: | ---: | ---: | ---: |"]
        for law in LAWS:
            for limited in (True, False):
                data[f"{scenario}/{law}/{'limited' if limited else 'free'}"] = series(
                    f"rate limit {scenario} {law} {'limited' if limited else 'free'}",
                    functools.partial(offline_run, law, scenario,
                                      actuator=actuator if limited else None), runs)
        for key in INDEX_KEYS:
            cells = [fmt(data[f"{scenario}/{law}/{mode}"]["summary"][key], 3)
                     for mode in ("limited", "free") for law in LAWS]
            lines.append(f"| {key} | {cells[0]} | {cells[1]} | {cells[2]} | {cells[3]} |")
    return "\n".join(lines), data


def ablation_table(runs: int) -> tuple[str, dict[str, Any]]:
    data: dict[str, Any] = {}
    lines = [f"\nET-ACC-smooth, one change from its defaults, median [min, max] of {runs} runs; "
             "✘ marks a missed target\n",
             "| change | round MTE-ψ_e | TST-T | TST-δ | δ 1 s p-p | δ step | sudden MTE-ψ_e | "
             "MCI-δ | TST-δ | δ 1 s p-p w/o jump |",
             "| --- |" + " ---: |" * 9]
    checks = {t[0]: t[2] for t in ROUND_TARGETS}
    sudden_checks = {t[0]: t[2] for t in SUDDEN_TARGETS}
    for label, overrides in ABLATION:
        row = {}
        for scenario in SCENARIO_NAMES:
            row[scenario] = series(f"ablation {label} {scenario}",
                                   functools.partial(offline_run, "et-acc-smooth", scenario,
                                                     overrides=overrides), runs)
        data[label] = row
        r, s = row["round"]["summary"], row["sudden"]["summary"]

        def cell(stats, test=None):
            return fmt(stats, 3) + ("" if test is None or (stats and test(stats[0])) else " ✘")

        lines.append(" | ".join([
            f"| {label}", cell(r["mte_psi_rad"], checks["mte_psi_rad"]),
            cell(r["tst_t"], checks["tst_t"]), cell(r["tst_delta"], checks["tst_delta"]),
            cell(r["delta_chatter_rad"], checks["delta_chatter_rad"]),
            cell(r["delta_max_step_rad"], checks["delta_max_step_rad"]),
            cell(s["mte_psi_rad"], sudden_checks["mte_psi_rad"]),
            cell(s["mci_delta_rad"], sudden_checks["mci_delta_rad"]),
            cell(s["tst_delta"], sudden_checks["tst_delta"]),
            cell(s["chatter_no_jump"], lambda v: v <= 0.01)]) + " |")
    return "\n".join(lines), data


def jsonable(value: Any) -> Any:
    """``value`` with numpy scalars as Python numbers and keys as strings."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value


TABLES = ("targets", "bus", "robustness", "rate-limit", "ablation")


def tables(which: str, runs: int = DEFAULT_RUNS, rate_radps: float = DEFAULT_RATE_LIMIT_RADPS,
           on_table: Callable[[str], None] | None = None) -> tuple[list[str], dict[str, Any]]:
    """The table ``which`` (one of :data:`TABLES`, or ``"all"``) as Markdown
    text and its runs' indices; ``on_table`` sees each table when it is done."""
    if runs < 1:
        raise ValueError("runs must be >= 1")
    if not rate_radps > 0:
        raise ValueError("the rate limit must be > 0 rad/s")
    chosen = TABLES if which == "all" else (which,)
    text, data = [], {}
    for name in chosen:
        if name == "targets":
            table, data[name] = targets_table(runs)
        elif name == "bus":
            table, data[name] = targets_table(runs, bus=True)
        elif name == "robustness":
            table, data[name] = robustness_table(runs)
        elif name == "rate-limit":
            table, data[name] = rate_limit_table(runs, rate_radps)
        elif name == "ablation":
            table, data[name] = ablation_table(runs)
        else:
            raise ValueError(f"unknown table {name!r}; choose one of {(*TABLES, 'all')}")
        if on_table is not None:
            on_table(table)
        text.append(table)
    return text, data
