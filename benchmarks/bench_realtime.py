"""Real-time benchmark of the HIL loops and of the remedies (a script, not a test).

    .venv/bin/python benchmarks/bench_realtime.py [--duration 20] [--repeat 3]
        [--configs none,gc,prepare,mlock,affinity,fifo,all] [--json out.json]

Runs the round scenario (ET-ACC) at 1x with ``hil.runner.threads.run_threads``:
plant and controller as two threads of ONE process on python-can's
``virtual`` bus, each on its own monotonic clock, the recorder on a
``can.Notifier`` thread (no vcan on this host; the node processes on vcan run
in the test VM). All share the GIL; the figures include that.

Each configuration is one set of the plant loop's remedies
(:class:`hil.common.rttuning.LoopTuning`) and scheduling:

* ``none``: Python's automatic gc, no freeze by the plant, no mlock, any CPU,
  all the work at the deadline, default scheduler;
* ``gc``: ``gc.freeze()`` after warm-up, collections in the slack before the
  deadline (``gc="slack"``); ``prepare``: integration 1 ms before the
  deadline; ``mlock``: ``mlockall``; ``affinity``: plant and controller threads
  on the last CPU; ``fifo``: SCHED_FIFO 50 for both threads;
* ``all``: all of them.

(The controller loop freezes the heap at its own start in every
configuration but ``none``; what the freeze buys is measured apart: a full
collection of this process's heap with and without it.)

The configurations run round-robin, ``--repeat`` rounds, so that each round
sees the same host load; per configuration the medians and ranges over the
rounds, and the ratio to ``none`` of the same round (median and range). Also
measured apart: the plant loop's allocations per state period (plant alone on
a simulated clock).
"""
from __future__ import annotations

import argparse
import gc
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

TARGETS = {"send_error_p99_ms": 0.3, "longest_stall_ms": 10.0, "latency_p99_ms": 1.0}
CONFIGS = ("none", "gc", "prepare", "mlock", "affinity", "fifo", "all")


def tuning_for(name: str):
    from hil.common.rttuning import LoopTuning

    last_cpu = (max(os.sched_getaffinity(0)),)
    base = {"gc": "auto", "freeze": False, "mlock": False, "cpus": None, "prepare_s": 0.0}
    changes = {"none": {}, "gc": {"gc": "slack", "freeze": True}, "prepare": {"prepare_s": 0.001},
               "mlock": {"mlock": True}, "affinity": {"cpus": last_cpu}, "fifo": {},
               "all": {"gc": "slack", "freeze": True, "prepare_s": 0.001, "mlock": True,
                           "cpus": last_cpu}}[name]
    rt_priority = 50 if name in ("fifo", "all") else 0
    controller_cpus = last_cpu if name in ("affinity", "all") else None
    return LoopTuning(**{**base, **changes}), rt_priority, controller_cpus


def run_once(name: str, duration_s: float, state_timeout_s: float) -> dict:
    from hil.runner.options import RunOptions
    from hil.runner.threads import run_threads

    tuning, rt_priority, controller_cpus = tuning_for(name)
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp)
        info = run_threads(RunOptions(scenario="round", controller="et-acc", run_dir=run_dir,
                                      duration_s=duration_s, state_timeout_s=state_timeout_s,
                                      rt_priority=rt_priority, tuning=tuning,
                                      controller_cpus=controller_cpus))
        plant = json.loads((run_dir / "plant_summary.json").read_text())
        controller = json.loads((run_dir / "controller_summary.json").read_text())
    timing = plant["timing"]
    return {
        "config": name, "loadavg": load, "duration_s": duration_s,
        "controller_fault": controller["fault"],
        "send_error_ms": timing["send_error_ms"],
        "longest_stall_ms": timing["max_lateness_ms"],
        "stalls": timing["stalls"], "stall_causes": timing["stall_causes"],
        "overruns": timing["overruns"], "frames": timing["frames"],
        "application_error_ms": plant["command_application"]["error_ms"],
        "application_late": plant["command_application"]["late"],
        "latency_ms": controller["latency_ms"], "bus_latency_ms": controller["bus_latency_ms"],
        "gc": timing["gc"], "thread_counters": timing["thread_counters"],
        "plant_cpu_fraction": timing["cpu_thread_fraction"],
        "process_cpu_fraction": info["process_cpu_s"] / info["wall_s"],
        "tuning": timing["tuning"], "scheduling": info["scheduling"],
    }


