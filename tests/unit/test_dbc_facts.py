"""What the code takes from the CAN matrix stays the matrix's: the nodes'
default cycle times, the report titles, the fault rules of the studies and the
help's example; and what the law keeps for itself (its sample period, the
paper's "minimum running period": the law is pure and reads no DBC) cannot
drift from the DBC's state cycle."""
from __future__ import annotations

import pytest

import controller_app.law.et_acc as et_acc
import controller_app.law.et_acc_car as et_acc_car
from hil.common.faultbus import parse_fault_spec
from tests.linkids import (
    CODEC,
    HEARTBEAT_PERIOD_S,
    HEX_D,
    HEX_T,
    ID_AUTH,
    ID_CHALLENGE,
    ID_D,
    ID_SYNC,
    ID_T,
    STATE_PERIOD_S,
    STATUS_PERIOD_S,
)


def test_the_laws_sample_period_is_the_dbcs_state_cycle() -> None:
    for name in CODEC.messages_of_class("state"):
        assert CODEC.cycle_time_s(name) == et_acc.SAMPLE_S, name
    assert et_acc_car.SAMPLE_S == et_acc.SAMPLE_S
    from hil.simulation.simulator import CONTROL_PERIOD_S
    from hil.sweep.spec import SAMPLE_PERIOD_S

    assert CONTROL_PERIOD_S == SAMPLE_PERIOD_S == et_acc.SAMPLE_S


def test_the_transmissions_sample_period_is_the_dbcs_state_cycle() -> None:
    """hil.common.transmissions keeps its own copy (a bus-load report must come
    out without a loadable DBC); this is what keeps it the DBC's and the law's."""
    from hil.busload.offline import SAMPLE_PERIOD_S as BUSLOAD_PERIOD_S
    from hil.common.transmissions import SAMPLE_PERIOD_S

    assert SAMPLE_PERIOD_S == BUSLOAD_PERIOD_S == STATE_PERIOD_S == et_acc.SAMPLE_S


def test_the_nodes_default_cycle_times_are_the_dbcs() -> None:
    from controller_app.loop import ControllerConfig
    from hil.link.safety import Plausibility
    from hil.link.vehicle_end import VehicleEndConfig
    from hil.runner.finalize import result_from_samples
    from hil.vehicle.closed_loop import LinkModel
    from hil.vehicle.interface import FakeCarSide

    assert ControllerConfig() == ControllerConfig.from_codec(CODEC)
    assert (ControllerConfig().sample_period_s, ControllerConfig().heartbeat_period_s) == \
        (STATE_PERIOD_S, HEARTBEAT_PERIOD_S)
    assert VehicleEndConfig() == VehicleEndConfig.from_codec(CODEC)
    link = VehicleEndConfig()
    assert (link.state_period_s, link.status_period_s, link.heartbeat_period_s) == \
        (STATE_PERIOD_S, STATUS_PERIOD_S, HEARTBEAT_PERIOD_S)
    assert Plausibility().sample_period_s == STATE_PERIOD_S
    assert LinkModel(quantise=None).sample_period_s == STATE_PERIOD_S
    assert FakeCarSide((0.0,) * 6).period_s == STATE_PERIOD_S
    import inspect

    default = inspect.signature(result_from_samples).parameters["control_period_s"].default
    assert default == STATE_PERIOD_S


def test_the_report_titles_name_the_dbcs_ids(monkeypatch) -> None:
    from hil.busload import report

    assert report.CLASS_TITLES["traction"] == f"traction T ({HEX_T})"
    assert report.CLASS_TITLES["steering"] == f"steering δ ({HEX_D})"
    assert report.CLASS_TITLES["authenticator"] == f"state authenticator (SecOC, 0x{ID_AUTH:03X})"
    assert report.CLASS_TITLES["sync"] == f"SecOC handshake (0x{ID_CHALLENGE:03X}, 0x{ID_SYNC:03X})"
    assert report.CLASS_TITLES["state"] == "plant state"  # many frames: no IDs in the title
    assert set(report.CLASS_TITLES) == set(CODEC.message_classes)

    # without a loadable DBC the report still has titles, without IDs
    import hil.common.codec

    def broken(*_args, **_kwargs):
        raise OSError("no such file: hil_vehicle.dbc")

    monkeypatch.setattr(hil.common.codec, "Codec", broken)
    titles = report.class_titles()
    assert titles["traction"] == "traction T" and set(titles) == set(report.CLASS_TITLES)


def test_the_help_example_names_t_and_delta_of_the_dbc() -> None:
    from hil.runner.cli import FAULT_SPEC_EXAMPLE

    rule = parse_fault_spec(FAULT_SPEC_EXAMPLE).rules[0]
    assert rule.ids is not None
    in_range = {name for name in CODEC.message_names if CODEC.frame_id(name) in rule.ids}
    assert in_range == {"TractionCommand", "SteeringCommand"}
    assert (rule.ids.low, rule.ids.high) == (ID_T, ID_D)


@pytest.mark.parametrize("kind, value, expected", [
    ("drop", 0.05, f"tx:drop=0.05@{HEX_T},tx:drop=0.05@{HEX_D}"),
    ("delay", 2, f"tx:delay=2ms@{HEX_T},tx:delay=2ms@{HEX_D}"),
    ("drop", 0.0, None),
])
def test_the_chain_study_faults_the_dbcs_command_frames(kind, value, expected) -> None:
    from hil.studies.chain_degradation import fault_spec

    assert fault_spec(kind, value) == expected
    if expected is not None:
        ids = {rule.ids.low for rule in parse_fault_spec(expected).rules}
        assert ids == {ID_T, ID_D}
