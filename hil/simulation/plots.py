"""PNG figures like the paper's Figures 2-8 (matplotlib, headless Agg).

Every function takes one or more :class:`SimulationResult` (overlaid, one
colour per controller) and writes one PNG; :func:`plot_all` writes the set
and returns the paths. Panels whose data the controller does not expose
(NN approximation, weight norms) are skipped.

The "true" f_u and f_r of Figures 6-7 are the paper's definitions after
Table 3: f_u = μ_u − α̇_u − L_e cos ψ_e (13) and f_r = μ_r − α̇_r + ψ_e (45),
with μ_u, μ_r from the plant model (:func:`plant_emulator.model.lumped_dynamics`)
and α̇_u, α̇_r by central differences of the controller's α_u, α_r internals.
"""
from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
from typing import TYPE_CHECKING, Any

import matplotlib.pyplot as plt
import numpy as np

from hil.common.decimate import save_figure
from hil.common.transmissions import plot_inter_event as plot_transmissions
from plant_emulator.model import VehicleParams, lumped_dynamics

if TYPE_CHECKING:
    from hil.simulation.simulator import SimulationResult

log = logging.getLogger(__name__)

COLOURS = {"et-acc": "tab:red", "et-dac": "tab:blue", "rdc": "tab:green",
           "et-acc-smooth": "tab:purple"}
DPI = 110


def _colour(result: SimulationResult, i: int) -> str:
    return COLOURS.get(result.controller, f"C{i}")


def _label(result: SimulationResult) -> str:
    return result.controller.upper() or "controller"


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    save_figure(fig, path, dpi=DPI)
    plt.close(fig)
    return path


# A figure takes its data through these: the whole arrays of a SimulationResult,
# or, for a HIL run's folder, the curves of its kept samples
# (hil.runner.runscan.FigureData: each curve through every extreme of every
# pixel column, the trigger instants all of them), so that a run of any length
# is drawn from bounded data.

def _curve(res, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(t, values) of one curve: "le", "pe", "traction_n", "steering_rad",
    "true_fu", "true_fr" or "internal.NAME"."""
    lines = getattr(res, "lines", None)
    if lines is not None:
        return lines[name]
    if name == "le":
        return res.t_s, res.distance_error_m
    if name == "pe":
        return res.t_s, res.heading_error_rad
    if name in ("traction_n", "steering_rad"):
        return res.t_s, getattr(res, name)
    if name.startswith("internal."):
        return res.t_s, res.internals[name[len("internal."):]]
    raise KeyError(name)


def _quantile_sample(res, name: str) -> np.ndarray:
    """The values of a curve its axis limits' quantiles are taken on: all of a
    SimulationResult's; the evenly spaced samples of a run's kept ones (the
    extremes, kept besides, would bias them)."""
    representative = getattr(res, "representative", None)
    if representative is not None:
        return representative[name]
    return np.asarray(_curve(res, name)[1], dtype=float)


def _path(res, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) of "state" (the vehicle) or "reference"."""
    paths = getattr(res, "paths", None)
    if paths is not None:
        return paths[name]
    table = res.state if name == "state" else res.reference
    return table[:, 0], table[:, 1]


def _has_curve(res, name: str) -> bool:
    try:
        _curve(res, name)
    except KeyError:
        return False
    return True


def _start(res) -> tuple[float, float]:
    start = getattr(res, "start", None)
    return start if start is not None else (res.state[0, 0], res.state[0, 1])


def _end_s(res) -> float:
    end = getattr(res, "end_s", None)
    return float(res.t_s[-1]) if end is None else float(end)


def plot_trajectory(results: Sequence[SimulationResult], path: Path) -> Path:
    """Figure 2 / 9: (x, y) of the vehicle against the reference path."""
    fig, ax = plt.subplots(figsize=(6.4, 5.6))
    ax.plot(*_path(results[0], "reference"), "k--", lw=1.5, label="reference path")
    for i, res in enumerate(results):
        ax.plot(*_path(res, "state"), color=_colour(res, i), lw=1.2, label=_label(res))
        ax.plot(*_start(res), "o", color=_colour(res, i), ms=4)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"Trajectories ({results[0].scenario})")
    ax.axis("equal")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return _save(fig, path)


def plot_errors(results: Sequence[SimulationResult], path: Path) -> Path:
    """Figure 3 / 10: distance error L_e and heading error ψ_e."""
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7.5, 5.6), sharex=True)
    for i, res in enumerate(results):
        ax1.plot(*_curve(res, "le"), color=_colour(res, i), lw=1.0, label=_label(res))
        ax2.plot(*_curve(res, "pe"), color=_colour(res, i), lw=1.0, label=_label(res))
    ax1.set_ylabel("$L_e$ [m]")
    ax2.set_ylabel(r"$\psi_e$ [rad]")
    ax2.set_xlabel("t [s]")
    ax1.set_yscale("symlog", linthresh=0.1)
    ax1.set_title("Tracking errors (L_e on a symlog axis)")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    return _save(fig, path)


