"""Tracking errors in the path frame: along-track, cross-track and heading
against the path's tangent (no point-chasing singularity).

Pure scalar math (called 100 times a second), no can, zenoh or clock imports.
The arithmetic is written once, as kernels (:mod:`hil.common.jit`) over
floats that the car-grade laws' kernels call (:func:`path_errors_values`,
:func:`path_point_values`); :func:`path_errors` and :func:`path_point` are
their Python faces.

The paper's errors (6) aim at the reference *point*: ψ_d = atan2(y_e, x_e)
is singular where the car reaches the point and flips by π when it passes
it. Here the reference point carries the path's local geometry (position,
tangent heading θ, curvature κ), and the car is projected onto the
**osculating circle** of the path there (a straight line when κ = 0):

* cross-track e_y: signed distance from that circle, left of the path + ;
* along-track e_s: arc length from the reference point to the projection,
  car ahead + ;
* heading error e_ψ = wrap(ψ − θ_p), θ_p = θ + κ e_s the tangent at the
  projection.

For a circular path these are exact at any distance; on a general path they
are second-order accurate in the distance to the reference point. Nothing
is singular when the car is at or past the point (e_s just changes sign).
Written without 1/κ, so κ → 0 is the straight line with no special case:

    d_t, d_n = the car's offset in the tangent frame,
    e_y = (2 d_n − κ (d_t² + d_n²)) / (1 + √((κ d_t)² + (1 − κ d_n)²)),
    e_s = atan2(κ d_t, 1 − κ d_n) / κ   (d_t when κ = 0).
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

from controller_app.law.kinematics import wrap_angle
from hil.common.jit import kernel

if TYPE_CHECKING:
    from controller_app.law.types import Reference

#: below this speed the reference's own velocity does not define the tangent [m/s]
TANGENT_SPEED_MPS = 1e-4


def wrap(angle_rad: float) -> float:
    """Wrap to [−π, π)."""
    return wrap_angle(angle_rad)


class PathPoint(NamedTuple):
    """The reference point with the path's local geometry."""

    x_m: float  # position [m]
    y_m: float
    heading_rad: float  # θ, tangent direction [rad]
    curvature_per_m: float  # κ, left + [1/m]
    speed_mps: float  # σ, speed along the path [m/s]
    accel_mps2: float  # σ̇, tangential acceleration [m/s²]


class PathErrors(NamedTuple):
    along_m: float  # e_s, car ahead of the reference point + [m]
    cross_m: float  # e_y, car left of the path + [m]
    heading_rad: float  # e_ψ = wrap(ψ − θ_p) [rad]
    path_heading_rad: float  # θ_p, tangent at the projection [rad]


@kernel
def path_point_values(vx: float, vy: float, ax: float, ay: float, heading_hint_rad: float,
                      curvature_hint: float) -> tuple[float, float, float, float]:
    """(θ, κ, σ, σ̇) of a reference moving at (ẋ, ẏ) with acceleration (ẍ, ÿ):
    :func:`path_point` over floats (the one copy)."""
    speed = math.sqrt(vx * vx + vy * vy)
    if speed > TANGENT_SPEED_MPS:
        heading = math.atan2(vy, vx)
        curvature = (vx * ay - vy * ax) / (speed * speed * speed)
        accel = (vx * ax + vy * ay) / speed
    else:
        accel_norm = math.sqrt(ax * ax + ay * ay)
        heading = math.atan2(ay, ax) if accel_norm > 1e-9 else heading_hint_rad
        curvature = curvature_hint
        accel = accel_norm
    return heading, curvature, speed, accel


def path_point(ref: Reference, heading_hint_rad: float, curvature_hint: float) -> PathPoint:
    """The geometry of a plain :class:`Reference` (x, y and two derivatives):
    θ from the velocity (from the acceleration where the point is at rest but
    starting to move, else ``heading_hint_rad``), κ = (ẋÿ − ẏẍ)/σ³
    (``curvature_hint`` at rest)."""
    heading, curvature, speed, accel = path_point_values(
        ref.vx_mps, ref.vy_mps, ref.ax_mps2, ref.ay_mps2, heading_hint_rad, curvature_hint)
    return PathPoint(ref.x_m, ref.y_m, heading, curvature, speed, accel)


@kernel
def path_errors_values(x: float, y: float, psi: float, px: float, py: float, heading: float,
                       k: float) -> tuple[float, float, float]:
    """(e_s, e_y, e_ψ) of the car (x, y, ψ) against the path through (px, py)
    with tangent θ = ``heading`` and curvature κ = ``k`` (module docstring):
    the one copy of the path-frame errors, over floats."""
    ch, sh = math.cos(heading), math.sin(heading)
    dx, dy = x - px, y - py
    d_t = ch * dx + sh * dy
    d_n = -sh * dx + ch * dy
    q = 1.0 - k * d_n
    kt = k * d_t
    e_y = (2.0 * d_n - k * (d_t * d_t + d_n * d_n)) / (1.0 + math.sqrt(kt * kt + q * q))
    e_s = d_t if k == 0.0 else math.atan2(kt, q) / k
    e_psi = wrap_angle(psi - (heading + k * e_s))
    return e_s, e_y, e_psi


def path_errors(x_m: float, y_m: float, psi_rad: float, p: PathPoint) -> PathErrors:
    """e_s, e_y, e_ψ of the car (x, y, ψ) against the path at ``p`` (module docstring)."""
    along, cross, heading = path_errors_values(x_m, y_m, psi_rad, p.x_m, p.y_m, p.heading_rad,
                                               p.curvature_per_m)
    return PathErrors(along, cross, heading, p.heading_rad + p.curvature_per_m * along)


__all__ = ["PathErrors", "PathPoint", "path_errors", "path_errors_values", "path_point",
           "path_point_values", "wrap"]
