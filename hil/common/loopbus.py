"""python-can's ``udp_multicast`` bus as the bench's bus between processes on a
host without the kernel's CAN, inside a private network namespace only
(:mod:`hil.common.netns`).

:class:`NamespacedMulticastBus` is python-can's ``UdpMulticastBus`` with two
changes:

* it opens only when every interface of the process's network namespace is
  a loopback (refused otherwise, with the reason): its datagrams cannot
  leave the machine;
* it hears its own group only (``IP_MULTICAST_ALL`` off: Linux would hand it
  every group joined on its port), so several buses can share a port;
* it does not hand a process its own frames back. A multicast socket
  receives what it sent (the group's loop-back, which is how the processes
  of one host hear each other), where a CAN controller (SocketCAN with
  ``receive_own_messages=False``) does not; each bus stamps the frames it
  sends with a tag of its own in the datagram's channel field and drops
  those on receipt. Received frames carry the group as their channel.

Timestamps are the kernel's receive stamps (``SO_TIMESTAMPNS``, the
``time.time()`` base), as on SocketCAN. The default group is python-can's
IPv4 one (239.74.163.2; the namespace's route is for 224.0.0.0/4), the TTL 1.
"""
from __future__ import annotations

import os
import socket
import time
import uuid
from typing import Any

import can
from can.interfaces.udp_multicast.bus import UdpMulticastBus

#: python-can's name of the interface this bus implements
INTERFACE = "udp_multicast"
DEFAULT_GROUP = UdpMulticastBus.DEFAULT_GROUP_IPv4
IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)  # <linux/in.h>
RECEIVE_BUFFER_BYTES = 4 << 20  # ~15 s of the bench's ~260 frames/s (skb truesize ~1 KB)


class OutsidePrivateNetwork(can.CanInitializationError):
    """udp_multicast refused: this process's network reaches out (one line)."""


class NamespacedMulticastBus(UdpMulticastBus):
    """See the module doc. ``channel``: the multicast group (IPv4)."""

    hil_interface = INTERFACE  # what hil.common.bus.bus_identity reports

    def __init__(self, channel: str = DEFAULT_GROUP, port: int = 43113, hop_limit: int = 1,
                 **kwargs: Any) -> None:
        from hil.common.netns import private_network_check

        reason = private_network_check()
        if reason is not None:
            raise OutsidePrivateNetwork(
                f"udp_multicast is refused here: {reason}; its frames would reach the "
                "network. Run inside a private network namespace: hil run/timing --netns "
                "(root), or unshare -n (lo up, ip route add 224.0.0.0/4 dev lo)")
        if hop_limit != 1:
            raise can.CanInitializationError(f"hop_limit must be 1 (got {hop_limit!r})")
        super().__init__(channel=channel, port=port, hop_limit=1, **kwargs)
        # Linux hands a socket the datagrams of every group joined on its port
        # (IP_MULTICAST_ALL, on by default): several buses on one port (the
        # chain's link, car and ADAS groups) would hear each other
        sock = self._multicast._socket
        try:
            sock.setsockopt(socket.IPPROTO_IP, IP_MULTICAST_ALL, 0)
        except OSError as exc:
            self.shutdown()
            raise can.CanInitializationError(f"IP_MULTICAST_ALL: {exc}") from exc
        # a receiver descheduled for a while (a loaded host) must not lose frames:
        # the default buffer holds ~1 s of the bench's traffic; in its own network
        # namespace the process may raise it beyond rmem_max (CAP_NET_ADMIN there)
        for option in (getattr(socket, "SO_RCVBUFFORCE", 33), socket.SO_RCVBUF):
            try:
                sock.setsockopt(socket.SOL_SOCKET, option, RECEIVE_BUFFER_BYTES)
                break
            except OSError:
                continue
        self.receive_buffer_bytes = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        self.channel = channel
        self.channel_info = f"udp_multicast {channel}:{port} (private network namespace)"
        self._tag = f"hil:{os.getpid()}:{uuid.uuid4().hex[:12]}"
        self.own_dropped = 0  # own frames the group looped back (not handed up)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        own = can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                          is_extended_id=msg.is_extended_id,
                          is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame,
                          channel=self._tag, dlc=msg.dlc, data=msg.data, is_fd=msg.is_fd,
                          bitrate_switch=msg.bitrate_switch,
                          error_state_indicator=msg.error_state_indicator, check=False)
        super().send(own, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = None if timeout is None else time.monotonic() + timeout
        wait = timeout
        while True:
            msg, filtered = super()._recv_internal(wait)
            if msg is None:
                return None, filtered
            if msg.channel != self._tag:
                msg.channel = self.channel
                return msg, filtered
            # an own frame: the next one may already wait behind it (a drain with
            # timeout 0 must not stop here)
            self.own_dropped += 1
            if deadline is not None:
                wait = max(0.0, deadline - time.monotonic())
