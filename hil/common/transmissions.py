"""What a command transmission is: the one definition behind every TST figure.

The paper's TST (Table 3, "total sampling/transmission times") counts the
instants at which the event-triggered law sent a new command. On our bus a
command message carries more than those:

* ``trigger`` -- a transmission the law triggered (or, time-triggered, one
  per 10 ms sample). **TST counts these and only these** (metrics.json
  ``tst_t``/``tst_delta``, busload.md's Table 3, the inter-event figure, the
  MCAP's trigger events and the run's closing table).
* ``neutral`` -- the *stop frame*: the controller's last command of its stop
  sequence (T = 0 N at the end of a run, on Ctrl-C or after a fault). One per
  run on the traction message, none on steering (δ stays held).
* ``arming`` -- a held value re-sent while the plant's status still says
  ``arming`` (a lost first frame must not stall the handshake).

The bus carries all three (``command frames = TST + stop + arming``); the bits
of every frame count in the bus load. The time-triggered baseline sends
:func:`time_triggered_tst` frames (one per sample of the run's duration) plus
its own stop frame.

``triggers.csv`` (one row per command frame the controller sent, with its
``kind``) is where the split is read from; a bare bus log without it can
only count frames (:class:`CommandTransmissions` is then not available).
"""
from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

COMMANDS = ("traction", "steering")
TRIGGER = "trigger"  # counted in TST
STOP = "neutral"  # the stop sequence's neutral command (the "stop frame")
ARMING = "arming"  # re-sent during the plant's arming handshake
KINDS = (TRIGGER, STOP, ARMING)
# Ts: a time-triggered command sends once per controller sample [s]; the DBC's
# state cycle and the law's SAMPLE_S, copied because a bus-load report must
# come out without a loadable DBC (tests/unit/test_dbc_facts.py keeps all three equal)
SAMPLE_PERIOD_S = 0.01


def time_triggered_tst(duration_s: float, sample_period_s: float = SAMPLE_PERIOD_S) -> int:
    """TST of a time-triggered command over a run of ``duration_s``: one
    transmission per sample, samples at 0, Ts, ..., < duration (50 s -> 5000)."""
    if not (math.isfinite(duration_s) and duration_s >= 0):
        raise ValueError(f"duration must be finite seconds >= 0, got {duration_s!r}")
    return int(round(duration_s / sample_period_s))


def saving(event: float, periodic: float) -> float | None:
    """Relative change of ``event`` against ``periodic`` (-0.916 = 91.6 % fewer);
    None when the baseline is 0."""
    return None if not periodic else (event - periodic) / periodic


@dataclass(frozen=True)
class CommandTransmissions:
    """The command frames of one run, split by kind (see the module docstring)."""

    counts: Mapping[str, Mapping[str, int]]  # command -> kind -> frames
    trigger_times_s: Mapping[str, np.ndarray] = field(repr=False)  # command -> TST instants [s]

    def tst(self, command: str) -> int:
        return self.counts[command][TRIGGER]

    def stop_frames(self, command: str) -> int:
        return self.counts[command][STOP]

    def arming_frames(self, command: str) -> int:
        return self.counts[command][ARMING]

    def frames(self, command: str) -> int:
        """Every command frame the controller sent on ``command`` (what the bus carries)."""
        return sum(self.counts[command].values())

    def inter_event_s(self, command: str) -> np.ndarray:
        return np.diff(self.trigger_times_s[command])

    def to_json(self) -> dict[str, Any]:
        return {command: {"tst": self.tst(command), "stop_frames": self.stop_frames(command),
                          "arming_frames": self.arming_frames(command),
                          "frames": self.frames(command)} for command in COMMANDS}

    @classmethod
    def from_rows(cls, rows: Iterable[Mapping[str, Any]]) -> CommandTransmissions:
        """From ``triggers.csv`` rows (``t_s``, ``command``, ``kind``); an
        unknown command or kind raises ValueError."""
        counts = {command: dict.fromkeys(KINDS, 0) for command in COMMANDS}
        times: dict[str, list[float]] = {command: [] for command in COMMANDS}
        for index, row in enumerate(rows):
            command, kind = row.get("command"), row.get("kind") or TRIGGER
            if command not in counts or kind not in KINDS:
                raise ValueError(f"row {index + 1}: command {command!r} / kind {kind!r} is not "
                                 f"one of {COMMANDS} / {KINDS}")
            counts[command][kind] += 1
            if kind == TRIGGER:
                times[command].append(float(row["t_s"]))
        return cls(counts, {command: np.sort(np.asarray(times[command], dtype=float))
                            for command in COMMANDS})

    @classmethod
    def from_samples(cls, t_s: np.ndarray, traction_sent: np.ndarray,
                     steering_sent: np.ndarray) -> CommandTransmissions:
        """From a closed loop's samples and their sent flags (``hil sim``: no bus,
        so no stop or arming frames)."""
        t = np.asarray(t_s, dtype=float)
        times = {"traction": t[np.asarray(traction_sent).astype(bool)],
                 "steering": t[np.asarray(steering_sent).astype(bool)]}
        counts = {command: {TRIGGER: int(times[command].size), STOP: 0, ARMING: 0}
                  for command in COMMANDS}
        return cls(counts, times)


