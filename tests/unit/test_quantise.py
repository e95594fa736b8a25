"""Quantisation to the DBC's scaling equals a real encode/decode (hil.common.quantise)."""
from __future__ import annotations

import logging
import math
from typing import NamedTuple

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.common.codec import (
    Codec,
    HeadingUnwrapper,
    PlantMotion,
    PlantPose,
    SteeringCommand,
    TractionCommand,
    wrap_angle,
)
from hil.common.quantise import (
    Quantisation,
    quantise_commands,
    quantise_heading,
    quantise_measurement,
    quantise_steering,
    quantise_traction,
    resolution,
)

CODEC = Codec()


class Measurement(NamedTuple):
    """Same fields as controller_app.law.types.Measurement (quantise is duck-typed on them;
    a local copy keeps this test independent of the control-law package)."""

    x_m: float
    y_m: float
    psi_rad: float
    u_mps: float
    v_mps: float
    r_radps: float


def _limits(name: str, field: str):
    lo, hi = CODEC.limits(name, field)
    return st.floats(lo, hi, allow_nan=False)


@given(_limits("TractionCommand", "traction_n"))
def test_traction_equals_codec_round_trip(traction_n: float) -> None:
    wire = CODEC.decode(CODEC.encode(TractionCommand(traction_n, 0))).traction_n
    assert quantise_traction(traction_n) == wire
    assert abs(wire - traction_n) <= resolution()["traction_n"] / 2 + 1e-9


@given(_limits("SteeringCommand", "steering_rad"))
def test_steering_equals_codec_round_trip(steering_rad: float) -> None:
    wire = CODEC.decode(CODEC.encode(SteeringCommand(steering_rad, 0))).steering_rad
    assert quantise_steering(steering_rad) == wire
    assert quantise_commands(1.0, steering_rad)[1] == wire


@given(_limits("PlantPose", "x_m"), _limits("PlantPose", "y_m"), st.floats(-50.0, 50.0),
       _limits("PlantMotion", "u_mps"), _limits("PlantMotion", "v_mps"),
       _limits("PlantMotion", "r_radps"))
def test_measurement_equals_codec_round_trip(x, y, psi, u, v, r) -> None:
    m = Measurement(x, y, psi, u, v, r)
    q = quantise_measurement(m)
    pose = CODEC.decode(CODEC.encode(PlantPose(x, y, 0)))
    motion = CODEC.decode(CODEC.encode(PlantMotion(psi, u, v, r, 0)))
    assert (q.x_m, q.y_m) == (pose.x_m, pose.y_m)
    assert (q.u_mps, q.v_mps, q.r_radps) == (motion.u_mps, motion.v_mps, motion.r_radps)
    # the continuous ψ differs from the wire's wrapped ψ by whole turns only
    turns = (q.psi_rad - motion.psi_rad) / (2 * math.pi)
    assert turns == pytest.approx(round(turns), abs=1e-9)
    assert abs(q.psi_rad - psi) <= resolution()["psi_rad"] / 2 + 1e-9


def test_heading_keeps_turns_like_the_receiver() -> None:
    unwrapper = HeadingUnwrapper()
    for k in range(300):
        psi = -0.07 * k  # several turns clockwise
        wire = CODEC.decode(CODEC.encode(PlantMotion(psi, 1.0, 0.0, 0.0, k % 16))).psi_rad
        assert unwrapper.update(wire) == pytest.approx(quantise_heading(psi), abs=1e-9)


def test_resolution_comes_from_the_dbc() -> None:
    res = resolution()
    assert res["traction_n"] == CODEC.signal_spec("TractionCommand", "Traction").scale
    assert res["x_m"] == CODEC.signal_spec("PlantPose", "PosX").scale
    assert all(step > 0 for step in res.values())


def test_out_of_range_is_clamped_with_one_warning(caplog) -> None:
    lo, hi = CODEC.limits("PlantMotion", "r_radps")
    fresh = Quantisation()
    with caplog.at_level(logging.WARNING, logger="hil.common.quantise"):
        m = fresh.measurement(Measurement(0.0, 0.0, 0.0, 1.0, 0.0, hi + 1.0))
        m2 = fresh.measurement(Measurement(0.0, 0.0, 0.0, 1.0, 0.0, lo - 1.0))
    assert m.r_radps == hi and m2.r_radps == lo
    assert sum("r_radps" in rec.getMessage() for rec in caplog.records) == 1
    t_lo, t_hi = CODEC.limits("TractionCommand", "traction_n")
    assert quantise_traction(1e9) == t_hi and quantise_traction(-1e9) == t_lo


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_nan_raises(bad: float) -> None:
    with pytest.raises(ValueError):
        quantise_traction(bad)
    with pytest.raises(ValueError):
        quantise_heading(bad)
    with pytest.raises(ValueError):
        quantise_measurement(Measurement(0.0, bad, 0.0, 0.0, 0.0, 0.0))


def test_quantisation_is_idempotent() -> None:
    m = Measurement(15.1234567, -3.98765, 7.123456, 1.2567, -0.0345, 0.12345)
    q = quantise_measurement(m)
    assert quantise_measurement(q) == pytest.approx(q, abs=1e-12)
    assert q != m
    assert wrap_angle(q.psi_rad - m.psi_rad) == pytest.approx(q.psi_rad - m.psi_rad)
    assert type(q) is Measurement


def test_quantise_does_not_import_the_control_law() -> None:
    import subprocess
    import sys
    code = ("import sys, hil.common.quantise as q; "
            "assert not any(n.startswith('controller_app') for n in sys.modules), 'law imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_study_variants_finer_grid_and_no_clamp() -> None:
    finer = Quantisation(step_factor=0.01)
    assert finer.resolution()["x_m"] == pytest.approx(resolution()["x_m"] / 100)
    assert finer.traction(812.5123) == pytest.approx(812.5125, abs=1e-9)  # 0.0005 N grid
    unclamped = Quantisation(clamp=False)
    _, t_hi = CODEC.limits("TractionCommand", "traction_n")
    assert unclamped.traction(3 * t_hi + 0.02) == pytest.approx(3 * t_hi)  # rounded only
    assert Quantisation().traction(3 * t_hi) == t_hi
    with pytest.raises(ValueError):
        Quantisation(step_factor=0.0)
