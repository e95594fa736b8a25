"""``hil run``: the HIL run: plant emulator, controller and bus recorder on CAN.

    hil run --scenario round --controller et-acc --out runs/round

Default (``--interface virtual``, or nothing configured): the embedded run:
plant, controller and recorder on python-can's in-process ``virtual`` bus,
stepped in order every 1 ms on one simulated clock (no hardware, no root,
a 50 s scenario in seconds; ``--realtime`` paces it at 1x wall time;
``--threads``: plant and controller threads on their own monotonic clocks).
On SocketCAN (``--interface socketcan --channel vcan0``): ``hil record``,
``hil plant`` and ``hil controller`` as separate processes, each on its own
monotonic clock with absolute deadlines (``--time-scale`` < 1 in slow VMs),
each given its configuration file in the run folder. On a host without the
kernel's CAN the same processes run on python-can's udp_multicast bus inside a
private network namespace (never on the host's network):

    hil run --netns --interface udp_multicast --rt-priority 50 --mlock --out runs/mc

Any other bus carries commands only with ``--arm``.

With ``--car NAME`` (an opendbc platform: TESLA_MODEL_3, FORD_ESCAPE_MK4) the
whole chain: controller →(event-triggered, the project's DBC)→ vehicle gateway
→(the car's DBC, periodic)→ car emulator. Embedded on virtual buses by
default; on SocketCAN as processes, the link on --channel and the car on
--car-channel (and --adas-channel for a car with a stock-ADAS bus):

    hil run --car TESLA_MODEL_3 --scenario round-smooth --out runs/tesla
    hil run --car TESLA_MODEL_3 -i socketcan -c vcan0 \\
            --car-interface socketcan --car-channel vcan1 --adas-channel vcan2 --out runs/t

With ``--compare-with LAW[,LAW]`` the same run with each other law into DIR/LAW/
(same options, scenario, car and trigger mode), and one page comparing them all
(with ``--compare-periodic`` the baseline too): DIR/busload_compare.md/.json/.png
(link frames and bits, tracking indices, the verdict, a car port's clamps, δ
chatter) and DIR/compare_tracking.png (paths and path-frame errors overlaid):

    hil run --scenario round --compare-with et-acc-smooth --compare-periodic --out runs/r
    hil run --car TESLA_MODEL_3 --scenario lane-change --compare-with et-acc-smooth,rdc --out runs/lc

Writes the run folder DIR (see hil/common/runfolder.py): bus.log, samples.csv,
triggers.csv, metrics.json (the keys of ``hil sim``, the path-frame indices,
the divergence verdict), the figures, and the per-process summaries (frames
sent per ID, rejections, timing); with --car also truth.csv, car_commands.csv
and the car segment's figures (car_path/car_commands/car_errors.png).

Exit status: 0 the run kept its path and nothing faulted; 1 a controller fault,
or the vehicle lost the path (L_e above 10 m for 3 s: diverged_at_s in
metrics.json, a WARNING "diverged"); 2 bad options; 3 arming refused; 130 a
signal stopped it. With --compare-with / --compare-periodic: the worst of the runs.
"""  # noqa: E501 - a help example stays one command line
from __future__ import annotations

import argparse
import json
import logging
import shutil
import sys
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)


