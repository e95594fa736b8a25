"""The memory bounds of issue 20, item 4, each measured (tracemalloc: the
Python heap, numpy included), run on demand:

    .venv/bin/python benchmarks/bench_bounds.py [--quick]

1. bus-load windows: a 50 s log with one frame stamped 1e7 s, and a Unix-time
   log with one frame at 0 (was 13.0 GB / "Unable to allocate 127 GiB");
2. per-ID counters: a node's port flooded by 200,000 extended IDs (was +26 MiB
   and a 3.26 MB summary);
3. ``hil monitor`` and ``hil foxglove --all-vehicles`` fed 20,000 fake vehicle
   ids (Foxglove was 155 -> 414 MB);
4. post-run: finalize (samples.csv -> metrics) after a short and a long run.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def measured(label: str, work):
    tracemalloc.start()
    start = time.perf_counter()
    try:
        result = work()
        current, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    print(f"{label}: peak {peak / 2**20:7.1f} MiB, kept {current / 2**20:7.1f} MiB, "
          f"{time.perf_counter() - start:6.2f} s{('; ' + result) if result else ''}")
    return peak


def busload_glitch(tmp: Path, base: float, glitch: float, frames: int) -> str:
    from hil.busload.offline import analyse, load_frames

    path = tmp / f"glitch-{base:g}.log"
    with open(path, "w") as handle:
        stamps = [base + 0.01 * k for k in range(frames)]
        stamps.insert(frames // 2, glitch)
        for t in sorted(stamps) if glitch < base else stamps:
            handle.write(f"({t:.6f}) vcan0 100#0000000000000000\n")
    analysis = analyse(load_frames(path), 500_000)
    windows = sum(s.start_s.size for s in analysis.windows.values())
    return (f"{frames + 1} frames, {windows} windows listed, "
            f"{analysis.timestamp_jump_count} jump(s) reported")


def port_flood(ids: int) -> str:
    import can

    from hil.common.codec import Codec
    from hil.common.port import BusPort

    class Flood(can.BusABC):
        def __init__(self) -> None:
            self._ids = iter(range(ids))
            self.channel_info = "flood"
            super().__init__(channel="flood")

        def _recv_internal(self, timeout):
            n = next(self._ids, None)
            return (None if n is None else can.Message(arbitration_id=0x100000 + n,
                                                       is_extended_id=True, data=b"")), False

        def send(self, msg, timeout=None) -> None:
            pass

    codec = Codec()
    port = BusPort(Flood(), "plant", realtime=False)
    port.know(codec.frame_id(n) for n in codec.message_names)
    received = sum(1 for _ in port.receive(0.0))
    port.bus.shutdown()
    return (f"{received} frames, {len(port.received)} counters, summary "
            f"{len(json.dumps(port.summary()))} bytes")


def fake_vehicles(count: int) -> str:
    from hil.telemetry.monitor import MonitorModel
    from hil.viewers.live import LiveForwarder, SampleValidator

    sys.path.insert(0, str(REPO / "tests" / "unit"))
    from telemetry_samples import raw as raw_sample

    class Channels:
        def __init__(self) -> None:
            self.open: dict[str, int] = {}

        def log(self, name, topic, data, log_time_ns) -> None:
            self.open[name] = self.open.get(name, 0) + 1

        def close_under(self, prefix: str) -> int:
            names = [n for n in self.open if n.startswith(prefix)]
            for n in names:
                del self.open[n]
            return len(names)

    model = MonitorModel()
    channels = Channels()
    forwarder = LiveForwarder(channels, SampleValidator())
    state = raw_sample("state")
    heartbeat = raw_sample("heartbeat")
    for k in range(count):
        model.ingest(f"hil/fake{k}/heartbeat", heartbeat, float(k))
        forwarder.handle(f"hil/fake{k}/state", state, k)
    return (f"monitor {len(model.vehicles)} benches ({model.evicted} evicted), foxglove "
            f"{forwarder.stats()['vehicles']} vehicles, {len(channels.open)} channels")


def post_run(duration_s: float) -> float:
    from hil.runner.embedded import run_embedded
    from hil.runner.finalize import finalize_run
    from hil.runner.options import RunOptions

    folder = Path(tempfile.mkdtemp())
    info = run_embedded(RunOptions(run_dir=folder, duration_s=duration_s))
    return measured(f"4. finalize after a {duration_s:g} s run",
                    lambda: (finalize_run(folder, info, plots=False) and None)
                    or f"{sum(1 for _ in open(folder / 'samples.csv')) - 1} samples")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller inputs (seconds)")
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp())
    frames = 5000
    # the imports first: they are not what is measured
    import hil.busload.offline
    import hil.common.port
    import hil.runner.embedded
    import hil.runner.finalize
    import hil.telemetry.monitor
    import hil.viewers.live  # noqa: F401
    from hil.common.codec import Codec

    Codec()
    busload_glitch(tmp, 0.0, 10.0, 100)
    measured("1a. busload, 50 s log + one frame at 1e7 s",
             lambda: busload_glitch(tmp, 0.0, 1e7, frames))
    measured("1b. busload, Unix-time log + one frame at 0",
             lambda: busload_glitch(tmp, 1.7e9, 0.0, frames))
    measured("2a. port, 200 foreign IDs", lambda: port_flood(200))
    measured("2b. port, 200,000 foreign IDs", lambda: port_flood(20_000 if args.quick
                                                                else 200_000))
    measured("3. 20,000 fake vehicle ids", lambda: fake_vehicles(2_000 if args.quick
                                                               else 20_000))
    short = post_run(10.0)
    long = post_run(60.0 if args.quick else 200.0)
    print(f"    ratio long/short: {long / short:.2f} (samples.csv is read whole: 8 bytes a "
          "value)")


if __name__ == "__main__":
    main()
