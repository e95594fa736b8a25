"""``hil bridge``: CAN -> Zenoh telemetry bridge (passive listener)."""
from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from hil.common import cliargs
from hil.telemetry.config import ZenohConfigError, add_zenoh_arguments, options_from_args
from hil.telemetry.keys import DEFAULT_PREFIX, DEFAULT_VEHICLE

logger = logging.getLogger(__name__)


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    from hil.cli.procutil import HelpFormatter
    from hil.common.bus import add_bus_arguments

    parser = subparsers.add_parser(
        "bridge", help="CAN -> Zenoh telemetry bridge (listens, never sends)",
        description="Listens passively on the CAN bus (or replays a log), decodes every frame "
        "through the DBC and publishes JSON on <prefix>/<vehicle>/{state, command/traction, "
        "command/steering, heartbeat, status, busload, bridge/undecodable, bridge/stats} "
        "(docs/telemetry.md). Telemetry never blocks the CAN side: bounded queue, congestion "
        "control DROP, drops counted and published. A zenoh get on <prefix>/<vehicle>/** "
        "answers the latest value of each key.",
        formatter_class=HelpFormatter)
    add_bus_arguments(parser)
    add_zenoh_arguments(parser, default_mode="client")
    parser.add_argument("--prefix", default=DEFAULT_PREFIX, help="key prefix")
    parser.add_argument("--vehicle", default=DEFAULT_VEHICLE, help="bench / vehicle id")
    parser.add_argument("--queue-size", type=cliargs.integer(1, 1_000_000), default=8192,
                        help="bounded queue between the CAN listener and the publisher "
                        "[samples], 1 to 1000000")
    parser.add_argument("--stats-period", type=cliargs.number(0.01, 3600.0, unit="s"),
                        default=1.0, metavar="S", help="period of bridge/stats, 0.01 to 3600")
    parser.add_argument("--busload-bitrate", type=cliargs.bitrate, default=None,
                        metavar="BIT/S",
                        help="bitrate for bus load (default: --bitrate, else 500000)")
    parser.add_argument("--busload-windows", type=cliargs.number(0.01, 3600.0, unit="s"),
                        nargs="*", default=[0.1, 1.0], metavar="S",
                        help="bus-load window lengths, 0.01 to 3600 (none: no busload topic)")
    parser.add_argument("--replay", metavar="LOG", type=cliargs.readable_file, default=None,
                        help="replay a recorded log (any python-can format: .log .blf .asc "
                        ".csv ...) instead of listening to a bus; a truncated or damaged "
                        "log is refused (exit 1)")
    parser.add_argument("--replay-speed", type=cliargs.non_negative(1.0e6), default=1.0,
                        help="replay pace: 1 = as recorded, 0 = as fast as possible")
    parser.add_argument("--wait-subscriber", type=cliargs.non_negative(3600.0, "s"),
                        default=0.0, metavar="S",
                        help="before replaying, wait up to S s for a subscriber to "
                        "<prefix>/<vehicle>/state")
    parser.add_argument("--duration", type=cliargs.duration(), default=None, metavar="S",
                        help="stop after S seconds, at most 1e6 (default: until Ctrl-C / "
                        "SIGTERM); with --replay: the first S seconds of the log (log time, "
                        "whatever --replay-speed)")
    parser.add_argument("--ready-file", type=Path, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--summary", metavar="FILE", type=cliargs.writable_file, default=None,
                        help="write the final bridge counters as JSON")
    parser.set_defaults(func=main)
    return parser


def main(args: argparse.Namespace) -> int:
    from hil.busload.logfile import LogFileError, check_complete, iter_log
    from hil.common.bus import BusConfigError, create_bus
    from hil.common.process import touch_ready
    from hil.telemetry.bridge import Bridge
    from hil.telemetry.keys import KeySpace
    from hil.telemetry.publisher import QueuedPublisher
    from hil.telemetry.runpart import wait_for_subscriber

    try:
        keys = KeySpace(args.prefix, args.vehicle)
        publisher = QueuedPublisher(keys, options_from_args(args), capacity=args.queue_size,
                                    name="bridge")
        bitrate = args.busload_bitrate or getattr(args, "bitrate", None) or 500_000
        bridge = Bridge(publisher, bitrate=int(bitrate),
                        busload_windows=tuple(args.busload_windows or ()),
                        stats_period_s=args.stats_period)
    except (ZenohConfigError, ValueError) as exc:
        print(f"hil bridge: {exc}", file=sys.stderr)
        return 2
    # the source first: a bad bus or log is a clear error before any zenoh session
    reader = bus = None
    if args.replay:
        try:
            check_complete(args.replay)  # a cut log is refused, never replayed as a short run
            reader = iter_log(args.replay, check=False)
        except (OSError, LogFileError) as exc:
            print(f"hil bridge: {exc}; nothing replayed", file=sys.stderr)
            return 1
    else:
        try:
            bus = create_bus(args, receive_own_messages=False)
        except BusConfigError as exc:
            print(f"hil bridge: {exc}", file=sys.stderr)
            return 2
    stop = threading.Event()
    previous: dict[signal.Signals, Any] = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, lambda *_: stop.set())
    publisher.start()
    failure = None
    try:
        if reader is not None:
            if args.wait_subscriber > 0 and not wait_for_subscriber(
                    publisher, keys.key("state"), args.wait_subscriber):
                logger.warning("no subscriber to %s after %.1f s: replaying anyway",
                               keys.key("state"), args.wait_subscriber)
            try:
                n = bridge.replay(reader, speed=args.replay_speed, stop=stop,
                                  duration_s=args.duration)
                logger.info("replayed %d frames from %s", n, args.replay)
            except LogFileError as exc:  # damaged in the middle: what came before is out
                bridge.flush_busload()
                failure = (f"hil bridge: {exc} (the {bridge.stats()['frames_rx']} frames "
                           "before it were published)")
        else:
            assert bus is not None, "no replay: the bus was opened above"
            print(f"hil bridge: listening on {bus.channel_info}, publishing {keys.all}",
                  file=sys.stderr, flush=True)
            touch_ready(args.ready_file)
            bridge.run(bus, stop, duration_s=args.duration)
            bridge.flush_busload()
    finally:
        publisher.submit("bridge/stats", bridge.stats())  # the final counters
        publisher.close()
        if bus is not None:
            bus.shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    stats = bridge.stats()
    if args.summary:
        try:
            with open(args.summary, "w", encoding="utf-8") as handle:
                json.dump(stats, handle, indent=2)
        except OSError as exc:
            failure = failure or f"hil bridge: cannot write {args.summary}: {exc.strerror or exc}"
    if failure is not None:
        print(failure, file=sys.stderr)
        return 1
    print("hil bridge: " + json.dumps({k: stats[k] for k in (
        "frames_rx", "decoded", "undecodable", "state_samples", "published", "queue_drops",
        "no_session_drops")}), file=sys.stderr)
    return 0
