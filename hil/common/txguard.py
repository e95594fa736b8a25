"""Bounded-retry send: a full transmit queue costs a few retries, never the loop.

``bus.send(msg, timeout=t)`` on SocketCAN either fails at once with
``ENOBUFS`` (the interface's queue, ``txqueuelen``, is full) or, with
``t > 0``, blocks in ``select`` up to ``t`` waiting for room in the socket's
send buffer and then raises ``"Transmit buffer full"``. Neither suits a 1 kHz
loop: the first loses the frame on the first refusal, the second can block
for the whole timeout. :func:`send_bounded` is the middle way:

* every attempt is ``bus.send(msg, timeout=send_timeout_s)`` (default 0: the
  driver never blocks);
* on ``tx_queue_full`` (ENOBUFS, EAGAIN, "Transmit buffer full", a send
  timeout) it retries, at most ``max_retries`` times and only while less than
  ``budget_s`` of wall time has passed since the first attempt, waiting
  ``retry_wait_s`` between attempts (``wait=None``: retry at once, for
  simulated time where waiting changes nothing);
* any other failure (down, gone, other) is not retried, and while the
  ``health`` says ``bus_off`` or ``down`` there is exactly one attempt (a
  success then shows the bus is back; retrying into a dead bus is useless);
* it never raises :class:`can.CanError`: the outcome says whether the frame
  went out, and :class:`TxStats` counts sends, retries, frames given up
  (``dropped``) and failures by condition; every failed attempt and every
  success is reported to the :class:`~hil.common.buserrors.BusHealth`.

Worst-case time in one call: ``budget_s`` + one ``retry_wait_s`` overshoot +
(max_retries + 1) driver calls of ``send_timeout_s`` each. Defaults (2
retries, 0.5 ms budget, 0.1 ms wait) keep that well inside one 1 ms plant step.

A frame given up is gone: the caller decides (a periodic state frame is
simply superseded by the next sample; a command frame's loss is what the
receiver's timeout supervision is for). Retrying later, from the caller's
next cycle, would send a stale value and is deliberately not offered.
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import can

from hil.common import buserrors as be


@dataclass
class TxStats:
    """Counts of one sender (all attempts, whatever the outcome)."""

    sent: int = 0  # frames that went out
    attempts: int = 0  # bus.send calls
    retries: int = 0  # attempts after a tx_queue_full
    dropped: int = 0  # frames given up after tx_queue_full (retries or budget exhausted)
    failed: dict[str, int] = field(default_factory=dict)  # frames lost to other conditions
    skipped_retries: int = 0  # tx_queue_full not retried because the bus was bus_off/down

    def as_dict(self) -> dict[str, Any]:
        return {"sent": self.sent, "attempts": self.attempts, "retries": self.retries,
                "dropped": self.dropped, "failed": dict(sorted(self.failed.items())),
                "skipped_retries": self.skipped_retries}


class SendOutcome(NamedTuple):
    sent: bool
    attempts: int
    condition: str | None  # None if sent, else the condition of the last failure
    error: BaseException | None  # the last exception, for a log line


def send_bounded(bus: can.BusABC, msg: can.Message, now_s: float, *,
                 stats: TxStats | None = None, health: be.BusHealth | None = None,
                 max_retries: int = 2, budget_s: float = 0.0005,
                 retry_wait_s: float = 0.0001, send_timeout_s: float = 0.0,
                 wall: Callable[[], float] = time.monotonic,
                 wait: Callable[[float], Any] | None = time.sleep) -> SendOutcome:
    """Send ``msg`` with bounded retries on a full transmit queue (module doc).

    ``now_s`` is the caller's clock time, used only for the health events."""
    if max_retries < 0 or not (math.isfinite(budget_s) and budget_s >= 0):
        raise ValueError("max_retries and budget_s must be >= 0")
    stats = stats if stats is not None else TxStats()
    started = wall()
    attempts = 0
    while True:
        attempts += 1
        stats.attempts += 1
        try:
            bus.send(msg, timeout=send_timeout_s)
        except can.CanError as exc:
            condition = be.classify_exception(exc)
            if health is not None:
                health.feed(now_s, condition)
            if condition not in be.RETRIABLE:
                stats.failed[condition] = stats.failed.get(condition, 0) + 1
                return SendOutcome(False, attempts, condition, exc)
            if health is not None and health.state in (be.BUS_OFF, be.DOWN):
                stats.skipped_retries += 1
                stats.dropped += 1
                return SendOutcome(False, attempts, condition, exc)
            elapsed = wall() - started
            if attempts > max_retries or elapsed >= budget_s:
                stats.dropped += 1
                return SendOutcome(False, attempts, condition, exc)
            stats.retries += 1
            if wait is not None and retry_wait_s > 0:
                wait(min(retry_wait_s, budget_s - elapsed))
            continue
        stats.sent += 1
        if health is not None:
            health.feed(now_s, be.TX_OK)
        return SendOutcome(True, attempts, None, None)


class BoundedSender:
    """:func:`send_bounded` with its parameters and counts kept: one per node.

    >>> sender = BoundedSender(bus, health)
    >>> if not sender.send(msg, now).sent: ...
    """

    def __init__(self, bus: can.BusABC, health: be.BusHealth | None = None, *,
                 max_retries: int = 2, budget_s: float = 0.0005, retry_wait_s: float = 0.0001,
                 send_timeout_s: float = 0.0, wall: Callable[[], float] = time.monotonic,
                 wait: Callable[[float], Any] | None = time.sleep) -> None:
        if max_retries < 0 or not (math.isfinite(budget_s) and budget_s >= 0):
            raise ValueError("max_retries and budget_s must be >= 0")
        self.bus = bus
        self.health = health
        self.stats = TxStats()
        self._params: dict[str, Any] = {"max_retries": max_retries, "budget_s": budget_s,
                        "retry_wait_s": retry_wait_s, "send_timeout_s": send_timeout_s,
                        "wall": wall, "wait": wait}

    def send(self, msg: can.Message, now_s: float) -> SendOutcome:
        return send_bounded(self.bus, msg, now_s, stats=self.stats, health=self.health,
                            **self._params)