def add_parser(subparsers) -> argparse.ArgumentParser:
    from controller_app.law import CONTROLLER_NAMES
    from controller_app.law.reference import scenario_choices
    from hil.cli.procutil import HelpFormatter, scenario
    from hil.common import cliargs
    from hil.common.bus import add_bus_arguments, add_named_bus_arguments
    from hil.runner.cli import add_fault_arguments, add_limit_arguments, add_loop_arguments
    from hil.telemetry.runpart import add_run_arguments
    from hil.vehicle.cars import PROFILES

    parser = subparsers.add_parser(
        "run", help="HIL run: plant + controller + recorder on CAN, writes a run folder",
        description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--scenario", default="round", type=scenario,
                        help=scenario_choices())
    parser.add_argument("--controller", default="et-acc", choices=CONTROLLER_NAMES,
                        help="control law")
    parser.add_argument("--out", type=cliargs.writable_dir, default=Path("runs/hil"),
                        help="run folder (refused if it already holds a run, unless --force)")
    parser.add_argument("--force", action="store_true",
                        help="replace the run already in --out (its files are removed first)")
    parser.add_argument("--trigger-mode", choices=("event", "periodic"), default=None,
                        help="periodic = both commands every sample (time-triggered baseline); "
                             "by default the controller's own (event for et-acc/et-dac/"
                             "et-acc-smooth/et-acc-car, periodic for rdc/stanley)")
    parser.add_argument("--duration", type=cliargs.duration(), default=None,
                        help="scenario time [s], at most 1e6; by default the scenario's")
    parser.add_argument("--time-scale", type=cliargs.number(0.01, 1.0), default=1.0,
                        help="multi-process runs: simulated seconds per wall second")
    parser.add_argument("--ready-timeout", type=cliargs.positive(3600.0, "s"), default=60.0,
                        help="multi-process runs: how long each node may take to start [s] "
                             "(a slow VM imports for a minute)")
    parser.add_argument("--spawn", choices=("fork", "exec"), default=None,
                        help="multi-process runs: each node forked from this process once it "
                             "has imported what the nodes import (no interpreter start, no "
                             "repeated imports), or a new interpreter (exec); by default fork "
                             "where the OS has it")
    pace = parser.add_mutually_exclusive_group()
    pace.add_argument("--realtime", dest="realtime", action="store_true",
                      help="embedded run paced at 1x wall time")
    pace.add_argument("--fast", dest="realtime", action="store_false",
                      help="embedded run on the simulated clock, as fast as possible (default)")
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
                        type=cliargs.override,
                        help="controller parameter override (repeatable)")
    parser.add_argument("--plant-param", action="append", default=[], metavar="NAME=VALUE",
                        type=cliargs.override,
                        help="plant parameter (repeatable), the law unchanged: a model (5) "
                             "field (VehicleParams, e.g. mass_kg=1776) or the steering "
                             "actuator's rate limit (steering_rate_limit_radps=0.35 rad/s of "
                             "road wheel); embedded and processes runs")
    parser.add_argument("--heartbeat-period", type=cliargs.positive(1.0, "s"), default=None,
                        help="controller heartbeat period [s]; by default the DBC's")
    parser.add_argument("--heartbeat-bcm", action="store_true",
                        help="processes mode: the controller sends its heartbeat with "
                             "send_periodic (the kernel's broadcast manager on socketcan)")
    parser.add_argument("--state-timeout", type=cliargs.positive(1.0, "s"), default=None,
                        help="controller: no state sample for this long is a fault [s] "
                             "(default 0.05; simulated seconds under --time-scale)")
    parser.add_argument("--netns", action="store_true",
                        help="run in a private network namespace of its own (only lo, up, "
                             "with a multicast route; root, or a user namespace): where "
                             "--interface udp_multicast carries the frames between the node "
                             "processes on a host without the kernel's CAN")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNGs")
    parser.add_argument("--compare-periodic", action="store_true",
                        help="also run the time-triggered baseline (same scenario and law, "
                             "both commands every sample) into DIR/periodic/ and write the "
                             "bus-load comparison into DIR/busload.md")
    parser.add_argument("--compare-with", nargs="+", action=_ExtendLaws, default=[],
                        type=_law_names(CONTROLLER_NAMES), metavar="LAW[,LAW]",
                        help="also run these laws (same scenario, car, options and trigger "
                             "mode) into DIR/LAW/ and write one page comparing every run: "
                             "DIR/busload_compare.md (tracking indices, link frames and bits, "
                             "car port clamps, δ chatter) and compare_tracking.png; names "
                             f"separated by spaces or commas, of {', '.join(CONTROLLER_NAMES)}")
    parser.add_argument("--no-busload", action="store_true",
                        help="skip the bus-load report (DIR/busload.md, busload.json, PNGs)")
    parser.add_argument("--mcap", type=cliargs.output_file(".mcap"), default=None,
                        metavar="FILE.mcap",
                        help="also write the run as an MCAP file for Foxglove (hil export); "
                             "checked before the run, an existing file only with --force")
    parser.add_argument("--car", default=None, choices=sorted(PROFILES),
                        help="the chain: the vehicle gateway and a car emulator of this "
                             "opendbc platform in the plant's place")
    parser.add_argument("--ins", type=cliargs.ins_noise, default=None,
                        metavar="POS_M,HEADING_RAD",
                        help="the embedded chain (--car): an INS on the emulated car, its "
                             "fixes (the truth plus Gaussian errors of these 1σ, e.g. "
                             "0.01,0.003 for RTK with two antennas) every car-side cycle, "
                             "fused by the pose estimator (docs/vehicle.md)")
    add_bus_arguments(parser)
    add_named_bus_arguments(parser, "car", "the car's bus, with --car on SocketCAN (opendbc "
                            "bus 0; the stock-ADAS side, bus 2, on --adas-channel)",
                            extra_channels=("adas",))
    add_loop_arguments(parser, controller_cpus=True)
    add_limit_arguments(parser)
    add_fault_arguments(parser, run=True)
    from hil.runner.cli import add_secoc_arguments

    add_secoc_arguments(parser, run=True)
    # --zenoh (off by default), --prefix/--vehicle, session options, --car-bus-hz
    add_run_arguments(parser, car_side=True)
    parser.set_defaults(func=run)
    return parser


