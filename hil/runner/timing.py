"""The timing check of a machine (``hil timing``): is this host good enough to
be a HIL bench?

Two runs of the round scenario, ET-ACC:

1. a short embedded run on the simulated clock: every command must be
   applied exactly at its receive timestamp (application error 0);
2. plant and controller for ``duration_s`` at 1x on the chosen bus: the
   threads engine on python-can's ``virtual`` bus (default), or the node
   processes on SocketCAN (``vcan*``).

The figures (:func:`figures`) are read from the run's summaries, so both
engines give the same report: state-frame send-time error against the
nominal 10 ms grid, stalls (a state frame later than 2 ms / 10 ms) and their
causes, command application time error, controller latency. They are judged
against :class:`Targets` (:func:`evaluate`); :func:`plot` draws the
send-time error and latency distributions.
"""
from __future__ import annotations

import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.common.rttuning import LoopTuning

SCENARIO = "round"
CONTROLLER = "et-acc"


@dataclass(frozen=True)
class Targets:
    state_send_error_p99_ms: float = 0.3  # state frame: sent within this of its instant (p99)
    longest_stall_ms: float = 10.0  # no state frame later than this
    simulated_application_error_ms: float = 0.0  # simulated clock: exactly at the stamp
    controller_latency_p99_ms: float = 1.0  # bus timestamp of the state frame -> command sent
    # real clock: a command is applied at most one sub-step after its receive time
    # (the sub-step is the plant's, read from the run)


@dataclass(frozen=True)
class TimingOptions:
    run_dir: Path = Path("runs/timing")
    duration_s: float = 30.0  # the 1x run [s]
    bus_config: dict[str, Any] = field(default_factory=lambda: {"interface": "virtual"})
    rt_priority: int = 0  # SCHED_FIFO priority of the loops (0: default scheduler)
    tuning: LoopTuning = field(default_factory=LoopTuning)  # the plant loop's remedies
    controller_cpus: tuple[int, ...] | None = None  # threads engine: pin the controller
    # a state timeout long enough that a stall of the host is measured, not ended
    # by the controller's fault (the product's 50 ms is a safety rule, not a figure)
    state_timeout_s: float = 1.0
    simulated_duration_s: float = 5.0  # the embedded run [s of scenario time]
    progress: Callable[[float, float], None] | None = None
    should_stop: Callable[[], bool] | None = None


def engine_for(bus_config: dict[str, Any]) -> str:
    return "threads" if bus_config.get("interface") == "virtual" else "processes"


def check_options(options: TimingOptions) -> None:
    """ValueError (one line) for options this check cannot honour."""
    from hil.common.bus import is_test_bus
    from hil.runner.setup import check_duration

    check_duration(options.duration_s)
    check_duration(options.simulated_duration_s)
    interface, channel = options.bus_config.get("interface"), options.bus_config.get("channel")
    if not is_test_bus(interface, channel):
        raise ValueError(f"hil timing runs on a test bus only (virtual, or socketcan vcan*), "
                         f"not {interface}:{channel}: it sends commands")
    if not (0 <= options.rt_priority <= 99):
        raise ValueError(f"rt priority must be in 0..99, got {options.rt_priority}")
    if not (options.state_timeout_s > 0 and math.isfinite(options.state_timeout_s)):
        raise ValueError(f"state timeout must be > 0 s, got {options.state_timeout_s!r}")


