"""Where the runs execute: in this process, or on Dask (a local cluster of
processes on 127.0.0.1, or an existing cluster by its scheduler address),
and the journal that makes a sweep resumable.

Runs travel in *batches*: one Dask task runs several runs back to back
(:func:`batch_size`: about a second of work, and at least a few tasks per
worker so the last ones balance), so what the scheduler costs per task (a
few ms: messages, pickling, bookkeeping) stays well under 5 % of the task.
Every process that runs them is warmed once (:func:`warm_up`: imports, the
numba caches of the plant and the laws, the DBC), the client first (a cold
numba cache is compiled once, then loaded by every worker), the workers by a
worker plugin (also a worker that starts later).

The journal (``OUT/journal/``) is a folder of Parquet parts: every batch
that comes back (every few seconds on the serial path) is one part, written
to a hidden temporary name and renamed, so a part is there whole or not at
all; a re-run of the same sweep skips every run key the parts hold, and an
interrupted sweep loses at most the batches in flight. :meth:`Journal.load`
is the one place a journal is read (parts, and the ``runs.jsonl`` of a sweep
journalled by an earlier version, a torn last line ignored); a finished sweep
compacts its parts into one.

Ctrl-C: SIGINT is held back (blocked) while a local cluster starts and
stops; its threads and worker processes inherit the mask (the workers also
ignore SIGINT once warmed), so of a terminal's Ctrl-C only this process sees
it; distributed's shutdown chatter is silenced, and the caller gets one
KeyboardInterrupt after the journal is written.
"""
from __future__ import annotations

import contextlib
import gc
import json
import logging
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from functools import lru_cache
from pathlib import Path
from typing import Any

from hil.common.errors import HilError
from hil.common.process import sigint_deferred
from hil.sweep.runner import result_columns, run_one

log = logging.getLogger(__name__)

LOOPBACK = "127.0.0.1"
JOURNAL_DIR = "journal"  # OUT/journal/part-*.parquet
LEGACY_JOURNAL = "runs.jsonl"  # the journal of earlier versions: read, never written
# batching: a task is about this much work, and a worker gets at least this many tasks
TARGET_TASK_S = 1.0
MIN_TASKS_PER_WORKER = 4
MAX_AUTO_BATCH = 256
# CPU seconds per simulated second of a run, measured on this project's 2-core
# machine (benchmarks/bench_sweep.py): the offline loop with the compiled law
# and its indices and bits, and the embedded HIL engine on a virtual bus
RUN_COST_S_PER_SIM_S = {"offline": 0.0006, "bus": 0.03}
RUN_SETUP_S = 0.005
# the serial path writes a journal part at least this often [s] and every this many runs
SERIAL_FLUSH_S = 2.0
SERIAL_FLUSH_RUNS = 256


# the local cluster without a dashboard: what its servers poll for the
# dashboard and for diagnostics, less often (idle, measured here: a worker
# 1.4 % of a core -> 0.2 %, the client's process with scheduler and nannies
# 2.0 % -> 0.4 %; on a loaded machine a sweep's wall time, and so this, grows)
QUIET_CLUSTER = {
    "distributed.worker.profile.enabled": False,  # stack samples every 10 ms (profile page)
    "distributed.admin.tick.interval": "1s",  # event-loop latency ticks (was 20 ms)
    "distributed.admin.system-monitor.interval": "5s",  # CPU/memory graphs (was 500 ms)
    "distributed.worker.memory.monitor-interval": "1s",  # memory limits (was 100 ms)
    # root tasks are queued on the scheduler and handed out as workers free up:
    # stealing's 100 ms callback has nothing to balance
    "distributed.scheduler.work-stealing": False,
}


class SchedulerError(HilError, RuntimeError):
    """The Dask scheduler cannot be reached or the cluster cannot start."""


