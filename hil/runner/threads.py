"""Plant and controller as threads on the ``virtual`` bus, each on its own
:class:`~hil.common.clock.MonotonicClock` with absolute deadlines (at
``options.time_scale``), the recorder on a ``can.Notifier`` thread: the
node processes' loops (:mod:`hil.common.nodeloop`) without a bus between
processes (python-can's virtual bus is in-process only). They share one
interpreter (GIL), which the timing figures include; ``switch_interval_s``
(``sys.setswitchinterval``, default 0.2 ms instead of Python's 5 ms) bounds
how long one thread can keep the others waiting.

The nodes, their faults and parameters come from the builders every engine
uses (:mod:`hil.runner.nodes`); extra parts (the Zenoh bridge) are polled by
the main thread every 50 ms. The loop remedies (``options.tuning``) are the
plant loop's; the gc policy and mlock act on the whole process, so the
controller's loop leaves them to the plant's (it keeps its freeze and its
CPUs, ``options.controller_cpus``)."""
from __future__ import annotations

import dataclasses
import sys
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
    node_tuning,
    with_fault,
)
from hil.runner.options import RunOptions, refuse_unsupported
from hil.runner.setup import prepare, run_info


def run_threads(options: RunOptions, *, spin_s: float = 0.0,
                switch_interval_s: float | None = 0.0002) -> dict[str, Any]:
    import threading

    import can

    from controller_app.loop import run_realtime as controller_loop
    from hil.common.clock import MonotonicClock
    from hil.common.process import restore_default_scheduler, set_realtime_priority
    from hil.common.recorder import BusRecorder
    from plant_emulator.loop import run_realtime as plant_loop

    refuse_unsupported("threads", options)
    setup = prepare(options)
    run_dir = options.run_dir
    run_dir.mkdir(parents=True, exist_ok=True)
    setup.write_law_outputs(run_dir)
    channel = f"hil-threads-{uuid.uuid4().hex[:12]}"
    bus_config: dict[str, Any] = {"interface": "virtual", "channel": channel}
    buses = [can.Bus(**bus_config) for _ in range(3)]
    plant_clock = MonotonicClock(time_scale=options.time_scale, spin_s=spin_s)
    controller_clock = MonotonicClock(time_scale=options.time_scale)
    plant_bus = with_fault(buses[0], *node_fault(options, PLANT), plant_clock)
    controller_bus = with_fault(buses[1], *node_fault(options, CONTROLLER), controller_clock)
    recorder_bus = buses[2]
    buses = [plant_bus, controller_bus, recorder_bus]  # a wrapper closes what it wraps
    ctx = RunContext(run_dir, True, bus_config, setup.scenario.name, options.controller,
                     setup.trigger_mode, options.time_scale, sink=options.sink, realtime=True)
    results: dict[str, Any] = {}
    errors: list[BaseException] = []
    stop = threading.Event()
    signalled = options.should_stop or (lambda: False)
    plant_tuning = node_tuning(options, PLANT)
    # gc and mlock are the process's: the plant's session holds them
    controller_tuning = dataclasses.replace(node_tuning(options, CONTROLLER), gc="auto",
                                            mlock=False)
    # every thread of the run (recorder, main) under the same policy: a
    # non-real-time thread holding the GIL while preempted would stall the others
    main_scheduling = set_realtime_priority(options.rt_priority)
    applied = CsvAppliedRecord(run_dir / APPLIED)
    record = CsvControllerRecord(run_dir)
    extra_parts: list[RunPart] = []
    try:
        recorder = BusRecorder(recorder_bus, run_dir / options.log_name, channel_label=(
            1 if options.log_name.lower().endswith(".blf") else "virtual0"))
        recorder.start_notifier()
        for make_part in options.parts:
            part = make_part(ctx)
            if part is not None:
                extra_parts.append(part)
        plant = build_plant(setup, options, plant_bus, applied)
        controller = build_controller(setup, options, controller_bus, record, sink=ctx.sink,
                                      realtime=True)

        def plant_main() -> None:
            try:
                results["plant"] = plant_loop(plant, plant_clock, stop.is_set,
                                              tuning=plant_tuning)
            except BaseException as exc:  # noqa: BLE001
                errors.append(exc)
                stop.set()

        def controller_main() -> None:
            try:
                results["controller"] = controller_loop(
                    controller, controller_clock, lambda: stop.is_set() or signalled(),
                    tuning=controller_tuning)
            except BaseException as exc:  # noqa: BLE001
                errors.append(exc)
                stop.set()

        plant_thread = threading.Thread(target=plant_main, name="plant", daemon=True)
        controller_thread = threading.Thread(target=controller_main, name="controller",
                                             daemon=True)
        old_switch = sys.getswitchinterval()
        if switch_interval_s is not None:
            sys.setswitchinterval(switch_interval_s)
        wall_start = time.perf_counter()
        cpu_start = time.process_time()
        parts_clock = MonotonicClock(time_scale=options.time_scale)
        plant_thread.start()
        controller_thread.start()
        deadline = time.monotonic() + setup.duration_s / options.time_scale + 30.0
        while controller_thread.is_alive() and time.monotonic() < deadline:
            controller_thread.join(0.05)  # stays responsive to signals
            for part in extra_parts:
                part.poll(parts_clock.now())
        # the plant sees the stop sequence: one status period, waited on the plant's time
        seen_until = plant.time_s + plant.config.link.status_period_s
        while plant.time_s < seen_until and plant_thread.is_alive() and not errors:
            plant_thread.join(0.01)
        stop.set()
        plant_thread.join(10.0)
        wall_s = time.perf_counter() - wall_start
        cpu_s = time.process_time() - cpu_start
        sys.setswitchinterval(old_switch)
        recorder.stop()
        controller.close()
        if errors:
            raise RuntimeError(f"a node thread failed: {errors[0]!r}") from errors[0]
        write_json(run_dir / CONTROLLER_SUMMARY,
                   {**controller.summary(), "timing": results.get("controller")})
        write_json(run_dir / PLANT_SUMMARY, {**plant.summary(), "timing": results.get("plant")})
        write_json(run_dir / RECORDER_SUMMARY, recorder.summary())
        injectors = [(name, bus) for name, bus in (("plant", plant_bus),
                                                   ("controller", controller_bus))
                     if hasattr(bus, "wrapped")]
        if injectors:
            write_json(run_dir / FAULTS_SUMMARY, {
                "seed": options.fault_seed,
                **{name: injector.summary() for name, injector in injectors}})
    finally:
        stop.set()
        stop_parts(extra_parts)
        applied.close()
        record.close()
        for bus in buses:
            bus.shutdown()
        if options.rt_priority > 0:
            restore_default_scheduler()
    scheduling = {name: (results.get(name) or {}).get("tuning", {}).get("scheduling")
                  for name in ("plant", "controller")}
    return run_info("threads", f"monotonic ({options.time_scale:g}x), one per thread", options,
                    setup, wall_s, signalled(), bus=bus_config, process_cpu_s=cpu_s,
                    switch_interval_s=switch_interval_s,
                    scheduling={"main+recorder": main_scheduling, **scheduling},
                    controller_cpus=(results.get("controller") or {}).get("tuning", {})
                    .get("cpus"),
                    controller_fault=controller.fault_reason)