def measure(options: TimingOptions) -> dict[str, Any]:
    """Both runs; returns the report (figures, host, verdict inputs)."""
    from hil.runner.options import RunOptions
    from hil.runner.run import run

    check_options(options)
    run_dir = options.run_dir
    host_before = host_load()
    simulated_dir = run_dir / "simulated"
    run(RunOptions(scenario=SCENARIO, controller=CONTROLLER, run_dir=simulated_dir,
                   duration_s=options.simulated_duration_s))
    simulated = _read(simulated_dir / "plant_summary.json")["command_application"]
    realtime_dir = run_dir / "realtime"
    engine = engine_for(options.bus_config)
    info = run(RunOptions(scenario=SCENARIO, controller=CONTROLLER, run_dir=realtime_dir,
                          duration_s=options.duration_s, rt_priority=options.rt_priority,
                          tuning=options.tuning, controller_cpus=options.controller_cpus,
                          state_timeout_s=options.state_timeout_s, engine=engine,
                          progress=options.progress, should_stop=options.should_stop,
                          bus_config=dict(options.bus_config)
                          if engine == "processes" else {}))
    plant = _read(realtime_dir / "plant_summary.json")
    controller = _read(realtime_dir / "controller_summary.json")
    report = {
        "engine": engine,
        "bus": {k: v for k, v in options.bus_config.items() if isinstance(v, (str, int, float))},
        "duration_s": options.duration_s,
        "rt_priority": options.rt_priority,
        "tuning": plant.get("timing", {}).get("tuning"),
        "scheduling": info.get("scheduling"),
        "interrupted": bool(info.get("interrupted")),
        "host": {"before": host_before, "after": host_load(), "cpus": os.cpu_count(),
                 "kernel": platform.release(), "python": platform.python_version()},
        **figures(plant, controller, simulated, options.duration_s),
    }
    return report


def _read(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text())


def host_load() -> dict[str, float]:
    """Load average and the share of idle CPU time over 0.2 s (/proc/stat)."""
    load = os.getloadavg() if hasattr(os, "getloadavg") else (math.nan,) * 3
    idle = math.nan
    try:
        def stat() -> list[int]:
            return [int(v) for v in Path("/proc/stat").read_text().split("\n")[0].split()[1:]]
        first = stat()
        time.sleep(0.2)
        second = stat()
        delta = [b - a for a, b in zip(first, second)]
        idle = (delta[3] + delta[4]) / sum(delta) if sum(delta) else math.nan
    except (OSError, ValueError, IndexError):
        pass
    return {"loadavg_1min": load[0], "idle_fraction": idle}


def figures(plant: dict[str, Any], controller: dict[str, Any], simulated: dict[str, Any],
            duration_s: float) -> dict[str, Any]:
    """The figures of item 2 of issue 15 from the summaries of one run."""
    timing = plant.get("timing") or {}
    controller_timing = controller.get("timing") or {}
    period_ms = timing.get("period_nominal_ms", 10.0)
    real = plant["command_application"]
    return {
        "state_frames": {"sent": timing.get("frames", 0),
                         "expected": int(round(duration_s * 1e3 / period_ms))},
        "state_send_error_ms": timing.get("send_error_ms"),
        "longest_stall_ms": timing.get("max_lateness_ms"),
        "stalls": timing.get("stalls"),
        "stall_causes": timing.get("stall_causes"),
        "stall_late_ms_by_cause": timing.get("stall_late_ms_by_cause", {}),
        "wake_lateness_ms": timing.get("lateness_ms"),
        "controller_loop": {key: controller_timing.get(key) for key in (
            "thread_counters", "gc", "lateness_ms", "cpu_thread_fraction", "tuning")},
        "stall_details": timing.get("stall_details", [])[:20],
        "overruns": timing.get("overruns"),
        "command_application": {
            "sub_step_ms": real["sub_step_ms"],
            "simulated": {"max_ms": simulated["error_ms"]["max"],
                          "count": simulated["error_ms"]["count"],
                          "exact": simulated["exact"]},
            "real": {**real["error_ms"], "late": real["late"]},
        },
        "controller_latency_ms": controller.get("bus_latency_ms"),
        "controller_compute_latency_ms": controller.get("latency_ms"),
        "controller_fault": controller.get("fault"),
        "gc": timing.get("gc"),
        "thread_counters": timing.get("thread_counters"),
        "plant_cpu_fraction": timing.get("cpu_thread_fraction"),
        "histograms": {
            "state_send_error": timing.get("send_error_histogram"),
            "controller_latency": controller_timing.get("bus_latency_histogram"),
            "controller_compute_latency": controller_timing.get("latency_histogram"),
        },
    }


