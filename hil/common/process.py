"""Helpers of the node processes and run engines: stop on SIGINT/SIGTERM, ready
files, SCHED_FIFO, nodes forked from a process that has their imports."""
from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from hil.common.errors import HilError


def forget_caught_interrupt() -> None:
    """Call once a Ctrl-C has been handled for good. CPython 3.11 sets a
    process-wide flag when a KeyboardInterrupt leaves a nested run of code
    (an import, a C extension calling back) and does not clear it when Python
    code catches the exception further out; at exit the interpreter then sends
    itself SIGINT (exit status -2) instead of returning the status the handler
    chose. A no-op where the interpreter has no such flag."""
    import ctypes

    with contextlib.suppress(AttributeError, OSError, ValueError):
        ctypes.c_int.in_dll(ctypes.pythonapi, "_Py_UnhandledKeyboardInterrupt").value = 0


@contextlib.contextmanager
def sigint_deferred() -> Iterator[None]:
    """A SIGINT that arrives inside is handled on the way out, by the handler
    that was in place (KeyboardInterrupt there with Python's default one):
    for work an interrupt must not cut in two (numba's compiler swallows a
    KeyboardInterrupt raised in its callbacks; a file written, then renamed;
    a cluster half started). Meanwhile SIGINT is also blocked in this thread,
    and so in the threads and processes it starts, which inherit the mask.
    Off the main thread it does nothing (Python handles signals there)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    arrived: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: arrived.append(signum))
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # one held back is delivered now
        signal.signal(signal.SIGINT, previous)
        if arrived:
            if callable(previous):
                previous(signal.SIGINT, None)
            elif previous == signal.SIG_DFL:
                signal.raise_signal(signal.SIGINT)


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


class ForkedProcess:
    """A child of :func:`fork_module`, with the part of ``subprocess.Popen``
    the run engines use (``pid``, ``returncode``, ``poll``, ``wait``,
    ``send_signal``, ``terminate``, ``kill``)."""

    def __init__(self, pid: int, args: list[str]) -> None:
        self.pid = pid
        self.args = args
        self.returncode: int | None = None

    def poll(self) -> int | None:
        import os

        if self.returncode is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)  # -N: killed by signal N
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        import subprocess
        import time

        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and timeout is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(self.args, timeout)
            time.sleep(0.005)
        assert self.returncode is not None, "poll() has set it"
        return self.returncode

    def send_signal(self, signum: int) -> None:
        import os

        if self.poll() is None:  # never signal a pid that was reaped (it may be reused)
            os.kill(self.pid, signum)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class ForkRefused(HilError, RuntimeError):
    """This process cannot fork a node safely (it runs other threads)."""


def fork_module(module: str, argv: list[str], log_path: Path,
                env: dict[str, str] | None = None) -> ForkedProcess:
    """``python -m module argv`` in a child forked from this process, stdout and
    stderr to ``log_path``, stdin from /dev/null: what this process imported is
    not imported again (a node then starts in well under a second instead of a
    minute in the emulated test VM). The child resets the signal handlers a
    fresh interpreter has, runs the module as ``__main__`` and exits with its
    status, without this process's atexit handlers. Refused (ForkRefused) while
    other threads run here: a fork copies only the calling thread, and a lock
    another thread holds would never be released in the child."""
    import os
    import sys
    import threading

    if threading.active_count() != 1:
        raise ForkRefused(f"{threading.active_count()} threads run in this process")
    sys.stdout.flush()
    sys.stderr.flush()
    log_fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    pid = os.fork()
    if pid == 0:  # the child: never returns
        code = 1
        try:
            os.dup2(log_fd, 1)
            os.dup2(log_fd, 2)
            os.close(log_fd)
            null = os.open(os.devnull, os.O_RDONLY)
            os.dup2(null, 0)
            os.close(null)
            signal.signal(signal.SIGINT, signal.default_int_handler)
            for signum in (signal.SIGTERM, signal.SIGHUP):  # SIGPIPE: ignored, as in Python
                signal.signal(signum, signal.SIG_DFL)
            _rebind_standard_streams()
            os.environ.update(env or {})
            code = _run_module_as_main(module, argv)
        except BaseException:  # noqa: BLE001 - the child reports and exits, whatever it was
            import traceback

            traceback.print_exc()
        finally:
            try:
                sys.stdout.flush()
                sys.stderr.flush()
            finally:
                os._exit(code)
    os.close(log_fd)
    return ForkedProcess(pid, [module, *argv])


def _rebind_standard_streams() -> None:
    """sys.stdout/stderr as new line-buffered streams over fds 1 and 2 (the
    parent's objects may not write to its fds, e.g. under pytest's capture), and
    the logging handlers that wrote to the old ones moved to the new ones."""
    import logging
    import sys

    old = {id(sys.stdout): "out", id(sys.stderr): "err"}
    new = {"out": open(1, "w", buffering=1, closefd=False),  # noqa: SIM115 - lives as sys.stdout
           "err": open(2, "w", buffering=1, closefd=False)}  # noqa: SIM115
    sys.stdout, sys.stderr = new["out"], new["err"]
    for handler in logging.getLogger().handlers:
        if isinstance(handler, logging.StreamHandler) and id(handler.stream) in old:
            handler.setStream(new[old[id(handler.stream)]])


def _run_module_as_main(module: str, argv: list[str]) -> int:
    import runpy
    import sys

    sys.argv = [module, *argv]
    try:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
    except SystemExit as exc:
        if exc.code is None or isinstance(exc.code, int):
            return int(exc.code or 0) & 0xFF
        print(exc.code, file=sys.stderr)
        return 1
    return 0
