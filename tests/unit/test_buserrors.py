"""Error-frame and errno classification, the BusHealth machine, bounded-retry send."""
from __future__ import annotations

import errno
import os
import random
import re
import types
import uuid
from pathlib import Path

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.common import buserrors as be
from hil.common.clock import SimulatedClock
from hil.common.faultbus import FaultInjectingBus
from hil.common.txguard import BoundedSender, TxStats, send_bounded

ERROR_H = Path("/usr/include/linux/can/error.h")


def err(classes: int, data: bytes = bytes(8)) -> can.Message:
    return can.Message(arbitration_id=classes, is_extended_id=False, is_error_frame=True,
                       dlc=len(data), data=data)


def crtl(status: int) -> can.Message:
    return err(be.CAN_ERR_CRTL, bytes([0, status, 0, 0, 0, 0, 0, 0]))


# --------------------------------------------------------------------------- error frames
@pytest.mark.skipif(not ERROR_H.is_file(), reason="kernel header linux/can/error.h not installed")
def test_constants_match_the_kernel_header():
    text = ERROR_H.read_text()
    defined = {name: int(value, 16) for name, value in
               re.findall(r"#define\s+(CAN_ERR_\w+|CAN_\w+_THRESHOLD)\s+(0x[0-9A-Fa-f]+|\d+)",
                          text) if value.startswith("0x")}
    defined.update({name: int(value) for name, value in
                    re.findall(r"#define\s+(CAN_\w+)\s+(\d+)\b", text)})
    names = [n for n in dir(be) if n.startswith("CAN_ERR_") or n.endswith("_THRESHOLD")]
    checked = 0
    for name in names:
        if name in ("CAN_ERR_FLAG", "CAN_ERR_CLASS_MASK"):
            continue  # CAN_ERR_FLAG lives in linux/can.h; the class mask is ours
        assert getattr(be, name) == defined[name], name
        checked += 1
    assert checked >= 20


@pytest.mark.parametrize("classes, data, conditions", [
    (be.CAN_ERR_TX_TIMEOUT, bytes(8), ("tx_timeout",)),
    (be.CAN_ERR_LOSTARB, bytes([5, 0, 0, 0, 0, 0, 0, 0]), ("lost_arbitration",)),
    (be.CAN_ERR_CRTL, bytes([0, be.CAN_ERR_CRTL_RX_WARNING, 0, 0, 0, 0, 0, 0]), ("warning",)),
    (be.CAN_ERR_CRTL, bytes([0, be.CAN_ERR_CRTL_TX_PASSIVE, 0, 0, 0, 0, 0, 0]),
     ("error_passive",)),
    (be.CAN_ERR_CRTL, bytes([0, be.CAN_ERR_CRTL_TX_WARNING | be.CAN_ERR_CRTL_RX_PASSIVE,
                             0, 0, 0, 0, 0, 0]), ("error_passive",)),
    (be.CAN_ERR_CRTL, bytes([0, be.CAN_ERR_CRTL_ACTIVE, 0, 0, 0, 0, 0, 0]), ("active",)),
    (be.CAN_ERR_CRTL, bytes([0, be.CAN_ERR_CRTL_RX_OVERFLOW, 0, 0, 0, 0, 0, 0]),
     ("rx_overflow",)),
    (be.CAN_ERR_CRTL, bytes([0, be.CAN_ERR_CRTL_TX_OVERFLOW | be.CAN_ERR_CRTL_TX_WARNING,
                             0, 0, 0, 0, 0, 0]), ("tx_overflow", "warning")),
    (be.CAN_ERR_CRTL, bytes(8), ("controller_error",)),
    (be.CAN_ERR_PROT, bytes([0, 0, 0x08, 0x19, 0, 0, 0, 0]), ("protocol_error",)),
    (be.CAN_ERR_BUSERROR, bytes(8), ("protocol_error",)),
    (be.CAN_ERR_PROT | be.CAN_ERR_BUSERROR, bytes(8), ("protocol_error",)),
    (be.CAN_ERR_TRX, bytes([0, 0, 0, 0, 0x04, 0, 0, 0]), ("transceiver",)),
    (be.CAN_ERR_ACK, bytes(8), ("no_ack",)),
    (be.CAN_ERR_BUSOFF, bytes(8), ("bus_off",)),
    (be.CAN_ERR_RESTARTED, bytes(8), ("restarted",)),
    (be.CAN_ERR_BUSOFF | be.CAN_ERR_RESTARTED, bytes(8), ("restarted", "bus_off")),
    (be.CAN_ERR_CNT, bytes(8), ()),
    (be.CAN_ERR_PROT | be.CAN_ERR_ACK | be.CAN_ERR_CRTL | be.CAN_ERR_CNT,
     bytes([0, be.CAN_ERR_CRTL_TX_PASSIVE, 0x80, 0x19, 0, 0, 136, 0]),
     ("error_passive", "protocol_error", "no_ack")),
])
def test_error_frame_classes(classes, data, conditions):
    report = be.classify_error_frame(err(classes, data))
    assert report.conditions == conditions
    assert report.classes == classes
    assert report.describe().startswith("error frame 0x")


