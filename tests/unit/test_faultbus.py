"""FaultInjectingBus: the spec grammar, reproducibility, every fault kind counted
exactly against an independent re-computation of the documented random draws,
scheduled bus faults, and the wrapper as the bus of real nodes.

Exactness: the wrapper documents its random streams (``random.Random`` seeded
with ``"faultbus/{seed}/{stream name}/{n}"``, one ``random()`` per matching
frame, a ``randrange(8*dlc)`` from ``.../param`` per corruption). The tests
rebuild those streams here from the documented strings -- not through the
wrapper's code -- and compare frame by frame.
"""
from __future__ import annotations

import errno
import math
import random
import threading
import time
import uuid

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_buserrors import socketcan_error  # python-can's own socketcan exceptions

from hil.busload.meter import BusLoadMeter
from hil.common import buserrors as be
from hil.common.clock import SimulatedClock
from hil.common.codec import Codec, FrameError, TractionCommand
from hil.common.faultbus import (
    REORDER_MAX_HOLD_S,
    FaultInjectingBus,
    FaultRule,
    FaultSpec,
    FaultSpecError,
    IdRange,
    Window,
    parse_fault_spec,
)
from hil.common.framelen import frame_length
from tests.linkids import HEX_D, HEX_T, ID_D, ID_HB, ID_T
from tests.waiting import wait_until

STEP_S = 0.001  # the plant step the embedded runner uses [s]


# --------------------------------------------------------------------------- helpers
class Pair:
    """A wrapped node bus and a plain peer on one private virtual channel."""

    def __init__(self, spec: str, seed: int = 0, **kwargs) -> None:
        channel = f"faultbus-test-{uuid.uuid4().hex[:12]}"
        self.clock = SimulatedClock()
        self.node = FaultInjectingBus(
            can.Bus(interface="virtual", channel=channel, preserve_timestamps=True),
            spec, self.clock, seed, **kwargs)
        self.peer = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)

    def close(self) -> None:
        self.node.shutdown()
        self.peer.shutdown()


@pytest.fixture
def pairs():
    made: list[Pair] = []

    def make(spec: str, seed: int = 0, **kwargs) -> Pair:
        pair = Pair(spec, seed, **kwargs)
        made.append(pair)
        return pair
    yield make
    for pair in made:
        pair.close()


def frame(index: int, arbitration_id: int = 0x0C8, t: float = 0.0) -> can.Message:
    return can.Message(timestamp=t, arbitration_id=arbitration_id, is_extended_id=False,
                       data=index.to_bytes(4, "little") + b"\xA5\x5A\x0F\xF0")


def index_of(msg: can.Message) -> int:
    return int.from_bytes(bytes(msg.data[:4]), "little")


def drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (msg := bus.recv(timeout=0.0)) is not None:
        out.append(msg)
    return out


def run_tx(pair: Pair, n: int, ids=(0x0C8,), tail_steps: int = 50):
    """Node sends frame k at step k (k < n); returns [(step, msg)] the peer got."""
    got = []
    for k in range(n + tail_steps):
        now = k * STEP_S
        pair.clock.set(now)
        pair.node.pump()
        if k < n:
            pair.node.send(frame(k, ids[k % len(ids)], now))
        got += [(k, msg) for msg in drain(pair.peer)]
    return got


def run_rx(pair: Pair, n: int, tail_steps: int = 50):
    """Peer sends frame k at step k; returns [(step, msg)] the node got."""
    got = []
    for k in range(n + tail_steps):
        now = k * STEP_S
        pair.clock.set(now)
        if k < n:
            pair.peer.send(frame(k, 0x100, now))
        got += [(k, msg) for msg in drain(pair.node)]
    return got


def stream(seed: int, name: str, n: int = 0, suffix: str = "") -> random.Random:
    """The documented random stream of a rule, rebuilt independently."""
    return random.Random(f"faultbus/{seed}/{name}/{n}{suffix}")


# --------------------------------------------------------------------------- the grammar
def test_issue_example_parses_with_documented_defaults():
    spec = parse_fault_spec("drop=0.05,delay=2ms,corrupt=0.01,duplicate=0.01,babble=0x000@30%")
    assert [(r.kind, r.direction, r.value) for r in spec.rules] == [
        ("drop", "tx", 0.05), ("delay", "tx", 0.002), ("corrupt", "tx", 0.01),
        ("duplicate", "tx", 0.01), ("babble", "rx", 0.3)]
    assert spec.rules[4].babble_id == 0x000
    assert str(spec) == "tx:drop=0.05,tx:delay=2ms,tx:corrupt=0.01,tx:duplicate=0.01," \
                        "rx:babble=0x000@30%"


