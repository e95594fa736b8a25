"""Fault injection through ``hil run`` (embedded, simulated clock): every fault
counted exactly against the bus log, reproducible by seed, and each bus fault
ends in the documented safe reaction."""
from __future__ import annotations

import json
from pathlib import Path

import can
import pytest

from hil.cli import main
from hil.common.recorder import run_time_s
from hil.common.runfolder import log_time_offset_of
from tests.linkids import HEX_D, HEX_T, ID_D, ID_T, STATUS_PERIOD_S

COMMANDS = f"{HEX_T}-{HEX_D}"  # the fault rules' ID range of T and δ


def _run(tmp_path: Path, name: str, *extra: str, duration: float = 8.0) -> tuple[int, Path]:
    out = tmp_path / name
    status = main(["run", "--duration", str(duration), "--out", str(out), "--no-plots",
                   "--no-busload", *extra])
    return status, out


def _json(run: Path, name: str) -> dict:
    return json.loads((run / name).read_text())


def _frames(run: Path) -> list[tuple]:
    """Every frame of the run's bus log on the run's own clock (the log carries
    epoch times at the run's start second: two runs differ in that alone)."""
    offset = log_time_offset_of(run)
    return [(run_time_s(m.timestamp, offset), m.arbitration_id, bytes(m.data))
            for m in can.LogReader(str(run / "bus.log"))]


def _log_counts(run: Path) -> dict[int, int]:
    counts: dict[int, int] = {}
    for msg in can.LogReader(str(run / "bus.log")):
        counts[msg.arbitration_id] = counts.get(msg.arbitration_id, 0) + 1
    return counts


def _authentic(run: Path) -> list[tuple]:
    """The bus log without what SecOC adds: every frame but the handshake and the
    state authenticator, its payload without CRC, freshness and MAC bytes."""
    from hil.common.codec import Codec

    codec = Codec()
    secoc_only = {codec.frame_id(n) for n in codec.message_names
                  if (codec.secoc_spec(n) or None) is not None
                  and codec.secoc_spec(n).kind != "secured"}
    offset = log_time_offset_of(run)
    return [(run_time_s(m.timestamp, offset), m.arbitration_id,
             codec.mac_payload(m.arbitration_id, m.data))
            for m in can.LogReader(str(run / "bus.log")) if m.arbitration_id not in secoc_only]


def test_dropped_command_frames_are_counted_exactly_and_reproducible(tmp_path: Path) -> None:
    spec = f"tx:drop=0.2@{COMMANDS}"
    status, run = _run(tmp_path, "a", "--fault", spec, "--fault-seed", "3")
    assert status == 0
    faults = _json(run, "faults.json")["controller"]
    sent = _json(run, "controller_summary.json")["frames_sent"]
    counts = _log_counts(run)
    dropped = faults["tx"]["dropped"]
    assert dropped > 0
    # what the controller sent, minus what the wrapper dropped, is on the bus
    assert counts[ID_T] + counts[ID_D] == sent[HEX_T] + sent[HEX_D] - dropped
    # the plant saw every loss as an E2E gap (OKSOMELOST) and rejected nothing
    plant = _json(run, "plant_summary.json")
    assert plant["rejected_total"] == 0
    # same seed: the same run, frame for frame (but for the SecOC bytes: each run
    # draws its key and session values); another seed: another run
    _, again = _run(tmp_path, "b", "--fault", spec, "--fault-seed", "3")
    assert _authentic(again) == _authentic(run)
    assert _frames(again) != _frames(run)  # the MACs
    _, other = _run(tmp_path, "c", "--fault", spec, "--fault-seed", "4")
    assert _authentic(other) != _authentic(run)
    # without authentication the bus logs are equal frame for frame (on the run's clock)
    _, plain = _run(tmp_path, "d", "--fault", spec, "--fault-seed", "3", "--no-secoc")
    _, plain_again = _run(tmp_path, "e", "--fault", spec, "--fault-seed", "3", "--no-secoc")
    assert _frames(plain) == _frames(plain_again)


@pytest.mark.parametrize("engine", [
    ["--threads"],
    pytest.param(["--car", "TESLA_MODEL_3"], marks=pytest.mark.skipif(
        __import__("importlib").util.find_spec("opendbc") is None, reason="needs opendbc")),
])
def test_the_faults_are_wired_into_every_engine(tmp_path: Path, engine: list[str]) -> None:
    """The same spec on the threads run and the chain (hil.runner.nodes.with_fault):
    what the controller sent minus what was dropped is on the bus, exactly."""
    status, run = _run(tmp_path, "f", "--fault", f"tx:drop=0.2@{COMMANDS}", *engine,
                       duration=6.0)
    assert status == 0
    faults = _json(run, "faults.json")["controller"]
    sent = _json(run, "controller_summary.json")["frames_sent"]
    counts = _log_counts(run)
    assert faults["tx"]["dropped"] > 0
    assert counts[ID_T] + counts[ID_D] == sent[HEX_T] + sent[HEX_D] - faults["tx"]["dropped"]


