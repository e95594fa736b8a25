"""ZenohSink and the bridge when Zenoh or the bus are not there: the caller
never blocks, nothing raises, what was lost is counted."""
from __future__ import annotations

import threading
import time

import can
import pytest
from zenoh_testutil import Collector, free_port, open_client, start_router, wait_until

from hil.telemetry.bridge import Bridge
from hil.telemetry.config import ZenohOptions
from hil.telemetry.keys import KeySpace
from hil.telemetry.publisher import QueuedPublisher
from hil.telemetry.sink import ZenohSink

pytestmark = pytest.mark.timeout(60)


def test_sink_without_router_never_blocks_and_counts() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # nobody listens here
    sink = ZenohSink(KeySpace("hil", "nozenoh"), ZenohOptions(connect=(endpoint,)),
                     capacity=100)
    try:
        start = time.perf_counter()
        for k in range(1000):
            sink.publish("controller/internals", {"t_s": k * 0.01, "distance_error_m": 1.0})
        elapsed = time.perf_counter() - start
        assert elapsed < 1.0  # generous: 1000 publishes, no network wait (not a benchmark)
        assert wait_until(lambda: sink.stats()["no_session_drops"] > 0, 5.0)
        stats = sink.stats()
        assert stats["session_open"] is False
        assert stats["queue_drops"] + stats["no_session_drops"] + stats["queue_depth"] >= 1000 - 5
    finally:
        sink.close()


def test_sink_connects_when_the_router_comes_later(tmp_path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sink = ZenohSink(KeySpace("hil", "late"), ZenohOptions(connect=(endpoint,)))
    router = None
    reader = None
    try:
        sink.publish("controller/internals", {"t_s": 0.0})
        # the sample was dropped for want of a session: the router really comes later
        assert wait_until(lambda: sink.stats()["no_session_drops"] >= 1, 10.0), sink.stats()
        router = start_router(endpoint)
        reader = open_client(endpoint)
        collector = Collector()
        reader.declare_subscriber("hil/late/**", collector)
        assert sink.wait_session(10.0)

        def publish_and_seen() -> bool:
            sink.publish("controller/internals", {"t_s": 1.0})
            return collector.count("hil/late/controller/internals") > 0

        assert wait_until(publish_and_seen, 10.0, step_s=0.05)
        assert sink.stats()["session_opens"] == 1
    finally:
        sink.close()
        if reader is not None:
            reader.close()
        if router is not None:
            router.stop()


class GoneBus(can.BusABC):
    """A bus whose interface disappeared: every recv raises."""

    def __init__(self) -> None:
        self.calls = 0
        super().__init__(channel="gone")

    def _recv_internal(self, timeout):
        self.calls += 1
        raise can.CanOperationError("Network is down")

    def send(self, msg, timeout=None):  # pragma: no cover - never used
        raise can.CanOperationError("Network is down")


def test_bridge_survives_a_bus_that_is_gone(caplog) -> None:
    publisher = QueuedPublisher(KeySpace("hil", "gone"),
                                ZenohOptions(connect=(f"tcp/127.0.0.1:{free_port()}",)))
    bridge = Bridge(publisher)
    bus = GoneBus()
    stop = threading.Event()
    thread = threading.Thread(target=bridge.run, args=(bus, stop), kwargs={"poll_s": 0.01})
    thread.start()
    try:
        assert wait_until(lambda: bus.calls >= 3, 5.0)
        assert thread.is_alive()
    finally:
        stop.set()
        thread.join(5)
        bus.shutdown()
    assert not thread.is_alive()
    assert "CAN receive failed" in caplog.text
