"""Plant and controller as threads on the ``virtual`` bus, each on its own
:class:`~hil.common.clock.MonotonicClock` with absolute deadlines (1x real
time), the recorder on a ``can.Notifier`` thread: the real-time loops of the
process mode without SocketCAN (python-can's virtual bus is in-process only).
They share one interpreter (GIL), which the timing figures include;
``switch_interval_s`` (``sys.setswitchinterval``, default 0.2 ms instead of
Python's 5 ms) bounds how long one thread can keep the others waiting.
``tuning`` (:class:`hil.common.rttuning.LoopTuning`) are the plant loop's
remedies (gc, mlock, its CPUs); ``controller_cpus`` pins the controller thread."""
from __future__ import annotations

import os
import sys
import time
import uuid
from typing import Any

from hil.common.runfolder import (APPLIED, CONTROLLER_SUMMARY, PLANT_SUMMARY, RECORDER_SUMMARY,
                                  CsvAppliedRecord, CsvControllerRecord, write_json)
from hil.runner.options import RunOptions, refuse_unsupported
from hil.runner.setup import prepare, run_info


def run_threads(options: RunOptions, *, spin_s: float = 0.0,
                switch_interval_s: float | None = 0.0002, tuning: Any = None,
                controller_cpus: tuple[int, ...] | None = None) -> dict[str, Any]:
    import threading

    import can

    from controller_app.loop import ControllerNode
    from controller_app.loop import run_realtime as controller_loop
    from hil.common.clock import MonotonicClock
    from hil.common.process import restore_default_scheduler, set_realtime_priority
    from hil.common.recorder import BusRecorder
    from plant_emulator.loop import PlantNode
    from plant_emulator.loop import run_realtime as plant_loop

    refuse_unsupported("threads", options)
    setup = prepare(options)
    run_dir = options.run_dir
    run_dir.mkdir(parents=True, exist_ok=True)
    setup.write_law_outputs(run_dir)
    channel = f"hil-threads-{uuid.uuid4().hex[:12]}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(3)]
    plant_bus, controller_bus, recorder_bus = buses
    results: dict[str, Any] = {}
    errors: list[BaseException] = []
    stop = threading.Event()
    signalled = options.should_stop or (lambda: False)
    rt_priority = options.rt_priority
    # every thread of the run (recorder, main) under the same policy: a
    # non-real-time thread holding the GIL while preempted would stall the others
    main_scheduling = set_realtime_priority(rt_priority)
    applied = CsvAppliedRecord(run_dir / APPLIED)
    record = CsvControllerRecord(run_dir)
    try:
        recorder = BusRecorder(recorder_bus, run_dir / options.log_name, channel_label=(
            1 if options.log_name.lower().endswith(".blf") else "virtual0"))
        recorder.start_notifier()
        plant = PlantNode(plant_bus, setup.codec, setup.scenario.initial_state,
                          config=setup.plant_config, on_applied=applied)
        controller = ControllerNode(controller_bus, setup.codec, setup.make_law(),
                                    setup.scenario.reference, trigger_mode=setup.trigger_mode,
                                    config=setup.controller_config, record=record,
                                    initial_psi_rad=setup.scenario.initial_state[2],
                                    wall_timestamps=True)

        def plant_main() -> None:
            results["plant_scheduling"] = set_realtime_priority(rt_priority)
            try:
                results["plant"] = plant_loop(plant, MonotonicClock(spin_s=spin_s), stop.is_set,
                                              tuning=tuning)
            except BaseException as exc:  # noqa: BLE001
                errors.append(exc)
                stop.set()

        def controller_main() -> None:
            results["controller_scheduling"] = set_realtime_priority(rt_priority)
            if controller_cpus:
                try:
                    os.sched_setaffinity(0, set(controller_cpus))
                    results["controller_cpus"] = sorted(os.sched_getaffinity(0))
                except OSError as exc:
                    results["controller_cpus"] = f"refused ({exc})"
            try:
                results["controller"] = controller_loop(
                    controller, MonotonicClock(), lambda: stop.is_set() or signalled())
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
        plant_thread.start()
        controller_thread.start()
        deadline = time.monotonic() + setup.duration_s + 30.0
        while controller_thread.is_alive() and time.monotonic() < deadline:
            controller_thread.join(0.05)  # stays responsive to signals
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
    finally:
        stop.set()
        applied.close()
        record.close()
        for bus in buses:
            bus.shutdown()
        if rt_priority > 0:
            restore_default_scheduler()
    return run_info("threads", "monotonic (1x), one per thread", options, setup, wall_s,
                    signalled(), bus={"interface": "virtual", "channel": channel},
                    process_cpu_s=cpu_s, switch_interval_s=switch_interval_s,
                    scheduling={"main+recorder": main_scheduling,
                                "plant": results.get("plant_scheduling"),
                                "controller": results.get("controller_scheduling")},
                    controller_cpus=results.get("controller_cpus"),
                    controller_fault=controller.fault_reason)
