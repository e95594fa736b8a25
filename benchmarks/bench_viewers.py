"""Benchmark: the viewers on a bench run and a chain run (on demand): the MCAP
export's size and time, and the live server's CPU per forwarded sample.

    .venv/bin/python benchmarks/bench_viewers.py [--duration 50] [--repeat 3]
        [--car TESLA_MODEL_3] [--keep DIR]

Runs ``hil run --scenario round`` and ``hil run --car CAR`` (embedded, simulated
clock, no plots) once each, then exports each run folder ``--repeat`` times
with :func:`hil.viewers.mcap_export.write_mcap`, and prints per run: messages,
channels, file size, the uncompressed JSON bytes, and the export's CPU time
(``time.process_time``) and wall time, median [min–max] over the repeats
(imports excluded: the first, untimed export loads them). The largest
channels by bytes follow.

Live: the telemetry the run would publish on Zenoh (the bridge's topics of
its bus log, the sink's internals, trigger events and, for a chain run,
``car/truth``, each with its envelope, JSON-encoded) is fed ``--repeat`` times
to :class:`hil.viewers.live.LiveForwarder` logging to foxglove-sdk channels
(no client attached); CPU per sample = validate + forward + derive (events,
reference, the 3D channels). Timings depend on the host's load: compare runs
measured in one invocation.
"""
from __future__ import annotations

import argparse
import collections
import statistics
import sys
import tempfile
import time
from pathlib import Path


def _run(argv: list[str]) -> None:
    from hil.cli import main

    status = main(argv)
    if status != 0:
        raise SystemExit(f"hil {' '.join(argv)}: exit {status}")


def _spread(values: list[float], unit: str, digits: int = 2) -> str:
    return (f"{statistics.median(values):.{digits}f} [{min(values):.{digits}f}–"
            f"{max(values):.{digits}f}] {unit}")


def measure(run_dir: Path, target: Path, repeat: int) -> dict:
    from mcap.reader import make_reader

    from hil.viewers.mcap_export import write_mcap

    write_mcap(run_dir, target)  # imports, caches
    cpu, wall = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        summary = write_mcap(run_dir, target)
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - t0)
    by_topic: collections.Counter = collections.Counter()
    with open(target, "rb") as handle:
        for _, channel, message in make_reader(handle).iter_messages():
            by_topic[channel.topic] += len(message.data)
    return {"messages": summary.messages, "channels": len(summary.by_topic),
            "size_mb": target.stat().st_size / 1e6, "json_mb": sum(by_topic.values()) / 1e6,
            "cpu_s": cpu, "wall_s": wall, "largest": by_topic.most_common(6)}


def telemetry(run_dir: Path) -> list[tuple[str, bytes]]:
    """(key, payload bytes) of what the run publishes, in a plausible order."""
    import json

    from hil.common.codec import Codec
    from hil.viewers import mcap_export as mx

    sent: list[tuple[str, bytes]] = []
    seq: collections.Counter = collections.Counter()

    def add(topic: str, payload: dict) -> None:
        seq[topic] += 1
        body = {"wall_time_s": 1797132670.5, "seq": seq[topic] - 1, **payload}
        sent.append((f"hil/bench1/{topic}", mx.encode(body)))

    run_info = json.loads((run_dir / "run.json").read_text())
    add("run/metadata", {"scenario": run_info["scenario"], "controller": run_info["controller"],
                         "trigger_mode": run_info["trigger_mode"], "parameters": {}})
    for topic, _, payload in mx.bus_messages(mx.find_bus_log(run_dir), Codec(), 500_000, {}):
        if topic in mx.BRIDGE_TOPICS:
            add(topic, payload)
    header, rows = mx.read_samples(run_dir / "samples.csv")
    truth = mx.read_truth(run_dir / "truth.csv") if (run_dir / "truth.csv").is_file() else []
    from hil.telemetry.payloads import json_safe, truth_payload

    for k, row in enumerate(rows):
        sample, internals, _ = mx.sample_payloads(header, row)
        add("controller/internals", json_safe(internals))
        if truth:
            add("car/truth", json_safe(truth_payload(truth[k], sample)))
    for trigger in mx.read_triggers(run_dir / "triggers.csv"):
        if trigger["kind"] == "trigger":
            add("controller/trigger", json_safe({k: v for k, v in trigger.items()
                                                 if k != "kind"}))
    return sent


def measure_live(run_dir: Path, repeat: int) -> dict:
    import foxglove

    from hil.viewers.live import LiveForwarder, SampleValidator, live_schema
    from hil.viewers.mcap_export import ChannelSet

    samples = telemetry(run_dir)
    cpu = []
    for _ in range(repeat + 1):  # the first builds the validators, the schemas
        forwarder = LiveForwarder(ChannelSet(foxglove.Context(), live_schema),
                                  SampleValidator("hil", "bench1"))
        c0 = time.process_time()
        for key, raw in samples:
            forwarder.handle(key, raw, time.time_ns())
        cpu.append((time.process_time() - c0) / len(samples) * 1e6)
        stats = forwarder.stats()
        if stats["refused"]:
            raise SystemExit(f"refused: {stats['refused']} ({stats['last_refusal']})")
    return {"samples": len(samples), "derived": stats["derived"], "us": cpu[1:]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=50.0, help="run length [s]")
    parser.add_argument("--repeat", type=int, default=3, help="timed exports per run")
    parser.add_argument("--car", default="TESLA_MODEL_3", help="the chain run's car")
    parser.add_argument("--keep", type=Path, default=None,
                        help="keep the run folders and files here (default: a temp dir)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = args.keep or Path(tmp)
        runs = {"bench (round)": ["run", "--scenario", "round"],
                f"chain ({args.car})": ["run", "--car", args.car]}
        for label, argv in runs.items():
            out = root / label.split()[0]
            _run([*argv, "--duration", str(args.duration), "--no-plots", "--no-busload",
                  "--out", str(out)])
            result = measure(out, root / f"{label.split()[0]}.mcap", args.repeat)
            print(f"{label}, {args.duration:g} s: {result['messages']:,} messages on "
                  f"{result['channels']} channels, {result['size_mb']:.2f} MB "
                  f"({result['json_mb']:.1f} MB of JSON before zstd); export CPU "
                  f"{_spread(result['cpu_s'], 's')}, wall {_spread(result['wall_s'], 's')}")
            print("    largest: " + ", ".join(f"{t.split('/', 3)[-1]} {b / 1e6:.1f} MB"
                                          for t, b in result["largest"]))
            live = measure_live(out, args.repeat)
            print(f"    live: {live['samples']:,} samples (+{live['derived']:,} derived), "
                  f"{_spread(live['us'], 'µs CPU a sample', 1)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
