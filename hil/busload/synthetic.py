"""Synthetic bus traffic of this stack's CAN matrix, for tests, demos and benchmarks.

Frames are built by the real codec (``hil.common.codec``): state frames at
100 Hz, heartbeat and status at 10 Hz, and the commands either every 10 ms
sample (``trigger_mode="periodic"``) or at pseudo-random event instants with
the paper's average rates (163 T and 357 δ frames per 50 s; Table 3). This is
*not* the controller: only traffic with the right shape for bus-load tests.
"""
from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from .offline import PAPER_TST, SAMPLE_PERIOD_S


def synthetic_run(duration_s: float = 50.0, trigger_mode: str = "event", seed: int = 0,
                  start_s: float = 1_700_000_000.0) -> list:
    """can.Message list, time ordered, timestamps from ``start_s``."""
    from hil.common.codec import (
        Codec,
        ControllerHeartbeat,
        PlantMotion,
        PlantPose,
        PlantStatus,
        SteeringCommand,
        TractionCommand,
    )
    if trigger_mode not in ("event", "periodic"):
        raise ValueError(f"trigger_mode must be 'event' or 'periodic', got {trigger_mode!r}")
    codec = Codec()
    rng = np.random.default_rng(seed)
    samples = int(round(duration_s / SAMPLE_PERIOD_S))
    rate_t = PAPER_TST["traction"] / 50.0 * SAMPLE_PERIOD_S  # P(trigger) per sample
    rate_d = PAPER_TST["steering"] / 50.0 * SAMPLE_PERIOD_S
    messages = []
    counters = {"t": 0, "d": 0, "hb": 0, "st": 0, "state": 0}
    for k in range(samples):
        t = start_s + k * SAMPLE_PERIOD_S
        jitter = float(rng.uniform(0, 2e-4))
        angle = 2 * math.pi * k / 5000.0
        c = counters["state"]
        messages.append(codec.encode(PlantPose(x_m=50 * math.cos(angle), y_m=50 * math.sin(angle),
                                               counter=c), timestamp=t + 1e-4 + jitter))
        messages.append(codec.encode(PlantMotion(psi_rad=angle + math.pi / 2,
                                                 u_mps=10.0 + math.sin(angle),
                                                 v_mps=0.1 * math.cos(angle), r_radps=0.2,
                                                 counter=c), timestamp=t + 4e-4 + jitter))
        counters["state"] = (c + 1) % 16
        if trigger_mode == "periodic" or rng.random() < rate_t:
            messages.append(codec.encode(TractionCommand(traction_n=800 * math.sin(3 * angle),
                                                         counter=counters["t"]),
                                         timestamp=t + 2.1e-3 + jitter))
            counters["t"] = (counters["t"] + 1) % 16
        if trigger_mode == "periodic" or rng.random() < rate_d:
            messages.append(codec.encode(SteeringCommand(steering_rad=0.1 * math.cos(2 * angle),
                                                         counter=counters["d"]),
                                         timestamp=t + 2.4e-3 + jitter))
            counters["d"] = (counters["d"] + 1) % 16
        if k % 10 == 0:
            messages.append(codec.encode(ControllerHeartbeat(mode="running", armed=True,
                                                             trigger_mode=trigger_mode,
                                                             counter=counters["hb"]),
                                         timestamp=t + 3e-3 + jitter))
            counters["hb"] = (counters["hb"] + 1) % 16
            messages.append(codec.encode(PlantStatus(safe_state=False, supervision="active",
                                                     fault="none",
                                                     rejected_frames=0, overruns=0,
                                                     counter=counters["st"]),
                                         timestamp=t + 5e-3 + jitter))
            counters["st"] = (counters["st"] + 1) % 16
    messages.sort(key=lambda m: m.timestamp)
    return messages


def write_log(messages: Iterable, path: str | Path, channel: str = "vcan0") -> Path:
    """Write messages with python-can's ``can.Logger`` (format from the suffix)."""
    import can

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with can.Logger(str(path)) as logger:
        for msg in messages:
            if msg.channel is None:
                msg.channel = channel
            logger(msg)
    return path
