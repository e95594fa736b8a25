"""Benchmark: overhead of FaultInjectingBus per send / recv (run on demand).

    PYTHONPATH=. .venv/bin/python benchmarks/bench_faultbus.py [--repeat 7] [--number 5000]

Each case sends ``--number`` 8-byte frames from one python-can ``virtual`` bus
to another, one per simulated millisecond, and receives them (``recv(0)``),
through a plain bus or the wrapper with a spec; printed: the median over
``--repeat`` runs of µs per frame (send + the receiver's drain), and the ratio
to the plain bus measured in the same run. No assertions: numbers to report.
"""
from __future__ import annotations

import argparse
import statistics
import time
import uuid

import can

from hil.common.clock import SimulatedClock
from hil.common.faultbus import FaultInjectingBus

CASES = [
    ("plain virtual bus", None, None),
    ("wrapper, no faults (tx side)", "tx", ""),
    ("wrapper, no faults (rx side)", "rx", ""),
    ("tx: drop,corrupt,duplicate 1% + delay 2ms", "tx",
     "drop=0.01,corrupt=0.01,duplicate=0.01,delay=2ms"),
    ("rx: drop,corrupt,duplicate 1% + delay 2ms", "rx",
     "rx:drop=0.01,rx:corrupt=0.01,rx:duplicate=0.01,rx:delay=2ms"),
    ("tx: drop 5% on one other ID (filter miss)", "tx", "drop=0.05@0x100"),
    ("tx: busoff window later (window check)", "tx", "busoff=1000s+1s,passive=2000s+1s"),
]


def run_case(side: str | None, spec: str | None, number: int) -> float:
    channel = f"bench-faultbus-{uuid.uuid4().hex[:10]}"
    clock = SimulatedClock()

    def open_bus(wrap: bool) -> can.BusABC:
        bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
        return FaultInjectingBus(bus, spec, clock, seed=1) if wrap else bus
    sender = open_bus(side == "tx")
    receiver = open_bus(side == "rx")
    msgs = [can.Message(arbitration_id=0x0C8, is_extended_id=False,
                        data=k.to_bytes(8, "little")) for k in range(number)]
    received = 0
    start = time.perf_counter()
    for k, msg in enumerate(msgs):
        now = k * 0.001
        clock.set(now)
        msg.timestamp = now
        sender.send(msg)
        if side == "tx":
            sender.pump()
        while receiver.recv(timeout=0.0) is not None:
            received += 1
    elapsed = time.perf_counter() - start
    sender.shutdown()
    receiver.shutdown()
    if received < number * 0.9:
        raise RuntimeError(f"only {received} of {number} frames arrived")
    return elapsed / number * 1e6


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--number", type=int, default=5000)
    args = parser.parse_args()
    results: dict[str, list[float]] = {name: [] for name, _, _ in CASES}
    for _ in range(args.repeat):  # interleaved: load changes hit every case alike
        for name, side, spec in CASES:
            results[name].append(run_case(side, spec, args.number))
    base = statistics.median(results[CASES[0][0]])
    print(f"{'case':<46}{'µs/frame':>10}{'range':>18}{'ratio':>8}")
    for name, _, _ in CASES:
        values = results[name]
        median = statistics.median(values)
        print(f"{name:<46}{median:>10.2f}{min(values):>9.2f}-{max(values):<8.2f}"
              f"{median / base:>8.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
