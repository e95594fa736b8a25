"""Memory over a long run: ``hil run`` paced at 1x (or on the simulated clock)
as a subprocess, its resident set size sampled every second from /proc.

    .venv/bin/python benchmarks/bench_soak.py --duration 600            # 10 min at 1x
    .venv/bin/python benchmarks/bench_soak.py --duration 3600 --fast    # 1 h simulated

Target (issue 9, item 6): growth < 5 MB over a 10-minute soak at 1x, counted
from the end of the warm-up (``--warmup``, default 30 s: imports, JIT, the
first buffers) to the end of the control loop (the last write to samples.csv;
the end of the run then loads the samples for the indices). Samples, internals and triggers stream
to disk; only bounded statistics stay in memory. Prints the figures and a
PNG of RSS over time next to the run folder.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=600.0, help="scenario time [s]")
    parser.add_argument("--warmup", type=float, default=30.0, help="wall s not counted")
    parser.add_argument("--fast", action="store_true", help="simulated clock, not 1x")
    parser.add_argument("--out", type=Path, default=None, help="run folder (default: temp)")
    args = parser.parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix="soak-")) / "run"
    pace = [] if args.fast else ["--realtime"]
    process = subprocess.Popen([sys.executable, "-m", "hil", "run", "--duration",
                                repr(args.duration), "--out", str(out), "--no-plots",
                                "--no-busload", *pace],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    start = time.monotonic()
    series: list[tuple[float, float]] = []
    loop_end = None  # the last sample of the loop: samples.csv stops growing after it
    last_size = -1
    while process.poll() is None:
        value = rss_mb(process.pid)
        now = time.monotonic() - start
        if value is not None:
            series.append((now, value))
        samples = out / "samples.csv"
        size = samples.stat().st_size if samples.exists() else -1
        if size > last_size:
            last_size, loop_end = size, now
        time.sleep(1.0)
    # during the loop only: the end of the run (loading samples.csv for the
    # indices, the summaries) is not the loop's memory; the last 2 s before the
    # last write may already hold its start (samples are flushed every 100 rows)
    counted = [(t, v) for t, v in series if args.warmup <= t <= (loop_end or 0.0) - 2.0]
    if len(counted) < 2:
        print("run too short for the warm-up; give a longer --duration", file=sys.stderr)
        return 2
    growth = counted[-1][1] - counted[0][1]
    peak = max(v for _, v in counted)
    times = [t for t, _ in counted]
    mean_t = sum(times) / len(times)
    mean_v = sum(v for _, v in counted) / len(counted)
    slope = (sum((t - mean_t) * (v - mean_v) for t, v in counted)
             / max(sum((t - mean_t) ** 2 for t in times), 1e-12))  # least squares [MB/s]
    report = {"duration_s": args.duration, "paced": not args.fast, "wall_s": series[-1][0],
              "rss_after_warmup_mb": counted[0][1], "rss_end_mb": counted[-1][1],
              "rss_peak_mb": peak, "growth_mb": growth, "target_growth_mb": 5.0,
              "slope_mb_per_hour": slope * 3600.0, "window_s": times[-1] - times[0],
              "met": growth < 5.0, "exit_status": process.returncode, "run_dir": str(out)}
    print(json.dumps(report, indent=2))
    (out.parent / "soak_rss.json").write_text(json.dumps({**report, "series": series}) + "\n")
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 3))
        ax.plot([t for t, _ in series], [v for _, v in series])
        ax.axvline(args.warmup, color="grey", linestyle=":", label="end of warm-up")
        ax.axvline(counted[-1][0], color="grey", linestyle="--", label="end of the loop")
        ax.set_xlabel("wall time [s]")
        ax.set_ylabel("RSS [MB]")
        ax.set_title(f"hil run {'--realtime' if pace else '--fast'} --duration "
                     f"{args.duration:g}: growth {growth:+.2f} MB")
        ax.legend()
        fig.tight_layout()
        fig.savefig(out.parent / "soak_rss.png", dpi=110)
        print(f"plot: {out.parent / 'soak_rss.png'}")
    except Exception as exc:  # noqa: BLE001 - the figures matter more than the plot
        print(f"no plot: {exc}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
