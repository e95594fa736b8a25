"""The bridge survives subscriber churn (including subscribers killed with
SIGKILL) and a router restart: it keeps decoding, reconnects, counts what it
could not deliver, and exits cleanly. Router, bridge and the churning
subscribers are separate processes; the steady subscriber is this process."""
from __future__ import annotations

import json
import signal
import time

import pytest
from zenoh_testutil import (
    HIL,
    Collector,
    Proc,
    free_port,
    open_client,
    start_router,
    wait_until,
    write_scenario_log,
)

pytestmark = pytest.mark.timeout(240)


def _stats(collector: Collector) -> dict:
    stats = collector.of("hil/churn/bridge/stats")
    return stats[-1] if stats else {}


def test_subscriber_churn_and_router_restart(tmp_path) -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    log = tmp_path / "bench.log"
    counts = write_scenario_log(log, seconds=40.0)
    router = start_router(endpoint)
    summary = tmp_path / "bridge.json"
    bridge = Proc([*HIL, "bridge", "--connect", endpoint, "--vehicle", "churn", "--replay",
                   str(log), "--replay-speed", "1", "--stats-period", "0.2",
                   "--summary", str(summary)], name="bridge")
    sessions = []
    churners: list[Proc] = []
    try:
        steady = open_client(endpoint)
        sessions.append(steady)
        collector = Collector()
        steady.declare_subscriber("hil/churn/**", collector)
        assert wait_until(lambda: collector.count("hil/churn/state") > 50, 20.0), \
            bridge.output()

        # churn: monitors (separate processes) come and go, some killed hard
        for i in range(4):
            churners.append(Proc([*HIL, "monitor", "--connect", endpoint, "--plain",
                                  "--refresh", "0.1"], name=f"monitor{i}"))
        # every monitor is up and drawing (it subscribed) before it is stopped
        assert wait_until(lambda: all("churn" in proc.output() for proc in churners), 60.0), \
            [proc.output()[-300:] for proc in churners]
        for i, proc in enumerate(churners):
            if i % 2:
                proc.process.send_signal(signal.SIGKILL)
            else:
                proc.stop()
        for _ in range(5):  # and in-process sessions opened and closed quickly
            session = open_client(endpoint)
            session.declare_subscriber("hil/**", lambda s: None)
            time.sleep(0.1)  # the stimulus: a session that lives 0.1 s
            session.close()
        before = collector.count("hil/churn/state")
        assert wait_until(lambda: collector.count("hil/churn/state") > before + 50, 10.0)  # flowing
        assert bridge.process.poll() is None

        # router restart
        router.process.send_signal(signal.SIGKILL)
        router.process.wait(5)
        time.sleep(2.0)  # the stimulus: 2 s without a router
        outage_count = collector.count("hil/churn/state")
        assert bridge.process.poll() is None, bridge.output()
        router = start_router(endpoint)
        assert wait_until(lambda: collector.count("hil/churn/state") > outage_count + 100,
                          30.0), "no samples after the router restart"
        seqs = [s["seq"] for s in collector.of("hil/churn/state")]
        assert seqs == sorted(seqs)
        assert seqs[-1] + 1 > len(seqs)  # the outage left a gap the subscriber can see
        # the bridge counted the samples it could not deliver during the outage
        assert wait_until(lambda: _stats(collector).get("unmatched_puts", 0) > 0, 5.0), \
            _stats(collector)
        bridge.process.send_signal(signal.SIGINT)
        assert bridge.wait(30) == 0, bridge.output()
    finally:
        for proc in churners:
            proc.kill()
        bridge.kill()
        for session in sessions:
            session.close()
        router.stop()
    final = json.loads(summary.read_text())
    assert final["undecodable"] == 0
    assert final["decoded"] == final["frames_rx"] > 0
    assert final["frames_rx"] <= sum(counts.values())
    # stopped between the two frames of one sample at most
    assert final["by_message"]["PlantPose"] - final["state_samples"] in (0, 1)
    assert final["queue_drops"] == 0  # the CAN side never waited for zenoh
    assert final["session_opens"] == 1  # one session, reconnected by zenoh itself
