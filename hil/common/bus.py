"""Bus selection over python-can's own conventions.

Precedence (python-can's): command-line ``--interface/--channel/--bitrate``
(the options of :func:`can.cli.add_bus_arguments`), then the
``CAN_INTERFACE`` / ``CAN_CHANNEL`` / ``CAN_BITRATE`` (and ``CAN_CONFIG``)
environment variables, then ``can.conf`` / ``~/.canrc`` (read by
:func:`can.util.load_config`). A caller may name a fallback interface
(``hil run`` uses ``virtual``) for when none of those says anything.

:func:`is_test_bus` is the arming rule's notion of "cannot move a
vehicle": python-can's in-process ``virtual`` bus, or a SocketCAN
``vcan*`` channel, or python-can's ``udp_multicast`` inside a private
network namespace (:mod:`hil.common.netns`: only loopback interfaces; the
one place it may open at all, :class:`hil.common.loopbus.NamespacedMulticastBus`).
Anything else needs ``--arm`` to transmit commands.
"""
from __future__ import annotations

import argparse
import logging
from typing import Any

import can
import can.cli
import can.util

from hil.common.errors import UsageError

logger = logging.getLogger(__name__)

#: interfaces the project refuses (none at all; see NETNS_ONLY)
FORBIDDEN_INTERFACES: frozenset[str] = frozenset()
#: interfaces that open only inside a private network namespace: on the
#: host's own network udp_multicast would put the frames on the LAN (every
#: network use of the project stays on loopback)
NETNS_ONLY = frozenset({"udp_multicast"})

_BUS_KEYS = ("channel", "interface", "bitrate", "fd", "data_bitrate", "timing", "can_filters")


class BusConfigError(UsageError):
    """The bus configuration is missing, unknown or refused (clear message)."""


def add_bus_arguments(parser: argparse.ArgumentParser, name: str | None = None,
                      title: str | None = None) -> None:
    """``-i/--interface``, ``-c/--channel``, ``-b/--bitrate`` (and the rest of
    python-can's bus options) on ``parser``: the command's bus, on every command
    that opens one; unset options fall back to the environment and ``can.conf``.

    python-can's ``--timing`` (bit timing) is ``--bit-timing`` here (``hil
    timing --timing`` read as nonsense); ``--timing`` stays as a hidden,
    deprecated alias. ``name``: what this bus was called before the one grammar
    (the gateway's ``link``, the car emulator's ``car``): ``--NAME-interface``,
    ``--NAME-channel``, ``--NAME-bitrate`` stay as hidden deprecated aliases and
    :func:`named_bus_config` ``(args, name)`` resolves these options."""
    from hil.common import cliargs

    can.cli.add_bus_arguments(
        parser, group_title=title or "CAN bus (python-can: options, then CAN_INTERFACE/"
        "CAN_CHANNEL/CAN_BITRATE, then can.conf)")
    # python-can's type=int accepts 0 and negative bitrates
    cliargs.set_type(parser, "bitrate", cliargs.bitrate)
    cliargs.set_type(parser, "data_bitrate", cliargs.data_bitrate)
    cliargs.rename_option(parser, "--timing", "--bit-timing")
    cliargs.add_deprecated_alias(parser, "--timing", "--bit-timing")
    if name is not None:
        for key in ("interface", "channel", "bitrate"):
            cliargs.add_deprecated_alias(parser, f"--{name}-{key}", f"--{key}")
        parser.set_defaults(primary_bus=name)


