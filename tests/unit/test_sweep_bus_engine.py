"""The bus engine of ``hil sweep`` without running a bus: the link as a fault
spec, the perturbed scenario, the supervision columns, engines and one-way
axes in the sweep file, and the figures of a bus sweep."""
from __future__ import annotations

import pytest

from controller_app.law import reference
from hil.common.faultbus import parse_fault_spec
from hil.simulation.link import LinkParams
from hil.sweep.bus import (
    dropped_by_command,
    fault_rules,
    fault_spec,
    perturbed_scenario,
    supervision_columns,
)
from hil.sweep.plots import write_plots
from hil.sweep.runner import code_version
from hil.sweep.spec import SpecError, expand, parse_spec, point_key, with_overrides
from tests.linkids import HEX_D, HEX_T
from tests.unit.test_sweep_plots import synthetic_points

T, D = HEX_T, HEX_D  # the command IDs the link rules name (from the DBC)
BASE = {"scenarios": ["round"], "controllers": ["et-acc"], "duration_s": 6.0}


def test_the_link_is_one_rule_per_command_and_effect_on_the_command_ids():
    assert fault_spec(LinkParams()) == ""
    assert fault_spec(LinkParams(drop_rate=0.05)) == f"tx:drop=0.05@{T},tx:drop=0.05@{D}"
    text = fault_spec(LinkParams(delay_s=0.002, jitter_s=0.001, drop_rate=0.2, seed=9))
    assert text == (f"tx:drop=0.2@{T},tx:drop=0.2@{D},tx:delay=2ms@{T},"
                    f"tx:delay=2ms@{D},tx:jitter=1ms@{T},tx:jitter=1ms@{D}")
    spec = parse_fault_spec(text)
    assert str(spec) == text  # canonical: what the run's faults.json names
    # one random stream per command: T's losses do not depend on δ's traffic
    assert [r.stream_name for r in spec.rules[:2]] == [f"tx:drop@{T}", f"tx:drop@{D}"]


def test_a_link_the_fault_injection_refuses_is_a_spec_error_before_any_run():
    with pytest.raises(ValueError, match="10 s"):
        fault_spec(LinkParams(delay_s=11.0))
    spec = parse_spec({**BASE, "engines": ["bus"], "oneway": {"link.delay_s": [0.0, 11.0]}})
    with pytest.raises(SpecError) as info:
        expand(spec, "v")
    assert "point 'delay_s=11' (round, et-acc, bus)" in str(info.value)
    assert "\n" not in str(info.value)
    expand(parse_spec({**BASE, "oneway": {"link.delay_s": [0.0, 11.0]}}), "v")  # offline: fine


def test_the_perturbed_scenario_is_registered_for_the_run_only():
    base = reference.get_scenario("round")
    with perturbed_scenario("round", 0.0) as name:
        assert name == "round"
    before = set(reference.SCENARIOS)
    with perturbed_scenario("round", 2e-9) as name, perturbed_scenario("round", 2e-9) as other:
        assert name != other  # one entry per run, even for the same offset
        scenario = reference.get_scenario(name)
        assert scenario.initial_state[2] == base.initial_state[2] + 2e-9
        assert scenario.initial_state[:2] == base.initial_state[:2]
        assert scenario.initial_state[3:] == base.initial_state[3:]
        assert scenario.reference is base.reference and scenario.name == "round"
    assert set(reference.SCENARIOS) == before


def test_supervision_columns_from_the_summaries():
    plant = {
        "rejected_total": 2, "applied_commands": {"traction": 30, "steering": 50},
        "validity": {"TractionCommand": {"lost_frames": 4,
                                         "counts": {"ok": 28, "wrongsequence": 1}},
                     "SteeringCommand": {"lost_frames": 7, "counts": {"ok": 50, "repeated": 1}}},
        "supervision": {"transitions": [[0.0, "arming", "none"], [0.03, "active", "none"],
                                        [3.25, "safe", "command_invalid"],
                                        [3.5, "arming", "none"], [3.6, "active", "none"],
                                        [6.0, "safe", "controller_stopping"]]}}
    assert supervision_columns(plant, {"fault": None}) == {
        "traction_lost_e2e": 4, "steering_lost_e2e": 7, "e2e_wrong_sequence": 1,
        "e2e_repeated": 1, "plant_rejected": 2, "commands_applied": 80,
        "safe_state_entries": 1, "safe_state_causes": "command_invalid@3.250s",
        "controller_fault": ""}
    assert supervision_columns(plant, {"fault": "state_timeout"})["controller_fault"] == \
        "state_timeout"


