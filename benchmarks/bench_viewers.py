"""Benchmark: the viewers on a bench run and a chain run (on demand): the MCAP
export's size and time, and the live server's CPU per forwarded sample.

    .venv/bin/python benchmarks/bench_viewers.py [--duration 50] [--repeat 3]
        [--car TESLA_MODEL_3] [--car-bus-hz 20] [--keep DIR]
    .venv/bin/python benchmarks/bench_viewers.py --zenoh-run [--duration 50] [--car ...]

Runs ``hil run --scenario round`` and ``hil run --car CAR`` (embedded, simulated
clock, no plots) once each, then exports each run folder ``--repeat`` times
with :func:`hil.viewers.mcap_export.write_mcap`, and prints per run: messages,
channels, file size, the uncompressed JSON bytes, and the export's CPU time
(``time.process_time``) and wall time, median [min–max] over the repeats
(imports excluded: the first, untimed export loads them). The largest
channels by bytes follow.

Live: the telemetry the run would publish on Zenoh (the bridge's topics of
its bus log, the sink's internals, trigger events and, for a chain run,
``car/truth`` and the car side's ``car/commands`` and ``car_bus/<Message>``,
``adas_bus/<Message>``: the run's car logs through the same
:class:`hil.viewers.dbcdecode.BusSampler` and rate bound as the live chain,
``--car-bus-hz``), each with its envelope, JSON-encoded, is fed ``--repeat``
times to :class:`hil.viewers.live.LiveForwarder` logging to foxglove-sdk
channels (no client attached); CPU per sample = validate + forward + derive
(events, reference, the 3D channels). For a chain run the same is measured
without the car side (what the chain published before it was on Zenoh),
interleaved with the full set, and the payloads per second of run time of
both are printed. Timings depend on the host's load: compare runs measured
in one invocation.

``--zenoh-run``: the real thing instead, once: ``hil router`` on a free
loopback port, :class:`hil.viewers.live.LiveServer` (``--car``) in this
process, ``hil run --car CAR --zenoh`` (embedded, simulated clock) as a
process; prints what the server forwarded per topic group, per second of
run time, and this process's CPU (the server: Zenoh subscriber, validation,
forwarding, foxglove-sdk; no client attached) per forwarded sample. Every
Zenoh session here has multicast scouting off and loopback endpoints
(``hil.telemetry.config``).
"""
from __future__ import annotations

import argparse
import collections
import statistics
import sys
import tempfile
import time
from pathlib import Path


def _run(argv: list[str], done: Path | None = None) -> None:
    """``hil ARGV``; exit 1 with a complete run folder (``done`` written: the run's
    verdict, e.g. a chain run whose law lost the path) still gives data to view."""
    from hil.cli import main

    status = main(argv)
    if status == 1 and done is not None and done.is_file():
        print(f"(hil {' '.join(argv)}: exit 1, the run's verdict; its folder is complete)")
        return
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


def telemetry(run_dir: Path, car_side: bool = True, car_bus_hz: float = 20.0
              ) -> list[tuple[str, bytes]]:
    """(key, payload bytes) of what the run publishes, in a plausible order
    (``car_side``: a chain run's car/commands and car-bus messages too)."""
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
    if car_side and truth:
        add_car_side(run_dir, run_info, add, car_bus_hz)
    return sent


def add_car_side(run_dir: Path, run_info: dict, add, car_bus_hz: float) -> None:
    """What the chain's car side publishes (hil.runner.chain.CarTelemetry): every
    row of car_commands.csv, the car logs' frames the rate bound keeps."""
    import can

    from hil.vehicle.cars import get_profile
    from hil.viewers import mcap_export as mx
    from hil.viewers.dbcdecode import BusSampler, resolve_dbc

    for row in mx.read_car_commands(run_dir, run_info, []):
        add("car/commands", row)
    table = resolve_dbc(get_profile(run_info["car"]).dbc)
    for group in ("car_bus", "adas_bus"):
        log = run_dir / f"{group}.log"
        if log.is_file():
            sampler = BusSampler(table, group, car_bus_hz)
            for msg in can.LogReader(str(log)):
                found = sampler.sample(msg)
                if found is not None:
                    add(*found)