# ----------------------------------------------------------------------------- journal
class Journal:
    """The finished runs of one sweep, in ``out_dir`` (module docstring). A
    row is reused only if this code could have written it (:func:`reusable_row`);
    any other (a torn, non-UTF-8 or non-JSON line of ``runs.jsonl``, a damaged
    part, NaN, missing metrics, wrong types, nesting) is counted in
    ``refused`` by its reason, logged (three times a reason), and its run done
    again."""

    def __init__(self, out_dir: Path) -> None:
        self.out_dir = Path(out_dir)
        self.dir = self.out_dir / JOURNAL_DIR
        self.legacy = self.out_dir / LEGACY_JOURNAL
        self.refused: dict[str, int] = {}
        self._sequence = 0

    def parts(self) -> list[Path]:
        return sorted(self.dir.glob("part-*.parquet")) if self.dir.is_dir() else []

    def _refuse(self, where: str, why: str) -> None:
        self.refused[why] = self.refused.get(why, 0) + 1
        if self.refused[why] <= 3:
            log.warning("%s: %s: ignored, its run is done again", where, why)

    def _keep(self, rows: dict[str, dict[str, Any]], row: Any, where: str) -> None:
        why = reusable_row(row)
        if why is not None:
            self._refuse(where, why)
        else:
            rows[row["run_key"]] = row

    def load(self) -> dict[str, dict[str, Any]]:
        """Every journalled run by its key, later parts over earlier ones: the
        one function that reads a journal."""
        rows: dict[str, dict[str, Any]] = {}
        self.refused = {}
        if self.legacy.exists():
            with self.legacy.open("rb") as f:
                for number, raw in enumerate(f, 1):
                    where = f"{self.legacy}:{number}"
                    try:
                        line = raw.decode("utf-8").strip()
                    except UnicodeDecodeError:
                        self._refuse(where, "not UTF-8")
                        continue
                    if not line:
                        continue
                    try:
                        row = json.loads(line)
                    except (ValueError, RecursionError):  # torn write, garbage, nested too deep
                        self._refuse(where, "not a JSON row")
                        continue
                    self._keep(rows, row, where)
        parts = self.parts()
        if parts:
            import pyarrow.parquet as pq

            for part in parts:
                try:
                    table = pq.read_table(part)
                except Exception:  # noqa: BLE001 - a damaged part: its runs run again
                    self._refuse(str(part), "unreadable journal part")
                    continue
                for number, row in enumerate(table.to_pylist(), 1):
                    self._keep(rows, row, f"{part}, row {number}")
        return rows

    def append(self, rows: list[dict[str, Any]]) -> Path | None:
        """One part holding ``rows`` (non-finite floats as nulls), whole or not at all."""
        if not rows:
            return None
        self.dir.mkdir(parents=True, exist_ok=True)
        self._sequence += 1
        name = f"part-{time.time_ns():020d}-{os.getpid()}-{self._sequence:06d}.parquet"
        return self._write(rows, self.dir / name)

    def _write(self, rows: list[dict[str, Any]], path: Path) -> Path:
        import pyarrow as pa
        import pyarrow.parquet as pq

        columns: dict[str, None] = {}
        for row in rows:
            columns.update(dict.fromkeys(row))
        data = {name: [_clean(row.get(name)) for row in rows] for name in columns}
        table = pa.Table.from_pydict(data)
        tmp = path.with_name(f".{path.name}.tmp")
        with sigint_deferred():  # an interrupt between write and rename leaves no part
            pq.write_table(table, tmp)
            os.replace(tmp, path)
        return path

    def compact(self) -> None:
        """The parts as one (after a finished sweep): loads faster, fewer files."""
        parts = self.parts()
        if len(parts) < 2:
            return
        rows = self.load()
        self._sequence += 1
        merged = self.dir / f"part-{time.time_ns():020d}-{os.getpid()}-{self._sequence:06d}.parquet"
        self._write(list(rows.values()), merged)
        for part in parts:
            with contextlib.suppress(OSError):
                part.unlink()
        for stale in self.dir.glob(".part-*.tmp"):  # an interrupted write's leftovers
            with contextlib.suppress(OSError):
                stale.unlink()


def _clean(value: Any) -> Any:
    return None if isinstance(value, float) and not math.isfinite(value) else value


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


# ----------------------------------------------------------------------------- signals
class DropSyncCancelNameError(logging.Filter):
    """Drops the one error distributed's ``sync()`` logs when a Ctrl-C lands
    before its future exists: its ``cancel`` callback reads the unassigned
    ``future`` (a NameError in distributed/utils.py, logged by the event loop
    that runs the callback). The interrupt itself is handled by the sweep:
    the record says nothing a user can act on. Every other record passes."""

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        if not isinstance(exc, NameError) or exc.__traceback__ is None:
            return True
        tb = exc.__traceback__
        while tb.tb_next is not None:
            tb = tb.tb_next
        code = tb.tb_frame.f_code
        return not (code.co_name == "cancel"
                    and Path(code.co_filename).parts[-2:] == ("distributed", "utils.py"))


#: the loggers an event loop reports a failed callback on (tornado's, asyncio's)
CALLBACK_LOGGERS = ("tornado.application", "asyncio")


@contextlib.contextmanager
def sync_cancel_bug_dropped() -> Iterator[None]:
    filters = [(logging.getLogger(name), DropSyncCancelNameError()) for name in CALLBACK_LOGGERS]
    for logger, f in filters:
        logger.addFilter(f)
    try:
        yield
    finally:
        for logger, f in filters:
            logger.removeFilter(f)