def resolve_bus_config(args: argparse.Namespace | dict[str, Any] | None = None,
                       default_interface: str | None = None,
                       default_channel: str | None = None) -> dict[str, Any]:
    """The python-can config dict the options/env/can.conf describe.

    Raises :class:`BusConfigError` when no interface is configured (and no
    default is given), when it is unknown to python-can, or refused."""
    given: dict[str, Any] = {}
    source = vars(args) if isinstance(args, argparse.Namespace) else dict(args or {})
    for key in _BUS_KEYS:
        if source.get(key) is not None:
            given[key] = source[key]
    given.update(source.get("bus_kwargs") or {})
    try:
        config = dict(can.util.load_config(config=dict(given)))
    except ValueError as exc:  # json's decode error of a malformed CAN_CONFIG is a ValueError
        if isinstance(exc, can.CanInterfaceNotImplementedError):
            raise
        raise BusConfigError(f"CAN_CONFIG (JSON bus options in the environment) does not "
                             f"parse: {exc}") from exc
    except can.CanInterfaceNotImplementedError as exc:
        named = not str(exc).endswith('"None"')  # python-can names the unknown interface
        if named:  # a typo in --interface, CAN_INTERFACE or can.conf: never a silent fallback
            raise BusConfigError(
                f"{exc} (from --interface, CAN_INTERFACE or can.conf); known: "
                f"{', '.join(sorted(set(can.VALID_INTERFACES) - FORBIDDEN_INTERFACES))}"
            ) from exc
        if given.get("interface") is None and default_interface is not None:
            # nothing configured anywhere (None is not a valid interface)
            config = dict(can.util.load_config(config={**given, "interface": default_interface}))
        else:
            raise BusConfigError(
                f"no usable CAN interface configured ({exc}); give --interface "
                f"(one of {', '.join(sorted(can.VALID_INTERFACES))}), or set "
                "CAN_INTERFACE, or write a can.conf") from exc
    if config.get("interface") is None:
        if default_interface is None:
            raise BusConfigError("no CAN interface configured: give --interface, "
                                 "CAN_INTERFACE or a can.conf")
        config["interface"] = default_interface
    bitrate = config.get("bitrate")
    if bitrate is not None:
        try:
            value = int(bitrate)
        except (TypeError, ValueError):
            value = 0
        if value <= 0 or (str(bitrate).strip() not in (str(value), f"{value}.0") and \
                not isinstance(bitrate, int)):
            raise BusConfigError(f"bitrate {bitrate!r} (from --bitrate, CAN_BITRATE or "
                                 "can.conf) is not a positive whole number of bit/s")
        config["bitrate"] = value
    if config["interface"] in FORBIDDEN_INTERFACES:
        raise BusConfigError(
            f"interface {config['interface']!r} is refused by this project: it sends "
            "frames to the network (use 'virtual', or socketcan on vcan0)")
    if config["interface"] in NETNS_ONLY:
        refuse_outside_private_network(config["interface"])
    if config.get("channel") is None:
        if default_channel is not None:
            config["channel"] = default_channel
        elif config["interface"] == "socketcan":
            raise BusConfigError("socketcan needs --channel (e.g. vcan0 or can0) or CAN_CHANNEL")
        elif config["interface"] in NETNS_ONLY:
            from hil.common.loopbus import DEFAULT_GROUP

            config["channel"] = DEFAULT_GROUP
    return config


def refuse_outside_private_network(interface: str) -> None:
    """BusConfigError unless this process is in a private network namespace
    (only loopback interfaces), where ``interface`` cannot reach the network."""
    from hil.common.netns import private_network_check

    reason = private_network_check()
    if reason is not None:
        raise BusConfigError(
            f"interface {interface!r} is refused here: {reason}, and its frames would go "
            "out to the network; it runs inside a private network namespace only "
            "(hil run/timing --netns as root, or unshare -n with lo up and "
            "ip route add 224.0.0.0/4 dev lo)")


def _bus(config: dict[str, Any]) -> can.BusABC:
    """``can.Bus(**config)``; udp_multicast as the namespaced bus (it opens only in
    a private network namespace and does not hand a process its own frames)."""
    if config.get("interface") in NETNS_ONLY:
        from hil.common.loopbus import NamespacedMulticastBus

        kwargs = {k: v for k, v in config.items()
                  if k not in ("interface", "bitrate", "data_bitrate", "timing")}
        return NamespacedMulticastBus(**kwargs)
    return can.Bus(**config)


def create_bus(args: argparse.Namespace | dict[str, Any] | None = None,
               default_interface: str | None = None,
               default_channel: str | None = None, **overrides: Any) -> can.BusABC:
    """Open the bus the options/env/can.conf describe (``overrides`` win).

    Raises :class:`BusConfigError` with the reason when it cannot be opened."""
    config = resolve_bus_config(args, default_interface, default_channel)
    config.update(overrides)
    try:
        return _bus(config)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise BusConfigError(
            f"cannot open CAN bus interface={config.get('interface')!r} "
            f"channel={config.get('channel')!r}: {exc}") from exc


def is_test_bus(interface: str | None, channel: Any) -> bool:
    """True for buses that cannot reach a vehicle: python-can ``virtual``, a
    SocketCAN ``vcan*`` channel, or ``udp_multicast`` in a private network
    namespace (nothing but loopback there). Everything else needs ``--arm``."""
    if interface == "virtual":
        return True
    if interface in NETNS_ONLY:
        from hil.common.netns import private_network_check

        return private_network_check() is None
    return interface == "socketcan" and isinstance(channel, str) and channel.startswith("vcan")


def describe(config: dict[str, Any]) -> str:
    return f"{config.get('interface')}:{config.get('channel')}"


