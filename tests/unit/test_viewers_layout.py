"""The shipped Foxglove layout is what hil.viewers.layout builds, for the channels
of the export and of the live view."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.viewers.layout import LAYOUT_NAME, layout_json, topics_of, write_layout

pytest.importorskip("foxglove")

SHIPPED = Path(__file__).resolve().parents[2] / "deploy" / "foxglove" / LAYOUT_NAME


def test_shipped_layout_is_the_generated_one() -> None:
    assert SHIPPED.read_text(encoding="utf-8") == layout_json()  # regenerate: hil foxglove --write-layout deploy/foxglove/hil-bench1.json


def test_layout_names_the_panels_channels() -> None:
    names = topics_of(json.loads(SHIPPED.read_text()))
    assert names == {f"/hil/bench1/{t}" for t in (
        "state", "controller/reference", "controller/internals", "command/traction",
        "command/steering", "controller/trigger", "busload", "heartbeat", "status", "events",
        "run/summary")}
    text = SHIPPED.read_text()
    assert '"/hil/bench1/controller/trigger{command==\\"traction\\"}.value"' in text
    assert '"/hil/bench1/busload{window_s==1}.load"' in text


def test_a_layout_for_another_bench(tmp_path) -> None:
    path = write_layout(tmp_path / "b2.json", prefix="lab/hil", vehicle="bench2")
    names = topics_of(json.loads(path.read_text()))
    assert names and all(n.startswith("/lab/hil/bench2/") for n in names)
    with pytest.raises(ValueError, match="vehicle id"):
        write_layout(tmp_path / "x.json", vehicle="bench*")
