"""``hil run``: the HIL run: plant emulator, controller and bus recorder on CAN.

    hil run --scenario round --controller et-acc --out runs/round

Default (``--interface virtual``, or nothing configured): the embedded run:
plant, controller and recorder on python-can's in-process ``virtual`` bus,
stepped in order every 1 ms on one simulated clock (no hardware, no root,
a 50 s scenario in seconds; ``--realtime`` paces it at 1x wall time;
``--threads``: plant and controller threads on their own monotonic clocks).
On SocketCAN (``--interface socketcan --channel vcan0``): ``hil record``,
``hil plant`` and ``hil controller`` as separate processes, each on its own
monotonic clock with absolute deadlines (``--time-scale`` < 1 in slow VMs).
Any other bus carries commands only with ``--arm``.

Writes the run folder DIR (see hil/runner.py): bus.log, samples.csv,
triggers.csv, metrics.json (the keys of ``hil sim``), the figures, and the
per-process summaries (frames sent per ID, rejections, timing).
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Any, Callable

from hil.runner import RunContext, RunPart

logger = logging.getLogger(__name__)

# ---- hook points for the other components (each is a small edit here) -------------------
#: extra parts of a run, started after the recorder and before the plant:
#: ``make_part(ctx: RunContext) -> RunPart | None``. Embedded runs call
#: ``part.poll(now)`` every plant step; every run calls ``part.stop()`` at the
#: end. A multi-process part can wrap its process in ``hil.runner.ProcessPart``.
#: A part may set ``ctx.sink`` (embedded) to receive the controller's telemetry.
EXTRA_PARTS: list[Callable[[RunContext], RunPart | None]] = []
#: called with the finished run folder (after metrics.json and the plots):
#: ``hook(run_dir: Path, run_info: dict) -> None`` (e.g. the bus-load report)
RUN_FOLDER_POSTPROCESS: list[Callable[[Path, dict[str, Any]], None]] = []


def add_parser(subparsers) -> argparse.ArgumentParser:
    from hil.procutil import HelpFormatter
    from controller_app.law import CONTROLLER_NAMES
    from hil.cmd_controller import add_limit_arguments
    from hil_common.bus import add_bus_arguments
    from telemetry_bridge.runpart import add_run_arguments

    parser = subparsers.add_parser(
        "run", help="HIL run: plant + controller + recorder on CAN, writes a run folder",
        description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--scenario", default="round",
                        help="round | sudden | sudden-smooth | FILE.csv")
    parser.add_argument("--controller", default="et-acc", choices=CONTROLLER_NAMES,
                        help="control law")
    parser.add_argument("--out", type=Path, default=Path("runs/hil"), help="run folder")
    parser.add_argument("--trigger-mode", choices=("event", "periodic"), default=None,
                        help="periodic = both commands every sample (time-triggered baseline); "
                             "default: the controller's (event for et-acc/et-dac, periodic "
                             "for rdc)")
    parser.add_argument("--duration", type=float, default=None,
                        help="scenario time [s] (default: the scenario's)")
    parser.add_argument("--time-scale", type=float, default=1.0,
                        help="multi-process runs: simulated seconds per wall second")
    pace = parser.add_mutually_exclusive_group()
    pace.add_argument("--realtime", dest="realtime", action="store_true",
                      help="embedded run paced at 1x wall time")
    pace.add_argument("--fast", dest="realtime", action="store_false",
                      help="embedded run on the simulated clock, as fast as possible")
    pace.add_argument("--threads", action="store_true",
                      help="virtual bus: plant and controller as threads, each on its own "
                           "monotonic clock at 1x (the real-time loops without SocketCAN)")
    parser.set_defaults(realtime=False)
    parser.add_argument("--arm", action="store_true",
                        help="allow command frames on a bus that is not virtual/vcan*")
    parser.add_argument("--log-format", choices=("log", "blf", "asc", "mf4"), default="log",
                        help="bus log format: candump .log, BLF, ASC or MF4 (ASAM MDF 4, "
                             "needs asammdf); all read by LogReader")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="controller parameter override (repeatable)")
    parser.add_argument("--heartbeat-period", type=float, default=None,
                        help="controller heartbeat period [s] (default: the DBC's)")
    parser.add_argument("--heartbeat-bcm", action="store_true",
                        help="processes mode: the controller sends its heartbeat with "
                             "send_periodic (the kernel's broadcast manager on socketcan)")
    parser.add_argument("--state-timeout", type=float, default=None,
                        help="controller: no state sample for this long is a fault [s] "
                             "(default 0.05; simulated seconds under --time-scale)")
    parser.add_argument("--rt-priority", type=int, default=0,
                        help="threads/processes: plant and controller loops under SCHED_FIFO "
                             "at this priority (needs root; 0 = default scheduler)")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNGs")
    parser.add_argument("--compare-periodic", action="store_true",
                        help="also run the time-triggered baseline (same scenario and law, "
                             "both commands every sample) into DIR/periodic/ and write the "
                             "bus-load comparison into DIR/busload.md")
    parser.add_argument("--no-busload", action="store_true",
                        help="skip the bus-load report (DIR/busload.md, busload.json, PNGs)")
    parser.add_argument("--mcap", type=Path, default=None, metavar="FILE",
                        help="also write the run as an MCAP file for Foxglove (hil export)")
    add_bus_arguments(parser)
    add_limit_arguments(parser)
    add_run_arguments(parser)  # --zenoh (off by default), --prefix/--vehicle, session options
    parser.set_defaults(func=run)
    return parser


class _Progress:
    def __init__(self, label: str) -> None:
        self.label = label

    def __call__(self, t_s: float, duration_s: float) -> None:
        percent = 100.0 * t_s / duration_s if duration_s > 0 else 100.0
        print(f"{self.label}: t = {t_s:6.1f} / {duration_s:.0f} s ({percent:3.0f} %)",
              file=sys.stderr, flush=True)


#: bitrate of the bus-load report when the bus has none configured (virtual) [bit/s]
DEFAULT_REPORT_BITRATE = 500_000


def run(args: argparse.Namespace) -> int:
    """The run (and with ``--compare-periodic`` its baseline), then the bus-load report."""
    status = _run_once(args, args.out, args.trigger_mode)
    if status in (2, 3):  # bad configuration / arming refused: nothing ran
        return status
    if args.mcap is not None:  # the run folder is final here (metrics, run.json)
        from viewers.mcap_export import export_run
        status = max(status, export_run(args.out, args.mcap, prefix=args.prefix,
                                        vehicle=args.vehicle, label="hil run"))
    compare_dir = None
    if args.compare_periodic:
        compare_dir = args.out / "periodic"
        print(f"hil run: time-triggered baseline into {compare_dir}/", file=sys.stderr)
        status = max(status, _run_once(args, compare_dir, "periodic"))
    if not args.no_busload:
        status = max(status, _busload_report(args, compare_dir))
    return status


def _busload_report(args: argparse.Namespace, compare_dir: Path | None) -> int:
    from busload.report import write_run_report
    from hil_common.bus import resolve_bus_config

    bitrate = resolve_bus_config(args, default_interface="virtual").get("bitrate") \
        or DEFAULT_REPORT_BITRATE
    try:
        report = write_run_report(args.out, int(bitrate), compare_dir=compare_dir,
                                  plots=not args.no_plots)
    except (OSError, ValueError) as exc:
        print(f"hil run: bus-load report failed: {exc}", file=sys.stderr)
        return 1
    print(f"bus-load report at {int(bitrate)} bit/s: {report}")
    return 0


def _run_once(args: argparse.Namespace, out: Path, trigger_mode: str | None) -> int:
    from controller_app.safety import ArmingRefused, check_arming
    from hil.cmd_controller import limit_argv, limits_from_args, parse_overrides
    from hil.runner import finalize_run, run_embedded, run_processes, run_threads
    from hil_common.bus import BusConfigError, is_test_bus, resolve_bus_config
    from telemetry_bridge.runpart import parts_from_args, zenoh_argv

    try:
        bus_config = resolve_bus_config(args, default_interface="virtual")
        check_arming(bus_config.get("interface"), bus_config.get("channel"), args.arm)
        limits = limits_from_args(args, is_test_bus(bus_config.get("interface"),
                                                    bus_config.get("channel")))
        overrides = parse_overrides(args.param)
    except ArmingRefused as exc:
        print(f"hil run: {exc}", file=sys.stderr)
        return 3
    except (BusConfigError, ValueError) as exc:
        print(f"hil run: {exc}", file=sys.stderr)
        return 2
    log_name = f"bus.{args.log_format}"
    parts = EXTRA_PARTS + parts_from_args(args)  # the Zenoh bridge + sink with --zenoh
    try:
        if bus_config["interface"] == "virtual" and args.threads:
            info = run_threads(
                scenario_name=args.scenario, controller_name=args.controller, run_dir=out,
                trigger_mode=trigger_mode, duration_s=args.duration, log_name=log_name,
                limits=limits, controller_overrides=overrides,
                state_timeout_s=args.state_timeout, rt_priority=args.rt_priority)
        elif bus_config["interface"] == "virtual":
            info = run_embedded(
                scenario_name=args.scenario, controller_name=args.controller, run_dir=out,
                trigger_mode=trigger_mode, duration_s=args.duration,
                realtime=args.realtime, log_name=log_name, controller_overrides=overrides,
                limits=limits, heartbeat_period_s=args.heartbeat_period, parts=parts,
                state_timeout_s=args.state_timeout,
                progress=_Progress("hil run (embedded)"))
        else:
            extra = [f"--param={item}" for item in args.param] + limit_argv(args)
            extra += zenoh_argv(args)  # the controller process opens its own Zenoh sink
            if args.rt_priority:
                extra += ["--rt-priority", str(args.rt_priority)]
            if args.heartbeat_bcm:
                extra += ["--heartbeat-bcm"]
            if args.state_timeout is not None:
                extra += ["--state-timeout", repr(args.state_timeout)]
            info = run_processes(
                scenario_name=args.scenario, controller_name=args.controller, run_dir=out,
                bus_config=bus_config, trigger_mode=trigger_mode,
                duration_s=args.duration, time_scale=args.time_scale, arm=args.arm,
                log_name=log_name, extra_controller_args=extra, parts=parts,
                progress=_Progress("hil run (processes)"),
                heartbeat_period_s=args.heartbeat_period, rt_priority=args.rt_priority)
    except (RuntimeError, OSError, ValueError) as exc:
        print(f"hil run: {exc}", file=sys.stderr)
        return 1
    metrics = finalize_run(out, info, plots=not args.no_plots, hooks=RUN_FOLDER_POSTPROCESS)
    controller = json.loads((out / "controller_summary.json").read_text())
    plant = json.loads((out / "plant_summary.json").read_text())
    keys = ("mte_le_m", "mte_psi_rad", "mci_t_n", "mci_delta_rad", "tst_t", "tst_delta")
    print("metrics: " + ", ".join(f"{k}={metrics.get(k)}" for k in keys if k in metrics))
    print(f"frames sent: controller {controller['frames_sent']}, plant {plant['frames_sent']}; "
          f"plant rejected {plant['rejected_total']}; controller fault {controller['fault']}")
    print(f"wrote {out}/ ({log_name}, samples.csv, triggers.csv, metrics.json, summaries"
          f"{'' if args.no_plots else ', PNGs'}) in {info['wall_s']:.1f} s wall")
    return 0 if controller["fault"] is None else 1
