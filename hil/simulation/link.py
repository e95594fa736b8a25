"""What the bus does to the command frames on their way to the actuator, as a
pure, seeded model for the offline closed loop (``simulate(..., link=...)``).

Every transmitted command (a T or a δ event of the controller, one frame
each) is either lost, with probability ``drop_rate``, or delivered
``delay_s + jitter_s·u`` after its sample instant, u uniform in [0, 1); or,
with :class:`MeasuredLinkParams` (``delay_samples_s``: a measured delay
distribution, e.g. of a HIL run), ``delay_s + delay_samples_s[floor(u·n)]``:
a bootstrap of the measurement; or, with ``delay_times_s`` as well, the
measured delays replayed in time (a frame sent at t gets the delay measured
at the latest time <= t: a stall at the start stays at the start). The
actuator applies a delivered value from the first plant sub-step that
starts at or after its arrival, and holds it (zero-order hold of what it
received) until the next delivered frame of the same command; a lost frame
leaves the previous value in force. Before the first delivery the actuator
holds 0 (the plant emulator's start). Frames of one command never overtake
each other (one CAN ID leaves a node's transmit queue in order): a frame
arriving before the previous one of the same command is applied together
with it, and the later value wins. Or, with :class:`ReplayedLinkParams`, no
model at all: the arrivals a HIL run's plant recorded, applied again at the
same instants (what the law sends in the replay is not transmitted).

Random draws, so that a run is reproducible and one command's traffic does
not change the other's losses: command c (0 = traction, 1 = steering) has
its own stream ``numpy.random.default_rng([seed, c])``; its i-th frame uses
the i-th pair (u_drop, u_jitter) of that stream's ``random((n, 2))``
(u_drop < drop_rate: lost). Both numbers are drawn for every frame, lost or
not, so the jitter of frame i does not depend on earlier losses.

Timing on the plant's grid: a frame sent at sample k arrives at global
sub-step g = k·S + ceil(d/dt_plant) (S sub-steps per sample; a delay within
1e-9 of a whole number of sub-steps counts as that number), so delay 0
applies the value for the whole sample, exactly as without a link.

Pure: no can, zenoh or clock imports; state explicit in :class:`CommandLink`.
"""
from __future__ import annotations

import bisect
import itertools
import math
import re
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

COMMANDS = ("traction", "steering")  # command index -> name
_DRAW_BLOCK = 256  # frames per block of random draws (the stream is the same for any block)


@dataclass(frozen=True)
class LinkParams:
    delay_s: float = 0.0  # transport delay of every command frame [s]
    jitter_s: float = 0.0  # extra delay, uniform in [0, jitter_s) per frame [s]
    drop_rate: float = 0.0  # probability that a command frame is lost [-], in [0, 1)
    seed: int = 0  # seed of the link's random draws

    def __post_init__(self) -> None:
        for name in ("delay_s", "jitter_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"LinkParams.{name} must be a finite number >= 0 s, got {value!r}")
        rate = self.drop_rate
        if isinstance(rate, bool) or not isinstance(rate, (int, float)) \
                or not (math.isfinite(rate) and 0.0 <= rate < 1.0):
            raise ValueError(f"LinkParams.drop_rate must be in [0, 1), got {rate!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"LinkParams.seed must be an int >= 0, got {self.seed!r}")

    @property
    def ideal(self) -> bool:
        """No delay, no jitter, no loss: the loop is the same as without a link."""
        return self.delay_s == 0.0 and self.jitter_s == 0.0 and self.drop_rate == 0.0 \
            and not any(getattr(self, "delay_samples_s", ()))


@dataclass(frozen=True)
class MeasuredLinkParams(LinkParams):
    """The link with each frame's extra delay drawn from measured delays (a
    bootstrap) instead of the uniform jitter."""

    delay_samples_s: tuple[float, ...] = ()  # measured delays [s], drawn with equal weight
    # when given (one per delay, non-decreasing): the delays are replayed in time
    # instead of drawn, a frame sent at sample time t gets the delay measured for
    # the latest time <= t (the first one before it) [s]
    delay_times_s: tuple[float, ...] = ()
    # the plant emulator's start (a HIL run to be explained): nothing is applied
    # and the vehicle is held at rest until both commands have arrived once
    # (its arming: a fresh value per command), instead of each value from its arrival
    plant_arming: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        times = self.delay_times_s
        if times and (not isinstance(times, tuple) or len(times) != len(self.delay_samples_s)
                      or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                 and math.isfinite(v) for v in times)
                      or any(b < a for a, b in itertools.pairwise(times))):
            raise ValueError("MeasuredLinkParams.delay_times_s must be a non-decreasing tuple of "
                             "finite times, one per delay sample")
        samples = self.delay_samples_s
        if not isinstance(samples, tuple) or not samples or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool)
                and math.isfinite(v) and v >= 0.0 for v in samples):
            raise ValueError("MeasuredLinkParams.delay_samples_s must be a non-empty tuple of "
                             f"finite numbers >= 0 s, got {samples!r}"[:200])
        if self.jitter_s:
            raise ValueError("MeasuredLinkParams: the measured delays replace jitter_s; give "
                             "jitter_s = 0")


