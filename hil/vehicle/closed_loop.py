"""Closed loop on the car side only (validation driver, no link segment).

The paper's controller -> :class:`hil.vehicle.carside.CarSide` -> the car's CAN
(python-can ``virtual`` bus, one channel per opendbc bus) ->
:class:`hil.vehicle.car_emulator.CarEmulatorNode`, all stepped on one simulated
clock, 10 ms per tick, in this order::

    emulator.step(t)   # commands received so far, frames of the state at t, model to t + 10 ms
    car_side.step(t, T, δ, engaged=True)   # CarState + estimate at t, the port's frames
    controller.step(τ, estimate(t), reference(τ)) -> T, δ held for the next tick

The scenario clock τ starts when the car side has engaged the car (CarState
valid, cruise on: about 0.5 s for the Tesla, 1 s for the Ford, whose
IPMA_Data comes at 1 Hz); the car stands braked until then. A command thus
reaches model (5) two ticks after it is computed, plus the wait for the
port's next command frame (Tesla steering 20 ms, acceleration 40 ms; Ford
curvature 50 ms, acceleration 20 ms): the offline simulator has none of it.

The indices (72) are computed on the emulator's ground truth; MCI on the
controller's held commands (as ``hil sim`` and ``hil run`` do) and, for
comparison, on what the car applied. Usage::

    hil study car-closed-loop --car TESLA_MODEL_3 --scenario round-smooth
"""
from __future__ import annotations

import itertools
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from controller_app.law import make_controller, prepare_law
from controller_app.law.reference import Scenario, get_scenario
from controller_app.law.types import Measurement
from hil.common.codec import STATE_PERIOD_S
from hil.simulation.metrics import compute_metrics, tracking_errors, wrap_angle
from hil.vehicle.car_emulator import CarEmulator, CarEmulatorNode, DriverInputs, EmulatorConfig
from hil.vehicle.carside import CarSide, CarSideConfig

logger = logging.getLogger(__name__)

_CHANNELS = itertools.count()


@dataclass
class LoggedFrame:
    t_s: float  # simulated send time [s]
    bus: int  # opendbc bus number
    address: int
    data: bytes
    sender: str  # "car_side" or "emulator"


@dataclass
class ClosedLoopResult:
    car: str
    scenario: str
    engage_s: float  # simulated time the car side engaged the car [s]
    t_s: np.ndarray  # scenario time τ of each sample [s]
    truth: np.ndarray  # (n, 6) emulator state at τ
    estimate: np.ndarray  # (n, 6) car-side estimate at τ
    reference: np.ndarray  # (n, 6)
    traction_n: np.ndarray  # controller's held T
    steering_rad: np.ndarray  # controller's held δ
    applied_traction_n: np.ndarray  # T the car applied
    applied_steering_rad: np.ndarray  # δ the car applied
    traction_sent: np.ndarray
    steering_sent: np.ndarray
    engaged: np.ndarray  # car side engaged at each sample
    frames: list[LoggedFrame] = field(default_factory=list)
    car_side: dict[str, Any] = field(default_factory=dict)
    emulator: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0
    stopped_early: str | None = None

    def metrics(self, start_s: float = 5.0) -> dict[str, Any]:
        le, pe = tracking_errors(self.truth[:, 0], self.truth[:, 1], self.truth[:, 2],
                                 self.reference[:, 0], self.reference[:, 1])
        out = compute_metrics(self.t_s, le, pe, self.traction_n, self.steering_rad,
                              self.traction_sent, self.steering_sent, start_s=start_s,
                              ct_s=self.wall_s)
        applied = compute_metrics(self.t_s, le, pe, self.applied_traction_n,
                                  self.applied_steering_rad, self.traction_sent,
                                  self.steering_sent, start_s=start_s)
        out["mci_t_applied_n"] = applied["mci_t_n"]
        out["mci_delta_applied_rad"] = applied["mci_delta_rad"]
        out.update(self.estimator_errors())
        out["clamps"] = self.car_side.get("clamps", {})
        out["engaged_fraction"] = float(np.mean(self.engaged)) if self.engaged.size else 0.0
        return out

    def estimator_errors(self) -> dict[str, float]:
        dx = self.estimate[:, 0] - self.truth[:, 0]
        dy = self.estimate[:, 1] - self.truth[:, 1]
        dpsi = wrap_angle(self.estimate[:, 2] - self.truth[:, 2])
        pos = np.hypot(dx, dy)
        return {
            "estimator_position_rms_m": float(np.sqrt(np.mean(pos ** 2))),
            "estimator_position_max_m": float(np.max(pos)),
            "estimator_heading_rms_rad": float(np.sqrt(np.mean(dpsi ** 2))),
            "estimator_heading_max_rad": float(np.max(np.abs(dpsi))),
            "estimator_v_rms_mps": float(np.sqrt(np.mean(
                (self.estimate[:, 4] - self.truth[:, 4]) ** 2))),
        }


