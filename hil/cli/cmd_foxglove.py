"""``hil foxglove``: live Foxglove view of the benches, through Zenoh.

    hil foxglove                                   # ws://127.0.0.1:8765, hil/bench1/**
    hil foxglove --vehicle bench2 --connect tcp/HOST:7447
    hil foxglove --all-vehicles                    # every bench under hil/**
    hil foxglove --write-layout my-bench.json --vehicle bench2   # a layout for bench2
    hil foxglove --car TESLA_MODEL_3               # a chain run (hil run --car ... --zenoh)
    hil foxglove --write-layout car.json --car TESLA_MODEL_3     # its layout

A Foxglove WebSocket server (foxglove-sdk; subprotocol foxglove.sdk.v1: a
client that offers only its former name foxglove.websocket.v1, such as an older
Foxglove Studio or Lichtblick, is refused with HTTP 400 and the log says so) fed
by a Zenoh subscriber on <prefix>/<vehicle>/** (<prefix>/** with
--all-vehicles). The vehicle's channels are advertised at start, so a
client can subscribe before the bench runs (with --all-vehicles a channel
appears with its first sample; foxglove-sdk 0.30 then refuses about 1 in
100 immediate subscriptions to a brand-new channel: re-open the panel). In
Foxglove: Open connection -> Foxglove WebSocket -> the URL
printed at start, then import the layout deploy/foxglove/hil-bench1.json (a
chain run, hil run --car: hil-bench1-TESLA_MODEL_3.json, hil-bench1-FORD_ESCAPE_MK4.json).
Every sample is validated against the telemetry schema before it is
forwarded; refused samples are counted (channel /viewer/stats, and the
line printed at exit). A chain run's car buses (car_bus/<Message>,
adas_bus/<Message>) get the channel schemas of the car's opendbc DBC, as in
hil export: the car is learned from the run's metadata, or given with --car
(then the car layout's channels are advertised at start too). The server
listens on 127.0.0.1 unless told; a wildcard address (0.0.0.0, ::) needs
--allow-wildcard (no authentication).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

MAX_BACKLOG = 1_000_000  # messages per client (as hil bridge --queue-size)


def add_parser(subparsers) -> argparse.ArgumentParser:
    from hil.cli.procutil import HelpFormatter
    from hil.common import cliargs
    from hil.telemetry.config import add_zenoh_arguments

    parser = subparsers.add_parser(
        "foxglove", help="live Foxglove WebSocket server fed by the Zenoh telemetry",
        description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on")
    parser.add_argument("--port", type=cliargs.port(allow_any=True), default=8765,
                        help="TCP port, 0..65535 (0: any free port)")
    parser.add_argument("--allow-wildcard", action="store_true",
                        help="allow --host 0.0.0.0 / :: (every interface; no authentication)")
    parser.add_argument("--prefix", default="hil", help="zenoh key prefix")
    parser.add_argument("--vehicle", default="bench1",
                        help="the bench / vehicle id to serve; its channels are advertised "
                             "at start (the shipped layout is for bench1)")
    parser.add_argument("--all-vehicles", action="store_true",
                        help="serve every vehicle under the prefix instead, each one's "
                             "channels advertised when its first sample arrives")
    parser.add_argument("--backlog", type=cliargs.integer(1, MAX_BACKLOG), default=1024,
                        help="messages buffered per Foxglove client before the oldest drop, "
                             f"1..{MAX_BACKLOG}")
    parser.add_argument("--duration", type=cliargs.duration(), default=None, metavar="S",
                        help="stop after S seconds, at most 1e6 (default: until Ctrl-C)")
    parser.add_argument("--write-layout", type=Path, default=None, metavar="FILE",
                        help="write the Foxglove layout for --prefix/--vehicle to FILE and exit")
    from hil.vehicle.cars import PROFILES  # the table only: no opendbc import

    parser.add_argument("--car", default=None, choices=sorted(PROFILES),
                        help="a chain run with this car: its DBC's schemas for the car-bus "
                             "channels, its layout's channels advertised at start; with "
                             "--write-layout, its layout (default: learned from the run's "
                             "metadata; a bench run's layout)")
    add_zenoh_arguments(parser, default_mode="client")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from hil.common.process import StopFlag
    from hil.telemetry.config import ZenohConfigError, options_from_args

    if args.write_layout is not None:
        from hil.viewers.layout import write_layout

        try:
            path = write_layout(args.write_layout, prefix=args.prefix,
                                vehicle=args.vehicle, car=args.car)
        except (OSError, ValueError) as exc:
            print(f"hil foxglove: {exc}", file=sys.stderr)
            return 2
        print(f"wrote {path}")
        return 0
    try:
        from hil.viewers.live import LiveServer

        server = LiveServer(options_from_args(args), prefix=args.prefix,
                            vehicle=None if args.all_vehicles else args.vehicle,
                            host=args.host, port=args.port, backlog=args.backlog,
                            allow_wildcard=args.allow_wildcard, car=args.car)
    except (ZenohConfigError, ValueError) as exc:
        print(f"hil foxglove: {exc}", file=sys.stderr)
        return 2
    except ImportError as exc:
        print(f"hil foxglove: {exc} (needs pip install 'hil-can-stack[viewers]')",
              file=sys.stderr)
        return 2
    stop = StopFlag()
    try:
        server.start()
    except (OSError, RuntimeError) as exc:  # e.g. the port is taken
        print(f"hil foxglove: cannot listen on {args.host}:{args.port}: {exc}", file=sys.stderr)
        return 1
    print(f"hil foxglove: serving {server.url} (subscribing {server.selector}, zenoh "
          f"{server.config_text})", flush=True)
    try:
        end = None if args.duration is None else time.monotonic() + args.duration
        while not stop() and (end is None or time.monotonic() < end):
            time.sleep(0.1)
    finally:
        stats = server.stop()
    print(json.dumps(stats), flush=True)
    return 0