@dataclass(frozen=True)
class ReplayedLinkParams(LinkParams):
    """The commands a HIL run's plant applied, applied again at the same
    instants, whatever the law computes now: the offline plant gets exactly the
    emulator's inputs (an open-loop replay of the link). With the HIL run's
    application record (``plant_applied.csv``, re-timed to the first sample),
    the offline trajectory, and so the law's inputs and outputs, must be the
    HIL run's, sample for sample: what is left between the two is the link's
    timing only."""

    # (t [s] after the first sample, command index (0 = T, 1 = δ), value [N or rad]),
    # in time order; applied from the first plant sub-step at or after t
    applied: tuple[tuple[float, int, float], ...] = ()
    plant_arming: bool = True  # the emulator's arming (see MeasuredLinkParams)

    def __post_init__(self) -> None:
        super().__post_init__()
        rows = self.applied
        if not isinstance(rows, tuple) or not rows or not all(
                isinstance(r, tuple) and len(r) == 3 and r[1] in (0, 1)
                and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                        and math.isfinite(v) for v in (r[0], r[2])) and r[0] >= 0.0
                for r in rows) or any(b[0] < a[0] for a, b in itertools.pairwise(rows)):
            raise ValueError("ReplayedLinkParams.applied must be a non-empty tuple of (t >= 0 s, "
                             "command 0|1, finite value) in time order")
        if not self.ideal:
            raise ValueError("ReplayedLinkParams replays the applied instants: give no delay, "
                             "jitter or loss")


class LinkFrame(NamedTuple):
    command: int  # index into COMMANDS
    sent_k: int  # control sample of the transmission
    value: float  # T [N] or δ [rad] the frame carries
    arrival_substep: int  # global plant sub-step from which it is applied; -1 = lost

    @property
    def dropped(self) -> bool:
        return self.arrival_substep < 0


