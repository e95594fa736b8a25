"""A node's access to its bus: sending and receiving with the accounting every
node needs (frames per ID, send and receive errors, rejected frames by reason),
the bus's health, and warnings rate-limited for loops that run at hundreds of Hz.

Non-blocking by contract: :meth:`BusPort.send` retries a full transmit queue
only within a small budget (:mod:`hil.common.txguard`) and :meth:`BusPort.receive`
only drains what has already arrived, so a bus that fails or goes away never
stalls a control loop. Error frames and send/receive errors feed the port's
:class:`~hil.common.buserrors.BusHealth` (bus-off, error-passive, interface
down, and the recovery after them); the nodes act on ``port.health.usable``.
Error frames are not handed to the node (they are the bus's news, not data).
"""
from __future__ import annotations

import logging
from collections.abc import Iterator
from typing import Any

import can

from hil.common.buserrors import RX_OK, BusHealth
from hil.common.idcounts import IdCounts
from hil.common.ratelimit import RateLimitedLog
from hil.common.txguard import BoundedSender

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


def _frozen_wall() -> float:
    """The wall clock of a send on simulated time: it does not move."""
    return 0.0


class BusPort:
    """Send and receive on one python-can bus, with counts, health and bounded waits.

    ``realtime`` False, or :meth:`use_simulated_time` once the node is built
    (the embedded runners do so for theirs): a full transmit queue is retried at
    once, and only the retry count bounds the retries (waiting, or a wall-clock
    budget, would change nothing on a simulated clock but make the count
    depend on how busy the host is)."""

    def __init__(self, bus: can.BusABC, node: str, *, log_interval_s: float = 1.0,
                 logger_: logging.Logger | None = None, realtime: bool = True,
                 health: BusHealth | None = None) -> None:
        import time

        self.bus = bus
        self.node = node
        self.log = RateLimitedLog(logger_ or logger, log_interval_s)
        self.rejections = Rejections(node, self.log)
        self.health = health if health is not None else BusHealth()
        self._sender = BoundedSender(bus, self.health, wait=time.sleep if realtime else None,
                                     wall=time.monotonic if realtime else _frozen_wall)
        # frames per ID, bounded (hil.common.idcounts): the node's matrix exactly
        self.sent = IdCounts()
        self.received = IdCounts()
        self.send_errors = 0
        self.receive_errors = 0
        self.error_frames = 0
        self.consecutive_send_errors = 0

    def use_simulated_time(self) -> None:
        """This port's node runs on a simulated clock (the embedded runners): a
        full transmit queue is retried at once and only the retry count bounds
        the retries (class doc); the counts so far are kept."""
        stats = self._sender.stats
        self._sender = BoundedSender(self.bus, self.health, wait=None, wall=_frozen_wall)
        self._sender.stats = stats

    def send(self, msg: can.Message, now_s: float) -> bool:
        """Send ``msg`` stamped with ``now_s``; False (counted, logged) if the bus refused it."""
        msg.timestamp = now_s
        outcome = self._sender.send(msg, now_s)
        if not outcome.sent:
            self.send_errors += 1
            self.consecutive_send_errors += 1
            self.log.warning("send", now_s, "%s send of 0x%03X failed (%s): %s (%d errors)",
                             self.node, msg.arbitration_id, outcome.condition, outcome.error,
                             self.send_errors)
            return False
        self.consecutive_send_errors = 0
        self.sent.add(msg.arbitration_id)
        return True

    def receive(self, now_s: float) -> Iterator[can.Message]:
        """Every frame already received (non-blocking), counted per ID; error
        frames go to the health, not to the caller."""
        while True:
            try:
                msg = self.bus.recv(timeout=0.0)
            except can.CanError as exc:
                self.on_receive_error(now_s, exc)
                return
            if msg is None:
                return
            if self.accept(msg, now_s):
                yield msg

    def on_receive_error(self, now_s: float, exc: Exception) -> None:
        self.receive_errors += 1
        condition = self.health.on_exception(now_s, exc)
        self.log.warning("recv", now_s, "%s bus receive failed (%s): %s", self.node, condition,
                         exc)

    def accept(self, msg: can.Message, now_s: float) -> bool:
        """Count a received frame (also one a blocking loop got from ``bus.recv``):
        True for a data frame, False for an error frame (fed to the health)."""
        if msg.is_error_frame:
            self.error_frames += 1
            report = self.health.on_error_frame(now_s, msg)
            self.log.warning("error_frame", now_s, "%s bus error frame: %s (bus %s)", self.node,
                             report.describe(), self.health.state)
            return False
        self.received.add(msg.arbitration_id)
        self.health.feed(now_s, RX_OK)
        return True

    def know(self, ids) -> None:
        """The IDs of the node's CAN matrix: counted exactly, whatever else comes."""
        ids = list(ids)
        self.sent.know(ids)
        self.received.know(ids)

    def tick(self, now_s: float) -> str:
        """The health's time-driven transitions; returns its state."""
        return self.health.tick(now_s)

    def summary(self) -> dict[str, Any]:
        return {
            "frames_sent": hexkeys(self.sent),
            "frames_received": hexkeys(self.received),
            **({"frames_received_other": self.received.other_summary()}
               if self.received.other_frames else {}),
            "rejected": self.rejections.summary(),
            "rejected_total": self.rejections.total,
            "send_errors": self.send_errors,
            "receive_errors": self.receive_errors,
            "error_frames": self.error_frames,
            "transmit": self._sender.stats.as_dict(),
            "bus_health": self.health.summary(),
        }