def _law_names(known: tuple[str, ...]):
    """``--compare-with``'s type: one name or several separated by commas, each
    a known law (argparse's "invalid choice" otherwise)."""
    def law_names(text: str) -> list[str]:
        names = [name.strip() for name in text.split(",")]
        for name in names:
            if name not in known:
                raise argparse.ArgumentTypeError(
                    f"invalid choice: {name!r} (choose from {', '.join(map(repr, known))})")
        return names

    law_names.__name__ = "law"
    return law_names


class _ExtendLaws(argparse.Action):
    """Every ``--compare-with`` value (each a list of names) into one flat list."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        names = list(getattr(namespace, self.dest) or [])
        for value in values:
            names.extend(value)
        setattr(namespace, self.dest, names)


class _Progress:
    def __init__(self, label: str) -> None:
        self.label = label

    def __call__(self, t_s: float, duration_s: float) -> None:
        percent = 100.0 * t_s / duration_s if duration_s > 0 else 100.0
        print(f"{self.label}: t = {t_s:6.1f} / {duration_s:.0f} s ({percent:3.0f} %)",
              file=sys.stderr, flush=True)


#: bitrate of the bus-load report when the bus has none configured (virtual) [bit/s]
DEFAULT_REPORT_BITRATE = 500_000
#: what a run writes into its folder (removed by --force before a new run)
RUN_FILE_PATTERNS = ("bus.*", "car_bus.*", "adas_bus.*", "*.csv", "*.json", "*.png", "busload.md",
                     "busload_compare.md", "car_busload.md", "*.stderr.log",
                     "ready.*")


def _clear_run(out: Path) -> None:
    for pattern in RUN_FILE_PATTERNS:
        for path in out.glob(pattern):
            if path.is_file():
                path.unlink()
    if (out / "periodic").is_dir():
        shutil.rmtree(out / "periodic")
    from controller_app.law import CONTROLLER_NAMES
    from hil.common.runfolder import holds_a_run

    for law in CONTROLLER_NAMES:  # the runs of --compare-with
        if holds_a_run(out / law):
            shutil.rmtree(out / law)


def run(args: argparse.Namespace) -> int:
    """The run (and with ``--compare-periodic`` its baseline), then the bus-load report."""
    from hil.common.cliargs import refuse_existing
    from hil.common.process import StopFlag
    from hil.common.runfolder import folder_kind, holds_a_run

    refused = _check_compare_with(args) or refuse_existing(args.mcap, args.force, "--mcap")
    kind = folder_kind(args.out)
    if kind not in (None, "hil run"):
        refused = (f"{args.out} holds a {kind} folder, not a hil run: choose another --out "
                   "(nothing there is replaced)")
    if args.compare_periodic and folder_kind(args.out / "periodic") and not args.force:
        refused = refused or (f"{args.out / 'periodic'} already holds a run; choose another "
                              "--out or pass --force to replace it")
    if refused:
        print(f"hil run: {refused}", file=sys.stderr)
        return 2
    failed = enter_netns(args, "hil run")
    if failed is not None:
        return failed
    if holds_a_run(args.out):
        if not args.force:
            print(f"hil run: {args.out} already holds a run; choose another --out or pass "
                  "--force to replace it", file=sys.stderr)
            return 2
        _clear_run(args.out)
    stop = StopFlag()
    status = _run_once(args, args.out, args.trigger_mode, stop)
    if status in (2, 3):  # bad configuration / arming refused: nothing ran
        return status
    if args.mcap is not None:  # the run folder is final here (metrics, run.json)
        from hil.viewers.mcap_export import export_run
        status = max(status, export_run(args.out, args.mcap, prefix=args.prefix,
                                        vehicle=args.vehicle, label="hil run"))
    other_dirs = []
    for law in args.compare_with:
        if stop():
            break
        print(f"hil run: {law} into {args.out / law}/", file=sys.stderr)
        other_dirs.append(args.out / law)
        status = max(status, _run_once(argparse.Namespace(**{**vars(args), "controller": law}),
                                       args.out / law, args.trigger_mode, stop))
    compare_dir = None
    if args.compare_periodic and not stop():
        compare_dir = args.out / "periodic"
        print(f"hil run: time-triggered baseline into {compare_dir}/", file=sys.stderr)
        status = max(status, _run_once(args, compare_dir, "periodic", stop))
    if not args.no_busload:
        status = max(status, _busload_report(args, compare_dir))
    if args.compare_with and not args.no_busload:
        status = max(status, _compare_report(args, [args.out, *other_dirs]
                                             + ([compare_dir] if compare_dir else [])))
    _print_closing_table(args, compare_dir)
    if stop():
        # a signal during the reports or the other runs: every folder written says so
        from hil.runner.finalize import mark_interrupted

        for folder in [args.out, *other_dirs] + ([compare_dir] if compare_dir else []):
            mark_interrupted(folder, "post-processing")
        print(f"hil run: interrupted by signal {stop.signal}; the run folder is complete up "
              "to the stop", file=sys.stderr)
        return 130
    return status


def _print_closing_table(args: argparse.Namespace, compare_dir: Path | None) -> None:
    """The run's indices (4 significant digits) and its saving against periodic."""
    from hil.runner.summary import closing_table

    def read(path: Path) -> dict | None:
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError):
            return None

    metrics = read(args.out / "metrics.json")
    if not metrics or "error" in metrics:
        return
    periodic = read(compare_dir / "metrics.json") if compare_dir is not None else None
    label = f"{args.controller} ({metrics.get('run', {}).get('trigger_mode') or 'event'})"
    print(f"summary of {args.out}/ (metrics.json, busload.json; TST: the law's transmissions):")
    print("\n".join("  " + line for line in closing_table(
        metrics, read(args.out / "busload.json"), periodic, label)))


