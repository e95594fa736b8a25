"""Real-time benchmark of the HIL loops (a script, not a test).

    .venv/bin/python benchmarks/bench_realtime.py [--duration 50] [--json out.json]

Runs the 50 s round scenario at 1x real time with ``runner.threads.run_threads``:
plant (RK4 at 1 kHz on absolute deadlines) and controller (ET-ACC) as two
threads of ONE process, each on its own monotonic clock, on python-can's
``virtual`` bus (no vcan on this host; the virtual bus is in-process only),
plus the recorder on a ``can.Notifier`` thread. All three share the GIL; the
figures include that. The separate-process version of the same loops runs
on SocketCAN in the test VM (issue 4).

Reports, next to the targets of issue 3 item 8:
* controller latency from state-frame reception to command transmission:
  ``latency`` = recv() returned -> last command's send() returned (user space);
  ``bus latency`` = the frame's bus timestamp (the virtual bus stamps it when
  the plant sends it) -> send() returned: includes the wake-up of the thread;
* plant loop period (p50/p99/max), |period - 1 ms| p99, lateness, overruns
  (a cycle starting more than one period after its deadline), resyncs;
* CPU use of each thread (thread_time / wall) and of the whole process.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path

TARGETS = {"latency_p99_ms": 1.0, "period_error_p99_ms": 0.3, "max_overrun_periods": 1.0}


def run_once(duration_s: float, switch_interval_s: float | None, spin_us: float,
             state_timeout_s: float | None = None, rt_priority: int = 0) -> dict:
    from runner.options import RunOptions
    from runner.threads import run_threads

    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp)
        info = run_threads(RunOptions(scenario="round", controller="et-acc", run_dir=run_dir,
                                      duration_s=duration_s, state_timeout_s=state_timeout_s,
                                      rt_priority=rt_priority),
                           switch_interval_s=switch_interval_s, spin_s=spin_us * 1e-6)
        plant = json.loads((run_dir / "plant_summary.json").read_text())
        controller = json.loads((run_dir / "controller_summary.json").read_text())
    timing = plant["timing"]
    wall = info["wall_s"]
    plant_cpu = timing["cpu_thread_s"]
    controller_cpu = controller["timing"]["cpu_s"]
    return {
        "duration_s": duration_s,
        "controller_fault": controller["fault"],
        "triggers": controller["triggers"],
        "latency_ms": controller["latency_ms"],
        "bus_latency_ms": controller["bus_latency_ms"],
        "compute_ms": controller["compute_ms"],
        "plant_period_ms": timing["period_ms"],
        "plant_period_error_ms": timing["period_error_ms"],
        "plant_lateness_ms": timing["lateness_ms"],
        "plant_overruns": timing["overruns"],
        "plant_cycles": timing["cycles"],
        "plant_max_lateness_periods": timing["max_lateness_ms"] / timing["period_nominal_ms"],
        "plant_resyncs": timing["resyncs"],
        "cpu_fraction": {
            "plant_thread": plant_cpu / wall,
            "controller_thread": controller_cpu / wall,
            "recorder_and_rest": max(info["process_cpu_s"] - plant_cpu - controller_cpu, 0) / wall,
            "process": info["process_cpu_s"] / wall,
        },
        "switch_interval_s": switch_interval_s,
        "spin_us": spin_us,
        "scheduling": info["scheduling"],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=50.0, help="scenario time [s]")
    parser.add_argument("--repeat", type=int, default=1, help="runs (medians are printed)")
    parser.add_argument("--switch-interval", type=float, default=0.0002,
                        help="sys.setswitchinterval during the run [s] (Python's default 0.005)")
    parser.add_argument("--spin-us", type=float, default=0.0,
                        help="plant: busy-wait the last N µs before each deadline")
    parser.add_argument("--state-timeout", type=float, default=None,
                        help="controller state timeout [s] (default: the product's 0.05 s; a "
                             "longer one keeps a run going through stalls of a loaded host)")
    parser.add_argument("--rt-priority", type=int, default=0,
                        help="plant and controller threads under SCHED_FIFO at this priority "
                             "(needs root; 0 = default scheduler)")
    parser.add_argument("--json", type=Path, default=None, help="write all results here")
    args = parser.parse_args(argv)
    import os

    load_before = os.getloadavg()
    runs = [run_once(args.duration, args.switch_interval, args.spin_us, args.state_timeout,
                     args.rt_priority) for _ in range(args.repeat)]
    load_after = os.getloadavg()

    def med(path: tuple[str, ...]) -> float:
        values = []
        for run in runs:
            value = run
            for key in path:
                value = value[key]
            values.append(float(value))
        return statistics.median(values)

    lat99 = med(("latency_ms", "p99"))
    err99 = med(("plant_period_error_ms", "p99"))
    worst = med(("plant_max_lateness_periods",))
    print(f"bench_realtime: round, ET-ACC, {args.duration:.0f} s at 1x, plant + controller "
          f"threads on the virtual bus, switch interval {args.switch_interval} s, "
          f"{args.repeat} run(s), medians; host load average {load_before[0]:.1f} before, "
          f"{load_after[0]:.1f} after (2 cores); scheduling {runs[0]['scheduling']}")
    print(f"  controller latency rx->tx   p50 {med(('latency_ms', 'p50')):.3f}  p99 {lat99:.3f}"
          f"  max {med(('latency_ms', 'max')):.3f} ms   (target p99 < "
          f"{TARGETS['latency_p99_ms']} ms: {'met' if lat99 < TARGETS['latency_p99_ms'] else 'NOT met'})")
    print(f"  bus timestamp->tx           p50 {med(('bus_latency_ms', 'p50')):.3f}  p99 "
          f"{med(('bus_latency_ms', 'p99')):.3f}  max {med(('bus_latency_ms', 'max')):.3f} ms")
    print(f"  plant period                p50 {med(('plant_period_ms', 'p50')):.3f}  p99 "
          f"{med(('plant_period_ms', 'p99')):.3f}  max {med(('plant_period_ms', 'max')):.3f} ms")
    print(f"  plant |period error|        p99 {err99:.3f} ms   (target < "
          f"{TARGETS['period_error_p99_ms']} ms: "
          f"{'met' if err99 < TARGETS['period_error_p99_ms'] else 'NOT met'})")
    print(f"  plant overruns {med(('plant_overruns',)):.0f} of {med(('plant_cycles',)):.0f} "
          f"cycles, worst lateness {worst:.2f} periods (target: no overrun longer than one "
          f"period: {'met' if worst <= TARGETS['max_overrun_periods'] else 'NOT met'}), "
          f"resyncs {med(('plant_resyncs',)):.0f}")
    print("  CPU (thread time / wall): plant {:.1%}, controller {:.1%}, recorder+rest {:.1%}, "
          "process {:.1%}".format(*(med(("cpu_fraction", k)) for k in (
              "plant_thread", "controller_thread", "recorder_and_rest", "process"))))
    faults = [run["controller_fault"] for run in runs if run["controller_fault"]]
    if faults:
        print(f"  controller faults: {faults}")
    if args.json:
        args.json.write_text(json.dumps({"runs": runs, "targets": TARGETS,
                                         "loadavg": [load_before, load_after]}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