def bus_identity(bus: can.BusABC) -> tuple[str | None, Any]:
    """(interface name, channel) of an open bus, for the arming rule.

    The interface comes from the bus class (python-can's backend table), the
    channel from the bus's ``channel`` attribute (or ``channel_info``). A bus
    wrapped by something this does not know reports ``(None, ...)``, which is
    never a test bus."""
    import can.interfaces

    while hasattr(bus, "wrapped"):  # a wrapper (e.g. the fault injector) is the bus it wraps
        bus = bus.wrapped
    interface = getattr(bus, "hil_interface", None)
    if interface:  # the project's own bus classes
        return interface, getattr(bus, "channel", None)
    cls = type(bus)
    interface = None
    for name, (module, class_name) in can.interfaces.BACKENDS.items():
        if cls.__name__ == class_name and cls.__module__.startswith(module):
            interface = name
            break
    channel = getattr(bus, "channel_id", None) if interface == "virtual" else None
    if channel is None:
        channel = getattr(bus, "channel", None)
    if channel is None:
        channel = getattr(bus, "channel_info", None)
    if interface == "socketcan" and isinstance(channel, str) and " " in channel:
        channel = channel.split()[-1]
    return interface, channel


def add_named_bus_arguments(parser: argparse.ArgumentParser, name: str, title: str,
                            extra_channels: tuple[str, ...] = ()) -> None:
    """``--NAME-interface``, ``--NAME-channel`` (and ``--X-channel`` for each of
    ``extra_channels``), ``--NAME-bitrate``: for a node with more than one bus
    (the vehicle gateway's link and car). Resolved by :func:`named_bus_config`."""
    from hil.common import cliargs

    group = parser.add_argument_group(title)
    group.add_argument(f"--{name}-interface", default=None, metavar="INTERFACE",
                       help="python-can interface (e.g. socketcan, virtual)")
    group.add_argument(f"--{name}-channel", default=None, metavar="CHANNEL",
                       help="python-can channel (e.g. vcan0, can0)")
    for extra in extra_channels:
        group.add_argument(f"--{extra}-channel", default=None, metavar="CHANNEL",
                           help=f"the {extra} bus's channel on the same interface")
    group.add_argument(f"--{name}-bitrate", default=None, type=cliargs.bitrate,
                       metavar="BIT/S", help="bitrate [bit/s]")


def named_bus_config(args: argparse.Namespace, name: str, channel: str | None = None,
                     default_interface: str | None = "virtual") -> dict[str, Any]:
    """The python-can config of the bus ``name`` (``channel`` overrides its
    channel, e.g. a second bus on the same interface); BusConfigError if
    refused (see :func:`resolve_bus_config`). The command's own bus (added by
    :func:`add_bus_arguments` with this ``name``) is its ``-i/-c/-b`` options
    and the environment/can.conf chain."""
    if getattr(args, "primary_bus", None) == name:
        config = resolve_bus_config(args, default_interface=default_interface)
        if channel is not None:
            config["channel"] = channel
        if config.get("channel") is None:
            raise BusConfigError("-c/--channel is needed (e.g. vcan1), or CAN_CHANNEL")
        return config
    given = {"interface": getattr(args, f"{name.replace('-', '_')}_interface", None),
             "channel": channel if channel is not None
             else getattr(args, f"{name.replace('-', '_')}_channel", None),
             "bitrate": getattr(args, f"{name.replace('-', '_')}_bitrate", None)}
    interface = given["interface"] or default_interface
    if interface is None:
        raise BusConfigError(f"--{name}-interface is needed")
    if interface in FORBIDDEN_INTERFACES:
        raise BusConfigError(
            f"interface {interface!r} is refused by this project: it sends frames to the "
            "network (use 'virtual', or socketcan on vcan*)")
    if interface in NETNS_ONLY:
        refuse_outside_private_network(interface)
    if given["channel"] is None:
        raise BusConfigError(f"--{name}-channel is needed (e.g. vcan1)")
    config = {"interface": interface, "channel": given["channel"]}
    if given["bitrate"]:
        config["bitrate"] = given["bitrate"]
    return config


def open_bus(config: dict[str, Any], **overrides: Any) -> can.BusABC:
    """``can.Bus(**config)``, with a clear BusConfigError when it cannot open."""
    try:
        return _bus({**config, **overrides})
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise BusConfigError(f"cannot open CAN bus {describe(config)}: {exc}") from exc


def car_bus_configs(args: argparse.Namespace, car: str, car_bus: int, adas_bus: int
                    ) -> dict[int, dict[str, Any]]:
    """opendbc bus number -> python-can config of a car's buses, from
    ``--car-interface/--car-channel`` (bus ``car_bus``) and ``--adas-channel``
    (the stock-ADAS side ``adas_bus``, on the same interface)."""
    configs = {car_bus: named_bus_config(args, "car")}
    if adas_bus != car_bus:
        if not getattr(args, "adas_channel", None):
            raise BusConfigError(f"{car} has an opendbc bus {adas_bus} (the stock-ADAS side): "
                                 "give --adas-channel")
        configs[adas_bus] = named_bus_config(args, "car", channel=args.adas_channel)
    return configs
