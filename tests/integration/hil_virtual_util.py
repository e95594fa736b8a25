"""Shared rig for the tests/integration/test_hil_virtual_*.py files: plant and
controller nodes on a private python-can ``virtual`` channel, stepped on one
simulated clock (as ``hil run`` does), plus an injector bus for bad frames."""
from __future__ import annotations

import uuid
from collections.abc import Callable

import can

from controller_app.law import make_controller
from controller_app.law.reference import get_scenario
from controller_app.loop import ControllerConfig, ControllerNode
from hil.common.codec import Codec
from hil.common.runfolder import MemoryControllerRecord
from hil.common.telemetry import MemorySink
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
        self.applied: list[tuple[float, str, float]] = []  # what the plant applied
        self.plant = PlantNode(self._bus(), self.codec,
                               initial_state if initial_state is not None
                               else self.scenario.initial_state,
                               config=PlantConfig.from_codec(self.codec, **(plant_overrides or {})),
                               on_applied=lambda *row: self.applied.append(row))
        self.sink = MemorySink()
        self.record = MemoryControllerRecord()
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
                record=self.record, initial_psi_rad=self.scenario.initial_state[2])
        self.injector = self._bus()  # sends bad frames; also sees everything
        self.k = 0
        if self.controller is not None:
            self.controller.start(0.0)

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
            self.controller.step(now)
        if plant_alive:
            self.plant.end_step(now, receive=True)
        self.k += 1

    def run_until(self, t_end_s: float, before_step: Callable[[Rig], None] | None = None,
                  **alive: bool) -> None:
        while self.now < t_end_s - 1e-12:
            if before_step is not None:
                before_step(self)
            self.step(**alive)

    def triggers(self, kind: str | None = "trigger") -> list[tuple]:
        """The controller's trigger events (rows of TRIGGER_COLUMNS) of one kind."""
        return [row for row in self.record.triggers if kind is None or row[6] == kind]

    def next_counter(self, command: str) -> int:
        """The alive counter the controller will put on its next ``command`` frame."""
        return self.controller.commands.counters[command].peek

    def take_counter(self, command: str) -> int:
        """Use the controller's next counter for an injected frame (as if it sent it)."""
        return self.controller.commands.counters[command].next()

    def state_frames(self, counter: int, x_m: float, y_m: float, psi_rad: float, u_mps: float,
                     v_mps: float, r_radps: float) -> list[can.Message]:
        """The two state frames of one sample, as the plant would send them."""
        frames = self.codec.frames
        return [self.codec.encode(frames.PlantPose(x_m=x_m, y_m=y_m, counter=counter)),
                self.codec.encode(frames.PlantMotion(psi_rad=psi_rad, u_mps=u_mps, v_mps=v_mps,
                                                     r_radps=r_radps, counter=counter))]

    def drain_injector(self) -> list[can.Message]:
        frames = []
        while (msg := self.injector.recv(timeout=0.0)) is not None:
            frames.append(msg)
        return frames

    def close(self) -> None:
        for bus in self.buses:
            bus.shutdown()