@contextlib.contextmanager
def quiet_dask() -> Iterator[None]:
    """distributed's, tornado's and asyncio's logging off (a shutdown after an interrupt)."""
    loggers = [logging.getLogger(name) for name in ("distributed", "tornado", "asyncio")]
    levels = [logger.level for logger in loggers]
    for logger in loggers:
        logger.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for logger, level in zip(loggers, levels):
            logger.setLevel(level)


# ----------------------------------------------------------------------------- warming
def warm_up(controllers: Iterable[str] = ("et-acc",), engines: Iterable[str] = ("offline",)
            ) -> float:
    """Import and load what a run needs, once per process: the closed loop,
    the numba caches of the plant's RK4 and of each law (compiled here if
    the cache is cold), the DBC and its codec. Returns the seconds it took."""
    start = time.perf_counter()
    from controller_app.law import make_controller
    from hil.simulation import simulator  # noqa: F401 - the closed loop's imports
    from hil.sweep.busbits import command_bits
    from plant_emulator.model import VehicleParams, rk4_advance

    rk4_advance((0.0, 0.0, 0.0, 1.0, 0.0, 0.0), 0.0, 0.0, 0.001, 1, VehicleParams())
    for name in dict.fromkeys(controllers):
        make_controller(name)
    command_bits({"traction": [0.0], "steering": [0.0]}, "exact")
    if "bus" in engines:
        from hil.sweep import bus  # noqa: F401 - the embedded engine's imports
    return time.perf_counter() - start


# ----------------------------------------------------------------------------- batches
@lru_cache(maxsize=64)
def _scenario_duration_s(scenario: str) -> float:
    from controller_app.law.reference import get_scenario

    return get_scenario(scenario).duration_s


def estimated_run_s(task: Any) -> float:
    """CPU seconds one run is expected to take (:data:`RUN_COST_S_PER_SIM_S`)."""
    duration = task.duration_s or _scenario_duration_s(task.scenario)
    rate = RUN_COST_S_PER_SIM_S.get(getattr(task, "engine", "offline"),
                                    RUN_COST_S_PER_SIM_S["bus"])
    return RUN_SETUP_S + duration * rate * (0.001 / task.plant_dt_s)


def batch_size(tasks: list, workers: int) -> int:
    """Runs per task: about :data:`TARGET_TASK_S` of work, and at least
    :data:`MIN_TASKS_PER_WORKER` tasks per worker when there are enough runs."""
    if not tasks:
        return 1
    mean = sum(estimated_run_s(t) for t in tasks) / len(tasks)
    by_cost = max(1, round(TARGET_TASK_S / mean))
    by_balance = max(1, math.ceil(len(tasks) / (max(1, workers) * MIN_TASKS_PER_WORKER)))
    return min(by_cost, by_balance, MAX_AUTO_BATCH)


def batches(tasks: list, size: int) -> list[list]:
    return [tasks[i:i + size] for i in range(0, len(tasks), size)]


def run_batch(tasks: list) -> list[dict[str, Any]]:
    """One Dask task: the runs one after the other (run_one never raises);
    each row also gets the CPU seconds its run took in this process
    (``cpu_s``) and when it started (``started_at``, Unix time [s])."""
    rows = []
    for task in tasks:
        started, start = time.time(), time.process_time()
        row = run_one(task)
        row["cpu_s"] = time.process_time() - start
        row["started_at"] = started
        rows.append(row)
    return rows


# ----------------------------------------------------------------------------- execution
def _progress(total: int, label: str, enabled: bool):
    from tqdm import tqdm

    tty = sys.stderr.isatty()
    return tqdm(total=total, desc=label, unit="run", disable=not enabled, file=sys.stderr,
                dynamic_ncols=True, smoothing=0.1, mininterval=0.2 if tty else 10.0)


