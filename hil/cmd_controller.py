"""``hil controller``: the CAN controller node as its own process.

    hil controller --interface socketcan --channel vcan0 --scenario round --out runs/x

Receives the plant's state frames, runs the same controller step object as
``hil sim`` and sends T and δ frames only at trigger instants (every sample
with --trigger-mode periodic), plus the heartbeat. On any bus other than
``virtual`` or ``vcan*`` it refuses to start without --arm. Stops at the end
of the scenario or on Ctrl-C with the stop sequence (last neutral command,
heartbeat "stopping"); writes samples.csv, triggers.csv and
controller_summary.json into --out.
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

logger = logging.getLogger(__name__)

# ---- hook points (small edits for other components, e.g. the Zenoh telemetry) ----------
#: ``add(parser)`` adds options to ``hil controller`` (e.g. --zenoh, --connect)
EXTRA_ARGUMENTS: list = []
#: ``factory(args) -> TelemetrySink | None``: the first non-None sink is the
#: controller's telemetry sink (default NullSink); it is closed at exit
SINK_FACTORIES: list = []


def _register_zenoh_telemetry() -> None:
    """``--zenoh`` (off by default) and the Zenoh sink (telemetry_bridge.runpart)."""
    from telemetry_bridge.runpart import add_run_arguments, sink_from_args

    EXTRA_ARGUMENTS.append(add_run_arguments)
    SINK_FACTORIES.append(sink_from_args)


_register_zenoh_telemetry()


def add_limit_arguments(parser: argparse.ArgumentParser) -> None:
    from controller_app.safety import CommandLimits
    from hil_common import cliargs

    d, v = CommandLimits(), CommandLimits.vehicle()
    group = parser.add_argument_group(
        "command limits (saturation and rate, on every bus; default: test-bus values on "
        "virtual/vcan*, vehicle values on any other bus)")
    group.add_argument("--traction-min", type=cliargs.finite(-20000.0, 20000.0, "N"),
                       default=None,
                       help=f"[N] (test bus {d.traction_min_n:g}, vehicle {v.traction_min_n:g})")
    group.add_argument("--traction-max", type=cliargs.finite(-20000.0, 20000.0, "N"),
                       default=None,
                       help=f"[N] (test bus {d.traction_max_n:g}, vehicle {v.traction_max_n:g})")
    group.add_argument("--traction-rate", type=cliargs.positive(1.0e9, "N/s"), default=None,
                       help=f"[N/s] (test bus {d.traction_rate_nps:g}, vehicle "
                            f"{v.traction_rate_nps:g})")
    group.add_argument("--steering-max", type=cliargs.positive(1.0, "rad"), default=None,
                       help=f"|δ| [rad] (test bus {d.steering_max_rad:g}, vehicle "
                            f"{v.steering_max_rad:g})")
    group.add_argument("--steering-rate", type=cliargs.positive(1.0e6, "rad/s"), default=None,
                       help=f"[rad/s] (test bus {d.steering_rate_radps:g}, vehicle "
                            f"{v.steering_rate_radps:g})")


LIMIT_FLAGS = (("traction_min", "traction_min_n"), ("traction_max", "traction_max_n"),
               ("traction_rate", "traction_rate_nps"), ("steering_max", "steering_max_rad"),
               ("steering_rate", "steering_rate_radps"))


def limits_from_args(args: argparse.Namespace, test_bus: bool = True):
    """The command limits: the explicit flags over the bus's defaults."""
    import dataclasses

    from controller_app.safety import CommandLimits

    base = CommandLimits() if test_bus else CommandLimits.vehicle()
    given = {field: getattr(args, flag) for flag, field in LIMIT_FLAGS
             if getattr(args, flag, None) is not None}
    return dataclasses.replace(base, **given)


def limit_argv(args: argparse.Namespace) -> list[str]:
    """The explicit limit flags, to pass on to a ``hil controller`` process."""
    argv: list[str] = []
    for flag, _ in LIMIT_FLAGS:
        value = getattr(args, flag, None)
        if value is not None:
            argv += ["--" + flag.replace("_", "-"), repr(value)]
    return argv


def parse_overrides(items: list[str]) -> dict:
    overrides = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not name.strip():
            raise ValueError(f"--param must be NAME=VALUE, got {item!r}")
        value: object = text
        lowered = text.strip().lower()
        if lowered in ("true", "false"):
            value = lowered == "true"
        else:
            for kind in (int, float):
                try:
                    value = kind(text)
                    break
                except ValueError:
                    pass
        overrides[name.strip()] = value
    return overrides


