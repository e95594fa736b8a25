"""``hil export``: a run folder (or a bus log) as an MCAP file for Foxglove.

    hil export runs/round --mcap runs/round/run.mcap
    hil export runs/vcan/bus.mf4 --mcap bus.mcap --vehicle bench2
    hil export runs/round --mcap run.mcap --overview run.png   # + a PNG of the plots
    hil export runs/car --mcap car.mcap                # a chain run: the car's buses too
    hil export runs/car/car_bus.log --mcap c.mcap --dbc tesla_model3_party

Channels /<prefix>/<vehicle>/...: every CAN frame, the DBC signals of every
frame, the live bridge's topics (state, commands, heartbeat, status, bus
load), the controller's samples, internals, reference and trigger events,
events as foxglove.Log, the run summary and metrics; a chain run's car buses
decoded with the car's opendbc DBC and its ground truth; the poses, frames and
paths for the 3D panel in Foxglove's own schemas (docs/viewers.md).
Open the file in Foxglove with a layout of deploy/foxglove/: hil-bench1.json
(a bench run), hil-bench1-TESLA_MODEL_3.json / hil-bench1-FORD_ESCAPE_MK4.json
(a chain run with that car).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_parser(subparsers) -> argparse.ArgumentParser:
    from hil.cli.procutil import HelpFormatter
    from hil.common import cliargs

    parser = subparsers.add_parser(
        "export", help="export a run folder or bus log as MCAP (Foxglove)",
        description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("run", type=Path, metavar="RUN",
                        help="run folder of hil run (or a bus log file: its CAN channels, "
                             "decoded with --dbc)")
    parser.add_argument("--mcap", type=cliargs.output_file(".mcap"), required=True,
                        metavar="FILE.mcap",
                        help="MCAP file to write (an existing one only with --force)")
    parser.add_argument("--force", action="store_true",
                        help="replace an existing --mcap / --overview file")
    parser.add_argument("--prefix", default="hil", help="channel prefix (as the Zenoh key space)")
    parser.add_argument("--vehicle", default="bench1", help="bench / vehicle id in the channels")
    parser.add_argument("-b", "--bitrate", type=cliargs.bitrate, default=None,
                        help="bus-load windows at this bitrate [bit/s] (default: the run's, "
                             "else 500000)")
    parser.add_argument("--dbc", default=None, metavar="NAME_OR_PATH",
                        help="the DBC of a bare bus log, or of a chain run's car buses: the "
                             "project's (hil_vehicle), an opendbc DBC name "
                             "(tesla_model3_party) or a .dbc file (default: the project's for "
                             "the link, the car's opendbc DBC for its buses)")
    parser.add_argument("--overview", type=cliargs.output_file(".png"), default=None,
                        metavar="FILE.png",
                        help="also plot the layout's panels from the written file")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    if args.bitrate is not None and args.bitrate <= 0:
        print("hil export: --bitrate must be positive", file=sys.stderr)
        return 2
    from hil.common.cliargs import refuse_existing
    from hil.viewers.mcap_export import export_run

    for path, option in ((args.mcap, "--mcap"), (args.overview, "--overview")):
        refused = refuse_existing(path, args.force, option)
        if path is not None and args.run.resolve() == path.resolve():
            refused = f"{option} {path} is the input RUN: it would be destroyed"
        if refused:
            print(f"hil export: {refused}", file=sys.stderr)
            return 2
    status = export_run(args.run, args.mcap, prefix=args.prefix, vehicle=args.vehicle,
                        bitrate=args.bitrate, dbc=args.dbc)
    if status or args.overview is None:
        return status
    from hil.viewers.overview import plot_overview

    try:
        plot_overview(args.mcap, args.overview, prefix=args.prefix, vehicle=args.vehicle)
    except (OSError, ValueError) as exc:
        print(f"hil export: overview: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {args.overview}")
    return 0