@dataclass(frozen=True)
class LinkModel:
    """The link segment of the chain (``hil run --car``), modelled: the state
    samples as the controller decodes them (the DBC's quantisation), the
    commands limited by the controller's limiter and quantised as sent, held
    between triggers; the car engages one tick after the first sample (the
    gateway applies commands once both arrived). ``quantise``:
    :class:`hil.simulation.simulator.Quantiser`; ``limits``:
    :class:`hil.link.safety.CommandLimits` (None: the test-bus defaults)."""

    quantise: Any
    limits: Any = None
    sample_period_s: float = STATE_PERIOD_S  # the first command's rate-limit interval [s]

    @classmethod
    def of_the_dbc(cls) -> LinkModel:
        from hil.common import quantise as q
        from hil.simulation.simulator import Quantiser

        return cls(Quantiser(q.quantise_measurement, q.quantise_commands))

    def limiter(self) -> Any:
        from hil.link.safety import CommandLimiter, CommandLimits

        return CommandLimiter(self.limits or CommandLimits())

    def send(self, limiter: Any, t_s: float, held: tuple[float, float], out: Any
             ) -> tuple[float, float]:
        """The held (T, δ) after the law's output ``out`` at ``t_s``."""
        traction, steering = held
        if out.traction_sent:
            traction = limiter.limit("traction", out.traction_n, t_s, self.sample_period_s)
        if out.steering_sent:
            steering = limiter.limit("steering", out.steering_rad, t_s, self.sample_period_s)
        sent = self.quantise.commands(traction, steering)
        traction = sent[0] if out.traction_sent else held[0]
        steering = sent[1] if out.steering_sent else held[1]
        if out.traction_sent:
            limiter.commit("traction", traction, t_s)
        if out.steering_sent:
            limiter.commit("steering", steering, t_s)
        return traction, steering


def virtual_buses(numbers: tuple[int, ...], prefix: str) -> dict[str, dict[int, can.BusABC]]:
    """Three python-can ``virtual`` bus ends per opendbc bus number (car side,
    emulator, recorder) on private channels; timestamps preserved."""
    ends: dict[str, dict[int, can.BusABC]] = {"car_side": {}, "emulator": {}, "recorder": {}}
    for number in numbers:
        channel = f"{prefix}-bus{number}"
        for by_number in ends.values():
            by_number[number] = can.Bus(interface="virtual", channel=channel,
                                         preserve_timestamps=True)
    return ends


