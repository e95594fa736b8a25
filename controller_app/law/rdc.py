"""RDC: the robust damping comparison of Section 6 (reference [59] is not
available; our reading, docs/controller.md). No NNs, no adaptation, the same
kinematic layer (8)/(40) and gains k_L, k_ψ, k_u, k_r of (71), and a fixed
robust damping term in place of the NN/adaptive terms of (35)/(64):

  ω_u = −m [k_u u_e + ρ_u u_e/√(u_e² + σ²)]
  ω_r = −I_z/(a(C_f+T)) [k_r r_e + ρ_r r_e/√(r_e² + σ²)]

Time-triggered (every sample) by default, like the paper's RDC.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from controller_app.law.et_acc import KinematicsFilter, check_trigger_mode, validate_inputs
from controller_app.law.kinematics import kinematic_internals
from controller_app.law.params import KinematicParams, TriggerParams, VehicleKnowledge
from controller_app.law.triggers import PeriodicTrigger, TriggerState, trigger_step
from controller_app.law.types import ControlOutput, Measurement, Reference


@dataclass(frozen=True)
class RdcParams:
    vehicle: VehicleKnowledge = field(default_factory=VehicleKnowledge)
    kinematics: KinematicParams = field(default_factory=KinematicParams)
    triggers: TriggerParams = field(default_factory=TriggerParams)
    k_u: float = 0.5  # (71) [1/s]
    k_r: float = 5.0  # (71), sign as for ET-ACC [1/s]
    rho_u: float = 1.0  # ρ_u robust bound on |f_u| [m/s²] (ours)
    rho_r: float = 1.0  # ρ_r robust bound on |f_r| [rad/s²] (ours)
    sigma: float = 0.5  # σ, constant smoothing width (σ(0) of (71))
    cf_plus_t_floor_frac: float = 0.5  # [-], as AdaptiveParams
    trigger_mode: str = "periodic"

    def __post_init__(self) -> None:
        check_trigger_mode(self.trigger_mode)


class RdcController:
    def __init__(self, params: RdcParams) -> None:
        self.params = params
        self._trigger = trigger_step if params.trigger_mode == "event" else PeriodicTrigger.step
        self._kinematics = KinematicsFilter(params.kinematics)
        self.reset()

    def reset(self) -> None:
        self._kinematics.reset()
        self.traction = TriggerState(0.0, False)
        self.steering = TriggerState(0.0, False)

    def step(self, t_s: float, measurement: Measurement, reference: Reference) -> ControlOutput:
        validate_inputs(t_s, measurement, reference)
        p = self.params
        veh, trg = p.vehicle, p.triggers
        k = self._kinematics(t_s, measurement, reference)
        u_e, r_e = k.speed_error_mps, k.yaw_rate_error_radps
        s2 = p.sigma * p.sigma
        omega_u = -veh.mass_kg * (p.k_u * u_e + p.rho_u * u_e / math.sqrt(u_e * u_e + s2))
        self.traction, sent_t = self._trigger(self.traction, omega_u, trg.a_u, trg.b_u)
        cf = veh.cornering_front_npr
        cf_t = max(cf + self.traction.held, p.cf_plus_t_floor_frac * cf)
        gain_r = veh.yaw_inertia_kgm2 / (veh.cg_to_front_m * cf_t)
        omega_r = -gain_r * (p.k_r * r_e + p.rho_r * r_e / math.sqrt(r_e * r_e + s2))
        self.steering, sent_d = self._trigger(self.steering, omega_r, trg.a_r, trg.b_r)
        internals = {
            **kinematic_internals(k, u_e, r_e, omega_u, omega_r),
            "nn_weight_norm_u": 0.0,
            "nn_weight_norm_r": 0.0,
            "nn_approx_fu": 0.0,
            "nn_approx_fr": 0.0,
        }
        return ControlOutput(self.traction.held, self.steering.held, sent_t, sent_d, internals)
