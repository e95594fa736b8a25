"""The vehicle on Foxglove's 3D panel: poses, transforms and paths in
Foxglove's well-known schemas (JSON form, :mod:`hil.viewers.foxglove_schemas`).

Derived channels (``/<prefix>/<vehicle>/<topic>``), the same in an MCAP file
and in the live view:

* ``tf`` (``foxglove.FrameTransform``): ``world`` → ``vehicle``, the pose the
  controller is sent (``state``: the plant's in a bench run, the gateway's
  estimate in a chain run); the 3D panel follows ``vehicle``;
* ``pose/estimate`` (``foxglove.PoseInFrame``, from ``state``),
  ``pose/truth`` (from ``car/truth``: the car emulator's ground truth, chain
  runs only), ``pose/reference`` (from ``controller/reference``; heading =
  direction of the reference velocity), all in frame ``world``;
* ``scene`` (``foxglove.SceneUpdate``): the three paths as line strips
  (entities ``path/reference``, ``path/estimate``, ``path/truth``).

``world`` is the scenario's plane: x, y as in ``state`` [m], z up, heading ψ
a rotation about z. The per-sample channels come from
:meth:`SceneDeriver.derive`. The paths differ by where they are made: a file
holds each whole path once (:func:`path_scene`, at the start of the file:
one message however long the run, thinned to at most ``MAX_FILE_PATH_POINTS``
points by a fixed stride); the live view sends the trail so far
(:class:`LiveTrails`: bounded, one point per ``LIVE_TRAIL_STEP_S`` of the
sample's own time, at most one update per ``LIVE_SCENE_PERIOD_S`` of wall
time).

Pure: time passed in, no foxglove import; a payload value that is not a
finite number makes no message (never an exception).
"""
from __future__ import annotations

import collections
import math
from collections.abc import Iterable
from typing import Any

WORLD_FRAME = "world"
VEHICLE_FRAME = "vehicle"
MAX_FILE_PATH_POINTS = 20_000  # per path in a file; a 50 s run has 5,000 samples
LIVE_TRAIL_POINTS = 1_500  # per path and vehicle in the live view (5 min at 0.2 s)
LIVE_TRAIL_STEP_S = 0.2  # [s] of the samples' own time between two trail points
LIVE_SCENE_PERIOD_S = 1.0  # [s] wall time between two live scene updates per vehicle
PATH_THICKNESS_M = 0.15

#: path entity -> (RGBA colour, source topic); the layouts use the same colours
PATHS: dict[str, tuple[tuple[float, float, float, float], str]] = {
    "reference": ((0.0, 0.0, 0.0, 1.0), "controller/reference"),
    "estimate": ((0.12, 0.47, 0.71, 1.0), "state"),
    "truth": ((0.84, 0.15, 0.16, 1.0), "car/truth"),
}
DERIVED_TOPICS = ("tf", "pose/estimate", "pose/truth", "pose/reference", "scene")


def stamp(time_ns: int) -> dict[str, int]:
    return {"sec": time_ns // 1_000_000_000, "nsec": time_ns % 1_000_000_000}


def yaw_quaternion(yaw_rad: float) -> dict[str, float]:
    """A rotation by ψ about z (the vehicle's heading)."""
    return {"x": 0.0, "y": 0.0, "z": math.sin(0.5 * yaw_rad), "w": math.cos(0.5 * yaw_rad)}


def pose(x_m: float, y_m: float, yaw_rad: float) -> dict[str, Any]:
    return {"position": {"x": x_m, "y": y_m, "z": 0.0}, "orientation": yaw_quaternion(yaw_rad)}


def pose_in_frame(time_ns: int, x_m: float, y_m: float, yaw_rad: float) -> dict[str, Any]:
    return {"timestamp": stamp(time_ns), "frame_id": WORLD_FRAME, "pose": pose(x_m, y_m, yaw_rad)}


def frame_transform(time_ns: int, child: str, x_m: float, y_m: float,
                    yaw_rad: float) -> dict[str, Any]:
    return {"timestamp": stamp(time_ns), "parent_frame_id": WORLD_FRAME,
            "child_frame_id": child, "translation": {"x": x_m, "y": y_m, "z": 0.0},
            "rotation": yaw_quaternion(yaw_rad)}


def line_entity(time_ns: int, name: str, points: Iterable[tuple[float, float]]) -> dict[str, Any]:
    """A SceneEntity ``path/<name>``: one line strip in ``world``, kept until replaced."""
    r, g, b, a = PATHS[name][0]
    line = {"type": 0, "pose": pose(0.0, 0.0, 0.0), "thickness": PATH_THICKNESS_M,
            "scale_invariant": False, "points": [{"x": x, "y": y, "z": 0.0} for x, y in points],
            "color": {"r": r, "g": g, "b": b, "a": a}, "colors": [], "indices": []}
    return {"timestamp": stamp(time_ns), "frame_id": WORLD_FRAME, "id": f"path/{name}",
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False,
            "metadata": [{"key": "source", "value": PATHS[name][1]}],
            "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [line],
            "triangles": [], "texts": [], "models": []}


def scene_update(time_ns: int, paths: dict[str, list[tuple[float, float]]]) -> dict[str, Any]:
    """A SceneUpdate with one line entity per non-empty path."""
    return {"deletions": [], "entities": [line_entity(time_ns, name, points)
                                          for name, points in paths.items() if points]}


def _finite(*values: Any) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
               for v in values)


