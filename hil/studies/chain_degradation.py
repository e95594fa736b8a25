"""How the indices of the whole chain degrade with lost and late command
frames (docs/degradation/chain.md): the link-only study of
docs/degradation/summary.md repeated with the vehicle gateway and the car
emulator in the plant's place (``hil run --car``, embedded, simulated clock).

Per point: the fault injector on the controller's command frames
(``tx:drop=P@0x0C8,tx:drop=P@0x0C9`` or ``tx:delay=D@...``), the law
event-triggered and the same law transmitting every sample (periodic),
``runs`` runs with fault seed 1 + (k + 2) (the link-only study's seeds; the
chain's start is the car's, so the initial heading is the scenario's). Each
point: median [min, max] of MTE-L_e, MTE-ψ_e, the command bits on the link
(exact, from the run's bus log) and how many runs ended in a fault.
"""
from __future__ import annotations

import statistics
import tempfile
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path
from typing import Any

DROP_RATES = (0.0, 0.01, 0.05, 0.10, 0.20)
DELAYS_MS = (0, 1, 2, 5, 10)
COMMAND_MESSAGES = ("TractionCommand", "SteeringCommand")  # T, δ


@lru_cache(maxsize=1)
def command_ids() -> tuple[str, ...]:
    """The IDs of T and δ as a fault rule names them (``0x0C8``), from the DBC."""
    from hil.common.codec import Codec

    codec = Codec()
    return tuple(f"0x{codec.frame_id(name):03X}" for name in COMMAND_MESSAGES)


def fault_spec(kind: str, value: float) -> str | None:
    if value == 0:
        return None
    if kind == "drop":
        return ",".join(f"tx:drop={value:g}@{i}" for i in command_ids())
    return ",".join(f"tx:delay={value:g}ms@{i}" for i in command_ids())


def one_run(car: str, scenario: str, controller: str, trigger_mode: str, spec: str | None,
            seed: int, duration_s: float | None) -> dict[str, Any]:
    """One embedded chain run; its indices, command bits and fault."""
    import json

    from hil.busload.offline import analyse, load_frames
    from hil.common.secoc import SecOcKey
    from hil.runner.chain import run_chain
    from hil.runner.finalize import finalize_run
    from hil.runner.options import RunOptions

    with tempfile.TemporaryDirectory() as folder:
        out = Path(folder)
        info = run_chain(RunOptions(scenario=scenario, controller=controller, run_dir=out,
                                    trigger_mode=trigger_mode, duration_s=duration_s, car=car,
                                    controller_fault=spec, fault_seed=seed,
                                    secoc_key=SecOcKey.generate()))
        metrics = finalize_run(out, info, plots=False)
        analysis = analyse(load_frames(out / "bus.log"), 500_000)
        bits = sum(analysis.by_class[c]["bits"] for c in ("traction", "steering"))
        gateway = json.loads((out / "gateway_summary.json").read_text())
    return {"mte_le_m": metrics.get("mte_le_m"), "mte_psi_rad": metrics.get("mte_psi_rad"),
            "command_bits": bits, "fault": info.get("controller_fault"),
            "lost_e2e": sum(gateway["validity"][n]["lost_frames"]
                            for n in ("TractionCommand", "SteeringCommand"))}


def _cell(values: list[float | None], digits: int = 3) -> str:
    numbers = [v for v in values if isinstance(v, (int, float))]
    if not numbers:
        return "n/a"
    median = statistics.median(numbers)
    if len(numbers) == 1 or digits == 0:
        return f"{median:,.{digits}g}" if digits else f"{round(median):,}"
    return f"{median:.{digits}g} [{min(numbers):.{digits}g}, {max(numbers):.{digits}g}]"


def study(car: str = "TESLA_MODEL_3", scenario: str = "round-smooth",
          controller: str = "et-acc", runs: int = 3, duration_s: float | None = None,
          progress: Callable[[str], None] | None = None) -> tuple[str, dict[str, Any]]:
    """The Markdown table and every run's figures."""
    rows: dict[str, Any] = {}
    points = [("ideal", "drop", 0.0)] + [(f"drop {100 * p:g} %", "drop", p)
                                         for p in DROP_RATES[1:]] + \
        [(f"delay {d:g} ms", "delay", d) for d in DELAYS_MS[1:]]
    for label, kind, value in points:
        spec = fault_spec(kind, value)
        for mode in ("event", "periodic"):
            results = []
            for k in range(runs if spec else 1):
                if progress is not None:
                    progress(f"{label}, {mode}, run {k + 1}")
                results.append(one_run(car, scenario, controller, mode, spec, 1 + (k + 2),
                                       duration_s))
            rows[f"{label}|{mode}"] = results
    lines = [f"| link ({car}, {scenario}, {controller}) | event MTE-L_e [m] | "
             "event MTE-ψ_e [rad] | event command bits | event faults | periodic MTE-L_e [m] | "
             "periodic MTE-ψ_e [rad] | periodic command bits | periodic faults |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for label, _, _ in points:
        cells = []
        for mode in ("event", "periodic"):
            results = rows[f"{label}|{mode}"]
            cells += [_cell([r["mte_le_m"] for r in results]),
                      _cell([r["mte_psi_rad"] for r in results]),
                      _cell([r["command_bits"] for r in results], digits=0),
                      f"{sum(r['fault'] is not None for r in results)} of {len(results)}"]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines), rows


def plot(rows: dict[str, Any], path: Path) -> Path:
    """MTE-L_e, MTE-ψ_e and the command bits against the drop rate and the
    delay, event and periodic (median, with the [min, max] band)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axes_of = (("mte_le_m", "MTE-L_e [m]"), ("mte_psi_rad", "MTE-ψ_e [rad]"),
               ("command_bits", "command bits"))
    sweeps = (("drop", [("ideal", 0.0)] + [(f"drop {100 * p:g} %", 100 * p)
                                           for p in DROP_RATES[1:]], "drop rate [%]"),
              ("delay", [("ideal", 0.0)] + [(f"delay {d:g} ms", d) for d in DELAYS_MS[1:]],
               "delay [ms]"))
    fig, axes = plt.subplots(len(axes_of), len(sweeps), figsize=(10, 9), sharex="col")
    for column, (_, points, xlabel) in enumerate(sweeps):
        for row, (key, ylabel) in enumerate(axes_of):
            ax = axes[row][column]
            for mode, color in (("event", "C0"), ("periodic", "C1")):
                xs, med, lo, hi = [], [], [], []
                for label, x in points:
                    values = [r[key] for r in rows.get(f"{label}|{mode}", [])
                              if isinstance(r.get(key), (int, float))]
                    if values:
                        xs.append(x)
                        med.append(statistics.median(values))
                        lo.append(min(values))
                        hi.append(max(values))
                ax.plot(xs, med, "o-", color=color, label=mode)
                ax.fill_between(xs, lo, hi, color=color, alpha=0.2)
            ax.set_ylabel(ylabel)
            if key == "command_bits":
                ax.set_yscale("log")
            if row == len(axes_of) - 1:
                ax.set_xlabel(xlabel)
            ax.grid(True, alpha=0.3)
    axes[0][0].legend()
    fig.suptitle("the chain (controller → gateway → Tesla emulator) with lost and late "
                 "command frames")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
