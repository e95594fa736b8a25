"""After a run: metrics.json (the indices of (72), the keys of ``hil sim``, the
path-frame indices, the divergence verdict), the figures of ``hil sim`` (and of
the car segment for a chain run) and run.json, then the post-process hooks
(the bus-load report)."""
from __future__ import annotations

import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from hil.common.codec import STATE_PERIOD_S
from hil.common.runfolder import (
    CAR_SUMMARY,
    CONTROLLER_SUMMARY,
    METRICS,
    RETIMED_REFERENCE,
    RUN_INFO,
    TRUTH,
    write_json,
)

logger = logging.getLogger(__name__)


def result_from_samples(samples: dict[str, np.ndarray], scenario: str, controller: str,
                        law_compute_s: float | None, control_period_s: float = STATE_PERIOD_S,
                        plant_dt_s: float = 0.001) -> Any:
    """The HIL run as a :class:`hil.simulation.simulator.SimulationResult` (for the
    metrics and the figures of ``hil sim``); ``law_compute_s`` is the law's own
    computation time over the run (the offline ``ct_s``); the samples are the
    state frames', one per DBC state cycle (``control_period_s``)."""
    from hil.simulation.simulator import SimulationResult

    state = np.column_stack([samples[name] for name in (
        "x_m", "y_m", "psi_rad", "u_mps", "v_mps", "r_radps")])
    reference = np.column_stack([samples[name] for name in (
        "x_d_m", "y_d_m", "vx_d_mps", "vy_d_mps", "ax_d_mps2", "ay_d_mps2")])
    internals = {name[len("internal."):]: values for name, values in samples.items()
                 if name.startswith("internal.")}
    return SimulationResult(
        scenario=scenario, controller=controller, t_s=samples["t_s"], state=state,
        reference=reference, traction_n=samples["traction_n"],
        steering_rad=samples["steering_rad"],
        traction_sent=samples["traction_sent"].astype(bool),
        steering_sent=samples["steering_sent"].astype(bool), internals=internals,
        ct_s=law_compute_s if law_compute_s is not None else float("nan"),
        control_period_s=control_period_s, plant_dt_s=plant_dt_s,
        final_state=state[-1] if len(state) else np.zeros(6))


STATE_NAMES = ("x_m", "y_m", "psi_rad", "u_mps", "v_mps", "r_radps")


def estimator_errors(samples: dict[str, np.ndarray], truth: dict[str, np.ndarray]
                     ) -> dict[str, float]:
    """What the controller saw (the gateway's estimate) against the truth."""
    from hil.simulation.metrics import wrap_angle

    position = np.hypot(samples["x_m"] - truth["x_m"], samples["y_m"] - truth["y_m"])
    heading = wrap_angle(samples["psi_rad"] - truth["psi_rad"])
    return {"estimator_position_rms_m": float(np.sqrt(np.mean(position ** 2))),
            "estimator_position_max_m": float(np.max(position)),
            "estimator_heading_rms_rad": float(np.sqrt(np.mean(heading ** 2))),
            "estimator_heading_max_rad": float(np.max(np.abs(heading)))}


def retimed_reference_of(run_dir: Path, retimed: Any = None) -> tuple[Any, str | None]:
    """The re-timed reference to compute the indices against, and what it is:
    ``retimed`` if given (a callable t -> Reference, a table, or a CSV path),
    else the run folder's ``reference_retimed.csv`` if a law wrote one, else
    (None, None). A CSV is checked in one streamed pass and given as its path
    (read alongside the samples: :class:`hil.runner.runscan.ReferenceStream`);
    one that does not read raises ValueError (file and line)."""
    from hil.common.runfolder import iter_reference_rows

    def checked(path: Path) -> Path:
        for _ in iter_reference_rows(path):
            pass
        return path

    if retimed is None:
        path = run_dir / RETIMED_REFERENCE
        return (checked(path), RETIMED_REFERENCE) if path.is_file() else (None, None)
    if isinstance(retimed, (str, Path)):
        return checked(Path(retimed)), str(retimed)
    return retimed, "callable" if callable(retimed) else "table"


def time_run(t_s: np.ndarray, requested_s: float | None) -> dict[str, Any]:
    """run.json's durations: ``duration_s`` the scenario time that actually ran
    (the controller's samples: the last one's time plus one sample period; less
    than asked after Ctrl-C or a fault), ``duration_requested_s`` what was asked."""
    t = np.asarray(t_s, dtype=float)
    if t.size == 0:
        ran = 0.0
    else:
        period = float(np.median(np.diff(t))) if t.size > 1 else 0.0
        ran = round(float(t[-1]) + period, 6)  # on the sample grid (k · Ts), to the µs
    if isinstance(requested_s, (int, float)):
        ran = min(ran, float(requested_s))
    return {"duration_s": ran, "duration_requested_s": requested_s}


def scanned_time_run(scan: Any, requested_s: float | None) -> dict[str, Any]:
    """:func:`time_run` of a streamed pass (:func:`hil.runner.runscan.scan_run`):
    its last sample's time and its median sample interval (the same numbers as
    the median of the whole array's differences)."""
    if scan.rows == 0 or scan.end_s is None:
        ran = 0.0
    else:
        period = scan.indices.median_interval() if scan.rows > 1 else 0.0
        ran = round(float(scan.end_s) + period, 6)
    if isinstance(requested_s, (int, float)):
        ran = min(ran, float(requested_s))
    return {"duration_s": ran, "duration_requested_s": requested_s}


