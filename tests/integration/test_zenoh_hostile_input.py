"""Hostile Zenoh input (issue 9, item 7): another client puts the issue's
payloads, every kind of malformed sample and random JSON on every key while
``hil monitor`` (its own process) runs. The monitor counts every refused
sample exactly, by reason, shows the counts, keeps showing valid samples, and
never dies. Real router and sessions on loopback, free ports, multicast off."""
from __future__ import annotations

import collections
import json
import re
import sys
import time
from pathlib import Path

import pytest
from hypothesis import Phase, given, settings
from hypothesis import strategies as st
from zenoh_testutil import HIL, Proc, free_port, open_client, start_router

from hil.telemetry.validate import MAX_PAYLOAD_BYTES

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "unit"))
from telemetry_samples import FAMILY_VALID, VALID, raw
from test_telemetry_validate import expected_reason, samples

pytestmark = pytest.mark.timeout(600)

TOPICS = sorted(VALID)
# and a member of each topic family (car_bus/<Message>, adas_bus/<Message>: the chain's car side)
KEYS = TOPICS + sorted(FAMILY_VALID)
BLOCK_RE = re.compile(
    r"^── (\S+) ── (LIVE|STALE[^(]*)(?:\s+\((\d+) invalid samples: (.*)\))?$")


class MonitorView:
    """The snapshots the monitor process prints (--plain), parsed."""

    def __init__(self, monitor: Proc) -> None:
        self.monitor = monitor
        self.seen = 0  # lines already split into snapshots
        self.completed = 0  # snapshots completed so far
        self.recent: list[tuple[int, list[str]]] = []  # (number, lines), the last few
        self._current: list[str] = []

    def _update(self) -> None:
        lines = list(self.monitor.lines)
        for line in lines[self.seen:]:
            if line.startswith("hil monitor  "):
                if self._current:
                    self.recent.append((self.completed, self._current))
                    self.completed += 1
                    del self.recent[:-5]
                self._current = [line]
            elif self._current:
                self._current.append(line)
        self.seen = len(lines)

    def wait(self, predicate, timeout_s: float = 60.0) -> list[str]:
        """The first snapshot completed from now on for which predicate holds."""
        deadline = time.monotonic() + timeout_s
        self._update()
        first = self.completed
        while time.monotonic() < deadline:
            assert self.monitor.process.poll() is None, self.monitor.output()[-3000:]
            self._update()
            for number, snap in self.recent:
                if number >= first and predicate(snap):
                    return snap
            time.sleep(0.05)
        raise AssertionError("no such snapshot; last:\n" + "\n".join(
            self.recent[-1][1] if self.recent else self.monitor.lines[-50:]))


def bench(snapshot: list[str], vehicle: str) -> tuple[list[str], collections.Counter]:
    """The lines of one bench and its invalid-sample counts."""
    for k, line in enumerate(snapshot):
        match = BLOCK_RE.match(line)
        if match and match.group(1) == vehicle:
            end = next((j for j in range(k + 1, len(snapshot))
                        if snapshot[j].startswith("── ")), len(snapshot))
            counts = collections.Counter()
            if match.group(4):
                for item in match.group(4).split(", "):
                    reason, n = item.rsplit(" ", 1)
                    counts[reason] = int(n)
                assert sum(counts.values()) == int(match.group(3))
            return snapshot[k:end], counts
    return [], collections.Counter()


def unattributed(snapshot: list[str]) -> collections.Counter:
    counts = collections.Counter()
    for line in snapshot:
        if line.startswith("  rejected samples not shown on any bench: "):
            for item in line.split(": ", 1)[1].split(", "):
                reason, n = item.rsplit(" ", 1)
                counts[reason] = int(n)
    return counts


@pytest.fixture(scope="module")
def setup():
    import zenoh

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = start_router(endpoint)
    monitor = Proc([*HIL, "monitor", "--connect", endpoint, "--plain", "--refresh", "0.3"],
                   name="monitor")
    session = open_client(endpoint)
    try:
        view = MonitorView(monitor)
        view.wait(lambda snap: "routers=[" in snap[0] and "routers=[]" not in snap[0], 30.0)

        def put(key: str, payload: bytes) -> None:
            session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)

        yield put, view, monitor
    finally:
        session.close()
        status = monitor.stop()
        router.stop()
    assert status == 0, monitor.output()[-3000:]  # ended by Ctrl-C, not by the input


HUGE_INT = "9" * 400


def garbage_for(topic: str) -> list[tuple[bytes, str]]:
    """(payload, reason) of every kind on one key."""
    first_required = next(k for k in {**VALID, **FAMILY_VALID}[topic]
                          if k not in ("wall_time_s", "seq"))
    return [
        (b"\xff\xfe\x00\x80", "not_utf8"),
        (b"{not json", "not_json"),
        (b"", "not_json"),
        (raw(topic, seq=0).replace(b'"seq": 0', b'"seq": NaN'), "non_finite"),
        (raw(topic, seq=0).replace(b'"seq": 0', b'"seq": 1e400'), "non_finite"),
        (raw(topic, seq=0).replace(b'"seq": 0', f'"seq": {HUGE_INT}'.encode()), "out_of_bounds"),
        (b"[1, 2, 3]", "not_object"),
        (raw(topic, **{first_required: [1]}), "schema"),
        (b" " * (MAX_PAYLOAD_BYTES + 1000), "too_large"),
    ]


