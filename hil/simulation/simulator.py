"""Offline closed loop: controller every 0.01 s, model (5) integrated by RK4
at a finer step with the commands zero-order held.

One sample k (t_k = k·dt_control):
  1. reference r_k = scenario.reference(t_k); measurement y_k = state (optionally
     quantised to the DBC's scaling, as the plant's state frames would carry it);
  2. out = controller.step(t_k, y_k, r_k): the held T and δ (each channel's last
     transmitted value, (15) and (47)) and the per-channel sent flags;
  3. the actuator applies the held commands (optionally quantised: what the
     command frames can carry) for dt_control, integrated in
     dt_control/dt_plant RK4 steps (:func:`plant_emulator.model.rk4_advance`).

With a steering actuator (``actuator``, :mod:`plant_emulator.actuator`: a
rate limit), step 3 moves the applied δ towards the held command at every
RK4 step; the recorded δ of the sample is then the mean of the applied δ
over [t_k, t_(k+1)) (what (72)'s left rectangles integrate exactly) and the
command is recorded as ``steering_command_rad``.
With ``link`` (:mod:`hil.simulation.link`) the command frames reach the actuator
after a delay, in plant sub-steps, or are lost; the applied T and δ then
change within a sample and the recorded ones are those held at t_k.

Recorded per sample: t_k, the state at t_k, r_k, the applied T and δ, the sent
flags and the controller's internals. Non-finite states or commands stop the
run with :class:`SimulationDiverged` (which carries the partial result).
"""
from __future__ import annotations

import gc
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol, cast

import numpy as np

from controller_app.law.et_acc import SAMPLE_S
from controller_app.law.types import ControlOutput, Measurement, Reference
from hil.common.errors import RunFailedError
from hil.simulation.link import CommandLink, LinkFrame, LinkParams
from hil.simulation.metrics import (
    compute_metrics,
    divergence_verdict,
    path_frame_errors,
    path_metrics,
    reference_samples,
    retimed_indices,
    tracking_errors,
)
from plant_emulator.actuator import ActuatorParams, steering_actuator_step
from plant_emulator.model import VehicleParams, model_coefficients, rk4_advance
from plant_emulator.safety import standstill

if TYPE_CHECKING:
    from controller_app.law.reference import Scenario

log = logging.getLogger(__name__)

CONTROL_PERIOD_S = SAMPLE_S  # the law's sample period: the paper's "minimum running period" [s]
# RK4 step of the plant [s]: the closed-loop indices are converged to ~1e-3
# relative at this step (vs 0.0005 s); docs/model.md. Fast with numba.
DEFAULT_PLANT_DT_S = 0.001


class StepController(Protocol):
    def step(self, t_s: float, measurement: Measurement, reference: Reference) -> ControlOutput:
        ...


class Quantiser(NamedTuple):
    """What the bus does to the numbers: the state the controller sees and the
    commands the actuator gets, each rounded to its frame's scaling."""

    measurement: Callable[[Measurement], Measurement]
    commands: Callable[[float, float], tuple[float, float]]  # (T, δ) -> (T, δ)