def test_a_lost_first_steering_frame_does_not_stall_the_arming(tmp_path: Path) -> None:
    """The plant needs a fresh command on each channel; if the steering frames
    are lost until the plant's next status (0.1 s), that status still says
    "arming" and the controller sends what the law holds again (kind
    "arming"): the plant arms then."""
    status, run = _run(tmp_path, "lost", "--fault", f"tx:drop=1@{HEX_D}@0s+0.09s",
                       duration=2.0)
    assert status == 0
    controller = _json(run, "controller_summary.json")
    plant = _json(run, "plant_summary.json")
    assert controller["arming_resends"] == 2  # traction and steering, once
    transitions = [row[1] for row in plant["supervision"]["transitions"]]
    assert transitions[:2] == ["arming", "active"]
    assert plant["supervision"]["transitions"][1][0] == pytest.approx(STATUS_PERIOD_S, abs=0.011)


def test_bus_off_of_the_controller_stops_it_and_the_plant_brakes(tmp_path: Path) -> None:
    status, run = _run(tmp_path, "busoff", "--fault", "busoff=3s+0.5s", duration=6.0)
    assert status == 1  # the run ended in a fault
    controller = _json(run, "controller_summary.json")
    assert controller["fault"] == "bus:bus_off"
    plant = _json(run, "plant_summary.json")
    safe = [row for row in plant["supervision"]["transitions"] if row[1] == "safe"]
    assert safe and safe[0][2] in ("heartbeat_lost", "controller_fault")
    assert safe[0][0] <= 3.0 + 0.3 + 0.1 + 0.002  # heartbeat timeout after the last one
    health = controller["bus_health"]
    assert health["counts"].get("bus_off", 0) >= 1


def test_the_plants_interface_going_down_is_a_safe_state(tmp_path: Path) -> None:
    status, run = _run(tmp_path, "down", "--plant-fault", "down=3s+0.2s", duration=6.0)
    assert status == 1
    plant = _json(run, "plant_summary.json")
    safe = [row for row in plant["supervision"]["transitions"] if row[1] == "safe"]
    assert safe[0][2] == "bus_fault" and 3.0 <= safe[0][0] <= 3.002
    # the controller hears no state any more: it faults and stops commanding
    controller = _json(run, "controller_summary.json")
    assert controller["fault"] in ("state_timeout", "plant_safe_state:bus_fault")


def test_corrupt_command_frames_latch_the_plant_safe_state(tmp_path: Path) -> None:
    status, run = _run(tmp_path, "corrupt", "--fault", f"tx:corrupt=1@{HEX_T}@4s+1s",
                       duration=6.0)
    plant = _json(run, "plant_summary.json")
    assert plant["rejected"].get("crc", 0) >= 3
    safe = [row for row in plant["supervision"]["transitions"] if row[1] == "safe"]
    assert safe[0][2] == "command_invalid" and 4.0 <= safe[0][0] < 5.0
    controller = _json(run, "controller_summary.json")
    assert controller["fault"] == "plant_safe_state:command_invalid"
    assert status == 1


def test_a_full_transmit_queue_is_retried_within_bounds_and_counted(tmp_path: Path) -> None:
    """ENOBUFS for 3 ms: the bounded retries give up (nothing blocks), the sends
    are counted as dropped; fewer than 10 consecutive failures: no fault."""
    status, run = _run(tmp_path, "enobufs", "--fault", "enobufs=3s+0.003s", duration=4.0)
    assert status == 0
    transmit = _json(run, "controller_summary.json")["transmit"]
    faults = _json(run, "faults.json")["controller"]["tx"]
    assert faults["enobufs"] >= 1
    # on the simulated clock only the retry count bounds the retries (2 a send),
    # whatever the host's load: every refused send was tried three times
    assert transmit["dropped"] >= 1
    assert transmit["retries"] == 2 * transmit["dropped"]
    assert faults["enobufs"] == 3 * transmit["dropped"]


def _status(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse's own refusal of a bad value
        return int(exc.code)


@pytest.mark.parametrize("argv, message", [
    (["--fault", "drop=1.5"], "probability"),
    (["--fault", "explode=1"], "explode"),
    (["--threads", "--car", "TESLA_MODEL_3"], "not supported by the threads run"),
])
def test_bad_fault_options_are_one_line_errors(tmp_path: Path, capsys, argv, message) -> None:
    assert _status(["run", "--out", str(tmp_path / "x"), *argv]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith("hil run: ") and message in last  # the reason, on one line
