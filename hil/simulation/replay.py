"""A HIL run explained by the offline closed loop fed the plant's own record.

The one part of a HIL run that depends on timing is when each command
reached the actuator. The plant emulator records that instant for every
command it applied (``plant_applied.csv``, on its 1 ms grid). Fed that record
as the link (:class:`hil.simulation.link.ReplayedLinkParams`), the offline loop
integrates model (5) with exactly the plant's inputs, so:

* every state sample the controller decoded (``samples.csv``) must be model
  (5)'s state at that sample *as the DBC carries it*: rounded to the signal's
  LSB and saturated to its range, as the plant's sensor saturates
  (``Codec.saturate``) and :func:`hil.common.quantise.quantise_measurement`
  models; bit for bit, since both sides round the same doubles;
* the law then sees the same inputs, so its outputs and its trigger decisions
  must be the controller process's, sample for sample.

:func:`replay_run` computes both sides; :class:`ReplayCheck` lists what
differs (nothing, for a run whose nodes did what they record). Used by the
hil tier on SocketCAN runs and by the fast tier on embedded runs with faults.

Sample 0 of the controller is the plant's state instant P0. The run folder
does not name it; it is found from the record: each command answers a sample
(``triggers.csv``: sample time t) and was applied at plant time a >= P0 + t,
and the fastest command of a run takes less than one sample period, so P0 is
the sample-period floor of min(a - t) (:func:`applied_commands`).
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from controller_app.law.types import Measurement
from hil.common.runfolder import APPLIED, TRIGGERS, load_samples, load_triggers
from hil.simulation.link import COMMANDS

STATE_COLUMNS = Measurement._fields  # x, y, ψ, u, v, r: samples.csv's state columns
COMMAND_INDEX = {name: index for index, name in enumerate(COMMANDS)}


class AppliedCommand(NamedTuple):
    sample_t_s: float  # scenario time of the sample the command answers [s]
    applied_s: float  # plant time the plant applied it from [s]
    command: str  # "traction" | "steering"
    value: float  # T [N] or δ [rad]


def _sample_period_s() -> float:
    """The state messages' cycle time in the DBC [s]."""
    from hil.common.codec import Codec

    codec = Codec()
    name = codec.messages_of_class("state")[0]
    cycle_s = codec.cycle_time_s(name)
    if cycle_s is None:
        raise ValueError(f"{name} has no cycle time in the DBC")
    return cycle_s


def applied_commands(run_dir: Path, sample_period_s: float | None = None
                     ) -> tuple[list[AppliedCommand], float]:
    """Every command the plant applied, paired with the sample it answers
    (in order per command, by value: a sent command the plant did not apply,
    e.g. after its stop, is skipped), and the plant time of sample 0
    (``sample_period_s``: the DBC's state cycle time unless given)."""
    if sample_period_s is None:
        sample_period_s = _sample_period_s()
    sent = [(r["command"], r["value"], r["t_s"]) for r in load_triggers(run_dir)]
    with open(run_dir / APPLIED, newline="") as handle:
        applied = [(r["command"], float(r["value"]), float(r["t_s"]))
                   for r in csv.DictReader(handle) if r["command"] in COMMAND_INDEX]
    pairs: list[AppliedCommand] = []
    for command in COMMAND_INDEX:
        queue = [(value, t) for c, value, t in sent if c == command]
        i = 0
        for c, value, at in applied:
            if c != command:
                continue
            while i < len(queue) and queue[i][0] != value:
                i += 1
            if i == len(queue):
                raise ValueError(f"{run_dir / APPLIED}: {command} = {value} applied at {at} s "
                                 f"was never sent ({run_dir / TRIGGERS})")
            pairs.append(AppliedCommand(queue[i][1], at, command, value))
            i += 1
    if not pairs:
        raise ValueError(f"{run_dir / APPLIED}: the plant applied no command")
    origin = math.floor(min(p.applied_s - p.sample_t_s for p in pairs) / sample_period_s
                        + 1e-9) * sample_period_s
    return pairs, origin


