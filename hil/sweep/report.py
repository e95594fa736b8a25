"""The Markdown summary of a sweep (``summary.md`` next to the tables)."""
from __future__ import annotations

import math
import subprocess
from pathlib import Path
from typing import Any

from hil.sweep.plots import pareto_front

COLUMNS = (("mte_le_m", "MTE-L_e [m]"), ("mte_psi_rad", "MTE-ψ_e [rad]"),
           ("cross_track_mean_m", "cross-track [m]"),
           ("mci_t_n", "MCI-T [N]"), ("mci_delta_rad", "MCI-δ [rad]"), ("tst_t", "TST-T"),
           ("tst_delta", "TST-δ"), ("command_bits", "command bits"))
COUNTS = ("tst_t", "tst_delta", "command_frames", "command_bits")
TITLES = {**dict(COLUMNS), "command_frames": "command frames", "ct_s": "CT [s]",
          "cross_track_max_m": "cross-track max [m]", "along_track_mean_m": "along-track [m]",
          "heading_path_mean_rad": "heading to the tangent [rad]",
          "traction_frames_dropped": "T frames lost", "steering_frames_dropped": "δ frames lost",
          "traction_lost_e2e": "T lost (E2E)", "steering_lost_e2e": "δ lost (E2E)",
          "e2e_wrong_sequence": "E2E wrong sequence", "e2e_repeated": "E2E repeated",
          "plant_rejected": "rejected", "commands_applied": "applied",
          "safe_state_entries": "safe-state entries"}
#: the car runs' table of the summary (issue 22's figures, hil.sweep.car)
CAR_COLUMNS = (("mte_le_m", "MTE-L_e [m]"), ("cross_track_mean_m", "cross-track mean [m]"),
               ("cross_track_max_m", "cross-track max [m]"),
               ("along_track_mean_m", "along-track mean [m]"),
               ("steer_p2p_steady_max_rad", "δ p-p, steady 1 s [rad]"),
               ("command_share", "command frames / periodic"),
               ("steering_clamped_share", "steering clamped"),
               ("accel_clamped_share", "accel clamped"),
               ("estimator_position_rms_m", "estimator position RMS [m]"))
#: the bus runs' supervision table of the summary
SUPERVISION = tuple((key, TITLES[key]) for key in (
    "traction_frames_dropped", "traction_lost_e2e", "steering_frames_dropped",
    "steering_lost_e2e", "e2e_wrong_sequence", "e2e_repeated", "plant_rejected",
    "safe_state_entries"))


def fmt(value: Any) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    if isinstance(value, int) or (isinstance(value, float) and value.is_integer()
                                  and abs(value) >= 100):
        return f"{int(value)}"
    if abs(value) >= 100:
        return f"{value:.0f}"
    if value == 0:
        return "0"
    return f"{value:#.3g}"  # 3 significant digits, trailing zeros kept (0.110)


def cell(point: dict[str, Any], key: str, with_range: bool) -> str:
    median = point.get(f"{key}_median")
    if median is None:
        return "—"
    if with_range and point.get(f"{key}_min") != point.get(f"{key}_max"):
        return f"{fmt(median)} [{fmt(point[f'{key}_min'])}, {fmt(point[f'{key}_max'])}]"
    return fmt(median)