def test_error_frame_details_and_counters():
    report = be.classify_error_frame(err(
        be.CAN_ERR_LOSTARB | be.CAN_ERR_PROT | be.CAN_ERR_TRX | be.CAN_ERR_CNT,
        bytes([7, 0, 0x04, 0x0A, 0x70, 0, 97, 12])))
    assert (report.lost_arbitration_bit, report.protocol_type, report.protocol_location,
            report.transceiver, report.tx_error_count, report.rx_error_count) == (
        7, 0x04, 0x0A, 0x70, 97, 12)
    assert "TEC 97, REC 12" in report.describe()
    assert be.classify_error_frame(err(be.CAN_ERR_PROT)).tx_error_count is None


def test_short_error_frame_reads_missing_bytes_as_zero():
    report = be.classify_error_frame(err(be.CAN_ERR_CRTL | be.CAN_ERR_CNT, b"\x00"))
    assert report.conditions == ("controller_error",)
    assert (report.tx_error_count, report.rx_error_count) == (0, 0)


def test_data_frame_is_not_classified():
    with pytest.raises(ValueError, match="not an error frame"):
        be.classify_error_frame(can.Message(arbitration_id=0x40, data=bytes(8)))


# --------------------------------------------------------------------------- exceptions
def socketcan_error(code: int, path: str) -> can.CanOperationError:
    """The exception python-can's own socketcan code raises for ``code``: its
    ``SocketcanBus._send_once`` / ``capture_message`` on a socket failing so."""
    from can.interfaces.socketcan import socketcan

    class FailingSocket:
        def send(self, data):
            raise OSError(code, os.strerror(code))

        def recvmsg(self, *args):
            raise OSError(code, os.strerror(code))
    fake = types.SimpleNamespace(channel="vcan0", socket=FailingSocket())
    with pytest.raises(can.CanOperationError) as info:
        if path == "send":
            socketcan.SocketcanBus._send_once(fake, bytes(16))
        else:
            socketcan.capture_message(fake.socket)
    return info.value


@pytest.mark.parametrize("code, path, condition", [
    (errno.ENOBUFS, "send", "tx_queue_full"),
    (errno.EAGAIN, "send", "tx_queue_full"),
    (errno.ENETDOWN, "send", "down"),
    (errno.ENETDOWN, "recv", "down"),
    (errno.ENXIO, "send", "gone"),
    (errno.ENODEV, "recv", "gone"),
    (errno.EBADF, "send", "other_error"),
    (errno.EINVAL, "send", "other_error"),
])
def test_python_can_socketcan_errors_classified(code, path, condition):
    exc = socketcan_error(code, path)
    assert exc.error_code == code
    assert be.exception_errno(exc) == code
    assert be.classify_exception(exc) == condition


def test_other_exception_shapes():
    assert be.classify_exception(can.CanOperationError("Transmit buffer full")) == "tx_queue_full"
    assert be.classify_exception(can.CanTimeoutError("send timed out")) == "tx_queue_full"
    assert be.classify_exception(OSError(errno.ENETDOWN, "down")) == "down"
    try:
        try:
            raise OSError(errno.ENOBUFS, "no buffer")
        except OSError as inner:
            raise can.CanOperationError("wrapped") from inner
    except can.CanOperationError as exc:
        assert be.classify_exception(exc) == "tx_queue_full"
    bus = can.Bus(interface="virtual", channel=f"be-{uuid.uuid4().hex[:8]}")
    bus.shutdown()
    with pytest.raises(can.CanOperationError) as info:
        bus.send(can.Message(arbitration_id=1))
    assert be.classify_exception(info.value) == "other_error"


# --------------------------------------------------------------------------- BusHealth
def states(health: be.BusHealth) -> list[tuple[float, str]]:
    return [(t.t_s, t.new) for t in health.transitions]


