"""One listen check for every server the project opens (the Zenoh router and
sessions, the Foxglove WebSocket server): which addresses bind every network
interface, parsed the way the C resolver parses them, decided without DNS.

A numeric IPv4 host follows ``inet_aton`` (what ``getaddrinfo`` accepts:
``0``, ``0.0``, ``00.0.0.0``, ``0x0``, ``127.1``), not Python's strict dotted
quad; IPv6 as :mod:`ipaddress` reads it (a zone ``%lo`` ignored), an
IPv4-mapped address (``::ffff:0.0.0.0``) as the IPv4 address a dual-stack
socket binds. The empty host and ``*`` mean every interface too. A host name
is resolved only when the server binds and could be any of these: only
``localhost`` is taken as loopback, other names are refused as listen hosts.
"""
from __future__ import annotations

import ipaddress
import socket

from hil.common.errors import UsageError

LOCALHOST = ("localhost", "localhost.")

IpAddress = ipaddress.IPv4Address | ipaddress.IPv6Address


class ListenAddressError(UsageError):
    """A listen address that is malformed or would listen on every interface."""


def numeric_ip(host: str) -> IpAddress | None:
    """The address a numeric host denotes, None for a name; ListenAddressError
    for a numeric-looking host that is no address (``256.1.1.1``, ``1.2.3.4.5``)."""
    bare = host.split("%", 1)[0] if ":" in host else host
    try:
        return ipaddress.ip_address(bare)
    except ValueError:
        pass
    if ":" in host or "%" in host:
        raise ListenAddressError(f"{host!r} is not an IPv6 address")
    try:
        return ipaddress.IPv4Address(socket.inet_aton(host))
    except (OSError, ValueError):
        pass
    labels = host.rstrip(".").split(".")
    if labels and all(label.isdigit() or label.lower().startswith("0x") for label in labels):
        raise ListenAddressError(f"{host!r} is not an IPv4 address")
    return None


def _unmapped(ip: IpAddress | None) -> IpAddress | None:
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        return ip.ipv4_mapped  # a dual-stack socket binds the IPv4 address
    return ip


def binds_every_interface(host: str | None, ip: IpAddress | None = None) -> bool:
    """Listening on ``host`` (as written, IPv6 without brackets) would accept
    connections on every interface."""
    if host is None or host.strip() in ("", "*"):
        return True
    ip = _unmapped(ip if ip is not None else numeric_ip(host.strip()))
    return ip is not None and ip.is_unspecified


def is_multicast_or_broadcast(ip: IpAddress | None) -> bool:
    ip = _unmapped(ip)
    if ip is None:
        return False
    return ip.is_multicast or (isinstance(ip, ipaddress.IPv4Address)
                               and ip == ipaddress.IPv4Address("255.255.255.255"))


def check_listen_host(host: str, *, allow_wildcard: bool = False,
                      what: str = "--host") -> str:
    """The host to listen on, checked: every-interface spellings refused
    unless ``allow_wildcard``; multicast/broadcast and host names other than
    localhost refused. Brackets around an IPv6 address are taken off."""
    text = host.strip()
    bare = text[1:-1] if text.startswith("[") and text.endswith("]") else text
    try:
        ip = numeric_ip(bare) if bare not in ("", "*") else None
    except ListenAddressError as exc:
        raise ListenAddressError(f"{what} {host!r}: {exc}") from None
    if binds_every_interface(bare, ip):
        if allow_wildcard:
            return bare
        raise ListenAddressError(
            f"{what} {host!r} listens on every network interface (the server has no "
            "authentication): give the one address to listen on, or --allow-wildcard to "
            "mean it")
    if is_multicast_or_broadcast(ip):
        raise ListenAddressError(f"{what} {host!r} is a multicast/broadcast address")
    if ip is None and bare.lower() not in LOCALHOST:
        raise ListenAddressError(
            f"{what} {host!r} names a host; give an IP address (a name is resolved when the "
            "server binds and could be a wildcard; only localhost is accepted)")
    return bare
