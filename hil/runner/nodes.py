"""The nodes of a run, built in one place for every engine: the embedded and
threaded runs, the embedded chain, and each node process (``hil plant``,
``hil controller``, ``hil gateway``, ``hil car``; :mod:`hil.runner.nodeprocess`).

What is wired here, once: the node's configuration from the run's setup
(:func:`hil.runner.setup.prepare`), the plant's parameters (``--plant-param``)
and overrides, the fault injection on each node's bus (``--fault`` on the
controller's, ``--plant-fault`` on the vehicle end's: the plant or the
gateway, ``--car-fault`` on the gateway's car bus; seeds 2·s+1, 2·s, 2·s+2),
the car resolved once (:func:`hil.vehicle.carport.resolve_car`; the law's
knowledge of it is :func:`hil.runner.setup.law_overrides`, given that one
object) and each node's loop remedies (:func:`node_tuning`). Every builder
gets the run's options: settings added for the nodes (``options.node_options``;
the link's SecOC key ``options.secoc_key``) are read here, once, for every engine.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from hil.common.rttuning import LoopTuning

if TYPE_CHECKING:
    from hil.runner.options import RunOptions

#: the node roles of a run
PLANT, CONTROLLER, GATEWAY, CAR, RECORDER = "plant", "controller", "gateway", "car", "recorder"
#: the vehicle end of the link: the plant emulator, or the gateway of a chain
VEHICLE_END = (PLANT, GATEWAY)


def node_fault(options: RunOptions, role: str) -> tuple[str | None, int]:
    """(fault spec, seed) of ``role``'s bus: the controller's faults, the vehicle
    end's (the plant, or the gateway's link bus in a chain), or with ``CAR`` the
    gateway's car bus (opendbc bus 0)."""
    if role == CONTROLLER:
        return options.controller_fault, options.fault_seed * 2 + 1
    if role in VEHICLE_END:
        return options.plant_fault, options.fault_seed * 2
    if role == CAR:
        return options.car_fault, options.fault_seed * 2 + 2
    return None, 0


def with_fault(bus: Any, spec: str | None, seed: int, clock: Any) -> Any:
    """``bus`` through the fault injector when ``spec`` is given (``clock``: the
    node's; None on a simulated clock the engine pumps)."""
    if not spec:
        return bus
    from hil.common.faultbus import FaultInjectingBus

    return FaultInjectingBus(bus, spec, clock, seed=seed)


def node_tuning(options: RunOptions, role: str) -> LoopTuning:
    """The loop remedies of ``role``: ``options.tuning`` (the plant's; the
    defaults when None) with ``options.rt_priority``; the other nodes have no
    work ahead of a deadline (``prepare_s`` 0) and the controller its own
    CPUs when ``options.controller_cpus`` names them."""
    tuning = options.tuning if options.tuning is not None else LoopTuning()
    tuning = dataclasses.replace(tuning, rt_priority=options.rt_priority)
    if role == PLANT:
        return tuning
    tuning = dataclasses.replace(tuning, prepare_s=0.0)
    if role == CONTROLLER and options.controller_cpus:
        tuning = dataclasses.replace(tuning, cpus=tuple(options.controller_cpus))
    return tuning


def resolved_car(options: RunOptions) -> Any:
    """The run's car resolved once (None without ``options.car``)."""
    if not options.car:
        return None
    from hil.vehicle.carport import resolve_car

    return resolve_car(options.car)


def build_plant(setup: Any, options: RunOptions, bus: Any, applied: Any = None) -> Any:
    """The plant emulator (model (5) with the run's parameters; ``options`` for
    what a node reads from ``options.node_options``)."""
    from plant_emulator.loop import PlantNode

    return PlantNode(bus, setup.codec, setup.scenario.initial_state,
                     params=setup.vehicle_params, config=setup.plant_config,
                     on_applied=applied)


def build_controller(setup: Any, options: RunOptions, bus: Any, record: Any, *,
                     sink: Any = None, realtime: bool = False,
                     bus_config: Mapping[str, Any] | None = None) -> Any:
    """The controller; ``realtime``: on a monotonic clock with the bus's
    ``time.time()`` receive stamps (threads, processes), its heartbeat period
    under ``options.time_scale``."""
    from controller_app.loop import ControllerNode

    return ControllerNode(
        bus, setup.codec, setup.make_law(), setup.scenario.reference,
        trigger_mode=setup.trigger_mode, config=setup.controller_config, arm=options.arm,
        sink=sink, record=record, initial_psi_rad=setup.scenario.initial_state[2],
        bus_interface=None if bus_config is None else bus_config.get("interface"),
        bus_channel=None if bus_config is None else bus_config.get("channel"),
        wall_timestamps=realtime, heartbeat_bcm=options.heartbeat_bcm,
        time_scale=options.time_scale if realtime else 1.0)


def build_gateway(setup: Any, options: RunOptions, link_bus: Any, car: Any,
                  car_buses: Mapping[int, Any], applied: Any = None) -> Any:
    """The gateway for the resolved ``car`` on ``car_buses`` (opendbc bus number
    -> bus), the estimator's origin the scenario's initial pose."""
    from hil.vehicle.gateway import GatewayConfig, GatewayNode, open_car_side

    side = open_car_side(car, car_buses, setup.scenario.initial_state)
    return GatewayNode(link_bus, setup.codec, side,
                       GatewayConfig.from_codec(setup.codec,
                                                heartbeat_period_s=options.heartbeat_period_s,
                                                secoc_key=options.secoc_key),
                       on_applied=applied)


def build_car_emulator(setup: Any, car: Any, car_buses: Mapping[int, Any]) -> Any:
    """The emulated car (the resolved ``car``), from the scenario's initial state."""
    from hil.vehicle.car_emulator import CarEmulator, CarEmulatorNode, EmulatorConfig

    emulator = CarEmulator(car, setup.scenario.initial_state, config=EmulatorConfig())
    return CarEmulatorNode(emulator, car_buses)