@contextlib.contextmanager
def frozen_heap() -> Iterator[None]:
    """What the process holds now out of the cyclic collector's scans until
    the end (``gc.freeze``): a sweep's warm process holds ~150,000-200,000
    objects, and every full collection during the runs would scan them again.
    A worker keeps its heap frozen for its life (:mod:`hil.sweep.warm`)."""
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def run_serial(tasks: list, on_rows: Callable[[list[dict]], None], *, progress: bool = True,
               label: str = "sweep") -> None:
    """Every task in this process; rows handed to ``on_rows`` every
    :data:`SERIAL_FLUSH_S` or :data:`SERIAL_FLUSH_RUNS` (and those done when interrupted)."""
    pending: list[dict] = []
    last = time.monotonic()
    with _progress(len(tasks), label, progress) as bar, frozen_heap():
        try:
            for task in tasks:
                pending += run_batch([task])
                bar.update(1)
                if len(pending) >= SERIAL_FLUSH_RUNS or time.monotonic() - last >= SERIAL_FLUSH_S:
                    rows, pending = pending, []
                    on_rows(rows)
                    last = time.monotonic()
        finally:
            if pending:
                on_rows(pending)


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int = 2, dashboard: bool = False,
                connect_timeout_s: float = 10.0):
    """A ``distributed.Client``: of a new local cluster of ``workers``
    single-threaded processes listening on 127.0.0.1 only (dashboard off, or
    on 127.0.0.1 with a free port), or of the scheduler at ``scheduler``.
    SIGINT is deferred while it starts and while it closes; closing after an
    exception (Ctrl-C) is quiet."""
    try:
        from distributed import Client, LocalCluster
    except ImportError as exc:  # pragma: no cover - a dependency of the project
        raise SchedulerError(f"dask.distributed is not installed: {exc}") from exc
    stack = contextlib.ExitStack()
    stack.enter_context(sync_cancel_bug_dropped())  # closed last, after the client
    client = None
    if not scheduler:
        # multiprocessing's resource tracker unblocks SIGINT in the thread that
        # first starts it: started now, the workers spawned below keep the mask
        from multiprocessing import resource_tracker

        resource_tracker.ensure_running()
    try:
        with sigint_deferred():  # the cluster's threads and processes inherit the mask
            if scheduler:
                try:
                    client = stack.enter_context(Client(scheduler,
                                                        timeout=f"{connect_timeout_s}s"))
                except (OSError, TimeoutError, ValueError) as exc:
                    raise SchedulerError(f"cannot connect to the Dask scheduler at {scheduler}: "
                                         f"{exc}") from None
            else:
                if workers < 1:
                    raise SchedulerError(f"--workers must be >= 1, got {workers}")
                import dask

                if not dashboard:
                    stack.enter_context(dask.config.set(QUIET_CLUSTER))
                cluster = stack.enter_context(LocalCluster(
                    n_workers=workers, threads_per_worker=1, processes=True, host=LOOPBACK,
                    dashboard_address=f"{LOOPBACK}:0" if dashboard else None,
                    # the scheduler's HTTP endpoints (health, metrics) listen even without
                    # the dashboard, on 8787 unless told: a free loopback port, no clash
                    scheduler_kwargs={"dashboard_address": f"{LOOPBACK}:0"},
                    silence_logs=logging.ERROR))
                client = stack.enter_context(Client(cluster))
                if dashboard:
                    print(f"Dask dashboard: {client.dashboard_link}", file=sys.stderr)
        yield client
    except BaseException:
        with sigint_deferred(), quiet_dask():
            if client is not None and not scheduler:  # our workers: no heartbeat errors
                with contextlib.suppress(Exception):
                    client.run(_quiet_worker, wait=True)
            stack.close()
        raise
    else:
        with sigint_deferred():
            stack.close()


def _quiet_worker() -> None:
    """In a worker of this sweep's own cluster, closing after an interrupt:
    its logging off (the scheduler goes away under running tasks)."""
    for name in ("distributed", "tornado", "asyncio"):
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)


def cluster_workers(client) -> int:
    """Workers the cluster has now (at least 1 for the batch size)."""
    return max(1, len(client.scheduler_info().get("workers", {})))


def run_dask(tasks: list, on_rows: Callable[[list[dict]], None], client, *,
             progress: bool = True, label: str = "sweep", batch: int | None = None) -> int:
    """Every task on the cluster in batches (``batch`` runs each; default
    :func:`batch_size`), rows handed to ``on_rows`` per batch as they finish
    (any order); a batch whose worker died gives failed rows, not an
    exception. Returns the batch size used."""
    from distributed import as_completed

    size = batch or batch_size(tasks, cluster_workers(client))
    groups = {f"hil-sweep-{group[0].key}-{len(group)}": group for group in batches(tasks, size)}
    futures = [client.submit(run_batch, group, key=key, pure=False, retries=0)
               for key, group in groups.items()]
    try:
        with _progress(len(tasks), label, progress) as bar:
            for future in as_completed(futures):
                group = groups[future.key]
                try:
                    rows = future.result()
                except Exception as exc:  # noqa: BLE001 - KilledWorker, lost data, ...
                    rows = [failed_row(task, f"{type(exc).__name__}: {exc}") for task in group]
                on_rows(rows)
                future.release()
                bar.update(len(rows))
    except BaseException:
        with sigint_deferred(), quiet_dask(), contextlib.suppress(Exception):
            client.cancel(futures)
        raise
    return size


def unique_tasks(tasks: Iterable) -> list:
    """One task per key (two points that resolve to the same inputs run once)."""
    seen: dict[str, Any] = {}
    for task in tasks:
        seen.setdefault(task.key, task)
    return list(seen.values())