def evaluate(report: dict[str, Any], targets: Targets = Targets()) -> list[dict[str, Any]]:
    """One row per target: what, measured, target, met."""
    rows = []

    def row(what: str, measured: Any, target: str, met: bool) -> None:
        rows.append({"what": what, "measured": measured, "target": target, "met": bool(met)})

    def value(stats: dict[str, Any] | None, key: str) -> float:
        if not stats or not stats.get("count"):
            return math.nan
        return float(stats[key])

    frames = report["state_frames"]
    row("run completed", f"{frames['sent']} of {frames['expected']} state frames, controller "
        f"fault {report['controller_fault']}", "all frames, no fault",
        frames["sent"] >= frames["expected"] and report["controller_fault"] is None
        and not report["interrupted"])
    send_p99 = value(report["state_send_error_ms"], "p99")
    row("state-frame send-time error p99", f"{send_p99:.3f} ms",
        f"< {targets.state_send_error_p99_ms} ms", send_p99 < targets.state_send_error_p99_ms)
    longest = float(report["longest_stall_ms"] or 0.0)
    row("longest stall (latest state frame)", f"{longest:.2f} ms",
        f"<= {targets.longest_stall_ms} ms", longest <= targets.longest_stall_ms)
    application = report["command_application"]
    sim = application["simulated"]
    row("command application error, simulated clock",
        f"max {sim['max_ms']:.3g} ms ({sim['exact']} of {sim['count']} exact)",
        f"{targets.simulated_application_error_ms:g} ms",
        sim["count"] > 0 and sim["max_ms"] <= targets.simulated_application_error_ms
        and sim["exact"] == sim["count"])
    real = application["real"]
    sub_step = application["sub_step_ms"]
    real_max = value(real, "max")
    row("command application error, real clock", f"max {real_max:.3f} ms ({real['late']} "
        f"after their instant)", f"<= {sub_step:g} ms (one sub-step)", real_max <= sub_step)
    latency = value(report["controller_latency_ms"], "p99")
    row("controller latency p99 (state frame's bus timestamp -> command sent)",
        f"{latency:.3f} ms", f"< {targets.controller_latency_p99_ms} ms",
        latency < targets.controller_latency_p99_ms)
    return rows


def qualifies(rows: list[dict[str, Any]]) -> bool:
    return all(r["met"] for r in rows)


