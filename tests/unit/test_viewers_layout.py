"""The shipped Foxglove layouts are what hil.viewers.layout builds, for the channels
of the export and of the live view; a car layout names only signals of the car's DBC."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.common.resources import layout_names, layout_path
from hil.viewers.layout import (
    CAR_PANELS,
    LAYOUT_NAME,
    car_layout_names,
    layout_json,
    layout_name,
    topics_of,
    write_layout,
)

pytest.importorskip("foxglove")

DEPLOY = Path(__file__).resolve().parents[2] / "deploy" / "foxglove"
SHIPPED = DEPLOY / LAYOUT_NAME
BENCH_TOPICS = ("state", "controller/reference", "controller/internals", "command/traction",
                "command/steering", "controller/trigger", "busload", "heartbeat", "status",
                "events", "run/summary", "tf", "pose/estimate", "pose/reference", "scene")


def test_shipped_layouts_are_the_generated_ones() -> None:
    # regenerate: hil foxglove --write-layout deploy/foxglove/hil-bench1.json
    #             hil foxglove --write-layout deploy/foxglove/hil-bench1-CAR.json --car CAR
    assert SHIPPED.read_text(encoding="utf-8") == layout_json()
    for car in CAR_PANELS:
        assert (DEPLOY / layout_name("bench1", car)).read_text(encoding="utf-8") == \
            layout_json(car=car), car


def test_every_shipped_layout_ships_in_the_package() -> None:
    assert sorted(p.name for p in DEPLOY.glob("*.json")) == layout_names() == \
        sorted([LAYOUT_NAME, *car_layout_names()])
    for name in layout_names():
        assert layout_path(name).read_text(encoding="utf-8") == \
            (DEPLOY / name).read_text(encoding="utf-8")


def test_layout_names_the_panels_channels() -> None:
    names = topics_of(json.loads(SHIPPED.read_text()))
    assert names == {f"/hil/bench1/{t}" for t in BENCH_TOPICS}
    text = SHIPPED.read_text()
    assert '"/hil/bench1/controller/trigger{command==\\"traction\\"}.value"' in text
    assert '"/hil/bench1/busload{window_s==1}.load"' in text
    assert '"followTf": "vehicle"' in text


def test_a_car_layout_adds_the_truth_and_the_cars_signals() -> None:
    for car, panels in CAR_PANELS.items():
        names = topics_of(json.loads(layout_json(car=car)))
        car_channels = {channel for _, _, series in panels["plots"]
                        for channel, _, _, _ in series} | \
            {channel for channel, _, _ in panels["states"]}
        assert names == {f"/hil/bench1/{t}" for t in
                         (*BENCH_TOPICS, "pose/truth", "car/truth", "car/commands",
                          *car_channels)} - \
            {"/hil/bench1/busload"}, car


def test_the_car_panels_name_signals_of_the_cars_dbc() -> None:
    """Every signal a car layout plots is a signal of that message in the car's
    opendbc DBC (the export writes them under these names)."""
    pytest.importorskip("opendbc")
    from hil.vehicle.cars import get_profile
    from hil.viewers.dbcdecode import resolve_dbc

    for car, panels in CAR_PANELS.items():
        table = resolve_dbc(get_profile(car).dbc)
        signals = {m.name: {s.name for s in m.signals} for m in table.messages.values()}
        named = [(c, s) for _, _, series in panels["plots"] for c, s, _, _ in series] + \
            [(c, s) for c, s, _ in panels["states"]]
        for channel, signal in named:
            group, message = channel.split("/", 1)
            if group == "car":
                continue  # car/truth: the project's channel
            assert group in ("car_bus", "adas_bus"), channel
            assert signal in signals.get(message, set()), (car, channel, signal)


def test_a_layout_for_another_bench(tmp_path) -> None:
    path = write_layout(tmp_path / "b2.json", prefix="lab/hil", vehicle="bench2")
    names = topics_of(json.loads(path.read_text()))
    assert names and all(n.startswith("/lab/hil/bench2/") for n in names)
    with pytest.raises(ValueError, match="vehicle id"):
        write_layout(tmp_path / "x.json", vehicle="bench*")
    with pytest.raises(ValueError, match="no layout for car 'VW_GOLF'"):
        write_layout(tmp_path / "x.json", car="VW_GOLF")
    assert not (tmp_path / "x.json").exists()
