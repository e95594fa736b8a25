"""Process and bus faults on real SocketCAN, plant and controller as separate
processes (issue 9, items 3 and 5): SIGKILL and SIGSTOP of the controller,
the plant killed, the interface going down and up. Short scenarios (the VM
runs Python ~14x slower; the time scale of the tier applies).

What the test process sees is what any other node on the bus would see: it
listens on vcan0 for PlantStatus / PlantMotion and waits, with a deadline, for
the condition the fault must lead to."""
from __future__ import annotations

import csv
import shutil
import signal
import subprocess
import time

import pytest
from tierutil import (
    ARTIFACTS,
    REPO_ROOT,
    SCENARIO,
    STARTUP_ALLOWANCE_S,
    TIME_SCALE,
    hil_command,
    read_json,
    stop_process,
    wait_for_file,
)

from tests.linkids import HEX_D, HEX_T

pytestmark = [pytest.mark.hil, pytest.mark.slow,
              pytest.mark.timeout(int(4 * STARTUP_ALLOWANCE_S + 120 / TIME_SCALE))]

STEP_S = 0.001  # the plant's integration step [s]
WALL = 1.0 / TIME_SCALE  # wall seconds per simulated second


class Bench:
    """``hil plant`` and ``hil controller`` on the tier's channel, plus a listener."""

    def __init__(self, name: str, channel: str) -> None:
        import can

        from hil.common.codec import Codec

        self.dir = ARTIFACTS / name
        shutil.rmtree(self.dir, ignore_errors=True)
        self.dir.mkdir(parents=True)
        self.channel = channel
        self.codec = Codec()
        self.listener = can.Bus(interface="socketcan", channel=channel)
        self.plant: subprocess.Popen | None = None
        self.controllers: list[subprocess.Popen] = []
        self._logs: list = []

    def _spawn(self, name: str, argv: list[str]) -> subprocess.Popen:
        log = open(self.dir / f"{name}.log", "w")
        self._logs.append(log)
        return subprocess.Popen(argv, cwd=REPO_ROOT, stdout=log, stderr=subprocess.STDOUT)

    def start_plant(self) -> None:
        self.plant = self._spawn("plant", hil_command(
            "plant", "-i", "socketcan", "-c", self.channel, "--time-scale", repr(TIME_SCALE),
            "--scenario", SCENARIO, "--summary", str(self.dir / "plant_summary.json"),
            "--applied", str(self.dir / "plant_applied.csv"),
            "--ready-file", str(self.dir / "ready.plant")))
        # not waited for here: the controller starts alongside (start-ups take a
        # minute each in the VM), start_controller waits for both

    def start_controller(self, duration_s: float = 30.0) -> subprocess.Popen:
        index = len(self.controllers)
        out = self.dir / f"controller{index}"
        process = self._spawn(f"controller{index}", hil_command(
            "controller", "-i", "socketcan", "-c", self.channel, "--time-scale",
            repr(TIME_SCALE), "--scenario", SCENARIO, "--duration", repr(duration_s),
            "--out", str(out), "--ready-file", str(out / "ready")))
        out.mkdir(exist_ok=True)
        wait_for_file(self.dir / "ready.plant", self.plant, STARTUP_ALLOWANCE_S)
        wait_for_file(out / "ready", process, STARTUP_ALLOWANCE_S)
        self.controllers.append(process)
        return process

    def wait_frame(self, name: str, condition, timeout_s: float):
        """The first frame of message ``name`` for which ``condition(frame)`` holds."""
        import can

        frame_id = self.codec.frame_id(name)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                msg = self.listener.recv(timeout=0.5)
            except can.CanError:  # the interface is down: nothing to see yet
                continue
            if msg is None or msg.is_error_frame or msg.arbitration_id != frame_id:
                continue
            frame = self.codec.decode(msg)
            if condition(frame):
                return frame
        pytest.fail(f"no {name} frame with the condition within {timeout_s:.0f} s wall")

    def wait_running(self) -> None:
        """The plant applies commands (its status says so)."""
        self.wait_frame("PlantStatus", lambda s: s.supervision == "active", 5 * WALL + 60)

    def close(self) -> None:
        for process in [*self.controllers, self.plant]:
            if process is not None and process.poll() is None:
                stop_process(process)
        for log in self._logs:
            log.close()
        self.listener.shutdown()


@pytest.fixture
def bench(vcan_channel, request):
    bench = Bench(request.node.name.split("[")[0], vcan_channel)
    yield bench
    bench.close()


def _plant_lateness_s(plant: dict) -> float:
    """The plant loop's worst lateness, in simulated seconds."""
    return plant["timing"]["max_lateness_ms"] * 1e-3 * TIME_SCALE


def _since_first_active(transitions: list) -> list:
    """The supervision's transitions from the first ``active`` on. A plant that
    starts before its controller has finished starting (seconds in the VM) may
    latch ``never_armed`` first and re-arm from it: that is not the fault under test."""
    states = [row[1] for row in transitions]
    assert "active" in states, transitions
    return transitions[states.index("active"):]


def _applied_after(bench: Bench, t_s: float) -> list[dict]:
    with open(bench.dir / "plant_applied.csv", newline="") as handle:
        return [row for row in csv.DictReader(handle) if float(row["t_s"]) > t_s]