def add_parser(subparsers) -> argparse.ArgumentParser:
    from hil.procutil import HelpFormatter
    from controller_app.law import CONTROLLER_NAMES
    from hil_common import cliargs
    from hil_common.bus import add_bus_arguments

    parser = subparsers.add_parser(
        "controller", help="CAN controller node (the control law on the bus)",
        description=__doc__, formatter_class=HelpFormatter)
    add_bus_arguments(parser)
    parser.add_argument("--scenario", default="round", type=cliargs.scenario,
                        help="round | sudden | sudden-smooth | FILE.csv (the reference)")
    parser.add_argument("--controller", default="et-acc", choices=CONTROLLER_NAMES,
                        help="control law")
    parser.add_argument("--trigger-mode", choices=("event", "periodic"), default=None,
                        help="periodic = both commands every sample (time-triggered baseline); "
                             "default: the controller's (event for et-acc/et-dac, periodic "
                             "for rdc)")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        type=cliargs.override,
                        help="controller parameter override (repeatable)")
    parser.add_argument("--duration", type=cliargs.duration(), default=None,
                        help="scenario time to run [s], at most 1e6 (default: the scenario's)")
    parser.add_argument("--arm", action="store_true",
                        help="allow command frames on a bus that is not virtual/vcan*")
    parser.add_argument("--time-scale", type=cliargs.number(0.01, 1.0), default=1.0,
                        help="simulated seconds per wall second (same for every process)")
    parser.add_argument("--heartbeat-period", type=cliargs.positive(1.0, "s"), default=None,
                        help="heartbeat period [s] (default: the DBC's cycle time)")
    parser.add_argument("--state-timeout", type=cliargs.positive(1.0, "s"), default=None,
                        help="no state sample for this long: fault [s] (default 0.05)")
    parser.add_argument("--heartbeat-bcm", action="store_true",
                        help="send the heartbeat with send_periodic (the kernel's broadcast "
                             "manager on socketcan) instead of from the loop")
    parser.add_argument("--out", type=cliargs.writable_dir, default=Path("runs/controller"),
                        help="folder for samples.csv, triggers.csv, controller_summary.json")
    parser.add_argument("--rt-priority", type=cliargs.integer(0, 99), default=0,
                        help="run the loop under SCHED_FIFO at this priority (1-99, needs "
                             "root/CAP_SYS_NICE; 0 = default scheduler)")
    parser.add_argument("--ready-file", type=Path, default=None, help=argparse.SUPPRESS)
    add_limit_arguments(parser)
    for add in EXTRA_ARGUMENTS:
        add(parser)
    parser.set_defaults(func=run)
    return parser


def make_sink(args: argparse.Namespace):
    for factory in SINK_FACTORIES:
        sink = factory(args)
        if sink is not None:
            return sink
    return None


def run(args: argparse.Namespace) -> int:
    from controller_app.law.reference import get_scenario
    from controller_app.loop import ControllerConfig, ControllerNode, run_realtime
    from controller_app.safety import ArmingRefused, check_arming
    from hil.procutil import StopFlag, set_realtime_priority, touch_ready
    from hil.runner import make_law, write_controller_outputs, write_json
    from hil_common.bus import BusConfigError, create_bus, is_test_bus, resolve_bus_config
    from hil_common.clock import MonotonicClock
    from hil_common.codec import Codec

    stop = StopFlag()
    try:
        config_dict = resolve_bus_config(args)
        check_arming(config_dict.get("interface"), config_dict.get("channel"), args.arm)
        scenario = get_scenario(args.scenario)
        law, trigger_mode = make_law(args.controller, args.trigger_mode,
                                     parse_overrides(args.param))
        limits = limits_from_args(args, is_test_bus(config_dict.get("interface"),
                                                    config_dict.get("channel")))
        clock = MonotonicClock(time_scale=args.time_scale)
        bus = create_bus(args)
    except ArmingRefused as exc:
        print(f"hil controller: {exc}", file=sys.stderr)
        return 3
    except (BusConfigError, ValueError, OSError) as exc:
        print(f"hil controller: {exc}", file=sys.stderr)
        return 2
    sink = None
    try:
        sink = make_sink(args)
        codec = Codec()
        duration = scenario.duration_s if args.duration is None else args.duration
        config = ControllerConfig.from_codec(
            codec, duration_s=duration, limits=limits,
            heartbeat_period_s=args.heartbeat_period, state_timeout_s=args.state_timeout)
        node = ControllerNode(bus, codec, law, scenario.reference, trigger_mode=trigger_mode,
                              config=config, arm=args.arm, sink=sink,
                              initial_psi_rad=scenario.initial_state[2],
                              bus_interface=config_dict.get("interface"),
                              bus_channel=config_dict.get("channel"),
                              wall_timestamps=True, heartbeat_bcm=args.heartbeat_bcm,
                              time_scale=args.time_scale)
        logger.info("controller loop scheduling: %s", set_realtime_priority(args.rt_priority))
        touch_ready(args.ready_file)
        timing = run_realtime(node, clock, stop, progress=lambda t: print(
            f"controller: t = {t:5.1f} / {duration:.0f} s", file=sys.stderr))
    finally:
        try:
            node.stop_bcm()
        except NameError:
            pass
        bus.shutdown()
        if sink is not None:
            sink.close()
    write_controller_outputs(node, args.out)
    summary = node.summary()
    summary["timing"] = timing
    write_json(args.out / "controller_summary.json", summary)
    print(f"controller: {summary['samples']} samples, triggers {summary['triggers']}, "
          f"fault {summary['fault']}, latency p99 {summary['latency_ms']['p99']:.3f} ms",
          file=sys.stderr)
    return 0 if node.fault_reason is None else 1
