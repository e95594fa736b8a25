"""Fault injection in the chain (issue 20, item 8): ``hil run --car`` takes
``--fault`` (the controller's link bus), ``--plant-fault`` (the gateway's link
bus) and ``--car-fault`` (the gateway's car bus, opendbc bus 0)."""
from __future__ import annotations

import json

import pytest

from hil.cli import main
from tests.linkids import HEX_D, HEX_T

pytest.importorskip("opendbc", reason="opendbc (the 'car' extra) is not installed")


def _run(tmp_path, *faults: str, duration: str = "8") -> tuple[int, dict]:
    out = tmp_path / "chain"
    code = main(["run", "--car", "TESLA_MODEL_3", "--scenario", "round-smooth", "--duration",
                 duration, "--out", str(out), "--no-plots", "--no-busload", *faults])
    files = {name: json.loads((out / f"{name}.json").read_text())
             for name in ("faults", "gateway_summary", "controller_summary", "metrics")
             if (out / f"{name}.json").exists()}
    return code, files


def test_link_faults_on_both_ends_are_injected_and_counted_exactly(tmp_path) -> None:
    # dropped while the link is active (2-6 s): a later frame of the same ID shows each gap
    code, files = _run(tmp_path, "--fault", f"tx:drop=0.1@{HEX_T}-{HEX_D}@2s+4s",
                       "--plant-fault", "rx:delay=2ms", "--fault-seed", "3")
    assert code == 0
    faults, gateway = files["faults"], files["gateway_summary"]
    dropped = faults["controller"]["tx"]["dropped"]
    assert dropped > 0 and faults["seed"] == 3
    # every command frame the injector dropped is one the gateway's E2E check counted lost
    lost = sum(gateway["validity"][name]["lost_frames"]
               for name in ("TractionCommand", "SteeringCommand"))
    assert lost == dropped
    assert faults["gateway"]["rules"][0]["fired"] == faults["gateway"]["rx"]["frames_in"]
    assert files["controller_summary"]["fault"] is None


def test_a_lost_car_bus_disengages_the_car_and_faults_the_controller(tmp_path) -> None:
    code, files = _run(tmp_path, "--car-fault", "tx:drop=1@3s+5s")
    assert code == 1
    assert files["faults"]["car"]["tx"]["dropped"] > 0
    assert files["gateway_summary"]["supervision"]["fault"] == "car_disengaged"
    assert files["controller_summary"]["fault"] == "plant_safe_state:car_disengaged"


def test_car_fault_needs_a_car(tmp_path, capsys) -> None:
    assert main(["run", "--duration", "1", "--out", str(tmp_path / "r"), "--car-fault",
                 "tx:drop=0.1"]) == 2
    err = capsys.readouterr().err
    assert "--car-fault" in err and "--car" in err and err.count("\n") == 1


def test_the_processes_chain_passes_the_faults_to_the_gateway() -> None:
    """The gateway process takes --fault (its link bus) and --car-fault."""
    import argparse

    from hil.cli.cmd_gateway import add_parser

    parser = add_parser(argparse.ArgumentParser().add_subparsers())
    args = parser.parse_args(["--car", "TESLA_MODEL_3", "--link-interface", "virtual",
                              "--car-interface", "virtual", "--fault", "rx:delay=2ms",
                              "--car-fault", "tx:drop=0.01", "--fault-seed", "4"])
    assert str(args.fault) == "rx:delay=2ms" and str(args.car_fault) == "tx:drop=0.01"
    assert args.fault_seed == 4
