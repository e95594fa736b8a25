"""``hil study``: the reproducible studies behind the tables of the docs.

    hil study smooth-targets targets --runs 7      # issue 12's targets, ET-ACC-smooth vs ET-ACC
    hil study smooth-targets all --markdown t.md --json t.json
    hil study model-evidence                       # which reading of model (5) gives Table 3
    hil study steady-circle                        # the steady circle of every reading
    hil study sweep-table runs/s/points.parquet --columns tst_t --where engine=bus
    hil study chain-degradation --runs 3           # the chain with lost and late command frames
    hil study car-laws chain --out runs/car-laws    # issue 22: the laws on the emulated cars
    hil study car-laws plant                        # et-acc-car beside Tables 3 and 4
    hil study car-closed-loop --car TESLA_MODEL_3   # one law on the car side alone (JSON)

Each prints its table(s) on stdout; they take seconds to minutes (the
smooth-target tables run tens of closed loops: progress goes to stderr).
"""
from __future__ import annotations

import argparse
import json
import sys


def add_parser(subparsers) -> argparse.ArgumentParser:
    from hil.cli.procutil import HelpFormatter
    from hil.common import cliargs
    from hil.studies.smooth_targets import DEFAULT_RATE_LIMIT_RADPS, DEFAULT_RUNS, TABLES

    parser = subparsers.add_parser(
        "study", help="reproducible studies: the tables of the docs",
        description=__doc__, formatter_class=HelpFormatter)
    studies = parser.add_subparsers(dest="study", metavar="STUDY", required=True)

    smooth = studies.add_parser(
        "smooth-targets", formatter_class=HelpFormatter,
        help="issue 12's targets for ET-ACC-smooth, ET-ACC side by side",
        description="Median and [min, max] over --runs runs with ψ(0) = 45° + k·1e-9 rad "
                    "(the trigger counts of ET-ACC are chaotic; k = 0 is what hil sim and "
                    "hil run print). The tables of docs/controller.md, 'ET-ACC-smooth'.")
    smooth.add_argument("table", choices=(*TABLES, "all"),
                        help="targets: offline, both scenarios; bus: hil run on the virtual "
                             "bus; robustness: plant ±20 %%; rate-limit: plant steering rate "
                             "limit; ablation: what each part of the design does")
    smooth.add_argument("--runs", type=cliargs.integer(1, 1001), default=DEFAULT_RUNS,
                        help="runs per cell (ψ(0) + k·1e-9 rad)")
    smooth.add_argument("--rate", type=cliargs.positive(unit="rad/s"),
                        default=DEFAULT_RATE_LIMIT_RADPS,
                        help="plant steering rate limit of the rate-limit table [rad/s]")
    smooth.add_argument("--markdown", type=cliargs.writable_file, default=None,
                        help="also write the tables here")
    smooth.add_argument("--json", type=cliargs.writable_file, default=None,
                        help="every run's indices as JSON")
    smooth.set_defaults(func=_smooth_targets)

    evidence = studies.add_parser(
        "model-evidence", formatter_class=HelpFormatter,
        help="which reading of the garbled model (5) reproduces Table 3 (docs/model.md)")
    evidence.add_argument("--controllers", default="rdc,et-dac,et-acc",
                          help="comma-separated laws to run on each reading")
    evidence.set_defaults(func=_model_evidence)

    circle = studies.add_parser(
        "steady-circle", formatter_class=HelpFormatter,
        help="the steady circle (R = 10 m, 1.26 m/s) of every reading of model (5)")
    circle.set_defaults(func=_steady_circle)

    chain = studies.add_parser(
        "chain-degradation", formatter_class=HelpFormatter,
        help="the chain's indices with lost and late command frames (docs/degradation/chain.md)")
    chain.add_argument("--car", default="TESLA_MODEL_3", help="opendbc platform")
    chain.add_argument("--scenario", default="round-smooth", help="scenario of the chain")
    chain.add_argument("--controller", default="et-acc", help="control law")
    chain.add_argument("--runs", type=cliargs.integer(1, 101), default=3,
                       help="runs per faulty point (fault seeds 3, 4, ...)")
    chain.add_argument("--duration", type=cliargs.duration(), default=None,
                       help="scenario time [s]; by default the scenario's")
    chain.add_argument("--markdown", type=cliargs.writable_file, default=None,
                       help="also write the table here")
    chain.add_argument("--json", type=cliargs.writable_file, default=None,
                       help="every run's figures as JSON")
    chain.add_argument("--plot", type=cliargs.writable_file, default=None,
                       help="also plot the curves into this PNG")
    chain.set_defaults(func=_chain_degradation)

    table = studies.add_parser(
        "sweep-table", formatter_class=HelpFormatter,
        help="a sweep's points as a Markdown table (how the docs' sweep tables are made)")
    table.add_argument("points", type=cliargs.readable_file, help="points.parquet of a sweep")
    table.add_argument("--columns", default=None,
                       help="indices, comma-separated (default: every index)")
    table.add_argument("--ranges", default=None, help="indices shown with [min, max] "
                                                      "(default: all)")
    table.add_argument("--lead", default="label", help="input columns first (comma-separated)")
    table.add_argument("--where", action="append", default=[], metavar="COLUMN=VALUE",
                       help="only the points whose COLUMN prints as VALUE (repeatable), "
                            "e.g. engine=bus, scenario=round")
    table.set_defaults(func=_sweep_table)

    from hil.studies.car_laws import CARS, LAWS, PLANT_LAWS, SCENARIOS

    cars = studies.add_parser(
        "car-laws", formatter_class=HelpFormatter,
        help="issue 22: et-acc, et-acc-smooth, et-acc-car, stanley on the emulated cars",
        description="chain: the embedded chain (hil run --car) of every law x car x "
                    "scenario, figures on the car's ground truth; plant: hil sim's loop "
                    "(model (5), Table 1) beside the paper's Tables 3 and 4. The tables of "
                    "docs/vehicle.md, 'The laws compared'.")
    cars.add_argument("table", choices=("chain", "plant"))
    cars.add_argument("--laws", default=None,
                      help=f"comma-separated laws (chain: {','.join(LAWS)}; plant: "
                           f"{','.join(PLANT_LAWS)})")
    cars.add_argument("--cars", default=",".join(CARS), help="comma-separated opendbc platforms")
    cars.add_argument("--scenarios", default=",".join(SCENARIOS),
                      help="comma-separated scenarios (chain)")
    cars.add_argument("--out", type=cliargs.writable_dir, default=None,
                      help="keep the chain's run folders here (default: a temporary folder)")
    cars.add_argument("--json", type=cliargs.writable_file, default=None,
                      help="also write every run's figures as JSON")
    cars.set_defaults(func=_car_laws)

    loop = studies.add_parser(
        "car-closed-loop", formatter_class=HelpFormatter,
        help="one law on the car side alone (no link): the validation driver's figures",
        description="The law -> the car side -> the car's CAN -> the car emulator on one "
                    "simulated clock (hil.vehicle.closed_loop), figures on the emulator's "
                    "ground truth, as JSON on stdout (docs/vehicle.md).")
    loop.add_argument("--car", default="TESLA_MODEL_3", help="opendbc platform name")
    loop.add_argument("--scenario", default="round-smooth", help="scenario name or CSV")
    loop.add_argument("--duration", type=cliargs.duration(), default=None,
                      help="scenario time [s]; by default the scenario's")
    loop.add_argument("--controller", default="et-acc", help="control law")
    loop.add_argument("--paper-vehicle", action="store_true",
                      help="the law knows Table 1's vehicle, not the car's")
    loop.add_argument("--truth", action="store_true", help="feed the law the ground truth")
    loop.add_argument("--offline", action="store_true",
                      help="also run hil sim's offline loop on model (5) with the car's "
                           "parameters (no car port) for comparison")
    loop.add_argument("--limits-ablation", action="store_true",
                      help="only the offline ablation of the car's actuator limits")
    loop.set_defaults(func=_car_closed_loop)
    return parser


