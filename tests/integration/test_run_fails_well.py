"""``hil run`` when the link is too slow or never works: a command that is
too old is refused and, three in a row, a named fault (issue 20, item 2); a
run that never got a state sample is a controller fault and a non-zero exit,
however early the fault starts (item 3)."""
from __future__ import annotations

import json

import pytest

from hil.cli import main


def _run(tmp_path, *extra: str) -> tuple[int, dict, dict]:
    out = tmp_path / "run"
    code = main(["run", "--duration", "3", "--no-plots", "--no-busload", "--out", str(out),
                 *extra])
    controller = json.loads((out / "controller_summary.json").read_text())
    plant = json.loads((out / "plant_summary.json").read_text())
    return code, controller, plant


def test_commands_200_ms_late_are_refused_with_a_named_fault(tmp_path) -> None:
    code, controller, plant = _run(tmp_path, "--plant-fault", "rx:delay=200ms")
    assert code == 1
    assert controller["fault"] == "plant_safe_state:command_expired"
    assert plant["supervision"]["fault"] == "command_expired"
    assert plant["secoc"]["refused"]["expired"] >= 3
    assert plant["applied_commands"] == {"traction": 0, "steering": 0}
    assert plant["rejected"]["secoc_expired"] == plant["secoc"]["refused"]["expired"]


def test_a_small_delay_is_within_the_bound(tmp_path) -> None:
    code, controller, plant = _run(tmp_path, "--plant-fault", "rx:delay=20ms")
    assert code == 0 and controller["fault"] is None
    assert plant["secoc"]["refused"]["expired"] == 0
    assert 20.0 - 1e-6 <= plant["secoc"]["worst_accepted_age_ms"] <= 30.0


@pytest.mark.parametrize("faults", [
    ("--fault", "rx:drop=1"),
    ("--fault", "busoff=0s+10s"),
    ("--fault", "down=0s+10s"),
    ("--plant-fault", "tx:drop=1"),
    ("--plant-fault", "tx:corrupt=1"),
    ("--fault", "rx:drop=1", "--duration", "8"),  # past the first-sample timeout (5 s)
], ids=["rx-drop", "busoff", "down", "plant-tx-drop", "plant-tx-corrupt", "rx-drop-8s"])
def test_a_run_that_never_got_a_state_sample_fails(tmp_path, faults) -> None:
    code, controller, _ = _run(tmp_path, *faults)
    assert code == 1
    assert controller["samples"] == 0 and controller["fault"] == "no_state_sample"
