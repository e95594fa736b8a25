"""Benchmark: bus-load analysis throughput and the live listener (run on demand).

    .venv/bin/python benchmarks/bench_busload.py [--frames 1000000] [--repeat 5]
        [--live-seconds 10] [--live-rate 4000] [--skip-logreader]

Offline (medians over ``--repeat`` runs, frames per second):

* ``lengths``: exact frame lengths of in-memory columns (``frame_lengths_array``);
* ``analyse``: the whole analysis of in-memory columns (lengths, 100 ms and
  1 s windows, per ID / channel, inter-event times);
* ``messages->analyse``: ``FrameTable.from_messages`` on ``can.Message``
  objects plus the analysis (``--messages`` of them, memory permitting);
* ``parse+analyse (fast .log)``: ``read_candump_log`` + analysis of the
  generated 1,000,000-frame candump log (end to end from the file);
* ``parse+analyse (can.LogReader)``: the same through python-can's reader
  (one run: it is the slow part);
* ``meter.add``: the per-frame path of the live meter / Zenoh bridge.

Live: a sender thread on python-can's ``virtual`` bus sends 8-byte frames
paced at ``--live-rate`` frames/s (a loaded 500 kbit/s bus: ~4,000/s) for
``--live-seconds``; the listener's count is compared with the sender's.
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import threading
import time
import uuid
from pathlib import Path

import numpy as np

from hil.busload.listener import BusLoadListener
from hil.busload.meter import BusLoadMeter
from hil.busload.offline import FrameTable, analyse, read_candump_log, read_log
from hil.common.framelen import frame_lengths_array

MATRIX = [(0x0C8, 4), (0x0C9, 4), (0x0CA, 3), (0x100, 8), (0x101, 8), (0x110, 7)]


def generate_log(path: Path, frames: int, seed: int = 0) -> None:
    """candump -L log of ``frames`` frames (the matrix's IDs and DLCs, random data), in
    python-can's layout ``(ts) vcan0 ID#DATA R``, about 4,000 frames/s."""
    rng = np.random.default_rng(seed)
    which = rng.integers(0, len(MATRIX), frames)
    stamps = 1_700_000_000.0 + np.cumsum(rng.exponential(1 / 4000, frames))
    data = rng.integers(0, 256, (frames, 8), dtype=np.uint8)
    with path.open("w") as handle:
        chunk = 100_000
        for lo in range(0, frames, chunk):
            lines = []
            for i in range(lo, min(lo + chunk, frames)):
                arb, dlc = MATRIX[which[i]]
                payload = bytes(data[i, :dlc]).hex().upper()
                lines.append(f"({stamps[i]:.6f}) vcan0 {arb:03X}#{payload} R\n")
            handle.writelines(lines)


def median_rate(fn, n: int, repeat: int) -> tuple[float, float]:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    best = statistics.median(times)
    return n / best, best


def bench_offline(args: argparse.Namespace, workdir: Path) -> None:
    log = workdir / "bench.log"
    t0 = time.perf_counter()
    generate_log(log, args.frames)
    print(f"generated {args.frames:,} frames in {log.stat().st_size / 1e6:.0f} MB "
          f"({time.perf_counter() - t0:.1f} s)")
    table = read_candump_log(log)
    n = len(table)
    rows = []
    rows.append(("lengths (in-memory columns)", *median_rate(
        lambda: frame_lengths_array(table.arbitration_id, table.is_extended, table.is_remote,
                                    table.dlc, table.data), n, args.repeat)))
    rows.append(("analyse (in-memory columns)", *median_rate(
        lambda: analyse(table, 500_000), n, args.repeat)))
    m = min(args.messages, n)
    messages = list(_messages(table, m))
    rows.append((f"messages->analyse ({m:,} can.Message)", *median_rate(
        lambda: analyse(FrameTable.from_messages(messages), 500_000), m, args.repeat)))
    messages.clear()  # the frames go before the next case
    rows.append(("parse+analyse (fast .log reader)", *median_rate(
        lambda: analyse(read_candump_log(log), 500_000), n, args.repeat)))
    if not args.skip_logreader:
        rows.append(("parse+analyse (can.LogReader)", *median_rate(
            lambda: analyse(read_log(log), 500_000), n, 1)))
    k = min(200_000, n)
    sample = list(_messages(table, k))

    def meter_run():
        meter = BusLoadMeter(500_000)
        for msg in sample:
            meter.add(msg.timestamp, msg)
    rows.append((f"meter.add per frame ({k:,})", *median_rate(meter_run, k, args.repeat)))
    print(f"{'offline analysis':<42}{'frames/s':>14}{'seconds':>10}")
    for name, rate, seconds in rows:
        print(f"{name:<42}{rate:>14,.0f}{seconds:>10.3f}")


def _messages(table: FrameTable, count: int):
    import can

    for i in range(count):
        dlc = int(table.dlc[i])
        yield can.Message(timestamp=float(table.timestamp[i]),
                          arbitration_id=int(table.arbitration_id[i]), is_extended_id=False,
                          data=bytes(table.data[i, :dlc]))


def bench_live(args: argparse.Namespace) -> None:
    import can

    channel = f"bench-{uuid.uuid4().hex[:8]}"
    rx = can.Bus(interface="virtual", channel=channel)
    tx = can.Bus(interface="virtual", channel=channel)
    meter = BusLoadMeter(500_000)
    listener = BusLoadListener(rx, meter).start()
    sent = 0
    period = 1.0 / args.live_rate
    end = time.monotonic() + args.live_seconds

    def send_loop():
        nonlocal sent
        next_t = time.monotonic()
        while True:
            now = time.monotonic()
            if now >= end:
                return
            while next_t <= now:  # catch up in bursts: the average rate holds
                tx.send(can.Message(arbitration_id=0x100, is_extended_id=False,
                                    data=sent.to_bytes(8, "little")))
                sent += 1
                next_t += period
            time.sleep(max(0.0, min(next_t - time.monotonic(), 0.002)))

    sender = threading.Thread(target=send_loop)
    t0 = time.monotonic()
    sender.start()
    sender.join()
    elapsed = time.monotonic() - t0
    deadline = time.monotonic() + 5.0
    while listener.processed + listener.dropped < sent and time.monotonic() < deadline:
        time.sleep(0.01)
    stats = listener.stop()
    tx.shutdown()
    rx.shutdown()
    one_second = [w for w in listener.windows if w["window_s"] == 1.0 and not w["partial"]]
    loads = [100 * w["load"] for w in one_second]
    print(f"live listener (virtual bus): sent {sent:,} 8-byte frames in {elapsed:.1f} s "
          f"({sent / elapsed:,.0f}/s); received {stats['received']:,}, processed "
          f"{stats['processed']:,}, dropped {stats['dropped']}, missed "
          f"{sent - stats['received']}; max queue depth {stats['max_queue_depth']}; "
          f"median 1 s load {statistics.median(loads) if loads else float('nan'):.1f} %")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1_000_000)
    parser.add_argument("--messages", type=int, default=300_000,
                        help="can.Message objects for the messages->analyse row")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--live-seconds", type=float, default=10.0)
    parser.add_argument("--live-rate", type=float, default=4000.0)
    parser.add_argument("--skip-logreader", action="store_true")
    parser.add_argument("--skip-offline", action="store_true")
    parser.add_argument("--skip-live", action="store_true")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_busload_") as tmp:
        if not args.skip_offline:
            bench_offline(args, Path(tmp))
    if not args.skip_live:
        bench_live(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
