"""Small helpers of the ``hil`` node processes: stop on SIGINT/SIGTERM, ready files."""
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
