"""``hil busload``: bus load of CAN logs, a comparison of two runs, or a live bus.

    hil busload run/bus.log -b 500000 --json load.json
    hil busload event/bus.log periodic/bus.log --out report/ --labels event,periodic
    hil busload --compare runs/r runs/r/et-acc-smooth runs/r/periodic --out runs/r
    hil busload --live -i socketcan -c vcan0 --duration 10 --jsonl load.jsonl
    hil busload run/bus.log --canbusload canbusload.txt     # cross-check with can-utils

Logs: any format python-can's ``can.LogReader`` reads (candump .log, .asc,
.blf, ...); a run folder's link log (bus.log) is read with the run's
triggers.csv, so TST is the law's transmissions (docs/busload.md). Frame
lengths (``--frame-length``): ``exact`` (real stuff bits and CRC, as
``canbusload -e``), ``worst`` (55+10n / 80+10n) or ``nostuff`` (47+8n /
67+8n). Load = bits / (bitrate x duration); ``--duration``: of a log, by
default its last minus first timestamp; live, how long to listen (by default
until Ctrl-C). ``--live`` listens on the bus of ``-i/-c/-b`` (python-can's
options, then CAN_INTERFACE/CAN_CHANNEL/CAN_BITRATE, then can.conf; socketcan
when nothing says otherwise) and only receives, never sends. ``--compare``
takes ``hil run`` folders (any number) and writes one page,
busload_compare.md/.json/.png: per run the law and trigger mode (its run.json),
frames, bits and loads per message class, the savings against the first
periodic run, and TST, MTE and the δ chatter of its metrics.json. The old
spellings ``--listen CHANNEL``, ``--seconds``, ``--mode``, ``--interface-name``
still work and say they are deprecated.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from hil.common import cliargs
from hil.common.errors import InputError, RefusedError, UsageError

#: longest explicit --duration of a log [s]: a log may span years; 1e9 s is ~32 years
MAX_LOG_DURATION_S = 1.0e9
DEFAULT_BITRATE = 500_000  # of a log's analysis when no -b, CAN_BITRATE or can.conf says [bit/s]
LIVE_INTERFACE = "socketcan"  # --live when no -i, CAN_INTERFACE or can.conf says


def add_parser(subparsers) -> argparse.ArgumentParser:
    from hil.cli.procutil import HelpFormatter
    from hil.common.bus import add_bus_arguments

    parser = subparsers.add_parser(
        "busload", help="bus load per message class/ID from logs (one run or a comparison), "
        "N run folders on one page, or live",
        description=__doc__.replace("``", ""), formatter_class=HelpFormatter)
    parser.add_argument("logs", nargs="*", type=Path, metavar="LOG",
                        help="one log (analysis) or two logs (the first compared against "
                             "the second)")
    parser.add_argument("--frame-length", choices=("exact", "worst", "nostuff"),
                        default="exact", help="frame length model")
    parser.add_argument("--duration", type=cliargs.duration(MAX_LOG_DURATION_S), default=None,
                        help="the span the load is measured over [s], > 0: a log's, or how "
                        "long --live listens (at most 1e6 s there) (default: a log's last "
                        "minus first timestamp; --live: until Ctrl-C)")
    parser.add_argument("--json", type=cliargs.writable_file, default=None, metavar="FILE",
                        help="write the figures as JSON")
    parser.add_argument("--out", type=cliargs.writable_dir, default=None, metavar="DIR",
                        help="write the report (busload.md, busload.json, PNGs) here")
    parser.add_argument("--compare", nargs="+", type=Path, default=None, metavar="RUN_DIR",
                        help="compare these hil run folders on one page (labels from their "
                        "run.json); with --out: busload_compare.md/.json/.png there")
    parser.add_argument("--labels", default="event,periodic",
                        help="comma-separated run labels for the report of LOGs")
    parser.add_argument("--no-plots", action="store_true", help="report without PNGs")
    parser.add_argument("--log-channel", default=None, metavar="NAME",
                        help="analyse only the frames the log records on this channel "
                        "(a log of several buses is otherwise analysed as one bus)")
    parser.add_argument("--canbusload", type=cliargs.readable_file, default=None, metavar="FILE",
                        help="compare LOG's 1 s windows with this canbusload -e output")
    live = parser.add_argument_group("live listener")
    live.add_argument("--live", action="store_true",
                      help="listen on the bus of -i/-c/-b instead of reading logs")
    live.add_argument("--window", type=cliargs.number(0.01, 3600.0, unit="s"), default=1.0,
                      help="window [s] printed, 0.01 to 3600 (100 ms and 1 s are always "
                      "measured)")
    live.add_argument("--jsonl", type=cliargs.writable_file, default=None, metavar="FILE",
                      help="append every window summary as one JSON line")
    add_bus_arguments(parser, title="the bus (python-can: options, then CAN_INTERFACE/"
                      "CAN_CHANNEL/CAN_BITRATE, then can.conf): --live listens on it; "
                      "-b is also the bitrate of a log's analysis")
    for action in parser._actions:  # noqa: SLF001 - the bitrate's default, said once
        if action.dest == "bitrate":
            action.help = (f"bitrate [bit/s], 1 to 1000000 (default: CAN_BITRATE or "
                           f"can.conf, else {DEFAULT_BITRATE})")
    # the spellings before the one CLI grammar
    cliargs.add_deprecated_alias(parser, "--mode", "--frame-length")
    cliargs.add_deprecated_alias(parser, "--interface-name", "--log-channel")
    cliargs.add_deprecated_alias(parser, "--seconds", "--duration")
    cliargs.add_deprecated_alias(parser, "--listen", "--channel",
                                 also=lambda namespace: setattr(namespace, "live", True))
    parser.set_defaults(func=run)
    return parser


def bitrate_of(args: argparse.Namespace, live: bool = False) -> int:
    """-b, else CAN_BITRATE / can.conf, else DEFAULT_BITRATE (a log needs no interface)."""
    if getattr(args, "bitrate", None):
        return int(args.bitrate)
    from hil.common.bus import BusConfigError, resolve_bus_config

    try:
        configured = resolve_bus_config(args, default_interface=LIVE_INTERFACE).get("bitrate")
    except BusConfigError:
        if live:
            raise
        configured = None
    return int(configured or DEFAULT_BITRATE)


def run(args: argparse.Namespace) -> int:
    """The analysis; a bad log is one line on stderr (exit 1), a bad combination
    of options exit 2 (:mod:`hil.common.errors`), a truncated log is reported as
    truncated."""
    try:
        return _run(args)
    except OSError as exc:  # an output that cannot be written after all (disk full, ...)
        where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
        raise InputError(f"cannot write{where}: {exc.strerror or exc}") from exc


def _run(args: argparse.Namespace) -> int:
    if args.compare is not None:
        if args.logs or args.live or args.canbusload is not None:
            raise UsageError("--compare takes run folders: not with LOG files, --live or "
                             "--canbusload")
        return _run_compare(args)
    if args.live:
        if args.logs:
            raise UsageError("give either LOG files or --live, not both")
        return _run_live(args)
    if not args.logs:
        raise UsageError("give one or two LOG files, --compare RUN_DIR..., or --live")
    if len(args.logs) > 2:
        raise UsageError(f"at most two logs (got {len(args.logs)})")
    return _run_offline(args)


def _run_offline(args: argparse.Namespace) -> int:
    from hil.busload.logfile import LogFileError
    from hil.busload.offline import analyse, compare, load_frames
    from hil.busload.report import (
        BUS_LOG_NAMES,
        render_markdown,
        report_json,
        run_transmissions,
        write_report,
    )
    from hil.common.framelen import FrameLengthError

    labels = [s.strip() for s in args.labels.split(",") if s.strip()]
    while len(labels) < len(args.logs):
        labels.append(f"run{len(labels) + 1}")
    bitrate = bitrate_of(args)
    analyses = []
    tables = []
    for path in args.logs:
        try:
            table = load_frames(path, interface=args.log_channel)
            tables.append(table)
            analysis = analyse(table, bitrate, mode=args.frame_length, duration_s=args.duration)
            if path.name in BUS_LOG_NAMES:  # a run folder's link log: TST from its triggers.csv
                analysis.with_run(*run_transmissions(path.parent))
            analyses.append(analysis)
        except (FileNotFoundError, LogFileError) as exc:  # truncated, damaged, not a log
            raise InputError(str(exc)) from exc
        except (FrameLengthError, ValueError) as exc:
            text = str(exc)
            raise InputError(text if text.startswith(str(path)) else f"{path}: {text}") from exc
    runs = list(zip(labels, analyses))
    comparison = compare(analyses[0], analyses[1]) if len(analyses) == 2 else None
    print(render_markdown(runs, comparison, figures={}))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report_json(runs, comparison), indent=1) + "\n")
    if args.out is not None:
        md = write_report(analyses, labels, args.out, plots=not args.no_plots)
        print(f"report written to {md}", file=sys.stderr)
    if args.canbusload is not None:
        from hil.busload.canbusload import (
            CanbusloadFormatError,
            compare_log_with_canbusload,
            format_comparison,
        )
        try:
            text = args.canbusload.read_text(errors="replace")
            # canbusload's seconds start when it started: our windows are re-phased to them
            report = compare_log_with_canbusload(text, tables[0], bitrate=bitrate)
        except (OSError, CanbusloadFormatError) as exc:
            raise InputError(f"{args.canbusload}: {exc}") from exc
        print(format_comparison(report))
        if not report["within_tolerance"]:
            raise RefusedError(f"{args.canbusload}: outside the tolerance (see the table above)")
    return 0


def _run_compare(args: argparse.Namespace) -> int:
    """N run folders on one page: printed, and written with --out / --json."""
    from hil.busload.report import (
        RunFolderError,
        compare_runs,
        render_compare_markdown,
        write_compare_page,
    )

    bitrate = bitrate_of(args)
    try:
        doc = compare_runs(args.compare, bitrate, mode=args.frame_length,
                           duration_s=args.duration)
    except RunFolderError as exc:
        raise InputError(str(exc)) from exc
    command = " ".join(["hil busload --compare", *map(str, args.compare), f"-b {bitrate}"]
                       + ([f"--frame-length {args.frame_length}"]
                          if args.frame_length != "exact" else [])
                       + ([f"--duration {args.duration:g}"] if args.duration else []))
    print(render_compare_markdown(doc, command=command))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(doc, indent=1) + "\n")
    if args.out is not None:
        md = write_compare_page(doc, args.out, plots=not args.no_plots, command=command)
        print(f"report written to {md}", file=sys.stderr)
    return 0


def _run_live(args: argparse.Namespace) -> int:
    from hil.busload.listener import BusLoadListener
    from hil.busload.meter import BusLoadMeter
    from hil.common.bus import create_bus, resolve_bus_config
    from hil.common.process import StopFlag

    if args.duration is not None and args.duration > cliargs.MAX_DURATION_S:
        raise UsageError(f"--duration of --live: must be in (0, {cliargs.MAX_DURATION_S:.0f}] s, "
                         f"got {args.duration:g}")
    windows = tuple(sorted({0.1, 1.0, float(args.window)}))
    config = resolve_bus_config(args, default_interface=LIVE_INTERFACE)  # BusConfigError: exit 2
    bitrate = int(config.get("bitrate") or DEFAULT_BITRATE)
    bus = create_bus(config)
    channel = config.get("channel")
    meter = BusLoadMeter(bitrate, windows=windows, mode=args.frame_length)
    sink = args.jsonl.open("a") if args.jsonl is not None else None

    def on_window(summary: dict) -> None:
        if sink is not None:
            sink.write(json.dumps(summary) + "\n")
            sink.flush()
        if summary["window_s"] == args.window:
            print(f"{summary['start_s']:.3f} {channel}@{bitrate} "
                  f"frames {summary['frames']:6d} bits {summary['bits']:8d} "
                  f"load {100 * summary['load']:6.2f} % dropped {summary['listener_dropped']}"
                  f"{' (partial)' if summary['partial'] else ''}", flush=True)

    stop = StopFlag()
    listener = BusLoadListener(bus, meter, on_window=on_window).start()
    end = None if args.duration is None else time.monotonic() + args.duration
    try:
        while not stop() and not listener.failed and (end is None or time.monotonic() < end):
            time.sleep(0.05)
    finally:
        stats = listener.stop()
        bus.shutdown()
        if sink is not None:
            sink.close()
    print(json.dumps(stats), file=sys.stderr)
    if listener.failed:
        raise InputError(f"bus error: {stats['error']}")
    return 0
