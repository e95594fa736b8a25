"""One sweep run (hil/sweep/runner.py) and its bus-load figures (hil/sweep/busbits.py)."""
from __future__ import annotations

import dataclasses

import can
import pytest

from controller_app.law import make_controller
from controller_app.law.reference import get_scenario
from hil.common.codec import Codec, SteeringCommand, TractionCommand
from hil.common.framelen import reference_length
from hil.simulation.link import LinkParams
from hil.simulation.simulator import simulate
from hil.sweep.busbits import command_bits, model_frame
from hil.sweep.runner import RESULT_COLUMNS, code_version, run_one
from hil.sweep.spec import expand, parse_spec
from tests.linkids import ID_D, ID_T

BASE = {"scenarios": ["round"], "controllers": ["et-acc"], "duration_s": 6.0}


def test_exact_bits_are_the_bit_image_of_the_frames_the_controller_would_send():
    codec = Codec()
    traction = [812.5, -30.0, 55700.0, 0.0, 1.25] * 4  # 55.7 kN is clamped to the DBC's 20 kN
    steering = [0.0671, -0.5, 3.2]
    out = command_bits({"traction": traction, "steering": steering})
    # the payloads: the value on the DBC's grid, the counter, the CRC, a freshness and MAC
    frames_t = [model_frame("TractionCommand", TractionCommand, v, i)
                for i, v in enumerate(traction)]
    frames_d = [model_frame("SteeringCommand", SteeringCommand, v, i)
                for i, v in enumerate(steering)]
    for data, value in zip(frames_t, traction):
        decoded = codec.decode(can.Message(arbitration_id=ID_T, is_extended_id=False, data=data))
        assert decoded.traction_n \
            == codec.signal_spec("TractionCommand", "traction_n").quantise(value)
        assert codec.secoc_fields(ID_T, data)[1] != 0  # a MAC is there
    expected_t = sum(reference_length(ID_T, data, is_extended=False) for data in frames_t)
    expected_d = sum(reference_length(ID_D, data, is_extended=False) for data in frames_d)
    assert out == {"traction_frames": 20, "traction_bits": expected_t, "steering_frames": 3,
                   "steering_bits": expected_d, "command_frames": 23,
                   "command_bits": expected_t + expected_d}
    # 8-byte frames: 47 + 64 bits without stuffing, 47 + 64 + 24 at worst (ISO 11898-1:
    # at most one stuff bit per 4 after the first 5 of the 98 stuffed bits)
    assert 111 * 23 <= out["command_bits"] <= 135 * 23
    assert command_bits({"traction": traction, "steering": steering},
                        "worst")["command_bits"] == 135 * 23
    assert command_bits({"traction": traction}, "nostuff")["command_bits"] == 111 * 20


def tasks(**extra):
    return [r.task for r in expand(parse_spec({**BASE, **extra}), code_version())]


def test_a_run_is_the_simulation_with_its_inputs():
    task = tasks(fixed={"law.b_r": 0.2, "plant.mass_kg": 1600.0}, perturbations=3)[2]
    row = run_one(task)
    assert row["status"] == "ok" and row["error"] == "" and set(RESULT_COLUMNS) <= set(row)
    scenario = get_scenario("round")
    psi = list(scenario.initial_state)
    psi[2] += 1e-9  # k = +1
    from plant_emulator.model import VehicleParams
    direct = simulate(make_controller("et-acc", b_r=0.2),
                      dataclasses.replace(scenario, initial_state=tuple(psi)), duration_s=6.0,
                      params=VehicleParams(mass_kg=1600.0))
    for key, value in direct.metrics().items():
        if key != "ct_s":
            assert row[key] == value, key
    assert row["traction_frames"] == row["tst_t"] and row["steering_frames"] == row["tst_delta"]
    sent = command_bits({"traction": direct.traction_n[direct.traction_sent].tolist(),
                         "steering": direct.steering_rad[direct.steering_sent].tolist()})
    assert row["command_bits"] == sent["command_bits"]
    assert row["traction_frames_dropped"] == row["steering_frames_dropped"] == 0


