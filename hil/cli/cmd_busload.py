"""``hil busload``: bus load of CAN logs, a comparison of two runs, or a live bus.

    hil busload run/bus.log --bitrate 500000 --json load.json
    hil busload event/bus.log periodic/bus.log --out report/ --labels event,periodic
    hil busload --compare runs/r runs/r/et-acc-smooth runs/r/periodic --out runs/r
    hil busload --listen vcan0 --interface socketcan --seconds 10 --jsonl load.jsonl
    hil busload run/bus.log --canbusload canbusload.txt     # cross-check with can-utils

Logs: any format python-can's ``can.LogReader`` reads (candump .log, .asc,
.blf, ...). Frame lengths: ``exact`` (real stuff bits and CRC, as
``canbusload -e``), ``worst`` (55+10n / 80+10n) or ``nostuff`` (47+8n / 67+8n).
Load = bits / (bitrate x duration); duration = last minus first timestamp of
the log unless ``--duration``. The listener only receives, never sends.
``--compare`` takes ``hil run`` folders (any number) and writes one page,
busload_compare.md/.json/.png: per run the law and trigger mode (its run.json),
frames, bits and loads per message class, the savings against the first
periodic run, and TST, MTE and the δ chatter of its metrics.json.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from hil.common import cliargs

#: longest explicit --duration of a log [s]: a log may span years; 1e9 s is ~32 years
MAX_LOG_DURATION_S = 1.0e9


def add_parser(subparsers) -> argparse.ArgumentParser:
    from hil.cli.procutil import HelpFormatter

    parser = subparsers.add_parser(
        "busload", help="bus load per message class/ID from logs (one run or a comparison), "
        "N run folders on one page, or live",
        description=__doc__.replace("``", ""), formatter_class=HelpFormatter)
    parser.add_argument("logs", nargs="*", type=Path, metavar="LOG",
                        help="one log (analysis) or two logs (the first compared against the second)")
    parser.add_argument("--bitrate", type=cliargs.bitrate, default=500_000,
                        help="bus bitrate [bit/s], 1 to 1000000")
    parser.add_argument("--mode", choices=("exact", "worst", "nostuff"), default="exact",
                        help="frame length model")
    parser.add_argument("--duration", type=cliargs.duration(MAX_LOG_DURATION_S), default=None,
                        help="duration for mean loads [s], > 0; by default the last minus the "
                        "first timestamp")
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
    parser.add_argument("--interface-name", default=None, metavar="NAME",
                        help="analyse only the frames of this interface/channel in the log "
                        "(a log of several buses is otherwise analysed as one bus)")
    parser.add_argument("--canbusload", type=cliargs.readable_file, default=None, metavar="FILE",
                        help="compare LOG's 1 s windows with this canbusload -e output")
    live = parser.add_argument_group("live listener")
    live.add_argument("--listen", metavar="CHANNEL", default=None,
                      help="listen on this bus channel instead of reading logs (e.g. vcan0)")
    live.add_argument("--interface", default="socketcan", help="python-can interface")
    live.add_argument("--seconds", type=cliargs.duration(), default=None,
                      help="stop after this many seconds, at most 1e6 (default: until Ctrl-C)")
    live.add_argument("--window", type=cliargs.number(0.01, 3600.0, unit="s"), default=1.0,
                      help="window [s] printed, 0.01 to 3600 (100 ms and 1 s are always "
                      "measured)")
    live.add_argument("--jsonl", type=cliargs.writable_file, default=None, metavar="FILE",
                      help="append every window summary as one JSON line")
    parser.set_defaults(func=run)
    return parser


def _fail(message: str, code: int = 1) -> int:
    print(f"hil busload: {message}", file=sys.stderr)
    return code


def run(args: argparse.Namespace) -> int:
    """The analysis; a bad log or an unwritable output is one line on stderr
    (exit 1), a truncated log is reported as truncated."""
    try:
        return _run(args)
    except OSError as exc:  # an output that cannot be written after all (disk full, ...)
        where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
        return _fail(f"cannot write{where}: {exc.strerror or exc}")


def _run(args: argparse.Namespace) -> int:
    if args.compare is not None:
        if args.logs or args.listen is not None or args.canbusload is not None:
            return _fail("--compare takes run folders: not with LOG files, --listen or "
                         "--canbusload", 2)
        return _run_compare(args)
    if args.listen is not None:
        if args.logs:
            return _fail("give either LOG files or --listen, not both", 2)
        return _run_live(args)
    if not args.logs:
        return _fail("give one or two LOG files, --compare RUN_DIR..., or --listen CHANNEL", 2)
    if len(args.logs) > 2:
        return _fail(f"at most two logs (got {len(args.logs)})", 2)
    return _run_offline(args)


def _run_offline(args: argparse.Namespace) -> int:
    from hil.common.framelen import FrameLengthError
    from hil.busload.logfile import LogFileError
    from hil.busload.offline import analyse, compare, load_frames
    from hil.busload.report import (BUS_LOG_NAMES, render_markdown, report_json,
                                    run_transmissions, write_report)

    labels = [s.strip() for s in args.labels.split(",") if s.strip()]
    while len(labels) < len(args.logs):
        labels.append(f"run{len(labels) + 1}")
    analyses = []
    tables = []
    for path in args.logs:
        try:
            table = load_frames(path, interface=args.interface_name)
            tables.append(table)
            analysis = analyse(table, args.bitrate, mode=args.mode, duration_s=args.duration)
            if path.name in BUS_LOG_NAMES:  # a run folder's link log: TST from its triggers.csv
                analysis.with_run(*run_transmissions(path.parent))
            analyses.append(analysis)
        except FileNotFoundError as exc:
            return _fail(str(exc))
        except LogFileError as exc:  # truncated, damaged, or not a log: names the file
            return _fail(str(exc))
        except (FrameLengthError, ValueError) as exc:
            text = str(exc)
            return _fail(text if text.startswith(str(path)) else f"{path}: {text}")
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
        from hil.busload.canbusload import (CanbusloadFormatError, compare_log_with_canbusload,
                                        format_comparison)
        try:
            text = args.canbusload.read_text(errors="replace")
            # canbusload's seconds start when it started: our windows are re-phased to them
            report = compare_log_with_canbusload(text, tables[0], bitrate=args.bitrate)
        except (OSError, CanbusloadFormatError) as exc:
            return _fail(f"{args.canbusload}: {exc}")
        print(format_comparison(report))
        return 0 if report["within_tolerance"] else 3
    return 0


def _run_compare(args: argparse.Namespace) -> int:
    """N run folders on one page: printed, and written with --out / --json."""
    from hil.busload.report import (RunFolderError, compare_runs, render_compare_markdown,
                                write_compare_page)

    try:
        doc = compare_runs(args.compare, args.bitrate, mode=args.mode, duration_s=args.duration)
    except RunFolderError as exc:
        return _fail(str(exc))
    command = " ".join(["hil busload --compare", *map(str, args.compare),
                        f"--bitrate {args.bitrate}"]
                       + ([f"--mode {args.mode}"] if args.mode != "exact" else [])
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
    from hil.common.process import StopFlag
    from hil.common.bus import BusConfigError, create_bus

    windows = tuple(sorted({0.1, 1.0, float(args.window)}))
    try:
        bus = create_bus({"interface": args.interface, "channel": args.listen})
    except BusConfigError as exc:
        return _fail(str(exc), 2)
    meter = BusLoadMeter(args.bitrate, windows=windows, mode=args.mode)
    sink = args.jsonl.open("a") if args.jsonl is not None else None

    def on_window(summary: dict) -> None:
        if sink is not None:
            sink.write(json.dumps(summary) + "\n")
            sink.flush()
        if summary["window_s"] == args.window:
            print(f"{summary['start_s']:.3f} {args.listen}@{args.bitrate} "
                  f"frames {summary['frames']:6d} bits {summary['bits']:8d} "
                  f"load {100 * summary['load']:6.2f} % dropped {summary['listener_dropped']}"
                  f"{' (partial)' if summary['partial'] else ''}", flush=True)

    stop = StopFlag()
    listener = BusLoadListener(bus, meter, on_window=on_window).start()
    end = None if args.seconds is None else time.monotonic() + args.seconds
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
        return _fail(f"bus error: {stats['error']}")
    return 0
