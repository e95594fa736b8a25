"""Benchmark of ``hil sweep`` (a script, not a test; timings are noisy).

    .venv/bin/python benchmarks/bench_sweep.py [--runs 24] [--rounds 3] [--workers 2]
                                               [--json runs/bench_sweep.json]

Prints and writes as JSON:
  * runs/s of 50 s ET-ACC round runs (one sweep task each: closed loop,
    indices, exact command bits) in this process, and on a local Dask cluster
    of --workers processes on 127.0.0.1, measured alternately in --rounds
    rounds (so both see the same load); the parallel efficiency
    (cluster runs/s) / (workers × serial runs/s) per round, median and range
    (issue 13 target: >= 90 % on 2 cores). Workers are warmed up first (their
    imports and the numba cache load are timed separately: a one-off cost
    per worker process);
  * the profile of one run: cProfile's top functions by own time, the same
    grouped by part (law, plant, reference, simulator loop, indices, bits),
    and, un-instrumented, the closed loop without a law and the law alone on
    the recorded inputs, in CPU seconds (where the 0.13-0.17 s go).
The load average of the machine is recorded at the start and the end: the
figures mean little on a loaded host.
"""
from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import platform
import pstats
import statistics
import sys
import time
from pathlib import Path


from controller_app.law import make_controller
from controller_app.law.reference import get_scenario
from controller_app.law.types import ControlOutput, Measurement, Reference
from hil.simulation.simulator import simulate
from hil.sweep.execute import dask_client
from hil.sweep.runner import code_version, run_one
from hil.sweep.spec import expand, parse_spec


def bench_tasks(n: int, duration_s: float | None = None) -> list:
    """n distinct 50 s ET-ACC round runs: one point, n ψ(0) perturbations."""
    raw = {"name": "bench", "scenarios": ["round"], "controllers": ["et-acc"],
           "perturbations": n}
    if duration_s is not None:
        raw["duration_s"] = duration_s
    return [r.task for r in expand(parse_spec(raw), code_version())]


def timed_run(task) -> dict:
    """run_one plus the CPU seconds of the process that ran it (the load of
    other processes on a shared machine does not count in them)."""
    start = time.process_time()
    row = run_one(task)
    row["cpu_s"] = time.process_time() - start
    return row


def serial_rate(tasks: list) -> tuple[float, list[dict], float]:
    """(runs/s wall, rows, CPU s of this process)."""
    start, cpu = time.perf_counter(), time.process_time()
    rows = [timed_run(t) for t in tasks]
    return len(tasks) / (time.perf_counter() - start), rows, time.process_time() - cpu


def _warm_up() -> float:
    """On a worker: import and JIT-load what a run needs; returns seconds."""
    start = time.perf_counter()
    run_one(bench_tasks(1, duration_s=6.0)[0])
    return time.perf_counter() - start


def cluster_rate(client, tasks: list) -> tuple[float, list[dict], float]:
    """(runs/s wall, rows, CPU s of this process: client and scheduler)."""
    from distributed import wait

    start, cpu = time.perf_counter(), time.process_time()
    futures = [client.submit(timed_run, t, key=f"bench-{t.key}-{time.monotonic_ns()}",
                             pure=False) for t in tasks]
    wait(futures)
    elapsed = time.perf_counter() - start
    rows = [f.result() for f in futures]
    for f in futures:
        f.release()
    return len(tasks) / elapsed, rows, time.process_time() - cpu


# ----------------------------------------------------------------------------- profile
PARTS = (("law", ("controller_app/law/",)), ("plant", ("plant_emulator/",)),
         ("reference", ("law/reference.py",)), ("simulator loop", ("hil/simulation/simulator.py",)),
         ("indices", ("hil/simulation/metrics.py",)), ("bits", ("hil/sweep/busbits.py", "hil/busload/",
                                                           "hil/common/")))


def _part(filename: str) -> str:
    name = filename.replace("\\", "/")
    for part, needles in (PARTS[2], *PARTS[:2], *PARTS[3:]):  # reference before law
        if any(n in name for n in needles):
            return part
    return "builtins / numpy / other"


