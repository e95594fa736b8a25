"""A node's access to its bus: sending and receiving with the accounting every
node needs (frames per ID, send and receive errors, rejected frames by reason),
and warnings rate-limited for loops that run at hundreds of Hz.

Non-blocking by contract: :meth:`BusPort.send` waits at most ``send_timeout_s``
(python-can's send timeout) and :meth:`BusPort.receive` only drains what has
already arrived, so a bus that fails or goes away never stalls a control loop;
it shows as counted errors (and as :attr:`BusPort.consecutive_send_errors`,
which the nodes turn into a fault).
"""
from __future__ import annotations

import logging
from typing import Any, Iterator

import can

from hil_common.ratelimit import RateLimitedLog

logger = logging.getLogger(__name__)


def hexkeys(counts: dict[int, int]) -> dict[str, int]:
    """Per-ID counts with JSON keys ``"0x0C8"``, sorted by ID."""
    return {f"0x{key:03X}": value for key, value in sorted(counts.items())}


class Rejections:
    """Frames a node refused, counted per reason, logged at most once per
    reason and ``interval_s``."""

    def __init__(self, node: str, log: RateLimitedLog) -> None:
        self.node = node
        self.by_reason: dict[str, int] = {}
        self.total = 0
        self._log = log

    def reject(self, reason: str, msg: can.Message | None, now_s: float, detail: str = "") -> None:
        self.by_reason[reason] = self.by_reason.get(reason, 0) + 1
        self.total += 1
        ident = "-" if msg is None else f"0x{msg.arbitration_id:03X}"
        self._log.warning("reject:" + reason, now_s, "%s rejected frame %s (%s)%s; %d rejected "
                          "so far", self.node, ident, reason, (": " + detail) if detail else "",
                          self.total)

    def summary(self) -> dict[str, int]:
        return dict(sorted(self.by_reason.items()))


class BusPort:
    """Send and receive on one python-can bus, with counts and bounded waits."""

    def __init__(self, bus: can.BusABC, node: str, *, send_timeout_s: float = 0.005,
                 log_interval_s: float = 1.0, logger_: logging.Logger | None = None) -> None:
        self.bus = bus
        self.node = node
        self.send_timeout_s = send_timeout_s  # longest a send may block [s]
        self.log = RateLimitedLog(logger_ or logger, log_interval_s)
        self.rejections = Rejections(node, self.log)
        self.sent: dict[int, int] = {}
        self.received: dict[int, int] = {}
        self.send_errors = 0
        self.receive_errors = 0
        self.consecutive_send_errors = 0

    def send(self, msg: can.Message, now_s: float) -> bool:
        """Send ``msg`` stamped with ``now_s``; False (counted, logged) if the bus refused it."""
        msg.timestamp = now_s
        try:
            self.bus.send(msg, timeout=self.send_timeout_s)
        except can.CanError as exc:
            self.send_errors += 1
            self.consecutive_send_errors += 1
            self.log.warning("send", now_s, "%s send of 0x%03X failed: %s (%d errors)",
                             self.node, msg.arbitration_id, exc, self.send_errors)
            return False
        self.consecutive_send_errors = 0
        self.sent[msg.arbitration_id] = self.sent.get(msg.arbitration_id, 0) + 1
        return True

    def receive(self, now_s: float) -> Iterator[can.Message]:
        """Every frame already received (non-blocking), counted per ID."""
        while True:
            try:
                msg = self.bus.recv(timeout=0.0)
            except can.CanError as exc:
                self.receive_errors += 1
                self.log.warning("recv", now_s, "%s bus receive failed: %s", self.node, exc)
                return
            if msg is None:
                return
            self.count_received(msg)
            yield msg

    def count_received(self, msg: can.Message) -> None:
        """Count a frame received outside :meth:`receive` (a blocking loop's recv)."""
        self.received[msg.arbitration_id] = self.received.get(msg.arbitration_id, 0) + 1

    def summary(self) -> dict[str, Any]:
        return {
            "frames_sent": hexkeys(self.sent),
            "frames_received": hexkeys(self.received),
            "rejected": self.rejections.summary(),
            "rejected_total": self.rejections.total,
            "send_errors": self.send_errors,
            "receive_errors": self.receive_errors,
        }
