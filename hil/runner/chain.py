"""The whole chain, embedded (``hil run --car NAME``): controller
→(event-triggered, the project's DBC)→ vehicle gateway →(the car's DBC via
opendbc, periodic)→ car emulator, on python-can ``virtual`` buses, stepped in
that order every 10 ms on one simulated clock (docs/vehicle.md; with
``realtime``, paced at wall time on a monotonic clock).

Per 10 ms cycle: the car emulator (receives the car's command frames of the
last cycle, integrates model (5) with the car's parameters, sends every frame
the car port reads), the gateway (the controller's frames in, the car's
command frames out, the estimated state to the controller), the controller
(the state in, the law, commands at trigger instants), the recorders. So a
command computed from the sample at t reaches the gateway's held values at
t + 10 ms and the car in the next car command frame: the chain's transport
delay, by construction.

The run folder holds, besides the files of ``hil run``: ``car_bus.log`` (the
car bus, opendbc bus 0), ``adas_bus.log`` (the stock-ADAS side, bus 2, when
the car has one), ``truth.csv`` (the emulator's ground truth at every
controller sample, for the indices), ``gateway_summary.json``,
``car_summary.json``.
"""
from __future__ import annotations

import csv
import logging
import time
import uuid
from pathlib import Path
from typing import Any

from hil.common.runfolder import (
    APPLIED,
    CAR_COMMANDS,
    CAR_LOGS,
    CAR_SUMMARY,
    CONTROLLER_SUMMARY,
    FAULTS_SUMMARY,
    GATEWAY_SUMMARY,
    RECORDER_SUMMARY,
    SAMPLE_COLUMNS,
    TRUTH,
    TRUTH_COLUMNS,
    CsvAppliedRecord,
    CsvCarCommandRecord,
    CsvControllerRecord,
    write_json,
)
from hil.common.runparts import RunContext, RunPart, stop_parts
from hil.runner import faults
from hil.runner.carlive import CarTelemetry
from hil.runner.nodes import (
    CAR,
    CONTROLLER,
    GATEWAY,
    build_car_emulator,
    build_controller,
    build_gateway,
    node_fault,
    resolved_car,
)
from hil.runner.options import RunOptions, refuse_unsupported
from hil.runner.setup import prepare, run_info
from hil.runner.stepping import StepPlan, run_steps
from hil.vehicle.ins import EmulatedIns

logger = logging.getLogger(__name__)


class TruthRecord:
    """The controller's record, plus the emulator's truth at every sample
    (truth.csv; and ``car/truth`` on the telemetry sink when there is one)."""

    def __init__(self, inner: CsvControllerRecord, path: Path, truth: Any, engaged: Any,
                 sink: Any = None) -> None:
        self.inner = inner
        self._handle = open(path, "w", newline="")
        self._writer = csv.writer(self._handle)
        self._writer.writerow(TRUTH_COLUMNS)
        self._truth = truth  # () -> VehicleTruth
        self._engaged = engaged  # () -> bool
        self._sink = sink

    def sample(self, row: tuple, internals: dict[str, float]) -> None:
        self.inner.sample(row, internals)
        truth = self._truth()
        values = (row[0], *truth[1:9], int(self._engaged()))
        self._writer.writerow(values)
        if self._sink is not None:
            from hil.telemetry.payloads import truth_payload

            self._sink.publish("car/truth", truth_payload(dict(zip(TRUTH_COLUMNS, values)),
                                                          dict(zip(SAMPLE_COLUMNS, row))))

    def trigger(self, row: tuple) -> None:
        self.inner.trigger(row)

    def close(self) -> None:
        self.inner.close()
        if not self._handle.closed:
            self._handle.close()


def car_telemetry(ctx: RunContext, resolved: Any, tag: str, numbers: list[int],
                  origin: Any) -> CarTelemetry | None:
    """The car side's telemetry when the run has a sink (a Zenoh part), else None.
    The rate bound: ``ctx.extra["car_bus_hz"]`` (``hil run --car-bus-hz``)."""
    import can

    from hil.viewers.dbcdecode import DEFAULT_LIVE_RATE_HZ, DbcError, resolve_dbc

    if ctx.sink is None:
        return None
    try:
        table = resolve_dbc(resolved.profile.dbc)
    except DbcError as exc:  # the car port reads it, so this is not expected
        logger.warning("car buses not on telemetry: %s", exc)
        table = None
    buses = {CAR_LOGS.get(n, f"bus{n}"): can.Bus(interface="virtual",
                                                   channel=f"hil-car{n}-{tag}",
                                                   preserve_timestamps=True)
             for n in numbers}
    rate_hz = float(ctx.extra.get("car_bus_hz", DEFAULT_LIVE_RATE_HZ))
    return CarTelemetry(ctx.sink, buses, table, rate_hz, origin)