def run_closed_loop(car: str, scenario: Scenario | str, *, duration_s: float | None = None,
                    controller: Any = None, controller_name: str = "et-acc",
                    know_car: bool = True, feed_truth: bool = False,
                    driver: DriverInputs | None = None,
                    car_side_config: CarSideConfig | None = None,
                    max_wait_engage_s: float = 5.0,
                    link: LinkModel | None = None,
                    car_params: Any = None,
                    controller_overrides: dict[str, Any] | None = None,
                    ins: Any = None,
                    progress: Callable[[float, float], None] | None = None) -> ClosedLoopResult:
    """Run the chain. ``know_car``: the controller knows the car it drives (the
    paper's laws its m, I, a, C_f; the car-grade laws its actuator envelope,
    ``hil.vehicle.envelope.law_knowledge``); ``feed_truth``: the controller sees
    the emulator's truth instead of the estimate (isolates the estimator's
    share). ``link``: what the link segment of ``hil run --car`` does, modelled
    here (see :class:`LinkModel`). ``car_params``: the emulated car's true
    figures (:class:`hil.vehicle.car_model.CarModelParams`; default the port's:
    a robustness study perturbs them, the law keeps the nominal ones).
    ``controller_overrides``: law parameters over the knowledge. ``ins``: an
    :class:`hil.vehicle.ins.EmulatedIns` whose fixes the car side fuses every
    cycle, after its step (as ``hil run --car --ins``)."""
    scen = get_scenario(scenario) if isinstance(scenario, str) else scenario
    duration = scen.duration_s if duration_s is None else float(duration_s)
    prefix = f"closed-loop-{next(_CHANNELS)}-{id(scen):x}"
    x0, y0, psi0 = scen.initial_state[:3]
    config = car_side_config or CarSideConfig(origin=(x0, y0, psi0))
    emulator = CarEmulator(car, scen.initial_state, params=car_params, driver=driver,
                           config=EmulatorConfig())
    profile = emulator.profile
    numbers = tuple(sorted({profile.car_bus, profile.adas_bus}))
    ends = virtual_buses(numbers, prefix)
    node = CarEmulatorNode(emulator, ends["emulator"])
    side = CarSide(car, ends["car_side"], config)
    if controller is None:
        from hil.vehicle.envelope import law_knowledge

        knowledge = law_knowledge(controller_name, car) if know_car else {}
        controller = make_controller(controller_name,
                                     **{**knowledge, **(controller_overrides or {})})
        prepare_law(controller, scen.reference, duration, scen.initial_state)
    dt = side.config.period_s
    frames: list[LoggedFrame] = []
    rows: dict[str, list] = {k: [] for k in ("t", "truth", "est", "ref", "T", "d", "Ta", "da",
                                             "ts", "ds", "eng")}
    held = (0.0, 0.0)
    limiter = None if link is None else link.limiter()
    commanded = link is None  # with the link: the car engages on the first command
    engage_s: float | None = None
    stopped: str | None = None
    wall0 = time.perf_counter()
    n_total = int(round((duration + max_wait_engage_s) / dt)) + 1
    report_every = max(1, n_total // 20)
    for k in range(n_total):
        t = k * dt
        node.step(t)
        truth = emulator.truth
        assert truth is not None, "the emulator has stepped"
        side.step(t, held[0], held[1], commanded)
        est = side.estimate()  # this cycle's state sample: the fix below acts from the next
        if ins is not None:
            side.pose_fix(t, *ins.fix(truth))
        for number, bus in ends["recorder"].items():
            while (msg := bus.recv(timeout=0.0)) is not None:
                frames.append(LoggedFrame(msg.timestamp, number, msg.arbitration_id,
                                          bytes(msg.data), ""))
        status = side.status()
        if engage_s is None:
            # the gateway sends state samples once the estimate and CarState are
            # valid: the controller's t = 0 is the first of them
            ready = status.engaged if link is None else (
                status.car_state_valid and est.valid)
            if ready:
                engage_s = t
            elif t >= max_wait_engage_s:
                stopped = f"car side did not engage within {max_wait_engage_s} s: {status.blockers}"
                break
            else:
                continue
        tau = t - engage_s
        if tau > duration + 1e-9:
            break
        ref = scen.reference(tau)
        measurement = Measurement(*truth[1:7]) if feed_truth else est.as_measurement()
        if link is not None:
            measurement = link.quantise.measurement(measurement)
        out = controller.step(tau, measurement, ref)
        if link is None:
            held = (out.traction_n, out.steering_rad)
        else:
            held = link.send(limiter, tau, held, out)
            commanded = True
        rows["t"].append(tau)
        rows["truth"].append(truth[1:7])
        rows["est"].append(tuple(est.as_measurement()))
        rows["ref"].append(tuple(ref))
        rows["T"].append(held[0])
        rows["d"].append(held[1])
        rows["Ta"].append(truth.traction_n)
        rows["da"].append(truth.steering_rad)
        rows["ts"].append(out.traction_sent)
        rows["ds"].append(out.steering_sent)
        rows["eng"].append(status.engaged)
        if not status.engaged and (link is None or tau > 0.0):
            stopped = f"car side disengaged at τ={tau:.2f} s: {status.disengage_reason}"
            break
        if not all(math.isfinite(v) for v in truth[1:7]):
            stopped = f"state not finite at τ={tau:.2f} s"
            break
        if progress is not None and k % report_every == 0:
            progress(tau, duration)
    wall = time.perf_counter() - wall0
    # the car side sends the port's command messages on the car bus, the emulator the rest
    side_addresses = {spec.address for spec in profile.commands}
    for frame in frames:
        on_car_bus = frame.bus == profile.car_bus
        frame.sender = "car_side" if on_car_bus and frame.address in side_addresses else "emulator"
    for group in ends.values():
        for bus in group.values():
            bus.shutdown()
    result = ClosedLoopResult(
        car=car, scenario=scen.name, engage_s=engage_s if engage_s is not None else math.nan,
        t_s=np.array(rows["t"]), truth=np.array(rows["truth"], dtype=float).reshape(-1, 6),
        estimate=np.array(rows["est"], dtype=float).reshape(-1, 6),
        reference=np.array(rows["ref"], dtype=float).reshape(-1, 6),
        traction_n=np.array(rows["T"]), steering_rad=np.array(rows["d"]),
        applied_traction_n=np.array(rows["Ta"]), applied_steering_rad=np.array(rows["da"]),
        traction_sent=np.array(rows["ts"], dtype=bool),
        steering_sent=np.array(rows["ds"], dtype=bool), engaged=np.array(rows["eng"], dtype=bool),
        frames=frames, car_side=side.summary(), emulator=node.status(), wall_s=wall,
        stopped_early=stopped)
    if stopped:
        logger.warning("closed loop %s/%s stopped early: %s", car, scen.name, stopped)
    return result


def offline_reference(car: str, scenario: Scenario | str, *, controller_name: str = "et-acc",
                      know_car: bool = True, duration_s: float | None = None) -> dict[str, Any]:
    """``hil sim``'s closed loop (hil.simulation.simulator) on model (5) with the
    car's parameters and no car port: no limits, no cadence, no estimator,
    no latency. The reference the chain is compared with."""
    from hil.simulation.simulator import simulate
    from hil.vehicle.carport import open_car_params

    scen = get_scenario(scenario) if isinstance(scenario, str) else scenario
    _, p = open_car_params(car)
    knowledge = ({"mass_kg": p.mass_kg, "yaw_inertia_kgm2": p.yaw_inertia_kgm2,
                      "cg_to_front_m": p.center_to_front_m,
                      "cornering_front_npr": p.tire_stiffness_front_npr} if know_car else {})
    result = simulate(make_controller(controller_name, **knowledge), scen,
                      duration_s=duration_s, params=p.vehicle_params(),
                      controller_name=controller_name)
    return result.metrics()


@dataclass(frozen=True)
class ActuatorLimits:
    """A car's actuator limits in the law's units, speed-independent (a
    simplification of the ports' speed-dependent ones), for the offline
    ablation: which limit the law does not tolerate."""

    accel_mps2: tuple[float, float] | None = None  # (min, max) [m/s²]
    jerk_mps3: tuple[float | None, float | None] | None = None  # (down, up) |da/dt| [m/s³]
    steering_rad: float | None = None  # |δ| [rad]
    steering_rate_radps: float | None = None  # |dδ/dt| [rad/s]


def car_limits(car: str) -> ActuatorLimits:
    """The port's low-speed limits (Tesla: 360°/steerRatio, 5° of wheel per
    20 ms, jerk ±4.9 m/s³; Ford: κ 0.02 1/m and 0.00045 1/m per 50 ms, only
    decreasing accelerations limited, to 3.5 m/s³)."""
    from hil.vehicle.carport import open_car_params

    _, p = open_car_params(car)
    if car == "TESLA_MODEL_3":
        return ActuatorLimits((-3.48, 2.0), (4.9, 4.9), math.radians(360.0 / p.steer_ratio),
                              math.radians(5.0 / p.steer_ratio / 0.02))
    return ActuatorLimits((-3.5, 2.0), (3.5, None), math.atan(0.02 * p.wheelbase_m),
                          math.atan(0.00045 / 0.05 * p.wheelbase_m))


class LimitedActuator:
    """Wraps a controller: its held T, δ pass through ``limits`` (the sent
    flags and internals unchanged), as a car would apply them."""

    def __init__(self, controller: Any, limits: ActuatorLimits, mass_kg: float,
                 dt_s: float = 0.01) -> None:
        self.controller, self.limits, self.mass_kg, self.dt_s = controller, limits, mass_kg, dt_s
        self.accel = 0.0
        self.steering = 0.0

    def step(self, t_s: float, measurement: Measurement, reference: Any) -> Any:
        out = self.controller.step(t_s, measurement, reference)
        lim = self.limits
        accel = out.traction_n / self.mass_kg
        if lim.accel_mps2 is not None:
            accel = min(max(accel, lim.accel_mps2[0]), lim.accel_mps2[1])
        if lim.jerk_mps3 is not None:
            down, up = lim.jerk_mps3
            if down is not None:
                accel = max(accel, self.accel - down * self.dt_s)
            if up is not None:
                accel = min(accel, self.accel + up * self.dt_s)
        steering = out.steering_rad
        if lim.steering_rad is not None:
            steering = min(max(steering, -lim.steering_rad), lim.steering_rad)
        if lim.steering_rate_radps is not None:
            step = lim.steering_rate_radps * self.dt_s
            steering = min(max(steering, self.steering - step), self.steering + step)
        self.accel, self.steering = accel, steering
        return out._replace(traction_n=accel * self.mass_kg, steering_rad=steering)


def limits_ablation(car: str, scenario: Scenario | str, controller_name: str = "et-acc"
                    ) -> dict[str, dict[str, Any]]:
    """Offline (``simulate``, model (5) with the car's parameters) with none,
    each one and all of the car's limits applied to the law's output."""
    from dataclasses import fields, replace

    from hil.simulation.simulator import SimulationDiverged, simulate
    from hil.vehicle.carport import open_car_params

    scen = get_scenario(scenario) if isinstance(scenario, str) else scenario
    _, p = open_car_params(car)
    knowledge = {"mass_kg": p.mass_kg, "yaw_inertia_kgm2": p.yaw_inertia_kgm2,
                     "cg_to_front_m": p.center_to_front_m,
                     "cornering_front_npr": p.tire_stiffness_front_npr}
    full = car_limits(car)
    cases = {"none": ActuatorLimits()}
    for f in fields(ActuatorLimits):
        cases[f"{f.name} only"] = replace(ActuatorLimits(), **{f.name: getattr(full, f.name)})
    cases["all"] = full
    out = {}
    for name, limits in cases.items():
        controller = LimitedActuator(make_controller(controller_name, **knowledge), limits,
                                     p.mass_kg)
        try:
            metrics = simulate(controller, scen, params=p.vehicle_params()).metrics()
        except SimulationDiverged as exc:
            metrics = {"diverged": str(exc)}
        metrics.pop("ct_s", None)
        out[name] = metrics
    return out


def closed_loop_summary(car: str, scenario: str, duration_s: float | None = None,
                        controller_name: str = "et-acc", know_car: bool = True,
                        feed_truth: bool = False, offline: bool = False) -> dict[str, Any]:
    """``hil study car-closed-loop``: one closed loop's figures (and, with
    ``offline``, hil sim's loop on model (5) with the car's parameters beside)."""
    result = run_closed_loop(car, scenario, duration_s=duration_s,
                             controller_name=controller_name, know_car=know_car,
                             feed_truth=feed_truth)
    summary = {"car": result.car, "scenario": result.scenario, "engage_s": result.engage_s,
               "stopped_early": result.stopped_early, "metrics": result.metrics(),
               "emulator": result.emulator, "car_side": result.car_side}
    if offline:
        summary["offline_same_car"] = offline_reference(
            car, scenario, controller_name=controller_name, know_car=know_car,
            duration_s=duration_s)
    return summary
