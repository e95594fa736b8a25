"""Post-run memory against run length (issue 20, item 4): the peak RSS of each
step of a run's finalisation, measured in a fresh process per run folder,
on demand:

    .venv/bin/python benchmarks/bench_postrun.py [--durations 50,200,600]
        [--car TESLA_MODEL_3] [--controller et-acc] [--code DIR] [--runs DIR]

For each duration ``hil run --no-plots --no-busload`` writes a run folder
once (kept in ``--runs``, default /tmp/hil-bench-postrun); each measurement
works on a fresh copy of it, in a child process that imports the code of
``--code`` (default: this worktree; give a checkout of another commit to
measure it the same way), warms matplotlib up (fonts), then runs what
``hil run`` does after the run, step by step, the peak RSS reset before
each (``/proc/self/clear_refs``):

    indices     finalize without the figures: metrics.json (the indices of
                (72), the path-frame indices, the verdict), run.json
    finalize    the same with the figures
    busload     busload.md/.json and its figures from bus.log
    car bus     car_busload.md/.json (a chain run)

Each step's figure is its peak RSS above the RSS before it (MiB), the
median of ``--repeat`` measurements with their range [min-max]; the
baseline after the imports and the process's peak RSS over all steps
(``peak``: what the issue's "219 / 254 / 348 MB" measured) are printed too. With two
``--code`` trees
(``--compare DIR``) the outputs are compared as well: metrics.json,
busload.json and car_busload.json must be equal, value for value.
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
HIL = Path(sys.executable).with_name("hil")

CHILD = r"""
import json, sys, time
from pathlib import Path

def status():
    fields = dict(line.split(":", 1) for line in open("/proc/self/status"))
    return {k: int(fields[k].split()[0]) / 1024 for k in ("VmRSS", "VmHWM")}

def reset_peak():
    with open("/proc/self/clear_refs", "w") as handle:
        handle.write("5")

folder = Path(sys.argv[1])
car = sys.argv[2] or None
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
import hil.busload.report as report
import hil.runner.finalize as finalize
import hil.runner.carplots  # noqa: F401
import hil.simulation.plots  # noqa: F401
fig, ax = plt.subplots()
ax.plot([0, 1], [0, 1], label="warm-up")
ax.legend()
fig.savefig(folder.parent / "warmup.png")
plt.close(fig)
out = {"baseline_mib": status()["VmRSS"]}
info = json.loads((folder / "run.json").read_text())

def step(name, work):
    before = status()["VmRSS"]
    reset_peak()
    start = time.perf_counter()
    work()
    peak = status()["VmHWM"]
    out[name] = {"peak_mib": peak - before, "s": time.perf_counter() - start}
    out["process_peak_mib"] = max(out.get("process_peak_mib", 0.0), peak)

step("indices", lambda: finalize.finalize_run(folder, info, plots=False))
step("finalize", lambda: finalize.finalize_run(folder, info, plots=True))
step("busload", lambda: report.write_run_report(folder, 500000, plots=True))
if car:
    from hil.common.runfolder import CAR_LOGS
    from hil.vehicle.cars import get_profile
    from hil.vehicle.dbcview import message_names
    logs = [(f"opendbc bus {n}", folder / f"{name}.log") for n, name in sorted(CAR_LOGS.items())
            if (folder / f"{name}.log").is_file()]
    step("car bus", lambda: report.write_car_bus_report(
        folder, 500000, logs, names=message_names([get_profile(car).dbc]), title=car))
