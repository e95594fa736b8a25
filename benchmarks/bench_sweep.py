"""Benchmark of ``hil sweep`` (a script, not a test; timings are noisy).

    .venv/bin/python benchmarks/bench_sweep.py [--runs 200] [--rounds 3] [--workers 2]
                                               [--batch N] [--json runs/bench_sweep.json]

``--runs`` distinct 50 s ET-ACC round runs (one point, ψ(0) perturbations;
each run: the closed loop with the compiled law, the indices, the exact
command bits) through the sweep's own execution paths, alternately in this
process (``run_serial``) and on a local Dask cluster of ``--workers``
processes on 127.0.0.1 (``run_dask``: batches, warmed workers), ``--rounds``
times so both see the same load, each writing its Parquet journal to a
temporary folder. Per round:

* **CPU-seconds efficiency** (the primary figure on a shared machine):
  serial CPU (this thread: the runs and the journal) / cluster CPU, with the
  cluster's CPU = every worker process's CPU over the measurement
  (``getrusage`` in the worker: tasks, messages, heartbeats) + this whole
  process's (client, scheduler and nannies of the local cluster, the
  journal). 100 % = the cluster costs nothing beyond the runs; two runs
  sharing the two cores' caches (and other jobs) also show here.
* **wall-clock efficiency**: cluster runs/s / (workers × serial runs/s)
  (issue 23 target >= 90 % on 2 workers), with the load average beside it:
  on a machine that other jobs load it says more about them than about the
  cluster.
* **scheduling share**: the time each worker spent between the end of one
  of its tasks and the start of its next (the result back, the next task
  out: what the scheduler costs; issue 23: < 5 %), as a share of workers ×
  cluster wall, and the median gap per task in ms; beside it the workers'
  whole idle share, which adds the start (first task out) and the tail (the
  other worker finishing its last task: the balance).
* whether the serial and cluster rows are identical (timing columns aside).

Also: each worker's warm-up (imports, numba caches, DBC) once, and one run's
CPU split into the closed loop and the indices + bits. Writes all as JSON.
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

from controller_app.law import make_controller
from controller_app.law.reference import get_scenario
from hil.simulation.simulator import simulate
from hil.sweep.execute import Journal, batch_size, dask_client, run_dask, run_serial, warm_up
from hil.sweep.runner import code_version, run_one
from hil.sweep.spec import expand, parse_spec
from hil.sweep.table import TIMING_COLUMNS

TARGET_EFFICIENCY = 0.90
TARGET_SCHEDULING_SHARE = 0.05
TIMING = (*TIMING_COLUMNS, "cpu_s", "started_at")


def bench_tasks(n: int, duration_s: float | None = None) -> list:
    """n distinct 50 s ET-ACC round runs: one point, n ψ(0) perturbations."""
    raw = {"name": "bench", "scenarios": ["round"], "controllers": ["et-acc"],
           "perturbations": n}
    if duration_s is not None:
        raw["duration_s"] = duration_s
    return [r.task for r in expand(parse_spec(raw), {"offline": code_version()})]


def load() -> float:
    return os.getloadavg()[0]


def _process_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def serial_round(tasks: list, folder: Path) -> dict:
    journal = Journal(folder)
    rows: list[dict] = []

    def on_rows(batch: list[dict]) -> None:
        journal.append(batch)
        rows.extend(batch)

    # this thread only: the idle cluster's scheduler and nannies run in other
    # threads of this process and are not the serial path's cost
    cpu, wall = time.thread_time(), time.perf_counter()
    run_serial(tasks, on_rows, progress=False)
    return {"wall_s": time.perf_counter() - wall, "cpu_s": time.thread_time() - cpu,
            "rows": rows}


def cluster_round(client, tasks: list, folder: Path, batch: int | None) -> dict:
    journal = Journal(folder)
    rows: list[dict] = []
    spans: list[float] = []

    def on_rows(batch_rows: list[dict]) -> None:
        journal.append(batch_rows)
        rows.extend(batch_rows)
        spans.append((batch_rows[0]["worker"], min(r["started_at"] for r in batch_rows),
                      max(r["started_at"] + r["wall_s"] for r in batch_rows),
                      sum(r["wall_s"] for r in batch_rows)))

    workers_before = client.run(_process_cpu_s)
    cpu, wall, t0 = time.process_time(), time.perf_counter(), time.time()
    size = run_dask(tasks, on_rows, client, progress=False, batch=batch)
    elapsed, t1 = time.perf_counter() - wall, time.time()
    client_cpu = time.process_time() - cpu
    workers_after = client.run(_process_cpu_s)
    worker_cpu = sum(workers_after[w] - workers_before[w] for w in workers_after)
    # per worker, its tasks in time order: the gaps between one task's end and
    # the next one's start are the scheduler's (result back, next task out);
    # before the first and after the last one: dispatch and the tail
    gaps, edges = [], []
    for worker in {s[0] for s in spans}:
        own = sorted(s for s in spans if s[0] == worker)
        gaps += [b[1] - a[2] for a, b in itertools.pairwise(own)]
        edges += [own[0][1] - t0, t1 - own[-1][2]]
    return {"wall_s": elapsed, "client_cpu_s": client_cpu, "worker_cpu_s": worker_cpu,
            "cpu_s": client_cpu + worker_cpu, "rows": rows, "batch": size,
            "tasks": len(spans), "busy_s": sum(s[3] for s in spans), "gaps_s": gaps,
            "edges_s": edges}


def same_rows(a: list[dict], b: list[dict]) -> bool:
    def strip(rows):
        return sorted(({k: v for k, v in r.items() if k not in TIMING} for r in rows),
                      key=lambda r: r["run_key"])

    return strip(a) == strip(b)


def run_split(repeats: int) -> dict:
    """CPU of one sweep run: the closed loop alone, and the whole run_one."""
    task = bench_tasks(1)[0]
    scenario = get_scenario("round")

    def cpu(fn) -> float:
        start = time.process_time()
        fn()
        return time.process_time() - start

    loop = [cpu(lambda: simulate(make_controller("et-acc"), scenario, record_internals=False))
            for _ in range(repeats)]
    whole = [cpu(lambda: run_one(task)) for _ in range(repeats)]
    med = statistics.median
    return {"loop_cpu_s": med(loop), "loop_cpu_s_range": [min(loop), max(loop)],
            "run_cpu_s": med(whole), "run_cpu_s_range": [min(whole), max(whole)],
            "indices_and_bits_cpu_s": med(whole) - med(loop)}


def summary(values: list[float]) -> str:
    return (f"{100 * statistics.median(values):.1f} % [{100 * min(values):.1f}, "
            f"{100 * max(values):.1f}]")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--runs", type=int, default=200, help="runs per measurement")
    parser.add_argument("--rounds", type=int, default=3, help="serial/cluster alternations")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--batch", type=int, default=None,
                        help="runs per Dask task (default: the sweep's own choice)")
    parser.add_argument("--repeats", type=int, default=5, help="repeats of the run split")
    parser.add_argument("--json", type=Path, default=Path("runs/bench_sweep.json"))
    args = parser.parse_args(argv)

    report: dict = {"python": sys.version.split()[0], "machine": platform.machine(),
                    "cpus": os.cpu_count(), "loadavg_start": os.getloadavg(),
                    "runs": args.runs, "workers": args.workers}
    tasks = bench_tasks(args.runs)
    report["client_warm_up_s"] = warm_up()
    report["batch"] = args.batch or batch_size(tasks, args.workers)
    print(f"{args.runs} runs of 50 s (ET-ACC, round) per measurement, {args.rounds} rounds, "
          f"{args.workers} workers, {report['batch']} runs per task; {os.cpu_count()} CPUs, "
          f"load {load():.2f}", flush=True)
    rounds = []
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp, \
            dask_client(workers=args.workers) as client:
        from hil.sweep.warm import warm_workers

        start = time.perf_counter()
        warm = warm_workers(client, ("et-acc",), ("offline",), own_cluster=True)
        report["worker_warm_up_s"] = {"per_worker": sorted(warm.values()),
                                      "wall": time.perf_counter() - start}
        for i in range(args.rounds):
            load_before = load()
            serial = serial_round(tasks, Path(tmp) / f"serial-{i}")
            cluster = cluster_round(client, tasks, Path(tmp) / f"cluster-{i}", args.batch)
            w = args.workers
            r = {"load_before": load_before, "load_after": load(),
                 "serial_wall_s": serial["wall_s"], "serial_cpu_s": serial["cpu_s"],
                 "cluster_wall_s": cluster["wall_s"], "cluster_cpu_s": cluster["cpu_s"],
                 "cluster_client_cpu_s": cluster["client_cpu_s"],
                 "cluster_worker_cpu_s": cluster["worker_cpu_s"],
                 "serial_runs_per_s": args.runs / serial["wall_s"],
                 "cluster_runs_per_s": args.runs / cluster["wall_s"],
                 "wall_efficiency": serial["wall_s"] / (w * cluster["wall_s"]),
                 "cpu_efficiency": serial["cpu_s"] / cluster["cpu_s"],
                 "tasks": cluster["tasks"], "batch": cluster["batch"],
                 "idle_share": 1.0 - cluster["busy_s"] / (w * cluster["wall_s"]),
                 "scheduling_share": sum(cluster["gaps_s"]) / (w * cluster["wall_s"]),
                 "gap_ms_between_tasks": (1e3 * statistics.median(cluster["gaps_s"])
                                          if cluster["gaps_s"] else 0.0),
                 "start_and_tail_share": sum(cluster["edges_s"]) / (w * cluster["wall_s"]),
                 "task_s": cluster["busy_s"] / cluster["tasks"],
                 "same_results": same_rows(serial["rows"], cluster["rows"])}
            rounds.append(r)
            print(f"round {i + 1} (load {r['load_before']:.2f} -> {r['load_after']:.2f}): "
                  f"serial {r['serial_runs_per_s']:.1f} runs/s ({r['serial_cpu_s']:.2f} CPU s), "
                  f"cluster {r['cluster_runs_per_s']:.1f} runs/s ({r['cluster_cpu_s']:.2f} CPU s:"
                  f" workers {r['cluster_worker_cpu_s']:.2f}, client+scheduler "
                  f"{r['cluster_client_cpu_s']:.2f}); efficiency CPU "
                  f"{100 * r['cpu_efficiency']:.1f} %, wall {100 * r['wall_efficiency']:.1f} %; "
                  f"{r['tasks']} tasks of {r['task_s']:.2f} s; workers idle "
                  f"{100 * r['idle_share']:.1f} % of the time: between tasks "
                  f"{100 * r['scheduling_share']:.1f} % (median gap "
                  f"{r['gap_ms_between_tasks']:.0f} ms), start and tail "
                  f"{100 * r['start_and_tail_share']:.1f} %; results identical: "
                  f"{r['same_results']}", flush=True)
    report["rounds"] = rounds
    for key in ("cpu_efficiency", "wall_efficiency", "scheduling_share", "idle_share",
                "start_and_tail_share", "gap_ms_between_tasks"):
        values = [r[key] for r in rounds]
        report[key] = {"median": statistics.median(values), "min": min(values),
                       "max": max(values)}
    report["run_split"] = run_split(args.repeats)
    report["loadavg_end"] = os.getloadavg()

    cpu = [r["cpu_efficiency"] for r in rounds]
    wall = [r["wall_efficiency"] for r in rounds]
    share = [r["scheduling_share"] for r in rounds]
    idle = [r["idle_share"] for r in rounds]
    edges = [r["start_and_tail_share"] for r in rounds]
    gap = [r["gap_ms_between_tasks"] for r in rounds]
    loads = [r["load_before"] for r in rounds] + [r["load_after"] for r in rounds]
    print(f"\nparallel efficiency on {args.workers} workers, medians [min, max] of "
          f"{args.rounds} rounds (target >= {100 * TARGET_EFFICIENCY:.0f} %):")
    print(f"  CPU seconds: {summary(cpu)}")
    print(f"  wall clock:  {summary(wall)}  (load {min(loads):.2f}-{max(loads):.2f} on "
          f"{os.cpu_count()} CPUs)")
    print(f"  scheduling, the workers' time between their tasks: {summary(share)} of the "
          f"cluster's time (target < {100 * TARGET_SCHEDULING_SHARE:.0f} %), median gap "
          f"{statistics.median(gap):.0f} ms [{min(gap):.0f}, {max(gap):.0f}] a task")
    print(f"  workers idle in all: {summary(idle)} (start and tail: {summary(edges)})")
    warm_ups = ", ".join(f"{s:.2f} s" for s in report["worker_warm_up_s"]["per_worker"])
    print(f"  worker warm-up once: {warm_ups}"
          f"; results identical in every round: {all(r['same_results'] for r in rounds)}")
    s = report["run_split"]
    print(f"one run, CPU (medians of {args.repeats}): {s['run_cpu_s'] * 1e3:.1f} ms = closed loop "
          f"{s['loop_cpu_s'] * 1e3:.1f} ms + indices and bits "
          f"{s['indices_and_bits_cpu_s'] * 1e3:.1f} ms")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