def format_report(report: dict[str, Any], rows: list[dict[str, Any]]) -> str:
    """The report as text (what ``hil timing`` prints)."""
    host = report["host"]
    bus = report["bus"] or {"interface": "virtual"}
    lines = [
        f"hil timing: {report['engine']} engine on {bus.get('interface')}"
        f"{':' + str(bus['channel']) if bus.get('channel') else ''}, {report['duration_s']:g} s "
        f"at 1x, rt priority {report['rt_priority']} ({_scheduling(report)}), plant loop: "
        f"{(report.get('tuning') or {}).get('requested', '?')}",
        f"host: {host['cpus']} CPUs, load average {host['before']['loadavg_1min']:.1f} before / "
        f"{host['after']['loadavg_1min']:.1f} after, idle {_pct(host['before']['idle_fraction'])}"
        f" before / {_pct(host['after']['idle_fraction'])} after; kernel {host['kernel']}, "
        f"Python {host['python']}",
    ]
    send = report["state_send_error_ms"] or {}
    lines.append(f"state-frame send-time error: p50 {send.get('p50', math.nan):.3f}  p99 "
                 f"{send.get('p99', math.nan):.3f}  max {send.get('max', math.nan):.3f} ms "
                 f"({send.get('count', 0)} frames; {report['overruns']} later than one period)")
    stalls = report["stalls"] or {}
    causes = ", ".join(f"{k}: {v}" for k, v in (report["stall_causes"] or {}).items()) or "none"
    lines.append(f"stalls: {stalls.get('>2ms', 0)} > 2 ms, {stalls.get('>10ms', 0)} > 10 ms; "
                 f"causes: {causes}")
    real = report["command_application"]["real"]
    sim = report["command_application"]["simulated"]
    lines.append(f"command application error: simulated clock max {sim['max_ms']:.3g} ms "
                 f"({sim['exact']} of {sim['count']} exact); real clock p50 "
                 f"{real.get('p50', math.nan):.3f}  p99 {real.get('p99', math.nan):.3f}  max "
                 f"{real.get('max', math.nan):.3f} ms ({real.get('count', 0)} commands, "
                 f"sub-step {report['command_application']['sub_step_ms']:g} ms)")
    for key, label in (("controller_latency_ms", "bus timestamp -> sent"),
                       ("controller_compute_latency_ms", "recv() returned -> sent")):
        stats = report[key] or {}
        lines.append(f"controller latency ({label}): p50 {stats.get('p50', math.nan):.3f}  p99 "
                     f"{stats.get('p99', math.nan):.3f}  max {stats.get('max', math.nan):.3f} ms")
    gc_stats = report.get("gc") or {}
    counters = report.get("thread_counters") or {}
    if gc_stats:
        lines.append(f"gc: collections {gc_stats['collections']} (gen 0/1/2), longest pause "
                     f"{max(gc_stats['pause_max_ms']):.2f} ms; plant thread: runqueue wait "
                     f"{counters.get('runqueue_wait_s', 0.0) * 1e3:.0f} ms, page faults "
                     f"{counters.get('minor_faults', 0)} minor / "
                     f"{counters.get('major_faults', 0)} major, "
                     f"{counters.get('involuntary_switches', 0)} involuntary switches; CPU "
                     f"{_pct(report.get('plant_cpu_fraction'))}")
    lines.extend(diagnose(report, rows))
    lines.append("targets:")
    for r in rows:
        lines.append(f"  [{'met' if r['met'] else 'NOT met'}] {r['what']}: {r['measured']} "
                     f"(target {r['target']})")
    lines.append("verdict: this machine " + ("QUALIFIES as a HIL bench" if qualifies(rows)
                                             else "does NOT qualify as a HIL bench"))
    return "\n".join(lines)


def diagnose(report: dict[str, Any], rows: list[dict[str, Any]]) -> list[str]:
    """Where the time went, with numbers: for each missed target the part of it
    the wake-up (the scheduler, the timer) took and the part the node's own
    work took; the stalls' causes with the time each ate; what the kernel and
    the collector counted for the plant's and the controller's loops."""
    lines = []
    missed = {r["what"] for r in rows if not r["met"]}
    send = report.get("state_send_error_ms") or {}
    wake = report.get("wake_lateness_ms") or {}
    if send.get("count") and wake.get("count"):
        own = max(0.0, send["p99"] - wake["p99"])
        lines.append(f"send-time error p99 {send['p99']:.3f} ms = the wake-up {wake['p99']:.3f} "
                     f"ms late (p99: scheduler, timer) + about {own:.3f} ms of the plant's own "
                     "work before the send")
    late = report.get("stall_late_ms_by_cause") or {}
    causes = report.get("stall_causes") or {}
    if causes:
        lines.append("stall time by cause: " + ", ".join(
            f"{cause}: {causes[cause]} stall(s), {late.get(cause, 0.0):.1f} ms"
            for cause in sorted(causes, key=lambda c: -late.get(c, 0.0))))
    for label, counters, gc_stats in (
            ("plant loop", report.get("thread_counters") or {}, report.get("gc") or {}),
            ("controller loop", (report.get("controller_loop") or {}).get("thread_counters")
             or {}, (report.get("controller_loop") or {}).get("gc") or {})):
        if not counters:
            continue
        pauses = gc_stats.get("pause_total_ms") or [0.0]
        waited_ms = counters.get("runqueue_wait_s", 0.0) * 1e3
        lines.append(f"{label}: runnable without a CPU {waited_ms:.1f}"
                     f" ms in all (the scheduler: other tasks ran), "
                     f"{counters.get('involuntary_switches', 0)} involuntary switches, page "
                     f"faults {counters.get('minor_faults', 0)} minor / "
                     f"{counters.get('major_faults', 0)} major, gc {sum(pauses):.2f} ms in "
                     f"{sum(gc_stats.get('collections') or [0])} collections")
    latency = report.get("controller_latency_ms") or {}
    compute = report.get("controller_compute_latency_ms") or {}
    if latency.get("count") and compute.get("count"):
        lines.append(f"controller latency p99 {latency['p99']:.3f} ms: {compute['p99']:.3f} ms "
                     "from recv() returning (its work and the send), the rest between the "
                     "frame's arrival and the controller's wake-up")
    if missed and report.get("rt_priority", 0) == 0:
        lines.append("not under SCHED_FIFO: --rt-priority 50 (root) takes the scheduler's "
                     "share; --mlock the page faults'")
    return lines