def test_transient_fault_holds_warning_then_clears():
    health = be.BusHealth(warning_hold_s=1.0)
    assert (health.state, health.usable) == ("ok", True)
    health.feed(1.0, "tx_queue_full")
    assert (health.state, health.usable) == ("warning", True)
    assert health.tick(1.999) == "warning"
    assert health.tick(2.0) == "ok"
    assert states(health) == [(1.0, "warning"), (2.0, "ok")]


def test_controller_warning_level_clears_on_active_report_only():
    health = be.BusHealth(warning_hold_s=0.1)
    health.on_error_frame(1.0, crtl(be.CAN_ERR_CRTL_TX_WARNING))
    assert health.tick(5.0) == "warning"
    health.on_error_frame(5.0, crtl(be.CAN_ERR_CRTL_ACTIVE))
    assert health.state == "ok"


def test_bus_off_needs_restart_evidence_then_recovery_time():
    health = be.BusHealth(recovery_s=1.0)
    health.on_error_frame(1.0, err(be.CAN_ERR_BUSOFF))
    assert (health.state, health.usable) == ("bus_off", False)
    health.feed(1.1, "tx_ok")  # a send may succeed into a stopped queue: not evidence
    assert health.state == "bus_off"
    health.on_error_frame(1.2, err(be.CAN_ERR_RESTARTED))
    assert (health.state, health.usable) == ("recovering", False)
    health.feed(1.3, "rx_ok")  # the recovery clock starts at the first success
    health.feed(2.29, "rx_ok")
    assert health.state == "recovering"
    health.feed(2.3, "tx_ok")
    assert (health.state, health.usable) == ("recovered", True)
    assert states(health) == [(1.0, "bus_off"), (1.2, "recovering"), (2.3, "recovered")]
    assert health.episodes == [{"kind": "bus_off", "start_s": 1.0, "end_s": 2.3}]
    assert health.acknowledge(2.4) and health.state == "ok"
    assert not health.acknowledge(2.5)


def test_received_frame_ends_bus_off_when_the_restart_frame_was_lost():
    health = be.BusHealth(recovery_s=0.5)
    health.feed(1.0, "bus_off")
    health.feed(2.0, "rx_ok")
    assert health.state == "recovering"
    health.feed(2.5, "rx_ok")
    assert health.state == "recovered"


def test_any_fault_restarts_the_recovery_clock():
    health = be.BusHealth(recovery_s=1.0, warning_hold_s=0.1)
    health.feed(1.0, "bus_off")
    health.feed(1.0, "restarted")
    health.feed(1.0, "rx_ok")
    health.feed(1.5, "protocol_error")
    health.feed(1.6, "rx_ok")
    health.feed(2.5, "rx_ok")
    assert health.state == "recovering"
    health.feed(2.6, "rx_ok")
    assert health.state == "recovered"
    health.feed(2.7, "lost_arbitration")  # normal CAN operation: no effect
    assert health.state == "recovered" and health.counts["lost_arbitration"] == 1


def test_down_recovers_on_traffic():
    health = be.BusHealth(recovery_s=0.2)
    exc = socketcan_error(errno.ENETDOWN, "send")
    assert health.on_exception(1.0, exc) == "down"
    assert (health.state, health.usable) == ("down", False)
    health.feed(1.5, "tx_ok")
    assert health.state == "recovering"
    health.feed(1.7, "tx_ok")
    assert health.state == "recovered"
    health.on_exception(2.0, socketcan_error(errno.ENODEV, "recv"))
    assert health.state == "down" and health.counts["gone"] == 1
    assert [e["kind"] for e in health.episodes] == ["down", "down"]


def test_error_passive_steps_down_through_warning():
    health = be.BusHealth(recovery_s=0.5, warning_hold_s=0.1)
    health.on_error_frame(1.0, crtl(be.CAN_ERR_CRTL_RX_PASSIVE))
    assert health.state == "error_passive" and not health.usable
    health.feed(1.1, "rx_ok")
    assert health.state == "error_passive"  # traffic alone does not end it
    health.on_error_frame(1.2, crtl(be.CAN_ERR_CRTL_RX_WARNING))
    assert health.state == "recovering"
    health.feed(1.3, "rx_ok")
    health.feed(1.8, "rx_ok")
    assert health.state == "warning"  # recovered, but the level still says warning
    health.on_error_frame(1.9, crtl(be.CAN_ERR_CRTL_ACTIVE))
    assert health.state == "recovered"


