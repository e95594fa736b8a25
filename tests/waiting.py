"""The one wait of the tests: poll a condition until it holds or a deadline
passes (never a fixed sleep as synchronisation)."""
from __future__ import annotations

import subprocess
import time
from collections.abc import Callable, Iterable

import pytest

POLL_S = 0.01  # polling period [s]: short against every deadline used


def wait_until(condition: Callable[[], object], timeout_s: float, what: str = "",
               processes: Iterable[tuple[str, subprocess.Popen]] = (),
               step_s: float = POLL_S) -> bool:
    """True as soon as ``condition()`` is truthy, False once ``timeout_s``
    passed without it (the condition is asked once more at the deadline). A
    listed process that exits meanwhile fails the test at once, naming
    ``what`` was awaited."""
    processes = tuple(processes)
    deadline = time.monotonic() + timeout_s
    while True:
        if condition():
            return True
        for name, process in processes:
            if process.poll() is not None:
                pytest.fail(f"{name} exited with status {process.returncode} while waiting "
                            f"until {what or 'a condition held'}")
        if time.monotonic() >= deadline:
            return bool(condition())
        time.sleep(step_s)
