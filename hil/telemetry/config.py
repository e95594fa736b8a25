"""Zenoh session configuration for every session the project opens.

Rules (docs/telemetry.md, "Configuration"):

* ``scouting/multicast/enabled`` is always ``false``: multicast scouting
  would leave the machine. A config file that enables it is overridden
  (with a warning).
* Endpoints are explicit. Without ``--connect`` (and none in the file) a
  client connects to the local router ``tcp/127.0.0.1:7447`` and a peer or
  router connects nowhere; a router listens on ``tcp/127.0.0.1:7447``; a
  peer/client listens nowhere unless told. Zenoh's
  own default listen endpoints (``tcp/[::]:0`` for a peer,
  ``tcp/[::]:7447`` for a router) bind every interface, so they are never
  left in place, and a wildcard listen address (``0.0.0.0``, ``[::]``) given
  explicitly is refused: name the interface address to listen on instead.
* ``scouting/gossip/enabled`` defaults to ``false`` (the project's
  topologies are clients of a router, or a client connected straight to a
  listening peer; gossip would only hand peers each other's loopback
  locators). A config file may set it explicitly.
* Precedence: zenoh defaults < ``--config FILE`` (zenoh's JSON5 format) <
  ``--mode/--connect/--listen`` < the two safety rules above.

Pure except :func:`open_session`; no CAN imports.
"""
from __future__ import annotations

import argparse
import ipaddress
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.common import listen
from hil.common.errors import UsageError

logger = logging.getLogger(__name__)

DEFAULT_ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"
ZENOH_MODES = ("client", "peer", "router")

# zenoh's built-in default of listen/endpoints (per mode); never used as is
_ZENOH_DEFAULT_LISTEN = {"router": ["tcp/[::]:7447"], "peer": ["tcp/[::]:0"]}


class ZenohConfigError(UsageError):
    """A Zenoh configuration the project refuses, or cannot read (clear message)."""


@dataclass(frozen=True)
class ZenohOptions:
    """What the command line (or a test) says about one session."""

    mode: str | None = None  # "client" | "peer" | "router"; None: the file's, else default_mode
    connect: tuple[str, ...] | None = None  # endpoints; None: file's, else the local router
    listen: tuple[str, ...] | None = None  # endpoints; None: file's, else mode default
    config_file: str | None = None  # zenoh JSON5 config file
    extra: dict[str, Any] = field(default_factory=dict)  # key -> JSON value (insert_json5)


def add_zenoh_arguments(parser: argparse.ArgumentParser, default_mode: str = "client") -> None:
    """``--config/--mode/--connect/--listen`` like zenoh's own tools."""
    group = parser.add_argument_group(
        "Zenoh session (multicast scouting always off; loopback endpoints by default)")
    group.add_argument("--config", dest="zenoh_config", metavar="FILE", default=None,
                       help="zenoh JSON5 config file (deploy/zenoh/*.json5); the options "
                       "below override it")
    group.add_argument("--mode", dest="zenoh_mode", choices=ZENOH_MODES, default=None,
                       help=f"zenoh mode (default: the file's, else {default_mode})")
    group.add_argument("-e", "--connect", dest="zenoh_connect", action="append", default=None,
                       metavar="ENDPOINT", type=connect_endpoint_type,
                       help="endpoint to connect to, repeatable (default: the file's, else "
                       f"{DEFAULT_ROUTER_ENDPOINT} for a client)")
    group.add_argument("-l", "--listen", dest="zenoh_listen", action="append", default=None,
                       metavar="ENDPOINT", type=listen_endpoint_type,
                       help="endpoint to listen on, repeatable, e.g. tcp/127.0.0.1:7448 "
                       "(default: the file's, else none for a client/peer)")
    parser.set_defaults(zenoh_default_mode=default_mode)


def options_from_args(args: argparse.Namespace) -> ZenohOptions:
    return ZenohOptions(
        mode=getattr(args, "zenoh_mode", None),
        connect=tuple(args.zenoh_connect) if getattr(args, "zenoh_connect", None) else None,
        listen=tuple(args.zenoh_listen) if getattr(args, "zenoh_listen", None) else None,
        config_file=getattr(args, "zenoh_config", None),
    )


# ------------------------------------------------------------------ endpoints
#: protocols whose address is ``host:port`` (an IP socket)
IP_PROTOCOLS = frozenset({"tcp", "udp", "tls", "quic", "ws"})
#: protocols that never leave the machine or name a device, not an address
LOCAL_PROTOCOLS = frozenset({"unixsock-stream", "unixpipe", "serial"})
#: vsock context ids that bind every CID (VMADDR_CID_ANY = -1 = 0xFFFFFFFF)
_VSOCK_ANY = frozenset({"vmaddr_cid_any", "-1", "4294967295"})
_LOCALHOST = frozenset({"localhost", "localhost."})


