"""``hil study car-closed-loop``: the car side's validation driver as a hil
subcommand (it was the module's own __main__): its JSON is the library's
summary of the same closed loop, and bad values are one line."""
from __future__ import annotations

import json

import pytest

pytest.importorskip("opendbc", reason="the 'car' extra (opendbc) is not installed")

from hil.cli import main
from hil.vehicle.closed_loop import closed_loop_summary


def test_the_study_prints_the_closed_loops_summary(capsys):
    assert main(["study", "car-closed-loop", "--car", "TESLA_MODEL_3",
                 "--scenario", "round-smooth", "--duration", "6"]) == 0
    printed = json.loads(capsys.readouterr().out)
    expected = json.loads(json.dumps(closed_loop_summary("TESLA_MODEL_3", "round-smooth",
                                                         duration_s=6.0), default=str))
    for summary in (printed, expected):
        summary["metrics"].pop("ct_s")  # the law's compute time: wall clock, not the run
    assert printed == expected  # the simulated clock: the same run twice, equal
    assert printed["car"] == "TESLA_MODEL_3" and printed["metrics"]["tst_t"] > 0


@pytest.mark.parametrize("argv, complaint", [
    (["--duration", "-1"], "--duration"),
    (["--duration", "nan"], "--duration"),
])
def test_bad_values_are_one_line(capsys, argv, complaint):
    with pytest.raises(SystemExit) as exc:
        main(["study", "car-closed-loop", *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and complaint in err[0], err