def read_transmissions(path: str | Path) -> CommandTransmissions:
    """``triggers.csv`` of a run folder (or the folder itself)."""
    path = Path(path)
    if path.is_dir():
        path = path / "triggers.csv"
    with open(path, newline="") as handle:
        try:
            return CommandTransmissions.from_rows(csv.DictReader(handle))
        except (KeyError, ValueError) as exc:
            raise ValueError(f"{path}: {exc}") from None


def plot_inter_event(series: Iterable[tuple[str, Mapping[str, np.ndarray]]], path: str | Path,
                     what: str = "TST: the law's triggers", origin_s: float = 0.0,
                     time_label: str = "t [s]") -> Path:
    """The one inter-event figure (the paper's Figures 5 and 12): per command the
    inter-event times over time (left) and their histogram (right), one colour
    per series. ``series``: (label, command -> sorted instants [s]); ``what``
    says which instants they are (the run folder's: TST; a bare bus log's: its
    command frames)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hil.common.decimate import dot_cells, save_figure, stem_columns

    series = list(series)
    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), constrained_layout=True)
    gaps = [np.diff(np.asarray(times[c], dtype=float)) for _, times in series for c in COMMANDS]
    longest = max([float(dt.max()) for dt in gaps if dt.size] + [SAMPLE_PERIOD_S * 2])
    bins = np.geomspace(SAMPLE_PERIOD_S / 2, longest * 1.5, 40)
    for row, (command, symbol) in enumerate((("traction", "T"), ("steering", "δ"))):
        ax_t, ax_h = axes[row]
        # later series (a periodic baseline) drawn first, so the first stays in front
        for k, (label, times_by_command) in reversed(list(enumerate(series))):
            times = np.asarray(times_by_command[command], dtype=float)
            dt = np.diff(times)
            if dt.size == 0:
                continue
            # what shows of a long run's many: the tallest stem of each column, a dot a cell
            stems = stem_columns(times[1:] - origin_s, dt)
            ax_t.vlines(stems[0], 0, stems[1], color=f"C{k}", lw=0.8,
                        label=f"{label}: {times.size} events, max {dt.max():.2f} s")
            ax_t.plot(*dot_cells(times[1:] - origin_s, dt), ".", color=f"C{k}", ms=2.5)
            ax_h.hist(dt, bins=bins, histtype="step", lw=1.5, color=f"C{k}", log=True,
                      label=f"{label} ({dt.size} intervals)")
        ax_t.axhline(SAMPLE_PERIOD_S, color="k", ls=":", lw=0.8)
        ax_h.axvline(SAMPLE_PERIOD_S, color="k", ls=":", lw=0.8,
                     label=f"time-triggered {SAMPLE_PERIOD_S * 1000:.0f} ms")
        ax_t.set_title(f"inter-event times of {symbol} ({what})")
        ax_t.set_xlabel(time_label)
        ax_t.set_ylabel("inter-event time [s]")
        ax_h.set_xscale("log")
        ax_h.set_title(f"histogram of {symbol} inter-event times")
        ax_h.set_xlabel("inter-event time [s] (log scale)")
        ax_h.set_ylabel("count (log scale)")
        for ax in (ax_t, ax_h):
            ax.grid(alpha=0.3)
            handles, labels = ax.get_legend_handles_labels()
            if handles:  # the series in the order given (they were drawn last first)
                order = [*range(len(series) - 1, -1, -1)][:len(handles)]
                order += [k for k in range(len(handles)) if k not in order]
                ax.legend([handles[k] for k in order], [labels[k] for k in order],
                          fontsize=8, loc="upper right")
    path = Path(path)
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path