def test_scheduled_filters_windows_and_units():
    spec = parse_fault_spec("busoff=2.0s+0.5s, passive=4s+1s,down=6s+250ms,"
                            "rx:drop=5%@0x0C8-0x0C9@1s+0.5s,enobufs=3s+100ms,jitter=250us@200")
    busoff, passive, down, drop, enobufs, jitter = spec.rules
    assert busoff == FaultRule("busoff", None, 1.0, window=Window(2.0, 0.5))
    assert passive.window == Window(4.0, 1.0) and down.window == Window(6.0, 0.25)
    assert drop == FaultRule("drop", "rx", 0.05, ids=IdRange(0x0C8, 0x0C9),
                             window=Window(1.0, 0.5))
    assert enobufs == FaultRule("enobufs", "tx", 1.0, window=Window(3.0, 0.1))
    assert jitter.value == 0.00025 and jitter.ids == IdRange(200, 200)
    assert parse_fault_spec(str(spec)) == spec
    assert parse_fault_spec("") == FaultSpec() and not parse_fault_spec(None)


@pytest.mark.parametrize("text, fragment", [
    ("drop=1.5", "outside [0, 1]"),
    ("drop=101%", "outside [0, 100%]"),
    ("drop=-0.1", "bad probability"),
    ("drop=nan", "bad probability"),
    ("drop=inf", "bad probability"),
    ("drop=1_0", "bad probability"),
    ("explode=0.1", "unknown key 'explode'"),
    ("delay=2", "needs a unit"),
    ("delay=2min", "bad duration"),
    ("delay=11s", "above 10 s"),
    ("drop=0.1@0xZZ", "bad CAN ID"),
    ("drop=0.1@0x20000000", "above 0x1FFFFFFF"),
    ("drop=0.1@0x0C9-0x0C8", "empty ID range"),
    ("drop=0.1@0x0C8@0x0C9", "more than one ID filter"),
    ("drop=0.1@1s+1s@2s+1s", "more than one time window"),
    ("busoff=2s", "start+length"),
    ("busoff=2s+0s", "no length"),
    ("busoff=2s+1s@0x0C8", "no ID filter"),
    ("tx:busoff=2s+1s", "no tx:/rx: prefix"),
    ("busoff=1s+1s,busoff=1.5s+1s", "overlap"),
    ("tx:babble=0x000@30%", "rx only"),
    ("babble=0x000", "ID@SHARE"),
    ("babble=0x000@0%", "above 0"),
    ("babble=0x000@30%@0x0C8", "unexpected qualifier"),
    ("rx:enobufs=0.1", "tx only"),
    ("drop", "expected [tx:|rx:]key=value"),
    ("drop=", "missing value"),
    ("drop=0.1,,delay=1ms", "empty item"),
    ("up:drop=0.1", "expected [tx:|rx:]key=value"),
])
def test_bad_specs_give_one_line_value_errors(text, fragment):
    with pytest.raises(ValueError) as info:
        parse_fault_spec(text)
    assert isinstance(info.value, FaultSpecError)
    message = str(info.value)
    assert fragment in message and "\n" not in message
    assert message.startswith("bad fault")


def test_argparse_type_shows_the_one_line_reason(capsys):
    import argparse

    from hil.common.faultbus import fault_spec_type

    parser = argparse.ArgumentParser(prog="hil run")
    parser.add_argument("--fault", type=fault_spec_type, default=FaultSpec())
    assert parser.parse_args(["--fault", "drop=5%"]).fault == parse_fault_spec("drop=0.05")
    with pytest.raises(SystemExit) as info:
        parser.parse_args(["--fault", "drop=2"])
    assert info.value.code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last == ("hil run: error: argument --fault: bad fault item 'drop=2': probability 2 "
                    "is outside [0, 1] (write 5% or 0.05)")


_probability = st.one_of(st.floats(0.0, 1.0, allow_nan=False),
                         st.integers(0, 100).map(lambda n: n / 100))
_duration = st.one_of(st.integers(0, 9_999).map(lambda n: n / 1000),
                      st.floats(0.0, 10.0, allow_nan=False))
_window = st.builds(Window, st.integers(0, 100_000).map(lambda n: n / 1000),
                    st.integers(1, 100_000).map(lambda n: n / 1000))
_ids = st.one_of(st.none(), st.tuples(st.integers(0, 0x1FFFFFFF), st.integers(0, 4096))
                 .map(lambda pair: IdRange(pair[0], min(0x1FFFFFFF, pair[0] + pair[1]))))


