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
import json
import logging
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)

DEFAULT_ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"
MODES = ("client", "peer", "router")

#: hosts that bind every interface
_WILDCARD_HOSTS = frozenset({"0.0.0.0", "[::]", "::", "*", "[0:0:0:0:0:0:0:0]"})
_ENDPOINT_RE = re.compile(r"^(?P<proto>[a-z0-9]+)/(?P<host>\[[^\]]*\]|[^:/\[]*)(:(?P<port>[^#?/]*))?")

# zenoh's built-in default of listen/endpoints (per mode); never used as is
_ZENOH_DEFAULT_LISTEN = {"router": ["tcp/[::]:7447"], "peer": ["tcp/[::]:0"]}


class ZenohConfigError(ValueError):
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
    group.add_argument("--mode", dest="zenoh_mode", choices=MODES, default=None,
                       help=f"zenoh mode (default: the file's, else {default_mode})")
    group.add_argument("-e", "--connect", dest="zenoh_connect", action="append", default=None,
                       metavar="ENDPOINT",
                       help="endpoint to connect to, repeatable (default: the file's, else "
                       f"{DEFAULT_ROUTER_ENDPOINT} for a client)")
    group.add_argument("-l", "--listen", dest="zenoh_listen", action="append", default=None,
                       metavar="ENDPOINT",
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


def endpoint_host(endpoint: str) -> str:
    """Host part of a zenoh endpoint ``proto/host:port[?...][#...]``."""
    match = _ENDPOINT_RE.match(endpoint.strip())
    if not match:
        raise ZenohConfigError(f"malformed zenoh endpoint {endpoint!r} "
                               "(expected e.g. tcp/127.0.0.1:7447)")
    return match.group("host")


def check_listen_endpoints(endpoints: list[str]) -> None:
    """Refuse listen endpoints that bind every interface."""
    for endpoint in endpoints:
        host = endpoint_host(endpoint)
        if host in _WILDCARD_HOSTS or host == "":
            raise ZenohConfigError(
                f"listen endpoint {endpoint!r} binds every network interface; give the "
                "address of the one interface to listen on (e.g. tcp/127.0.0.1:7447)")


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
    if mode not in MODES:
        raise ZenohConfigError(f"zenoh mode must be one of {MODES}, got {mode!r}")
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
        endpoint_host(endpoint)  # syntax check, clear message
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
