"""One sweep run on an emulated car (engine ``car``): the law → the link
modelled → the car side (opendbc port, estimator) → the car emulator, on one
simulated clock (:func:`hil.vehicle.closed_loop.run_closed_loop` with
:meth:`~hil.vehicle.closed_loop.LinkModel.of_the_dbc`: sample for sample the
embedded chain of ``hil run --car``, tests/integration/test_chain_run.py).

``car.platform`` names the car; ``car.*_scale`` multiply the **emulated**
car's mass, yaw inertia and axle cornering stiffnesses (the law keeps the
port's nominal figures: a car the law does not know exactly);
``car.ins_position_m`` and ``car.ins_heading_rad`` put an INS on it (as
``hil run --car --ins``). The row has
the offline columns (the indices of (72) on the emulated car's ground truth,
the command frames) and :data:`CAR_RESULT_COLUMNS` (issue 22's figures,
``hil.vehicle.evaluation``).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

#: the columns a car run adds to the offline ones
CAR_RESULT_COLUMNS = (
    "cross_track_mean_m", "cross_track_max_m", "along_track_mean_m",
    "along_track_retimed_mean_m", "steer_p2p_steady_max_rad", "command_share",
    "steering_clamped_share", "accel_clamped_share", "estimator_position_rms_m",
    "stopped_early",
)
#: the car engine's figures that points aggregate
CAR_AGGREGATED = ("cross_track_mean_m", "cross_track_max_m", "along_track_mean_m",
                  "steer_p2p_steady_max_rad", "command_share", "steering_clamped_share",
                  "accel_clamped_share", "estimator_position_rms_m")


@dataclass(frozen=True)
class CarUnderTest:
    """The car of a ``car`` engine run (``car.NAME`` in a sweep file)."""

    platform: str = "TESLA_MODEL_3"  # opendbc platform of the emulated car and its port
    mass_scale: float = 1.0  # × CarParams.mass, the emulated car only [-]
    yaw_inertia_scale: float = 1.0  # × CarParams.rotationalInertia [-]
    cornering_front_scale: float = 1.0  # × CarParams.tireStiffnessFront [-]
    cornering_rear_scale: float = 1.0  # × CarParams.tireStiffnessRear [-]
    # an INS on the car (hil run --car --ins): its fixes' 1σ; both 0: none
    ins_position_m: float = 0.0  # [m]
    ins_heading_rad: float = 0.0  # [rad]

    def __post_init__(self) -> None:
        for name in ("mass_scale", "yaw_inertia_scale", "cornering_front_scale",
                     "cornering_rear_scale"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.1 <= value <= 10.0):
                raise ValueError(f"car.{name} must be within [0.1, 10], got {value!r}")
        if (self.ins_position_m, self.ins_heading_rad) != (0.0, 0.0):
            self.ins()  # both given, each in range (hil.vehicle.ins)

    def ins(self) -> Any:
        """The car's :class:`hil.vehicle.ins.EmulatedIns`, or None without one."""
        if (self.ins_position_m, self.ins_heading_rad) == (0.0, 0.0):
            return None
        from hil.vehicle.ins import EmulatedIns

        try:
            return EmulatedIns(self.ins_position_m, self.ins_heading_rad)
        except ValueError as exc:
            raise ValueError(f"car.ins_{str(exc).removeprefix('sigma_')}") from None


def run_car(task: Any, row: dict[str, Any]) -> None:
    """Run ``task`` on the car engine; fill ``row`` (never raises for a run that
    goes wrong: the caller turns an exception into a failed row)."""
    from controller_app.law import make_controller, prepare_law
    from controller_app.law.reference import get_scenario
    from hil.vehicle.car_model import CarModelParams
    from hil.vehicle.carport import open_car_params
    from hil.vehicle.closed_loop import LinkModel, run_closed_loop
    from hil.vehicle.envelope import law_knowledge
    from hil.vehicle.evaluation import car_run_indices, link_and_clamps

    car = CarUnderTest(**task.overrides.get("car", {}))
    scenario = get_scenario(task.scenario)
    initial = list(scenario.initial_state)
    initial[2] += task.psi0_offset_rad
    scenario = dataclasses.replace(scenario, initial_state=tuple(initial))
    duration = scenario.duration_s if task.duration_s is None else float(task.duration_s)
    _, port = open_car_params(car.platform)
    truth_params = CarModelParams.from_port(port).scaled(
        mass_kg=car.mass_scale, yaw_inertia_kgm2=car.yaw_inertia_scale,
        cornering_front_npr=car.cornering_front_scale,
        cornering_rear_npr=car.cornering_rear_scale)
    controller = make_controller(task.controller, **{
        **law_knowledge(task.controller, car.platform), **task.overrides.get("law", {})})
    prepare_law(controller, scenario.reference, duration, scenario.initial_state)
    result = run_closed_loop(car.platform, scenario, duration_s=duration, controller=controller,
                             link=LinkModel.of_the_dbc(), car_params=truth_params,
                             ins=car.ins())
    metrics = result.metrics()
    for key in ("mte_le_m", "mte_psi_rad", "mci_t_n", "mci_delta_rad", "tst_t", "tst_delta",
                "delta_chatter_rad", "delta_max_step_rad"):
        row[key] = metrics.get(key)
    row["ct_s"] = result.wall_s
    row["command_frames"] = int(metrics["tst_t"]) + int(metrics["tst_delta"])
    row["traction_frames"], row["steering_frames"] = metrics["tst_t"], metrics["tst_delta"]
    row["traction_frames_dropped"] = row["steering_frames_dropped"] = 0
    rows_of = getattr(controller, "reference_rows", None)
    retimed = None
    if rows_of is not None and rows_of() is not None:
        import numpy as np

        from controller_app.law.governor import ROW_COLUMNS

        table = np.array(rows_of())
        retimed = {name: table[:, i] for i, name in enumerate(ROW_COLUMNS)}
    truth = {"x_m": result.truth[:, 0], "y_m": result.truth[:, 1], "psi_rad": result.truth[:, 2],
             "steering_applied_rad": result.applied_steering_rad}
    indices = car_run_indices(result.t_s, truth, scenario.reference, result.reference[:, 0],
                              result.reference[:, 1], retimed)
    for key in CAR_RESULT_COLUMNS:
        if key in indices:
            row[key] = indices[key]
    samples = {"t_s": result.t_s, "traction_sent": result.traction_sent,
               "steering_sent": result.steering_sent}
    row.update({k: v for k, v in link_and_clamps(samples, metrics.get("clamps") or {}).items()
                if k in CAR_RESULT_COLUMNS})
    row["estimator_position_rms_m"] = metrics.get("estimator_position_rms_m")
    row["stopped_early"] = result.stopped_early or ""
    if result.stopped_early:
        row.update(status="failed", error=f"stopped early: {result.stopped_early}")


__all__ = ["CAR_AGGREGATED", "CAR_RESULT_COLUMNS", "CarUnderTest", "run_car"]