def _busload_report(args: argparse.Namespace, compare_dir: Path | None) -> int:
    from hil.busload.report import write_run_report
    from hil.common.bus import resolve_bus_config

    bitrate = resolve_bus_config(args, default_interface="virtual").get("bitrate") \
        or DEFAULT_REPORT_BITRATE
    try:
        report = write_run_report(args.out, int(bitrate), compare_dir=compare_dir,
                                  plots=not args.no_plots)
    except (OSError, ValueError) as exc:
        print(f"hil run: bus-load report failed: {exc}", file=sys.stderr)
        return 1
    print(f"bus-load report at {int(bitrate)} bit/s: {report}")
    if args.car:
        return _car_bus_report(args)
    return 0


def _check_compare_with(args: argparse.Namespace) -> str | None:
    """Why --compare-with cannot run (before anything runs), or None."""
    from hil.common.runfolder import holds_a_run

    if not args.compare_with:
        return None
    seen = set()
    for law in args.compare_with:
        if law == args.controller:
            return f"--compare-with {law}: that is the run's own --controller"
        if law in seen:
            return f"--compare-with {law}: given twice"
        seen.add(law)
        if holds_a_run(args.out / law) and not args.force:
            return (f"{args.out / law} already holds a run; choose another --out or pass "
                    "--force to replace it")
    return None


