"""The sweep file: parsing, its one-line errors, and the expansion into runs."""
from __future__ import annotations

import math

import numpy as np
import pytest

from hil.sweep.spec import (
    Scale,
    SpecError,
    expand,
    load_spec,
    parse_spec,
    perturbation_offsets,
    point_key,
    with_overrides,
)
from plant_emulator.model import VehicleParams

BASE = {"scenarios": ["round"], "controllers": ["et-acc"], "duration_s": 6.0}


def spec(**extra):
    return parse_spec({**BASE, **extra})


def test_grid_is_the_product_times_perturbations():
    s = spec(perturbations=3, grid={"law.a_r": [0.1, 0.2], "law.b_r": [0.05, 0.1, 0.2]})
    runs = expand(s, "v1")
    assert len(runs) == 2 * 3 * 3
    assert len({r.task.key for r in runs}) == 18
    assert len({point_key(r) for r in runs}) == 6
    assert [r.perturbation for r in runs[:3]] == [-1, 0, 1]
    assert [r.task.psi0_offset_rad for r in runs[:3]] == [-1e-9, 0.0, 1e-9]
    assert runs[0].point.label == "a_r=0.1, b_r=0.05"
    assert runs[0].task.overrides["law"] == {"a_r": 0.1, "b_r": 0.05}


def test_perturbation_offsets():
    assert perturbation_offsets(7) == [-3, -2, -1, 0, 1, 2, 3]
    assert perturbation_offsets(1) == [0]
    assert perturbation_offsets(2) == [0, 1]


def test_kind_tables_and_dotted_keys_are_the_same():
    a = spec(grid={"law.a_r": [0.1, 0.2]}, fixed={"plant.mass_kg": 1500})
    b = spec(grid={"law": {"a_r": [0.1, 0.2]}}, fixed={"plant": {"mass_kg": 1500.0}})
    assert [r.task.key for r in expand(a, "v")] == [r.task.key for r in expand(b, "v")]


def test_key_depends_on_inputs_and_code_version_not_on_spelling():
    default = expand(spec(), "v")[0].task.key
    assert expand(spec(fixed={"law.a_r": 0.1}), "v")[0].task.key == default  # 0.1 is the default
    assert expand(spec(fixed={"law.a_r": 0.2}), "v")[0].task.key != default
    assert expand(spec(), "other code")[0].task.key != default


def test_scale_and_linspace():
    s = spec(grid={"plant.mass_kg": {"scale": [0.8, 1.2]},
                   "law.b_r": {"linspace": [0.05, 0.15, 3]}})
    runs = expand(s, "v")
    masses = sorted({r.task.overrides["plant"]["mass_kg"] for r in runs})
    assert masses == [0.8 * 1480.0, 1.2 * 1480.0]
    assert sorted({r.task.overrides["law"]["b_r"] for r in runs}) \
        == pytest.approx([0.05, 0.1, 0.15])
    assert runs[0].inputs["resolved"]["plant"]["cornering_rear_npr"] \
        == VehicleParams().cornering_rear_npr


def test_random_sample_is_seeded_and_in_bounds():
    raw = {"samples": 20, "seed": 5, "include_nominal": True,
           "plant.mass_kg": {"scale_uniform": [0.8, 1.2]},
           "plant.cornering_front_npr": {"uniform": [100000, 150000]},
           "law.trigger_mode": {"choice": ["event", "periodic"]}}
    a, b = expand(spec(random=raw), "v"), expand(spec(random=raw), "v")
    assert [r.task.key for r in a] == [r.task.key for r in b]
    assert len(a) == 21 and a[0].point.nominal and a[0].point.label == "nominal"
    # the nominal point: every random parameter at its default (a choice at its first value)
    assert a[0].task.overrides["plant"] == {"mass_kg": 1480.0, "cornering_front_npr": 135000.0}
    assert a[0].task.overrides["law"] == {"trigger_mode": "event"}
    rng = np.random.default_rng(5)  # the documented draw order: sample by sample, spec order
    for run in a[1:]:
        mass = 1480.0 * rng.uniform(0.8, 1.2)
        cf = rng.uniform(100000, 150000)
        mode = ["event", "periodic"][int(rng.integers(2))]
        assert run.task.overrides["plant"]["mass_kg"] == mass
        assert run.task.overrides["plant"]["cornering_front_npr"] == cf
        assert run.task.overrides["law"]["trigger_mode"] == mode
    other = expand(spec(random={**raw, "seed": 6}), "v")
    assert [r.task.key for r in other[1:]] != [r.task.key for r in a[1:]]