def test_bus_state_only_escalates():
    health = be.BusHealth()
    assert health.on_bus_state(1.0, can.BusState.ACTIVE) == "ok"
    assert health.on_bus_state(1.1, can.BusState.PASSIVE) == "error_passive"
    assert health.on_bus_state(1.2, can.BusState.ACTIVE) == "error_passive"
    assert health.on_bus_state(1.3, can.BusState.ERROR) == "bus_off"
    assert health.on_bus_state(1.4, can.BusState.ERROR) == "bus_off"
    assert health.counts == {"error_passive": 1, "bus_off": 1}


def test_bad_health_input():
    health = be.BusHealth()
    health.feed(1.0, "rx_ok")
    with pytest.raises(ValueError, match="went back"):
        health.feed(0.5, "rx_ok")
    with pytest.raises(ValueError, match="finite"):
        health.tick(float("nan"))
    with pytest.raises(ValueError, match="unknown bus condition"):
        health.feed(2.0, "on_fire")
    with pytest.raises(ValueError):
        be.BusHealth(recovery_s=-1.0)


def test_transitions_are_bounded_and_counted():
    health = be.BusHealth(warning_hold_s=0.5, max_transitions=4)
    for k in range(10):
        health.feed(float(k), "rx_overflow")
        health.tick(k + 0.5)
    assert len(health.transitions) == 4 and health.transitions_dropped == 16
    assert health.summary()["counts"] == {"rx_overflow": 10}


_EVENTS = st.lists(st.tuples(st.floats(0.0, 0.3), st.sampled_from(be.CONDITIONS)),
                   max_size=60)


@settings(max_examples=300, deadline=None)
@given(_EVENTS)
def test_no_good_news_means_not_usable(events):
    """Safety invariant: after a bus-off, error-passive or down event, the bus is
    not usable again until an event that can end it (restart evidence, a
    controller report, traffic) and then recovery_s of clean traffic."""
    health = be.BusHealth(recovery_s=1.0, warning_hold_s=0.2)
    t = 0.0
    last_serious = None
    for dt, condition in events:
        t += dt
        health.feed(t, condition)
        assert health.state in be.STATES
        assert health.usable == (health.state in ("ok", "warning", "recovered"))
        if condition in ("bus_off", "error_passive", "down", "gone"):
            last_serious = t
        if last_serious is not None and t - last_serious < 1.0 - 1e-9:
            assert not health.usable


# --------------------------------------------------------------------------- send_bounded
def _wrapped(spec: str, seed: int = 0):
    channel = f"txguard-{uuid.uuid4().hex[:12]}"
    clock = SimulatedClock()
    bus = FaultInjectingBus(can.Bus(interface="virtual", channel=channel), spec, clock, seed)
    peer = can.Bus(interface="virtual", channel=channel)
    return clock, bus, peer


def test_bounded_retry_exact_against_recomputed_enobufs_draws():
    n, p, seed, retries = 300, 0.5, 3, 2
    clock, bus, peer = _wrapped("enobufs=0.5", seed)
    stats, health = TxStats(), be.BusHealth(warning_hold_s=0.0)
    outcomes = []
    for k in range(n):
        clock.set(k * 0.001)
        outcomes.append(send_bounded(
            bus, can.Message(arbitration_id=0x0C8, data=k.to_bytes(2, "little")), k * 0.001,
            stats=stats, health=health, max_retries=retries, budget_s=1.0,
            wall=lambda: 0.0, wait=None))
    rng = random.Random(f"faultbus/{seed}/tx:enobufs/0")
    expected_sent, expected_retries, expected_dropped, attempts = [], 0, 0, 0
    for k in range(n):
        for attempt in range(retries + 1):
            attempts += 1
            if rng.random() >= p:
                expected_sent.append(k)
                break
            if attempt < retries:
                expected_retries += 1
        else:
            expected_dropped += 1
    got = []
    while (msg := peer.recv(timeout=0.0)) is not None:
        got.append(int.from_bytes(bytes(msg.data), "little"))
    assert got == expected_sent == [k for k, o in enumerate(outcomes) if o.sent]
    assert (stats.sent, stats.retries, stats.dropped, stats.attempts) == (
        len(expected_sent), expected_retries, expected_dropped, attempts)
    assert health.counts["tx_queue_full"] == attempts - len(expected_sent)
    assert health.counts["tx_ok"] == len(expected_sent)
    assert bus.summary()["tx"]["enobufs"] == attempts - len(expected_sent)
    assert expected_dropped > 10 and expected_retries > 100
    bus.shutdown()
    peer.shutdown()