def test_a_lossy_link_run_counts_the_frames_sent_and_lost():
    row = run_one(tasks(fixed={"link.drop_rate": 0.2, "link.seed": 3})[0])
    direct = simulate(make_controller("et-acc"), get_scenario("round"), duration_s=6.0,
                      link=LinkParams(drop_rate=0.2, seed=3))
    lost = [f for f in direct.link_frames if f.dropped]
    assert row["traction_frames_dropped"] == sum(1 for f in lost if f.command == 0)
    assert row["steering_frames_dropped"] == sum(1 for f in lost if f.command == 1)
    assert row["traction_frames_dropped"] + row["steering_frames_dropped"] > 0
    assert row["command_frames"] == len(direct.link_frames)  # lost frames were on the wire


def test_a_failing_run_is_a_row_not_an_exception():
    # no tyre speed floor: model (5) is singular at u = 0, where both scenarios start
    row = run_one(tasks(fixed={"plant.tyre_speed_floor_mps": 0.0})[0])
    assert row["status"] == "failed"
    assert row["error"] == "diverged: plant state overflowed after t=0.00 s"
    assert row["diverged_at_s"] == 0.0 and row["mte_le_m"] is None and row["wall_s"] >= 0


def test_a_worker_on_other_code_is_refused():
    task = dataclasses.replace(tasks()[0], code_version="src-000000000000")
    row = run_one(task)
    assert row["status"] == "failed" and "CodeVersionMismatch" in row["error"]


def test_code_version_is_stable():
    assert code_version() == code_version() and code_version().startswith("src-")


@pytest.mark.parametrize("mode", ["exact", "worst"])
def test_bits_modes_in_a_run(mode):
    row = run_one(tasks(bus_bits=mode)[0])
    assert row["status"] == "ok"
    if mode == "worst":
        assert row["command_bits"] == 135 * row["command_frames"]  # 8-byte frames


def test_a_corrupt_journal_is_never_a_traceback_and_never_a_finished_run(tmp_path, caplog):
    """issue 20: resuming a corrupt journal died with UnicodeDecodeError,
    ArrowTypeError or RecursionError, and NaN or metric-less lines were reused
    as finished runs. Each such line is refused, counted, and its run redone."""
    import json as _json

    from hil.sweep.execute import Journal

    task = tasks()[0]
    good = run_one(task)
    assert good["status"] == "ok"
    path = tmp_path / "runs.jsonl"  # as an earlier version wrote it
    lines = [
        b"\xff\xfe not utf-8\n",
        b"[" * 100_000 + b"\n",  # nested too deep
        b'{"run_key": "torn", "sta\n',
        _json.dumps({**good, "run_key": "nan"}).replace('"mte_le_m": ' + repr(good["mte_le_m"]),
                                                         '"mte_le_m": NaN').encode() + b"\n",
        _json.dumps({"run_key": "metricless", "status": "ok", "code_version": "x"}).encode()
        + b"\n",
        _json.dumps({**good, "run_key": "nested", "tst_t": [1, 2]}).encode() + b"\n",
        _json.dumps({**good, "run_key": "text", "mte_psi_rad": "small"}).encode() + b"\n",
        _json.dumps([1, 2, 3]).encode() + b"\n",
        _json.dumps(good).encode() + b"\n",
    ]
    path.write_bytes(b"".join(lines))
    journal = Journal(tmp_path)
    rows = journal.load()
    assert list(rows) == [good["run_key"]]  # only the real one is reused
    first_column = RESULT_COLUMNS[0]
    assert journal.refused == {"not UTF-8": 1, "not a JSON row": 2, "mte_le_m is not finite": 1,
                               f"no {first_column}": 1, "tst_t is not a number": 1,
                               "mte_psi_rad is not a number": 1, "not a JSON object": 1}