def profile_one_run(top: int) -> dict:
    task = bench_tasks(1)[0]
    run_one(task)  # warm: imports, JIT, DBC
    profiler = cProfile.Profile()
    start = time.perf_counter()
    profiler.enable()
    row = run_one(task)
    profiler.disable()
    wall = time.perf_counter() - start
    stats = pstats.Stats(profiler)
    total = sum(v[2] for v in stats.stats.values())  # own time of every function
    by_part: dict[str, float] = {}
    functions = []
    for (filename, line, name), (_, ncalls, tottime, cumtime, _) in stats.stats.items():
        by_part[_part(filename)] = by_part.get(_part(filename), 0.0) + tottime
        functions.append({"function": f"{Path(filename).name}:{line}({name})"
                          if filename != "~" else name,
                          "calls": ncalls, "own_s": tottime, "cum_s": cumtime,
                          "own_share": tottime / total})
    functions.sort(key=lambda f: -f["own_s"])
    text = io.StringIO()
    pstats.Stats(profiler, stream=text).sort_stats("tottime").print_stats(top)
    return {"wall_under_profiler_s": wall, "ct_s_under_profiler": row["ct_s"],
            "own_time_total_s": total,
            "by_part_share": {k: v / total for k, v in sorted(by_part.items(),
                                                              key=lambda kv: -kv[1])},
            "top_functions": functions[:top]}


class _HeldLaw:
    """Constant commands, never transmitting: the loop's cost without a law."""

    def step(self, t_s, measurement, reference):
        return ControlOutput(850.0, 0.067, False, False, {})


def _cpu(fn) -> float:
    start = time.process_time()
    fn()
    return time.process_time() - start


