"""``hil monitor`` (its own process) shows a live bench: started before the
router and the bench exist, it waits, then shows the bench, and says STOPPED
when the bench ends as planned (its last heartbeat "stopping", the plant
stopped; not LOST, not a safe-state fault); ``--once`` prints a snapshot from
a get."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest
from zenoh_testutil import HIL, Proc, free_port, start_router, wait_until

pytestmark = pytest.mark.timeout(180)

HARNESS = Path(__file__).with_name("zenoh_bench_harness.py")


def test_monitor_started_first_shows_the_live_run_then_stale(tmp_path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    monitor = Proc([*HIL, "monitor", "--connect", endpoint, "--plain", "--refresh", "0.2",
                    "--duration", "60", "--validate"], name="monitor")
    router = bench = None
    try:
        assert monitor.wait_line("waiting for zenoh", 15.0), monitor.output()
        router = start_router(endpoint)
        assert monitor.wait_line("waiting for telemetry", 15.0), monitor.output()
        bench = Proc([sys.executable, str(HARNESS), endpoint, "mon", str(tmp_path / "run"),
                      "6", "--realtime"], name="bench")

        def snapshot_with(*texts: str) -> bool:
            blocks = monitor.output().split("hil monitor  ")
            return any(all(t in block for t in texts) for block in blocks[-5:])

        assert wait_until(lambda: snapshot_with(
            "── mon ── LIVE", "  state     x=", "  errors    L_e=", "triggers", "bus load ",
            "  heartbeat running  armed=yes  event", "fault=none"), 40.0), \
            monitor.output()[-3000:]
        # --once from another process while the bench runs: a snapshot from a get
        once = Proc([*HIL, "monitor", "--connect", endpoint, "--once"], name="once")
        assert once.wait(30) == 0, once.output()
        assert "── mon ──" in once.output() and "  state     x=" in once.output()
        assert bench.wait(60) == 0, bench.output()
        assert wait_until(lambda: snapshot_with(
            "── mon ── STOPPED", "stopping  armed=no", "  stopped", "plant     stopped"), 20.0), \
            monitor.output()[-2000:]
        assert "LOST" not in monitor.output().split("hil monitor  ")[-1]
        assert "invalid samples" not in monitor.output()  # every sample matched the schema
        assert monitor.process.poll() is None  # survived the bench going away
        router.stop()
        router = None
        # not a window but a sentinel: the monitor has seen the router go (its
        # session lists none) and goes on refreshing
        assert wait_until(lambda: snapshot_with("routers=[]"), 20.0), monitor.output()[-2000:]
        assert monitor.process.poll() is None  # ... and the router going away
    finally:
        if bench is not None:
            bench.kill()
        monitor.stop()
        if router is not None:
            router.stop()
    assert monitor.process.returncode == 0, monitor.output()[-2000:]


def test_monitor_once_without_any_bench_says_so() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = start_router(endpoint)
    try:
        once = Proc([*HIL, "monitor", "--connect", endpoint, "--once"], name="once")
        assert once.wait(30) == 1
        assert "waiting for telemetry" in once.output()
    finally:
        router.stop()


def test_monitor_rejects_bad_options() -> None:
    for argv in (["--vehicle", "a*"], ["--listen", "tcp/0.0.0.0:7447"]):
        proc = Proc([*HIL, "monitor", *argv, "--once"], name="bad")
        assert proc.wait(30) == 2, proc.output()