def points_markdown(points: list[dict[str, Any]], columns=COLUMNS, ranges=None,
                    lead: tuple[str, ...] = ("label",)) -> str:
    """A Markdown table, one row per point: ``lead`` columns, then
    ``median [min, max]`` of each index (ranges only for ``ranges``, all if None)."""
    head = [*(c.replace("_", " ") if c != "label" else "point" for c in lead),
            *(title for _, title in columns)]
    lines = ["| " + " | ".join(head) + " |",
             "| " + " | ".join(["---"] * len(lead) + ["---:"] * len(columns)) + " |"]
    for p in points:
        cells = [str(p.get(c, "")) for c in lead]
        for key, _ in columns:
            cells.append(cell(p, key, ranges is None or key in ranges))
        if p.get("n_failed"):
            cells[0] += f" ({p['n_failed']} of {p['n_runs']} failed)"
        if p.get("n_diverged"):
            cells[0] += f" ({p['n_diverged']} of {p['n_runs']} lost the path)"
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def git_describe(root: Path) -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(root), "describe", "--always", "--dirty"],
                             capture_output=True, text=True, timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def summary_markdown(spec, points: list[dict[str, Any]], rows: list[dict[str, Any]],
                     figures: list[Path], facts: dict[str, Any]) -> str:
    lead = ["label"]
    if len(spec.scenarios) > 1:
        lead.insert(0, "scenario")
    if len(spec.controllers) > 1:
        lead.insert(len(lead) - 1, "controller")
    if len(spec.engines) > 1:
        lead.insert(len(lead) - 1, "engine")
    n_failed = sum(1 for r in rows if r["status"] != "ok")
    n_lost = sum(1 for r in rows if r["status"] == "ok" and r.get("diverged_at_s") is not None)
    lines = [f"# Sweep `{spec.name}`", ""]
    if spec.description:
        lines += [spec.description.strip(), ""]
    lines += [
        f"- spec: `{spec.source or '(inline)'}`; code version `{facts['code_version']}`"
        + (f" (git `{facts['git']}`)" if facts.get("git") else ""),
        f"- {len(rows)} runs = {len(points)} points × {spec.perturbations} ψ(0) perturbations "
        f"(ψ(0) + k·{spec.perturbation_rad:g} rad); {facts['ran']} run now, "
        f"{facts['reused']} taken from the journal; {n_failed} failed"
        + (f"; {n_lost} lost the path (L_e above the divergence bound, docs/simulation.md)"
           if n_lost else ""),
        f"- executed on {facts['backend']}: {facts['wall_s']:.1f} s"
        + (f" ({facts['ran'] / facts['wall_s']:.2f} runs/s)" if facts['ran'] and facts['wall_s'] > 0
           else "")
        + (f", {facts['batch']} runs per task" if facts.get("batch", 1) > 1 else ""),
        f"- engines: {', '.join(spec.engines)}"
        + (" (bus: the embedded HIL run on a virtual CAN channel, link.* as fault injection "
           "on the controller's command frames)" if "bus" in spec.engines else ""),
        f"- bus load: command frames and their bits on the wire ({spec.bus_bits} frame lengths, "
        "DBC IDs and DLCs)",
        "- tables: `runs.parquet` / `runs.csv` (one row per run), `points.parquet` / "
        "`points.csv` (medians and ranges per point)", ""]
    lines += ["## Points (median [min, max] over the ψ(0) perturbations)", "",
              points_markdown(points, lead=tuple(lead)), ""]
    car = [p for p in points if p.get("engine") == "car"]
    if car:
        lines += ["## The emulated car (car runs; median [min, max] over the ψ(0) perturbations)",
                  "", "On the car emulator's ground truth (hil.vehicle.evaluation): cross-track "
                  "and along-track against the scenario's path, from 5 s; the road-wheel "
                  "angle's peak-to-peak over the steady 1 s windows; the law's command frames "
                  "against the periodic link; the shares of the port's command frames it "
                  "changed.", "",
                  points_markdown(car, CAR_COLUMNS,
                                  lead=tuple(c for c in lead if c != "engine")), ""]
    bus = [p for p in points if p.get("engine") == "bus"]
    if bus:
        lines += ["## The plant's supervision (bus runs; median [min, max] over every run)",
                  "", "Frames the fault injection dropped, the plant counted lost (E2E "
                  "counter gaps), the E2E check refused, the plant rejected; safe-state "
                  "entries before the controller's stop.", "",
                  points_markdown(bus, SUPERVISION,
                                  lead=tuple(c for c in lead if c != "engine")), ""]
    for scenario in spec.scenarios:
        mine = [p for p in points if p["scenario"] == scenario and p["n_ok"]
                and p.get("command_bits_median") is not None]
        if len(mine) < 2:
            continue
        for y_key, y_title in (("mte_le_m", "MTE-L_e"), ("mte_psi_rad", "MTE-ψ_e")):
            front = pareto_front([p["command_bits_median"] for p in mine],
                                 [p[f"{y_key}_median"] for p in mine])
            names = "; ".join(f"{mine[i]['controller']} "
                              + (f"{mine[i]['engine']} " if len(spec.engines) > 1 else "")
                              + f"{mine[i]['label']} "
                              f"({fmt(mine[i]['command_bits_median'])} bits, "
                              f"{fmt(mine[i][f'{y_key}_median'])})" for i in front)
            lines.append(f"- Pareto front, {scenario}, command bits vs {y_title}: {names}")
        lines.append("")
    failed = [r for r in rows if r["status"] != "ok"]
    if failed:
        lines += ["## Failed runs", "", "| point | k | error |", "| --- | ---: | --- |"]
        for r in failed[:50]:
            error = str(r["error"]).replace("|", "\\|").splitlines()[0] if r["error"] else ""
            lines.append(f"| {r['label']} | {r['perturbation']} | {error} |")
        if len(failed) > 50:
            lines.append(f"| … {len(failed) - 50} more in runs.csv | | |")
        lines.append("")
    if figures:
        lines += ["## Figures", ""]
        lines += [f"![{p.stem}]({p.name})" for p in figures]
        lines.append("")
    return "\n".join(lines)
