"""Helpers of the node processes and run engines: stop on SIGINT/SIGTERM, ready
files, SCHED_FIFO."""
from __future__ import annotations

import signal
from pathlib import Path
from typing import Any


class StopFlag:
    """Set by SIGINT/SIGTERM (the loops poll it and run their stop sequence:
    no KeyboardInterrupt in the middle of a cycle). A second SIGINT raises
    KeyboardInterrupt (hard stop)."""

    def __init__(self, install: bool = True) -> None:
        self.signal: int | None = None
        self.count = 0
        if install:
            signal.signal(signal.SIGINT, self._handler)
            signal.signal(signal.SIGTERM, self._handler)

    def _handler(self, signum: int, frame: Any) -> None:
        self.count += 1
        self.signal = signum
        if self.count > 2:
            raise KeyboardInterrupt

    def __call__(self) -> bool:
        return self.signal is not None


def touch_ready(path: str | Path | None) -> None:
    """Tell a parent process (``hil run``) that this node's bus is open."""
    if path:
        Path(path).write_text("ready\n")


def wait_ready(path: Path, process: Any, name: str, timeout_s: float) -> None:
    """Wait (with a deadline) until ``process`` has written its ready file."""
    import time

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists():
            return
        if process.poll() is not None:
            raise RuntimeError(f"{name} exited with status {process.returncode} before it was "
                               f"ready (see its log in the run folder)")
        time.sleep(0.02)
    raise RuntimeError(f"{name} not ready after {timeout_s:.0f} s")


def set_realtime_priority(priority: int) -> str:
    """Run the *calling thread* under SCHED_FIFO at ``priority`` (1..99; 0 = leave
    the default scheduler). Needs CAP_SYS_NICE (root); Linux keeps 5 % of each
    second for other tasks (sched_rt_runtime_us), so a runaway loop cannot
    freeze the host. Returns what was done (logged by the caller); never raises."""
    import os

    if priority <= 0:
        return "default scheduler"
    if not hasattr(os, "sched_setscheduler"):
        return "SCHED_FIFO not available on this OS: default scheduler"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(min(int(priority), 99)))
    except (PermissionError, OSError) as exc:
        return f"SCHED_FIFO {priority} refused ({exc}): default scheduler"
    return f"SCHED_FIFO priority {priority}"


def restore_default_scheduler() -> None:
    """The calling thread back to SCHED_OTHER (after :func:`set_realtime_priority`)."""
    import os

    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass
