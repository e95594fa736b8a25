"""Zenoh telemetry as a part of ``hil run`` (``hil.common.runparts``).

Embedded run (virtual bus, one process): the part opens its own listener
on the run's virtual channel, is polled every plant step (``drain`` +
bus-load windows on the run's clock) and sets ``ctx.sink`` to a
:class:`~hil.telemetry.sink.ZenohSink`, so the controller's internals and
trigger events go out too; it publishes ``run/metadata`` at start and a
final ``run/summary`` at the end. On the simulated clock (``--fast``)
nothing real waits on the bus, so by default the queues wait for room
(``lossless``) instead of dropping; with ``--realtime`` they drop (counted)
like the real bridge.

Multi-process run (SocketCAN): the part starts ``hil bridge`` on the same
bus as its own process (the controller process needs its own sink:
:func:`sink_from_args` for ``hil controller``).

``add_run_arguments(parser)`` + ``parts_from_args(args)`` are what
``hil run`` needs (``--zenoh``, ``--vehicle``, ``--prefix`` and the zenoh
session options).
"""
from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from collections.abc import Callable
from typing import Any

from hil.common.cliargs import non_negative

from .config import ZenohOptions, add_zenoh_arguments, options_from_args
from .keys import DEFAULT_PREFIX, DEFAULT_VEHICLE, KeySpace

logger = logging.getLogger(__name__)


def add_run_arguments(parser: argparse.ArgumentParser, car_side: bool = False,
                      zenoh_help: str = "publish telemetry on Zenoh (bridge + controller "
                      "sink); default off (NullSink)") -> None:
    """``--zenoh`` (off by default) + ``--prefix/--vehicle`` + session options
    (``car_side``: and ``--car-bus-hz``, for ``hil run`` and ``hil gateway``,
    which have a car side)."""
    parser.add_argument("--zenoh", action="store_true", help=zenoh_help)
    parser.add_argument("--prefix", default=DEFAULT_PREFIX, type=key_chunks("prefix", True),
                        help="zenoh key prefix")
    parser.add_argument("--vehicle", default=DEFAULT_VEHICLE,
                        type=key_chunks("vehicle id", False), help="bench / vehicle id")
    if car_side:
        parser.add_argument("--car-bus-hz", type=non_negative(1000.0, "Hz"),
                            default=DEFAULT_CAR_BUS_HZ, metavar="HZ",
                            help="a chain run (--car) with --zenoh: at most HZ samples a "
                            "second of each car-bus message on car_bus/<Message>, "
                            "adas_bus/<Message> (0: every frame)")
    add_zenoh_arguments(parser, default_mode="client")


def key_chunks(what: str, allow_slash: bool) -> Callable[[str], str]:
    """A ``type=`` for a key prefix or a vehicle id: plain zenoh key chunks
    (:func:`hil.telemetry.keys.check_chunks`), refused when parsed."""
    from .keys import check_chunks

    def parse(text: str) -> str:
        try:
            return check_chunks(text, what, allow_slash)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    parse.__name__ = what.replace(" ", "_")
    return parse


DEFAULT_CAR_BUS_HZ = 20.0  # = hil.viewers.dbcdecode.DEFAULT_LIVE_RATE_HZ (a test checks)


def sink_from_args(args: argparse.Namespace, lossless: bool = False) -> Any:
    """A ZenohSink when ``--zenoh`` was given, else None (the caller's NullSink)."""
    if not getattr(args, "zenoh", False):
        return None
    from .sink import ZenohSink

    sink = ZenohSink(KeySpace(args.prefix, args.vehicle), options_from_args(args),
                     lossless=lossless)
    scenario = getattr(args, "scenario", None)
    controller = getattr(args, "controller", None)
    if scenario is not None and controller is not None:  # hil controller: say what runs
        trigger_mode = getattr(args, "trigger_mode", None) or "event"
        sink.set_run_metadata({
            "scenario": str(scenario), "controller": str(controller),
            "trigger_mode": trigger_mode,
            "parameters": law_parameters(str(controller), trigger_mode),
            "embedded": False, "time_scale": float(getattr(args, "time_scale", 1.0) or 1.0)})
    return sink


def zenoh_argv(args: argparse.Namespace) -> list[str]:
    """The ``--zenoh ...`` options of ``args`` again, to pass on to a child
    process (``hil run`` -> ``hil controller``); [] when Zenoh is off."""
    if not getattr(args, "zenoh", False):
        return []
    argv = ["--zenoh", "--prefix", args.prefix, "--vehicle", args.vehicle]
    if getattr(args, "zenoh_config", None):
        argv += ["--config", args.zenoh_config]
    if getattr(args, "zenoh_mode", None):
        argv += ["--mode", args.zenoh_mode]
    for endpoint in getattr(args, "zenoh_connect", None) or ():
        argv += ["--connect", endpoint]
    for endpoint in getattr(args, "zenoh_listen", None) or ():
        argv += ["--listen", endpoint]
    return argv