def _zoom_window(res: SimulationResult) -> tuple[float, float]:
    """5 s where the hold is visible: 10-15 s, or just after the jump of (73)."""
    end = _end_s(res)
    start = 55.0 if res.scenario.startswith("sudden") and end > 60.0 else min(10.0, 0.4 * end)
    return start, min(start + 5.0, end)


def _zoom_samples(res, lo: float, hi: float) -> dict[str, np.ndarray]:
    """Every sample in [lo, hi]: t_s, the held T and δ, the sent flags (a run's
    kept samples hold all of its zoom windows' samples)."""
    zoom = getattr(res, "zoom", None)
    if zoom is not None:
        t = zoom["t_s"]
        inside = (t >= lo) & (t <= hi)
        return {name: values[inside] for name, values in zoom.items()}
    inside = (res.t_s >= lo) & (res.t_s <= hi)
    return {"t_s": res.t_s[inside], "traction_n": res.traction_n[inside],
            "steering_rad": res.steering_rad[inside],
            "traction_sent": res.traction_sent[inside], "steering_sent": res.steering_sent[inside]}


def plot_inputs(results: Sequence[SimulationResult], path: Path) -> Path:
    """Figure 4 / 11: T and δ as held (step plots) over the whole run, and a
    5 s zoom with the trigger instants marked, where the hold is visible."""
    fig, axes = plt.subplots(2, 2, figsize=(11.0, 6.0), gridspec_kw={"width_ratios": [2, 1]})
    for i, res in enumerate(results):
        c = _colour(res, i)
        zoom = _zoom_samples(res, *_zoom_window(res))
        for row, (name, sent) in enumerate((("traction_n", "traction_sent"),
                                            ("steering_rad", "steering_sent"))):
            axes[row, 0].step(*_curve(res, name), where="post", color=c, lw=0.8,
                              label=_label(res))
            axes[row, 1].step(zoom["t_s"], zoom[name], where="post", color=c, lw=1.0)
            marks = zoom[sent].astype(bool)
            if np.count_nonzero(marks) < 400:  # time-triggered RDC would be a solid bar
                axes[row, 1].plot(zoom["t_s"][marks], zoom[name][marks], "o", color=c, ms=2.5)
    axes[0, 0].set_yscale("symlog", linthresh=2000.0)  # start-up / jump spikes and the cruise
    axes[0, 0].set_ylabel("T [N] (symlog)")
    axes[1, 0].set_ylabel(r"$\delta$ [rad]")
    axes[1, 0].set_xlabel("t [s]")
    axes[1, 1].set_xlabel("t [s] (zoom; dots: transmissions)")
    axes[0, 0].set_title("Control inputs as held by the actuator")
    axes[0, 1].set_title("Zoom")
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    return _save(fig, path)


def plot_inter_event(results: Sequence[SimulationResult], path: Path) -> Path:
    """Figure 5 / 12: inter-event times of T and δ at each trigger instant (TST:
    the one figure, :func:`hil.common.transmissions.plot_inter_event`)."""
    return plot_transmissions([(_label(res), {"traction": res.traction_trigger_s,
                                              "steering": res.steering_trigger_s})
                               for res in results], path)


def _has_signal(res: SimulationResult, key: str) -> bool:
    """The controller exposes ``key`` and it is not identically zero (RDC
    reports its absent networks as 0; a run's kept samples hold each curve's
    extremes, so a value that is not zero is among them)."""
    try:
        values = _curve(res, f"internal.{key}")[1]
    except KeyError:
        return False
    return bool(np.any(np.nan_to_num(values) != 0.0))


def true_lumped_functions(res: SimulationResult, params: VehicleParams
                          ) -> tuple[np.ndarray, np.ndarray] | None:
    """f_u (13) and f_r (45) along the run, or None without α internals."""
    alpha_u = res.internals.get("alpha_u_mps")
    alpha_r = res.internals.get("alpha_r_radps")
    if alpha_u is None or alpha_r is None or res.t_s.size < 3:
        return None
    mu = np.array([lumped_dynamics(s, T, d, params)
                   for s, T, d in zip(res.state, res.traction_n, res.steering_rad)])
    alpha_u_dot = np.gradient(alpha_u, res.t_s)
    alpha_r_dot = np.gradient(alpha_r, res.t_s)
    le, psi_e = res.distance_error_m, res.heading_error_rad
    f_u = mu[:, 0] - alpha_u_dot - le * np.cos(psi_e)
    f_r = mu[:, 1] - alpha_r_dot + psi_e
    return f_u, f_r


