"""The one setup path every engine shares: scenario, law, codec and the node
configurations, built from :class:`hil.runner.options.RunOptions`."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

from hil.runner.options import RunOptions

#: longest scenario time a run accepts [s] (11.6 days: a soak, not a typo)
MAX_DURATION_S = 1.0e6


def make_law(name: str, trigger_mode: str | None = None,
             overrides: dict[str, Any] | None = None) -> tuple[Any, str]:
    """``make_controller(name, ...)`` and the trigger mode it actually uses
    (``None``: the controller's default: event for ET-ACC/ET-DAC, periodic
    for RDC)."""
    from controller_app.law import make_controller

    kwargs = dict(overrides or {})
    if trigger_mode is not None:
        kwargs["trigger_mode"] = trigger_mode
    law = make_controller(name, **kwargs)
    params = getattr(law, "params", None)
    actual = getattr(params, "trigger_mode", None) or trigger_mode or "event"
    return law, actual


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


def prepare(options: RunOptions) -> RunSetup:
    """Everything an engine builds its nodes from; ValueError on bad options."""
    from controller_app.loop import ControllerConfig
    from hil.common.codec import Codec
    from plant_emulator.loop import PlantConfig
    from plant_emulator.params import plant_parameters

    check_duration(options.duration_s)
    scenario = get_scenario(options.scenario, options.waypoint_speed_mps)
    duration = scenario.duration_s if options.duration_s is None else float(options.duration_s)
    codec = Codec()
    _, trigger_mode = make_law(options.controller, options.trigger_mode,
                               options.controller_overrides)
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
        make_law=lambda: make_law(options.controller, options.trigger_mode,
                                  options.controller_overrides)[0],
        controller_config=ControllerConfig.from_codec(
            codec, duration_s=duration, limits=options.limits,
            heartbeat_period_s=options.heartbeat_period_s,
            state_timeout_s=options.state_timeout_s, secoc_key=options.secoc_key),
        plant_config=PlantConfig.from_codec(codec, **plant_overrides), vehicle_params=vehicle)


def run_info(engine: str, clock: str, options: RunOptions, setup: RunSetup, wall_s: float,
             interrupted: bool, **extra: Any) -> dict[str, Any]:
    """What ran (run.json), the same keys for every engine (``plant_params``
    when the plant was given any)."""
    info = {"mode": engine, "clock": clock, "scenario": setup.scenario.name,
            "controller": options.controller, "trigger_mode": setup.trigger_mode,
            "duration_s": setup.duration_s, "wall_s": wall_s, "interrupted": interrupted}
    if options.plant_params:  # a plant the law does not know (--plant-param)
        info["plant_params"] = dict(options.plant_params)
    return {**info, **extra}