def law_parameters(controller: str, trigger_mode: str) -> dict[str, Any]:
    """The controller's parameters as a JSON-able dict (best effort)."""
    try:
        from controller_app.law import make_params

        params = make_params(controller)
        return dataclasses.asdict(params) if dataclasses.is_dataclass(params) \
            and not isinstance(params, type) else {}
    except Exception as exc:  # noqa: BLE001 - metadata must not stop a run
        logger.warning("controller parameters not available for run/metadata: %s", exc)
        return {}


class EmbeddedZenohPart:
    """Bridge + sink inside an embedded run (see module doc)."""

    def __init__(self, ctx: Any, keys: KeySpace, options: ZenohOptions, *,
                 lossless: bool = True, with_sink: bool = True, bitrate: int = 500_000,
                 wait_subscriber_s: float = 0.0) -> None:
        import can

        from .bridge import Bridge
        from .publisher import QueuedPublisher
        from .sink import ZenohSink

        self.bus = can.Bus(interface="virtual", channel=ctx.bus_config["channel"],
                           preserve_timestamps=True)
        self.publisher = QueuedPublisher(keys, options, lossless=lossless, name="bridge")
        self.bridge = Bridge(self.publisher, bitrate=bitrate)
        self.publisher.start()
        self.sink = None
        if with_sink and ctx.sink is None:
            self.sink = ZenohSink(keys, options, lossless=lossless)
            ctx.sink = self.sink
            self.sink.set_run_metadata({
                "scenario": ctx.scenario, "controller": ctx.controller,
                "trigger_mode": ctx.trigger_mode,
                "parameters": law_parameters(ctx.controller, ctx.trigger_mode),
                "embedded": True, "time_scale": ctx.time_scale, "run_dir": str(ctx.run_dir),
                "bus": f"{ctx.bus_config.get('interface')}:{ctx.bus_config.get('channel')}",
                **{name: str(ctx.extra[name]) for name in ("car", "car_dbc")
                   if ctx.extra.get(name)}})
        if wait_subscriber_s > 0:
            wait_for_subscriber(self.publisher, keys.key("state"), wait_subscriber_s)

    def poll(self, now_s: float) -> None:
        self.bridge.drain(self.bus)
        self.bridge.advance(now_s)

    def stop(self) -> None:
        self.bridge.drain(self.bus)
        self.bridge.flush_busload()
        self.publisher.submit("bridge/stats", self.bridge.stats())  # the final counters
        if self.sink is not None:
            self.sink.close()
        self.publisher.close()
        self.bus.shutdown()


def wait_for_subscriber(publisher: Any, key: str, timeout_s: float) -> bool:
    """Block until some subscriber matches ``key`` (tests, demos)."""
    import time

    import zenoh

    if not publisher.wait_session(timeout_s):
        return False
    session = publisher._session  # noqa: SLF001 - same package
    probe = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP)
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            if probe.matching_status.matching:
                return True
            time.sleep(0.02)
        return False
    finally:
        probe.undeclare()


def bridge_argv(ctx: Any, keys: KeySpace, args: argparse.Namespace | None) -> list[str]:
    argv = [sys.executable, "-m", "hil", "bridge", "--prefix", keys.prefix,
            "--vehicle", keys.vehicle]
    bus = ctx.bus_config
    argv += ["--interface", str(bus["interface"])]
    if bus.get("channel") is not None:
        argv += ["--channel", str(bus["channel"])]
    if bus.get("bitrate"):
        argv += ["--bitrate", str(bus["bitrate"])]
    if args is not None:
        argv += zenoh_argv(args)[5:]  # the session options (not --zenoh/--prefix/--vehicle)
    return argv


def make_part_factory(keys: KeySpace, options: ZenohOptions,
                      args: argparse.Namespace | None = None, *,
                      lossless: bool | None = None,
                      wait_subscriber_s: float = 0.0) -> Callable[[Any], Any]:
    def make_part(ctx: Any) -> Any:
        if args is not None and getattr(args, "car_bus_hz", None) is not None:
            ctx.extra["car_bus_hz"] = float(args.car_bus_hz)  # read by the chain's car side
        if ctx.embedded:
            realtime = ctx.realtime or (bool(getattr(args, "realtime", False))
                                        if args is not None else False)
            return EmbeddedZenohPart(ctx, keys, options,
                                     lossless=(not realtime) if lossless is None else lossless,
                                     wait_subscriber_s=wait_subscriber_s)
        from hil.common.runparts import ProcessPart

        return ProcessPart(bridge_argv(ctx, keys, args), "bridge",
                           ctx.run_dir / "bridge.stderr.log",
                           ready_file=ctx.run_dir / "ready.bridge", ready_timeout_s=120.0)
    return make_part


def parts_from_args(args: argparse.Namespace) -> list[Callable[[Any], Any]]:
    """``[make_part]`` when ``--zenoh`` was given, else ``[]``."""
    if not getattr(args, "zenoh", False):
        return []
    keys = KeySpace(args.prefix, args.vehicle)
    return [make_part_factory(keys, options_from_args(args), args)]
