"""A private network namespace: where python-can's ``udp_multicast`` bus may
carry the project's frames between processes on a host without the kernel's
CAN (no vcan), and nowhere else.

On the host's own network a multicast datagram goes out through its
interfaces (eth0: the LAN). In a network namespace whose only interface is
the loopback, it cannot leave: ``lo`` up and a route for 224.0.0.0/4 on it,
and every process of the run in that namespace, the datagrams go from one
socket to the others through the kernel's loopback and nowhere else
(TTL 1 besides). So the rule (:func:`private_network_check`): ``udp_multicast``
opens only where *every* network interface of the calling process's
namespace is a loopback; anywhere else it is refused with the reason.

:func:`enter_private_network` puts the calling process (before it starts
threads or children: they inherit it) into a new network namespace of its
own (``unshare(CLONE_NEWNET)``, which needs CAP_SYS_ADMIN: root; without it
a user namespace is tried first, as ``unshare -rn`` does, where SCHED_FIFO
is then not available), brings ``lo`` up and adds the multicast route, as
``unshare -n sh -c 'ip link set lo up; ip route add 224.0.0.0/4 dev lo; ...'``
does by hand.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import errno
import fcntl
import os
import socket
import struct

CLONE_NEWNET = 0x40000000
CLONE_NEWUSER = 0x10000000
IFF_UP = 0x1
IFF_LOOPBACK = 0x8
SIOCGIFFLAGS = 0x8913
SIOCSIFFLAGS = 0x8914
SIOCADDRT = 0x890B
RTF_UP = 0x0001
MULTICAST_NET = ("224.0.0.0", "240.0.0.0")  # 224.0.0.0/4: address, netmask


class NetnsError(OSError):
    """The private network namespace could not be made (one line)."""


def interfaces() -> list[tuple[str, int]]:
    """(name, flags) of every network interface of this process's namespace
    (``if_nameindex`` and ``SIOCGIFFLAGS`` act on the calling process's
    namespace, unlike /sys/class/net, which shows the namespace it was mounted in)."""
    found = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for _, name in socket.if_nameindex():
            request = struct.pack("16sH14x", name.encode()[:15], 0)
            try:
                flags = struct.unpack("16sH14x", fcntl.ioctl(sock, SIOCGIFFLAGS, request))[1]
            except OSError:
                flags = 0  # gone meanwhile, or unreadable: not a loopback
            found.append((name, flags))
    return found


def private_network_check(found: list[tuple[str, int]] | None = None) -> str | None:
    """None when every interface of this namespace is a loopback (nothing can
    leave it), else why not (the interfaces that reach out)."""
    found = interfaces() if found is None else found
    outside = [name for name, flags in found if not flags & IFF_LOOPBACK]
    if not found:
        return "this network namespace has no interface at all (bring lo up)"
    if outside:
        return (f"this process's network namespace reaches out through {', '.join(outside)}"
                " (not a private network namespace)")
    return None


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def _unshare(flags: int) -> None:
    if _libc().unshare(flags) != 0:
        code = ctypes.get_errno()
        raise OSError(code, os.strerror(code))


def _write(path: str, text: str) -> None:
    with open(path, "w") as handle:
        handle.write(text)


def _enter_user_namespace() -> None:
    """A user namespace in which this user is root, with a network namespace
    (what ``unshare -rn`` makes): CAP_NET_ADMIN over the new network only."""
    uid, gid = os.getuid(), os.getgid()
    _unshare(CLONE_NEWUSER | CLONE_NEWNET)
    _write("/proc/self/setgroups", "deny")
    _write("/proc/self/uid_map", f"0 {uid} 1")
    _write("/proc/self/gid_map", f"0 {gid} 1")


def _loopback_up(sock: socket.socket) -> None:
    request = struct.pack("16sH14x", b"lo", 0)
    flags = struct.unpack("16sH14x", fcntl.ioctl(sock, SIOCGIFFLAGS, request))[1]
    fcntl.ioctl(sock, SIOCSIFFLAGS, struct.pack("16sH14x", b"lo", flags | IFF_UP))


class _SockaddrIn(ctypes.Structure):
    _fields_ = [("family", ctypes.c_ushort), ("port", ctypes.c_ushort),
                ("addr", ctypes.c_ubyte * 4), ("zero", ctypes.c_ubyte * 8)]


class _RtEntry(ctypes.Structure):
    """``struct rtentry`` (<net/route.h>) for the SIOCADDRT ioctl."""

    _fields_ = [("rt_pad1", ctypes.c_ulong), ("rt_dst", _SockaddrIn),
                ("rt_gateway", _SockaddrIn), ("rt_genmask", _SockaddrIn),
                ("rt_flags", ctypes.c_ushort), ("rt_pad2", ctypes.c_short),
                ("rt_pad3", ctypes.c_ulong), ("rt_pad4", ctypes.c_void_p),
                ("rt_metric", ctypes.c_short), ("rt_dev", ctypes.c_char_p),
                ("rt_mtu", ctypes.c_ulong), ("rt_window", ctypes.c_ulong),
                ("rt_irtt", ctypes.c_ushort)]


def _sockaddr(address: str) -> _SockaddrIn:
    out = _SockaddrIn()
    out.family = socket.AF_INET
    out.addr[:] = list(socket.inet_aton(address))
    return out


def _multicast_route(sock: socket.socket) -> None:
    """``ip route add 224.0.0.0/4 dev lo``: the group's datagrams on the loopback."""
    entry = _RtEntry()
    entry.rt_dst = _sockaddr(MULTICAST_NET[0])
    entry.rt_genmask = _sockaddr(MULTICAST_NET[1])
    entry.rt_gateway = _sockaddr("0.0.0.0")
    entry.rt_flags = RTF_UP
    entry.rt_dev = b"lo"
    if _libc().ioctl(sock.fileno(), SIOCADDRT, ctypes.byref(entry)) != 0:
        code = ctypes.get_errno()
        if code != errno.EEXIST:
            raise OSError(code, os.strerror(code))


def enter_private_network() -> str:
    """Move this process into a new network namespace with only ``lo`` (up, the
    multicast route on it); returns what was done. NetnsError (one line) when
    the kernel refuses."""
    how = "network namespace"
    try:
        _unshare(CLONE_NEWNET)
    except OSError as exc:
        if exc.errno != errno.EPERM:
            raise NetnsError(f"unshare(CLONE_NEWNET) failed: {exc.strerror}") from exc
        try:
            _enter_user_namespace()
        except OSError as inner:
            raise NetnsError(
                "cannot make a private network namespace: unshare(CLONE_NEWNET) needs root "
                f"(CAP_SYS_ADMIN) and a user namespace was refused too ({inner.strerror or inner}"
                ")") from inner
        how = "user + network namespace (no SCHED_FIFO in it)"
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            _loopback_up(sock)
            _multicast_route(sock)
    except OSError as exc:
        raise NetnsError(f"the new network namespace's loopback: {exc.strerror or exc}") from exc
    reason = private_network_check()
    if reason is not None:  # cannot happen: a new namespace has only lo
        raise NetnsError(reason)
    return f"private {how}: lo up, 224.0.0.0/4 on lo"