@dataclass
class SimulationResult:
    scenario: str
    controller: str
    t_s: np.ndarray  # (n,) sample instants [s]
    state: np.ndarray  # (n, 6) x, y, ψ, u, v, r at t_s
    reference: np.ndarray  # (n, 6) x_d, y_d, ẋ_d, ẏ_d, ẍ_d, ÿ_d
    traction_n: np.ndarray  # (n,) applied (held) T [N]
    steering_rad: np.ndarray  # (n,) applied (held) δ [rad]
    traction_sent: np.ndarray  # (n,) bool
    steering_sent: np.ndarray  # (n,) bool
    internals: dict[str, np.ndarray]  # name -> (n,) (NaN where a sample lacks it)
    ct_s: float  # wall-clock of the closed loop [s]
    control_period_s: float
    plant_dt_s: float
    final_state: np.ndarray = field(default_factory=lambda: np.zeros(6))
    diverged_at_s: float | None = None
    # (n,) held δ command [rad] when a steering actuator sat between it and the plant
    steering_command_rad: np.ndarray | None = None
    # every command frame through the link, in send order (None: no link model)
    link_frames: list[LinkFrame] | None = None

    @property
    def distance_error_m(self) -> np.ndarray:
        return tracking_errors(self.state[:, 0], self.state[:, 1], self.state[:, 2],
                               self.reference[:, 0], self.reference[:, 1])[0]

    @property
    def heading_error_rad(self) -> np.ndarray:
        return tracking_errors(self.state[:, 0], self.state[:, 1], self.state[:, 2],
                               self.reference[:, 0], self.reference[:, 1])[1]

    @property
    def traction_trigger_s(self) -> np.ndarray:
        return self.t_s[self.traction_sent]

    @property
    def steering_trigger_s(self) -> np.ndarray:
        return self.t_s[self.steering_sent]

    def path_frame_errors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(e_s, e_n, e_ψ) against the scenario's reference
        (:func:`hil.simulation.metrics.path_frame_errors`)."""
        return path_frame_errors(self.state[:, 0], self.state[:, 1], self.state[:, 2],
                                 *self.reference.T)

    def metrics(self, start_s: float = 5.0, retimed: Any = None) -> dict[str, Any]:
        """The indices of (72), the smoothness indices and the path-frame
        indices, on the scenario's reference; with ``retimed`` (a callable
        t -> Reference or a table, :func:`hil.simulation.metrics.reference_samples`)
        the tracking indices against it too (``*_retimed_*``)."""
        out = compute_metrics(self.t_s, self.distance_error_m, self.heading_error_rad,
                              self.traction_n, self.steering_rad, self.traction_sent,
                              self.steering_sent, start_s=start_s, ct_s=self.ct_s)
        out.update(path_metrics(self.t_s, *self.path_frame_errors(), start_s=start_s))
        if retimed is not None:
            out.update(retimed_indices(self.t_s, self.state[:, 0], self.state[:, 1],
                                       self.state[:, 2], retimed, start_s))
        return out

    def divergence(self, retimed: Any = None) -> dict[str, Any]:
        """The divergence verdict (:func:`hil.simulation.metrics.divergence_verdict`)
        on L_e against the re-timed reference if given, else the scenario's;
        ``reference`` says which."""
        le = self.distance_error_m
        if retimed is not None:
            ref = reference_samples(self.t_s, retimed)
            le = tracking_errors(self.state[:, 0], self.state[:, 1], self.state[:, 2],
                                 ref[:, 0], ref[:, 1])[0]
        verdict: dict[str, Any] = divergence_verdict(self.t_s, le)
        verdict["reference"] = "scenario" if retimed is None else "retimed"
        return verdict

    def timeseries(self) -> dict[str, np.ndarray]:
        """Flat name -> array mapping (for npz / CSV)."""
        columns: dict[str, np.ndarray] = {"t_s": self.t_s}
        for i, name in enumerate(("x_m", "y_m", "psi_rad", "u_mps", "v_mps", "r_radps")):
            columns[name] = self.state[:, i]
        for i, name in enumerate(("x_d_m", "y_d_m", "vx_d_mps", "vy_d_mps", "ax_d_mps2",
                                  "ay_d_mps2")):
            columns[name] = self.reference[:, i]
        columns.update(distance_error_m=self.distance_error_m,
                       heading_error_rad=self.heading_error_rad,
                       traction_n=self.traction_n, steering_rad=self.steering_rad,
                       traction_sent=self.traction_sent, steering_sent=self.steering_sent)
        if self.steering_command_rad is not None:
            columns["steering_command_rad"] = self.steering_command_rad
        for name, values in self.internals.items():
            columns[f"internal.{name}"] = values
        return columns


class SimulationDiverged(RunFailedError):
    def __init__(self, message: str, result: SimulationResult) -> None:
        super().__init__(message)
        self.result = result


def simulate(controller: StepController, scenario: Scenario, *,
             duration_s: float | None = None,
             control_period_s: float = CONTROL_PERIOD_S,
             plant_dt_s: float = DEFAULT_PLANT_DT_S,
             params: VehicleParams | None = None,
             quantise: Quantiser | None = None,
             controller_name: str = "",
             progress: Callable[[float, float], None] | None = None,
             actuator: ActuatorParams | None = None,
             link: LinkParams | None = None,
             record_internals: bool = True) -> SimulationResult:
    """Run the closed loop of ``scenario`` for ``duration_s`` (default: the
    scenario's). ``progress(t_s, duration_s)`` is called about every 5 % of
    the run. ``actuator``: a steering actuator between the held command and
    the plant (None: the command is applied as it is). ``link``: delay, jitter
    and loss of the command frames (:mod:`hil.simulation.link`; None: every command
    applied at once, as sent). ``record_internals=False``: the result's
    ``internals`` stay empty, and a law with a ``record_internals`` switch
    builds none during the run (sweeps read only the indices; the run itself
    is the same). Raises ValueError on bad timing arguments."""
    params = params or VehicleParams()
    duration = scenario.duration_s if duration_s is None else float(duration_s)
    if not (math.isfinite(duration) and duration > 0.0):
        raise ValueError(f"duration must be > 0 s, got {duration_s!r}")
    if not (control_period_s > 0.0 and plant_dt_s > 0.0):
        raise ValueError("control_period_s and plant_dt_s must be > 0")
    substeps = round(control_period_s / plant_dt_s)
    if substeps < 1 or abs(substeps * plant_dt_s - control_period_s) > 1e-9 * control_period_s:
        raise ValueError(f"plant_dt_s={plant_dt_s} must divide control_period_s="
                         f"{control_period_s} into a whole number of steps")
    n = int(round(duration / control_period_s))
    # a law that re-times its reference (the car-grade laws) is told the scenario
    prepare = getattr(controller, "prepare_reference", None)
    if prepare is not None:
        prepare(scenario.reference, duration, tuple(scenario.initial_state))
    command_link = CommandLink(link, plant_dt_s, substeps) if link is not None else None
    reference_fn = scenario.reference
    q_meas = quantise.measurement if quantise else None
    q_cmd = quantise.commands if quantise else None
    isfinite = math.isfinite

    coefficients = model_coefficients(params)
    t_log: list[float] = []
    state_log: list[tuple[float, ...]] = []
    ref_log: list[Reference] = []
    traction_log: list[float] = []
    steering_log: list[float] = []
    tsent_log: list[bool] = []
    ssent_log: list[bool] = []
    internals_log: list[dict[str, float]] = []
    command_log: list[float] = []
    applied_steering = 0.0  # the actuator's road-wheel angle, straight at the start [rad]
    state = tuple(float(s) for s in scenario.initial_state)
    if len(state) != 6:
        raise ValueError("scenario.initial_state must have 6 entries (x, y, ψ, u, v, r)")
    report_every = max(1, n // 20)
    diverged_at: float | None = None
    message = ""

    rk4_advance(state, 0.0, 0.0, plant_dt_s, 0, coefficients)  # JIT compile/load before timing
    if quantise is not None:  # load the quantiser's tables (the DBC) before timing
        quantise.measurement(Measurement(*state))
        quantise.commands(0.0, 0.0)
    law_records = getattr(controller, "record_internals", None)
    if law_records is not None:  # the law's own switch, for this run
        cast("Any", controller).record_internals = record_internals
    # No cyclic garbage collection during the samples: they make no reference
    # cycles (floats, tuples, the law's outputs; reference counting frees them),
    # and a collection would only scan the whole heap again: up to 70 ms at a
    # time in hil sweep's process (185,000 objects), three whole runs.
    collecting = gc.isenabled()
    gc.disable()
    wall_start = time.perf_counter()
    try:
        for k in range(n):
            t = k * control_period_s
            ref = reference_fn(t)
            meas = Measurement(*state)
            if q_meas is not None:
                meas = q_meas(meas)
            try:
                out = controller.step(t, meas, ref)
            except ArithmeticError as exc:  # overflow / division by zero inside the law
                diverged_at, message = t, f"controller step failed at t={t:.2f} s: {exc!r}"
                break
            traction, steering = out.traction_n, out.steering_rad
            if q_cmd is not None:
                traction, steering = q_cmd(traction, steering)
            segments: Sequence[tuple[int, float, float]] | None = None
            if command_link is not None and isfinite(traction + steering):
                segments = command_link.sample(k, traction, steering, out.traction_sent,
                                               out.steering_sent)
                traction, steering = segments[0][1], segments[0][2]  # held by the actuator at t_k
            t_log.append(t)
            state_log.append(state)
            ref_log.append(ref)
            traction_log.append(traction)
            steering_log.append(steering)
            tsent_log.append(out.traction_sent)
            ssent_log.append(out.steering_sent)
            if record_internals:
                internals_log.append(out.internals)
            if not isfinite(traction + steering):
                diverged_at = t
                message = f"non-finite command T={traction} δ={steering} at t={t:.2f} s"
                break
            try:
                if segments is None:
                    segments = ((substeps, traction, steering),)
                armed_at = command_link.armed_substep if command_link is not None else 0
                if armed_at is None or armed_at > k * substeps:  # before the plant's arming
                    state, segments = _hold_until_armed(state, segments, k * substeps,
                                                        armed_at, plant_dt_s,
                                                        coefficients)
                if actuator is None:
                    for n_steps, held_t, held_d in segments:
                        state = rk4_advance(state, held_t, held_d, plant_dt_s, n_steps,
                                            coefficients)
                else:  # the actuator follows each segment's held δ, step by step
                    means = []
                    for n_steps, held_t, held_d in segments:
                        state, applied_steering, mean_applied = _advance_through_actuator(
                            state, held_t, held_d, applied_steering, plant_dt_s, n_steps,
                            coefficients, actuator)
                        means.append((mean_applied, n_steps))
                    command_log.append(steering)
                    # one segment (no link, or no frame within the period): its mean as
                    # it is, so an ideal actuator records the held δ bit for bit
                    if len(means) == 1:
                        steering_log[-1] = means[0][0]
                    elif means:
                        steering_log[-1] = math.fsum(m * n for m, n in means) / sum(
                            n for _, n in means)
                    else:  # the whole sample before the plant's arming: the wheels stay
                        steering_log[-1] = applied_steering
            except (OverflowError, ValueError):  # overflow, or cos/sin of an infinite ψ
                diverged_at, message = t, f"plant state overflowed after t={t:.2f} s"
                break
            if not isfinite(state[0] + state[1] + state[2] + state[3] + state[4] + state[5]):
                diverged_at, message = t, f"non-finite plant state after t={t:.2f} s"
                break
            if progress is not None and k % report_every == 0:
                progress(t, duration)
        wall = time.perf_counter() - wall_start
    finally:
        if collecting:
            gc.enable()
        if law_records is not None:
            cast("Any", controller).record_internals = law_records

    keys: dict[str, None] = {}
    for sample in internals_log:
        for key in sample:
            keys.setdefault(key)
    internals = {key: np.array([s.get(key, math.nan) for s in internals_log], dtype=float)
                 for key in keys}
    result = SimulationResult(
        scenario=scenario.name, controller=controller_name, t_s=np.array(t_log),
        state=np.array(state_log, dtype=float).reshape(-1, 6),
        reference=np.array(ref_log, dtype=float).reshape(-1, 6),
        traction_n=np.array(traction_log, dtype=float),
        steering_rad=np.array(steering_log, dtype=float),
        traction_sent=np.array(tsent_log, dtype=bool),
        steering_sent=np.array(ssent_log, dtype=bool),
        internals=internals, ct_s=wall, control_period_s=control_period_s,
        plant_dt_s=plant_dt_s, final_state=np.array(state), diverged_at_s=diverged_at,
        steering_command_rad=(None if actuator is None else
                              np.array(command_log + steering_log[len(command_log):], dtype=float)),
        link_frames=command_link.frames if command_link is not None else None)
    if diverged_at is not None:
        log.error("simulation of %s/%s diverged: %s", scenario.name, controller_name, message)
        raise SimulationDiverged(message, result)
    if progress is not None:
        progress(duration, duration)
    return result


def _hold_until_armed(state: tuple[float, ...], segments, first_substep: int,
                      armed_substep: int | None, plant_dt_s: float, coefficients):
    """The segments of a sample before the plant's arming (``plant_arming`` of
    the link): nothing applied, model (5) stepped with the vehicle held at rest
    where it would roll back (the plant emulator's standstill); returns the
    state and the segments still to integrate (an arming is a segment boundary)."""
    rest = []
    cursor = first_substep
    for n_steps, held_t, held_d in segments:
        if armed_substep is None or cursor < armed_substep:
            for _ in range(n_steps):
                stepped = rk4_advance(state, 0.0, 0.0, plant_dt_s, 1, coefficients)
                state = standstill(state) if stepped[3] < 0.0 else stepped
        else:
            rest.append((n_steps, held_t, held_d))
        cursor += n_steps
    return state, rest


def _advance_through_actuator(state: tuple[float, ...], traction: float, command: float,
                              applied: float, plant_dt_s: float, substeps: int,
                              coefficients, actuator: ActuatorParams
                              ) -> tuple[tuple[float, ...], float, float]:
    """One control period with the steering actuator stepped at every RK4
    step (δ held within each step): (new state, applied δ at the end, mean
    applied δ over the period)."""
    if applied == command:  # nothing to ramp: the plain held-input path
        return rk4_advance(state, traction, command, plant_dt_s, substeps, coefficients), \
            applied, applied
    values = []
    for _ in range(substeps):
        applied = steering_actuator_step(applied, command, plant_dt_s, actuator)
        values.append(applied)
        state = rk4_advance(state, traction, applied, plant_dt_s, 1, coefficients)
    mean = values[0] if values.count(values[0]) == substeps else math.fsum(values) / substeps
    return state, applied, mean
