"""The one setup path every engine shares: scenario, law, codec and the node
configurations, built from :class:`hil.runner.options.RunOptions`."""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from hil.runner.options import RunOptions

#: longest scenario time a run accepts [s] (11.6 days: a soak, not a typo)
MAX_DURATION_S = 1.0e6


def make_law(name: str, trigger_mode: str | None = None,
             overrides: dict[str, Any] | None = None, scenario: Any = None,
             duration_s: float | None = None) -> tuple[Any, str]:
    """``make_controller(name, ...)`` and the trigger mode it actually uses
    (``None``: the controller's default: event for ET-ACC/ET-DAC/ET-ACC-car,
    periodic for RDC and Stanley). With ``scenario`` a law that re-times its
    reference (the car-grade ones) is given it (``prepare_law``)."""
    from controller_app.law import make_controller, prepare_law

    kwargs = dict(overrides or {})
    if trigger_mode is not None:
        kwargs["trigger_mode"] = trigger_mode
    law = make_controller(name, **kwargs)
    if scenario is not None:
        prepare_law(law, scenario.reference,
                    scenario.duration_s if duration_s is None else duration_s,
                    scenario.initial_state)
    params = getattr(law, "params", None)
    actual = getattr(params, "trigger_mode", None) or trigger_mode or "event"
    return law, actual


def dbc_envelope(codec: Any, mass_kg: float) -> dict[str, float]:
    """The actuator envelope of the project's link as ``make_controller``
    overrides (``controller_app.law.envelope.ActuatorEnvelope`` fields): the
    DBC's ranges and resolutions of T and δ (and the resolution of the yaw rate
    it feeds back), T as an acceleration of the vehicle the law knows
    (``mass_kg``); commands go out at the state cycle."""
    traction = codec.signal_spec(codec.messages_of_class("traction")[0],
                                 codec.spec(codec.messages_of_class("traction")[0]).fields[0][0])
    steering = codec.signal_spec(codec.messages_of_class("steering")[0],
                                 codec.spec(codec.messages_of_class("steering")[0]).fields[0][0])
    t_lo, t_hi = traction.to_physical(traction.raw_min), traction.to_physical(traction.raw_max)
    d_lo, d_hi = steering.to_physical(steering.raw_min), steering.to_physical(steering.raw_max)
    states = codec.messages_of_class("state")
    period = codec.cycle_time_s(states[0])
    yaw = next(spec for state in states for field, spec, _ in codec.spec(state).fields
               if field == "r_radps")
    return {"mass_kg": mass_kg, "accel_min_mps2": t_lo / mass_kg, "accel_max_mps2": t_hi / mass_kg,
            "accel_resolution_mps2": traction.scale / mass_kg, "accel_frame_s": period,
            "steer_max_rad": min(-d_lo, d_hi), "steer_resolution_rad": steering.scale,
            "steer_frame_s": period, "yaw_rate_resolution_radps": yaw.scale}


def law_overrides(options: RunOptions, codec: Any, car: Any = None) -> dict[str, Any]:
    """The run's ``make_controller`` overrides: what the law knows of the vehicle
    it drives — the car's envelope (car-grade laws) or its m, I, a, C_f (the
    paper's laws) with ``--car``, the link's DBC envelope for the car-grade laws
    on the plant emulator — under the user's own overrides."""
    from controller_app.law import ENVELOPE_CONTROLLERS
    from controller_app.law.envelope import ActuatorEnvelope

    user = dict(options.controller_overrides)
    if options.car:
        from hil.vehicle.envelope import law_knowledge

        # the car resolved once by the engine (hil.vehicle.carport.resolve_car), or by name
        known = law_knowledge(options.controller, car if car is not None else options.car)
    elif options.controller in ENVELOPE_CONTROLLERS:
        known = dbc_envelope(codec, float(user.get("mass_kg", ActuatorEnvelope().mass_kg)))
    else:
        known = {}
    return {**known, **user}


GOVERNOR_PLAN = "reference_governor.csv"  # the governor's record of it, in the run folder


