"""Live listener on python-can's virtual bus: counts everything, never sends, reports drops."""
from __future__ import annotations

import threading
import time
import uuid

import can
import pytest

from hil.busload.listener import BusLoadListener
from hil.busload.meter import BusLoadMeter
from hil.common.framelen import message_length
from tests.waiting import wait_until


class NoSendBus:
    """Wraps a bus; any send is a test failure (the listener must be passive)."""

    def __init__(self, bus):
        self._bus = bus
        self.sent = 0

    def recv(self, timeout=None):
        return self._bus.recv(timeout)

    def send(self, msg, timeout=None):  # pragma: no cover - must never be called
        self.sent += 1
        raise AssertionError("the bus-load listener sent a frame")


@pytest.fixture
def channel():
    return f"busload-{uuid.uuid4().hex[:8]}"


def test_listener_counts_every_frame_and_never_sends(channel):
    rx = can.Bus(interface="virtual", channel=channel)
    tx = can.Bus(interface="virtual", channel=channel)
    try:
        bus = NoSendBus(rx)
        meter = BusLoadMeter(500_000, windows=(0.1, 1.0))
        listener = BusLoadListener(bus, meter).start()
        sent = []
        for k in range(2000):
            msg = can.Message(arbitration_id=0x100 + (k % 3), is_extended_id=False,
                              data=k.to_bytes(2, "little") + bytes(6))
            tx.send(msg)
            sent.append(msg)
        assert wait_until(lambda: listener.processed == len(sent), 10.0)
        stats = listener.stop()
    finally:
        tx.shutdown()
        rx.shutdown()
    assert bus.sent == 0
    assert stats["received"] == stats["processed"] == 2000
    assert stats["dropped"] == 0 and stats["error"] is None
    assert meter.bits == sum(message_length(m) for m in sent)
    one_second = [w for w in listener.windows if w["window_s"] == 1.0]
    assert sum(w["frames"] for w in one_second) == 2000
    assert sum(w["by_id"].get("0x101", {}).get("frames", 0) for w in one_second) == 667
    assert all("listener_dropped" in w for w in listener.windows)


def test_listener_reports_its_own_drops(channel):
    rx = can.Bus(interface="virtual", channel=channel)
    tx = can.Bus(interface="virtual", channel=channel)
    gate = threading.Event()

    class SlowMeter(BusLoadMeter):
        def add(self, timestamp_s, msg):  # the worker stalls until released
            gate.wait(10.0)
            return super().add(timestamp_s, msg)

    try:
        meter = SlowMeter(500_000, windows=(1.0,))
        listener = BusLoadListener(rx, meter, queue_size=10).start()
        for k in range(200):
            tx.send(can.Message(arbitration_id=0x10, is_extended_id=False, data=bytes([k % 256])))
        assert wait_until(lambda: listener.received == 200, 10.0)
        gate.set()
        assert wait_until(lambda: listener.processed + listener.dropped == 200, 10.0)
        stats = listener.stop()
    finally:
        gate.set()
        tx.shutdown()
        rx.shutdown()
    assert stats["dropped"] > 0
    assert stats["processed"] + stats["dropped"] == stats["received"] == 200
    assert meter.frames == stats["processed"]


def test_bus_error_stops_the_listener_with_the_reason():
    class BrokenBus:
        def recv(self, timeout=None):
            raise can.CanOperationError("interface went down")

    meter = BusLoadMeter(500_000)
    listener = BusLoadListener(BrokenBus(), meter).start()
    assert wait_until(lambda: listener.failed, 10.0)
    stats = listener.stop()
    assert "interface went down" in stats["error"]


def test_silent_bus_still_closes_windows(channel):
    rx = can.Bus(interface="virtual", channel=channel)
    tx = can.Bus(interface="virtual", channel=channel)
    try:
        listener = BusLoadListener(rx, BusLoadMeter(500_000, windows=(0.1,)), poll_s=0.02)
        listener.start()
        tx.send(can.Message(arbitration_id=0x10, is_extended_id=False, data=b"\x01"))
        # one with the frame, then empty
        assert wait_until(lambda: len(listener.windows) >= 3, 10.0)
        listener.stop(flush=False)
    finally:
        tx.shutdown()
        rx.shutdown()
    assert listener.windows[0]["frames"] == 1
    assert all(w["frames"] == 0 for w in listener.windows[1:3])


def test_cli_listen_writes_window_lines(channel, tmp_path, capsys):
    from hil.cli import main

    tx = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()

    def send():
        while not stop.is_set():
            tx.send(can.Message(arbitration_id=0x0C8, is_extended_id=False, data=bytes(4)))
            time.sleep(0.005)

    sender = threading.Thread(target=send)
    out = tmp_path / "load.jsonl"
    try:
        sender.start()
        rc = main(["busload", "--live", "-i", "virtual", "-c", channel, "--duration", "2.5",
                   "--window", "0.1", "--jsonl", str(out)])
    finally:
        stop.set()
        sender.join()
        tx.shutdown()
    assert rc == 0
    import json

    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert {w["window_s"] for w in lines} == {0.1, 1.0}
    assert sum(w["frames"] for w in lines if w["window_s"] == 0.1) > 100
    assert all(w["by_class"]["traction"]["frames"] == w["frames"] for w in lines)
    printed = capsys.readouterr()
    assert "load" in printed.out and '"dropped": 0' in printed.err


def test_cli_listen_rejects_bad_configuration(capsys):
    from hil.cli import main

    assert main(["busload", "--live", "-c", "x", "-i", "udp_multicast"]) == 2
    assert "refused" in capsys.readouterr().err
    assert main(["busload", "--live", "-c", "x", "a.log"]) == 2


def test_cli_old_listen_spelling_still_works_and_says_so(channel, tmp_path, capsys):
    """``--listen CHANNEL --interface I --seconds S`` (before the one grammar):
    the same live listener, and one deprecation line per old option."""
    from hil.cli import main

    rc = main(["busload", "--listen", channel, "--interface", "virtual", "--seconds", "0.3"])
    err = capsys.readouterr().err
    assert rc == 0
    assert "hil busload: --listen is deprecated, use --channel" in err
    assert "hil busload: --seconds is deprecated, use --duration" in err
    assert err.count("deprecated") == 2  # --interface is the one grammar's own option
