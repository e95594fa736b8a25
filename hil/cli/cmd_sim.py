"""``hil sim``: the offline closed loop (no bus), the indices of (72) and the
figures, side by side with the paper's Table 3 (round) or Table 4 (sudden).

    hil sim --scenario round --controller all --out runs/round

writes, per controller, ``metrics.json``, ``timeseries.npz`` (or .csv) and
the PNGs; with ``--controller all`` each controller goes to ``OUT/<name>/``,
``OUT/metrics.json`` is keyed by controller and the PNGs in ``OUT`` overlay
the runs.

``--plant-param NAME=VALUE`` sets a field of the plant: of model (5)
(``plant_emulator.model.VehicleParams``: mass_kg, yaw_inertia_kgm2,
cornering_front_npr, cornering_rear_npr, ...) or of the steering actuator
(``plant_emulator.actuator.ActuatorParams``: steering_rate_limit_radps), e.g.

    hil sim --scenario round --controller all --plant-param steering_rate_limit_radps=0.35
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)



def add_parser(subparsers) -> argparse.ArgumentParser:
    from controller_app.law import CONTROLLER_NAMES
    from controller_app.law.reference import scenario_choices
    from hil.cli.procutil import HelpFormatter, scenario
    from hil.common import cliargs
    from hil.simulation.simulator import CONTROL_PERIOD_S, DEFAULT_PLANT_DT_S

    parser = subparsers.add_parser(
        "sim", help="offline closed-loop simulation (no bus): metrics, plots, paper tables",
        description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--scenario", default="round", type=scenario,
                        help=f"{scenario_choices()} (header t,x,y or x,y)")
    parser.add_argument("--controller", default="et-acc", choices=(*CONTROLLER_NAMES, "all"),
                        help="controller law (all: every law, side by side)")
    parser.add_argument("--out", type=cliargs.writable_dir, default=Path("runs/sim"),
                        help="output directory")
    parser.add_argument("--duration", type=cliargs.duration(cliargs.MAX_SIM_DURATION_S),
                        default=None,
                        help="simulated time [s], at most 3600: every sample is kept in memory "
                             "(default: the scenario's, 50 s round, 100 s sudden)")
    parser.add_argument("--trigger-mode", choices=("event", "periodic"), default=None,
                        help="override the controller's trigger mode (default: event for "
                             "ET-ACC/ET-DAC/ET-ACC-smooth, periodic for RDC)")
    parser.add_argument("--quantise", action="store_true",
                        help="round the measured state and the commands to the DBC's scaling "
                             "(hil.common.quantise), as the bus would")
    parser.add_argument("--plant-dt", type=cliargs.positive(CONTROL_PERIOD_S, "s"),
                        default=DEFAULT_PLANT_DT_S,
                        help=f"RK4 step of the plant [s]; must divide {CONTROL_PERIOD_S} s")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        type=cliargs.override,
                        help="controller parameter override (repeatable), e.g. k_r=5")
    parser.add_argument("--model-param", action="append", default=[], metavar="NAME=VALUE",
                        type=cliargs.override,
                        help="VehicleParams override (repeatable), e.g. steer_term_sign=1")
    parser.add_argument("--plant-param", action="append", default=[], metavar="NAME=VALUE",
                        type=cliargs.override,
                        help="plant override (repeatable): a VehicleParams field (e.g. "
                             "mass_kg=1776) or a steering-actuator field "
                             "(steering_rate_limit_radps=0.35)")
    parser.add_argument("--waypoint-speed", type=cliargs.positive(100.0, "m/s"), default=2.0,
                        help="target speed along CSV waypoints (header x,y) [m/s]")
    parser.add_argument("--delay", type=_link_time, default=0.0, metavar="TIME",
                        help="command frames reach the actuator this late, e.g. 2ms, at most "
                             f"{MAX_LINK_TIME_S:g} s (hil.simulation.link)")
    parser.add_argument("--jitter", type=_link_time, default=0.0, metavar="TIME",
                        help="extra delay per command frame, uniform in [0, TIME), TIME at "
                             f"most {MAX_LINK_TIME_S:g} s")
    parser.add_argument("--drop", type=cliargs.probability(), default=0.0, metavar="RATE",
                        help="probability in [0, 1) that a command frame is lost "
                             "(the actuator holds its last value)")
    parser.add_argument("--seed", type=cliargs.seed, default=0,
                        help=f"seed of the link's random draws, in [0, {cliargs.MAX_SEED}]")
    parser.add_argument("--timeseries", choices=("npz", "csv"), default="npz")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNGs")
    parser.set_defaults(func=run)
    return parser


# --delay/--jitter: a command frame 1 s (100 control periods) late is far past
# any question the link model answers; 1e400 would be inf
MAX_LINK_TIME_S = 1.0


def _link_time(text: str) -> float:
    from hil.simulation.link import parse_duration_s

    try:
        seconds = parse_duration_s(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    if not (math.isfinite(seconds) and seconds <= MAX_LINK_TIME_S):
        raise argparse.ArgumentTypeError(
            f"must be a time in [0, {MAX_LINK_TIME_S:g}] s, got {text!r}")
    return seconds


_link_time.__name__ = "duration"
_link_time.numeric = True  # type: ignore[attr-defined]


def _parse_value(text: str) -> Any:
    lowered = text.strip().lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def _parse_overrides(items: list[str], what: str) -> dict[str, Any]:
    overrides = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise ValueError(f"{what} override must be NAME=VALUE, got {item!r}")
        overrides[name.strip()] = _parse_value(value)
    return overrides


def plant_from_overrides(model_items: list[str], plant_items: list[str]):
    """(VehicleParams, ActuatorParams or None) from ``--model-param`` and
    ``--plant-param`` items; ValueError on an unknown name, a name given
    twice or a bad value."""
    import dataclasses

    from plant_emulator.actuator import ActuatorParams
    from plant_emulator.model import VehicleParams

    vehicle_fields = {f.name for f in dataclasses.fields(VehicleParams)}
    actuator_fields = {f.name for f in dataclasses.fields(ActuatorParams)}
    vehicle = _parse_overrides(model_items, "--model-param")
    unknown = sorted(set(vehicle) - vehicle_fields)
    if unknown:
        raise ValueError(f"--model-param: unknown VehicleParams field(s) {unknown}")
    actuator: dict[str, Any] = {}
    for name, value in _parse_overrides(plant_items, "--plant-param").items():
        if name in vehicle_fields:
            if name in vehicle:
                raise ValueError(f"{name} is given by both --model-param and --plant-param")
            vehicle[name] = value
        elif name in actuator_fields:
            actuator[name] = value
        else:
            raise ValueError(f"--plant-param: unknown plant parameter {name!r}; choose a "
                             f"VehicleParams field ({', '.join(sorted(vehicle_fields))}) or an "
                             f"actuator field ({', '.join(sorted(actuator_fields))})")
    for name, value in {**vehicle, **actuator}.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"plant parameter {name} must be a number, got {value!r}")
    params = VehicleParams(**{k: float(v) for k, v in vehicle.items()})
    return params, (ActuatorParams(**{k: float(v) for k, v in actuator.items()})
                    if actuator else None)


def _load_quantiser():
    from hil.simulation.simulator import Quantiser

    try:
        from hil.common import quantise as q
    except ImportError as exc:
        raise RuntimeError(f"--quantise needs hil.common.quantise (the DBC scaling): "
                           f"{exc}") from exc
    try:
        return Quantiser(measurement=q.quantise_measurement, commands=q.quantise_commands)
    except AttributeError as exc:
        raise RuntimeError(f"--quantise: hil.common.quantise lacks a function: {exc}") from exc


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def _write_timeseries(result, out_dir: Path, kind: str) -> Path:
    columns = result.timeseries()
    if kind == "npz":
        path = out_dir / "timeseries.npz"
        np.savez_compressed(path, **columns)
        return path
    path = out_dir / "timeseries.csv"
    names = list(columns)
    table = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
    np.savetxt(path, table, delimiter=",", header=",".join(names), comments="", fmt="%.9g")
    return path


class _Progress:
    """One updating line on stderr (a plain line per 25 % when not a tty)."""

    def __init__(self, label: str) -> None:
        self.label = label
        self.tty = sys.stderr.isatty()
        self.last_quarter = 0

    def __call__(self, t_s: float, duration_s: float) -> None:
        fraction = t_s / duration_s if duration_s > 0 else 1.0
        if self.tty:
            sys.stderr.write(f"\r  {self.label}: {100 * fraction:5.1f} % (t = {t_s:6.2f} s)")
            if fraction >= 1.0:
                sys.stderr.write("\n")
            sys.stderr.flush()
        elif int(4 * fraction) > self.last_quarter:
            self.last_quarter = int(4 * fraction)
            print(f"  {self.label}: {100 * fraction:.0f} %", file=sys.stderr, flush=True)


def format_table(scenario: str, metrics_by_controller: dict[str, dict[str, Any]],
                 note: str = "") -> str:
    """Our indices next to the paper's for every controller run."""
    from hil.simulation.metrics import METRIC_KEYS
    from hil.simulation.paper import ROW_LABELS, paper_values

    paper = paper_values(scenario)
    table_name, paper_table = paper if paper else ("no paper table", {})
    names = list(metrics_by_controller)
    width = 11
    lines = [f"Scenario {scenario!r}: ours vs paper ({table_name})"]
    head1 = f"{'':18s}" + "".join(f"{n.upper():^{2 * width}s}" for n in names)
    head2 = f"{'index':18s}" + "".join(f"{'ours':>{width}s}{'paper':>{width}s}" for _ in names)
    lines += [head1, head2, "-" * len(head2)]

    def fmt(value: Any) -> str:
        if value is None:
            return "-"
        if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
            return str(int(value))
        value = float(value)
        if not math.isfinite(value):
            return "-"
        return f"{value:.4g}" if abs(value) < 1000 else f"{value:.1f}"

    for key in METRIC_KEYS:
        row = f"{ROW_LABELS[key]:18s}"
        for name in names:
            ours = metrics_by_controller[name].get(key)
            theirs = paper_table.get(name, {}).get(key)
            row += f"{fmt(ours):>{width}s}{fmt(theirs):>{width}s}"
        lines.append(row)
    for name in names:
        m = metrics_by_controller[name]
        if m.get("diverged_at_s") is not None:
            if (m.get("divergence") or {}).get("kind") == "path":
                verdict = m["divergence"]
                lines.append(f"{name}: DIVERGED at t = {m['diverged_at_s']:.2f} s: lost the path "
                             f"(L_e above {verdict['bound_m']:g} m for {verdict['hold_s']:g} s "
                             "or more; indices over the whole run)")
            else:
                lines.append(f"{name}: DIVERGED at t = {m['diverged_at_s']:.2f} s "
                             "(indices over the samples before that)")
    if paper:
        lines.append("CT: the paper's is on an i7-10875H (MATLAB); "
                     "ours is this machine's wall clock.")
    if note:
        lines.append(note)
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from hil.common.errors import UsageError
    from hil.common.runfolder import refuse_other_kind

    try:
        refuse_other_kind(args.out, "hil sim")
    except UsageError as exc:
        print(f"hil sim: error: {exc}", file=sys.stderr)
        return 2
    try:
        return _run(args)
    except OSError as exc:  # an output that cannot be written (disk full, permissions)
        where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
        print(f"hil sim: error: cannot write{where}: {exc.strerror or exc}", file=sys.stderr)
        return 1