def write_law_outputs(law: Any, run_dir: Path) -> Path | None:
    """The re-timed reference of a law that has one: ``reference_retimed.csv``
    (t_s, x_m, y_m and their derivatives: the table ``hil.runner.finalize`` and
    the plots take as a re-timed reference) and ``reference_governor.csv`` (t_s,
    the scenario time tau_s it has reached, its arc length, speed, acceleration,
    heading, curvature, speed cap, and locked = 1 where it is the scenario's).
    Returns the first file's path, None for a law without one."""
    import csv

    from controller_app.law.governor import PLAN_COLUMNS, REFERENCE_COLUMNS, ROW_COLUMNS
    from hil.common.runfolder import RETIMED_REFERENCE

    rows_of = getattr(law, "reference_rows", None)
    rows = rows_of() if rows_of is not None else None
    if rows is None:
        return None
    for name, columns in ((RETIMED_REFERENCE, REFERENCE_COLUMNS), (GOVERNOR_PLAN, PLAN_COLUMNS)):
        index = [ROW_COLUMNS.index(c) for c in columns]
        with open(Path(run_dir) / name, "w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(columns)
            for row in rows:
                writer.writerow([repr(float(row[i])) for i in index])
    return Path(run_dir) / RETIMED_REFERENCE


def get_scenario(name: str, waypoint_speed_mps: float | None = None) -> Any:
    from controller_app.law.reference import get_scenario as scenario_by_name

    if waypoint_speed_mps is None:
        return scenario_by_name(name)
    return scenario_by_name(name, waypoint_speed_mps=waypoint_speed_mps)


def check_duration(duration_s: float | None) -> None:
    """ValueError (one line) for a duration that is not a finite, positive
    number of seconds up to :data:`MAX_DURATION_S`."""
    if duration_s is None:
        return
    if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s)
            and 0.0 < duration_s <= MAX_DURATION_S):
        raise ValueError(f"duration must be a number of seconds in (0, {MAX_DURATION_S:g}], "
                         f"got {duration_s!r}")


@dataclass
class RunSetup:
    codec: Any  # hil.common.codec.Codec
    scenario: Any  # controller_app.law.reference.Scenario
    duration_s: float  # scenario time to run [s]
    trigger_mode: str  # the one the law uses
    make_law: Callable[[], Any]  # a fresh law with the run's parameters
    controller_config: Any  # controller_app.loop.ControllerConfig
    plant_config: Any  # plant_emulator.loop.PlantConfig (with the steering actuator)
    vehicle_params: Any = None  # plant_emulator.model.VehicleParams of the plant (model (5))
    law_overrides: dict[str, Any] | None = None  # what make_law passes (knowledge + user's)

    def write_law_outputs(self, run_dir: Path) -> Path | None:
        """The law's own run-folder files (``reference_retimed.csv``), from a law
        built as the run's (same parameters, same scenario: the same plan)."""
        return write_law_outputs(self.make_law(), run_dir)


def prepare(options: RunOptions, car: Any = None) -> RunSetup:
    """Everything an engine builds its nodes from; ValueError on bad options."""
    from controller_app.loop import ControllerConfig
    from hil.common.codec import Codec
    from plant_emulator.loop import PlantConfig
    from plant_emulator.params import plant_parameters

    check_duration(options.duration_s)
    scenario = get_scenario(options.scenario, options.waypoint_speed_mps)
    duration = scenario.duration_s if options.duration_s is None else float(options.duration_s)
    codec = Codec()
    overrides = law_overrides(options, codec, car)
    _, trigger_mode = make_law(options.controller, options.trigger_mode, overrides)
    vehicle, actuator = plant_parameters(options.plant_params)
    plant_overrides = dict(options.plant_overrides)
    if options.plant_params:
        if "actuator" in plant_overrides:
            raise ValueError("the steering actuator is given twice (plant overrides and "
                             "--plant-param)")
        plant_overrides["actuator"] = actuator
    if options.heartbeat_period_s is not None:
        plant_overrides["heartbeat_period_s"] = options.heartbeat_period_s
    if options.secoc_key is not None:
        plant_overrides["secoc_key"] = options.secoc_key
    return RunSetup(
        codec=codec, scenario=scenario, duration_s=duration, trigger_mode=trigger_mode,
        make_law=lambda: make_law(options.controller, options.trigger_mode, overrides,
                                  scenario, duration)[0],
        controller_config=ControllerConfig.from_codec(
            codec, duration_s=duration, limits=options.limits,
            heartbeat_period_s=options.heartbeat_period_s,
            state_timeout_s=options.state_timeout_s, secoc_key=options.secoc_key),
        plant_config=PlantConfig.from_codec(codec, **plant_overrides), vehicle_params=vehicle,
        law_overrides=overrides)


def run_info(engine: str, clock: str, options: RunOptions, setup: RunSetup, wall_s: float,
             interrupted: bool, **extra: Any) -> dict[str, Any]:
    """What ran (run.json), the same keys for every engine (``plant_params``
    when the plant was given any)."""
    info = {"mode": engine, "clock": clock, "scenario": setup.scenario.name,
            "controller": options.controller, "trigger_mode": setup.trigger_mode,
            "duration_s": setup.duration_s, "wall_s": wall_s, "interrupted": interrupted}
    if options.plant_params:  # a plant the law does not know (--plant-param)
        info["plant_params"] = dict(options.plant_params)
    info = {**info, **extra}
    # the bus logs' timestamps: a run on the simulated clock logs epoch times at
    # log_time_offset_s + t (hil.common.recorder.log_time_offset); the others log
    # the receive time on the wall clock (kernel or host)
    info.setdefault("log_time_offset_s", None)
    info["log_clock"] = ("epoch: log_time_offset_s + simulated t"
                         if info["log_time_offset_s"] is not None else "epoch: receive time")
    return info