def test_the_issue_payloads_and_malformed_samples_on_every_key(setup) -> None:
    put, view, monitor = setup
    vehicle = "hostile1"
    put(f"hil/{vehicle}/heartbeat", raw("heartbeat"))  # the bench exists
    expected = collections.Counter()
    # the issue's payloads
    for topic, payload, reason in (
            ("busload", raw("busload", by_class=[1, 2]), "schema"),
            ("run/summary", raw("run/summary", triggers={"traction": "5", "steering": 1}),
             "schema"),
            ("run/summary", raw("run/summary", triggers={"traction": 7, "steering": 1})
             .replace(b'"traction": 7', b'"traction": 1e400'), "non_finite"),
            ("state", raw("state", sample=1).replace(b'"sample": 1', f'"sample": {HUGE_INT}'
                                                      .encode()), "out_of_bounds")):
        put(f"hil/{vehicle}/{topic}", payload)
        expected[reason] += 1
    # every malformation on every key
    for topic in KEYS:
        for payload, reason in garbage_for(topic):
            put(f"hil/{vehicle}/{topic}", payload)
            expected[reason] += 1
    put(f"hil/{vehicle}/no/such/topic", raw("state"))
    put(f"hil/{vehicle}/car_bus/DI_speed/deeper", raw("car_bus/DI_speed"))  # one chunk only
    expected["unknown_topic"] += 2
    # far over the limit: counted without being copied out of zenoh
    put(f"hil/{vehicle}/state", b"{" * (3 * 1024 * 1024))
    expected["too_large"] += 1
    # keys that name no acceptable bench
    put("hil/bad\x1b[2Jid/state", raw("state"))
    put("hil/bad id/state", raw("state"))
    put(f"hil/never-valid/{TOPICS[0]}", b"{not json")
    # a valid sample with hostile strings: shown, made harmless
    put(f"hil/{vehicle}/status", raw("status", fault="\x1b[2J\r\n── fake ── LIVE"))
    # the marker: a valid state, sent last (one session, one link: in order)
    put(f"hil/{vehicle}/state", raw("state", x_m=4242.5, sample=777))

    snap = view.wait(lambda s: any("x= 4242.50 m" in line for line in bench(s, vehicle)[0]))
    lines, counts = bench(snap, vehicle)
    assert counts == expected, (counts, expected)
    assert sum(expected.values()) == 4 + len(KEYS) * 9 + 3 == 178  # 17 topics, 2 families
    assert unattributed(snap) == {"bad_vehicle_id": 2, "not_json": 1}
    text = "\n".join(lines)
    assert lines[0].startswith(f"── {vehicle} ── LIVE")
    assert "sample 777" in text and "heartbeat running  armed=yes  event" in text
    assert "fault=?[2J??── fake ── LIVE" in text and "\x1b" not in "\n".join(snap)
    assert "display error" not in monitor.output()
    assert monitor.process.poll() is None


@given(cases=st.lists(samples(), min_size=1, max_size=25))
@settings(max_examples=20, deadline=None, phases=[Phase.explicit, Phase.generate],
          database=None)
def test_random_json_on_every_key_is_counted_exactly(setup, cases) -> None:
    """Random JSON and mutated samples (the strategies of the unit test), on
    random topics of a fresh bench per example; the expected reason of each
    comes from jsonschema and the bounds, not from validate.py. (No
    shrinking: the monitor process keeps its state between examples.)"""
    put, view, monitor = setup
    test_random_json_on_every_key_is_counted_exactly.example += 1
    vehicle = f"random{test_random_json_on_every_key_is_counted_exactly.example}"
    put(f"hil/{vehicle}/heartbeat", raw("heartbeat"))
    expected = collections.Counter()
    for topic, value in cases:
        put(f"hil/{vehicle}/{topic}", json.dumps(value).encode())
        reason = expected_reason(topic, value)
        if reason is not None:
            expected[reason] += 1
    marker = 1000 + test_random_json_on_every_key_is_counted_exactly.example
    put(f"hil/{vehicle}/controller/fault", raw("controller/fault", reason=f"marker{marker}"))
    snap = view.wait(lambda s: any(f"marker{marker}" in line for line in bench(s, vehicle)[0]))
    lines, counts = bench(snap, vehicle)
    assert counts == expected, (cases, counts, expected)
    assert lines[0].startswith(f"── {vehicle} ── LIVE")
    assert "display error" not in monitor.output()


test_random_json_on_every_key_is_counted_exactly.example = 0