def test_dropped_frames_per_command_are_what_each_drop_rule_fired():
    rules = fault_rules(LinkParams(drop_rate=0.1, delay_s=0.001))
    faults = {"controller": {"rules": [
        {"rule": f"tx:drop=0.1@{T}", "matched": 100, "fired": 12},
        {"rule": f"tx:drop=0.1@{D}", "matched": 200, "fired": 17},
        {"rule": f"tx:delay=1ms@{T}", "matched": 88, "fired": 88},
        {"rule": f"tx:delay=1ms@{D}", "matched": 183, "fired": 183}]}}
    assert dropped_by_command(faults, rules) == {"traction_frames_dropped": 12,
                                                 "steering_frames_dropped": 17}
    assert dropped_by_command({}, []) == {"traction_frames_dropped": 0,
                                          "steering_frames_dropped": 0}


def test_engines_and_one_way_axes_expand_into_points_and_runs():
    s = parse_spec({**BASE, "engines": ["bus", "offline"], "perturbations": 2,
                    "grid": {"law.trigger_mode": ["event", "periodic"]},
                    "oneway": {"link.drop_rate": [0.0, 0.1, 0.2], "link.delay_s": [0.0, 0.005]}})
    runs = expand(s, {"bus": "vb", "offline": "vo"})
    points = list({r.point.index: r.point for r in runs}.values())
    assert len(points) == 2 * 2 * (3 + 2) and len(runs) == 2 * len(points)
    bus = [p for p in points if p.engine == "bus"]
    assert [p.label for p in bus[:5]] == [
        "drop_rate=0, trigger_mode=event", "drop_rate=0.1, trigger_mode=event",
        "drop_rate=0.2, trigger_mode=event", "delay_s=0, trigger_mode=event",
        "delay_s=0.005, trigger_mode=event"]
    assert [p.oneway for p in bus[:5]] == ["link.drop_rate"] * 3 + ["link.delay_s"] * 2
    # along one axis, the other one-way axes stay at their first value
    assert bus[2].values["link.delay_s"] == 0.0 and bus[4].values["link.drop_rate"] == 0.0
    # the common point of the two axes is one run per perturbation, two points
    first, second = ([r for r in runs if r.point is p] for p in (bus[0], bus[3]))
    assert [r.task.key for r in first] == [r.task.key for r in second]
    assert point_key(first[0]) != point_key(second[0])
    # every bus run goes through the DBC (quantised), with the bus code version
    assert all(r.task.quantise and r.inputs["quantise"] for r in runs if r.task.engine == "bus")
    assert {r.task.code_version for r in runs if r.task.engine == "bus"} == {"vb"}
    assert not any(r.task.quantise for r in runs if r.task.engine == "offline")
    assert {r.task.key for r in runs if r.task.engine == "bus"}.isdisjoint(
        r.task.key for r in runs if r.task.engine == "offline")


def test_the_bus_code_version_covers_the_run_engine():
    assert code_version("bus") != code_version("offline")
    assert code_version("bus") == code_version("bus")


@pytest.mark.parametrize("extra,message", [
    ({"engines": ["hil"]}, "engines: unknown engine 'hil'; choose from offline, bus"),
    ({"engines": []}, "engines: name at least one of offline, bus"),
    ({"engines": ["bus", "bus"]}, "each engine once"),
    ({"engines": "bus"}, "engines must be list"),
    ({"engines": ["bus"], "fixed": {"plant.mass_kg": 1600.0}},
     "[fixed] plant.mass_kg: the bus engine does not take plant.* parameters"),
    ({"engines": ["bus", "offline"], "grid": {"plant.mass_kg": {"scale": [0.9, 1.1]}}},
     "the bus engine does not take plant.*"),
    ({"oneway": {"link.drop_rate": []}}, "empty grid axis"),
    ({"oneway": {"link.drop_rate": [0.0]}, "grid": {"link.drop_rate": [0.1]}}, "set in both"),
    ({"oneway": {"link.drop_rate": [0.0, 0.1]}, "plots": {"x": "link.delay_s"}},
     "not a swept parameter"),
])
def test_bad_engine_and_one_way_specs_are_one_line_errors(extra, message):
    with pytest.raises(SpecError) as info:
        expand(parse_spec({**BASE, **extra}), "v")
    assert message in str(info.value) and "\n" not in str(info.value)