@st.composite
def _rules(draw):
    kind = draw(st.sampled_from(["drop", "corrupt", "duplicate", "reorder", "enobufs", "delay",
                                 "jitter", "babble", "busoff"]))
    window = draw(st.one_of(st.none(), _window))
    if kind == "busoff":
        return FaultRule("busoff", None, 1.0, window=draw(_window))
    if kind == "babble":
        return FaultRule("babble", "rx", draw(st.floats(1e-6, 1.0)), window=window,
                         babble_id=draw(st.integers(0, 0x1FFFFFFF)))
    direction = "tx" if kind == "enobufs" else draw(st.sampled_from(["tx", "rx"]))
    value = draw(_duration if kind in ("delay", "jitter") else _probability)
    return FaultRule(kind, direction, value, ids=draw(_ids), window=window)


@settings(max_examples=150, deadline=None)
@given(st.lists(_rules(), max_size=6))
def test_canonical_text_round_trips(rules):
    busoff = [r for r in rules if r.kind == "busoff"][:1]  # busoff windows must not overlap
    spec = FaultSpec(tuple(r for r in rules if r.kind != "busoff") + tuple(busoff))
    assert parse_fault_spec(str(spec)) == spec


@settings(max_examples=500, deadline=None)
@given(st.text(alphabet="txrdopelaybusfm:=,@+-.%0123456789xXsmuAFz ", max_size=40))
def test_any_text_parses_or_gives_one_line_error(text):
    try:
        spec = parse_fault_spec(text)
    except FaultSpecError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("bad fault")
    else:
        assert parse_fault_spec(str(spec)) == spec


# --------------------------------------------------------------------------- reproducibility
MIXED = ("drop=0.05,corrupt=0.05,duplicate=0.05,delay=1ms,jitter=3ms,reorder=0.05,"
         "rx:drop=0.05,rx:corrupt=0.05,rx:duplicate=0.05,rx:delay=1ms,rx:jitter=3ms,"
         "rx:reorder=0.05,babble=0x000@10%")


def _trace(pairs, seed: int) -> list[tuple]:
    pair = pairs(MIXED, seed)
    trace = []
    for k in range(1500):
        now = k * STEP_S
        pair.clock.set(now)
        pair.node.send(frame(k, 0x0C8, now))
        pair.peer.send(frame(k, 0x100, now))
        trace += [("peer", k, m.arbitration_id, bytes(m.data), m.timestamp)
                  for m in drain(pair.peer)]
        trace += [("node", k, m.arbitration_id, bytes(m.data), m.timestamp)
                  for m in drain(pair.node)]
    return trace


def test_same_seed_same_frames_bit_for_bit_and_seeds_differ(pairs):
    first, again, other = _trace(pairs, 7), _trace(pairs, 7), _trace(pairs, 8)
    assert first == again
    assert first != other
    assert len(first) > 2000  # the trace is not trivially empty


# --------------------------------------------------------------------------- frame faults
def test_drop_exact_frames_against_recomputed_draws(pairs):
    n, p, seed = 2000, 0.05, 11
    pair = pairs("drop=0.05", seed)
    got = [index_of(msg) for _, msg in run_tx(pair, n)]
    rng = stream(seed, "tx:drop")
    expected = [i for i in range(n) if rng.random() >= p]
    assert got == expected
    summary = pair.node.summary()
    assert summary["tx"]["dropped"] == n - len(expected)
    assert summary["rules"] == [{"rule": "tx:drop=0.05", "matched": n, "fired": n - len(expected)}]


def test_drop_counts_over_seeds_within_binomial_bound(pairs):
    # Dropped ~ Binomial(N, p): mean N p, sd sqrt(N p (1-p)). A 4.5 sd band
    # (normal approximation, fine at N p = 100) holds with probability 1 - 7e-6
    # per seed; the seeds are fixed, so the test is deterministic, and a wrong
    # stream (p applied as 1 - p, a constant draw) falls far outside it.
    n, p = 2000, 0.05
    half_width = 4.5 * math.sqrt(n * p * (1 - p))
    for seed in range(10):
        pair = pairs("drop=5%", seed)
        dropped = n - len(run_tx(pair, n, tail_steps=1))
        assert abs(dropped - n * p) <= half_width, (seed, dropped)


def test_drop_sets_nest_across_probabilities_with_one_seed(pairs):
    kept = {}
    for p in ("0.01", "0.05", "0.2"):
        kept[p] = {index_of(m) for _, m in run_tx(pairs(f"drop={p}", 3), 1000)}
    assert kept["0.2"] < kept["0.05"] < kept["0.01"]


def test_id_filter_and_range(pairs):
    got = run_tx(pairs("drop=1@0x0C8"), 300, ids=(0x0C8, 0x0C9, 0x0CA))
    assert {m.arbitration_id for _, m in got} == {0x0C9, 0x0CA}
    assert len(got) == 200
    got = run_tx(pairs("drop=1@0x0C8-0x0C9"), 300, ids=(0x0C8, 0x0C9, 0x0CA))
    assert [index_of(m) for _, m in got] == list(range(2, 300, 3))