def _pct(value: Any) -> str:
    return "?" if value is None or not math.isfinite(value) else f"{value:.0%}"


def _scheduling(report: dict[str, Any]) -> str:
    """The plant loop's scheduling policy, as its loop applied it."""
    applied = (report.get("tuning") or {}).get("scheduling")
    if applied:
        return str(applied)
    scheduling = report.get("scheduling") or {}
    return str(scheduling.get("plant", "see the node logs")) if scheduling else \
        "see the node logs"


def _ccdf(histogram: dict[str, Any] | None) -> tuple[list[float], list[float]] | None:
    """P(value > edge) at each bin's lower edge, from a looptiming histogram."""
    if not histogram or not sum(histogram["counts"]):
        return None
    counts = histogram["counts"]
    total = float(sum(counts))
    above, xs, ys = total, [], []
    for edge, count in zip(histogram["edges_s"], counts):
        xs.append(edge * 1e3)
        ys.append(above / total)
        above -= count
    return xs, ys


def plot(report: dict[str, Any], path: Path, targets: Targets = Targets()) -> Path:
    """Send-time error and latency distributions (1 - CDF, log-log) with the targets."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    hist = report["histograms"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))

    def p99(key: str) -> str:
        stats = report.get(key) or {}
        return f" (p99 {stats['p99']:.2f} ms)" if stats.get("count") else ""

    panels = (
        (axes[0], "state-frame send-time error (sent - nominal instant)", (
            ("state_send_error", "state frames" + p99("state_send_error_ms"), "C0"),),
         ((targets.state_send_error_p99_ms, "target p99"),
          (targets.longest_stall_ms, "stall limit"))),
        (axes[1], "controller latency", (
            ("controller_latency", "bus timestamp -> command sent"
             + p99("controller_latency_ms"), "C1"),
            ("controller_compute_latency", "recv() returned -> command sent"
             + p99("controller_compute_latency_ms"), "C2")),
         ((targets.controller_latency_p99_ms, "target p99"),)),
    )
    for ax, title, series, lines in panels:
        for key, label, color in series:
            curve = _ccdf(hist.get(key))
            if curve is not None:
                ax.step(curve[0], curve[1], where="post", color=color, label=label)
        for x, label in lines:
            ax.axvline(x, color="k", ls="--", lw=0.8)
            ax.text(x * 1.1, 3e-5, label, rotation=90, va="bottom", fontsize=8)
        ax.axhline(0.01, color="grey", ls=":", lw=0.8)
        ax.text(1.2e-3, 0.011, "p99", fontsize=8, color="grey")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlim(1e-3, 1e3)
        ax.set_ylim(1e-5, 1.5)
        ax.set_xlabel("ms")
        ax.set_ylabel("fraction later than x")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.2)
        ax.legend(loc="lower left", fontsize=8)
    host = report["host"]["before"]
    fig.suptitle(f"hil timing: {report['engine']}, {report['duration_s']:g} s at 1x, rt "
                 f"priority {report['rt_priority']}, load average {host['loadavg_1min']:.1f}",
                 fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(report: dict[str, Any], rows: list[dict[str, Any]], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({**report, "targets": rows, "qualifies": qualifies(rows)},
                               indent=2, default=str) + "\n")


def main_progress(label: str) -> Callable[[float, float], None]:
    def progress(t_s: float, duration_s: float) -> None:
        print(f"{label}: t = {t_s:6.1f} / {duration_s:.0f} s", file=sys.stderr, flush=True)
    return progress
