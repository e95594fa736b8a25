"""Boundary types of the control law (pure: no can, zenoh or clock imports).

Every controller (ET-ACC, ET-DAC, RDC) is a step object::

    controller = make_controller("et-acc")          # frozen params inside
    out = controller.step(t, measurement, reference)  # t in s, passed in

``step`` advances the controller's explicit internal state by one sample
(the paper's "minimum running period", 0.01 s) and returns a
:class:`ControlOutput`. The very same object runs inside the offline
simulator (``hil sim``) and inside the CAN controller process.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple, TypeAlias

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

    #: a law's state / parameter / output vector: float64 array compiled, list in Python
    Vector: TypeAlias = NDArray[np.float64] | list[float]


class Measurement(NamedTuple):
    """Vehicle state as the controller sees it (model (5) state)."""

    x_m: float  # x, earth-fixed position [m]
    y_m: float  # y, earth-fixed position [m]
    psi_rad: float  # ψ, heading, continuous (not wrapped) [rad]
    u_mps: float  # u, longitudinal velocity [m/s]
    v_mps: float  # v, lateral velocity [m/s]
    r_radps: float  # r, yaw rate [rad/s]


class Reference(NamedTuple):
    """Virtual target (x_d, y_d) and its derivatives (Assumption 1: C²)."""

    x_m: float  # x_d [m]
    y_m: float  # y_d [m]
    vx_mps: float  # ẋ_d [m/s]
    vy_mps: float  # ẏ_d [m/s]
    ax_mps2: float  # ẍ_d [m/s²]
    ay_mps2: float  # ÿ_d [m/s²]


class ControlOutput(NamedTuple):
    """One controller sample.

    ``traction_n`` / ``steering_rad`` are the values the actuator holds
    (the last transmitted value of each channel, (15) and (47)).
    ``traction_sent`` / ``steering_sent`` say whether that channel
    triggered (a frame must be transmitted) at this sample.
    ``internals`` carries diagnostics that never go on the bus
    (distance error, heading error, NN weight norms, adaptive estimates,
    continuous laws ω_u / ω_r, NN approximations), as plain floats.
    """

    traction_n: float  # T, traction (+) / braking (-) force [N]
    steering_rad: float  # δ, front steering angle [rad]
    traction_sent: bool
    steering_sent: bool
    internals: dict[str, float]
