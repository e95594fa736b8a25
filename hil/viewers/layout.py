"""The Foxglove layouts shipped in ``deploy/foxglove/`` (built with foxglove-sdk's
``foxglove.layouts``).

    hil foxglove --write-layout deploy/foxglove/hil-bench1.json          # regenerate
    hil foxglove --write-layout bench2.json --vehicle bench2           # another bench
    hil foxglove --write-layout deploy/foxglove/hil-bench1-TESLA_MODEL_3.json \\
        --car TESLA_MODEL_3                                            # a chain run

Panels, for the channels of one vehicle (``/<prefix>/<vehicle>/...``, the
same in an MCAP file of ``hil export`` and in the live view of ``hil
foxglove``).

A bench run (``hil-bench1.json``):

* the 3D panel: the vehicle (``tf``, ``pose/estimate``), the reference
  point (``pose/reference``) and both paths (``scene``), following the
  vehicle;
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

A chain run with a car (``hil-bench1-<CAR>.json``, :data:`CAR_PANELS`):
the 3D panel with the ground truth too (``pose/truth``, its path), the
trajectory of truth, estimate and reference, the estimate's error against
the truth and speed/yaw rate truth beside estimate (``car/truth``), T and δ
held on the link beside what the car applies, and the car's own signals
decoded with its opendbc DBC (``car_bus/<Message>``): what the gateway
commands beside what the car's sensors report, and what the gateway asked
beside what the car port sent after its limits (``car/commands``).

``tests/unit/test_viewers_layout.py`` checks that the shipped files are what
:func:`build_layout` makes and that every channel they name is written by
the export (``tests/integration/test_mcap_export.py``,
``test_mcap_chain_export.py``) and served by the live view.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .scene import PATHS, VEHICLE_FRAME, WORLD_FRAME
from .schemas import channel_topic

LAYOUT_NAME = "hil-bench1.json"

#: per car: (panel title, y-axis label, [(channel, signal, label, step)]) plots, one
#: state panel [(channel, signal, label)] and the unit of the car's steering request;
#: channels under /<prefix>/<vehicle>/
CAR_PANELS: dict[str, dict[str, Any]] = {
    "TESLA_MODEL_3": {
        "steering_unit": "steering-wheel angle [deg]",
        "plots": [
            ("steering-wheel angle: commanded, measured", "angle [deg]", [
                ("car_bus/DAS_steeringControl", "DAS_steeringAngleRequest",
                 "DAS_steeringAngleRequest (gateway)", True),
                ("car_bus/EPAS3S_sysStatus", "EPAS3S_internalSAS", "EPAS3S_internalSAS (EPAS)",
                 False),
                ("adas_bus/SCCM_steeringAngleSensor", "SCCM_steeringAngle",
                 "SCCM_steeringAngle (column sensor)", False)]),
            ("speed: set, measured", "speed [km/h]", [
                ("car_bus/DAS_control", "DAS_setSpeed", "DAS_setSpeed (gateway)", True),
                ("car_bus/DI_speed", "DI_vehicleSpeed", "DI_vehicleSpeed (drive inverter)",
                 False),
                ("car_bus/ESP_B", "ESP_vehicleSpeed", "ESP_vehicleSpeed (ESP)", False)]),
            ("acceleration window commanded", "acceleration [m/s²]", [
                ("car_bus/DAS_control", "DAS_accelMin", "DAS_accelMin", True),
                ("car_bus/DAS_control", "DAS_accelMax", "DAS_accelMax", True)]),
        ],
        "states": [
            ("car_bus/EPAS3S_sysStatus", "EPAS3S_eacStatus", "EPAS eacStatus (2 = EAC_ACTIVE)"),
            ("car_bus/DAS_steeringControl", "DAS_steeringControlType",
             "steering control type (1 = ANGLE_CONTROL)")],
    },
    "FORD_ESCAPE_MK4": {
        "steering_unit": "curvature [1/m]",
        "plots": [
            ("path curvature commanded", "curvature [1/m]", [
                ("car_bus/LateralMotionControl", "LatCtlCurv_No_Actl",
                 "LatCtlCurv_No_Actl (gateway)", True)]),
            ("yaw rate: car sensor, truth", "yaw rate [rad/s]", [
                ("car_bus/Yaw_Data_FD1", "VehYaw_W_Actl", "VehYaw_W_Actl (RCM)", False),
                ("car/truth", "r_radps", "truth r", False)]),
            ("acceleration: commanded, measured", "acceleration [m/s²]", [
                ("car_bus/ACCDATA", "AccPrpl_A_Rq", "AccPrpl_A_Rq (gateway)", True),
                ("car_bus/ACCDATA", "AccBrkTot_A_Rq", "AccBrkTot_A_Rq (gateway)", True),
                ("car_bus/Accel_Data_FD1", "VehLong2_A_Actl", "VehLong2_A_Actl (RCM)", False)]),
            ("speed measured", "speed [km/h]", [
                ("car_bus/BrakeSysFeatures", "Veh_V_ActlBrk", "Veh_V_ActlBrk (ABS)", False),
                ("car_bus/EngVehicleSpThrottle2", "Veh_V_ActlEng", "Veh_V_ActlEng (PCM)",
                 False)]),
        ],
        "states": [
            ("car_bus/LateralMotionControl", "LatCtl_D_Rq", "lateral control request"),
            ("car_bus/ACCDATA", "AccBrkDecel_B_Rq", "ACC brake request")],
    },
}


def car_bus_topics(car: str) -> tuple[str, ...]:
    """The car-bus topics (``car_bus/<Message>``, ``adas_bus/<Message>``) the car's
    layout names, sorted (the live server advertises these at start)."""
    panels = CAR_PANELS[car]
    named = {entry[0] for _, _, series in panels["plots"] for entry in series}
    named |= {entry[0] for entry in panels["states"]}
    return tuple(sorted(t for t in named if t.startswith(("car_bus/", "adas_bus/"))))


def layout_name(vehicle: str = "bench1", car: str | None = None) -> str:
    """``hil-<vehicle>.json``, ``hil-<vehicle>-<CAR>.json`` for a chain run."""
    return f"hil-{vehicle}.json" if car is None else f"hil-{vehicle}-{car}.json"


def car_layout_names() -> list[str]:
    return [layout_name("bench1", car) for car in CAR_PANELS]


def _hex(rgba: tuple[float, float, float, float]) -> str:
    return "#" + "".join(f"{round(c * 255):02x}" for c in rgba[:3])


def build_layout(prefix: str = "hil", vehicle: str = "bench1", car: str | None = None) -> Any:
    """The layout of a bench run, or of a chain run with ``car``."""
    import foxglove.layouts as fl

    if car is not None and car not in CAR_PANELS:
        raise ValueError(f"no layout for car {car!r}: layouts exist for "
                         f"{', '.join(sorted(CAR_PANELS))}")

    def t(topic: str) -> str:
        return channel_topic(prefix, vehicle, topic)

    reference_color, estimate_color, truth_color = (_hex(PATHS[n][0]) for n in
                                                    ("reference", "estimate", "truth"))

    def trigger_points(command: str) -> Any:
        return fl.PlotSeries(value=f'{t("controller/trigger")}{{command=="{command}"}}.value',
                             label="trigger events", show_line=False, color="#d62728")

    poses = {t("pose/estimate"): fl.BaseRendererPoseTopicSettings(
        visible=True, type="arrow", color=estimate_color, arrow_scale=(2.0, 0.3, 0.3)),
        t("pose/reference"): fl.BaseRendererPoseTopicSettings(
        visible=True, type="arrow", color=reference_color, arrow_scale=(2.0, 0.3, 0.3))}
    if car is not None:
        poses[t("pose/truth")] = fl.BaseRendererPoseTopicSettings(
            visible=True, type="arrow", color=truth_color, arrow_scale=(2.0, 0.3, 0.3))
    three_d = fl.ThreeDeePanel(
        title="3D: vehicle, reference, paths" + (", truth" if car else ""),
        config=fl.ThreeDeeConfig(
            follow_tf=VEHICLE_FRAME, fixed_frame=WORLD_FRAME, follow_mode="follow-position",
            camera_state=fl.ThreeDeeCameraState(distance=60.0, perspective=False, phi=0.0),
            layers={"grid": fl.BaseRendererGridLayerSettings(
                visible=True, frame_id=WORLD_FRAME, size=200.0, divisions=40, line_width=1.0,
                color="#a0a0a0")},
            # foxglove-sdk's union of topic settings has no entry for a transform topic;
            # {"visible": true} is what the panel reads for it
            topics={t("tf"): fl.BaseRendererLayerSettingsTransform(  # type: ignore[dict-item]
                        visible=True),
                    **poses,
                    t("scene"): fl.BaseRendererSceneUpdateTopicSettings(visible=True)}))

    paths = [fl.PlotSeries(value=f'{t("controller/reference")}.y_d_m',
                           x_value_path=f'{t("controller/reference")}.x_d_m',
                           label="desired (x_d, y_d)", line_style="dashed",
                           color=reference_color),
             fl.PlotSeries(value=f'{t("state")}.y_m', x_value_path=f'{t("state")}.x_m',
                           label="estimate (state)" if car else "actual (state)",
                           color=estimate_color if car else "#d62728")]
    if car is not None:
        paths.append(fl.PlotSeries(value=f'{t("car/truth")}.y_m',
                                   x_value_path=f'{t("car/truth")}.x_m',
                                   label="truth (car emulator)", color=truth_color))
    trajectory = fl.PlotPanel(
        title="trajectory: " + ("truth, estimate, desired" if car else "actual vs desired"),
        config=fl.PlotConfig(
            x_axis_val="custom", axis_scales_mode="lockedScales", time_range="all",
            x_axis_path=fl.PlotXAxisPath(value=f'{t("state")}.x_m'),
            x_axis_label="x [m]", y_axis_label="y [m]", show_legend=True, paths=paths))
    errors = fl.PlotPanel(title="tracking errors", config=fl.PlotConfig(
        show_legend=True, is_synced=True, y_axis_label="L_e [m], ψ_e [rad]",
        paths=[fl.PlotSeries(value=f'{t("controller/internals")}.distance_error_m',
                             label="L_e [m]"),
               fl.PlotSeries(value=f'{t("controller/internals")}.heading_error_rad',
                             label="ψ_e [rad]")]))

    def command_plot(symbol: str, command: str, field: str, law: str, unit: str,
                     applied: str | None = None) -> Any:
        series = [fl.PlotSeries(value=f'{t("command/" + command)}.{field}',
                                label=f"{symbol} held on the bus", line_interpolation="step"),
                  fl.PlotSeries(value=f'{t("controller/internals")}.{law}',
                                label=f"{symbol} law (every sample)", line_size=1,
                                color="#9e9e9e"),
                  trigger_points(command)]
        if applied is not None:
            series.insert(1, fl.PlotSeries(value=f'{t("car/truth")}.{applied}',
                                           label=f"{symbol} the car applies", color=truth_color))
        return fl.PlotPanel(title=f"{symbol} [{unit}]: held on the bus, law, events"
                            + (", applied by the car" if applied else ""),
                            config=fl.PlotConfig(show_legend=True, is_synced=True,
                                                 y_axis_label=f"{symbol} [{unit}]",
                                                 paths=series))

    window = '{window_s==1}'
    classes = ("state", "traction", "steering", "heartbeat", "status")
    busload = fl.PlotPanel(title="bus load, 1 s windows (fraction of the bitrate)",
                           config=fl.PlotConfig(
                               show_legend=True, is_synced=True, y_axis_label="load",
                               paths=[fl.PlotSeries(value=f'{t("busload")}{window}.load',
                                                    label="total", color="#000000",
                                                    line_interpolation="step"),
                                      *(fl.PlotSeries(
                                          value=f'{t("busload")}{window}.by_class.{c}.load',
                                          label=c, line_interpolation="step")
                                        for c in classes)]))
    mode_series = [fl.StateTransitionsSeries(value=f'{t("heartbeat")}.mode',
                                             label="controller mode"),
                   fl.StateTransitionsSeries(value=f'{t("status")}.safe_state',
                                             label="gateway safe state" if car
                                             else "plant safe state"),
                   fl.StateTransitionsSeries(value=f'{t("status")}.fault',
                                             label="gateway fault" if car else "plant fault")]
    if car is not None:
        mode_series.append(fl.StateTransitionsSeries(value=f'{t("car/truth")}.car_engaged',
                                                     label="car engaged"))
        mode_series += [fl.StateTransitionsSeries(value=f"{t(channel)}.{signal}", label=label)
                        for channel, signal, label in CAR_PANELS[car]["states"]]
    modes = fl.StateTransitionsPanel(title="controller mode, " + (
        "gateway safe state, car" if car else "plant safe state"),
        config=fl.StateTransitionsConfig(is_synced=True, show_legend=True, paths=mode_series))
    events = fl.LogPanel(title="events", config=fl.LogConfig(topic_to_render=t("events"),
                                                             show_name=True, show_level=True))
    summary = fl.RawMessagesPanel(title="run summary", config=fl.RawMessagesConfig(
        topic_path=t("run/summary"), expansion="all"))

    def column(*items: tuple[float, Any]) -> Any:
        return fl.SplitContainer(direction="column", items=[
            fl.SplitItem(proportion=p, content=c) for p, c in items])

    if car is None:
        return fl.Layout(content=fl.SplitContainer(direction="row", items=[
            fl.SplitItem(proportion=1.2, content=column((2, three_d), (2, trajectory),
                                                        (1, modes))),
            fl.SplitItem(proportion=1, content=column(
                (1, errors),
                (1, command_plot("T", "traction", "traction_n", "traction_law_n", "N")),
                (1, command_plot("δ", "steering", "steering_rad", "steering_law_rad", "rad")))),
            fl.SplitItem(proportion=1, content=column((1, busload), (1, events), (1, summary))),
        ]))

    truth = t("car/truth")
    estimate_error = fl.PlotPanel(title="estimate − truth (what the gateway's estimator "
                                        "gives the controller)",
                                  config=fl.PlotConfig(
                                      show_legend=True, is_synced=True,
                                      y_axis_label="[m], [rad]", paths=[
                                          fl.PlotSeries(value=f"{truth}.estimate_error.position_m",
                                                        label="position [m]"),
                                          fl.PlotSeries(value=f"{truth}.estimate_error.psi_rad",
                                                        label="heading ψ [rad]")]))
    motion = fl.PlotPanel(title="speed u and yaw rate r: truth, estimate", config=fl.PlotConfig(
        show_legend=True, is_synced=True, y_axis_label="u [m/s], r [rad/s]", paths=[
            fl.PlotSeries(value=f"{truth}.u_mps", label="u truth", color=truth_color),
            fl.PlotSeries(value=f'{t("state")}.u_mps', label="u estimate",
                          color=estimate_color),
            fl.PlotSeries(value=f"{truth}.r_radps", label="r truth", color="#ff9896"),
            fl.PlotSeries(value=f'{t("state")}.r_radps', label="r estimate",
                          color="#aec7e8")]))

    def car_plot(title: str, axis: str, series: list[tuple[str, str, str, bool]]) -> Any:
        return fl.PlotPanel(title=f"{car}: {title}", config=fl.PlotConfig(
            show_legend=True, is_synced=True, y_axis_label=axis, paths=[
                fl.PlotSeries(value=f"{t(channel)}.{signal}", label=label,
                              line_interpolation="step" if step else None)
                for channel, signal, label, step in series]))

    commands = t("car/commands")

    def port_limits(title: str, axis: str, request: str, sent: str) -> Any:
        return fl.PlotPanel(title=f"gateway → car: {title}, requested and sent after the "
                                  "port's limits", config=fl.PlotConfig(
                                      show_legend=True, is_synced=True, y_axis_label=axis,
                                      paths=[fl.PlotSeries(value=f"{commands}.{request}",
                                                           label="requested",
                                                           line_interpolation="step"),
                                             fl.PlotSeries(value=f"{commands}.{sent}",
                                                           label="sent",
                                                           line_interpolation="step",
                                                           color=truth_color)]))

    car_plots = [(1, car_plot(*panel)) for panel in CAR_PANELS[car]["plots"]]
    car_plots += [(1, port_limits("acceleration", "[m/s²]", "accel_request_mps2",
                                  "accel_sent_mps2")),
                  (1, port_limits("steering", CAR_PANELS[car]["steering_unit"],
                                  "steering_request", "steering_sent"))]
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=1.2, content=column((3, three_d), (2, trajectory),
                                                    (1.5, events), (1, summary))),
        fl.SplitItem(proportion=1, content=column(
            (1, errors), (1, estimate_error), (1, motion),
            (1, command_plot("T", "traction", "traction_n", "traction_law_n", "N",
                             "traction_applied_n")),
            (1, command_plot("δ", "steering", "steering_rad", "steering_law_rad", "rad",
                             "steering_applied_rad")))),
        fl.SplitItem(proportion=1, content=column(*car_plots, (1.5, modes))),
    ]))


def layout_json(prefix: str = "hil", vehicle: str = "bench1", car: str | None = None) -> str:
    """The layout as indented JSON text (what deploy/foxglove/ holds)."""
    return json.dumps(json.loads(build_layout(prefix, vehicle, car).to_json()), indent=2,
                      ensure_ascii=False) + "\n"


def write_layout(path: str | Path, prefix: str = "hil", vehicle: str = "bench1",
                 car: str | None = None) -> Path:
    from hil.telemetry.keys import check_chunks

    check_chunks(prefix, "prefix", allow_slash=True)
    check_chunks(vehicle, "vehicle id", allow_slash=False)
    text = layout_json(prefix, vehicle, car)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def topics_of(layout: Any) -> set[str]:
    """Every channel a layout's JSON names (paths up to their filter or field;
    the 3D panel's topic settings by their keys)."""
    names: set[str] = set()

    def walk(node: Any) -> None:
        if isinstance(node, dict):
            for key, value in node.items():
                if key in ("value", "xValuePath", "topicPath", "topicToRender") \
                        and isinstance(value, str) and value.startswith("/"):
                    names.add(value.split("{")[0].split(".")[0])
                elif key == "topics" and isinstance(value, dict):
                    names.update(k for k in value if isinstance(k, str) and k.startswith("/"))
                    walk(value)
                else:
                    walk(value)
        elif isinstance(node, list):
            for item in node:
                walk(item)

    walk(layout)
    return names