def command_delays(run_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """(sample times, delays) of the applied commands in sample-time order: each
    command's delay after the state instant of the sample it answers
    (a - t - P0) [s of plant time]."""
    pairs, origin = applied_commands(run_dir)
    gaps = sorted((p.sample_t_s, p.applied_s - p.sample_t_s - origin) for p in pairs)
    return np.array([t for t, _ in gaps]), np.array([g for _, g in gaps])


@dataclass(frozen=True)
class ReplayCheck:
    commands: int  # commands replayed
    origin_s: float  # plant time of sample 0 [s]
    result: Any  # hil.simulation.simulator.SimulationResult of the replay
    decoded: np.ndarray  # (n, 6) the states the controller decoded
    expected: np.ndarray  # (n, 6) model (5)'s states as the DBC carries them
    samples: dict[str, np.ndarray]  # samples.csv of the run, column -> values

    def mismatches(self) -> dict[str, Any]:
        """What differs between the run and the replay, each with its first
        sample: {} when the run is the replay."""
        found: dict[str, Any] = {}
        if self.decoded.shape != self.expected.shape:
            return {"samples": (self.decoded.shape[0], self.expected.shape[0])}
        differs = (self.decoded != self.expected).any(axis=1)
        if differs.any():
            k = int(np.argmax(differs))
            found["state"] = {"sample": k, "t_s": float(self.samples["t_s"][k]),
                              "decoded": dict(zip(STATE_COLUMNS, self.decoded[k].tolist())),
                              "model": dict(zip(STATE_COLUMNS, self.expected[k].tolist()))}
        result = self.result
        # (what, the run's column, the replay's values); NaN differs from NaN
        pairs = [(flag, self.samples[flag] == 1.0, np.asarray(offline, dtype=bool))
                 for flag, offline in (("traction_sent", result.traction_sent),
                                       ("steering_sent", result.steering_sent))]
        pairs += [(column, self.samples["internal." + column],
                   np.asarray(result.internals[column], dtype=float))
                  for column in ("traction_law_n", "steering_law_rad")]
        for what, run, replay in pairs:
            differs = run != replay
            if differs.any():
                k = int(np.argmax(differs))
                found[what] = {"sample": k, "run": run[k].item(), "replay": replay[k].item()}
        return found

    def max_error_lsb(self) -> dict[str, float]:
        """Largest |decoded - unrounded model (5) state| per signal, in LSBs of the
        DBC (0.5 at most where nothing saturated)."""
        from hil.common import quantise as q

        lsb = q.resolution()
        return {c: float(np.abs(self.decoded[:, i] - self.result.state[:, i]).max() / lsb[c])
                for i, c in enumerate(STATE_COLUMNS)}


def replay_run(run_dir: Path, scenario: Any, controller: str = "et-acc",
               duration_s: float | None = None) -> ReplayCheck:
    """The offline loop (through the DBC's rounding) with the run's application
    record as its link; ``scenario`` a :class:`controller_app.law.reference.Scenario`."""
    from controller_app.law import make_controller
    from hil.common import quantise as q
    from hil.simulation.link import ReplayedLinkParams
    from hil.simulation.simulator import Quantiser, simulate

    run_dir = Path(run_dir)
    pairs, origin = applied_commands(run_dir)
    # in time order; the record's order kept among commands applied together
    replay = tuple(sorted(((p.applied_s - origin, COMMAND_INDEX[p.command], p.value)
                           for p in pairs), key=lambda r: r[0]))
    result = simulate(make_controller(controller), scenario, plant_dt_s=0.001,
                      duration_s=scenario.duration_s if duration_s is None else duration_s,
                      quantise=Quantiser(q.quantise_measurement, q.quantise_commands),
                      link=ReplayedLinkParams(applied=replay))
    samples = load_samples(run_dir)
    decoded = np.column_stack([samples[c] for c in STATE_COLUMNS])
    expected = np.array([tuple(q.quantise_measurement(Measurement(*s))) for s in result.state]
                        ).reshape(-1, 6)
    return ReplayCheck(len(replay), origin, result, decoded, expected, samples)
