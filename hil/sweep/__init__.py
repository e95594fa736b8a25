"""Trade-off and robustness studies of the offline closed loop, and of the
embedded HIL run on a virtual bus with fault injection, at scale.

    spec = load_spec("hil/sweep/presets/remark2-round.toml")        # TOML, see hil.sweep.spec
    outcome = run_sweep(spec, Path("runs/remark2"))      # local Dask cluster on 127.0.0.1
    outcome = run_sweep(spec, out, scheduler="tcp://host:8786")   # an existing cluster
    outcome = run_sweep(spec, out, serial=True)          # in this process

Each point of the sweep (scenario × controller × cases × grid × random
sample) runs ``perturbations`` times with ψ(0) + k·perturbation_rad (the
trigger counts are chaotic in ψ(0)); each run is keyed by a hash of its
inputs and the code version, journalled as soon as it is back, and skipped
when the sweep is run again. ``hil sweep`` is the command. Outputs in the
directory: ``runs.parquet``/``.csv``, ``points.parquet``/``.csv``,
``summary.md``, the PNGs (:mod:`hil.sweep.plots`), ``journal/`` (Parquet
parts, :class:`~hil.sweep.execute.Journal`) and ``spec.json`` (the spec as run).
"""
from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.common.process import sigint_deferred
from hil.sweep.execute import (
    Journal,
    SchedulerError,
    dask_client,
    run_dask,
    run_serial,
    unique_tasks,
    warm_up,
)
from hil.sweep.runner import code_version
from hil.sweep.spec import (
    Scale,
    SpecError,
    SweepSpec,
    expand,
    load_spec,
    parse_spec,
    with_overrides,
)

__all__ = ["SchedulerError", "SpecError", "SweepOutcome", "SweepSpec", "load_spec",
           "parse_spec", "run_sweep", "with_overrides"]


@dataclass
class SweepOutcome:
    out_dir: Path
    n_runs: int  # runs of the sweep (distinct keys)
    n_points: int
    ran: int  # executed now
    reused: int  # taken from the journal
    failed: int  # failed runs in the table
    wall_s: float  # of the execution (0 when nothing ran)
    backend: str
    files: list[Path] = field(default_factory=list)
    batch: int = 1  # runs per Dask task (1 on the serial path)
    warm_up_s: dict[str, float] = field(default_factory=dict)  # process -> seconds


def _spec_json(spec: SweepSpec) -> dict[str, Any]:
    def plain(value: Any) -> Any:
        if isinstance(value, Scale):
            return {"scale": value.factor}
        if isinstance(value, (list, tuple)):
            return [plain(v) for v in value]
        if isinstance(value, dict):
            return {k: plain(v) for k, v in value.items()}
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            return plain(dataclasses.asdict(value))
        return value

    return plain({f.name: getattr(spec, f.name) for f in dataclasses.fields(spec)})


def run_sweep(spec: SweepSpec, out_dir: Path, *, serial: bool = False,
              scheduler: str | None = None, workers: int = 2, dashboard: bool = False,
              retry_failed: bool = False, plots: bool = True, progress: bool = True,
              connect_timeout_s: float = 10.0, batch: int | None = None) -> SweepOutcome:
    """Run what the journal in ``out_dir`` does not hold yet, then write the
    tables, the figures and the summary from every run of the sweep.
    ``batch``: runs per Dask task (default :func:`hil.sweep.execute.batch_size`).
    A KeyboardInterrupt leaves the journal with every run that came back."""
    with sigint_deferred():  # a Ctrl-C is raised after the imports, not inside one
        from hil.sweep.plots import write_plots
        from hil.sweep.report import git_describe, summary_markdown
        from hil.sweep.table import point_rows, run_rows, write_table

    versions = {engine: code_version(engine) for engine in spec.engines}
    version = ", ".join(f"{v} ({e})" if len(versions) > 1 else v for e, v in versions.items())
    runs = expand(spec, versions)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "spec.json").write_text(json.dumps(_spec_json(spec), indent=2) + "\n")
    journal = Journal(out_dir)
    done = journal.load()
    tasks = unique_tasks(run.task for run in runs)
    todo = [t for t in tasks if t.key not in done
            or (retry_failed and done[t.key].get("status") != "ok")]
    reused = len(tasks) - len(todo)

    def on_rows(rows: list[dict[str, Any]]) -> None:
        journal.append(rows)
        for row in rows:
            done[row["run_key"]] = row

    backend = "this process" if serial else (f"the Dask cluster at {scheduler}" if scheduler
                                             else f"a local Dask cluster ({workers} processes)")
    size, warm = 1, {}
    start = time.perf_counter()
    if todo:
        # here first: a cold numba cache is compiled once, then every worker loads it
        warm["client"] = warm_up(spec.controllers, spec.engines)
        if serial:
            start = time.perf_counter()
            run_serial(todo, on_rows, progress=progress, label=spec.name)
        else:
            from hil.sweep.warm import warm_workers

            with dask_client(scheduler, workers, dashboard, connect_timeout_s) as client:
                warm.update(warm_workers(client, spec.controllers, spec.engines,
                                         own_cluster=scheduler is None))
                start = time.perf_counter()  # the cluster's start-up is not run time
                size = run_dask(todo, on_rows, client, progress=progress, label=spec.name,
                                batch=batch)
    wall = time.perf_counter() - start if todo else 0.0
    journal.compact()

    rows = run_rows(runs, done, spec)
    points = point_rows(rows)
    files = [*write_table(rows, out_dir / "runs"), *write_table(points, out_dir / "points")]
    figures = write_plots(spec, points, out_dir) if plots else []
    files += figures
    facts = {"code_version": version, "git": git_describe(Path(__file__).resolve().parent.parent),
             "ran": len(todo), "reused": reused, "backend": backend, "wall_s": wall,
             "batch": size}
    summary = out_dir / "summary.md"
    summary.write_text(summary_markdown(spec, points, rows, figures, facts))
    files.append(summary)
    return SweepOutcome(out_dir=out_dir, n_runs=len(tasks), n_points=len(points), ran=len(todo),
                        reused=reused, failed=sum(1 for r in rows if r["status"] != "ok"),
                        wall_s=wall, backend=backend, files=files)
