"""The Foxglove layout shipped in ``deploy/foxglove/`` (built with foxglove-sdk's
``foxglove.layouts``).

    hil foxglove --write-layout deploy/foxglove/hil-bench1.json          # regenerate
    hil foxglove --write-layout bench2.json --vehicle bench2           # another bench

Panels, for the channels of one vehicle (``/<prefix>/<vehicle>/...``, the
same in an MCAP file of ``hil export`` and in the live view of ``hil
foxglove``):

* trajectory: y against x, actual (``state``) and desired
  (``controller/reference``), 1:1 scales;
* tracking errors L_e and ψ_e (``controller/internals``);
* T and δ: the value held on the bus (``command/*``, steps), the law's value
  at every sample (``controller/internals``) and the trigger events
  (``controller/trigger`` filtered by command, points);
* bus load of the 1 s windows, total and per message class (``busload``);
* controller mode and plant safe state over time (``heartbeat``, ``status``);
* the events log (``events``, foxglove.Log) and the run summary
  (``run/summary``).

``tests/unit/test_viewers_layout.py`` checks that the shipped file is what
:func:`build_layout` makes and that every channel it names is written by
the export and served by the live view.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .schemas import channel_topic

LAYOUT_NAME = "hil-bench1.json"


def build_layout(prefix: str = "hil", vehicle: str = "bench1") -> Any:
    import foxglove.layouts as fl

    def t(topic: str) -> str:
        return channel_topic(prefix, vehicle, topic)

    def trigger_points(command: str) -> Any:
        return fl.PlotSeries(value=f'{t("controller/trigger")}{{command=="{command}"}}.value',
                             label="trigger events", show_line=False, color="#d62728")

    trajectory = fl.PlotPanel(title="trajectory: actual vs desired", config=fl.PlotConfig(
        x_axis_val="custom", axis_scales_mode="lockedScales", time_range="all",
        x_axis_path=fl.PlotXAxisPath(value=f'{t("state")}.x_m'),
        x_axis_label="x [m]", y_axis_label="y [m]", show_legend=True,
        paths=[
            fl.PlotSeries(value=f'{t("controller/reference")}.y_d_m',
                          x_value_path=f'{t("controller/reference")}.x_d_m',
                          label="desired (x_d, y_d)", line_style="dashed", color="#000000"),
            fl.PlotSeries(value=f'{t("state")}.y_m', x_value_path=f'{t("state")}.x_m',
                          label="actual (state)", color="#d62728"),
        ]))
    errors = fl.PlotPanel(title="tracking errors", config=fl.PlotConfig(
        show_legend=True, is_synced=True, y_axis_label="L_e [m], ψ_e [rad]",
        paths=[fl.PlotSeries(value=f'{t("controller/internals")}.distance_error_m',
                             label="L_e [m]"),
               fl.PlotSeries(value=f'{t("controller/internals")}.heading_error_rad',
                             label="ψ_e [rad]")]))

    def command_plot(symbol: str, command: str, field: str, law: str, unit: str) -> Any:
        return fl.PlotPanel(title=f"{symbol} [{unit}]: held on the bus, law, events",
                            config=fl.PlotConfig(
                                show_legend=True, is_synced=True,
                                y_axis_label=f"{symbol} [{unit}]",
                                paths=[fl.PlotSeries(value=f'{t("command/" + command)}.{field}',
                                                     label=f"{symbol} held on the bus",
                                                     line_interpolation="step"),
                                       fl.PlotSeries(value=f'{t("controller/internals")}.{law}',
                                                     label=f"{symbol} law (every sample)",
                                                     line_size=1, color="#9e9e9e"),
                                       trigger_points(command)]))

    window = '{window_s==1}'
    busload = fl.PlotPanel(title="bus load, 1 s windows (fraction of the bitrate)",
                           config=fl.PlotConfig(
                               show_legend=True, is_synced=True, y_axis_label="load",
                               paths=[fl.PlotSeries(value=f'{t("busload")}{window}.load',
                                                    label="total", color="#000000",
                                                    line_interpolation="step"),
                                      *(fl.PlotSeries(
                                          value=f'{t("busload")}{window}.by_class.{c}.load',
                                          label=c, line_interpolation="step")
                                        for c in ("state", "traction", "steering",
                                                  "heartbeat", "status"))]))
    modes = fl.StateTransitionsPanel(title="controller mode, plant safe state",
                                     config=fl.StateTransitionsConfig(
                                         is_synced=True, show_legend=True, paths=[
                                             fl.StateTransitionsSeries(
                                                 value=f'{t("heartbeat")}.mode',
                                                 label="controller mode"),
                                             fl.StateTransitionsSeries(
                                                 value=f'{t("status")}.safe_state',
                                                 label="plant safe state"),
                                             fl.StateTransitionsSeries(
                                                 value=f'{t("status")}.fault',
                                                 label="plant fault")]))
    events = fl.LogPanel(title="events", config=fl.LogConfig(topic_to_render=t("events"),
                                                             show_name=True, show_level=True))
    summary = fl.RawMessagesPanel(title="run summary", config=fl.RawMessagesConfig(
        topic_path=t("run/summary"), expansion="all"))

    def column(*items: tuple[float, Any]) -> Any:
        return fl.SplitContainer(direction="column", items=[
            fl.SplitItem(proportion=p, content=c) for p, c in items])

    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=1.2, content=column((2, trajectory), (1, modes))),
        fl.SplitItem(proportion=1, content=column(
            (1, errors), (1, command_plot("T", "traction", "traction_n", "traction_law_n", "N")),
            (1, command_plot("δ", "steering", "steering_rad", "steering_law_rad", "rad")))),
        fl.SplitItem(proportion=1, content=column((1, busload), (1, events), (1, summary))),
    ]))


def layout_json(prefix: str = "hil", vehicle: str = "bench1") -> str:
    """The layout as indented JSON text (what deploy/foxglove/ holds)."""
    return json.dumps(json.loads(build_layout(prefix, vehicle).to_json()), indent=2,
                      ensure_ascii=False) + "\n"


def write_layout(path: str | Path, prefix: str = "hil", vehicle: str = "bench1") -> Path:
    from hil.telemetry.keys import check_chunks

    check_chunks(prefix, "prefix", allow_slash=True)
    check_chunks(vehicle, "vehicle id", allow_slash=False)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(layout_json(prefix, vehicle), encoding="utf-8")
    return path


def topics_of(layout: Any) -> set[str]:
    """Every channel a layout's JSON names (paths up to their filter or field)."""
    names: set[str] = set()

    def walk(node: Any) -> None:
        if isinstance(node, dict):
            for key, value in node.items():
                if key in ("value", "xValuePath", "topicPath", "topicToRender") \
                        and isinstance(value, str) and value.startswith("/"):
                    names.add(value.split("{")[0].split(".")[0])
                else:
                    walk(value)
        elif isinstance(node, list):
            for item in node:
                walk(item)

    walk(layout)
    return names
