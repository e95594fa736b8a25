"""Benchmark of a node process's start-up (a script, not a test; timings are noisy).

    .venv/bin/python benchmarks/bench_startup.py [--repeats 7] [--json runs/bench_startup.json]
        [--nodes plant controller] [--controller et-acc-car] [--scenario round]

Starts ``hil plant`` and ``hil controller`` as fresh processes on python-can's
``virtual`` bus (nothing leaves the process) and measures, per start, the wall
time from ``Popen`` until the node has written its ready file (its bus is open,
its law and model are built and warm: imports, the DBC, the numba caches),
and the CPU seconds the process used until it was stopped (SIGTERM right after
ready). Each node is measured with the compiled paths (numba's on-disk cache,
warmed by one start that is not counted) and with ``HIL_NO_JIT=1`` (what the VM
tier sets). ``--controller``/``--scenario`` are passed to ``hil controller``
(a car-grade law re-times its scenario and writes the governed reference
before it is ready). Prints medians and ranges beside the machine's load average.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HIL = [sys.executable, "-m", "hil"]


def wait_for(predicate, timeout_s: float, step_s: float = 0.005) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(step_s)
    return predicate()


def one_start(node: str, no_jit: bool, workdir: Path, index: int,
              controller_args: tuple[str, ...] = ()) -> dict:
    ready = workdir / f"{node}-{index}.ready"
    channel = f"bench-startup-{os.getpid()}-{index}"
    argv = [*HIL, node, "--interface", "virtual", "--channel", channel, "--ready-file", str(ready)]
    if node == "controller":
        argv += ["--out", str(workdir / f"controller-{index}"), *controller_args]
    env = dict(os.environ)
    env.pop("HIL_NO_JIT", None)
    if no_jit:
        env["HIL_NO_JIT"] = "1"
    start = time.perf_counter()
    process = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
    try:
        if not wait_for(lambda: ready.exists() or process.poll() is not None, 300.0):
            raise RuntimeError(f"hil {node} not ready within 300 s")
        if process.poll() is not None:
            raise RuntimeError(f"hil {node} exited with {process.returncode} before ready")
        ready_s = time.perf_counter() - start
    finally:
        process.send_signal(signal.SIGTERM)
        _, status, usage = os.wait4(process.pid, 0)
        process.returncode = os.waitstatus_to_exitcode(status)
    return {"ready_s": ready_s, "cpu_s": usage.ru_utime + usage.ru_stime}


def summarise(values: list[float]) -> dict:
    return {"median": statistics.median(values), "min": min(values), "max": max(values)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--json", type=Path, default=Path("runs/bench_startup.json"))
    parser.add_argument("--nodes", nargs="+", choices=("plant", "controller"),
                        default=["plant", "controller"], help="the nodes to start")
    parser.add_argument("--controller", default="et-acc", help="hil controller's --controller")
    parser.add_argument("--scenario", default="round", help="hil controller's --scenario")
    args = parser.parse_args(argv)
    controller_args = ("--controller", args.controller, "--scenario", args.scenario)

    report: dict = {"python": sys.version.split()[0], "repeats": args.repeats,
                    "controller": args.controller, "scenario": args.scenario,
                    "loadavg_start": os.getloadavg(), "nodes": {}}
    with tempfile.TemporaryDirectory(prefix="bench-startup-") as tmp:
        workdir = Path(tmp)
        index = 0
        for node in args.nodes:
            extra = controller_args if node == "controller" else ()
            for no_jit in (False, True):
                # the numba cache written, files cached
                one_start(node, no_jit, workdir, index, extra)
                index += 1
                starts = []
                for _ in range(args.repeats):
                    starts.append(one_start(node, no_jit, workdir, index, extra))
                    index += 1
                label = f"{node}{' ' + args.controller if node == 'controller' else ''}" \
                        f"{' HIL_NO_JIT=1' if no_jit else ''}"
                report["nodes"][label] = {
                    "ready_s": summarise([s["ready_s"] for s in starts]),
                    "cpu_s": summarise([s["cpu_s"] for s in starts])}
    report["loadavg_end"] = os.getloadavg()

    print(f"node start-up, {args.repeats} starts each (median [min, max]), scenario "
          f"{args.scenario}, load "
          f"{report['loadavg_start'][0]:.2f} -> {report['loadavg_end'][0]:.2f}")
    for label, row in report["nodes"].items():
        r, c = row["ready_s"], row["cpu_s"]
        print(f"  hil {label:34s} ready {r['median']:.3f} s [{r['min']:.3f}, {r['max']:.3f}]"
              f"   CPU {c['median']:.3f} s [{c['min']:.3f}, {c['max']:.3f}]")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