def measure_car_side(run_dir: Path, repeat: int, car_bus_hz: float) -> dict:
    """CPU of the chain's car side publishing (hil.runner.chain.CarTelemetry's work
    in the run's loop, without the sink's deque append): BusSampler on every frame
    of the car logs (the rate bound, then the decode of the frames it keeps)."""
    import json

    import can

    from hil.vehicle.cars import get_profile
    from hil.viewers.dbcdecode import BusSampler, resolve_dbc

    car = json.loads((run_dir / "run.json").read_text())["car"]
    table = resolve_dbc(get_profile(car).dbc)
    logs = {group: list(can.LogReader(str(run_dir / f"{group}.log")))
            for group in ("car_bus", "adas_bus") if (run_dir / f"{group}.log").is_file()}
    frames = sum(len(msgs) for msgs in logs.values())
    cpu = []
    for _ in range(repeat):
        c0 = time.process_time()
        kept = 0
        for group, msgs in logs.items():
            sampler = BusSampler(table, group, car_bus_hz)
            kept += sum(sampler.sample(msg) is not None for msg in msgs)
        cpu.append((time.process_time() - c0) / frames * 1e6)
    return {"frames": frames, "kept": kept, "us": cpu}


def measure_live(run_dir: Path, repeat: int, car_bus_hz: float = 20.0) -> dict:
    """CPU per sample of the forwarder on the run's telemetry; for a chain run also
    without its car side (``before``), the two sets interleaved."""
    import json

    import foxglove

    from hil.viewers.live import LiveForwarder, SampleValidator, live_schema
    from hil.viewers.mcap_export import ChannelSet

    car = json.loads((run_dir / "run.json").read_text()).get("car")
    sets = {"after": telemetry(run_dir, True, car_bus_hz)}
    if car:
        sets["before"] = telemetry(run_dir, False)
    cpu: dict[str, list[float]] = {name: [] for name in sets}
    stats: dict[str, dict] = {}
    for k in range(repeat + 1):  # the first builds the validators, the schemas
        for name, samples in sets.items():
            forwarder = LiveForwarder(ChannelSet(foxglove.Context(), live_schema),
                                      SampleValidator("hil", "bench1"), car=car)
            c0 = time.process_time()
            for key, raw in samples:
                forwarder.handle(key, raw, time.time_ns())
            if k:
                cpu[name].append((time.process_time() - c0) / len(samples) * 1e6)
            stats[name] = forwarder.stats()
            if stats[name]["refused"]:
                raise SystemExit(f"refused: {stats[name]['refused']} "
                                 f"({stats[name]['last_refusal']})")
    return {name: {"samples": len(sets[name]), "derived": stats[name]["derived"],
                   "by_topic": stats[name]["by_topic"], "us": cpu[name]} for name in sets}