def _run(args: argparse.Namespace) -> int:
    from controller_app.law import CONTROLLER_NAMES, make_controller
    from controller_app.law.reference import ScenarioError, get_scenario
    from hil.simulation.link import LinkParams, frame_counts
    from hil.simulation.metrics import divergence_message
    from hil.simulation.plots import plot_all
    from hil.simulation.simulator import SimulationDiverged, simulate

    try:
        scenario = get_scenario(args.scenario, waypoint_speed_mps=args.waypoint_speed)
        overrides = _parse_overrides(args.param, "--param")
        if args.trigger_mode is not None:
            overrides["trigger_mode"] = args.trigger_mode
        params, actuator = plant_from_overrides(args.model_param, args.plant_param)
        quantiser = _load_quantiser() if args.quantise else None
        link = LinkParams(delay_s=args.delay, jitter_s=args.jitter, drop_rate=args.drop,
                          seed=args.seed)
        names = list(CONTROLLER_NAMES) if args.controller == "all" else [args.controller]
        controllers = {name: make_controller(name, **overrides) for name in names}
    except (ScenarioError, ValueError, TypeError, RuntimeError) as exc:
        print(f"hil sim: error: {exc}", file=sys.stderr)
        return 2

    out_root: Path = args.out
    out_root.mkdir(parents=True, exist_ok=True)
    run_info = {"scenario": scenario.name, "duration_s": args.duration or scenario.duration_s,
                "plant_dt_s": args.plant_dt, "quantise": bool(args.quantise),
                "trigger_mode": args.trigger_mode, "controller_overrides": overrides,
                "vehicle_params": params.__dict__,
                "actuator_params": None if actuator is None else actuator.__dict__,
                "link": link.__dict__}
    results = []
    all_metrics: dict[str, dict[str, Any]] = {}
    failed = False
    for name, controller in controllers.items():
        out_dir = out_root / name if len(controllers) > 1 else out_root
        out_dir.mkdir(parents=True, exist_ok=True)
        try:
            result = simulate(controller, scenario, duration_s=args.duration,
                              plant_dt_s=args.plant_dt, params=params, quantise=quantiser,
                              controller_name=name,
                              progress=_Progress(f"{name} on {scenario.name}"),
                              actuator=actuator, link=None if link.ideal else link)
        except SimulationDiverged as exc:
            print(f"hil sim: {name}: {exc}", file=sys.stderr)
            result = exc.result
            failed = True
        except ValueError as exc:
            print(f"hil sim: error: {name}: {exc}", file=sys.stderr)
            return 2
        try:
            metrics: dict[str, Any] = result.metrics()
        except ValueError as exc:  # e.g. diverged before 5 s
            metrics = {"error": str(exc)}
        # a numerical divergence (the plant left the numbers), or the car lost the path
        verdict = result.divergence() if result.t_s.size >= 2 else None
        if result.diverged_at_s is not None:
            metrics["diverged_at_s"] = result.diverged_at_s
            metrics["divergence"] = {**(verdict or {}), "kind": "numerical",
                                     "diverged_at_s": result.diverged_at_s}
        else:
            metrics["diverged_at_s"] = None if verdict is None else verdict["diverged_at_s"]
            metrics["divergence"] = None if verdict is None else {**verdict, "kind": "path"}
            if verdict is not None and metrics["diverged_at_s"] is not None:
                log.warning("%s on %s: %s", name, scenario.name, divergence_message(verdict))
                failed = True
        if result.link_frames is not None:
            metrics["link"] = frame_counts(result.link_frames)
        metrics["run"] = {**run_info, "controller": name}
        all_metrics[name] = metrics
        (out_dir / "metrics.json").write_text(json.dumps(_jsonable(metrics), indent=2) + "\n")
        _write_timeseries(result, out_dir, args.timeseries)
        if not args.no_plots and result.t_s.size > 2:
            plot_all([result], out_dir, params)
        results.append(result)
        print(f"  {name}: ct {result.ct_s:.3f} s, {result.t_s.size} samples -> {out_dir}",
              file=sys.stderr)
    if len(controllers) > 1:
        (out_root / "metrics.json").write_text(json.dumps(_jsonable(all_metrics), indent=2) + "\n")
        if not args.no_plots:
            plot_all([r for r in results if r.t_s.size > 2], out_root, params)
    note = ""
    if args.duration is not None and abs(args.duration - scenario.duration_s) > 1e-9:
        note = (f"note: this run lasted {args.duration:g} s; the paper's values are for "
                f"{scenario.duration_s:g} s")
    if args.quantise:
        note += ("\n" if note else "") + "note: state and commands quantised to the DBC's scaling"
    if actuator is not None:
        note += ("\n" if note else "") + (
            "note: steering actuator at the plant, rate limit "
            f"{actuator.steering_rate_limit_radps:g} "
            "rad/s (delta above is the applied road-wheel angle)")
    print(format_table(scenario.name, all_metrics, note))
    print(f"wrote {out_root}/metrics.json" + ("" if args.no_plots else " and the PNGs"))
    return 1 if failed else 0
