"""The car segment of a chain run (``hil run --car``) as figures, and the
tracking of several runs side by side (``hil run --compare-with``).

Every ``--car`` run folder gets (unless ``--no-plots``):

``car_path.png``
    x-y of the car's ground truth (``truth.csv``), of the gateway's estimate
    (what the controller saw, ``samples.csv``), of the scenario's reference
    and, if the run has one, of the re-timed reference.
``car_commands.png``
    T (as the equivalent acceleration T/m of the port's mass, the unit the car's
    ACC takes) and the road-wheel angle δ: as the law asked (``traction_law_n``,
    ``steering_law_rad``), as the link held them (what the controller sent and
    the gateway applies), as the car port sent them in the car's frames
    (``car_commands.csv``; frames the port changed, its clamps, marked) and as
    the car applied them (``truth.csv``).
``car_errors.png``
    the path-frame errors of the truth (:mod:`hil.simulation.metrics`):
    cross-track e_n, along-track e_s and heading against the tangent e_ψ, and
    L_e with the divergence bound; against the re-timed reference too.

The scenario times of ``car_commands.csv`` come from
:func:`hil.common.runfolder.load_car_commands` (the controller's clock).
"""
from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hil.common.decimate import save_figure
from hil.common.runfolder import CAR_COMMANDS, CAR_SUMMARY, RUN_INFO
from hil.simulation.metrics import (
    DIVERGENCE_BOUND_M,
)

logger = logging.getLogger(__name__)

CAR_FIGURES = ("car_path.png", "car_commands.png", "car_errors.png")
COMPARE_TRACKING = "compare_tracking.png"  # the runs of --compare-with, side by side
DPI = 110
REFERENCE_COLUMNS = ("x_d_m", "y_d_m", "vx_d_mps", "vy_d_mps", "ax_d_mps2", "ay_d_mps2")


@dataclass
class RunTrack:
    """What one run folder says about where the vehicle went, as the figures
    draw it (:func:`hil.runner.runscan.figure_track`: each curve through every
    extreme of its pixel columns, paths bounded by the area they cover).

    ``lines``: (t, values) by curve: ``cross``, ``along``, ``heading``, ``le``
    (path-frame errors and L_e of the state against the scenario's reference;
    ``r_...`` against the re-timed one), ``traction_n``, ``steering_rad`` (held),
    ``traction_law_n``, ``steering_law_rad``, ``truth.traction_applied_n``,
    ``truth.steering_applied_rad`` (a chain run); ``samples``: the evenly
    spaced values of each curve (axis quantiles); ``paths``: (x, y) of
    ``reference``, ``retimed``, ``state`` (the truth of a chain run) and
    ``estimate`` (what the controller saw)."""

    label: str
    lines: dict[str, tuple[np.ndarray, np.ndarray]]
    samples: dict[str, np.ndarray]
    paths: dict[str, tuple[np.ndarray, np.ndarray]]
    start: tuple[float, float] | None
    count: int  # the run's samples
    chain: bool = False  # truth.csv: the state is the car's ground truth
    retimed: bool = False  # the errors against a re-timed reference too

    def errors(self, retimed: bool = False) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
        """((t, e_s), (t, e_n), (t, e_ψ), (t, L_e)) against the (re-timed) reference."""
        prefix = "r_" if retimed else ""
        return tuple(self.lines[prefix + name] for name in ("along", "cross", "heading", "le"))


def load_track(run_dir: Path, retimed: Any = None, label: str | None = None) -> RunTrack:
    """The run folder's curves, in one streamed pass
    (:func:`hil.runner.runscan.scan_run`: memory bounded whatever the run's
    length); ``retimed`` a re-timed reference (callable, table or CSV path)."""
    from hil.runner.runscan import figure_track, scan_run

    if label is None:
        try:
            label = json.loads((run_dir / RUN_INFO).read_text()).get("controller", run_dir.name)
        except (OSError, ValueError):
            label = run_dir.name
    return figure_track(scan_run(run_dir, retimed, indices=False), label)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, path: Path) -> Path:
    save_figure(fig, path, dpi=DPI)
    plt.close(fig)
    return path