def planar_pose(topic: str, payload: dict[str, Any]) -> tuple[float, float, float] | None:
    """(x, y, ψ) a payload of ``topic`` puts on the 3D panel, else None."""
    x: Any  # the payload's JSON values: checked finite below
    y: Any
    yaw: Any
    vx: Any
    vy: Any
    if topic in ("state", "car/truth"):
        x, y, yaw = payload.get("x_m"), payload.get("y_m"), payload.get("psi_rad")
    elif topic == "controller/reference":
        x, y = payload.get("x_d_m"), payload.get("y_d_m")
        vx, vy = payload.get("vx_d_mps"), payload.get("vy_d_mps")
        if not _finite(vx, vy):
            return None
        yaw = math.atan2(vy, vx)  # 0 at a standstill reference
    else:
        return None
    if not _finite(x, y, yaw):
        return None
    return float(x), float(y), float(yaw)


_POSE_TOPIC = {"state": "pose/estimate", "car/truth": "pose/truth",
               "controller/reference": "pose/reference"}
PATH_OF_TOPIC = {source: name for name, (_, source) in PATHS.items()}


def derive(topic: str, payload: dict[str, Any], time_ns: int) -> list[tuple[str, dict[str, Any]]]:
    """The per-sample 3D messages one payload makes: ``(topic, payload)``."""
    planar = planar_pose(topic, payload)
    if planar is None:
        return []
    out = [(_POSE_TOPIC[topic], pose_in_frame(time_ns, *planar))]
    if topic == "state":
        out.insert(0, ("tf", frame_transform(time_ns, VEHICLE_FRAME, *planar)))
    return out


def thinned(points: list[tuple[float, float]], limit: int = MAX_FILE_PATH_POINTS
            ) -> list[tuple[float, float]]:
    """Every k-th point (k = ceil(n / limit)) and the last one: at most limit + 1."""
    if len(points) <= limit:
        return list(points)
    stride = -(-len(points) // limit)
    kept = points[::stride]
    if (len(points) - 1) % stride:
        kept.append(points[-1])
    return kept


def path_scene(time_ns: int, paths: dict[str, list[tuple[float, float]]]) -> dict[str, Any]:
    """The file's one ``scene`` message: every path whole (thinned)."""
    return scene_update(time_ns, {name: thinned(points) for name, points in paths.items()})


class LiveTrails:
    """The live view's paths of one vehicle: the latest ``LIVE_TRAIL_POINTS``
    points of each (one per ``LIVE_TRAIL_STEP_S`` of the payload's own time),
    and a ``scene`` update when one changed and ``LIVE_SCENE_PERIOD_S`` of wall
    time passed since the last."""

    def __init__(self, points: int = LIVE_TRAIL_POINTS, step_s: float = LIVE_TRAIL_STEP_S,
                 period_s: float = LIVE_SCENE_PERIOD_S) -> None:
        self.step_s = step_s
        self.period_ns = int(period_s * 1e9)
        self.trails: dict[str, collections.deque[tuple[float, float]]] = {
            name: collections.deque(maxlen=points) for name in PATHS}
        self._last_t: dict[str, float] = {}
        self._last_sent_ns: int | None = None
        self._changed = False

    def add(self, topic: str, payload: dict[str, Any], now_ns: int) -> dict[str, Any] | None:
        """Take a payload; returns the ``scene`` payload to send now, or None."""
        name = PATH_OF_TOPIC.get(topic)
        planar = planar_pose(topic, payload) if name is not None else None
        t: Any = payload.get("t_s", payload.get("bus_time_s"))  # JSON: checked finite
        if name is not None and planar is not None and _finite(t):
            last = self._last_t.get(name)
            if last is not None and t < last:  # time going back: a new run, a new trail
                self.trails[name].clear()
                last = None
            # the tolerance absorbs the round-off of times made as k * sample period
            if last is None or t >= last + self.step_s * (1 - 1e-6):
                self.trails[name].append(planar[:2])
                self._last_t[name] = float(t)
                self._changed = True
        return self.pending(now_ns)

    def pending(self, now_ns: int) -> dict[str, Any] | None:
        """The ``scene`` payload to send now (a trail changed and the period
        passed), else None; the server also asks on its own timer, so the end of
        a run that stops within a period is sent too."""
        if self._changed and (self._last_sent_ns is None
                              or now_ns - self._last_sent_ns >= self.period_ns):
            self._last_sent_ns = now_ns
            self._changed = False
            return scene_update(now_ns, {n: list(trail) for n, trail in self.trails.items()})
        return None
