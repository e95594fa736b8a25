"""The multi-process Zenoh bench on real SocketCAN (issue 14, item 4):
``hil router``, then ``hil run -i socketcan -c vcan0 --zenoh``, whose recorder,
plant, controller (with its own Zenoh sink) and bridge are separate processes;
the subscriber is this test's process. Every state sample the bridge saw and
every trigger event the controller made is counted against the bus log and
the run folder: what arrived plus what a publisher says it dropped is what
was on the bus."""
from __future__ import annotations

import csv
import sys
from collections import Counter
from pathlib import Path

import can
import pytest
from tierutil import ARTIFACTS, ID_MOTION, ID_POSE, STARTUP_ALLOWANCE_S, TIME_SCALE, hil_command

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "integration"))

DURATION_S = 3.0  # simulated: short, the VM is slow
pytestmark = [pytest.mark.hil, pytest.mark.slow,
              pytest.mark.timeout(int(2 * STARTUP_ALLOWANCE_S + 3 * DURATION_S / TIME_SCALE))]


def test_every_sample_and_trigger_of_a_socketcan_run_reaches_a_subscriber(vcan_channel
                                                                         ) -> None:
    from zenoh_testutil import Collector, Proc, free_port, open_client, start_router, wait_until

    run_dir = ARTIFACTS / "zenoh-processes" / "run"
    vehicle = "vcanbench"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = start_router(endpoint, timeout_s=STARTUP_ALLOWANCE_S)
    session = open_client(endpoint)
    collector = Collector()
    sub = session.declare_subscriber(f"hil/{vehicle}/**", collector)
    bench = Proc(hil_command("run", "--ready-timeout", repr(STARTUP_ALLOWANCE_S),
                             "-i", "socketcan", "-c", vcan_channel, "--force",
                             "--time-scale", repr(TIME_SCALE), "--duration", repr(DURATION_S),
                             "--no-plots", "--zenoh", "--connect", endpoint,
                             "--vehicle", vehicle, "--out", str(run_dir)), name="hil run")
    try:
        assert bench.wait(2 * STARTUP_ALLOWANCE_S + 2 * DURATION_S / TIME_SCALE) == 0, \
            bench.output()[-3000:]
        # the bridge's and the sink's final reports are the last things they publish
        assert wait_until(lambda: collector.of(f"hil/{vehicle}/bridge/stats")
                          and any(s.get("final") for s in
                                  collector.of(f"hil/{vehicle}/run/summary")), 60.0)
    finally:
        sub.undeclare()
        session.close()
        bench.kill()
        router.stop()

    on_bus = Counter(msg.arbitration_id for msg in can.LogReader(str(run_dir / "bus.log")))
    stats = collector.of(f"hil/{vehicle}/bridge/stats")[-1]
    states = collector.of(f"hil/{vehicle}/state")
    # what a publisher could not send is counted (all topics together)
    dropped = stats["queue_drops"] + stats["no_session_drops"] + stats["publish_errors"]
    assert stats["state_samples"] == on_bus[ID_POSE] == on_bus[ID_MOTION]
    assert on_bus[ID_POSE] - dropped <= len(states) <= on_bus[ID_POSE], (len(states), stats)
    if dropped == 0:
        assert [s["sample"] for s in states] == list(range(1, on_bus[ID_POSE] + 1))
    with open(run_dir / "triggers.csv", newline="") as handle:
        triggers = [row for row in csv.DictReader(handle) if row["kind"] == "trigger"]
    events = collector.of(f"hil/{vehicle}/controller/trigger")
    summary = [s for s in collector.of(f"hil/{vehicle}/run/summary") if s.get("final")][-1]
    sink = collector.of(f"hil/{vehicle}/sink/stats")[-1]
    sink_dropped = sink["queue_drops"] + sink["no_session_drops"] + sink["publish_errors"]
    assert len(triggers) - sink_dropped <= len(events) <= len(triggers)
    if sink_dropped == 0:
        assert [(e["command"], e["t_s"]) for e in events] == \
            [(t["command"], float(t["t_s"])) for t in triggers]
    # the run's own record of its triggers (3 s is too short for the indices of
    # (72), which start at 5 s: metrics.json says so instead)
    for command in ("traction", "steering"):
        assert summary["triggers"][command] == sum(t["command"] == command for t in triggers)
    print(f"\n[hil tier] Zenoh across processes: {len(states)} of {on_bus[ID_POSE]} state "
          f"samples, {len(events)} of {len(triggers)} trigger events received "
          f"(dropped and counted: bridge {dropped}, sink {sink_dropped})")