def _compare_report(args: argparse.Namespace, run_dirs: list[Path]) -> int:
    """DIR/busload_compare.md: every run of this command on one page."""
    from hil.busload.report import RunFolderError, write_compare_report
    from hil.common.bus import resolve_bus_config

    bitrate = resolve_bus_config(args, default_interface="virtual").get("bitrate") \
        or DEFAULT_REPORT_BITRATE
    command = " ".join(["hil run"] + (["--car", args.car] if args.car else [])
                       + ["--scenario", str(args.scenario), "--controller",
                          args.controller, "--compare-with", *args.compare_with]
                       + (["--trigger-mode", args.trigger_mode] if args.trigger_mode else [])
                       + (["--compare-periodic"] if args.compare_periodic else [])
                       + (["--duration", f"{args.duration:g}"] if args.duration else [])
                       + (["--ins", ",".join(f"{v:g}" for v in args.ins)] if args.ins else [])
                       + ["--out", str(args.out)])
    figures = []
    if not args.no_plots:
        figures.append(_tracking_figure(args, run_dirs))
    try:
        report = write_compare_report(run_dirs, int(bitrate), args.out,
                                      plots=not args.no_plots, command=command,
                                      extra_figures=[f for f in figures if f])
    except (OSError, RunFolderError) as exc:
        print(f"hil run: bus-load comparison failed: {exc}", file=sys.stderr)
        return 1
    print(f"comparison of {len(run_dirs)} runs (bus load, tracking, clamps): {report}")
    return 0


def _tracking_figure(args: argparse.Namespace, run_dirs: list[Path]) -> str | None:
    """DIR/compare_tracking.png: the runs' paths and path-frame errors side by
    side (each against its re-timed reference where it has one); its name."""
    from hil.runner.carplots import COMPARE_TRACKING, plot_compare_tracking
    from hil.runner.finalize import retimed_reference_of

    labels = []
    for run_dir in run_dirs:
        try:
            info = json.loads((run_dir / "run.json").read_text())
            labels.append(f"{info['controller']} ({info['trigger_mode']})")
        except (OSError, ValueError, KeyError):
            labels.append(run_dir.name)
    try:
        retimed = [retimed_reference_of(run_dir)[0] for run_dir in run_dirs]
        return plot_compare_tracking(run_dirs, labels, args.out / COMPARE_TRACKING,
                                     retimed).name
    except (OSError, ValueError, KeyError) as exc:
        print(f"hil run: tracking comparison figure failed: {exc}", file=sys.stderr)
        return None