class CommandLink:
    """The link's state over one run: pending frames, the actuator's held
    values, the random streams. :meth:`sample` is called once per control
    sample, in order, with the controller's output."""

    def __init__(self, params: LinkParams, plant_dt_s: float, substeps_per_sample: int) -> None:
        if not (plant_dt_s > 0.0 and substeps_per_sample >= 1):
            raise ValueError("plant_dt_s must be > 0 and substeps_per_sample >= 1")
        self.params = params
        self.plant_dt_s = float(plant_dt_s)
        self.substeps = int(substeps_per_sample)
        self.reset()

    def reset(self) -> None:
        self.held = [0.0, 0.0]  # what the actuator applies (T [N], δ [rad])
        self.frames: list[LinkFrame] = []  # every transmitted frame, in send order
        self._pending: tuple[deque, deque] = (deque(), deque())  # (g, value) per command
        self._last_arrival = [-1, -1]
        self._rngs = [np.random.default_rng([self.params.seed, c]) for c in range(len(COMMANDS))]
        self._draws: list[np.ndarray] = [np.empty((0, 2)), np.empty((0, 2))]
        self._next_draw = [0, 0]
        self._delivered = [False, False]
        # the first sub-step with both commands delivered (plant_arming: nothing is
        # applied before it); None: not yet
        self.armed_substep: int | None = None if getattr(self.params, "plant_arming", False) \
            else 0
        applied = getattr(self.params, "applied", ())
        self.replaying = bool(applied)
        for t_s, command, value in applied:
            self._pending[command].append((self.arrival_offset_substeps(t_s), float(value)))

    def _draw(self, command: int) -> tuple[float, float]:
        i = self._next_draw[command]
        block = self._draws[command]
        if i >= block.shape[0]:
            block = self._draws[command] = self._rngs[command].random((_DRAW_BLOCK, 2))
            i = 0
        self._next_draw[command] = i + 1
        return float(block[i, 0]), float(block[i, 1])

    def arrival_offset_substeps(self, delay_s: float) -> int:
        """Sub-steps after the sample start from which a frame delayed by
        ``delay_s`` is applied: ceil(delay/dt), whole numbers within 1e-9."""
        return max(0, math.ceil(delay_s / self.plant_dt_s - 1e-9))

    def _send(self, command: int, k: int, value: float) -> None:
        if self.replaying:  # the recorded applications stand for the frames
            return
        p = self.params
        u_drop, u_jitter = self._draw(command)
        if u_drop < p.drop_rate:
            self.frames.append(LinkFrame(command, k, value, -1))
            return
        samples = getattr(p, "delay_samples_s", ())
        times = getattr(p, "delay_times_s", ())
        if times:  # replayed: the delay measured at this sample's time
            at = bisect.bisect_right(times, k * self.substeps * self.plant_dt_s + 1e-9) - 1
            extra = samples[max(at, 0)]
        elif samples:
            extra = samples[min(int(u_jitter * len(samples)), len(samples) - 1)]
        else:
            extra = p.jitter_s * u_jitter
        g = k * self.substeps + self.arrival_offset_substeps(p.delay_s + extra)
        g = max(g, self._last_arrival[command])  # no overtaking within one command
        self._last_arrival[command] = g
        self._pending[command].append((g, value))
        self.frames.append(LinkFrame(command, k, value, g))

    def sample(self, k: int, traction_n: float, steering_rad: float, traction_sent: bool,
               steering_sent: bool) -> list[tuple[int, float, float]]:
        """Transmit this sample's commands and return the actuator's inputs over
        sample k as segments (n_substeps, T, δ) in time order, covering exactly
        the sample's sub-steps; the first segment holds the values at t_k."""
        if traction_sent:
            self._send(0, k, traction_n)
        if steering_sent:
            self._send(1, k, steering_rad)
        start = k * self.substeps
        end = start + self.substeps
        due: list[tuple[int, int, float]] = []  # (g, command, value) arriving in this sample
        for command, pending in enumerate(self._pending):
            while pending and pending[0][0] < end:
                g, value = pending.popleft()
                due.append((g, command, value))
        held = self.held
        if not due:
            return [(self.substeps, *self._applied())]
        due.sort(key=lambda e: e[0])  # stable: same-command order kept
        segments = []
        cursor = start
        for g, command, value in due:
            if g > cursor:
                segments.append((g - cursor, *self._applied()))
                cursor = g
            held[command] = value
            self._delivered[command] = True
            if self.armed_substep is None and all(self._delivered):
                self.armed_substep = g
        segments.append((end - cursor, *self._applied()))
        return segments

    def _applied(self) -> tuple[float, float]:
        """What the actuator applies now: the held values, or nothing before the
        plant's arming (``plant_arming``)."""
        return (self.held[0], self.held[1]) if self.armed_substep is not None else (0.0, 0.0)

    def counts(self) -> dict[str, int]:
        """Frames sent and lost per command over the run so far."""
        return frame_counts(self.frames)


def frame_counts(frames: list[LinkFrame]) -> dict[str, int]:
    """``traction_frames_sent``, ``traction_frames_dropped``, the same for steering."""
    out = {}
    for c, name in enumerate(COMMANDS):
        mine = [f for f in frames if f.command == c]
        out[f"{name}_frames_sent"] = len(mine)
        out[f"{name}_frames_dropped"] = sum(1 for f in mine if f.dropped)
    return out


_DURATION = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(s|ms|us|µs)?\s*$")
_UNIT_S = {None: 1.0, "s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6}


def parse_duration_s(text: str) -> float:
    """``"2ms"``, ``"0.002"``, ``"500us"``, ``"0.01 s"`` -> seconds (ValueError otherwise)."""
    match = _DURATION.match(str(text))
    if not match:
        raise ValueError(f"not a duration: {text!r} (e.g. 2ms, 500us, 0.002)")
    return float(match.group(1)) * _UNIT_S[match.group(2)]
