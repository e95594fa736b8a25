"""``hil sweep``'s car engine: ET-ACC-car on an emulated car whose true mass
(and inertia, cornering stiffnesses) the law does not know; each run is the
car-side closed loop with the link modelled, which is the embedded chain
sample for sample (tests/integration/test_chain_run.py). Short runs (6 s: the
indices start at 5 s)."""
from __future__ import annotations

import pytest

pytest.importorskip("opendbc", reason="opendbc (the 'car' extra, Python >= 3.11, < 3.13) "
                    "is not installed")

from hil.cli import main
from hil.sweep.car import CAR_RESULT_COLUMNS, CarUnderTest
from hil.sweep.spec import SpecError, parse_spec
from hil.sweep.table import read_table

SPEC = """
name = "car-tiny"
scenarios = ["round-smooth"]
controllers = ["et-acc-car"]
engines = ["car"]
duration_s = 6
[fixed]
"car.platform" = "TESLA_MODEL_3"
[grid]
"car.mass_scale" = [1.0, 1.2]
"""


def test_a_car_sweep_runs_the_emulated_car_with_its_true_mass(tmp_path):
    spec = tmp_path / "car.toml"
    spec.write_text(SPEC)
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--serial", "--out", str(out), "--no-progress",
                 "--no-plots"]) == 0
    rows = read_table(out / "runs.parquet")
    assert [r["car.mass_scale"] for r in rows] == [1.0, 1.2]
    for r in rows:
        assert r["status"] == "ok" and r["engine"] == "car" and r["car.platform"] == "TESLA_MODEL_3"
        assert all(name in r for name in CAR_RESULT_COLUMNS)
        assert r["command_frames"] == r["tst_t"] + r["tst_delta"] > 0
        assert r["steering_clamped_share"] == 0.0 and r["accel_clamped_share"] == 0.0
    # a heavier car than the law knows accelerates less for the same force: the law
    # spends more force (MCI-T, on what it asked for) on the same path
    assert rows[1]["mci_t_n"] > rows[0]["mci_t_n"]
    summary = (out / "summary.md").read_text()
    assert "## The emulated car" in summary and "cross-track mean [m]" in summary


def test_car_parameters_belong_to_the_car_engine():
    with pytest.raises(SpecError, match="offline engine does not take"):
        parse_spec({"scenarios": ["round-smooth"], "controllers": ["et-acc-car"],
                    "fixed": {"car.mass_scale": 1.2}})
    with pytest.raises(ValueError, match="within"):
        CarUnderTest(mass_scale=0.0)


def test_an_ins_on_the_swept_car_is_the_chains(tmp_path):
    """car.ins_position_m / car.ins_heading_rad: the fixes of hil run --car --ins
    (the closed loop equals the chain with them, tests/integration/test_chain_run.py);
    both or neither, each in range."""
    spec = tmp_path / "car.toml"
    spec.write_text(SPEC.replace('[grid]\n"car.mass_scale" = [1.0, 1.2]',
                                 '"car.ins_position_m" = 0.01\n"car.ins_heading_rad" = 0.003\n'
                                 '[grid]\n"car.mass_scale" = [1.0, 1.2]'))
    plain = tmp_path / "plain.toml"
    plain.write_text(SPEC)
    for path, out in ((spec, tmp_path / "out"), (plain, tmp_path / "plain")):
        assert main(["sweep", str(path), "--serial", "--out", str(out), "--no-progress",
                     "--no-plots"]) == 0
    rows, without = (read_table(tmp_path / o / "runs.parquet") for o in ("out", "plain"))
    assert [(r["status"], r["car.ins_position_m"]) for r in rows] == [("ok", 0.01)] * 2
    # fused, the estimate is closer to the truth than dead reckoning's on the same car
    # (6 s: 2.3 against 5.8 mm RMS)
    for fused, alone in zip(rows, without):
        assert fused["estimator_position_rms_m"] < alone["estimator_position_rms_m"]
    assert CarUnderTest().ins() is None
    for bad, message in (({"ins_position_m": 0.01}, "car.ins_heading_rad must be in"),
                         ({"ins_position_m": -1.0, "ins_heading_rad": 0.003},
                          "car.ins_position_m must be in (0, 10]"),
                         ({"ins_position_m": 0.01, "ins_heading_rad": float("nan")},
                          "car.ins_heading_rad must be in (0, 1]")):
        with pytest.raises(ValueError) as exc:
            CarUnderTest(**bad)
        assert message in str(exc.value)