def _car_closed_loop(args: argparse.Namespace) -> int:
    from hil.vehicle import closed_loop

    if args.limits_ablation:
        out = closed_loop.limits_ablation(args.car, args.scenario, args.controller)
    else:
        out = closed_loop.closed_loop_summary(
            args.car, args.scenario, duration_s=args.duration, controller_name=args.controller,
            know_car=not args.paper_vehicle, feed_truth=args.truth, offline=args.offline)
    json.dump(out, sys.stdout, indent=2, default=str)
    print()
    return 0


def _smooth_targets(args: argparse.Namespace) -> int:
    from hil.studies.smooth_targets import jsonable, tables

    text, data = tables(args.table, runs=args.runs, rate_radps=args.rate,
                        on_table=lambda table: print(table, flush=True))
    if args.markdown:
        args.markdown.write_text("\n".join(text) + "\n")
    if args.json:
        args.json.write_text(json.dumps(jsonable(data), indent=1) + "\n")
    return 0


def _chain_degradation(args: argparse.Namespace) -> int:
    from hil.studies.chain_degradation import study

    text, rows = study(args.car, args.scenario, args.controller, args.runs, args.duration,
                       progress=lambda line: print(line, file=sys.stderr, flush=True))
    print(text)
    if args.markdown:
        args.markdown.write_text(text + "\n")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    if args.plot:
        from hil.studies.chain_degradation import plot

        plot(rows, args.plot)
    return 0


