"""Helpers for the Zenoh integration tests: every session on loopback, with
multicast scouting off (hil.telemetry.config), on free ports; routers and
benches as separate processes."""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import can

from hil.common.codec import (
    Codec,
    ControllerHeartbeat,
    PlantMotion,
    PlantPose,
    PlantStatus,
    SteeringCommand,
    TractionCommand,
)
from hil.telemetry.config import ZenohOptions, build_config
from tests.waiting import wait_until

REPO = Path(__file__).resolve().parents[2]
DEPLOY = REPO / "deploy" / "zenoh"
HIL = [sys.executable, "-m", "hil"]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class Proc:
    """A subprocess whose output is collected in a thread (never blocks on a pipe)."""

    def __init__(self, argv: list[str], cwd: Path | None = None, name: str = "proc") -> None:
        self.name = name
        self.lines: list[str] = []
        self.process = subprocess.Popen(
            argv, cwd=cwd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self.lines.append(line.rstrip("\n"))

    def output(self) -> str:
        return "\n".join(self.lines)

    def wait_line(self, text: str, timeout_s: float) -> bool:
        def seen() -> bool:
            return any(text in line for line in list(self.lines))

        wait_until(lambda: seen() or self.process.poll() is not None, timeout_s)
        self._reader.join(0.1) if self.process.poll() is not None else None
        return seen()

    def stop(self, timeout_s: float = 10.0) -> int:
        if self.process.poll() is None:
            self.process.send_signal(2)  # SIGINT
            try:
                self.process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(5)
        self._reader.join(2)
        return self.process.returncode

    def wait(self, timeout_s: float) -> int:
        """Exit status of a process that ends by itself (killed after the timeout)."""
        try:
            self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            raise
        self._reader.join(2)
        return self.process.returncode

    def kill(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait(5)
        self._reader.join(2)


def start_router(endpoint: str, config: Path | None = None, cwd: Path | None = None,
                 timeout_s: float = 15.0) -> Proc:
    argv = [*HIL, "router", "--listen", endpoint]
    if config is not None:
        argv += ["--config", str(config)]
    router = Proc(argv, cwd=cwd, name="router")
    if not router.wait_line("up:", timeout_s):
        router.kill()
        raise RuntimeError(f"router did not start:\n{router.output()}")
    return router


def open_client(endpoint: str, config_file: Path | None = None,
                extra: dict[str, Any] | None = None, mode: str = "client") -> Any:
    import zenoh

    options = ZenohOptions(mode=mode, connect=(endpoint,),
                           config_file=str(config_file) if config_file else None,
                           extra=dict(extra or {}))
    return zenoh.open(build_config(options, mode))


class Collector:
    """Subscriber callback: every sample as (key, payload dict, encoding, rx wall time)."""

    def __init__(self) -> None:
        self.samples: list[tuple[str, Any, str, float]] = []
        self._lock = threading.Lock()

    def __call__(self, sample: Any) -> None:
        raw = sample.payload.to_bytes()
        try:
            payload = json.loads(raw)
        except ValueError:
            payload = raw
        with self._lock:
            self.samples.append((str(sample.key_expr), payload, str(sample.encoding),
                                 time.time()))

    def of(self, key: str) -> list[Any]:
        with self._lock:
            return [p for k, p, _, _ in self.samples if k == key]

    def keys(self) -> set[str]:
        with self._lock:
            return {k for k, _, _, _ in self.samples}

    def count(self, key: str) -> int:
        return len(self.of(key))


def write_scenario_log(path: Path, seconds: float, t0: float = 1000.0,
                       garbage: list[can.Message] | None = None) -> dict[str, int]:
    """A candump log of a synthetic bench: state frames at 100 Hz, commands at
    20 Hz, heartbeat and status at 10 Hz (all through the codec, CRC and
    counters filled), plus ``garbage`` frames spread over the log. Returns the
    frame counts per message name (+ "garbage")."""
    codec = Codec()
    counts: dict[str, int] = {}
    samples = int(round(seconds / 0.01))
    garbage = list(garbage or [])
    every = max(1, samples // (len(garbage) + 1)) if garbage else 0
    with can.CanutilsLogWriter(str(path), channel="vcan0") as writer:
        def put(msg: can.Message, name: str) -> None:
            writer.on_message_received(msg)
            counts[name] = counts.get(name, 0) + 1

        for k in range(samples):
            t = t0 + k * 0.01
            c = k % 16
            put(codec.encode(PlantPose(x_m=0.5 * k * 0.01, y_m=0.1 * k * 0.01, counter=c), t),
                "PlantPose")
            put(codec.encode(PlantMotion(psi_rad=0.2 * k * 0.01, u_mps=5.0, v_mps=0.0,
                                         r_radps=0.2, counter=c), t + 0.0002), "PlantMotion")
            if k % 5 == 0:
                j = (k // 5) % 16
                put(codec.encode(TractionCommand(traction_n=100.0 + k, counter=j), t + 0.004),
                    "TractionCommand")
                put(codec.encode(SteeringCommand(steering_rad=0.01, counter=j), t + 0.0045),
                    "SteeringCommand")
            if k % 10 == 0:
                j = (k // 10) % 16
                put(codec.encode(ControllerHeartbeat(mode="running", armed=True,
                                                     trigger_mode="event", counter=j),
                                 t + 0.005), "ControllerHeartbeat")
                put(codec.encode(PlantStatus(safe_state=False, supervision="active", fault="none",
                                             rejected_frames=0, overruns=0, counter=j),
                                 t + 0.006), "PlantStatus")
            if garbage and every and k % every == every // 2 and garbage:
                msg = garbage.pop(0)
                msg.timestamp = t + 0.007
                put(msg, "garbage")
    return counts
