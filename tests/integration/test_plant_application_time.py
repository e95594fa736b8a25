"""Command application time on the simulated clock (issue 15): the embedded
run applies every command exactly at its receive timestamp; with the
emulated transport delay exactly one sub-step after it."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.runner.embedded import run_embedded
from hil.runner.options import RunOptions


def _application(run_dir: Path, **options) -> dict:
    run_embedded(RunOptions(scenario="round", controller="et-acc", run_dir=run_dir,
                            duration_s=3.0, **options))
    return json.loads((run_dir / "plant_summary.json").read_text())["command_application"]


def test_every_command_is_applied_at_its_receive_timestamp(tmp_path: Path) -> None:
    application = _application(tmp_path)
    errors = application["error_ms"]
    assert errors["count"] > 20  # the T and δ triggers of 3 s and the neutral command
    assert application["exact"] == errors["count"]
    assert errors["max"] == 0.0 and application["late"] == 0
    assert application["rx_time_clamped"] == 0


def test_the_transport_delay_is_one_sub_step_exactly(tmp_path: Path) -> None:
    application = _application(tmp_path, transport_delay=True)
    errors = application["error_ms"]
    assert errors["count"] > 20 and application["exact"] == 0
    assert application["late"] == errors["count"]  # each taken at the next instant
    # t_{k+1} - t_k of the float grid k * 1 ms: 1 ms to within k * 2^-52 ms
    assert errors["p50"] == pytest.approx(1.0, abs=1e-9)
    assert errors["max"] == pytest.approx(1.0, abs=1e-9)