def finalize_run(run_dir: Path, run_info: dict[str, Any], plots: bool = True,
                 hooks: list[Callable[[Path, dict[str, Any]], None]] | None = None,
                 retimed: Any = None) -> dict[str, Any]:
    """metrics.json, the figures, run.json, then the post-process hooks. A chain
    run (``truth.csv`` present) has its indices on the car emulator's ground
    truth, and the estimator's errors beside them. ``retimed``: a re-timed
    reference (:func:`retimed_reference_of`; by default the folder's
    ``reference_retimed.csv``): the tracking indices against it too
    (``*_retimed_*``), and the divergence verdict on it. A run that lost the
    path (:func:`hil.simulation.metrics.divergence_verdict`) has
    ``diverged_at_s`` set and logs a WARNING.

    The run's files are read in one streamed pass (:func:`hil.runner.runscan.scan_run`):
    the indices are those of the whole arrays, bit for bit, the figures are
    drawn from the samples a reader of them looks for (every extreme of every
    curve), and the memory does not grow with the run's length."""
    from hil.runner.runscan import scan_run
    from hil.simulation.metrics import divergence_message

    controller_summary = json.loads((run_dir / CONTROLLER_SUMMARY).read_text())
    chain = (run_dir / TRUTH).exists()
    metrics: dict[str, Any]
    verdict = None
    try:
        retimed, retimed_name = retimed_reference_of(run_dir, retimed)
    except (OSError, ValueError) as exc:  # a law's file that does not read: said, not fatal
        logger.error("re-timed reference ignored: %s", exc)
        retimed, retimed_name = None, None
    scan = scan_run(run_dir, retimed, controller_summary.get("law_compute_s"), figures=plots)
    if scan.rows >= 2:
        indices = scan.indices
        assert indices is not None, "scanned for the indices"
        outcome = indices.finish(scan.last_weight)
        try:
            metrics = outcome["check"]()
        except ValueError as exc:  # e.g. a run that faulted before t = 5 s
            metrics = {"error": str(exc)}
        verdict = {**outcome["verdict"],
                   "reference": "scenario" if retimed is None else "retimed", "kind": "path"}
        if chain and "error" not in metrics:
            errors = indices.estimator_errors()
            engaged = errors.pop("car_engaged_fraction")
            metrics.update(errors)
            metrics["car_engaged_fraction"] = engaged
            # what the car applied (after its port's limits), next to what was commanded
            applied = indices.applied_metrics()
            metrics["mci_t_applied_n"] = applied["mci_t_n"]
            metrics["mci_delta_applied_rad"] = applied["mci_delta_rad"]
            car = run_dir / CAR_SUMMARY
            if car.exists():
                metrics["car_clamps"] = json.loads(car.read_text())["car_side"].get("clamps")
    else:
        metrics = {"error": "fewer than 2 controller samples"}
    metrics["retimed_reference"] = retimed_name
    metrics["diverged_at_s"] = None if verdict is None else verdict["diverged_at_s"]
    metrics["divergence"] = verdict
    if verdict is not None and metrics["diverged_at_s"] is not None:
        logger.warning("%s: %s", run_dir, divergence_message(verdict))
    metrics["fault"] = controller_summary.get("fault")
    metrics["interrupted"] = bool(run_info.get("interrupted", False))
    run_info = {**run_info, **scanned_time_run(scan, run_info.get("duration_s"))}
    metrics["run"] = run_info
    write_json(run_dir / METRICS, metrics)
    if plots and scan.rows > 2:
        from hil.runner.runscan import figure_result

        try:
            from hil.simulation.plots import plot_all
            # a FigureData carries what plot_all reads of a SimulationResult
            figures: list[Any] = [figure_result(scan, run_info.get("scenario", ""),
                                                run_info.get("controller", ""))]
            plot_all(figures, run_dir)
        except Exception:  # noqa: BLE001 - plots must not lose the run folder
            logger.exception("plots failed (the rest of the run folder is written)")
        if chain:
            try:
                from hil.runner.carplots import plot_car_segment
                from hil.runner.runscan import figure_track
                plot_car_segment(run_dir, retimed=retimed,
                                 time_scale=float(run_info.get("time_scale", 1.0) or 1.0),
                                 label=run_info.get("controller"),
                                 track=figure_track(scan, run_info.get("controller")),
                                 verdict=verdict)
            except Exception:  # noqa: BLE001
                logger.exception("car segment plots failed (the rest of the run folder is "
                                 "written)")
    write_json(run_dir / RUN_INFO, run_info)
    for hook in hooks or ():
        try:
            hook(run_dir, run_info)
        except Exception:  # noqa: BLE001
            logger.exception("run-folder hook %r failed", hook)
    return metrics


def mark_interrupted(run_dir: Path, during: str) -> bool:
    """A signal ended the command after the run itself (``during``: what was
    going on): run.json and metrics.json say ``interrupted`` too. False if the
    folder holds no run.json."""
    run_dir = Path(run_dir)
    try:
        run_info = json.loads((run_dir / RUN_INFO).read_text())
    except (OSError, ValueError):
        return False
    if not isinstance(run_info, dict):
        return False
    if not run_info.get("interrupted"):
        run_info["interrupted"] = True
        run_info["interrupted_during"] = during
        write_json(run_dir / RUN_INFO, run_info)
    try:
        metrics = json.loads((run_dir / METRICS).read_text())
    except (OSError, ValueError):
        return True
    if isinstance(metrics, dict) and not metrics.get("interrupted"):
        metrics["interrupted"] = True
        if isinstance(metrics.get("run"), dict):
            metrics["run"] = run_info
        write_json(run_dir / METRICS, metrics)
    return True