@dataclass(frozen=True)
class Endpoint:
    """A parsed zenoh endpoint ``<protocol>/<address>[?<metadata>][#<config>]``.

    For IP protocols ``host`` is the host as written (IPv6 without its
    brackets), ``ip`` the address it denotes when it is numeric (parsed the
    way the C resolver zenoh uses parses numbers, so ``0``, ``00.0.0.0`` and
    ``0x0`` are 0.0.0.0), None for a host name; ``port`` the port."""

    text: str
    protocol: str
    address: str
    host: str | None = None
    port: int | None = None
    ip: ipaddress.IPv4Address | ipaddress.IPv6Address | None = None

    def binds_every_interface(self) -> bool:
        """Listening here would accept connections on every interface
        (:func:`hil.common.listen.binds_every_interface`)."""
        if self.protocol == "vsock":
            return self.address.rpartition(":")[0].strip().lower() in _VSOCK_ANY
        if self.protocol not in IP_PROTOCOLS:
            return False
        return listen.binds_every_interface(self.host, self.ip)

    def is_multicast_or_broadcast(self) -> bool:
        return listen.is_multicast_or_broadcast(self.ip)


def _numeric_ip(host: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address | None:
    """The address a numeric host denotes, None for a name (the one parser of
    :mod:`hil.common.listen`)."""
    try:
        return listen.numeric_ip(host)
    except listen.ListenAddressError as exc:
        raise ZenohConfigError(str(exc)) from None


def parse_endpoint(endpoint: str) -> Endpoint:
    """Parse a zenoh endpoint; :class:`ZenohConfigError` (clear message) if
    it is malformed: unknown protocol, no ``host:port``, port outside
    0..65535, a numeric host that is no address."""
    text = endpoint.strip()

    def bad(why: str) -> ZenohConfigError:
        return ZenohConfigError(f"malformed zenoh endpoint {endpoint!r}: {why} "
                                "(expected e.g. tcp/127.0.0.1:7447)")

    protocol, sep, rest = text.partition("/")
    protocol = protocol.lower()
    if not sep or not protocol:
        raise bad("no <protocol>/")
    if protocol not in IP_PROTOCOLS | LOCAL_PROTOCOLS | {"vsock"}:
        known = ", ".join(sorted(IP_PROTOCOLS | LOCAL_PROTOCOLS | {"vsock"}))
        raise bad(f"unknown protocol {protocol!r} (known: {known})")
    if protocol in LOCAL_PROTOCOLS:
        address = rest.split("#", 1)[0]
        if not address:
            raise bad("no path")
        return Endpoint(text, protocol, address)
    # metadata (?...) and config (#...) follow the address
    cut = min((i for i in (rest.find("?"), rest.find("#")) if i >= 0), default=len(rest))
    address = rest[:cut]
    if protocol == "vsock":
        cid, colon, port_text = address.rpartition(":")
        if not colon or not cid or not port_text:
            raise bad("expected vsock/<cid>:<port>")
        return Endpoint(text, protocol, address)
    if address.startswith("["):
        close = address.find("]")
        if close < 0 or address[close + 1:close + 2] != ":":
            raise bad("an IPv6 address is written [address]:port")
        host, port_text = address[1:close], address[close + 2:]
        try:
            ip: ipaddress.IPv4Address | ipaddress.IPv6Address | None = \
                ipaddress.IPv6Address(host)
        except ValueError:
            raise bad(f"{host!r} is not an IPv6 address") from None
    else:
        # like the resolver zenoh uses: the port is after the last colon
        host, colon, port_text = address.rpartition(":")
        if not colon:
            raise bad("no :port")
        try:
            ip = _numeric_ip(host) if host else None
        except ZenohConfigError as exc:
            raise bad(str(exc)) from None
    if not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise bad(f"port {port_text!r} is not a number in 0..65535")
    return Endpoint(text, protocol, address, host, int(port_text), ip)


def endpoint_host(endpoint: str) -> str:
    """Host part of a zenoh endpoint ``proto/host:port[?...][#...]`` (IPv6
    in brackets, as written)."""
    parsed = parse_endpoint(endpoint)
    if parsed.host is None:
        return parsed.address
    return f"[{parsed.host}]" if isinstance(parsed.ip, ipaddress.IPv6Address) \
        and parsed.address.startswith("[") else parsed.host


def check_listen_endpoint(endpoint: str) -> Endpoint:
    """Refuse a listen endpoint that binds every interface, a multicast or
    broadcast address, or a host name (decided without DNS: a name is
    resolved when zenoh binds and could be a wildcard address; only
    ``localhost`` is taken as loopback)."""
    parsed = parse_endpoint(endpoint)
    if parsed.binds_every_interface():
        raise ZenohConfigError(
            f"listen endpoint {endpoint!r} binds every network interface; give the "
            "address of the one interface to listen on (e.g. tcp/127.0.0.1:7447)")
    if parsed.is_multicast_or_broadcast():
        raise ZenohConfigError(
            f"listen endpoint {endpoint!r} is a multicast/broadcast address: traffic would "
            "leave the machine; give an interface address (e.g. tcp/127.0.0.1:7447)")
    if parsed.protocol in IP_PROTOCOLS and parsed.ip is None \
            and parsed.host.lower() not in _LOCALHOST:  # type: ignore[union-attr]
        raise ZenohConfigError(
            f"listen endpoint {endpoint!r} names a host; give an IP address (a name is "
            "resolved when zenoh binds and could be a wildcard; only localhost is accepted)")
    return parsed


def check_connect_endpoint(endpoint: str) -> Endpoint:
    """A well-formed connect endpoint, not multicast/broadcast, port >= 1."""
    parsed = parse_endpoint(endpoint)
    if parsed.is_multicast_or_broadcast():
        raise ZenohConfigError(
            f"connect endpoint {endpoint!r} is a multicast/broadcast address: traffic "
            "would leave the machine")
    if parsed.port == 0:
        raise ZenohConfigError(f"connect endpoint {endpoint!r}: port 0 cannot be connected to")
    return parsed


def check_listen_endpoints(endpoints: list[str]) -> None:
    """Refuse listen endpoints that bind every interface (see
    :func:`check_listen_endpoint`)."""
    for endpoint in endpoints:
        check_listen_endpoint(endpoint)


def _argparse_type(check, name: str):
    def parse(text: str) -> str:
        try:
            check(text)
        except ZenohConfigError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        return text

    parse.__name__ = name
    return parse


#: ``type=`` of ``--connect`` / ``--listen``: the checks above at parse time
connect_endpoint_type = _argparse_type(check_connect_endpoint, "endpoint")
listen_endpoint_type = _argparse_type(check_listen_endpoint, "endpoint")


def _mode_endpoints(value: Any, mode: str) -> list[str]:
    """``listen/endpoints`` may be a list or a per-mode dict."""
    if value is None:
        return []
    if isinstance(value, dict):
        value = value.get(mode, [])
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ZenohConfigError(f"endpoints must be a list of strings, got {value!r}")
    return list(value)


def _insert(config: Any, key: str, value: Any) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except Exception as exc:  # zenoh.ZError: say which key
        raise ZenohConfigError(f"zenoh refused config {key}={value!r}: {exc}") from exc


def _get(config: Any, key: str) -> Any:
    return json.loads(config.get_json(key))


def build_config(options: ZenohOptions | None = None, default_mode: str = "client") -> Any:
    """A ``zenoh.Config`` that follows the rules of this module."""
    import zenoh

    options = options or ZenohOptions()
    if options.config_file:
        path = Path(options.config_file)
        if not path.is_file():
            raise ZenohConfigError(f"zenoh config file {path} does not exist")
        try:
            config = zenoh.Config.from_file(str(path))
        except Exception as exc:
            raise ZenohConfigError(f"cannot read zenoh config {path}: {exc}") from exc
    else:
        config = zenoh.Config()
    mode = options.mode or _get(config, "mode") or default_mode
    if mode not in ZENOH_MODES:
        raise ZenohConfigError(f"zenoh mode must be one of {ZENOH_MODES}, got {mode!r}")
    _insert(config, "mode", mode)

    if _get(config, "scouting/multicast/enabled"):
        logger.warning("zenoh config enables multicast scouting: overridden to false "
                       "(multicast would leave the machine)")
    _insert(config, "scouting/multicast/enabled", False)
    if _get(config, "scouting/gossip/enabled") is None:
        _insert(config, "scouting/gossip/enabled", False)

    if options.connect is not None:
        connect = list(options.connect)
    else:
        connect = _mode_endpoints(_get(config, "connect/endpoints"), mode)
        if not connect and mode == "client":  # a client needs somewhere to go
            connect = [DEFAULT_ROUTER_ENDPOINT]
    for endpoint in connect:
        check_connect_endpoint(endpoint)  # syntax, port range, no multicast
    _insert(config, "connect/endpoints", connect)

    if options.listen is not None:
        listen = list(options.listen)
    else:
        raw = _get(config, "listen/endpoints")
        if raw == _ZENOH_DEFAULT_LISTEN or raw is None:
            listen = [DEFAULT_ROUTER_ENDPOINT] if mode == "router" else []
        else:
            listen = _mode_endpoints(raw, mode)
    check_listen_endpoints(listen)
    _insert(config, "listen/endpoints", listen)
    if mode == "router" and not listen:
        raise ZenohConfigError("a router needs a listen endpoint (--listen tcp/127.0.0.1:7447)")

    for key, value in options.extra.items():
        _insert(config, key, value)
    # the extras must not undo the safety rules
    if _get(config, "scouting/multicast/enabled"):
        raise ZenohConfigError("scouting/multicast/enabled must stay false")
    check_listen_endpoints(_mode_endpoints(_get(config, "listen/endpoints"), mode))
    return config


def describe(config: Any) -> str:
    """One line for logs: mode, connect and listen endpoints."""
    mode = _get(config, "mode")
    return (f"mode={mode} connect={_mode_endpoints(_get(config, 'connect/endpoints'), mode)} "
            f"listen={_mode_endpoints(_get(config, 'listen/endpoints'), mode)}")


def open_session(options: ZenohOptions | None = None, default_mode: str = "client") -> Any:
    """Build the config and open a session; :class:`ZenohConfigError` or
    ``zenoh.ZError`` (e.g. a client that reaches no router) on failure."""
    import zenoh

    config = build_config(options, default_mode)
    logger.info("opening zenoh session: %s", describe(config))
    return zenoh.open(config)