def car_knowledge(params: Any) -> dict[str, float]:
    """What the paper's laws know of the vehicle: the car port's parameters
    (:class:`hil.vehicle.carport.CarPortParams`), as a user would configure them
    (``hil.vehicle.envelope.paper_knowledge``; the car-grade laws get the car's
    actuator envelope, ``hil.vehicle.envelope.law_knowledge``)."""
    from hil.vehicle.envelope import paper_knowledge

    return paper_knowledge(params)


def run_chain(options: RunOptions) -> dict[str, Any]:
    """The chain embedded for the car ``options.car``; returns run.json's content."""
    import can

    from hil.common.clock import MonotonicClock
    from hil.common.process import restore_default_scheduler, set_realtime_priority
    from hil.common.recorder import BusRecorder, log_time_offset
    from hil.runner.options import replace

    refuse_unsupported("chain", options)
    if not options.car:
        raise ValueError("run_chain needs options.car (an opendbc platform)")
    # the car resolved once: the emulator, the port, the car side, the estimator
    # and the law's knowledge of it share it
    resolved = resolved_car(options)
    car = resolved.platform
    setup = prepare(options, car=resolved)
    scenario = setup.scenario
    run_dir = options.run_dir
    run_dir.mkdir(parents=True, exist_ok=True)
    tag = uuid.uuid4().hex[:10]
    link_channel = f"hil-link-{tag}"
    link_buses = [can.Bus(interface="virtual", channel=link_channel, preserve_timestamps=True)
                  for _ in range(3)]
    controller_bus, gateway_bus, link_recorder_bus = link_buses
    profile = resolved.profile
    numbers = sorted({profile.car_bus, profile.adas_bus})
    car_ends: dict[str, dict[int, can.BusABC]] = {"side": {}, "emulator": {}, "recorder": {}}
    for number in numbers:
        for by_number in car_ends.values():
            by_number[number] = can.Bus(interface="virtual",
                                             channel=f"hil-car{number}-{tag}",
                                             preserve_timestamps=True)
    all_buses = link_buses + [b for ends in car_ends.values() for b in ends.values()]
    # faults on both segments: the controller's and the gateway's link bus, the car
    # bus (hil.runner.nodes.node_fault: the same specs and seeds in every engine)
    seed = options.fault_seed
    faulted, injectors = faults.inject(
        {"controller": controller_bus, "gateway": gateway_bus,
         "car": car_ends["side"][profile.car_bus]},
        {role: node_fault(options, role) for role in (CONTROLLER, GATEWAY, CAR)})
    controller_bus, gateway_bus = faulted["controller"], faulted["gateway"]
    car_ends["side"][profile.car_bus] = faulted["car"]
    ctx = RunContext(run_dir, True, {"interface": "virtual", "channel": link_channel},
                     scenario.name, options.controller, setup.trigger_mode, options.time_scale,
                     sink=options.sink, realtime=options.realtime,
                     extra={"car": car, "car_dbc": profile.dbc})
    extra_parts: list[RunPart] = []
    applied = record = car_commands = telemetry = None
    should_stop = options.should_stop or (lambda: False)
    interrupted = False
    try:
        log_offset = log_time_offset()  # every log carries epoch times: start wall time + t
        recorders = [BusRecorder(link_recorder_bus, run_dir / options.log_name,
                                 channel_label="virtual0", time_offset_s=log_offset)]
        recorders += [BusRecorder(bus, run_dir / f"{CAR_LOGS.get(n, f'bus{n}')}.log",
                                  channel_label=f"car{n}", time_offset_s=log_offset)
                      for n, bus in car_ends["recorder"].items()]
        for make_part in options.parts:
            part = make_part(ctx)
            if part is not None:
                extra_parts.append(part)
        node = build_car_emulator(setup, resolved, car_ends["emulator"])
        emulator = node.emulator
        applied = CsvAppliedRecord(run_dir / APPLIED)
        car_commands = CsvCarCommandRecord(run_dir / CAR_COMMANDS)
        gateway = build_gateway(setup, options, gateway_bus, resolved, car_ends["side"], applied)
        side = gateway.car
        # the law knows the car it drives, unless told (hil.runner.setup.law_overrides, from
        # the one resolved car), and the scenario (a governed law re-times it)
        setup.write_law_outputs(run_dir)
        record = TruthRecord(CsvControllerRecord(run_dir), run_dir / TRUTH,
                             lambda: emulator.truth, lambda: side.status().engaged,
                             sink=ctx.sink)
        controller = build_controller(setup, options, controller_bus, record, sink=ctx.sink)
        telemetry = car_telemetry(ctx, resolved, tag, numbers,
                                  lambda: controller.first_sample_now_s)
        step = gateway.config.link.state_period_s
        clock = MonotonicClock(time_scale=options.time_scale) if options.realtime else None
        if clock is None:
            for port in (gateway.port, controller.port):
                port.use_simulated_time()
        if clock is not None:  # paced at wall time: the one loop under the policy asked for
            scheduling = set_realtime_priority(options.rt_priority)

        ins = None if options.ins is None else EmulatedIns(*options.ins, seed=options.fault_seed)

        def before(now: float) -> None:
            if clock is not None:
                clock.sleep_until(now)
            faults.pump(injectors, now)
            node.step(now)
            gateway.step(now)
            if ins is not None and emulator.truth is not None:
                side.pose_fix(now, *ins.fix(emulator.truth))
            sample = side.command_sample()
            car_commands.write(now, sample)
            if telemetry is not None:
                telemetry.cycle(now, sample)

        def after(now: float) -> None:
            for recorder in recorders:
                recorder.poll(now)
            if telemetry is not None:
                telemetry.poll()
            for part in extra_parts:
                part.poll(now)

        # the car's start (CarState valid after ~1 s), the stop sequence, the tail
        plan = StepPlan(step, setup.duration_s, slack_s=10.0,
                        tail_steps=int(round(gateway.config.link.status_period_s / step)) + 5)
        controller.start(0.0)  # the SecOC challenge
        wall_start = time.perf_counter()
        interrupted = run_steps(plan, controller, before, after, should_stop, options.progress)
        wall_s = time.perf_counter() - wall_start
        for recorder in recorders:
            recorder.stop()
        if telemetry is not None:
            telemetry.poll()
        controller.close()
        write_json(run_dir / CONTROLLER_SUMMARY, controller.summary())
        write_json(run_dir / GATEWAY_SUMMARY, gateway.summary())
        write_json(run_dir / CAR_SUMMARY, {"car": car, "emulator": node.status(),
                                           "car_side": side.summary(),
                                           **({"telemetry": telemetry.summary()}
                                              if telemetry is not None else {})})
        write_json(run_dir / RECORDER_SUMMARY, {r.path.name: r.summary() for r in recorders})
        if injectors:
            write_json(run_dir / FAULTS_SUMMARY, faults.summary(seed, injectors))
    finally:
        if options.realtime and options.rt_priority > 0:
            restore_default_scheduler()
        if telemetry is not None:
            telemetry.close()
        stop_parts(extra_parts)
        for stream in (applied, record, car_commands):
            if stream is not None:
                stream.close()
        for _, injector in injectors:
            injector.shutdown()  # also the bus it wraps
        for bus in all_buses:
            bus.shutdown()
    paced = {"scheduling": scheduling, "time_scale": options.time_scale} \
        if options.realtime else {}
    return run_info("chain", f"monotonic ({options.time_scale:g}x)" if options.realtime
                    else "simulated", replace(options), setup, wall_s, interrupted,
                    car=car, bus={"link": link_channel, "car": numbers},
                    log_time_offset_s=log_offset,
                    controller_fault=controller.fault_reason,
                    car_disengages=gateway.car_disengages, **paced,
                    **({"ins": {"sigma_position_m": options.ins[0],
                                "sigma_heading_rad": options.ins[1],
                                "fixes": dict(side.estimator.fixes)}}
                       if options.ins is not None else {}))