def zenoh_run(args: argparse.Namespace) -> int:
    import json
    import socket
    import subprocess

    from hil.telemetry.config import ZenohOptions
    from hil.viewers.live import LiveServer

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{probe.getsockname()[1]}"
    hil = [sys.executable, "-m", "hil"]
    router = subprocess.Popen([*hil, "router", "--listen", endpoint], stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True)
    try:
        for line in router.stdout:  # its "up:" line
            if "up:" in line:
                break
        server = LiveServer(ZenohOptions(connect=(endpoint,)), vehicle="bench1", port=0,
                            car=args.car).start()
        try:
            if not server.wait_subscribed(30.0):
                raise SystemExit("the live server found no router")
            with tempfile.TemporaryDirectory() as tmp:
                out = args.keep or Path(tmp) / "run"
                c0, t0 = time.process_time(), time.perf_counter()
                status = subprocess.run(
                    [*hil, "run", "--car", args.car, "--duration", str(args.duration),
                     "--car-bus-hz", str(args.car_bus_hz), "--no-plots", "--no-busload",
                     "--out", str(out), "--zenoh", "--connect", endpoint],
                    capture_output=True, text=True, check=False).returncode
                if status not in (0, 1) or not (out / "run.json").is_file():
                    raise SystemExit(f"hil run: exit {status}")
                wall = time.perf_counter() - t0
                previous = -1  # the last samples: until the count stops growing
                while server.forwarder.stats()["forwarded"] != previous:
                    previous = server.forwarder.stats()["forwarded"]
                    time.sleep(1.0)
                cpu = time.process_time() - c0
        finally:
            stats = server.stop()
    finally:
        router.terminate()
        router.wait(10)
    groups: collections.Counter = collections.Counter()
    for topic, n in stats["by_topic"].items():
        groups["car bus" if topic.startswith(("car_bus/", "adas_bus/")) else topic] += n
    forwarded = stats["forwarded"]
    print(f"hil run --car {args.car} --zenoh ({args.duration:g} s, car-bus messages at "
          f"{args.car_bus_hz:g} Hz): {forwarded:,} samples forwarded "
          f"({forwarded / args.duration:,.0f} a second of run time), +{stats['derived']:,} "
          f"derived, refused {stats['refused'] or 0}; the run took {wall:.1f} s wall")
    print("    " + ", ".join(f"{g} {n:,}" for g, n in groups.most_common()))
    print(f"    the live server's process: {cpu:.2f} s CPU while the run lasted and drained, "
          f"{cpu / max(forwarded, 1) * 1e6:.1f} µs a forwarded sample")
    print(json.dumps({"forwarded": forwarded, "cpu_s": cpu, "wall_s": wall}))
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=50.0, help="run length [s]")
    parser.add_argument("--repeat", type=int, default=3, help="timed exports per run")
    parser.add_argument("--car", default="TESLA_MODEL_3", help="the chain run's car")
    parser.add_argument("--car-bus-hz", type=float, default=20.0,
                        help="the live car side's rate bound per car-bus message (hil run "
                        "--car-bus-hz; 0: every frame)")
    parser.add_argument("--keep", type=Path, default=None,
                        help="keep the run folders and files here (default: a temp dir)")
    parser.add_argument("--zenoh-run", action="store_true",
                        help="measure a real chain run over a loopback router instead")
    args = parser.parse_args()
    if args.zenoh_run:
        return zenoh_run(args)
    with tempfile.TemporaryDirectory() as tmp:
        root = args.keep or Path(tmp)
        runs = {"bench (round)": ["run", "--scenario", "round"],
                f"chain ({args.car})": ["run", "--car", args.car]}
        for label, argv in runs.items():
            out = root / label.split()[0]
            _run([*argv, "--duration", str(args.duration), "--no-plots", "--no-busload",
                  "--out", str(out)], done=out / "run.json")
            result = measure(out, root / f"{label.split()[0]}.mcap", args.repeat)
            print(f"{label}, {args.duration:g} s: {result['messages']:,} messages on "
                  f"{result['channels']} channels, {result['size_mb']:.2f} MB "
                  f"({result['json_mb']:.1f} MB of JSON before zstd); export CPU "
                  f"{_spread(result['cpu_s'], 's')}, wall {_spread(result['wall_s'], 's')}")
            print("    largest: " + ", ".join(f"{t.split('/', 3)[-1]} {b / 1e6:.1f} MB"
                                          for t, b in result["largest"]))
            live = measure_live(out, args.repeat, args.car_bus_hz)
            for name, result in live.items():
                what = ("live" if len(live) == 1 else
                        f"live with the car side (car/commands, car-bus messages at "
                        f"{args.car_bus_hz:g} Hz)" if name == "after" else
                        "live without the car side (before)")
                car_topics = {t: n for t, n in result["by_topic"].items()
                              if t.startswith(("car_bus/", "adas_bus/", "car/commands"))}
                print(f"    {what}: {result['samples']:,} samples "
                      f"({result['samples'] / args.duration:,.0f} payloads/s of run time; "
                      f"+{result['derived']:,} derived), "
                      f"{_spread(result['us'], 'µs CPU a sample', 1)}, "
                      f"{statistics.median(result['us']) * result['samples'] / 1e6:.2f} s CPU "
                      f"for the run")
                if car_topics:
                    print(f"        car side: {sum(car_topics.values()):,} samples on "
                          f"{len(car_topics)} topics: " + ", ".join(
                              f"{t} {n}" for t, n in sorted(car_topics.items())))
            if len(live) == 2:
                side = measure_car_side(out, args.repeat, args.car_bus_hz)
                print(f"    car side publishing (BusSampler in the run's loop): "
                      f"{side['frames']:,} car-bus frames -> {side['kept']:,} samples, "
                      f"{_spread(side['us'], 'µs CPU a frame', 2)}, "
                      f"{statistics.median(side['us']) * side['frames'] / 1e6:.3f} s CPU "
                      "for the run")
                ratios = [a / b for a, b in zip(live["after"]["us"], live["before"]["us"])]
                print(f"    CPU a sample after/before: {_spread(ratios, '', 2)}; "
                      f"payloads ×{live['after']['samples'] / live['before']['samples']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
