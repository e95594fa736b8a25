"""Shared rig for the tests/integration/test_hil_virtual_*.py files: plant and
controller nodes on a private python-can ``virtual`` channel, stepped on one
simulated clock (as ``hil run`` does), plus an injector bus for bad frames."""
from __future__ import annotations

import uuid
from typing import Callable

import can

from controller_app.law import make_controller
from controller_app.law.reference import get_scenario
from controller_app.loop import ControllerConfig, ControllerNode
from hil_common.codec import Codec
from hil_common.telemetry import MemorySink
from plant_emulator.loop import PlantConfig, PlantNode

STEP_S = 0.001


class Rig:
    def __init__(self, scenario: str = "round", controller: str = "et-acc",
                 trigger_mode: str | None = None, with_controller: bool = True,
                 initial_state=None, plant_overrides: dict | None = None,
                 controller_overrides: dict | None = None, duration_s: float | None = None):
        self.codec = Codec()
        self.channel = f"test-{uuid.uuid4().hex[:10]}"
        self.buses: list[can.BusABC] = []
        self.scenario = get_scenario(scenario)
        self.plant = PlantNode(self._bus(), self.codec,
                               initial_state if initial_state is not None
                               else self.scenario.initial_state,
                               config=PlantConfig.from_codec(self.codec, **(plant_overrides or {})))
        self.sink = MemorySink()
        self.controller = None
        if with_controller:
            kwargs = {} if trigger_mode is None else {"trigger_mode": trigger_mode}
            law = make_controller(controller, **kwargs)
            config = ControllerConfig.from_codec(
                self.codec, duration_s=duration_s if duration_s is not None
                else self.scenario.duration_s, **(controller_overrides or {}))
            self.controller = ControllerNode(
                self._bus(), self.codec, law, self.scenario.reference,
                trigger_mode=law.params.trigger_mode, config=config, sink=self.sink,
                initial_psi_rad=self.scenario.initial_state[2])
        self.injector = self._bus()  # sends bad frames; also sees everything
        self.k = 0

    def _bus(self) -> can.BusABC:
        bus = can.Bus(interface="virtual", channel=self.channel, preserve_timestamps=True)
        self.buses.append(bus)
        return bus

    @property
    def now(self) -> float:
        return self.k * STEP_S

    def step(self, controller_alive: bool = True, plant_alive: bool = True) -> None:
        now = self.now
        if plant_alive:
            self.plant.begin_step(now)
        if self.controller is not None and controller_alive and not self.controller.finished:
            self.controller.tick(now)
        if plant_alive:
            self.plant.end_step(now, poll=True)
        self.k += 1

    def run_until(self, t_end_s: float, before_step: Callable[["Rig"], None] | None = None,
                  **alive: bool) -> None:
        while self.now < t_end_s - 1e-12:
            if before_step is not None:
                before_step(self)
            self.step(**alive)

    def drain_injector(self) -> list[can.Message]:
        frames = []
        while (msg := self.injector.recv(timeout=0.0)) is not None:
            frames.append(msg)
        return frames

    def close(self) -> None:
        for bus in self.buses:
            bus.shutdown()