def full_collection_pause_ms() -> dict:
    """What gc.freeze() buys: a full collection of this process's heap (the
    whole stack imported, a law built) with and without the freeze."""
    import hil.runner.threads  # noqa: F401 - the heap of a run: everything imported
    from hil.runner.setup import make_law

    make_law("et-acc")
    gc.unfreeze()
    gc.collect()
    objects = len(gc.get_objects())
    samples = {"unfrozen": [], "frozen": []}
    for _ in range(5):
        t = time.perf_counter()
        gc.collect()
        samples["unfrozen"].append((time.perf_counter() - t) * 1e3)
    gc.freeze()
    for _ in range(5):
        t = time.perf_counter()
        gc.collect()
        samples["frozen"].append((time.perf_counter() - t) * 1e3)
    gc.unfreeze()
    return {"objects": objects, **{k: statistics.median(v) for k, v in samples.items()}}


def plant_allocations_per_period(periods: int = 2000) -> dict:
    """Net container allocations (gc generation-0 count) and allocated blocks
    per state period of the plant alone (virtual bus, simulated clock, the
    real-time loop, no controller: supervision goes to the safe state, the
    state frames go out)."""
    import uuid

    import can

    from hil.common.clock import SimulatedClock
    from hil.common.codec import Codec
    from hil.common.rttuning import LoopTuning
    from plant_emulator.loop import PlantNode, run_realtime

    bus = can.Bus(interface="virtual", channel=f"alloc-{uuid.uuid4().hex}",
                  preserve_timestamps=True)
    try:
        node = PlantNode(bus, Codec(), (0.0, 0.0, 0.0, 10.0, 0.0, 0.0))
        run_realtime(node, SimulatedClock(), lambda: False, duration_s=1.0)  # warm-up
        gc.collect()
        enabled = gc.isenabled()
        gc.disable()
        count0, blocks0 = gc.get_count()[0], sys.getallocatedblocks()
        run_realtime(node, SimulatedClock(node.time_s), lambda: False,
                     duration_s=periods * node.config.link.state_period_s,
                     tuning=LoopTuning(gc="auto", freeze=False))
        count1, blocks1 = gc.get_count()[0], sys.getallocatedblocks()
        if enabled:
            gc.enable()
    finally:
        bus.shutdown()
    return {"periods": periods, "gc_gen0_per_period": (count1 - count0) / periods,
            "allocated_blocks_per_period": (blocks1 - blocks0) / periods}


def _med_range(values: list[float]) -> str:
    values = [v for v in values if v == v]
    if not values:
        return "-"
    med = statistics.median(values)
    return f"{med:.3g} [{min(values):.3g}-{max(values):.3g}]" if len(values) > 1 else f"{med:.3g}"


def summarise(runs: list[dict], configs: list[str]) -> list[dict]:
    rounds = max(r["round"] for r in runs) + 1
    by = {(r["round"], r["config"]): r for r in runs}
    rows = []
    for name in configs:
        mine = [r for r in runs if r["config"] == name]

        def ratio(get, name=name):
            out = []
            for k in range(rounds):
                a, b = by.get((k, name)), by.get((k, "none"))
                if a and b and get(b):
                    out.append(get(a) / get(b))
            return out

        def p99(r):
            return r["send_error_ms"]["p99"]

        rows.append({
            "config": name,
            "send_p50": _med_range([r["send_error_ms"]["p50"] for r in mine]),
            "send_p99": _med_range([p99(r) for r in mine]),
            "send_p99_ratio": _med_range(ratio(p99)) if "none" in configs else "-",
            "longest": _med_range([r["longest_stall_ms"] for r in mine]),
            "stalls2": _med_range([r["stalls"][">2ms"] for r in mine]),
            "stalls10": _med_range([r["stalls"][">10ms"] for r in mine]),
            "stalls2_ratio": _med_range(ratio(lambda r: r["stalls"][">2ms"]))
            if "none" in configs else "-",
            "lat_p99": _med_range([r["bus_latency_ms"]["p99"] for r in mine]),
            "lat_user_p99": _med_range([r["latency_ms"]["p99"] for r in mine]),
            "app_max": _med_range([r["application_error_ms"]["max"] for r in mine]),
            "faults": sum(1 for r in mine if r["controller_fault"]),
            "causes": _sum_causes(mine),
            "minflt": _med_range([r["thread_counters"].get("minor_faults", 0) for r in mine]),
        })
    return rows


