"""Golden metrics of the three controllers on both scenarios of Section 6.

These pin what the implementation honestly produces today (with a
tolerance), so an unintended change of the law shows up; they are NOT the
paper's targets (docs/controller.md has the comparison with Tables 3 and 4).
Regenerate deliberately with ``HIL_REGEN_GOLDEN=1 pytest tests/integration/test_golden_metrics.py``.

Tolerances: the event-triggered loops dither (each δ event moves δ by at
least b_r = 0.1 rad), so a last-bit change of floating-point rounding (libm,
summation order) moves trigger instants and the counts; MTE/MCI are
averages and move much less.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from controller_app.law import make_controller
from controller_app.law.reference import get_scenario
from hil.simulation.simulator import simulate

GOLDEN_DIR = Path(__file__).resolve().parents[1] / "golden"
REGEN = os.environ.get("HIL_REGEN_GOLDEN") == "1"
CASES = [("round", "et-acc"), ("round", "et-dac"), ("round", "rdc"),
         ("sudden", "et-acc"), ("sudden", "et-dac"), ("sudden", "rdc")]
REL_TOL = {"mte_le_m": 0.10, "mte_psi_rad": 0.10, "mci_t_n": 0.10, "mci_delta_rad": 0.10,
           "tst_t": 0.20, "tst_delta": 0.20}


def golden_path(scenario: str) -> Path:
    return GOLDEN_DIR / f"law_{scenario}.json"


@pytest.mark.slow
@pytest.mark.parametrize("scenario, controller", CASES)
def test_golden_metrics(scenario, controller):
    result = simulate(make_controller(controller), get_scenario(scenario),
                      controller_name=controller)
    metrics = {k: v for k, v in result.metrics().items() if k in REL_TOL}
    path = golden_path(scenario)
    stored = json.loads(path.read_text()) if path.exists() else {}
    if REGEN:
        stored[controller] = metrics
        GOLDEN_DIR.mkdir(exist_ok=True)
        path.write_text(json.dumps(stored, indent=2, sort_keys=True) + "\n")
        pytest.skip(f"regenerated {path.name}:{controller}")
    assert controller in stored, f"no golden entry {path.name}:{controller}; run with HIL_REGEN_GOLDEN=1"
    for key, tol in REL_TOL.items():
        assert metrics[key] == pytest.approx(stored[controller][key], rel=tol), key
