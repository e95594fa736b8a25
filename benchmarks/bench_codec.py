"""Benchmark: µs per encode / decode of the CAN matrix codec (run on demand).

    .venv/bin/python benchmarks/bench_codec.py [--repeat 7] [--number 20000]

Prints the median over ``--repeat`` runs of ``--number`` calls, for the
codec's precomputed fast path and, for comparison, cantools' own
``Message.decode``/``encode`` plus the CRC.
"""
from __future__ import annotations

import argparse
import statistics
import timeit

from hil.common.codec import (
    Codec,
    ControllerHeartbeat,
    PlantMotion,
    PlantPose,
    SteeringCommand,
    TractionCommand,
)
from hil.common.e2e import compute_crc


def _median_us(stmt, number: int, repeat: int) -> float:
    runs = timeit.repeat(stmt, number=number, repeat=repeat)
    return statistics.median(runs) / number * 1e6


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--number", type=int, default=20000)
    args = parser.parse_args()
    codec = Codec()
    frames = [TractionCommand(812.5, 3), SteeringCommand(0.067, 4),
              ControllerHeartbeat("running", True, "event", 5), PlantPose(15.0, -4.3, 6),
              PlantMotion(0.785, 1.26, -0.05, 0.126, 6)]
    print(f"{'frame':<22}{'encode µs':>11}{'decode µs':>11}{'cantools enc':>14}"
          f"{'cantools dec':>14}")
    for frame in frames:
        enc, dec, c_enc, c_dec = _frame_row(codec, frame, args.number, args.repeat)
        print(f"{type(frame).__name__:<22}{enc:>11.2f}{dec:>11.2f}{c_enc:>14.2f}{c_dec:>14.2f}")
    return 0


def _frame_row(codec: Codec, frame, number: int, repeat: int) -> tuple[float, ...]:
    """µs per codec encode, codec decode, cantools encode, cantools decode of one frame."""
    msg = codec.encode(frame)
    message = codec.db.get_message_by_frame_id(msg.arbitration_id)
    data = bytes(msg.data)
    signals = message.decode(data, decode_choices=False)

    def cantools_encode():
        raw = bytearray(message.encode(signals, strict=True))
        raw[0] = compute_crc(msg.arbitration_id, raw)

    def cantools_decode():
        if data[0] == compute_crc(msg.arbitration_id, data):
            message.decode(data, decode_choices=True)

    return (_median_us(lambda: codec.encode(frame), number, repeat),
            _median_us(lambda: codec.decode(msg), number, repeat),
            _median_us(cantools_encode, number, repeat),
            _median_us(cantools_decode, number, repeat))


if __name__ == "__main__":
    raise SystemExit(main())