def test_cases_cross_the_grid():
    s = spec(cases=[{"label": "L_s = 2 m", "law.distance_sat_m": 2.0}, {"label": "defaults"}],
             grid={"law.trigger_mode": ["event", "periodic"]})
    labels = [r.point.label for r in expand(s, "v")]
    assert labels == ["L_s = 2 m, trigger_mode=event", "L_s = 2 m, trigger_mode=periodic",
                      "defaults, trigger_mode=event", "defaults, trigger_mode=periodic"]


def test_cli_overrides_replace_axes():
    s = spec(grid={"law.a_r": [0.1, 0.2]}, random={"samples": 3, "plant.mass_kg":
                                                   {"uniform": [1400, 1500]}})
    t = with_overrides(s, fixed=["law.a_r=0.3", "link.delay_s=2ms"],
                       grid=["plant.mass_kg=1300,1600"],
                       perturbations=2, duration_s=7.0)
    assert t.grid == {"plant.mass_kg": (1300.0, 1600.0)}
    assert t.fixed == {"law.a_r": 0.3, "link.delay_s": 0.002}
    assert t.random_axes == () and t.random_samples == 0
    assert (t.perturbations, t.duration_s) == (2, 7.0)
    assert len(expand(t, "v")) == 4
    assert with_overrides(s, fixed=["k_r=4"]).fixed == {"law.k_r": 4.0}  # bare name: law


@pytest.mark.parametrize("extra,message", [
    ({"grid": {"law.no_such_gain": [1]}}, "unknown parameter 'law.no_such_gain' for et-acc"),
    ({"grid": {"plant.mass": [1]}}, "unknown parameter 'plant.mass'"),
    ({"grid": {"tyre.mass_kg": [1]}}, "unknown parameter kind 'tyre'"),
    ({"grid": {"law.a_r": []}}, "empty grid axis"),
    ({"grid": {"law.a_r": ["big"]}}, "law.a_r: expected a number, got 'big'"),
    ({"grid": {"law.trigger_mode": [1]}}, "expected a string"),
    ({"grid": {"law.neurons": [1.5]}}, "expected an integer"),
    ({"fixed": {"plant.mass_kg": True}}, "expected a number, got True"),
    ({"grid": {"law.a_r": 0.1}}, "a grid axis is a list"),
    ({"grid": {"law.a_r": {"range": [1, 2]}}}, "a grid axis is a list or one of"),
    ({"grid": {"law.b_r": {"linspace": [0.1, 0.2]}}}, "expected 3 numbers"),
    ({"random": {"samples": 3, "law.a_r": {"uniform": [0.5, 0.1]}}}, "low < high"),
    ({"random": {"samples": 3, "law.neurons": {"uniform": [5, 9]}}}, "use choice"),
    ({"random": {"samples": 0, "law.a_r": {"uniform": [0.1, 0.2]}}}, "samples must be >= 1"),
    ({"grid": {"law.a_r": [0.1]}, "fixed": {"law.a_r": 0.2}}, "set in both"),
    ({"scenarios": []}, "scenarios: name at least one"),
    ({"scenarios": ["spiral"]}, "unknown scenario 'spiral'"),
    ({"controllers": ["pid"]}, "unknown controller 'pid'"),
    ({"perturbations": 0}, "perturbations must be in 1..1000"),
    ({"perturbations": 10**8}, "perturbations must be in 1..1000, got 100000000"),
    ({"perturbation_rad": 3.0}, "perturbation_rad must be in [0, 0.01] rad"),
    ({"perturbation_rad": math.nan}, "perturbation_rad must be in [0, 0.01] rad"),
    ({"duration_s": 1e9}, "duration_s must be in (5, 3600] s"),
    ({"duration_s": math.inf}, "duration_s must be in (5, 3600] s"),
    ({"plant_dt_s": 0.003}, "plant_dt_s must divide the 10 ms sample period"),
    ({"plant_dt_s": 0.02}, "plant_dt_s must divide the 10 ms sample period"),
    ({"plant_dt_s": 0.0}, "plant_dt_s must divide the 10 ms sample period"),
    ({"grid": {"law.a_r": {"linspace": [0.1, 0.5, 1e9]}}}, "linspace: at most 10000 values"),
    ({"grid": {"law.a_r": {"logspace": [0.1, 0.5, 1e5]}}}, "logspace: at most 10000 values"),
    ({"random": {"samples": 10**9, "law.a_r": {"uniform": [0.1, 0.2]}}},
     "samples must be at most 100000"),
    ({"random": {"samples": 3, "plant.mass_kg": {"uniform": [-1.7e308, 1.7e308]}}},
     "is wider than a float holds"),
    ({"perturbations": 1000, "grid": {"law.a_r": {"linspace": [0.1, 0.5, 10000]}}},
     "the sweep has 10,000,000 runs, at most 1,000,000"),
    ({"fixed": {"law.trigger_mode": "bogus"}},
     "trigger_mode must be 'event' or 'periodic', got 'bogus'"),
    ({"perturbations": 2.5}, "perturbations must be int"),
    ({"bus_bits": "approx"}, "bus_bits must be one of"),
    ({"duration_s": 4.0}, "duration_s must be in (5, 3600] s"),
    ({"grdi": {}}, "unknown key(s) ['grdi']"),
    ({"plots": {"heatmap": ["law.a_r"]}}, "[plots] heatmap"),
    ({"plots": {"colour": "law.k_r"}}, "not a swept parameter"),
])
def test_bad_specs_are_one_line_errors(extra, message):
    with pytest.raises(SpecError) as info:
        expand(parse_spec({**BASE, **extra}), "v")
    text = str(info.value)
    assert message in text and "\n" not in text