def plot_car_path(track: RunTrack, path: Path, title: str = "") -> Path:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.0, 6.0), constrained_layout=True)
    ax.plot(*track.paths["reference"], "k--", lw=1.4, label="reference (scenario)")
    if "retimed" in track.paths:
        ax.plot(*track.paths["retimed"], color="tab:orange", ls=":", lw=1.6,
                label="reference (re-timed)")
    ax.plot(*track.paths["state"], color="tab:blue", lw=1.3, label="car (ground truth)")
    ax.plot(*track.paths.get("estimate", track.paths["state"]), color="tab:green", lw=0.9,
            alpha=0.8, label="estimate (what the controller saw)")
    if track.start is not None:
        ax.plot(*track.start, "o", color="tab:blue", ms=4)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"Car path{title}")
    ax.axis("equal")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return _save(plt, fig, path)


def plot_car_commands(track: RunTrack, commands: dict[str, Any] | None, mass_kg: float,
                      path: Path, title: str = "") -> Path:
    """T/m and δ: law, link (held), port (sent), car (applied); left over the
    whole range, right in the range the car got (the port's and the car's
    values), where the law's and the link's excursions leave the axis. The
    frames the port changed (its clamps) are the ticks along the bottom.
    ``commands``: :func:`hil.runner.runscan.scan_car_commands` (its curves,
    tick instants and exact counts)."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(13.0, 7.5), sharex=True, constrained_layout=True)
    lines = track.lines
    for row, (law, held, sent_key, applied_key, clamp_key, frame_key, scale) in enumerate((
            ("traction_law_n", "traction_n", "accel_sent_mps2", "truth.traction_applied_n",
             "accel_clamped", "accel_frame", 1.0 / mass_kg),
            ("steering_law_rad", "steering_rad", "steering_sent_rad",
             "truth.steering_applied_rad", "steering_clamped", "steering_frame", 1.0))):
        car_values = []
        for col in (0, 1):
            ax = axes[row, col]
            if law in lines:
                t, values = lines[law]
                ax.step(t, values * scale, where="post", color="0.55", lw=0.8,
                        label="law asked")
            t, values = lines[held]
            ax.step(t, values * scale, where="post", color="tab:red", lw=1.0,
                    label="link (held by the gateway)")
            if commands is not None and sent_key in commands["lines"]:
                ct, values = commands["lines"][sent_key]
                ax.step(ct, values, where="post", color="tab:purple", lw=1.0,
                        label="car port sent")
                car_values.append(values)
                ticks = commands["ticks"][clamp_key]
                counts = commands["counts"]
                if ticks.size:
                    ax.plot(ticks, np.full(ticks.size, 0.02), "|", color="k", ms=6, mew=0.6,
                            transform=ax.get_xaxis_transform(),
                            label=f"port clamped: {counts[clamp_key]} of "
                                  f"{counts[frame_key]} frames")
            if applied_key in lines:
                t, applied = lines[applied_key]
                ax.plot(t, applied * scale, color="tab:blue", lw=1.0, alpha=0.85,
                        label="car applied")
                car_values.append(applied * scale)
            ax.grid(alpha=0.3)
        axes[row, 0].legend(loc="upper right", fontsize=7, ncol=2)
        if car_values:
            # the extremes are among each curve's points: the range of every sample
            values = np.concatenate(car_values)
            values = values[np.isfinite(values)]
            if values.size:
                lo, hi = float(values.min()), float(values.max())
                pad = 0.1 * (hi - lo) if hi > lo else 0.1 * max(abs(hi), 1e-3)
                axes[row, 1].set_ylim(lo - pad, hi + pad)
    axes[0, 0].set_ylabel("T / m [m/s²]")
    axes[1, 0].set_ylabel(r"road-wheel $\delta$ [rad]")
    axes[0, 0].set_title(f"Commands: law, link, car port, car{title}")
    axes[0, 1].set_title(f"in the car's range (T as the acceleration of {mass_kg:.0f} kg)")
    for ax in axes[1]:
        ax.set_xlabel("t [s] (scenario time)")
    return _save(plt, fig, path)


def _robust_ylim(ax, data: list[np.ndarray] | None = None) -> None:
    """y range from the 0.5-99.5 % quantiles of the plotted lines (or of
    ``data``: their evenly spaced samples, for tracks of kept samples), so a
    start-up spike of the law does not flatten what the car did."""
    if data is None:
        data = [np.asarray(line.get_ydata(), dtype=float) for line in ax.get_lines()]
    values = np.concatenate(data) if data else np.array([])
    values = values[np.isfinite(values)]
    if values.size:
        lo, hi = np.quantile(values, [0.005, 0.995])
        pad = 0.1 * (hi - lo) if hi > lo else 0.1 * max(abs(hi), 1e-3)
        ax.set_ylim(lo - pad, hi + pad)


def plot_car_errors(track: RunTrack, path: Path, title: str = "",
                    verdict: dict[str, Any] | None = None) -> Path:
    """The path-frame errors and L_e; ``verdict``: the run's divergence verdict
    (metrics.json's, taken on every sample)."""
    plt = _pyplot()
    fig, axes = plt.subplots(4, 1, figsize=(10.0, 9.0), sharex=True, constrained_layout=True)
    cases = [("scenario", False, "tab:blue")]
    if track.retimed:
        cases.append(("re-timed", True, "tab:orange"))
    for name, retimed, colour in cases:
        along, cross, heading, le = track.errors(retimed)
        axes[0].plot(*cross, color=colour, lw=1.0, label=f"against the {name} reference")
        axes[1].plot(*along, color=colour, lw=1.0, label=name)
        axes[2].plot(*heading, color=colour, lw=1.0, label=name)
        axes[3].plot(*le, color=colour, lw=1.0, label=name)
    axes[3].axhline(DIVERGENCE_BOUND_M, color="k", ls=":", lw=1.0,
                    label=f"divergence bound {DIVERGENCE_BOUND_M:g} m")
    if verdict is not None and verdict.get("diverged_at_s") is not None:
        for ax in axes:
            ax.axvline(verdict["diverged_at_s"], color="tab:red", lw=1.2)
        axes[3].text(verdict["diverged_at_s"], DIVERGENCE_BOUND_M,
                     f" diverged at {verdict['diverged_at_s']:.2f} s", color="tab:red",
                     fontsize=8, va="bottom")
    axes[3].set_yscale("symlog", linthresh=0.1)
    axes[3].set_ylim(bottom=0.0)
    for ax, label in zip(axes, ("cross-track $e_n$ [m]\n(+ left)",
                                "along-track $e_s$ [m]\n(+ ahead)",
                                r"heading $e_\psi$ [rad]" "\n(path tangent)",
                                "$L_e$ [m] (symlog)")):
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.axvline(5.0, color="0.6", lw=0.8, ls="--")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[3].legend(loc="upper right", fontsize=8)
    axes[0].set_title(f"Path-frame errors of the ground truth{title}; indices from 5 s")
    axes[3].set_xlabel("t [s]")
    return _save(plt, fig, path)


def plot_car_segment(run_dir: Path, retimed: Any = None, time_scale: float = 1.0,
                     label: str | None = None, track: RunTrack | None = None,
                     verdict: dict[str, Any] | None = None) -> list[Path]:
    """The three figures of :data:`CAR_FIGURES` into ``run_dir``; ``label``: the
    law's name (by default run.json's); ``track``: the run's curves if already
    scanned (finalize: :func:`hil.runner.runscan.figure_track`), ``verdict``
    its divergence verdict (by default metrics.json's). The car's commands are
    read in one streamed pass too (:func:`hil.runner.runscan.scan_car_commands`)."""
    from hil.runner.runscan import scan_car_commands

    if track is None:
        track = load_track(run_dir, retimed, label)
    if track.count < 2:
        return []
    if verdict is None:
        try:
            verdict = json.loads((run_dir / "metrics.json").read_text()).get("divergence")
        except (OSError, ValueError, AttributeError):
            verdict = None
    commands = None
    if (run_dir / CAR_COMMANDS).is_file():
        try:
            commands = scan_car_commands(run_dir, time_scale)
        except (OSError, ValueError) as exc:
            logger.warning("car commands not plotted: %s", exc)
    car = ""
    mass_kg = float("nan")
    try:
        summary = json.loads((run_dir / CAR_SUMMARY).read_text())
        car = f" ({summary.get('car', '')}, {track.label})"
        mass_kg = float(summary["car_side"]["port_params"]["mass_kg"])
    except (OSError, ValueError, KeyError, TypeError):
        pass
    if not np.isfinite(mass_kg):  # an older folder: the ratio the port's conversion used
        mass_kg = _mass_from_commands(commands)
    return [plot_car_path(track, run_dir / CAR_FIGURES[0], car),
            plot_car_commands(track, commands, mass_kg, run_dir / CAR_FIGURES[1], car),
            plot_car_errors(track, run_dir / CAR_FIGURES[2], car, verdict)]


def _mass_from_commands(commands: dict[str, Any] | None) -> float:
    """T/a of the port's frames (the median over the evenly spaced cycles)."""
    if commands is not None:
        a = commands["samples"]["accel_sent_mps2"]
        ok = np.abs(a) > 1e-6
        if np.any(ok):
            return float(np.median(commands["samples"]["traction_sent_n"][ok] / a[ok]))
    return 1.0


def plot_compare_tracking(run_dirs: Sequence[Path], labels: Sequence[str], path: Path,
                          retimed: Sequence[Any] | None = None) -> Path:
    """The runs of one command side by side: paths (truth where a run has it),
    cross-track and along-track errors, and the δ each vehicle got (applied by
    the car, else held by the link)."""
    plt = _pyplot()
    tracks = [load_track(Path(d), None if retimed is None else retimed[k], label)
              for k, (d, label) in enumerate(zip(run_dirs, labels))]
    fig = plt.figure(figsize=(13.0, 8.0), constrained_layout=True)
    grid = fig.add_gridspec(3, 2, width_ratios=[1.0, 1.4])
    ax_path = fig.add_subplot(grid[:, 0])
    ax_cross = fig.add_subplot(grid[0, 1])
    ax_along = fig.add_subplot(grid[1, 1], sharex=ax_cross)
    ax_delta = fig.add_subplot(grid[2, 1], sharex=ax_cross)
    ax_path.plot(*tracks[0].paths["reference"], "k--", lw=1.2, label="reference (scenario)")
    quantile_data: dict[Any, list[np.ndarray]] = {ax_cross: [], ax_along: [], ax_delta: []}
    for k, track in enumerate(tracks):
        colour = f"C{k}"
        ax_path.plot(*track.paths["state"], color=colour, lw=1.1, label=track.label)
        use_retimed = track.retimed
        along, cross, _, _ = track.errors(use_retimed)
        prefix = "r_" if use_retimed else ""
        note = " (re-timed)" if use_retimed else ""
        ax_cross.plot(*cross, color=colour, lw=0.9, label=track.label + note)
        ax_along.plot(*along, color=colour, lw=0.9, label=track.label + note)
        delta_name = "truth.steering_applied_rad" if track.chain else "steering_rad"
        ax_delta.step(*track.lines[delta_name], where="post", color=colour, lw=0.9,
                      label=track.label)
        for ax, name in ((ax_cross, prefix + "cross"), (ax_along, prefix + "along"),
                         (ax_delta, delta_name)):
            quantile_data[ax].append(track.samples[name])
    ax_path.set_xlabel("x [m]")
    ax_path.set_ylabel("y [m]")
    ax_path.axis("equal")
    ax_path.set_title(f"Paths ({len(tracks)} runs; the truth of a car run)")
    ax_cross.set_ylabel("cross-track $e_n$ [m]")
    ax_along.set_ylabel("along-track $e_s$ [m]")
    ax_delta.set_ylabel(r"$\delta$ applied [rad]")
    ax_delta.set_xlabel("t [s]")
    for ax in (ax_path, ax_cross, ax_along, ax_delta):
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=7)
    for ax in (ax_cross, ax_along, ax_delta):
        _robust_ylim(ax, quantile_data[ax])
    return _save(plt, fig, path)
