"""Where the runs execute: in this process, or on Dask (a local cluster of
processes on 127.0.0.1, or an existing cluster by its scheduler address),
and the journal that makes a sweep resumable.

The journal (``runs.jsonl`` in the output directory) gets one line per
finished run, written as soon as the run is back, keyed by the run's hash
(inputs and code version, :func:`hil.sweep.spec.expand`): a re-run of the same
sweep skips every key already there, and an interrupted sweep loses at most
the runs in flight. A torn last line (the process killed mid-write) is
ignored.
"""
from __future__ import annotations

import contextlib
import json
import logging
import math
import sys
from pathlib import Path
from typing import Any, Callable, Iterable

from hil.sweep.runner import result_columns, run_one
from hil.common.errors import HilError

log = logging.getLogger(__name__)

LOOPBACK = "127.0.0.1"


class SchedulerError(HilError, RuntimeError):
    """The Dask scheduler cannot be reached or the cluster cannot start."""


class Journal:
    """``runs.jsonl``: one finished run a line. A line is reused only if it is a
    row this code could have written (:func:`reusable_row`); any other line
    (torn, not UTF-8, not JSON, nested too deep, NaN, missing metrics, wrong
    types) is counted in ``refused``, logged once, and its run done again."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.refused: dict[str, int] = {}

    def _refuse(self, number: int, why: str) -> None:
        self.refused[why] = self.refused.get(why, 0) + 1
        if self.refused[why] <= 3:
            log.warning("%s:%d: %s: line ignored, its run is done again", self.path, number, why)

    def load(self) -> dict[str, dict[str, Any]]:
        rows: dict[str, dict[str, Any]] = {}
        self.refused = {}
        if not self.path.exists():
            return rows
        with self.path.open("rb") as f:
            for number, raw in enumerate(f, 1):
                try:
                    line = raw.decode("utf-8").strip()
                except UnicodeDecodeError:
                    self._refuse(number, "not UTF-8")
                    continue
                if not line:
                    continue
                try:
                    row = json.loads(line)
                except (ValueError, RecursionError):  # torn write, garbage, nested too deep
                    self._refuse(number, "not a JSON row")
                    continue
                why = reusable_row(row)
                if why is not None:
                    self._refuse(number, why)
                    continue
                rows[row["run_key"]] = row
        return rows

    def append(self, row: dict[str, Any]) -> None:
        clean = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                 for k, v in row.items()}
        with self.path.open("a") as f:
            f.write(json.dumps(clean, allow_nan=False) + "\n")
            f.flush()


#: the indices every finished run has (a row without them is no result)
_REQUIRED_FINITE = ("mte_le_m", "mte_psi_rad")


def reusable_row(row: Any) -> str | None:
    """Why a journal line cannot be reused as a finished run, or None: a dict
    with a text run_key, status "ok" or "failed", a text code version; every
    value a finite number, a bool, a text or None (nothing nested: it would not
    fit the table's columns); the result columns numbers or None; an "ok" row
    with every result column and finite indices."""
    if not isinstance(row, dict):
        return "not a JSON object"
    if not isinstance(row.get("run_key"), str) or not row["run_key"]:
        return "no run_key"
    if row.get("status") not in ("ok", "failed"):
        return f"status {row.get('status')!r}"
    if not isinstance(row.get("code_version"), str):
        return "no code_version"
    numeric = set(result_columns("offline"))
    for key, value in row.items():
        if value is None or isinstance(value, bool):
            continue
        if isinstance(value, float) and not math.isfinite(value):
            return f"{key} is not finite"
        if key in numeric and not isinstance(value, (int, float)):
            return f"{key} is not a number"
        if not isinstance(value, (int, float, str)):
            return f"{key} is nested"
    if row["status"] == "ok":
        missing = [c for c in result_columns("offline") if c not in row]
        if missing:
            return f"no {missing[0]}"
        for key in _REQUIRED_FINITE:
            if isinstance(row[key], bool) or not isinstance(row[key], (int, float)):
                return f"no finite {key}"
    return None


def failed_row(task: Any, error: str) -> dict[str, Any]:
    """The row of a run that never came back (a worker died, a task was lost)."""
    row: dict[str, Any] = {"run_key": task.key, "status": "failed", "error": error,
                           "code_version": task.code_version, "worker": "", "wall_s": None}
    row.update(dict.fromkeys(result_columns(getattr(task, "engine", "offline"))))
    return row


def _progress(total: int, label: str, enabled: bool):
    from tqdm import tqdm

    tty = sys.stderr.isatty()
    return tqdm(total=total, desc=label, unit="run", disable=not enabled, file=sys.stderr,
                dynamic_ncols=True, smoothing=0.1, mininterval=0.2 if tty else 10.0)


def run_serial(tasks: list, on_row: Callable[[dict], None], *, progress: bool = True,
               label: str = "sweep") -> None:
    with _progress(len(tasks), label, progress) as bar:
        for task in tasks:
            on_row(run_one(task))
            bar.update(1)


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int = 2, dashboard: bool = False,
                connect_timeout_s: float = 10.0):
    """A ``distributed.Client``: of a new local cluster of ``workers``
    single-threaded processes listening on 127.0.0.1 only (dashboard off, or
    on 127.0.0.1 with a free port), or of the scheduler at ``scheduler``."""
    try:
        from distributed import Client, LocalCluster
    except ImportError as exc:  # pragma: no cover - a dependency of the project
        raise SchedulerError(f"dask.distributed is not installed: {exc}") from exc
    with contextlib.ExitStack() as stack:
        if scheduler:
            try:
                client = stack.enter_context(Client(scheduler, timeout=f"{connect_timeout_s}s"))
            except (OSError, TimeoutError, ValueError) as exc:
                raise SchedulerError(f"cannot connect to the Dask scheduler at {scheduler}: "
                                     f"{exc}") from None
        else:
            if workers < 1:
                raise SchedulerError(f"--workers must be >= 1, got {workers}")
            cluster = stack.enter_context(LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True, host=LOOPBACK,
                dashboard_address=f"{LOOPBACK}:0" if dashboard else None,
                silence_logs=logging.ERROR))
            client = stack.enter_context(Client(cluster))
            if dashboard:
                print(f"Dask dashboard: {client.dashboard_link}", file=sys.stderr)
        yield client


def run_dask(tasks: list, on_row: Callable[[dict], None], client, *, progress: bool = True,
             label: str = "sweep") -> None:
    """Every task on the cluster, rows handed to ``on_row`` as they finish
    (any order); a task whose worker died is a failed row, not an exception."""
    from distributed import as_completed

    by_key = {f"hil-sweep-{task.key}": task for task in tasks}
    futures = [client.submit(run_one, task, key=key, pure=False, retries=0)
               for key, task in by_key.items()]
    with _progress(len(futures), label, progress) as bar:
        for future in as_completed(futures):
            task = by_key[future.key]
            try:
                row = future.result()
            except Exception as exc:  # noqa: BLE001 - KilledWorker, lost data, ...
                row = failed_row(task, f"{type(exc).__name__}: {exc}")
            on_row(row)
            future.release()
            bar.update(1)


def unique_tasks(tasks: Iterable) -> list:
    """One task per key (two points that resolve to the same inputs run once)."""
    seen: dict[str, Any] = {}
    for task in tasks:
        seen.setdefault(task.key, task)
    return list(seen.values())