def align_truth(run_dir: Path, origin_monotonic_s: float, first_sample_now_s: float,
                time_scale: float) -> int:
    """truth.csv for a chain run of processes: the car emulator's truth
    (car_truth.csv, every 10 ms on its own clock, with the CLOCK_MONOTONIC
    instant of each step) interpolated at the controller's samples. Sample
    t (scenario time) falls at ``origin + (first_sample_now + t) / time_scale``
    on CLOCK_MONOTONIC (the controller's clock; all processes share that
    clock). The estimate a sample carries is 0-10 ms of car time older than
    that instant (the gateway's cycle), so the truth here is aligned to
    within one car cycle. Returns the number of rows written."""
    import numpy as np

    from hil.common.runfolder import CAR_TRUTH, load_samples

    car = load_samples(run_dir, CAR_TRUTH)
    samples = load_samples(run_dir)
    at = origin_monotonic_s + (first_sample_now_s + samples["t_s"]) / time_scale
    mono = car["monotonic_s"]
    if mono.size < 2:
        raise ValueError(f"{CAR_TRUTH} has {mono.size} rows: nothing to align")
    columns = {"t_s": samples["t_s"]}
    for name in TRUTH_COLUMNS[1:]:
        values = np.unwrap(car[name]) if name == "psi_rad" else car[name]
        if name == "car_engaged":  # a state, not a signal: the step's value
            index = np.clip(np.searchsorted(mono, at, side="right") - 1, 0, mono.size - 1)
            columns[name] = values[index]
        else:
            columns[name] = np.interp(at, mono, values)
    with open(run_dir / TRUTH, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(TRUTH_COLUMNS)
        for k in range(samples["t_s"].size):
            writer.writerow([repr(float(columns[name][k])) if name != "car_engaged"
                             else int(columns[name][k]) for name in TRUTH_COLUMNS])
    return int(samples["t_s"].size)