def test_retry_budget_bounds_the_time_spent():
    _clock, bus, peer = _wrapped("enobufs=1")
    ticks = iter(k * 0.0002 for k in range(100))  # each wall() read: 0.2 ms later
    waits: list[float] = []
    stats = TxStats()
    outcome = send_bounded(bus, can.Message(arbitration_id=1), 0.0, stats=stats,
                           max_retries=10, budget_s=0.0005, retry_wait_s=0.0001,
                           wall=lambda: next(ticks), wait=waits.append)
    # wall reads: start 0, after attempt 1: 0.2 ms, after 2: 0.4 ms, after 3: 0.6 ms >= budget
    assert (outcome.sent, outcome.attempts, outcome.condition) == (False, 3, "tx_queue_full")
    assert len(waits) == 2 and all(abs(w - 0.0001) < 1e-12 for w in waits)
    assert (stats.retries, stats.dropped) == (2, 1)
    bus.shutdown()
    peer.shutdown()


def test_wait_never_exceeds_the_remaining_budget():
    _clock, bus, peer = _wrapped("enobufs=1")
    ticks = iter([0.0, 0.00045, 0.0006])
    waits: list[float] = []
    send_bounded(bus, can.Message(arbitration_id=1), 0.0, max_retries=5, budget_s=0.0005,
                 retry_wait_s=0.0002, wall=lambda: next(ticks), wait=waits.append)
    assert len(waits) == 1 and abs(waits[0] - 0.00005) < 1e-12
    bus.shutdown()
    peer.shutdown()


def test_no_retry_on_down_and_one_attempt_while_bus_off():
    clock, bus, peer = _wrapped("down=0s+1s,busoff=2s+1s")
    health = be.BusHealth()
    sender = BoundedSender(bus, health, max_retries=5, budget_s=1.0, wall=lambda: 0.0,
                           wait=None)
    outcome = sender.send(can.Message(arbitration_id=1), 0.0)
    assert (outcome.sent, outcome.attempts, outcome.condition) == (False, 1, "down")
    assert isinstance(outcome.error, can.CanOperationError)
    with pytest.raises(can.CanOperationError) as info:  # the socket error of the down window
        bus.recv(timeout=0.0)
    assert info.value.error_code == errno.ENETDOWN
    clock.set(1.5)
    assert sender.send(can.Message(arbitration_id=1), 1.5).sent  # the interface is back
    assert health.state == "recovering"
    clock.set(2.0)
    bus.pump()
    while (msg := bus.recv(timeout=0.0)) is not None:
        if msg.is_error_frame:
            health.on_error_frame(2.0, msg)
    assert health.state == "bus_off"
    outcome = sender.send(can.Message(arbitration_id=1), 2.0)
    assert (outcome.sent, outcome.attempts) == (False, 1)
    assert sender.stats.as_dict() == {"sent": 1, "attempts": 3, "retries": 0, "dropped": 1,
                                      "failed": {"down": 1}, "skipped_retries": 1}
    clock.set(3.0)
    assert sender.send(can.Message(arbitration_id=1), 3.0).sent
    bus.shutdown()
    peer.shutdown()


def test_send_bounded_success_and_bad_parameters():
    _clock, bus, peer = _wrapped("")
    health = be.BusHealth()
    outcome = send_bounded(bus, can.Message(arbitration_id=5), 0.0, health=health)
    assert outcome == (True, 1, None, None)
    assert health.counts == {"tx_ok": 1}
    assert peer.recv(timeout=0.0).arbitration_id == 5
    with pytest.raises(ValueError):
        send_bounded(bus, can.Message(arbitration_id=5), 0.0, max_retries=-1)
    with pytest.raises(ValueError):
        BoundedSender(bus, budget_s=float("inf"))
    bus.shutdown()
    peer.shutdown()


def test_a_port_on_simulated_time_retries_by_count_alone():
    """The embedded runners' ports (BusPort.use_simulated_time): every refused
    send is tried max_retries + 1 = 3 times whatever the wall clock does, and the
    counts from before the switch are kept."""
    from hil.common.port import BusPort

    clock, bus, peer = _wrapped("enobufs=1")
    port = BusPort(bus, "node")
    port._sender.stats.sent = 7  # noqa: SLF001 - a count from before the switch
    port.use_simulated_time()
    for k in range(5):
        clock.set(k * 0.001)
        assert not port.send(can.Message(arbitration_id=0x0C8), k * 0.001)
    transmit = port.summary()["transmit"]
    assert (transmit["sent"], transmit["retries"], transmit["dropped"],
            transmit["attempts"]) == (7, 10, 5, 15)
    assert bus.summary()["tx"]["enobufs"] == 15
    bus.shutdown()
    peer.shutdown()