def _model_evidence(args: argparse.Namespace) -> int:
    from hil.simulation.model_evidence import evidence_table

    names = [n for n in args.controllers.split(",") if n]
    try:
        print(evidence_table(names))
    except ValueError as exc:
        print(f"hil study model-evidence: {exc}", file=sys.stderr)
        return 2
    return 0


def _steady_circle(args: argparse.Namespace) -> int:
    from hil.simulation.steady_state import steady_circle_table

    print(steady_circle_table())
    return 0


def _sweep_table(args: argparse.Namespace) -> int:
    from hil.sweep.report import COLUMNS, TITLES, points_markdown
    from hil.sweep.table import read_table

    where = []
    for item in args.where:
        column, sep, value = item.partition("=")
        if not sep:
            print(f"hil study sweep-table: --where must be COLUMN=VALUE, got {item!r}",
                  file=sys.stderr)
            return 2
        where.append((column, value))
    names = [k for k, _ in COLUMNS] if args.columns is None else \
        [c for c in args.columns.split(",") if c]
    columns = [(c, TITLES.get(c, c)) for c in names]
    ranges = None if args.ranges is None else set(args.ranges.split(","))
    try:
        points = read_table(args.points)
    except (OSError, ValueError) as exc:
        print(f"hil study sweep-table: {args.points}: {exc}", file=sys.stderr)
        return 1
    points = [p for p in points if all(str(p.get(c)) == v for c, v in where)]
    print(points_markdown(points, columns, ranges, lead=tuple(args.lead.split(","))))
    return 0


def _car_laws(args: argparse.Namespace) -> int:
    from hil.studies import car_laws

    default = car_laws.PLANT_LAWS if args.table == "plant" else car_laws.LAWS
    laws = default if args.laws is None else tuple(n for n in args.laws.split(",") if n)
    if args.table == "plant":
        results = car_laws.plant_table(laws=laws)
        print(car_laws.plant_markdown(results, laws=laws))
    else:
        cars = tuple(n for n in args.cars.split(",") if n)
        scenarios = tuple(n for n in args.scenarios.split(",") if n)
        results = car_laws.chain_table(laws, cars, scenarios, args.out,
                                       progress=lambda line: print(line, file=sys.stderr))
        print(car_laws.chain_markdown(results, laws, cars, scenarios))
    if args.json:
        args.json.write_text(json.dumps(results, indent=1, default=str) + "\n")
    return 0