def _sum_causes(runs: list[dict]) -> str:
    total: dict[str, int] = {}
    for run in runs:
        for cause, n in run["stall_causes"].items():
            total[cause] = total.get(cause, 0) + n
    return ", ".join(f"{k.split(' (')[0]} {v}" for k, v in sorted(total.items())) or "none"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=20.0, help="scenario time per run [s]")
    parser.add_argument("--repeat", type=int, default=3, help="rounds over the configurations")
    parser.add_argument("--configs", default=",".join(CONFIGS),
                        help=f"comma-separated, of {', '.join(CONFIGS)}")
    parser.add_argument("--state-timeout", type=float, default=1.0,
                        help="controller state timeout [s] (long: a stall is measured, not a "
                             "fault that ends the run)")
    parser.add_argument("--json", type=Path, default=None, help="write all results here")
    args = parser.parse_args(argv)
    configs = [c.strip() for c in args.configs.split(",") if c.strip()]
    unknown = [c for c in configs if c not in CONFIGS]
    if unknown or args.repeat < 1 or not args.duration > 0:
        parser.error(f"bad --configs {unknown} / --repeat / --duration")
    from hil.runner.timing import host_load

    host_before = host_load()
    extras = {"full_collection_ms": full_collection_pause_ms(),
              "plant_allocations": plant_allocations_per_period()}
    runs = []
    for k in range(args.repeat):
        for name in configs:
            run = run_once(name, args.duration, args.state_timeout)
            run["round"] = k
            runs.append(run)
            print(f"  round {k} {name:9s} send p99 {run['send_error_ms']['p99']:8.3f} ms, "
                  f"longest {run['longest_stall_ms']:8.2f} ms, stalls >2/>10 ms "
                  f"{run['stalls']['>2ms']}/{run['stalls']['>10ms']}, latency p99 "
                  f"{run['bus_latency_ms']['p99']:.3f} ms, load {run['loadavg']:.1f}",
                  file=sys.stderr, flush=True)
    host_after = host_load()
    rows = summarise(runs, configs)
    print(f"bench_realtime: round, ET-ACC, {args.duration:g} s per run at 1x, threads on the "
          f"virtual bus, {args.repeat} round(s) of {len(configs)} configurations; host "
          f"{os.cpu_count()} CPUs, load average {host_before['loadavg_1min']:.1f} before / "
          f"{host_after['loadavg_1min']:.1f} after, idle {host_before['idle_fraction']:.0%} / "
          f"{host_after['idle_fraction']:.0%}. Medians [range] over the rounds; ratios to "
          "'none' of the same round.")
    header = ("config", "send p50 ms", "send p99 ms", "p99 / none", "longest ms",
              "stalls >2 ms", ">2 ms / none", ">10 ms", "latency p99 ms (bus ts)",
              "latency p99 ms (recv)", "appl. err max ms", "faults", "minor faults")
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for r in rows:
        print("| " + " | ".join(str(r[k]) for k in (
            "config", "send_p50", "send_p99", "send_p99_ratio", "longest", "stalls2",
            "stalls2_ratio", "stalls10", "lat_p99", "lat_user_p99", "app_max", "faults",
            "minflt")) + " |")
    print("stall causes per configuration (all rounds): " + "; ".join(
        f"{r['config']}: {r['causes']}" for r in rows))
    fc, alloc = extras["full_collection_ms"], extras["plant_allocations"]
    print(f"full collection of this heap ({fc['objects']} objects): {fc['unfrozen']:.2f} ms "
          f"unfrozen, {fc['frozen']:.3f} ms after gc.freeze()")
    print(f"plant loop alone: {alloc['gc_gen0_per_period']:.0f} net container allocations "
          f"(gc gen-0 count) and {alloc['allocated_blocks_per_period']:.1f} allocated blocks "
          f"per state period (10 ms); targets: send p99 < {TARGETS['send_error_p99_ms']} ms, "
          f"no stall > {TARGETS['longest_stall_ms']} ms, latency p99 < "
          f"{TARGETS['latency_p99_ms']} ms")
    if args.json:
        args.json.write_text(json.dumps({"runs": runs, "rows": rows, "extras": extras,
                                         "targets": TARGETS,
                                         "host": [host_before, host_after]}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