def test_time_window_qualifier_covers_exactly_its_interval(pairs):
    pair = pairs("drop=1@0.1s+0.05s")
    got = {index_of(m) for _, m in run_tx(pair, 300)}
    assert set(range(300)) - got == set(range(100, 150))  # t in [0.100, 0.150)


def test_corrupt_fails_the_e2e_crc_on_exactly_the_recomputed_frames(pairs):
    codec = Codec()
    n, p, seed = 600, 0.1, 5
    pair = pairs("corrupt=0.1", seed)
    sent = []
    got = []
    for k in range(n):
        pair.clock.set(k * STEP_S)
        msg = codec.encode(TractionCommand(traction_n=10.0 * k - 3000.0, counter=k % 16))
        msg.timestamp = k * STEP_S
        sent.append(bytes(msg.data))
        pair.node.send(msg)
        got += drain(pair.peer)
    assert len(got) == n
    decide, param = stream(seed, "tx:corrupt"), stream(seed, "tx:corrupt", suffix="/param")
    corrupted = 0
    for k, msg in enumerate(got):
        if decide.random() < p:
            corrupted += 1
            bit = param.randrange(8 * len(sent[k]))
            flipped = bytearray(sent[k])
            flipped[bit // 8] ^= 1 << (bit % 8)
            assert bytes(msg.data) == bytes(flipped)
            with pytest.raises(FrameError) as info:
                codec.decode(msg)
            assert info.value.reason == "crc"
        else:
            assert bytes(msg.data) == sent[k]
            assert codec.decode(msg).counter == k % 16
    assert corrupted == pair.node.summary()["tx"]["corrupted"] > 30


def test_corrupt_never_changes_the_callers_message(pairs):
    pair = pairs("corrupt=1")
    msg = frame(1)
    before = bytes(msg.data)
    pair.node.send(msg)
    assert bytes(msg.data) == before
    assert bytes(drain(pair.peer)[0].data) != before


def test_duplicate_exact(pairs):
    n, p, seed = 1000, 0.02, 9
    pair = pairs("duplicate=0.02", seed)
    got = [index_of(m) for _, m in run_tx(pair, n)]
    rng = stream(seed, "tx:duplicate")
    expected = []
    for i in range(n):
        expected += [i, i] if rng.random() < p else [i]
    assert got == expected
    assert pair.node.summary()["tx"]["duplicated"] == len(expected) - n > 5


def test_delay_releases_at_exactly_send_time_plus_delay(pairs):
    pair = pairs("delay=2ms")
    got = run_tx(pair, 100)
    assert [(step, index_of(m)) for step, m in got] == [(k + 2, k) for k in range(100)]
    for step, msg in got:  # the timestamp moves by the time held
        assert abs(msg.timestamp - step * STEP_S) < 1e-12


def test_rx_delay_on_the_receiving_node(pairs):
    pair = pairs("rx:delay=2ms")
    got = run_rx(pair, 100)
    assert [(step, index_of(m)) for step, m in got] == [(k + 2, k) for k in range(100)]
    for _step, msg in got:
        assert abs(msg.timestamp - (index_of(msg) * STEP_S + 0.002)) < 1e-12


def test_jitter_release_steps_and_fifo_order_recomputed(pairs):
    n, seed = 300, 4
    pair = pairs("delay=1ms,jitter=4ms", seed)
    got = run_tx(pair, n)
    rng = stream(seed, "tx:jitter")
    expected, tail = [], -math.inf
    for k in range(n):
        due = max(k * STEP_S + 0.001 + rng.random() * 0.004, tail)  # one FIFO link
        tail = due
        expected.append((math.ceil(due / STEP_S - 1e-6), k))
    assert [(step, index_of(m)) for step, m in got] == expected
    assert len({step - k for step, k in expected}) >= 4  # the latency really varies


def test_reorder_swaps_exactly_as_documented(pairs):
    n, p, seed = 500, 0.1, 2
    pair = pairs("reorder=0.1", seed)
    got = [index_of(m) for _, m in run_tx(pair, n)]
    rng = stream(seed, "tx:reorder")
    expected, parked, swaps = [], None, 0
    for i in range(n):
        fired = rng.random() < p
        if fired and parked is None:
            parked = i
            continue
        expected.append(i)
        if parked is not None:
            expected.append(parked)
            parked, swaps = None, swaps + 1
    if parked is not None:
        expected.append(parked)  # leaves alone after REORDER_MAX_HOLD_S
    assert got == expected
    summary = pair.node.summary()["tx"]
    assert summary["reordered"] == swaps > 20
    assert summary["reorder_timeouts"] == (1 if parked is not None else 0)


def test_reorder_timeout_releases_a_lone_frame(pairs):
    pair = pairs("reorder=1")
    got = run_tx(pair, 1, tail_steps=30)
    assert [(step, index_of(m)) for step, m in got] == [
        (math.ceil(REORDER_MAX_HOLD_S / STEP_S - 1e-6), 0)]


def test_babble_share_measured_with_the_busload_meter(pairs):
    bitrate, share, window_s = 500_000, 0.30, 0.1
    pair = pairs("babble=0x000@30%", bitrate=bitrate)
    meter = BusLoadMeter(bitrate, windows=(window_s,))
    closed = []
    for k in range(1001):
        pair.clock.set(k * STEP_S)
        for msg in drain(pair.node):
            closed += meter.add(msg.timestamp, msg)
    closed += meter.advance(1.0)
    bits = frame_length(0x000, bytes(8))  # the babbler's frame, exact bits on the wire
    assert len(closed) == 10
    for summary in closed:
        entry = summary["by_id"]["0x000"]
        # quantisation: a window holds a whole number of frames, so the load is
        # within one frame's bits of share * capacity
        assert abs(entry["bits"] - share * bitrate * window_s) <= bits
        assert entry["frames"] * bits == entry["bits"]
    total = pair.node.summary()["rx"]["babble"]
    assert total == math.floor(1.0 / (bits / (share * bitrate)) + 1e-9) + 1  # k = 0 .. at t=1


def test_babble_respects_the_nodes_filters(pairs):
    pair = pairs("babble=0x000@30%")
    pair.node.set_filters([{"can_id": 0x100, "can_mask": 0x7FF, "extended": False}])
    pair.clock.set(0.1)
    assert drain(pair.node) == []


# --------------------------------------------------------------------------- bus faults
def _same_error(ours: BaseException, theirs: can.CanOperationError) -> None:
    assert type(ours) is type(theirs)
    assert ours.error_code == theirs.error_code
    assert str(ours) == str(theirs)


def _drive(pair: Pair, health: be.BusHealth, t_end: float):
    """Each step: peer sends, node receives (feeding health), node sends."""
    log = {"send_errors": {}, "error_frames": [], "recv_errors": [], "states": {},
           "node_got": 0, "health": []}
    k = 0
    while k * STEP_S < t_end - 1e-12:
        now = k * STEP_S
        pair.clock.set(now)
        pair.peer.send(frame(k, 0x100, now))
        while True:
            try:
                msg = pair.node.recv(timeout=0.0)
            except can.CanOperationError as exc:
                log["recv_errors"].append((k, exc))
                health.on_exception(now, exc)
                continue
            if msg is None:
                break
            if msg.is_error_frame:
                log["error_frames"].append((k, msg))
                health.on_error_frame(now, msg)
            else:
                log["node_got"] += 1
                health.feed(now, be.RX_OK)
        try:
            pair.node.send(frame(k, 0x0C8, now))
            health.feed(now, be.TX_OK)
        except can.CanOperationError as exc:
            log["send_errors"][k] = exc
            health.on_exception(now, exc)
        log["states"][k] = pair.node.state
        health.tick(now)
        log["health"].append(health.state)
        k += 1
    return log


def test_busoff_window_send_raises_error_frames_state_and_recovery(pairs):
    pair = pairs("busoff=2.0s+0.5s")
    health = be.BusHealth(recovery_s=1.0)
    log = _drive(pair, health, 4.0)
    assert sorted(log["send_errors"]) == list(range(2000, 2500))
    for exc in log["send_errors"].values():
        assert isinstance(exc, can.CanOperationError) and exc.error_code == errno.ENOBUFS
    (k1, busoff), (k2, restarted) = log["error_frames"]
    assert (k1, busoff.arbitration_id, busoff.timestamp, busoff.dlc) == (
        2000, be.CAN_ERR_BUSOFF, 2.0, 8)
    assert (k2, restarted.arbitration_id, restarted.timestamp) == (2500, be.CAN_ERR_RESTARTED, 2.5)
    assert be.classify_error_frame(busoff).conditions == ("bus_off",)
    assert be.classify_error_frame(restarted).conditions == ("restarted",)
    error_steps = [k for k, s in log["states"].items() if s is can.BusState.ERROR]
    assert error_steps == list(range(2000, 2500))
    assert log["node_got"] == 4000 - 500
    assert pair.node.summary()["rx"]["lost_in_window"] == 500
    assert len(drain(pair.peer)) == 4000 - 500
    assert [(t.t_s, t.old, t.new) for t in health.transitions] == [
        (2.0, "ok", "bus_off"), (2.5, "bus_off", "recovering"), (3.5, "recovering", "recovered")]
    assert health.counts["tx_queue_full"] == 500 and health.counts["bus_off"] == 1
    summary = pair.node.summary()
    assert summary["tx"]["refused_busoff"] == 500
    assert summary["injected"] == {"bus_off": 1, "restarted": 1, "error_passive": 0,
                                   "active": 0, "recv_down_errors": 0}


def test_passive_window_reports_crtl_frames_and_state(pairs):
    pair = pairs("passive=1s+0.5s")
    health = be.BusHealth(recovery_s=0.2)
    log = _drive(pair, health, 2.0)
    assert log["send_errors"] == {} and log["node_got"] == 2000  # passive still talks
    (k1, enter), (k2, leave) = log["error_frames"]
    assert (k1, k2) == (1000, 1500)
    assert enter.arbitration_id == be.CAN_ERR_CRTL | be.CAN_ERR_CNT
    assert enter.data[1] == be.CAN_ERR_CRTL_RX_PASSIVE | be.CAN_ERR_CRTL_TX_PASSIVE
    assert (enter.data[6], enter.data[7]) == (128, 128)
    assert leave.data[1] == be.CAN_ERR_CRTL_ACTIVE
    assert [k for k, s in log["states"].items() if s is can.BusState.PASSIVE] == \
        list(range(1000, 1500))
    assert [(t.t_s, t.new) for t in health.transitions] == [
        (1.0, "error_passive"), (1.5, "recovering"), (1.7, "recovered")]
    assert (health.tx_error_count, health.rx_error_count) == (0, 0)


def test_down_window_raises_what_python_can_socketcan_raises(pairs):
    pair = pairs("down=1s+0.5s")
    health = be.BusHealth(recovery_s=0.1)
    log = _drive(pair, health, 2.0)
    assert sorted(log["send_errors"]) == list(range(1000, 1500))
    theirs = socketcan_error(errno.ENETDOWN, "send")
    for exc in log["send_errors"].values():
        _same_error(exc, theirs)
    assert str(theirs) == "Failed to transmit: Network is down [Error Code 100]"
    # the socket error is reported once (the kernel's sk_err), then recv is silent
    [(k, recv_error)] = log["recv_errors"]
    assert k == 1000
    _same_error(recv_error, socketcan_error(errno.ENETDOWN, "recv"))
    assert log["node_got"] == 2000 - 500
    assert all(s is can.BusState.ACTIVE for s in log["states"].values())  # as socketcan says
    assert [(t.t_s, t.new) for t in health.transitions][:2] == [(1.0, "down"),
                                                                (1.5, "recovering")]
    assert health.state == "recovered"


def test_enobufs_probability_exact_and_exception_like_socketcan(pairs):
    n, p, seed = 1000, 0.1, 6
    pair = pairs("enobufs=0.1", seed)
    refused = []
    for k in range(n):
        pair.clock.set(k * STEP_S)
        try:
            pair.node.send(frame(k))
        except can.CanOperationError as exc:
            refused.append(k)
            _same_error(exc, socketcan_error(errno.ENOBUFS, "send"))
    rng = stream(seed, "tx:enobufs")
    assert refused == [k for k in range(n) if rng.random() < p]
    assert [index_of(m) for m in drain(pair.peer)] == [k for k in range(n) if k not in refused]
    assert pair.node.summary()["tx"]["enobufs"] == len(refused)


def test_enobufs_window_refuses_every_send_inside(pairs):
    pair = pairs("enobufs=1s+10ms")
    refused = []
    for k in range(2000):
        pair.clock.set(k * STEP_S)
        try:
            pair.node.send(frame(k))
        except can.CanOperationError as exc:
            assert exc.error_code == errno.ENOBUFS
            refused.append(k)
    assert refused == list(range(1000, 1010))


def test_delayed_frames_due_inside_a_busoff_window_are_never_sent_late(pairs):
    pair = pairs("delay=5ms,busoff=1s+0.1s")
    got = set()
    for k in range(1200):
        pair.clock.set(k * STEP_S)
        try:
            pair.node.send(frame(k))
        except can.CanOperationError:
            pass
        got |= {index_of(m) for m in drain(pair.peer)}
    # sent at 0.995..0.999 s, due inside the window: lost, not sent stale after it
    assert set(range(995, 1000)) & got == set()
    assert set(range(1000, 1100)) & got == set()  # refused at send
    assert pair.node.summary()["tx"]["lost_in_window"] == 5


# --------------------------------------------------------------------------- BusABC behaviour
def test_wrapper_is_a_busabc_with_filters_state_channel_info_and_shutdown():
    channel = f"faultbus-test-{uuid.uuid4().hex[:12]}"
    inner = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    peer = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    filters = [{"can_id": 0x0C8, "can_mask": 0x7FF, "extended": False}]
    with FaultInjectingBus(inner, "drop=0.5", SimulatedClock(), 1) as bus:
        assert isinstance(bus, can.BusABC)
        assert "drop=0.5" in bus.channel_info and inner.channel_info in bus.channel_info
        assert bus.state is can.BusState.ACTIVE
        bus.filters = filters
        assert bus.filters == filters and inner.filters == filters
        peer.send(frame(2, 0x0C8))
        peer.send(frame(1, 0x0C9))
        peer.send(frame(3, 0x0C8))
        # the filters act in the wrapped bus: 0x0C9 never reaches the node
        assert [index_of(m) for m in drain(bus)] == [2, 3]
    assert inner._is_shutdown and bus._is_shutdown
    bus.shutdown()  # twice is fine
    peer.shutdown()


def test_existing_filters_of_the_wrapped_bus_are_kept():
    channel = f"faultbus-test-{uuid.uuid4().hex[:12]}"
    filters = [{"can_id": 0x100, "can_mask": 0x7FF}]
    inner = can.Bus(interface="virtual", channel=channel, can_filters=filters)
    bus = FaultInjectingBus(inner, None)
    assert inner.filters == filters and bus.filters == filters
    bus.shutdown()


def test_blocking_recv_wakes_for_a_frame_sent_meanwhile(pairs):
    pair = pairs("")
    timer = threading.Timer(0.05, lambda: pair.peer.send(frame(3)))
    timer.start()
    msg = pair.node.recv(timeout=5.0)
    timer.join()
    assert msg is not None and index_of(msg) == 3
    assert pair.node.recv(timeout=0.01) is None


def test_blocking_recv_on_a_monotonic_clock_wakes_when_a_held_frame_is_due():
    from hil.common.clock import MonotonicClock

    channel = f"faultbus-test-{uuid.uuid4().hex[:12]}"
    clock = MonotonicClock()
    node = FaultInjectingBus(can.Bus(interface="virtual", channel=channel), "rx:delay=20ms",
                             clock)
    peer = can.Bus(interface="virtual", channel=channel)
    try:
        peer.send(frame(9))
        before = clock.now()
        assert node.recv(timeout=0.0) is None  # ingested now, due 20 ms later
        msg = node.recv(timeout=5.0)  # nothing else arrives: only the due time wakes it
        assert msg is not None and index_of(msg) == 9
        assert clock.now() >= before + 0.02 - 1e-9
    finally:
        node.shutdown()
        peer.shutdown()


class StartLaterClock:
    """A real-time clock (MonotonicClock's formula) that reads 0 until started."""

    def __init__(self) -> None:
        self.start_wall_s: float | None = None

    def start(self) -> None:
        self.start_wall_s = time.monotonic()

    def now(self) -> float:
        return 0.0 if self.start_wall_s is None else time.monotonic() - self.start_wall_s

    def wall_seconds(self, simulated_s: float) -> float:
        return simulated_s


def test_blocking_recv_after_a_babble_window_waits_for_its_timeout():
    channel = f"faultbus-test-{uuid.uuid4().hex[:12]}"
    clock = StartLaterClock()
    node = FaultInjectingBus(can.Bus(interface="virtual", channel=channel),
                             "babble=0x000@30%@0s+10ms", clock)
    try:
        clock.start()
        frames = []
        while (msg := node.recv(timeout=0.05)) is not None:
            frames.append(msg)
        # [0, 10 ms) at one frame per 127 / (0.3 * 500 kbit/s) = 0.847 ms: k = 0 .. 11
        period = frame_length(0x000, bytes(8)) / (0.3 * 500_000)
        assert [m.timestamp for m in frames] == [k * period for k in range(12)]
        calls = []
        original = node.wrapped.recv
        node.wrapped.recv = lambda timeout=None: calls.append(timeout) or original(timeout)
        assert node.recv(timeout=0.05) is None
        assert len(calls) <= 3  # one drain, one wait for the timeout: no spinning
    finally:
        node.shutdown()


def _wait_for(condition, deadline_s: float = 5.0) -> bool:
    return wait_until(condition, deadline_s)


def _wait_received(bus: can.BusABC, n: int) -> bool:
    got: list[can.Message] = []

    def enough() -> bool:
        got.extend(drain(bus))
        return len(got) >= n
    return _wait_for(enough)


def test_send_periodic_frames_pass_through_the_faults(pairs):
    pair = pairs("drop=1@0x0CA")
    task = pair.node.send_periodic(frame(0, 0x0CA), 0.005)
    rule = pair.node._rules["tx"][0]
    assert _wait_for(lambda: rule.matched >= 5)
    task.stop()
    assert drain(pair.peer) == []
    pair2 = pairs("")
    task = pair2.node.send_periodic(frame(0, 0x0CA), 0.005)
    assert _wait_received(pair2.peer, 3)
    task.stop()


def test_periodic_task_survives_injected_send_errors(pairs):
    pair = pairs("enobufs=1")
    task = pair.node.send_periodic(frame(0, 0x0CA), 0.005)
    assert _wait_for(lambda: pair.node.summary()["tx"]["periodic_errors"] >= 5)
    task.stop()


def test_periodic_inner_bypasses_the_faults(pairs):
    pair = pairs("drop=1", periodic="inner")
    task = pair.node.send_periodic(frame(0, 0x0CA), 0.005)
    assert _wait_received(pair.peer, 3)
    task.stop()


def test_shutdown_counts_frames_still_held(pairs):
    pair = pairs("delay=1s")
    pair.node.send(frame(0))
    pair.node.shutdown()
    assert pair.node.summary()["tx"]["lost_in_window"] == 1


def test_pump_without_a_clock_drives_time():
    channel = f"faultbus-test-{uuid.uuid4().hex[:12]}"
    bus = FaultInjectingBus(can.Bus(interface="virtual", channel=channel), "delay=2ms")
    peer = can.Bus(interface="virtual", channel=channel)
    bus.send(frame(0))
    bus.pump(0.0019)
    assert drain(peer) == []
    bus.pump(0.002)
    assert len(drain(peer)) == 1
    bus.pump(0.001)  # time never goes back
    assert bus.summary()["time_s"] == 0.002
    bus.shutdown()
    peer.shutdown()


@pytest.mark.parametrize("kwargs", [{"seed": 1.5}, {"seed": True}, {"bitrate": 0},
                                    {"bitrate": math.nan}, {"periodic": "kernel"}])
def test_bad_constructor_arguments(kwargs):
    inner = can.Bus(interface="virtual", channel=f"faultbus-test-{uuid.uuid4().hex[:12]}")
    try:
        with pytest.raises(ValueError):
            FaultInjectingBus(inner, "", **kwargs)
    finally:
        inner.shutdown()


# --------------------------------------------------------------------------- as a node's bus
def test_wrapper_as_the_controllers_bus_in_the_embedded_loop():
    """The controller's command frames through ``tx:drop=0.2@0x0C8-0x0C9``, the
    runner's step order, ``pump(now)`` each step: every command the controller
    sent reaches the plant unless the wrapper says it dropped it."""
    from controller_app.law import make_controller
    from controller_app.law.reference import get_scenario
    from controller_app.loop import ControllerConfig, ControllerNode
    from hil.common.bus import bus_identity
    from plant_emulator.loop import PlantConfig, PlantNode

    codec = Codec()
    channel = f"faultbus-test-{uuid.uuid4().hex[:12]}"
    scenario = get_scenario("round")
    plant_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    inner = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    wrapped = FaultInjectingBus(inner, f"drop=0.2@{HEX_T}-{HEX_D}", None, seed=42)
    interface, bus_channel = bus_identity(wrapped.wrapped)
    try:
        plant = PlantNode(plant_bus, codec, scenario.initial_state,
                          config=PlantConfig.from_codec(codec))
        law = make_controller("et-acc")
        controller = ControllerNode(
            wrapped, codec, law, scenario.reference, trigger_mode=law.params.trigger_mode,
            config=ControllerConfig.from_codec(codec, duration_s=3.0),
            initial_psi_rad=scenario.initial_state[2], bus_interface=interface,
            bus_channel=bus_channel)
        for k in range(3000):
            now = k * STEP_S
            wrapped.pump(now)
            plant.begin_step(now)
            controller.step(now)
            plant.end_step(now, receive=True)
        summary = wrapped.summary()
        dropped = summary["rules"][0]["fired"]
        commands_sent = controller.port.sent.get(ID_T, 0) + controller.port.sent.get(ID_D, 0)
        commands_got = plant.port.received.get(ID_T, 0) + plant.port.received.get(ID_D, 0)
        assert commands_sent >= 30 and dropped >= 3  # (35 and 5 with this seed)
        assert commands_got == commands_sent - dropped
        assert summary["tx"]["dropped"] == dropped
        assert plant.port.received.get(ID_HB, 0) == controller.port.sent.get(ID_HB, 0)
        # a lost command is an E2E gap the plant counts when a later frame of the
        # stream arrives (a loss before the first or after the last one it cannot
        # see), and no loss costs a genuine frame
        lost = sum(plant.link.validity[i].lost_frames for i in (ID_T, ID_D))
        assert 0 < lost <= dropped and plant.port.rejections.total == 0
    finally:
        wrapped.shutdown()
        plant_bus.shutdown()
