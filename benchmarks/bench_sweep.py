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
    the recorded inputs (where the 0.13-0.17 s go).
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

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench_core, next to this script

from controller_app.law import make_controller
from controller_app.law.reference import get_scenario
from simulation.simulator import simulate
from sweep.execute import dask_client
from sweep.runner import code_version, run_one
from sweep.spec import expand, parse_spec


def bench_tasks(n: int, duration_s: float | None = None) -> list:
    """n distinct 50 s ET-ACC round runs: one point, n ψ(0) perturbations."""
    raw = {"name": "bench", "scenarios": ["round"], "controllers": ["et-acc"],
           "perturbations": n}
    if duration_s is not None:
        raw["duration_s"] = duration_s
    return [r.task for r in expand(parse_spec(raw), code_version())]


def serial_rate(tasks: list) -> tuple[float, list[dict]]:
    start = time.perf_counter()
    rows = [run_one(t) for t in tasks]
    return len(tasks) / (time.perf_counter() - start), rows


def _warm_up() -> float:
    """On a worker: import and JIT-load what a run needs; returns seconds."""
    start = time.perf_counter()
    run_one(bench_tasks(1, duration_s=6.0)[0])
    return time.perf_counter() - start


def cluster_rate(client, tasks: list) -> tuple[float, list[dict]]:
    from distributed import wait

    start = time.perf_counter()
    futures = [client.submit(run_one, t, key=f"bench-{t.key}-{time.monotonic_ns()}", pure=False)
               for t in tasks]
    wait(futures)
    elapsed = time.perf_counter() - start
    rows = [f.result() for f in futures]
    for f in futures:
        f.release()
    return len(tasks) / elapsed, rows


# ----------------------------------------------------------------------------- profile
PARTS = (("law", ("controller_app/law/",)), ("plant", ("plant_emulator/",)),
         ("reference", ("law/reference.py",)), ("simulator loop", ("simulation/simulator.py",)),
         ("indices", ("simulation/metrics.py",)), ("bits", ("sweep/busbits.py", "busload/",
                                                           "hil_common/")))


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


def decomposition(repeats: int) -> dict:
    """Un-instrumented, medians of ``repeats``: a full run, the loop without a
    law and one law step (both from bench_core), one sweep task (run +
    indices + exact bits)."""
    from bench_core import controller_step_us, loop_without_law_s

    scenario = get_scenario("round")
    full = [simulate(make_controller("et-acc"), scenario).ct_s for _ in range(repeats)]
    task = bench_tasks(1)[0]
    task_s = [run_one(task)["wall_s"] for _ in range(repeats)]
    step_us = controller_step_us("et-acc", repeats)
    n_steps = round(scenario.duration_s / 0.01)
    med = statistics.median
    return {"run_ct_s": med(full), "run_ct_s_range": [min(full), max(full)],
            "loop_without_law_s": loop_without_law_s(repeats),
            "law_step_us": step_us, "law_alone_s": step_us * n_steps * 1e-6,
            "sweep_task_wall_s": med(task_s),
            "indices_and_bits_s": med(task_s) - med(full), "repeats": repeats}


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
            serial, serial_rows = serial_rate(tasks)
            cluster, cluster_rows = cluster_rate(client, tasks)
            same = all({k: v for k, v in a.items() if k not in ("ct_s", "wall_s", "worker")}
                       == {k: v for k, v in b.items() if k not in ("ct_s", "wall_s", "worker")}
                       for a, b in zip(serial_rows, cluster_rows))
            rounds.append({"serial_runs_per_s": serial, "cluster_runs_per_s": cluster,
                           "efficiency": cluster / (args.workers * serial),
                           "serial_median_ct_s": statistics.median(r["ct_s"] for r in serial_rows),
                           "cluster_median_ct_s": statistics.median(r["ct_s"] for r in cluster_rows),
                           "same_results": same, "loadavg": os.getloadavg()})
            print(f"round {i + 1}: serial {serial:.2f} runs/s, cluster {cluster:.2f} runs/s, "
                  f"efficiency {100 * rounds[-1]['efficiency']:.0f} %, results identical: {same}",
                  flush=True)
    report["rounds"] = rounds
    eff = [r["efficiency"] for r in rounds]
    report["efficiency_median"] = statistics.median(eff)
    report["efficiency_range"] = [min(eff), max(eff)]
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
          f"[{100 * min(eff):.0f}, {100 * max(eff):.0f}] (target >= 90 %)")
    print(f"\none run, un-instrumented (medians of {args.repeats}): closed loop {d['run_ct_s']:.3f} s"
          f" = loop without a law {d['loop_without_law_s']:.3f} s + law "
          f"{d['law_alone_s']:.3f} s ({d['law_step_us']:.1f} µs/step); sweep task "
          f"{d['sweep_task_wall_s']:.3f} s (indices + exact bits + set-up "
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
