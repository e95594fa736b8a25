"""The embedded run: plant, controller and recorder on one ``virtual`` channel,
stepped in that order every plant step (1 ms) on one clock.

The controller answers a state sample within the same step, so the command
computed from x(t_k) acts from t_k on, as offline (``transport_delay`` delays
it by one plant step, as in the process loop). The clock is a
:class:`~hil.common.clock.SimulatedClock` (default, as fast as the CPU allows)
or, with ``realtime``, a :class:`~hil.common.clock.MonotonicClock` (1x).
"""
from __future__ import annotations

import time
import uuid
from typing import Any

from hil.common.runfolder import (
    APPLIED,
    CONTROLLER_SUMMARY,
    FAULTS_SUMMARY,
    PLANT_SUMMARY,
    RECORDER_SUMMARY,
    CsvAppliedRecord,
    CsvControllerRecord,
    write_json,
)
from hil.common.runparts import RunContext, RunPart, stop_parts
from hil.runner.nodes import (
    CONTROLLER,
    PLANT,
    build_controller,
    build_plant,
    node_fault,
    with_fault,
)
from hil.runner.options import RunOptions, refuse_unsupported
from hil.runner.setup import prepare, run_info
from hil.runner.stepping import StepPlan, run_steps


def run_embedded(options: RunOptions) -> dict[str, Any]:
    """Run, write the nodes' files into ``options.run_dir``; returns the run info."""
    import can

    from hil.common.clock import MonotonicClock, SimulatedClock
    from hil.common.process import restore_default_scheduler, set_realtime_priority
    from hil.common.recorder import BusRecorder, log_time_offset

    refuse_unsupported("embedded", options)
    setup = prepare(options)
    run_dir = options.run_dir
    run_dir.mkdir(parents=True, exist_ok=True)
    setup.write_law_outputs(run_dir)
    channel = f"hil-run-{uuid.uuid4().hex[:12]}"  # private: concurrent runs do not mix
    bus_config = {"interface": "virtual", "channel": channel}
    ctx = RunContext(run_dir, True, bus_config, setup.scenario.name, options.controller,
                     setup.trigger_mode, options.time_scale, sink=options.sink,
                     realtime=options.realtime)
    buses = [can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
             for _ in range(3)]
    plant_bus, controller_bus, recorder_bus = buses
    # fault injection: the node's bus through the wrapper, pumped every step (the
    # time is this loop's)
    plant_bus = with_fault(plant_bus, *node_fault(options, PLANT), None)
    controller_bus = with_fault(controller_bus, *node_fault(options, CONTROLLER), None)
    injectors = [(name, bus) for name, bus in (("plant", plant_bus),
                                               ("controller", controller_bus))
                 if hasattr(bus, "wrapped")]
    buses = [plant_bus, controller_bus, recorder_bus]  # a wrapper closes what it wraps
    extra_parts: list[RunPart] = []
    applied = record = None
    should_stop = options.should_stop or (lambda: False)
    interrupted = False
    try:
        # the private channel name means nothing outside the run: label the log "virtual0"
        # (candump/ASC text) or channel 1 (BLF numbers its channels)
        label: str | int = 1 if options.log_name.lower().endswith(".blf") else "virtual0"
        log_offset = log_time_offset()  # the log carries epoch times: start wall time + t
        recorder = BusRecorder(recorder_bus, run_dir / options.log_name, channel_label=label,
                               time_offset_s=log_offset)
        for make_part in options.parts:
            part = make_part(ctx)
            if part is not None:
                extra_parts.append(part)
        applied = CsvAppliedRecord(run_dir / APPLIED)
        record = CsvControllerRecord(run_dir)
        plant = build_plant(setup, options, plant_bus, applied)
        controller = build_controller(setup, options, controller_bus, record, sink=ctx.sink)
        clock = MonotonicClock(time_scale=options.time_scale) if options.realtime \
            else SimulatedClock()
        if not options.realtime:
            for port in (plant.port, controller.port):
                port.use_simulated_time()
        if options.realtime:  # the one loop of this run under the policy asked for
            scheduling = set_realtime_priority(options.rt_priority)
        step = plant.config.step_s

        def before(now: float) -> None:
            if options.realtime:
                clock.sleep_until(now)
            for _, injector in injectors:
                injector.pump(now)
            plant.begin_step(now)

        def after(now: float) -> None:
            plant.end_step(now, receive=not options.transport_delay)
            recorder.poll(now)
            for part in extra_parts:
                part.poll(now)

        # the controller's stop sequence and the plant seeing it: a little past the end
        plan = StepPlan(step, setup.duration_s, slack_s=2.0,
                        tail_steps=int(round(plant.config.link.status_period_s / step)),
                        interrupt_budget_s=controller.config.linger_s + 1.0)
        controller.start(0.0)  # the SecOC challenge, before the plant's first sample
        wall_start = time.perf_counter()
        interrupted = run_steps(plan, controller, before, after, should_stop, options.progress)
        wall_s = time.perf_counter() - wall_start
        recorder.stop()
        controller.close()
        write_json(run_dir / CONTROLLER_SUMMARY, controller.summary())
        write_json(run_dir / PLANT_SUMMARY, {
            **plant.summary(),
            "timing": {"clock": "monotonic"} if options.realtime else {"clock": "simulated"}})
        write_json(run_dir / RECORDER_SUMMARY, recorder.summary())
        if injectors:
            write_json(run_dir / FAULTS_SUMMARY, {
                "seed": options.fault_seed,
                **{name: injector.summary() for name, injector in injectors}})
    finally:
        if options.realtime and options.rt_priority > 0:
            restore_default_scheduler()
        stop_parts(extra_parts)
        for stream in (applied, record):
            if stream is not None:
                stream.close()
        for bus in buses:
            bus.shutdown()
    if options.realtime:
        extra_info = {"scheduling": scheduling, "time_scale": options.time_scale}
    else:
        extra_info = {}
    return run_info("embedded", f"monotonic ({options.time_scale:g}x)" if options.realtime
                    else "simulated", options,
                    setup, wall_s, interrupted, bus=bus_config, plant_steps=plant.step_index,
                    transport_delay_steps=1 if options.transport_delay else 0,
                    log_time_offset_s=log_offset,
                    controller_fault=controller.fault_reason, **extra_info)