def _car_bus_report(args: argparse.Namespace) -> int:
    """car_busload.md: what the car buses of a chain carry (per ID, at the car's bitrate)."""
    from hil.busload.report import write_car_bus_report
    from hil.common.runfolder import CAR_LOGS
    from hil.vehicle.cars import get_profile
    from hil.vehicle.dbcview import message_names

    bitrate = args.car_bitrate or DEFAULT_REPORT_BITRATE
    logs = [(f"opendbc bus {number}", args.out / f"{name}.log")
            for number, name in sorted(CAR_LOGS.items()) if (args.out / f"{name}.log").is_file()]
    if not logs:
        return 0
    try:
        report = write_car_bus_report(args.out, int(bitrate), logs,
                                      names=message_names([get_profile(args.car).dbc]),
                                      title=args.car)
    except (OSError, ValueError) as exc:
        print(f"hil run: car bus-load report failed: {exc}", file=sys.stderr)
        return 1
    print(f"car bus-load report at {int(bitrate)} bit/s: {report}")
    return 0


def _options(args: argparse.Namespace, out: Path, trigger_mode: str | None, stop: Any,
             bus_config: dict[str, Any]) -> Any:
    """The run's options (hil.runner.cli.options_from_args: the one table of flags)."""
    from hil.common.bus import is_test_bus
    from hil.runner.cli import limits_from_args, options_from_args
    from hil.telemetry.runpart import parts_from_args

    in_process = bus_config["interface"] == "virtual"
    embedded = in_process and not args.threads
    test_bus = is_test_bus(bus_config.get("interface"), bus_config.get("channel"))
    limits = limits_from_args(args, test_bus)
    return options_from_args(
        args, run_dir=out, trigger_mode=trigger_mode, duration_s=args.duration,
        log_name=f"bus.{args.log_format}", limits=limits,
        engine="threads" if args.threads else None,
        parts=tuple(parts_from_args(args)),  # the Zenoh bridge + sink with --zenoh
        bus_config={} if in_process else bus_config, should_stop=stop,
        controller_fault=None if args.fault is None else str(args.fault),
        plant_fault=None if args.plant_fault is None else str(args.plant_fault),
        car_fault=None if args.car_fault is None else str(args.car_fault),
        **_car_buses(args, embedded), secoc_key=_secoc_key(args, test_bus),
        progress=_Progress("hil run (embedded)" if embedded else "hil run"))


def _secoc_key(args: argparse.Namespace, test_bus: bool) -> Any:
    """The run's SecOC key: --secoc-key-file, $HIL_SECOC_KEY, else (test buses) a
    throw-away key drawn once for this command (the baseline and the compared
    laws use it too); None with --no-secoc."""
    from hil.runner.cli import secoc_key_from_args

    if not hasattr(args, "_secoc_key"):
        key = secoc_key_from_args(args, test_bus=test_bus, throwaway=True)
        if key is not None and args.heartbeat_bcm:
            raise ValueError("--heartbeat-bcm repeats 16 fixed frames: they cannot carry fresh "
                             "SecOC MACs (use the loop's heartbeat, or --no-secoc)")
        args._secoc_key = key
    return args._secoc_key


def _car_buses(args: argparse.Namespace, embedded: bool) -> dict[str, Any]:
    """The chain's car buses (processes); refused without --car or when embedded."""
    from hil.common.bus import BusConfigError, named_bus_config

    given = any(getattr(args, name) for name in (
        "car_interface", "car_channel", "car_bitrate", "adas_channel"))
    if not given:
        return {}
    if args.car is None:
        raise BusConfigError("--car-interface/--car-channel/--adas-channel need --car")
    if embedded:
        raise BusConfigError("the car's buses are for a chain on SocketCAN (with "
                             "--interface socketcan); the embedded chain is on virtual buses")
    buses = {"car_bus_config": named_bus_config(args, "car", default_interface=None)}
    if args.adas_channel:
        buses["adas_bus_config"] = named_bus_config(args, "car", channel=args.adas_channel,
                                                    default_interface=None)
    return buses


def enter_netns(args: argparse.Namespace, command: str) -> int | None:
    """``--netns``: this process (and the nodes it starts) into a private network
    namespace; an exit status when that failed, else None."""
    if not getattr(args, "netns", False):
        return None
    from hil.common.netns import NetnsError, enter_private_network

    try:
        logger.info("%s: %s", command, enter_private_network())
    except NetnsError as exc:
        print(f"{command}: --netns: {exc}", file=sys.stderr)
        return 2
    return None