def test_command_line_overrides_and_the_bus_engine():
    s = parse_spec({**BASE, "engines": ["bus"], "oneway": {"link.drop_rate": [0.0, 0.1]}})
    with pytest.raises(SpecError, match=r"the bus engine does not take plant\.\*"):
        with_overrides(s, fixed=["plant.mass_kg=1600"])
    t = with_overrides(s, grid=["link.drop_rate=0,0.05"])  # the one-way axis becomes a grid axis
    assert t.oneway == {} and t.grid == {"link.drop_rate": (0, 0.05)}


def synthetic_bus_points(spec):
    """The plot tests' synthetic points, with the engine, the one-way axis and
    the frame and supervision counts of a bus sweep."""
    points = synthetic_points(spec)
    firsts = [run for run in expand(spec, "v") if run.perturbation == 0]
    keys = ["traction_frames_dropped", "steering_frames_dropped", "traction_lost_e2e",
            "steering_lost_e2e", "e2e_wrong_sequence", "e2e_repeated", "plant_rejected",
            "safe_state_entries"]
    for i, (p, run) in enumerate(zip(points, firsts, strict=True)):
        p.update(engine=run.point.engine, oneway=run.point.oneway)
        for j, key in enumerate(keys if run.point.engine == "bus" else keys[:2]):
            value = (j + 1) * (1.0 + run.point.values.get("link.drop_rate", 0.0)) + 0.01 * i
            p.update({f"{key}_median": value, f"{key}_min": 0.9 * value,
                      f"{key}_max": 1.1 * value})
    return points


def test_figures_of_a_bus_sweep_with_one_way_axes(tmp_path):
    spec = parse_spec({"scenarios": ["round"], "controllers": ["et-acc"],
                       "engines": ["bus", "offline"],
                       "grid": {"law.trigger_mode": ["event", "periodic"]},
                       "oneway": {"link.drop_rate": [0.0, 0.1, 0.2],
                                  "link.delay_s": [0.0, 0.002, 0.01]}})
    written = write_plots(spec, synthetic_bus_points(spec), tmp_path)
    assert sorted(p.name for p in written) == sorted(
        [f"{kind}_{axis}_round.png" for kind in ("lines", "supervision")
         for axis in ("drop_rate", "delay_s")] + ["pareto_round.png"])
    assert all(p.stat().st_size > 10_000 for p in written)
    offline = parse_spec({"scenarios": ["round"], "controllers": ["et-acc"],
                          "oneway": {"link.drop_rate": [0.0, 0.1]}})
    (tmp_path / "offline").mkdir()
    names = sorted(p.name for p in write_plots(offline, synthetic_bus_points(offline),
                                               tmp_path / "offline"))
    assert names == ["lines_drop_rate_round.png", "pareto_round.png"]  # no bus: no supervision


def test_the_report_tool_filters_points(tmp_path, capsys):
    from hil.cli import main
    from hil.sweep.table import write_table

    points = [{"label": f"drop_rate={d}", "engine": e, "n_runs": 1, "n_failed": 0,
               "tst_t_median": t, "tst_t_min": t, "tst_t_max": t}
              for e, d, t in (("bus", 0.0, 268), ("bus", 0.2, 301), ("offline", 0.0, 268))]
    write_table(points, tmp_path / "points")
    assert main(["study", "sweep-table", str(tmp_path / "points.parquet"), "--columns", "tst_t",
                 "--lead", "engine,label", "--where", "engine=bus"]) == 0
    assert capsys.readouterr().out.splitlines() == [
        "| engine | point | TST-T |", "| --- | --- | ---: |",
        "| bus | drop_rate=0.0 | 268 |", "| bus | drop_rate=0.2 | 301 |"]
    capsys.readouterr()
    assert main(["study", "sweep-table", str(tmp_path / "points.parquet"),
                 "--where", "engine"]) == 2
    assert capsys.readouterr().err.strip() == \
        "hil study sweep-table: --where must be COLUMN=VALUE, got 'engine'"