def decomposition(repeats: int) -> dict:
    """CPU seconds (insensitive to the other processes), medians of
    ``repeats``: a full run, the loop with a trivial law, the law alone on the
    recorded inputs of a run, one sweep task (run + indices + exact bits)."""
    scenario = get_scenario("round")
    recorded = simulate(make_controller("et-acc"), scenario)
    inputs = [(float(t), Measurement(*x), Reference(*r))
              for t, x, r in zip(recorded.t_s, recorded.state, recorded.reference)]
    task = bench_tasks(1)[0]

    def law_alone() -> None:
        step = make_controller("et-acc").step
        for t, m, r in inputs:
            step(t, m, r)

    med = statistics.median
    full = [_cpu(lambda: simulate(make_controller("et-acc"), scenario)) for _ in range(repeats)]
    loop = [_cpu(lambda: simulate(_HeldLaw(), scenario)) for _ in range(repeats)]
    law = [_cpu(law_alone) for _ in range(repeats)]
    sweep_task = [_cpu(lambda: run_one(task)) for _ in range(repeats)]
    return {"unit": "CPU s", "run_s": med(full), "run_s_range": [min(full), max(full)],
            "loop_without_law_s": med(loop), "law_alone_s": med(law),
            "law_step_us": med(law) / len(inputs) * 1e6, "sweep_task_s": med(sweep_task),
            "indices_and_bits_s": med(sweep_task) - med(full), "repeats": repeats}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--runs", type=int, default=24, help="runs per measurement")
    parser.add_argument("--rounds", type=int, default=3, help="serial/cluster alternations")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--top", type=int, default=15, help="functions in the profile")
    parser.add_argument("--repeats", type=int, default=5, help="repeats of the decomposition")
    parser.add_argument("--json", type=Path, default=Path("runs/bench_sweep.json"))
    args = parser.parse_args(argv)

    report: dict = {"python": sys.version.split()[0], "machine": platform.machine(),
                    "cpus": os.cpu_count(), "loadavg_start": os.getloadavg(),
                    "runs": args.runs, "workers": args.workers}
    tasks = bench_tasks(args.runs)
    run_one(tasks[0])  # this process warm (imports, JIT, DBC)
    rounds = []
    with dask_client(workers=args.workers) as client:
        start = time.perf_counter()
        warm = client.run(_warm_up)
        report["worker_warm_up_s"] = {"per_worker": sorted(warm.values()),
                                      "wall": time.perf_counter() - start}
        for i in range(args.rounds):
            serial, serial_rows, serial_cpu = serial_rate(tasks)
            cluster, cluster_rows, client_cpu = cluster_rate(client, tasks)
            timing = ("ct_s", "wall_s", "worker", "cpu_s")
            same = all({k: v for k, v in a.items() if k not in timing}
                       == {k: v for k, v in b.items() if k not in timing}
                       for a, b in zip(serial_rows, cluster_rows))
            worker_cpu = sum(r["cpu_s"] for r in cluster_rows)
            rounds.append({"serial_runs_per_s": serial, "cluster_runs_per_s": cluster,
                           "efficiency": cluster / (args.workers * serial),
                           # CPU per run, serial vs on the cluster (workers + client/scheduler):
                           # the cluster's own overhead, whatever the other processes do
                           "serial_cpu_s_per_run": serial_cpu / len(tasks),
                           "cluster_cpu_s_per_run": (worker_cpu + client_cpu) / len(tasks),
                           "cpu_efficiency": serial_cpu / (worker_cpu + client_cpu),
                           "serial_median_ct_s": statistics.median(r["ct_s"] for r in serial_rows),
                           "cluster_median_ct_s": statistics.median(r["ct_s"] for r in cluster_rows),
                           "same_results": same, "loadavg": os.getloadavg()})
            r = rounds[-1]
            print(f"round {i + 1}: serial {serial:.2f} runs/s, cluster {cluster:.2f} runs/s, "
                  f"efficiency {100 * r['efficiency']:.0f} % (CPU per run {r['serial_cpu_s_per_run']:.3f}"
                  f" s serial, {r['cluster_cpu_s_per_run']:.3f} s on the cluster: "
                  f"{100 * r['cpu_efficiency']:.0f} %), load {r['loadavg'][0]:.1f}, "
                  f"results identical: {same}", flush=True)
    report["rounds"] = rounds
    eff = [r["efficiency"] for r in rounds]
    report["efficiency_median"] = statistics.median(eff)
    report["efficiency_range"] = [min(eff), max(eff)]
    cpu_eff = [r["cpu_efficiency"] for r in rounds]
    report["cpu_efficiency_median"] = statistics.median(cpu_eff)
    report["cpu_efficiency_range"] = [min(cpu_eff), max(cpu_eff)]
    report["serial_cpu_s_per_run_median"] = statistics.median(r["serial_cpu_s_per_run"] for r in rounds)
    report["serial_runs_per_s_median"] = statistics.median(r["serial_runs_per_s"] for r in rounds)
    report["cluster_runs_per_s_median"] = statistics.median(r["cluster_runs_per_s"] for r in rounds)
    report["decomposition"] = decomposition(args.repeats)
    report["profile"] = profile_one_run(args.top)
    report["loadavg_end"] = os.getloadavg()

    d = report["decomposition"]
    print(f"\n50 s ET-ACC round runs, {args.runs} per measurement, {args.rounds} rounds, "
          f"load {report['loadavg_start'][0]:.1f} -> {report['loadavg_end'][0]:.1f}")
    print(f"serial   {report['serial_runs_per_s_median']:.2f} runs/s (median)")
    print(f"cluster  {report['cluster_runs_per_s_median']:.2f} runs/s on {args.workers} workers "
          f"(median); worker warm-up {max(report['worker_warm_up_s']['per_worker']):.1f} s once")
    print(f"parallel efficiency {100 * report['efficiency_median']:.0f} % "
          f"[{100 * min(eff):.0f}, {100 * max(eff):.0f}] (target >= 90 %; wall clock, with the "
          "machine's other load)")
    print(f"CPU per run: serial {report['serial_cpu_s_per_run_median']:.3f} s; cluster overhead: CPU "
          f"efficiency {100 * report['cpu_efficiency_median']:.0f} % "
          f"[{100 * min(cpu_eff):.0f}, {100 * max(cpu_eff):.0f}]")
    print(f"\none run, un-instrumented, CPU s (medians of {args.repeats}): closed loop "
          f"{d['run_s']:.3f} s; loop with a trivial law {d['loop_without_law_s']:.3f} s; the law "
          f"alone {d['law_alone_s']:.3f} s ({d['law_step_us']:.1f} µs/step); sweep task "
          f"{d['sweep_task_s']:.3f} s (indices + exact bits + set-up "
          f"{d['indices_and_bits_s']:.3f} s)")
    p = report["profile"]
    print(f"cProfile of one sweep task (own time {p['own_time_total_s']:.2f} s under the "
          "profiler), by part:")
    for part, share in p["by_part_share"].items():
        print(f"  {part:26s} {100 * share:5.1f} %")
    print("top functions by own time:")
    for f in p["top_functions"]:
        print(f"  {100 * f['own_share']:5.1f} %  {f['calls']:>7d}  {f['function']}")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
