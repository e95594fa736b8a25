"""Golden metrics of the three controllers on both scenarios of Section 6.

These pin what the implementation honestly produces today, exactly: the
offline loop is deterministic (one simulated clock, one thread), so any change
of a last bit — of the law, the model, the order of a sum, the libm the
compiled paths call — is a change of behaviour and shows up here, however
small (the event-triggered loops dither, so such a change moves trigger
instants and counts). They are NOT the paper's targets (docs/controller.md
has the comparison with Tables 3 and 4). Regenerate deliberately, and say
why in the commit, with
``HIL_REGEN_GOLDEN=1 pytest tests/integration/test_golden_metrics.py``.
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
KEYS = ("mte_le_m", "mte_psi_rad", "mci_t_n", "mci_delta_rad", "tst_t", "tst_delta")


def golden_path(scenario: str) -> Path:
    return GOLDEN_DIR / f"law_{scenario}.json"


@pytest.mark.slow
@pytest.mark.parametrize("scenario, controller", CASES)
def test_golden_metrics(scenario, controller):
    result = simulate(make_controller(controller), get_scenario(scenario),
                      controller_name=controller)
    metrics = {k: v for k, v in result.metrics().items() if k in KEYS}
    path = golden_path(scenario)
    stored = json.loads(path.read_text()) if path.exists() else {}
    if REGEN:
        stored[controller] = metrics
        GOLDEN_DIR.mkdir(exist_ok=True)
        path.write_text(json.dumps(stored, indent=2, sort_keys=True) + "\n")
        pytest.skip(f"regenerated {path.name}:{controller}")
    assert controller in stored, (f"no golden entry {path.name}:{controller}; "
                                  "run with HIL_REGEN_GOLDEN=1")
    # JSON keeps a float's every bit (repr round-trips), so equality is exact
    assert metrics == stored[controller]