def plot_nn_approximation(results: Sequence[SimulationResult], path: Path,
                          params: VehicleParams) -> Path | None:
    """Figures 6-7: Ŵᵀφ against the true f_u and f_r (NN controllers only)."""
    nn_results = [r for r in results if _has_signal(r, "nn_approx_fu")]
    if not nn_results:
        return None
    fig, axes = plt.subplots(2, 1, figsize=(7.5, 5.6), sharex=True)
    truth_drawn = False
    quantile_data: list[list[np.ndarray]] = [[], []]
    for _i, res in enumerate(nn_results):
        c = _colour(res, results.index(res))
        lines = getattr(res, "lines", None)
        if lines is not None:  # a run's kept samples: f computed at every sample
            truth = (lines["true_fu"], lines["true_fr"]) if "true_fu" in lines else None
            kept: Any = res  # a run's FigureData: its evenly spaced samples
            truth_sample = ((kept.representative["true_fu"], kept.representative["true_fr"])
                            if truth is not None else None)
        else:
            values = true_lumped_functions(res, params)
            truth = None if values is None else ((res.t_s, values[0]), (res.t_s, values[1]))
            truth_sample = values
        if truth is not None and not truth_drawn:
            axes[0].plot(*truth[0], color="k", lw=1.6, alpha=0.6,
                         label=f"true $f_u$ ({_label(res)} run)")
            axes[1].plot(*truth[1], color="k", lw=1.6, alpha=0.6,
                         label=f"true $f_r$ ({_label(res)} run)")
            assert truth_sample is not None, "with the truth: its samples"
            quantile_data[0].append(np.asarray(truth_sample[0], dtype=float))
            quantile_data[1].append(np.asarray(truth_sample[1], dtype=float))
            truth_drawn = True
        axes[0].plot(*_curve(res, "internal.nn_approx_fu"), color=c, lw=0.9,
                     label=rf"{_label(res)} $\hat W_u^T\varphi_u$")
        quantile_data[0].append(_quantile_sample(res, "internal.nn_approx_fu"))
        try:
            approx_fr = _curve(res, "internal.nn_approx_fr")
        except KeyError:
            approx_fr = None
        if approx_fr is not None:
            axes[1].plot(*approx_fr, color=c, lw=0.9,
                         label=rf"{_label(res)} $\hat W_r^T\varphi_r$")
            quantile_data[1].append(_quantile_sample(res, "internal.nn_approx_fr"))
    axes[0].set_ylabel("$f_u$")
    axes[1].set_ylabel("$f_r$")
    axes[1].set_xlabel("t [s]")
    axes[0].set_title("NN approximation (true f from the model; α̇ by differences)")
    for ax, data in zip(axes, quantile_data):
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
        _robust_ylim(ax, data)
    return _save(fig, path)


def _robust_ylim(ax, data: list[np.ndarray] | None = None) -> None:
    """Clip the y range to the 0.5-99.5 % quantiles of the plotted data (or of
    ``data``: the samples the quantiles are taken on, :func:`_quantile_sample`)
    so one start-up spike does not flatten the rest."""
    if data is None:
        data = [line.get_ydata() for line in ax.get_lines()]
    if not data:
        return
    values = np.concatenate([np.asarray(d, dtype=float) for d in data])
    values = values[np.isfinite(values)]
    if values.size:
        lo, hi = np.quantile(values, [0.005, 0.995])
        pad = 0.1 * (hi - lo) if hi > lo else 1.0
        ax.set_ylim(lo - pad, hi + pad)


def plot_weight_norms(results: Sequence[SimulationResult], path: Path) -> Path | None:
    """Figure 8 / 13: ||Ŵ_u|| and ||Ŵ_r||."""
    nn_results = [r for r in results if _has_signal(r, "nn_weight_norm_u")]
    if not nn_results:
        return None
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7.5, 5.0), sharex=True)
    for res in nn_results:
        c = _colour(res, results.index(res))
        ax1.plot(*_curve(res, "internal.nn_weight_norm_u"), color=c, label=_label(res))
        if _has_curve(res, "internal.nn_weight_norm_r"):
            ax2.plot(*_curve(res, "internal.nn_weight_norm_r"), color=c, label=_label(res))
    ax1.set_ylabel(r"$w_u = \|\hat W_u\|$")
    ax2.set_ylabel(r"$w_r = \|\hat W_r\|$")
    ax2.set_xlabel("t [s]")
    ax1.set_title("NN weight norms")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    return _save(fig, path)


def plot_all(results: Sequence[SimulationResult], out_dir: Path,
             params: VehicleParams | None = None) -> list[Path]:
    """Write every figure that the results support into ``out_dir``."""
    results = list(results)
    if not results:
        raise ValueError("plot_all needs at least one result")
    params = params or VehicleParams()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = [
        plot_trajectory(results, out_dir / "trajectory.png"),
        plot_errors(results, out_dir / "errors.png"),
        plot_inputs(results, out_dir / "inputs.png"),
        plot_inter_event(results, out_dir / "inter_event.png"),
    ]
    for optional in (plot_nn_approximation(results, out_dir / "nn_approximation.png", params),
                     plot_weight_norms(results, out_dir / "weight_norms.png")):
        if optional is not None:
            written.append(optional)
    return written
