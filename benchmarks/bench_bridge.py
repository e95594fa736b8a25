"""Benchmark: the CAN -> Zenoh bridge, and what telemetry costs the controller.

    .venv/bin/python benchmarks/bench_bridge.py [--rate 4000] [--seconds 10]
        [--repeat 3] [--controller-steps 1500] [--skip-controller] [--skip-bridge]

Three processes on loopback: a router (``hil router``), the bench (this
process: a python-can ``virtual`` bus, a frame generator thread and the
bridge listening on the bus) and a subscriber process (a zenoh client).

1. ``paced``: the generator sends ``--rate`` frames/s (a fully loaded
   500 kbit/s bus is about 4,000 8-byte frames/s) in 1 ms batches on
   absolute deadlines for ``--seconds``; the frame mix is state pairs,
   traction, steering, heartbeat and status frames (every one published).
   Reported: frames decoded/s, samples published/s, drops (bridge queue
   and samples the subscriber missed), CAN-to-subscriber latency p50/p99
   (frame send time on the bus, ``Message.timestamp``, to the subscriber's
   receive callback; one machine, one wall clock).
2. ``burst``: the same mix pushed through ``Bridge.handle`` as fast as
   possible: decode + queue rate, and the publisher's drain rate.
3. ``controller``: the ET-ACC step + telemetry publish per sample, paced at
   100 Hz, with NullSink and with ZenohSink (connected, a subscriber
   listening): p50/p90/p99 of step+publish time, and the change in %.
4. ``loop``: the real controller node (``controller_app/loop.py``) in an
   embedded ``hil run --realtime``, NullSink vs ZenohSink: the node's own
   latency percentiles (controller_summary.json).
5. ``validate`` (no zenoh; ``--validate-only`` runs just this): the samples
   the bridge publishes for the same frame mix, serialised as the publisher
   does, through ``hil.telemetry.validate.SampleValidator.check`` and
   through ``MonitorModel.ingest`` (what ``hil monitor`` does per sample), as
   fast as possible: samples/s, next to ``json.loads`` alone and to
   ``jsonschema`` (target: well above 4,000 samples/s, a full 500 kbit/s bus).

Every figure is the median over ``--repeat`` runs. Targets (issue 6): about
4,000 frames/s with zero drops, p99 latency < 5 ms, controller latency
percentiles changed by < 10 %; (issue 9) every sample validated at 4,000/s.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

VEHICLE = "benchmark"
PUBLISHER_TUNING: dict[str, Any] = {}  # experiments: wake_threshold, poll_s
WARMUP_S = 1.0  # paced sending before the measurement starts [s]


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


# ------------------------------------------------------------ subscriber role
def subscriber_main(endpoint: str, out_path: str, topics: str) -> int:
    """Collect receive latency of every bus-derived sample until 'done'."""
    import zenoh

    from hil.telemetry.config import ZenohOptions, build_config
    from hil.telemetry.validate import Rejected, SampleValidator

    session = zenoh.open(build_config(ZenohOptions(connect=(endpoint,)), "client"))
    latencies: list[float] = []
    counts: dict[str, int] = {}
    done = threading.Event()
    base = f"hil/{VEHICLE}/"
    lock = threading.Lock()
    validator = SampleValidator()  # every subscriber of the project validates

    def on_sample(sample: Any) -> None:
        now = time.time()
        key = str(sample.key_expr)
        topic = key[len(base):]
        if topic == "control/done":  # the benchmark's own control key, not telemetry
            done.set()
            return
        try:
            payload = validator.check(topic, sample.payload.to_bytes())
        except Rejected as exc:
            with lock:
                counts[f"rejected/{exc.reason}"] = counts.get(f"rejected/{exc.reason}", 0) + 1
            return
        with lock:
            counts[topic] = counts.get(topic, 0) + 1
            if "bus_time_s" in payload and topic in ("state", "command/traction",
                                                     "command/steering", "heartbeat",
                                                     "status"):
                latencies.append(now - payload["bus_time_s"])

    def on_control(sample: Any) -> None:
        command = sample.payload.to_bytes().decode(errors="replace")
        if command == "reset":
            with lock:
                latencies.clear()
                counts.clear()
        elif command == "report":
            with lock:
                report = {"counts": dict(counts), "latencies_s": list(latencies)}
            with open(out_path, "w") as handle:
                json.dump(report, handle)
            session.put(f"hil/{VEHICLE}/control/reported", "ok")
        elif command == "quit":
            done.set()

    subs = [session.declare_subscriber(f"hil/{VEHICLE}/{t}", on_sample)
            for t in topics.split(",")]
    subs.append(session.declare_subscriber(f"hil/{VEHICLE}/control/cmd", on_control))
    print("subscriber ready", flush=True)
    done.wait(600)
    for sub in subs:
        sub.undeclare()
    session.close()
    return 0


class SubscriberProcess:
    def __init__(self, endpoint: str, workdir: Path, topics: str) -> None:
        import zenoh

        from hil.telemetry.config import ZenohOptions, build_config

        self.out = workdir / "subscriber.json"
        self.process = subprocess.Popen(
            [sys.executable, __file__, "--role", "subscriber", "--endpoint", endpoint,
             "--out", str(self.out), "--topics", topics],
            stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        assert self.process.stdout is not None
        line = self.process.stdout.readline()
        if "ready" not in line:
            raise RuntimeError(f"subscriber did not start: {line!r}")
        self.session = zenoh.open(build_config(ZenohOptions(connect=(endpoint,)), "client"))
        self.reported = threading.Event()
        self._sub = self.session.declare_subscriber(f"hil/{VEHICLE}/control/reported",
                                                    lambda s: self.reported.set())
        self._pub = self.session.declare_publisher(f"hil/{VEHICLE}/control/cmd")
        deadline = time.monotonic() + 10
        while not self._pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.02)

    def command(self, text: str) -> None:
        self._pub.put(text)

    def report(self) -> dict[str, Any]:
        self.reported.clear()
        self.command("report")
        if not self.reported.wait(30):
            raise RuntimeError("subscriber did not report")
        return json.loads(self.out.read_text())

    def close(self) -> None:
        self.command("quit")
        try:
            self.process.wait(10)
        except subprocess.TimeoutExpired:
            self.process.kill()
        self._sub.undeclare()
        self._pub.undeclare()
        self.session.close()


# ------------------------------------------------------------------ frame mix
class Generator:
    """Frames of the benchmark mix, counters and CRC right."""

    def __init__(self, codec: Any) -> None:
        self.codec = codec
        self.k = 0
        self.counters = {"state": 0, "traction": 0, "steering": 0, "hb": 0, "status": 0}
        self.expected: dict[str, int] = {}

    def batch(self, n: int) -> list[Any]:
        from hil.common.codec import (
            ControllerHeartbeat,
            PlantMotion,
            PlantPose,
            PlantStatus,
            SteeringCommand,
            TractionCommand,
        )

        out = []
        c = self.counters
        while len(out) < n:
            slot = self.k % 20
            self.k += 1
            if slot < 8:  # 8 state pairs per 40 frames
                cnt = c["state"]
                c["state"] = (cnt + 1) % 16
                out.append(self.codec.encode(PlantPose(x_m=0.01 * self.k, y_m=1.0,
                                                       counter=cnt)))
                out.append(self.codec.encode(PlantMotion(psi_rad=0.1, u_mps=5.0, v_mps=0.0,
                                                         r_radps=0.01, counter=cnt)))
                self._count("state")
            elif slot < 13:
                c["traction"] = (c["traction"] + 1) % 16
                out.append(self.codec.encode(TractionCommand(traction_n=100.0,
                                                             counter=c["traction"])))
                self._count("command/traction")
            elif slot < 18:
                c["steering"] = (c["steering"] + 1) % 16
                out.append(self.codec.encode(SteeringCommand(steering_rad=0.01,
                                                             counter=c["steering"])))
                self._count("command/steering")
            elif slot == 18:
                c["hb"] = (c["hb"] + 1) % 16
                out.append(self.codec.encode(ControllerHeartbeat(
                    mode="running", armed=True, trigger_mode="event", counter=c["hb"])))
                self._count("heartbeat")
            else:
                c["status"] = (c["status"] + 1) % 16
                out.append(self.codec.encode(PlantStatus(safe_state=False, supervision="active",
                                                         fault="none",
                                                         rejected_frames=0, overruns=0,
                                                         counter=c["status"])))
                self._count("status")
        return out

    def _count(self, topic: str) -> None:
        self.expected[topic] = self.expected.get(topic, 0) + 1


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


# ---------------------------------------------------------------- 1. paced
def run_paced(endpoint: str, subscriber: SubscriberProcess, rate: float,
              seconds: float) -> dict[str, Any]:
    import can

    from hil.common.codec import Codec
    from hil.telemetry.bridge import Bridge
    from hil.telemetry.config import ZenohOptions
    from hil.telemetry.keys import KeySpace
    from hil.telemetry.publisher import QueuedPublisher

    codec = Codec()
    channel = f"bench-{os.getpid()}-{time.monotonic_ns()}"
    tx = can.Bus(interface="virtual", channel=channel)
    rx = can.Bus(interface="virtual", channel=channel, rx_queue_size=0)
    publisher = QueuedPublisher(KeySpace("hil", VEHICLE), ZenohOptions(connect=(endpoint,)),
                                name="bench-bridge", **PUBLISHER_TUNING)
    bridge = Bridge(publisher, codec, busload_windows=(1.0,))
    to_put: list[float] = []  # frame on the bus -> the publisher thread takes it (in-process)

    def observe(topic: str, payload: dict[str, Any]) -> None:
        if "bus_time_s" in payload:
            to_put.append(time.time() - payload["bus_time_s"])

    publisher.observe = observe
    publisher.start()
    publisher.wait_session(10)
    gen = Generator(codec)
    # warm up: publishers declared, subscriber matched
    for msg in gen.batch(40):
        bridge.handle(msg)
    publisher.flush(5)
    time.sleep(1.0)
    stop = threading.Event()
    listener = threading.Thread(target=bridge.run, args=(rx, stop), kwargs={"poll_s": 0.05})
    listener.start()
    per_ms = rate / 1000.0

    def send_paced(duration_s: float) -> tuple[int, float]:
        start = time.perf_counter()
        sent = 0
        owed = 0.0
        k = 0
        while True:
            deadline = start + k * 0.001
            now = time.perf_counter()
            if now - start >= duration_s:
                break
            if deadline > now:
                time.sleep(deadline - now)
            owed += per_ms
            n = int(owed)
            owed -= n
            for msg in gen.batch(n) if n else ():
                tx.send(msg)
            sent += n
            k += 1
        return sent, time.perf_counter() - start

    send_paced(WARMUP_S)  # start-up transient (threads, first routes): not measured
    time.sleep(0.5)
    publisher.flush(10)
    subscriber.command("reset")
    time.sleep(0.3)
    gen.expected.clear()
    base_stats = bridge.stats()
    to_put.clear()
    sent, elapsed = send_paced(seconds)
    time.sleep(0.5)
    stop.set()
    listener.join(5)
    publisher.flush(10)
    time.sleep(1.0)
    stats = bridge.stats()
    report = subscriber.report()
    publisher.close()
    tx.shutdown()
    rx.shutdown()
    decoded = stats["decoded"] - base_stats["decoded"]
    published = stats["published"] - base_stats["published"]
    expected = sum(gen.expected.values())
    received = sum(report["counts"].get(t, 0) for t in gen.expected)
    lat = report["latencies_s"]
    return {"frames_sent": sent, "frames_per_s": sent / elapsed,
            "decoded_per_s": decoded / elapsed, "published_per_s": published / elapsed,
            "queue_drops": stats["queue_drops"] - base_stats["queue_drops"],
            "expected_samples": expected, "received_samples": received,
            "missed_samples": expected - received,
            "rejected_samples": sum(n for t, n in report["counts"].items()
                                    if t.startswith("rejected/")),
            "latency_p50_ms": pct(lat, 50) * 1e3, "latency_p99_ms": pct(lat, 99) * 1e3,
            "latency_max_ms": max(lat) * 1e3 if lat else math.nan,
            "bridge_p50_ms": pct(to_put, 50) * 1e3, "bridge_p99_ms": pct(to_put, 99) * 1e3,
            "loadavg_1min": os.getloadavg()[0]}


# ---------------------------------------------------------------- 2. burst
def run_burst(endpoint: str, frames: int) -> dict[str, Any]:
    from hil.common.codec import Codec
    from hil.telemetry.bridge import Bridge
    from hil.telemetry.config import ZenohOptions
    from hil.telemetry.keys import KeySpace
    from hil.telemetry.publisher import QueuedPublisher

    codec = Codec()
    publisher = QueuedPublisher(KeySpace("hil", VEHICLE), ZenohOptions(connect=(endpoint,)),
                                capacity=frames + 100, name="bench-burst")
    bridge = Bridge(publisher, codec, busload_windows=(1.0,))
    publisher.start()
    publisher.wait_session(10)
    msgs = Generator(codec).batch(frames)
    for i, msg in enumerate(msgs):
        msg.timestamp = 1000.0 + i * 0.00025
    base = publisher.published
    start = time.perf_counter()
    for msg in msgs:
        bridge.handle(msg)
    handled = time.perf_counter() - start
    publisher.flush(120)
    drained = time.perf_counter() - start
    published = publisher.published - base
    publisher.close()
    return {"frames": frames, "decode_queue_per_s": frames / handled,
            "end_to_end_frames_per_s": frames / drained,
            "published_per_s": published / drained}


# -------------------------------------------------------------- 5. validate
def bridge_samples(frames: int) -> list[tuple[str, bytes]]:
    """(topic, bytes) of what the bridge publishes for ``frames`` frames of the
    mix, serialised like QueuedPublisher._publish."""
    from hil.common.codec import Codec
    from hil.telemetry.bridge import Bridge
    from hil.telemetry.config import ZenohOptions
    from hil.telemetry.keys import KeySpace
    from hil.telemetry.payloads import json_safe
    from hil.telemetry.publisher import QueuedPublisher

    codec = Codec()
    publisher = QueuedPublisher(KeySpace("hil", VEHICLE), ZenohOptions(),
                                capacity=frames + 1000, name="bench-validate")  # never started
    bridge = Bridge(publisher, codec, busload_windows=(0.1, 1.0))
    for i, msg in enumerate(Generator(codec).batch(frames)):
        msg.timestamp = 1000.0 + i * 0.00025
        bridge.handle(msg)
    bridge.flush_busload()
    return [(topic, json.dumps(json_safe(payload), allow_nan=False,
                               separators=(",", ":")).encode())
            for topic, payload in list(publisher._queue)]  # noqa: SLF001 - what it would put


def run_validate(frames: int) -> dict[str, Any]:
    from hil.telemetry import schema
    from hil.telemetry.monitor import MonitorModel
    from hil.telemetry.validate import SampleValidator

    samples = bridge_samples(frames)
    validator = SampleValidator()
    start = time.perf_counter()
    for topic, data in samples:
        validator.check(topic, data)
    checked = time.perf_counter() - start
    model = MonitorModel()
    keys = [(f"hil/{VEHICLE}/{topic}", data) for topic, data in samples]
    start = time.perf_counter()
    for key, data in keys:
        model.ingest(key, data, 0.0)
    ingested = time.perf_counter() - start
    assert model.vehicles[VEHICLE].invalid == 0 and model.vehicles[VEHICLE].samples == len(samples)
    start = time.perf_counter()
    for _, data in samples:
        json.loads(data)
    loads = time.perf_counter() - start
    few = samples[:300]
    start = time.perf_counter()
    for topic, data in few:
        schema.validate(topic, json.loads(data))
    js = time.perf_counter() - start
    topics: dict[str, int] = {}
    for topic, _ in samples:
        topics[topic] = topics.get(topic, 0) + 1
    return {"samples": len(samples), "validate_per_s": len(samples) / checked,
            "validate_us": 1e6 * checked / len(samples),
            "ingest_per_s": len(samples) / ingested,
            "ingest_us": 1e6 * ingested / len(samples),
            "json_loads_per_s": len(samples) / loads,
            "jsonschema_per_s": len(few) / js, "topics": topics,
            "loadavg_1min": os.getloadavg()[0]}


# ------------------------------------------------------------- 3. controller
def run_controller(endpoint: str, steps: int, sink_kind: str) -> dict[str, Any]:
    from controller_app.law import make_controller
    from controller_app.law.reference import get_scenario
    from controller_app.law.types import Measurement
    from hil.common.telemetry import NullSink
    from hil.telemetry.config import ZenohOptions
    from hil.telemetry.keys import KeySpace
    from hil.telemetry.sink import ZenohSink
    from plant_emulator.model import VehicleParams, rk4_step

    scenario = get_scenario("round")
    controller = make_controller("et-acc")
    params = VehicleParams()
    state = np.array(scenario.initial_state, dtype=float)
    if sink_kind == "zenoh":
        sink: Any = ZenohSink(KeySpace("hil", VEHICLE), ZenohOptions(connect=(endpoint,)))
        sink.wait_session(10)
    else:
        sink = NullSink()
    times: list[float] = []
    period = 0.01
    start = time.perf_counter()
    traction = steering = 0.0
    last_event = {"traction": None, "steering": None}
    for k in range(steps):
        deadline = start + k * period
        now = time.perf_counter()
        if deadline > now:
            time.sleep(deadline - now)
        t = k * period
        measurement = Measurement(*map(float, state))
        reference = scenario.reference(t)
        t0 = time.perf_counter()
        out = controller.step(t, measurement, reference)
        for channel, flag, value in (("traction", out.traction_sent, out.traction_n),
                                     ("steering", out.steering_sent, out.steering_rad)):
            if flag:
                last = last_event[channel]
                last_event[channel] = t
                sink.publish("controller/trigger", {
                    "t_s": t, "channel": channel, "value": value, "law_value": value,
                    "inter_event_s": float("nan") if last is None else t - last,
                    "counter": k % 16, "kind": "trigger"})
        sink.publish("controller/internals", {"t_s": t, **out.internals})
        times.append(time.perf_counter() - t0)
        traction, steering = out.traction_n, out.steering_rad
        for _ in range(10):  # plant at 1 kHz between samples (model (5), RK4)
            state = rk4_step(t, state, traction, steering, 0.001, params)
    drops = 0
    if sink_kind == "zenoh":
        sink.publisher.flush(5)
        drops = sink.stats()["queue_drops"]
        sink.close()
    return {"p50_us": pct(times, 50) * 1e6, "p90_us": pct(times, 90) * 1e6,
            "p99_us": pct(times, 99) * 1e6, "steps": steps, "drops": drops}


# ------------------------------------------------------ 4. the real control loop
def run_loop(endpoint: str, seconds: float, sink_kind: str, workdir: Path) -> dict[str, Any]:
    """An embedded ``hil run`` paced at 1x wall time (``--realtime``): plant,
    controller (``controller_app.loop.ControllerNode``) and recorder on a
    virtual bus; the controller's own latency figures from
    controller_summary.json (state frame received -> last command sent, and
    -> sample done), with NullSink or ZenohSink."""
    from hil.runner.embedded import run_embedded
    from hil.runner.options import RunOptions
    from hil.telemetry.config import ZenohOptions
    from hil.telemetry.keys import KeySpace
    from hil.telemetry.sink import ZenohSink

    sink = None
    if sink_kind == "zenoh":
        sink = ZenohSink(KeySpace("hil", VEHICLE), ZenohOptions(connect=(endpoint,)))
        sink.wait_session(10)
    run_dir = workdir / f"loop-{sink_kind}-{time.monotonic_ns()}"
    try:
        run_embedded(RunOptions(scenario="round", controller="et-acc", run_dir=run_dir,
                                duration_s=seconds, realtime=True, sink=sink))
    finally:
        if sink is not None:
            sink.close()
    summary = json.loads((run_dir / "controller_summary.json").read_text())
    return {"latency_p50_ms": summary["latency_ms"]["p50"],
            "latency_p99_ms": summary["latency_ms"]["p99"],
            "compute_p50_ms": summary["compute_ms"]["p50"],
            "compute_p99_ms": summary["compute_ms"]["p99"],
            "samples": summary["samples"],
            "drops": sink.stats()["queue_drops"] if sink is not None else 0}


def median_of(runs: list[dict[str, Any]]) -> dict[str, Any]:
    return {key: statistics.median(r[key] for r in runs) for key in runs[0]
            if isinstance(runs[0][key], (int, float))}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--role", default="bench", choices=("bench", "subscriber"))
    parser.add_argument("--endpoint", default=None)
    parser.add_argument("--out", default=None)
    parser.add_argument("--topics", default="state,command/*,heartbeat,status,control/done")
    parser.add_argument("--rate", type=float, default=4000.0, help="frames/s (paced run)")
    parser.add_argument("--seconds", type=float, default=10.0, help="paced run length")
    parser.add_argument("--burst-frames", type=int, default=40000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--controller-steps", type=int, default=1500)
    parser.add_argument("--loop-repeat", type=int, default=5,
                        help="real-time hil runs per sink (the loop figures are noisy)")
    parser.add_argument("--loop-seconds", type=float, default=10.0,
                        help="scenario time of each real-time hil run (0: skip)")
    parser.add_argument("--skip-bridge", action="store_true")
    parser.add_argument("--skip-controller", action="store_true")
    parser.add_argument("--skip-validate", action="store_true")
    parser.add_argument("--validate-only", action="store_true",
                        help="only the validation figures (no router, no zenoh)")
    parser.add_argument("--validate-frames", type=int, default=40000)
    parser.add_argument("--json", default=None, help="also write the results here")
    args = parser.parse_args()
    if args.role == "subscriber":
        return subscriber_main(args.endpoint, args.out, args.topics)

    import tempfile

    if args.validate_only:
        return print_validate([run_validate(args.validate_frames) for _ in range(args.repeat)],
                              args.json)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen([sys.executable, "-m", "hil", "router", "--listen", endpoint],
                              stdout=subprocess.PIPE, text=True)
    assert router.stdout is not None
    if "up:" not in router.stdout.readline():
        raise RuntimeError("router did not start")
    results: dict[str, Any] = {"endpoint": endpoint, "cpu_count": os.cpu_count(),
                               "loadavg_start": os.getloadavg()}
    workdir = Path(tempfile.mkdtemp(prefix="bench_bridge_"))
    subscriber = SubscriberProcess(endpoint, workdir, args.topics)
    try:
        if not args.skip_bridge:
            paced = [run_paced(endpoint, subscriber, args.rate, args.seconds)
                     for _ in range(args.repeat)]
            results["paced_runs"] = paced
            results["paced"] = median_of(paced)
            burst = [run_burst(endpoint, args.burst_frames) for _ in range(args.repeat)]
            results["burst"] = median_of(burst)
        if not args.skip_controller:
            runs: dict[str, list] = {"null": [], "zenoh": []}
            for _ in range(args.repeat):  # interleaved, so drift hits both alike
                for kind in ("null", "zenoh"):
                    runs[kind].append(run_controller(endpoint, args.controller_steps, kind))
            null, zen = median_of(runs["null"]), median_of(runs["zenoh"])
            results["controller"] = {
                "null": null, "zenoh": zen,
                "change_percent": {q: 100.0 * (zen[q] - null[q]) / null[q]
                                   for q in ("p50_us", "p90_us", "p99_us")}}
        if not args.skip_controller and args.loop_seconds > 0:
            loops: dict[str, list] = {"null": [], "zenoh": []}
            for _ in range(args.loop_repeat):
                for kind in ("null", "zenoh"):
                    loops[kind].append(run_loop(endpoint, args.loop_seconds, kind, workdir))
            null, zen = median_of(loops["null"]), median_of(loops["zenoh"])
            results["loop_runs"] = loops
            results["loop"] = {
                "null": null, "zenoh": zen,
                "null_range": {q: [min(r[q] for r in loops["null"]),
                                   max(r[q] for r in loops["null"])]
                               for q in ("latency_p50_ms", "latency_p99_ms", "compute_p50_ms",
                                         "compute_p99_ms")},
                "change_percent": {q: 100.0 * (zen[q] - null[q]) / null[q] for q in (
                    "latency_p50_ms", "latency_p99_ms", "compute_p50_ms", "compute_p99_ms")}}
    finally:
        subscriber.close()
        router.terminate()
        router.wait(10)

    results["loadavg_end"] = os.getloadavg()
    print(f"machine: {os.cpu_count()} CPUs, load average at start "
          f"{results['loadavg_start'][0]:.2f}, at end {results['loadavg_end'][0]:.2f} "
          "(other work on the machine inflates the tails)")
    if "paced" in results:
        p = results["paced"]
        print(f"paced {args.rate:.0f} frames/s x {args.seconds:.0f} s (median of {args.repeat}):")
        print(f"  sent {p['frames_per_s']:8.0f} frames/s   decoded {p['decoded_per_s']:8.0f}/s   "
              f"published {p['published_per_s']:8.0f} samples/s")
        print(f"  drops: bridge queue {p['queue_drops']:.0f}, samples missed at the "
              f"subscriber {p['missed_samples']:.0f} of {p['expected_samples']:.0f}"
              f"   (target 0); refused by the subscriber's validation "
              f"{p['rejected_samples']:.0f}")
        print(f"  CAN-to-subscriber latency p50 {p['latency_p50_ms']:.2f} ms   "
              f"p99 {p['latency_p99_ms']:.2f} ms   (target p99 < 5 ms)   "
              f"max {p['latency_max_ms']:.1f} ms")
        print(f"  of which CAN -> publisher thread (in the bridge process): p50 "
              f"{p['bridge_p50_ms']:.2f} ms   p99 {p['bridge_p99_ms']:.2f} ms")
        print("  per run: " + ", ".join(
            f"p99 {r['latency_p99_ms']:.1f} ms @ load {r['loadavg_1min']:.1f}"
            for r in results["paced_runs"]))
        b = results["burst"]
        print(f"burst {args.burst_frames} frames: decode+queue {b['decode_queue_per_s']:8.0f} "
              f"frames/s, end to end (queue drained) {b['end_to_end_frames_per_s']:8.0f} "
              "frames/s")
    if "controller" in results:
        c = results["controller"]
        print(f"controller step + publish at 100 Hz, {args.controller_steps} steps "
              f"(median of {args.repeat}):")
        for q in ("p50_us", "p90_us", "p99_us"):
            print(f"  {q[:3]}: NullSink {c['null'][q]:7.1f} µs   ZenohSink {c['zenoh'][q]:7.1f} µs"
                  f"   change {c['change_percent'][q]:+6.1f} %   (target < 10 %)")
        print(f"  ZenohSink queue drops: {c['zenoh']['drops']:.0f}")
    if "loop" in results:
        c = results["loop"]
        print(f"hil run --realtime ({args.loop_seconds:.0f} s, controller_app.loop), "
              f"controller latency (median of {args.loop_repeat}, interleaved):")
        for q, label in (("latency_p50_ms", "state rx -> command sent p50"),
                         ("latency_p99_ms", "state rx -> command sent p99"),
                         ("compute_p50_ms", "state rx -> sample done  p50"),
                         ("compute_p99_ms", "state rx -> sample done  p99")):
            lo, hi = c["null_range"][q]
            print(f"  {label}: NullSink {c['null'][q] * 1e3:7.1f} µs   ZenohSink "
                  f"{c['zenoh'][q] * 1e3:7.1f} µs   change {c['change_percent'][q]:+6.1f} %"
                  f"   (NullSink runs {lo * 1e3:.0f}-{hi * 1e3:.0f} µs)")
        print(f"  ZenohSink queue drops: {c['zenoh']['drops']:.0f}")
    if not args.skip_validate:
        results["validate_runs"] = [run_validate(args.validate_frames)
                                    for _ in range(args.repeat)]
        print_validate(results["validate_runs"], None)
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(results, handle, indent=2)
    return 0


def print_validate(runs: list[dict[str, Any]], json_path: str | None) -> int:
    keys = ("validate_per_s", "validate_us", "ingest_per_s", "ingest_us", "json_loads_per_s",
            "jsonschema_per_s")
    med = {k: statistics.median(r[k] for r in runs) for k in keys}
    rng = {k: (min(r[k] for r in runs), max(r[k] for r in runs)) for k in keys}
    print(f"validation of every sample ({runs[0]['samples']} bridge samples: "
          f"{runs[0]['topics']}; median of {len(runs)}, load {runs[0]['loadavg_1min']:.1f}):")
    print(f"  SampleValidator.check  {med['validate_per_s']:9.0f} samples/s "
          f"({med['validate_us']:.1f} µs each; runs {rng['validate_per_s'][0]:.0f}-"
          f"{rng['validate_per_s'][1]:.0f}/s)   (target >= 4,000/s)")
    print(f"  MonitorModel.ingest    {med['ingest_per_s']:9.0f} samples/s "
          f"({med['ingest_us']:.1f} µs each; runs {rng['ingest_per_s'][0]:.0f}-"
          f"{rng['ingest_per_s'][1]:.0f}/s)")
    print(f"  for scale: json.loads alone {med['json_loads_per_s']:.0f}/s, jsonschema "
          f"{med['jsonschema_per_s']:.0f}/s; check/loads time ratio "
          f"{med['json_loads_per_s'] / med['validate_per_s']:.2f}")
    if json_path:
        with open(json_path, "w") as handle:
            json.dump({"validate_runs": runs}, handle, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
