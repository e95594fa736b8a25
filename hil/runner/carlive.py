"""The car side live: what the vehicle gateway publishes on a telemetry sink
(``car/commands``, ``car_bus/<Message>``, ``adas_bus/<Message>``), for the
embedded chain (:func:`hil.runner.chain.car_telemetry`) and for the gateway
as its own process (:func:`open_gateway_telemetry`)."""
from __future__ import annotations

import logging
from typing import Any

from hil.common.runfolder import CAR_COMMAND_COLUMNS

logger = logging.getLogger(__name__)


class CarTelemetry:
    """The car side on a telemetry sink: the embedded chain's (``hil run --car
    --zenoh``) and the gateway process's (``hil gateway --zenoh``):

    * ``car/commands``, every car-side cycle: car_commands.csv's row with the
      controller's scenario time ``t_s = now_s - first_sample_now_s`` (as
      :func:`hil.common.runfolder.load_car_commands` places the file's rows);
      the cycles before the controller's first sample wait (bounded) for that
      origin, then go out in order;
    * ``car_bus/<Message>``, ``adas_bus/<Message>``: the frames of the car's
      buses (its own bus ends, like the recorders') decoded with the car's DBC
      by :class:`hil.viewers.dbcdecode.BusSampler`, rate-bounded per message.

    Every sample is one ``sink.publish`` (a deque append); decoding happens in
    the run's loop, after the nodes' step, for the frames the rate bound keeps."""

    MAX_WAITING = 6000  # cycles kept while the controller has no time origin (60 s)

    def __init__(self, sink: Any, buses: dict[str, Any], table: Any, rate_hz: float,
                 origin: Any) -> None:
        from collections import deque

        from hil.viewers.dbcdecode import BusSampler

        self.sink = sink
        self.buses = buses  # group (car_bus, adas_bus) -> a can.Bus end of that bus
        self.samplers = {group: BusSampler(table, group, rate_hz) for group in buses} \
            if table is not None else {}
        self.origin = origin  # () -> the controller's first_sample_now_s, or None
        self.spans: dict[str, list[float | None]] = {group: [None, None] for group in buses}
        self._waiting: deque[tuple[float, tuple]] = deque(maxlen=self.MAX_WAITING)
        self.commands = 0
        self.commands_lost = 0  # cycles that never had a time origin (the deque's oldest)

    def cycle(self, now_s: float, sample: tuple) -> None:
        first = self.origin()
        if first is None:
            if len(self._waiting) == self._waiting.maxlen:
                self.commands_lost += 1
            self._waiting.append((now_s, tuple(sample)))
            return
        while self._waiting:
            self._publish_command(first, *self._waiting.popleft())
        self._publish_command(first, now_s, tuple(sample))

    def _publish_command(self, first: float, now_s: float, sample: tuple) -> None:
        from hil.viewers.schemas import CAR_COMMAND_FLAGS

        payload: dict[str, Any] = {"t_s": now_s - first, "now_s": now_s}
        for name, value in zip(CAR_COMMAND_COLUMNS[1:], sample):
            payload[name] = bool(value) if name in CAR_COMMAND_FLAGS else float(value)
        self.sink.publish("car/commands", payload)
        self.commands += 1

    def poll(self) -> None:
        for group, bus in self.buses.items():
            sampler = self.samplers.get(group)
            span = self.spans[group]
            while (msg := bus.recv(0.0)) is not None:
                if span[0] is None:
                    span[0] = msg.timestamp
                span[1] = msg.timestamp
                if sampler is None:
                    continue
                found = sampler.sample(msg)
                if found is not None:
                    self.sink.publish(*found)

    def summary(self) -> dict[str, Any]:
        """The counts, and per car bus the bus times of the first and last frame
        read (what stretch of the bus the live view covers)."""
        return {"car/commands": self.commands, "car/commands_lost": self.commands_lost,
                **{group: {**self.samplers[group].stats(), "first_bus_time_s": span[0],
                           "last_bus_time_s": span[1]} if group in self.samplers
                   else {"first_bus_time_s": span[0], "last_bus_time_s": span[1]}
                   for group, span in self.spans.items()}}

    def close(self) -> None:
        for bus in self.buses.values():
            bus.shutdown()


