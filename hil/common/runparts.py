"""Extra parts of a run (the Zenoh bridge, a bus-load listener, ...): the
protocol the run engines call, and a part that is its own process.

A part factory ``make_part(ctx: RunContext) -> RunPart | None`` is called once
the run's bus exists (after the recorder, before the plant). Embedded runs
call ``part.poll(now)`` every plant step on the simulated clock, the threads
run every 50 ms on its monotonic clock; every run calls ``part.stop()`` at
the end. A part may set ``ctx.sink`` (embedded) to
receive the controller's telemetry.
"""
from __future__ import annotations

import logging
import signal
import subprocess
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)


@dataclass
class RunContext:
    """What an extra part needs to join a run."""

    run_dir: Path
    # True: the run is in this process on python-can's virtual bus, the part is
    # polled by the engine (the embedded run on its clock; threads on a real one)
    embedded: bool
    bus_config: dict[str, Any]  # python-can config: interface, channel, ...
    scenario: str
    controller: str
    trigger_mode: str
    time_scale: float
    sink: Any = None  # telemetry sink the controller publishes to (set by a part)
    extra: dict[str, Any] = field(default_factory=dict)
    # paced by a real clock (threads, --realtime): queues drop (counted) rather
    # than make the nodes wait
    realtime: bool = False


class RunPart:
    """An extra part of a run (see the module doc)."""

    def poll(self, now_s: float) -> None:  # pragma: no cover - default no-op
        return None

    def stop(self) -> None:  # pragma: no cover - default no-op
        return None


PartFactory = Callable[[RunContext], "RunPart | None"]


def stop_process(process: subprocess.Popen, name: str, timeout_s: float = 10.0) -> int:
    """SIGINT (the process runs its stop sequence), then SIGTERM, then SIGKILL."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            logger.warning("%s did not stop on SIGINT; SIGTERM", name)
            process.terminate()
            try:
                process.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                logger.error("%s did not stop on SIGTERM; SIGKILL", name)
                process.kill()
                process.wait()
    return process.returncode


class ProcessPart(RunPart):
    """An extra process (argv) of a multi-process run, stopped with SIGINT. With
    ``ready_file`` (passed to it as ``--ready-file``), waited for (with a
    deadline) before the run goes on: the plant starts only when it listens."""

    def __init__(self, argv: list[str], name: str, log_path: Path | None = None,
                 ready_file: Path | None = None, ready_timeout_s: float = 60.0) -> None:
        from hil.common.process import wait_ready

        self.name = name
        self.argv = argv if ready_file is None else [*argv, "--ready-file", str(ready_file)]
        self._log = open(log_path, "w") if log_path else subprocess.DEVNULL
        if ready_file is not None:
            ready_file.unlink(missing_ok=True)
        self.process = subprocess.Popen(self.argv, stdout=self._log, stderr=subprocess.STDOUT)
        if ready_file is not None:
            try:
                wait_ready(ready_file, self.process, name, ready_timeout_s)
            except RuntimeError:
                self.stop()
                raise

    def stop(self) -> None:
        stop_process(self.process, self.name)
        if not isinstance(self._log, int):  # a file, not subprocess.DEVNULL
            self._log.close()


def stop_parts(parts: list[Any]) -> None:
    """Stop every extra part of a run; one that fails is logged, the rest still stop."""
    for part in parts:
        try:
            part.stop()
        except Exception:  # noqa: BLE001 - a part must not lose the run folder
            logger.exception("stopping part %r failed", part)