def test_sigkill_of_the_controller_puts_the_plant_in_its_safe_state(bench) -> None:
    bench.start_plant()
    controller = bench.start_controller()
    bench.wait_running()
    controller.kill()
    controller.wait(timeout=30)
    bench.wait_frame("PlantStatus", lambda s: s.safe_state, 2 * WALL + 60)
    stopped = bench.codec.signal_spec("PlantMotion", "u_mps").quantise(0.0)  # u = 0 on the DBC grid
    bench.wait_frame("PlantMotion", lambda m: m.u_mps == stopped, 10 * WALL + 60)
    assert stop_process(bench.plant) == 0
    plant = read_json(bench.dir / "plant_summary.json")
    sup = plant["supervision"]
    safe = [row for row in _since_first_active(sup["transitions"]) if row[1] == "safe"]
    assert safe and safe[0][2] == "heartbeat_lost", sup
    # the stated deadline: the heartbeat timeout, plus one step, plus how late the
    # plant's own loop was (its cycles are caught up on the simulated clock)
    late = safe[0][0] - sup["last_heartbeat_s"]
    assert sup["timeout_s"] < late <= sup["timeout_s"] + STEP_S + _plant_lateness_s(plant), \
        (late, plant["timing"])
    print(f"\n[hil tier] SIGKILL: safe state {late * 1e3:.1f} ms (simulated) after the last "
          f"heartbeat (timeout {sup['timeout_s'] * 1e3:.0f} ms)")
    assert _applied_after(bench, safe[0][0]) == []


def test_sigstop_of_the_controller_is_a_safe_state_without_silent_resume(bench) -> None:
    bench.start_plant()
    controller = bench.start_controller()
    bench.wait_running()
    controller.send_signal(signal.SIGSTOP)
    stopped = time.monotonic()
    bench.wait_frame("PlantStatus", lambda s: s.safe_state, 2 * WALL + 60)
    remaining = 0.5 * WALL - (time.monotonic() - stopped)
    if remaining > 0:
        time.sleep(remaining)  # the stimulus: stopped for at least 0.5 s of simulated time
    controller.send_signal(signal.SIGCONT)
    assert controller.wait(timeout=5 * WALL + 60) == 1  # it faults and ends
    summary = read_json(bench.dir / "controller0" / "controller_summary.json")
    assert summary["fault"] in ("state_timeout", "plant_safe_state:heartbeat_lost"), summary
    status = bench.wait_frame("PlantStatus", lambda s: True, 2 * WALL + 30)
    assert status.safe_state and status.supervision == "safe"
    assert stop_process(bench.plant) == 0
    plant = read_json(bench.dir / "plant_summary.json")
    since_active = _since_first_active(plant["supervision"]["transitions"])
    transitions = [row[1] for row in since_active]
    assert transitions[-1] == "safe" and transitions.count("safe") == 1
    safe_at = next(row[0] for row in since_active if row[1] == "safe")
    assert _applied_after(bench, safe_at) == []  # nothing applied after the fault


def test_a_killed_plant_makes_the_controller_fault_and_stop(bench) -> None:
    bench.start_plant()
    controller = bench.start_controller()
    bench.wait_running()
    bench.plant.kill()
    bench.plant.wait(timeout=30)
    assert controller.wait(timeout=5 * WALL + 60) == 1
    summary = read_json(bench.dir / "controller0" / "controller_summary.json")
    assert summary["fault"] == "state_timeout", summary
    late = summary["fault_at_s"] - summary["last_sample_s"]
    # the controller's loop wakes at least every 10 ms wall: the timeout + that
    assert summary["state_timeout_s"] < late <= summary["state_timeout_s"] + 0.01 * TIME_SCALE \
        + 0.05, late
    print(f"\n[hil tier] plant killed: controller fault {late * 1e3:.1f} ms (simulated) after "
          f"the last state sample (timeout {summary['state_timeout_s'] * 1e3:.0f} ms)")
    # it stopped commanding: one neutral command after the fault, then nothing
    assert summary["neutral_commands"] == 1
    sent = summary["frames_sent"]
    assert sent[HEX_T] == summary["triggers"]["traction"] + 1
    assert sent[HEX_D] == summary["triggers"]["steering"]


def _ip_link(channel: str, state: str) -> None:
    subprocess.run(["ip", "link", "set", channel, state], check=True, timeout=30)


def test_the_interface_going_down_and_up_is_detected_and_recoverable(bench, vcan_channel
                                                                    ) -> None:
    """Down: the controller faults (bus:down) and ends, the plant latches its safe
    state (bus_fault). Up: after the plant's bus has recovered (1 s of clean
    traffic), a new controller re-arms it (the documented recovery)."""
    if shutil.which("ip") is None:
        pytest.fail("ip (iproute2) not found")
    bench.start_plant()
    first = bench.start_controller()
    bench.wait_running()
    _ip_link(vcan_channel, "down")
    try:
        assert first.wait(timeout=5 * WALL + 60) == 1
    finally:
        _ip_link(vcan_channel, "up")
    summary = read_json(bench.dir / "controller0" / "controller_summary.json")
    assert summary["fault"] == "bus:down", summary
    # the plant talks again: its status says safe (latched), for 1.5 s of simulated time
    statuses = [bench.wait_frame("PlantStatus", lambda s: True, 2 * WALL + 30)
                for _ in range(15)]
    assert all(s.safe_state and s.fault == "bus_fault" for s in statuses), statuses[-1]
    bench.start_controller(duration_s=2.0)
    bench.wait_running()
    assert stop_process(bench.plant) == 0
    plant = read_json(bench.dir / "plant_summary.json")
    transitions = [(row[1], row[2]) for row in plant["supervision"]["transitions"]]
    assert ("safe", "bus_fault") in transitions
    assert transitions.index(("safe", "bus_fault")) < len(transitions) - 1
    assert ("active", "none") in transitions[transitions.index(("safe", "bus_fault")):]
    assert plant["bus_health"]["counts"].get("down", 0) >= 1