class GatewayTelemetry:
    """The gateway process's own publisher (``hil gateway --zenoh``): the car
    side (:class:`CarTelemetry`) on ``car/commands`` and the car buses' topics,
    and ``gateway/stats`` (the publisher's counters with the car side's, every
    second and a final one with ``"final": true``). Time origin of
    ``car/commands``: the gateway's first state sample (the controller's t = 0
    is that sample's arrival, one transport delay later). Like the controller's
    sink, a full queue drops (counted) and the control loop never waits."""

    STATS_TOPIC = "gateway/stats"

    def __init__(self, settings: dict[str, Any], buses: dict[str, Any], table: Any,
                 rate_hz: float) -> None:
        import argparse

        from hil.telemetry.config import options_from_args
        from hil.telemetry.keys import KeySpace
        from hil.telemetry.publisher import QueuedPublisher

        keys = KeySpace(settings.get("prefix") or "hil", settings.get("vehicle") or "bench1")
        self.publisher = QueuedPublisher(
            keys, options_from_args(argparse.Namespace(**settings)), default_mode="client",
            name="gateway", wake_threshold=256, poll_s=0.005)
        self.origin_now_s: float | None = None
        self.car = CarTelemetry(self, buses, table, rate_hz, lambda: self.origin_now_s)
        self.publisher.add_periodic(self.STATS_TOPIC, lambda: self.stats(final=False), 1.0)
        self.publisher.start()
        self._closed = False

    def publish(self, topic: str, payload: dict[str, Any]) -> None:
        self.publisher.submit(topic, payload)

    def cycle(self, now_s: float, sample: tuple, state_samples: int) -> None:
        """One gateway cycle: its car-command row, then the car buses' frames."""
        if self.origin_now_s is None and state_samples > 0:
            self.origin_now_s = now_s
        self.car.cycle(now_s, sample)
        self.car.poll()

    def stats(self, final: bool) -> dict[str, Any]:
        return {**self.publisher.stats(), **self.car.summary(),
                "origin_now_s": self.origin_now_s, "final": final}

    def close(self) -> dict[str, Any]:
        """The last frames, the final stats, the session closed; the final stats."""
        if self._closed:
            return self.stats(final=True)
        self._closed = True
        self.car.poll()
        self.publisher.flush()
        final = self.stats(final=True)
        self.publisher.submit(self.STATS_TOPIC, final)
        self.publisher.close()
        self.car.close()
        return final


def open_gateway_telemetry(settings: dict[str, Any] | None, dbc: str,
                           buses: dict[int, Any]) -> GatewayTelemetry | None:
    """The gateway process's telemetry when ``settings`` (``node_options["zenoh"]``)
    say so, else None; ``buses``: an extra end of each car bus (opendbc bus
    number -> can.Bus), closed with it; ``dbc``: the car's opendbc DBC."""
    from hil.common.runfolder import CAR_LOGS
    from hil.viewers.dbcdecode import DEFAULT_LIVE_RATE_HZ, DbcError, resolve_dbc

    if not settings:
        return None
    try:
        table = resolve_dbc(dbc)
    except DbcError as exc:  # the car port reads it, so this is not expected
        logger.warning("car buses not on telemetry: %s", exc)
        table = None
    rate = settings.get("car_bus_hz")
    groups = {CAR_LOGS.get(n, f"bus{n}"): bus for n, bus in buses.items()}
    return GatewayTelemetry({k: v for k, v in settings.items() if k != "car_bus_hz"}, groups,
                            table, DEFAULT_LIVE_RATE_HZ if rate is None else float(rate))