def _run_once(args: argparse.Namespace, out: Path, trigger_mode: str | None, stop: Any) -> int:
    from hil.common.bus import BusConfigError, resolve_bus_config
    from hil.link.safety import ArmingRefused, check_arming
    from hil.runner.finalize import finalize_run
    from hil.runner.options import OptionRefused
    from hil.runner.run import run as run_engine

    try:
        bus_config = resolve_bus_config(args, default_interface="virtual")
        options = _options(args, out, trigger_mode, stop, bus_config)
        check_arming(bus_config.get("interface"), bus_config.get("channel"), args.arm,
                     authenticated=options.secoc_key is not None)
        info = run_engine(options)
    except ArmingRefused as exc:
        print(f"hil run: {exc}", file=sys.stderr)
        return 3
    except (BusConfigError, OptionRefused) as exc:
        print(f"hil run: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"hil run: {exc}", file=sys.stderr)
        return 2
    except (RuntimeError, OSError) as exc:
        print(f"hil run: {exc}", file=sys.stderr)
        return 1
    metrics = finalize_run(out, info, plots=not args.no_plots)
    controller = json.loads((out / "controller_summary.json").read_text())
    # the vehicle end: the plant emulator, or the gateway of a chain
    vehicle_end = out / ("plant_summary.json" if (out / "plant_summary.json").exists()
                         else "gateway_summary.json")
    plant = json.loads(vehicle_end.read_text())
    from hil.runner.summary import sig4

    keys = ("mte_le_m", "mte_psi_rad", "mci_t_n", "mci_delta_rad", "tst_t", "tst_delta")
    print("metrics: " + (", ".join(f"{k}={sig4(metrics.get(k), grouping=False)}"
                                   for k in keys if k in metrics)
                         or f"none ({metrics.get('error', 'no indices')})"))
    end = plant.get("node", "plant")
    print(f"frames sent: controller {controller['frames_sent']}, {end} {plant['frames_sent']}; "
          f"{end} rejected {plant['rejected_total']}; controller fault {controller['fault']}")
    if args.car:
        clamps = ", ".join(f"{k}={sig4(v, grouping=False)}"
                           for k, v in (metrics.get("car_clamps") or {}).items())
        print(f"car {args.car}: engaged {sig4(metrics.get('car_engaged_fraction'))}, estimator "
              f"position RMS {sig4(metrics.get('estimator_position_rms_m'))} m, heading RMS "
              f"{sig4(metrics.get('estimator_heading_rms_rad'))} rad, clamps: {clamps}")
    print(f"wrote {out}/ ({info.get('mode')}, bus log, samples.csv, triggers.csv, metrics.json, "
          f"summaries{'' if args.no_plots else ', PNGs'}) in {info['wall_s']:.1f} s wall"
          + _phases_text(info.get("phases_s")))
    if metrics.get("diverged_at_s") is not None:
        verdict = metrics.get("divergence") or {}
        print(f"DIVERGED: {_run_label(args)} lost the path at t = "
              f"{metrics['diverged_at_s']:.2f} s (L_e above {verdict.get('bound_m')} m for "
              f"{verdict.get('hold_s')} s or more; metrics.json diverged_at_s); exit status 1")
    # a run that did not do its job says so: a controller fault, or the car lost the path
    return 0 if controller["fault"] is None and metrics.get("diverged_at_s") is None else 1


def _run_label(args: argparse.Namespace) -> str:
    return args.controller + (f" on {args.car}" if args.car else "")


def _phases_text(phases: dict[str, float] | None) -> str:
    """" (recorders_ready 41.0 s, nodes_ready 52.3 s, ...)" for the processes engine."""
    if not phases:
        return ""
    return " (" + ", ".join(f"{name.removesuffix('_s')} {value:.1f} s"
                            for name, value in phases.items()) + ")"
