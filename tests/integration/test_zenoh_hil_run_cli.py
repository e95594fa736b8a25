"""``hil run --zenoh`` from the command line, as a user runs it next to
``hil router`` and ``hil monitor``: the bench's telemetry reaches a
subscriber in another process, and the run folder is written as without Zenoh."""
from __future__ import annotations

import json

import pytest
from zenoh_testutil import HIL, Collector, Proc, free_port, open_client, start_router, wait_until

pytestmark = pytest.mark.timeout(180)


def test_hil_run_zenoh_cli_publishes_the_live_bench(tmp_path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = start_router(endpoint)
    session = open_client(endpoint)
    collector = Collector()
    sub = session.declare_subscriber("hil/cli-bench/**", collector)
    run_dir = tmp_path / "run"
    bench = Proc([*HIL, "run", "--scenario", "round", "--duration", "6", "--realtime",
                  "--no-plots", "--zenoh", "--connect", endpoint, "--vehicle", "cli-bench",
                  "--out", str(run_dir)], name="bench")
    try:
        assert wait_until(lambda: collector.count("hil/cli-bench/state") > 50, 60.0), \
            bench.output()
        monitor = Proc([*HIL, "monitor", "--once", "--connect", endpoint], name="monitor")
        assert monitor.wait(60.0) == 0, monitor.output()
        assert "cli-bench" in monitor.output() and "LIVE" in monitor.output(), monitor.output()
        assert bench.wait(120.0) == 0, bench.output()
        assert wait_until(lambda: collector.of("hil/cli-bench/run/summary")
                          and any(s["final"] for s in collector.of("hil/cli-bench/run/summary")),
                          10.0)
    finally:
        sub.undeclare()
        session.close()
        bench.kill()
        router.stop()

    metrics = json.loads((run_dir / "metrics.json").read_text())
    final = [s for s in collector.of("hil/cli-bench/run/summary") if s["final"]][-1]
    assert final["triggers"]["traction"] == metrics["tst_t"]
    assert final["triggers"]["steering"] == metrics["tst_delta"]
    assert collector.of("hil/cli-bench/controller/trigger")
    assert collector.of("hil/cli-bench/busload")
    assert (run_dir / "busload.md").exists()