def test_a_value_the_dataclass_refuses_is_found_before_any_run():
    with pytest.raises(SpecError, match=r"point 'mass_kg=-1'.*mass_kg must be finite and > 0"):
        expand(spec(grid={"plant.mass_kg": [1480.0, -1.0]}), "v")
    with pytest.raises(SpecError, match="drop_rate must be in"):
        expand(spec(fixed={"link.drop_rate": 1.5}), "v")


@pytest.mark.parametrize("text,message", [
    ("scenarios = [round]", "not valid TOML"),
    ("scenarios = ['round']\ncontrollers = ['et-acc']\n[grid]\n'law.a_r' = []", "empty grid axis"),
])
def test_load_spec_errors_name_the_file(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(SpecError) as info:
        load_spec(path)
    assert message in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(SpecError, match="cannot read"):
        load_spec(tmp_path / "missing.toml")


@pytest.mark.parametrize("items,grid,message", [
    (["law.a_r"], [], "--param must be NAME=VALUE"),
    (["law.a_r=abc"], [], "expected a number, got 'abc'"),
    ([], ["law.b_r="], "empty grid axis"),
    ([], ["plant.nope=1,2"], "unknown parameter 'plant.nope'"),
])
def test_bad_cli_overrides(items, grid, message):
    with pytest.raises(SpecError, match=message.replace("(", r"\(").replace("[", r"\[")):
        with_overrides(spec(), fixed=items, grid=grid)


def test_scale_factors_are_kept_as_factors_until_expansion():
    s = spec(fixed={"plant.yaw_inertia_kgm2": {"scale": 1.1}})
    assert s.fixed == {"plant.yaw_inertia_kgm2": Scale(1.1)}
    run = expand(s, "v")[0]
    assert math.isclose(run.task.overrides["plant"]["yaw_inertia_kgm2"], 2350.0 * 1.1)


def test_perturb_link_seed_gives_every_perturbation_its_own_losses():
    s = spec(perturbations=3, perturb_link_seed=True,
             fixed={"link.drop_rate": 0.1, "link.seed": 10}, grid={"law.a_r": [0.1, 0.2]})
    runs = expand(s, "v")
    assert [r.task.overrides["link"]["seed"] for r in runs] == [10, 11, 12] * 2
    assert [r.inputs["resolved"]["link"]["seed"] for r in runs] == [10, 11, 12] * 2
    assert len({point_key(r) for r in runs[:3]}) == 1 and point_key(runs[0]) != point_key(runs[3])
    plain = expand(spec(perturbations=3, fixed={"link.drop_rate": 0.1, "link.seed": 10}), "v")
    assert [r.task.overrides["link"]["seed"] for r in plain] == [10, 10, 10]
