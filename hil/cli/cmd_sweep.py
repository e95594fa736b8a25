"""``hil sweep``: trade-off and robustness studies of the offline closed loop
(many runs of ``hil sim``), on Dask, with a table, Pareto plots and a summary.

    hil sweep hil/sweep/presets/remark2-round.toml --out runs/remark2-round
    hil sweep hil/sweep/presets/robustness-et-acc.toml --scheduler tcp://HOST:8786
    hil sweep hil/sweep/presets/remark2-round.toml --grid law.b_r=0.05,0.1 --param law.a_r=0.2

By default the runs go to a local Dask cluster of --workers processes that
listens on 127.0.0.1 only; --scheduler uses an existing cluster unchanged
(its workers need this project installed, at the same version); --serial
runs in this process. Runs travel in batches (--batch runs per Dask task,
about a second of work by default). A re-run with the same --out skips every
run already in its journal (OUT/journal/, each run keyed by its inputs and
the code version); a failed run is recorded with its error. Ctrl-C keeps the
journal and exits 130. The sweep file format is in docs/sweep.md.
Exit status: 0 all runs ok, 1 some failed, 2 bad spec or options, 130
interrupted (re-run to resume).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

MAX_PERTURBATIONS = 1000  # runs per point: medians and ranges need no more
MAX_CONNECT_TIMEOUT_S = 3600.0
MAX_BATCH = 1000  # runs per Dask task


def add_parser(subparsers) -> argparse.ArgumentParser:
    from hil.common import cliargs

    parser = subparsers.add_parser(
        "sweep",
        help="parameter / robustness sweeps of the offline loop on Dask, with Pareto plots",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("spec", type=Path, help="the sweep file (TOML)")
    parser.add_argument("--out", type=cliargs.writable_dir, default=None,
                        help="output directory (default: runs/sweep/<name of the sweep>)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--scheduler", metavar="ADDRESS", default=None,
                       help="address of an existing Dask scheduler, e.g. tcp://HOST:8786 "
                            "(default: a new local cluster on 127.0.0.1)")
    where.add_argument("--serial", action="store_true", help="run in this process, no Dask")
    parser.add_argument("--workers", type=cliargs.workers(), default=2,
                        help=f"processes of the local cluster, at most {cliargs.max_workers()} "
                             f"({cliargs.WORKERS_PER_CPU} per CPU this process may use) "
                             "(default: 2)")
    parser.add_argument("--batch", type=cliargs.integer(1, MAX_BATCH), default=None,
                        metavar="N",
                        help=f"runs per Dask task, at most {MAX_BATCH} (default: about 1 s of "
                             "work, at least 4 tasks per worker)")
    parser.add_argument("--connect-timeout", type=cliargs.duration(MAX_CONNECT_TIMEOUT_S),
                        default=10.0, metavar="S",
                        help="how long to try to reach --scheduler [s], at most "
                             f"{MAX_CONNECT_TIMEOUT_S:g} (default: 10)")
    parser.add_argument("--dashboard", action="store_true",
                        help="start the local cluster's dashboard on 127.0.0.1 (a free port)")
    parser.add_argument("--param", action="append", default=[], metavar="KIND.NAME=VALUE",
                        help="fix a parameter for every run (repeatable; a bare NAME is a law "
                             "parameter), e.g. law.a_r=0.2, plant.mass_kg=1600, link.delay_s=2ms")
    parser.add_argument("--grid", action="append", default=[], metavar="KIND.NAME=V1,V2,...",
                        help="sweep a parameter over these values (repeatable; replaces its "
                             "axis in the file)")
    parser.add_argument("--perturbations", type=cliargs.integer(1, MAX_PERTURBATIONS),
                        default=None,
                        help=f"runs per point, at most {MAX_PERTURBATIONS}, ψ(0) + k·1e-9 rad "
                             "(default: the file's)")
    parser.add_argument("--duration", type=cliargs.duration(cliargs.MAX_SIM_DURATION_S),
                        default=None,
                        help="simulated time [s], more than 5 and at most "
                             f"{cliargs.MAX_SIM_DURATION_S:g} (every sample of a run is kept "
                             "in memory) (default: the file's, else the scenario's)")
    parser.add_argument("--retry-failed", action="store_true",
                        help="run again the runs the journal holds as failed")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNGs")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    import os

    if not getattr(args, "verbose", 0):  # the local cluster's start/stop chatter (read at import)
        os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "error")
    from hil.common.process import sigint_deferred

    try:
        with sigint_deferred():  # a Ctrl-C is raised after the imports, not inside one
            from hil.common.errors import UsageError
            from hil.common.runfolder import refuse_other_kind
            from hil.sweep import SchedulerError, SpecError, load_spec, run_sweep, with_overrides
        try:
            spec = with_overrides(load_spec(args.spec), fixed=args.param, grid=args.grid,
                                  perturbations=args.perturbations, duration_s=args.duration)
            if args.workers < 1:
                raise SpecError(f"--workers must be >= 1, got {args.workers}")
            out = args.out or Path("runs/sweep") / spec.name
            refuse_other_kind(out, "hil sweep")
            outcome = run_sweep(spec, out, serial=args.serial, scheduler=args.scheduler,
                                workers=args.workers, dashboard=args.dashboard,
                                retry_failed=args.retry_failed, plots=not args.no_plots,
                                progress=not args.no_progress,
                                connect_timeout_s=args.connect_timeout, batch=args.batch)
        except (SpecError, SchedulerError, UsageError) as exc:
            print(f"hil sweep: error: {exc}", file=sys.stderr)
            return 2
    except BaseException as exc:
        from hil.common.errors import EXIT_INTERRUPTED, interrupted
        from hil.common.process import forget_caught_interrupt

        if not interrupted(exc) or getattr(args, "debug", False):
            raise
        forget_caught_interrupt()
        print("hil sweep: interrupted; the runs done so far are in the journal, run the same "
              "command again to resume", file=sys.stderr)
        return EXIT_INTERRUPTED
    rate = f", {outcome.ran / outcome.wall_s:.2f} runs/s" if outcome.ran and outcome.wall_s else ""
    print(f"{spec.name}: {outcome.n_runs} runs ({outcome.n_points} points), {outcome.ran} run now "
          f"on {outcome.backend} in {outcome.wall_s:.1f} s{rate}, {outcome.reused} from the "
          f"journal, {outcome.failed} failed")
    pngs = sum(f.suffix == ".png" for f in outcome.files)
    print(f"wrote {outcome.out_dir}/summary.md, runs.parquet, points.parquet"
          + ("" if args.no_plots else f" and {pngs} PNGs"))
    return 1 if outcome.failed else 0