print(json.dumps(out))
"""

OUTPUTS = ("metrics.json", "busload.json", "car_busload.json")


def run_folder(runs: Path, duration: float, controller: str, car: str | None) -> Path:
    name = f"{controller}-{car or 'plant'}-{duration:g}s"
    folder = runs / name
    if (folder / "run.json").is_file():
        return folder
    if folder.exists():
        shutil.rmtree(folder)
    command = [str(HIL), "run", "--scenario", "round-smooth" if car else "round",
               "--controller", controller, "--duration", f"{duration:g}", "--no-plots",
               "--no-busload", "--out", str(folder)] + (["--car", car] if car else [])
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    if done.returncode not in (0, 1) or not (folder / "run.json").is_file():
        raise SystemExit(f"{' '.join(command)}: exit {done.returncode}\n{done.stderr[-2000:]}")
    print(f"  (run folder {name}: {time.perf_counter() - start:.0f} s)", file=sys.stderr)
    return folder


def measure(folder: Path, code: Path, car: str | None) -> tuple[dict, dict]:
    """The child's step figures and the outputs it wrote."""
    with tempfile.TemporaryDirectory(prefix="postrun-") as tmp:
        copy = Path(tmp) / "run"
        shutil.copytree(folder, copy)
        prelude = f"import sys; sys.path.insert(0, {str(code)!r})\n"
        done = subprocess.run([sys.executable, "-c", prelude + CHILD, str(copy), car or ""],
                              capture_output=True, text=True, cwd=tmp, check=False)
        if done.returncode != 0:
            raise SystemExit(f"measurement in {code} failed:\n{done.stderr[-3000:]}")
        figures = json.loads(done.stdout.strip().splitlines()[-1])
        outputs = {}
        for name in OUTPUTS:
            if (copy / name).is_file():
                text = (copy / name).read_text().replace(str(copy), "RUN")  # the copy's path
                doc = json.loads(text)
                if name == "metrics.json":
                    doc.get("run", {}).pop("wall_s", None)
                outputs[name] = doc
        return figures, outputs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--durations", default="50,200,600",
                        help="run lengths [s], comma-separated (default: 50,200,600)")
    parser.add_argument("--controller", default=None,
                        help="the law (default: et-acc; et-acc-car with --car)")
    parser.add_argument("--car", default=None, help="a chain run on this car (default: none)")
    parser.add_argument("--code", type=Path, default=REPO,
                        help="the tree whose finalisation is measured (default: this worktree)")
    parser.add_argument("--compare", type=Path, default=None,
                        help="a second tree, measured on the same folders, outputs compared")
    parser.add_argument("--runs", type=Path, default=Path("/tmp/hil-bench-postrun"),
                        help="where the run folders are kept (default: /tmp/hil-bench-postrun)")
    parser.add_argument("--repeat", type=int, default=1,
                        help="measurements per folder and tree (default: 1)")
    args = parser.parse_args()
    controller = args.controller or ("et-acc-car" if args.car else "et-acc")
    args.runs.mkdir(parents=True, exist_ok=True)
    trees = [args.code] + ([args.compare] if args.compare else [])
    steps = ["indices", "finalize", "busload"] + (["car bus"] if args.car else [])
    print(f"post-run peak RSS above the RSS before each step [MiB] ({controller}"
          f"{' on ' + args.car if args.car else ''}); median [range] of {args.repeat}")
    print(f"{'tree':<28} {'run [s]':>8} {'samples':>8} {'baseline':>19} "
          + " ".join(f"{s:>19}" for s in steps) + f" {'peak':>19} {'time [s]':>19}")
    mismatches = 0
    for duration in (float(d) for d in args.durations.split(",")):
        folder = run_folder(args.runs, duration, controller, args.car)
        samples = sum(1 for _ in open(folder / "samples.csv")) - 1
        outputs_of = {}
        for tree in trees:
            runs = [measure(folder, tree, args.car) for _ in range(args.repeat)]
            outputs_of[tree] = runs[0][1]

            def cell(values):
                values = sorted(values)
                middle = values[len(values) // 2]
                if len(values) == 1:
                    return f"{middle:.1f}"
                return f"{middle:.1f} [{values[0]:.1f}-{values[-1]:.1f}]"

            cells = [cell([r[0][s]["peak_mib"] for r in runs]) for s in steps]
            seconds = cell([sum(r[0][s]["s"] for s in steps) for r in runs])
            base = cell([r[0]["baseline_mib"] for r in runs])
            peak = cell([r[0]["process_peak_mib"] for r in runs])
            print(f"{str(tree)[-28:]:<28} {duration:>8g} {samples:>8} {base:>19} "
                  + " ".join(f"{c:>19}" for c in cells) + f" {peak:>19} {seconds:>19}",
                  flush=True)
        if len(trees) == 2:
            a, b = (outputs_of[t] for t in trees)
            for name in sorted(set(a) | set(b)):
                same = a.get(name) == b.get(name)
                mismatches += not same
                if not same:
                    print(f"    {name}: the outputs of the two trees DIFFER")
            if all(a.get(n) == b.get(n) for n in set(a) | set(b)):
                print(f"    outputs equal ({', '.join(sorted(a))})")
    if mismatches:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
