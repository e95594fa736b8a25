"""Offline bus-load analysis of any log python-can reads (candump .log, .asc, .blf, .mf4, ...).

Pipeline: ``read_log`` (``can.LogReader``) -> ``FrameTable`` (numpy columns)
-> ``analyse`` (vectorised frame lengths, windows, per ID / message class, inter-event
times) -> ``Analysis`` (``to_json()``).

Definitions (documented in docs/busload.md):

* duration: last minus first frame timestamp of the log, unless given
  explicitly (``duration_s``, CLI ``--duration``). With one frame, or all
  frames at one instant, the duration is 0 and every mean load is ``None``.
* mean load = bits / (bitrate * duration), a fraction (0.05 = 5 %).
* windows of length w start at the first frame's timestamp (``origin_s``):
  ``[t0 + k*w, t0 + (k+1)*w)`` (as the meter: within 1 µs before a boundary
  counts in the later window); peak load = max over windows of
  bits / (bitrate * w). The last window is usually partial and counted over
  its nominal length.
* error frames are counted (``error_frames``) and carry no bits; CAN FD
  frames are rejected with ``FrameLengthError`` (never counted wrong).
* TST (total sampling/transmission times, the paper's Table 3): the law's
  transmissions, defined once in :mod:`hil.common.transmissions`. With the
  run's ``triggers.csv`` (:attr:`Analysis.transmissions`, set for a run
  folder) the stop frame and arming re-sends are told apart from the TST;
  a bare log only has its command frames (``tst.definition`` says which).
"""
from __future__ import annotations

import io
import itertools
import logging
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hil.common.framelen import (
    EXTENDED_ID_MAX,
    FRAME_LENGTH_MODES,
    STANDARD_ID_MAX,
    FrameLengthError,
    frame_lengths_array,
)
from hil.common.transmissions import (
    COMMANDS,
    SAMPLE_PERIOD_S,
    CommandTransmissions,
    time_triggered_tst,
)

from .classes import MESSAGE_CLASSES, CachedClassifier, Classifier, id_key
from .logfile import candump_truncation, check_candump_complete, check_candump_head, iter_log
from .meter import BOUNDARY_EPS_S

logger = logging.getLogger(__name__)

# empty windows listed between two with frames, at most (longer silences are
# reported as timestamp jumps, not listed window by window)
MAX_GAP_WINDOWS = 1000
MAX_FILLED_PER_FRAME = 10  # empty windows listed, at most, per frame of the log
MAX_JUMPS_LISTED = 20  # timestamp jumps kept (the longest), besides their count
PAPER_TST = {"traction": 163, "steering": 357}  # paper Table 3, ET-ACC, 50 s
JSON_SCHEMA_VERSION = 3  # of busload.json / hil busload --json (see docs/busload.md)
PAPER_TIME_TRIGGERED_TST = 5000  # paper Table 3: 50 s / 0.01 s
_PAD = [bytes(8 - k) for k in range(9)]


@dataclass
class FrameTable:
    """Columns of N classical CAN frames (error frames already taken out)."""

    timestamp: np.ndarray  # float64 s
    arbitration_id: np.ndarray  # int64
    is_extended: np.ndarray  # bool
    is_remote: np.ndarray  # bool
    dlc: np.ndarray  # int64, 0..8
    data: np.ndarray  # uint8 (N, 8), zero padded past the DLC
    error_frames: int = 0
    source: str = ""
    interfaces: tuple = ()  # interface/channel names seen in the log (after filtering)

    def __len__(self) -> int:
        return int(self.timestamp.shape[0])

    @classmethod
    def from_messages(cls, messages: Iterable, source: str = "",
                      interface: str | None = None, first_index: int = 0,
                      warn_interfaces: bool = True) -> FrameTable:
        """Columns from ``can.Message`` objects; raises ``FrameLengthError`` on CAN FD.

        ``interface``: keep only frames whose ``msg.channel`` is this name;
        ``first_index``: the log's index of the first message (a block of a
        longer log: the errors name the frame of the log)."""
        ts: list[float] = []
        ids: list[int] = []
        ext: list[bool] = []
        rtr: list[bool] = []
        dlcs: list[int] = []
        buf = bytearray()
        errors = 0
        where = f"{source}: " if source else ""
        seen: set = set()
        for index, msg in enumerate(messages, start=first_index):
            if interface is not None and str(msg.channel) != interface:
                continue
            seen.add(msg.channel)
            if msg.is_error_frame:
                errors += 1
                continue
            data = msg.data
            if msg.is_fd or len(data) > 8 or msg.dlc > 8:
                raise FrameLengthError(
                    f"{where}frame {index} (t={msg.timestamp}, ID 0x{msg.arbitration_id:X}) "
                    "is CAN FD or longer than 8 bytes: only classical CAN is supported")
            if not msg.is_remote_frame and len(data) != msg.dlc:
                raise FrameLengthError(f"{where}frame {index}: data length {len(data)} "
                                       f"!= DLC {msg.dlc}")
            ts.append(msg.timestamp)
            ids.append(msg.arbitration_id)
            ext.append(msg.is_extended_id)
            rtr.append(msg.is_remote_frame)
            dlcs.append(msg.dlc)
            if msg.is_remote_frame:
                buf += _PAD[0]
            else:
                buf += data
                buf += _PAD[len(data)]
        table = cls(np.asarray(ts, dtype=np.float64), np.asarray(ids, dtype=np.int64),
                    np.asarray(ext, dtype=bool), np.asarray(rtr, dtype=bool),
                    np.asarray(dlcs, dtype=np.int64),
                    np.frombuffer(bytes(buf), dtype=np.uint8).reshape(-1, 8),
                    error_frames=errors, source=source,
                    interfaces=tuple(sorted(str(c) for c in seen if c is not None)))
        table.validate(warn_interfaces)
        return table

    def validate(self, warn_interfaces: bool = True) -> None:
        where = f"{self.source}: " if self.source else ""
        if not np.all(np.isfinite(self.timestamp)):
            raise FrameLengthError(f"{where}non-finite timestamp in the log")
        limit = np.where(self.is_extended, EXTENDED_ID_MAX, STANDARD_ID_MAX)
        bad = (self.arbitration_id < 0) | (self.arbitration_id > limit)
        if bad.any():
            i = int(np.argmax(bad))
            raise FrameLengthError(f"{where}frame {i}: ID 0x{int(self.arbitration_id[i]):X} "
                                   "out of range for its ID type")
        if warn_interfaces and len(self.interfaces) > 1:
            warn_several_interfaces(self.source, self.interfaces)


def warn_several_interfaces(source: str, interfaces: tuple) -> None:
    where = f"{source}: " if source else ""
    logger.warning("%sframes of several interfaces %s analysed as one bus; select one "
                   "with --log-channel", where, list(interfaces))


def read_log(path: str | Path, interface: str | None = None) -> FrameTable:
    """Read a log with ``can.LogReader`` (format from the file suffix).

    A cut log raises ``LogTruncatedError``, one that is not a log of its
    format (or damaged) ``LogFileError`` (both ``ValueError``s, see
    hil/busload/logfile.py)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"bus log not found: {path}")
    return FrameTable.from_messages(iter_log(path), source=str(path), interface=interface)


@dataclass
class WindowSeries:
    """Per-window totals for one window length."""

    window_s: float
    start_s: np.ndarray  # window start times
    frames: np.ndarray  # int64
    bits: np.ndarray  # int64
    class_frames: dict[str, np.ndarray]
    class_bits: dict[str, np.ndarray]

    def load(self, bitrate: float) -> np.ndarray:
        return self.bits / (bitrate * self.window_s)


@dataclass
class Analysis:
    bitrate: float
    mode: str
    duration_s: float
    duration_source: str  # "timestamps" | "explicit"
    first_s: float | None
    last_s: float | None
    frames: int
    bits: int
    error_frames: int
    by_id: dict[str, dict[str, Any]]
    by_class: dict[str, dict[str, Any]]
    windows: dict[float, WindowSeries]
    event_times: dict[str, np.ndarray] = field(repr=False)  # sorted timestamps per message class
    source: str = ""
    # what SecOC costs (hil.busload.secoc_cost); None: no SecOC frames in the log
    authentication: dict[str, Any] | None = None
    # silences not listed window by window (longer than MAX_GAP_WINDOWS of the
    # first window length, or beyond the budget of MAX_FILLED_PER_FRAME a frame)
    timestamp_jumps: list[dict[str, float]] = field(default_factory=list)  # the longest
    timestamp_jump_count: int = 0
    # a run folder's triggers.csv (TST apart from the stop frame and re-sends) and the
    # duration it ran (run.json); None for a bare log
    transmissions: CommandTransmissions | None = None
    run_duration_s: float | None = None
    # a streamed analysis's first frames of the IDs it was asked to keep (analyse_streamed)
    sample_frames: Any = field(default=None, repr=False)

    # ---------------------------------------------------------------- derived

    def load(self, bits: float) -> float | None:
        if self.duration_s <= 0:
            return None
        return bits / (self.bitrate * self.duration_s)

    def peak_load(self, window_s: float, message_class: str | None = None) -> float:
        series = self.windows[window_s]
        bits = series.bits if message_class is None else series.class_bits[message_class]
        if bits.size == 0:
            return 0.0
        return float(bits.max() / (self.bitrate * window_s))

    def with_run(self, transmissions: CommandTransmissions | None,
                 run_duration_s: float | None) -> Analysis:
        """This analysis told what its run sent (a run folder's triggers.csv) and
        how long it ran (run.json ``duration_s``)."""
        self.transmissions = transmissions
        self.run_duration_s = run_duration_s
        return self

    def tst(self, command: str) -> int:
        """TST of ``command``: the law's transmissions with the run's triggers.csv,
        else every frame of its message class in the log."""
        if self.transmissions is not None:
            return self.transmissions.tst(command)
        return int(self.by_class[command]["frames"])

    def command_instants(self, command: str) -> np.ndarray:
        """The TST instants (scenario time) with triggers.csv, else the frames'
        timestamps."""
        if self.transmissions is not None:
            return self.transmissions.trigger_times_s[command]
        return self.event_times[command]

    def interevent_s(self, message_class: str) -> np.ndarray:
        if self.transmissions is not None and message_class in COMMANDS:
            return self.transmissions.inter_event_s(message_class)
        return np.diff(self.event_times[message_class])

    def time_triggered_count(self) -> int:
        """TST of a time-triggered command in this run (one per 10 ms sample).

        With the run's duration (a run folder): :func:`time_triggered_tst` of it
        (50 s -> 5000). An explicit duration is the run length: round(d / Ts)
        samples. A duration from the timestamps spans first to last frame, one
        sample period fewer: round(d / Ts) + 1 samples.
        """
        if self.run_duration_s is not None:
            return time_triggered_tst(self.run_duration_s)
        samples = int(round(self.duration_s / SAMPLE_PERIOD_S))
        return samples + 1 if self.duration_source == "timestamps" and self.frames else samples

    def window_summaries(self, window_s: float) -> list[dict[str, Any]]:
        """The windows in the meter's summary format (without ``by_id``)."""
        series = self.windows[window_s]
        capacity = self.bitrate * window_s
        out = []
        for k in range(series.start_s.shape[0]):
            out.append({
                "window_s": window_s, "start_s": float(series.start_s[k]),
                "end_s": float(series.start_s[k] + window_s), "bitrate": self.bitrate,
                "mode": self.mode, "frames": int(series.frames[k]), "bits": int(series.bits[k]),
                "load": float(series.bits[k] / capacity),
                "by_class": {ch: {"frames": int(series.class_frames[ch][k]),
                                    "bits": int(series.class_bits[ch][k]),
                                    "load": float(series.class_bits[ch][k] / capacity)}
                               for ch in MESSAGE_CLASSES},
            })
        return out

    def to_json(self, include_windows: bool = True) -> dict[str, Any]:
        def stats(values: np.ndarray) -> dict[str, Any]:
            if values.size == 0:
                return {"count": 0, "min": None, "median": None, "mean": None, "max": None}
            return {"count": int(values.size), "min": float(values.min()),
                    "median": float(np.median(values)), "mean": float(values.mean()),
                    "max": float(values.max())}

        doc: dict[str, Any] = {
            # 2: "by_channel" became "by_class", an ID's "channel" its "class"
            "schema_version": JSON_SCHEMA_VERSION,
            "source": self.source,
            "bitrate": self.bitrate,
            "mode": self.mode,
            "duration_s": self.duration_s,
            "duration_source": self.duration_source,
            "first_timestamp_s": self.first_s,
            "last_timestamp_s": self.last_s,
            "total": {"frames": self.frames, "bits": self.bits, "load": self.load(self.bits),
                      "peak_load": {_wkey(w): self.peak_load(w) for w in self.windows}},
            "by_id": self.by_id,
            "by_class": self.by_class,
            "error_frames": self.error_frames,
            # 3: TST is the law's transmissions when the run's triggers.csv is known
            # ("definition"), the stop frame and re-sends apart; the run's duration
            "tst": {
                "definition": "law_triggers" if self.transmissions is not None
                else "bus_frames",
                "traction": self.tst("traction"),
                "steering": self.tst("steering"),
                "command_frames": {c: self.by_class[c]["frames"] for c in COMMANDS},
                "stop_frames": None if self.transmissions is None else
                {c: self.transmissions.stop_frames(c) for c in COMMANDS},
                "arming_frames": None if self.transmissions is None else
                {c: self.transmissions.arming_frames(c) for c in COMMANDS},
                "run_duration_s": self.run_duration_s,
                "time_triggered_same_duration": self.time_triggered_count(),
                "paper_et_acc": dict(PAPER_TST),
                "paper_time_triggered": PAPER_TIME_TRIGGERED_TST,
            },
            "interevent_s": {ch: stats(self.interevent_s(ch)) for ch in ("traction", "steering")},
        }
        doc["timestamp_jumps"] = {"count": self.timestamp_jump_count,
                                  "longest": list(self.timestamp_jumps)}
        if self.authentication is not None:
            auth = self.authentication
            doc["authentication"] = {**auth, "load": self.load(auth["total"]["secoc_bits"])}
        if include_windows:
            doc["windows"] = {
                _wkey(w): {"start_s": s.start_s.tolist(), "frames": s.frames.tolist(),
                           "bits": s.bits.tolist(), "load": s.load(self.bitrate).tolist()}
                for w, s in self.windows.items()}
        return doc


def _wkey(window_s: float) -> str:
    return f"{window_s:g}s"


def analyse(table: FrameTable, bitrate: float, mode: str = "exact",
            duration_s: float | None = None, windows: tuple[float, ...] = (0.1, 1.0),
            classify: Classifier | None = None, origin_s: float | None = None) -> Analysis:
    """Bus load of the frames in ``table`` at ``bitrate`` bit/s."""
    if not (bitrate > 0 and math.isfinite(bitrate)):
        raise ValueError(f"bitrate must be a positive number of bit/s, got {bitrate!r}")
    if mode not in FRAME_LENGTH_MODES:
        raise ValueError(f"unknown mode {mode!r}; choose one of "
                         f"{', '.join(FRAME_LENGTH_MODES)}")
    if duration_s is not None and not (duration_s > 0 and math.isfinite(duration_s)):
        raise ValueError(f"duration must be positive seconds, got {duration_s!r}")
    classifier = classify if isinstance(classify, CachedClassifier) else CachedClassifier(classify)
    n = len(table)
    bits = frame_lengths_array(table.arbitration_id, table.is_extended, table.is_remote,
                               table.dlc, table.data, mode)
    ts = table.timestamp
    first = float(ts.min()) if n else None
    last = float(ts.max()) if n else None
    duration, source = _log_duration(first, last, duration_s)

    # per ID
    id_codes = table.arbitration_id | (table.is_extended.astype(np.int64) << 32)
    unique_codes, id_index = np.unique(id_codes, return_inverse=True)
    id_frames = np.bincount(id_index, minlength=unique_codes.size)
    id_bits = np.bincount(id_index, weights=bits, minlength=unique_codes.size).astype(np.int64)
    id_class = []
    by_id: dict[str, dict[str, Any]] = {}
    for k, code in enumerate(unique_codes.tolist()):
        arb, ext = code & 0xFFFFFFFF, bool(code >> 32)
        message_class = classifier(arb, ext)
        id_class.append(MESSAGE_CLASSES.index(message_class))
        by_id[id_key(arb, ext)] = {"frames": int(id_frames[k]), "bits": int(id_bits[k]),
                                   "load": None, "class": message_class}
    class_index = (np.asarray(id_class, dtype=np.int64)[id_index] if n
                     else np.zeros(0, dtype=np.int64))

    # windows: the ones with frames, and the empty ones between them up to
    # MAX_GAP_WINDOWS in a row; a longer silence (a timestamp glitch: one frame
    # stamped 1e7 s in a 50 s log, a Unix-time log with one frame at 0) is not
    # listed window by window but reported (``timestamp_jumps``): the memory is
    # bounded by the frames, never by the log's time span
    origin = first if origin_s is None else float(origin_s)
    series: dict[float, WindowSeries] = {}
    jumps: list[dict[str, float]] = []
    for w in windows:
        if n:
            index = np.floor((ts - origin + BOUNDARY_EPS_S) / w).astype(np.int64)
            occupied, rel = np.unique(index, return_inverse=True)
            assert origin is not None  # n frames: first is the earliest of their stamps
            listed, unlisted = _fill_silences(occupied, n, origin, w)
            if listed.size != occupied.size:
                rel = np.searchsorted(listed, index)
            count = int(listed.size)
            starts = origin + listed * w
            if w == windows[0]:
                jumps += unlisted
        else:
            rel = np.zeros(0, dtype=np.int64)
            count = 0
            starts = np.zeros(0)
        frames_w = np.bincount(rel, minlength=count).astype(np.int64)
        bits_w = np.bincount(rel, weights=bits, minlength=count).astype(np.int64)
        # one bincount over (window, message_class) cells
        cell = rel * len(MESSAGE_CLASSES) + class_index
        cells = count * len(MESSAGE_CLASSES)
        cell_frames = np.bincount(cell, minlength=cells).reshape(count, len(MESSAGE_CLASSES))
        cell_bits = np.bincount(cell, weights=bits, minlength=cells).reshape(
            count, len(MESSAGE_CLASSES))
        ch_frames = {name: cell_frames[:, c].astype(np.int64)
                     for c, name in enumerate(MESSAGE_CLASSES)}
        ch_bits = {name: cell_bits[:, c].astype(np.int64) for c, name in enumerate(MESSAGE_CLASSES)}
        series[float(w)] = WindowSeries(float(w), starts, frames_w, bits_w, ch_frames, ch_bits)

    total_bits = int(bits.sum())
    analysis = Analysis(bitrate=bitrate, mode=mode, duration_s=duration,
                        duration_source=source, first_s=first, last_s=last, frames=n,
                        bits=total_bits, error_frames=table.error_frames, by_id=by_id,
                        by_class={}, windows=series, event_times={}, source=table.source)
    _record_jumps(analysis, jumps, table.source)
    for entry in by_id.values():
        entry["load"] = analysis.load(entry["bits"])
    for c, name in enumerate(MESSAGE_CLASSES):
        sel = class_index == c
        class_bits = int(bits[sel].sum())
        analysis.event_times[name] = np.sort(ts[sel])
        analysis.by_class[name] = {
            "frames": int(sel.sum()), "bits": class_bits, "load": analysis.load(class_bits),
            "share_of_traffic": (class_bits / total_bits) if total_bits else None,
            "peak_load": {_wkey(w): analysis.peak_load(w, name) for w in series},
        }
    if classify is None:  # the project's matrix: what its SecOC frames cost
        from .secoc_cost import authentication_cost

        analysis.authentication = authentication_cost(table, bits, mode)
    return analysis


def analyse_log(path: str | Path, bitrate: float, **kwargs: Any) -> Analysis:
    return analyse(read_log(path), bitrate, **kwargs)


def compare(event: Analysis, periodic: Analysis) -> dict[str, Any]:
    """Savings of ``event`` against ``periodic`` in frames and bits, total and per message_class.

    saved = periodic - event; fraction = saved / periodic (None if periodic is 0).
    Counts are compared as they are: both runs should cover the same scenario
    duration (the durations are reported next to them).
    """
    def saving(a: int, b: int) -> dict[str, Any]:
        return {"event": a, "periodic": b, "saved": b - a,
                "saved_fraction": ((b - a) / b) if b else None}

    out: dict[str, Any] = {
        "duration_s": {"event": event.duration_s, "periodic": periodic.duration_s},
        "total": {"frames": saving(event.frames, periodic.frames),
                  "bits": saving(event.bits, periodic.bits),
                  "load": {"event": event.load(event.bits),
                           "periodic": periodic.load(periodic.bits)}},
        "by_class": {},
    }
    for ch in MESSAGE_CLASSES:
        e, p = event.by_class[ch], periodic.by_class[ch]
        out["by_class"][ch] = {"frames": saving(e["frames"], p["frames"]),
                                 "bits": saving(e["bits"], p["bits"])}
    commands = [event.by_class[c]["bits"] for c in ("traction", "steering")]
    commands_p = [periodic.by_class[c]["bits"] for c in ("traction", "steering")]
    out["commands_bits"] = saving(sum(commands), sum(commands_p))
    out["tst"] = {c: saving(event.tst(c), periodic.tst(c)) for c in COMMANDS}
    return out


# ----------------------------------------------------------------------------- fast candump reader

_CAN_EFF_FLAG = 0x80000000
_CAN_RTR_FLAG = 0x40000000
_CAN_ERR_FLAG = 0x20000000


_NIBBLE = np.full(256, 16, dtype=np.uint8)  # ASCII -> hex digit value, 16 = not a hex digit
for _c in b"0123456789":
    _NIBBLE[_c] = _c - 48
for _c in b"ABCDEF":
    _NIBBLE[_c] = _c - 55
    _NIBBLE[_c + 32] = _c - 55


def _read_candump_vectorised(text: bytes, source: str) -> FrameTable | None:
    """The common case at numpy speed, straight from the file's bytes: every line
    ``(sec.frac) iface ID#HEXDATA``, optionally followed by python-can's
    direction flag `` R``/`` T``; one timestamp width and one interface name;
    data frames only (error frames allowed). Returns None if any line is
    anything else (remote, FD, comment, blank, other fields, malformed): the
    caller then parses line by line, with errors naming the line."""
    if not text:
        return None
    if not text.endswith(b"\n"):
        text += b"\n"
    buf = np.frombuffer(text + bytes(32), dtype=np.uint8)  # padding: gathers stay in bounds
    ends = np.flatnonzero(buf == 10)
    starts = np.empty_like(ends)
    starts[0] = 0
    starts[1:] = ends[:-1] + 1
    fe = ends.copy()  # end (exclusive) of the frame field
    fe -= buf[np.maximum(fe - 1, 0)] == 13  # CRLF
    last = buf[np.maximum(fe - 1, 0)]
    fe -= 2 * ((buf[np.maximum(fe - 2, 0)] == 32) & ((last == 82) | (last == 84)))
    first = text[:int(ends[0])]
    close = first.find(b")")
    space = first.find(b" ", close + 2)
    dot = first.find(b".")
    if first[:1] != b"(" or close < 3 or first[close + 1:close + 2] != b" " or space < 0 \
            or not 0 < dot < close - 1 or close - 1 > 18:  # 18 digits: int64 without overflow
        return None
    iface = np.frombuffer(first[close + 2:space], dtype=np.uint8)

    def column(offset):  # the byte at ``offset`` of every line (lines checked long enough)
        return buf[starts + offset]

    if np.any(fe - starts < space + 5):  # shorter than "(ts) iface ID#"
        return None
    if (np.any(column(0) != 40) or np.any(column(close) != 41) or np.any(column(dot) != 46)
            or np.any(column(close + 1) != 32) or np.any(column(space) != 32)):
        return None
    for k, char in enumerate(iface.tolist()):
        if np.any(column(close + 2 + k) != char):
            return None
    # digits as one (n, d) gather; the weighted sum is exact in float64 (all partial
    # sums are integers below 2**53)
    # rows of k consecutive bytes from each line's offset: a strided view, no index matrix
    def rows_at(offsets, k):
        return np.lib.stride_tricks.sliding_window_view(buf, k)[offsets]

    stamp = rows_at(starts + 1, close - 1)  # the digits and the dot
    digits = np.delete(stamp, dot - 1, axis=1) - np.uint8(48)  # wraps above 9
    if np.any(digits > 9):
        return None
    weights = 10.0 ** np.arange(digits.shape[1] - 1, -1, -1)
    scaled = digits @ weights
    if scaled.max() >= 2.0 ** 53:  # beyond exact doubles: let float() round it
        return None
    ts = scaled / float(10 ** (close - 1 - dot))  # exact int / 10^k: same double as float(text)
    # frame field "ID#HEX": 3-digit ID standard, 8-digit extended
    fs = starts + space + 1
    std = buf[fs + 3] == 35
    ext = ~std & (buf[fs + 8] == 35) & (fe - fs >= 9)
    if not np.all(std | ext):
        return None
    id_nibbles = _NIBBLE[rows_at(fs, 8)]
    if np.any(id_nibbles[:, :3] > 15) or np.any(ext[:, None] & (id_nibbles > 15)):
        return None
    id_std = (id_nibbles[:, :3] @ np.array([256.0, 16.0, 1.0])).astype(np.int64)
    id_ext = (id_nibbles @ 16.0 ** np.arange(7, -1, -1)).astype(np.int64)
    raw_ids = np.where(std, id_std, id_ext)
    start = fs + np.where(std, 4, 9)
    hex_len = fe - start
    if np.any(hex_len < 0) or np.any(hex_len % 2) or np.any(hex_len > 16):
        return None
    nbytes = hex_len // 2
    hex_nibbles = _NIBBLE[rows_at(start, 16)]
    in_field = np.arange(16)[None, :] < hex_len[:, None]
    if np.any(in_field & (hex_nibbles > 15)):
        return None
    data = np.where(in_field[:, 1::2], (hex_nibbles[:, 0::2] << 4) | hex_nibbles[:, 1::2],
                    0).astype(np.uint8)
    error = ext & ((raw_ids & _CAN_ERR_FLAG) != 0)
    errors = int(error.sum())
    if errors:
        keep = ~error
        ts, raw_ids, ext = ts[keep], raw_ids[keep], ext[keep]
        nbytes, data = nbytes[keep], data[keep]
    table = FrameTable(ts, raw_ids & EXTENDED_ID_MAX, ext, np.zeros(ts.size, dtype=bool),
                       nbytes, data, error_frames=errors, source=source,
                       interfaces=(iface.tobytes().decode("ascii", "replace"),))
    table.validate()
    return table


def read_candump_log(path: str | Path, interface: str | None = None) -> FrameTable:
    """Fast reader for candump ``-L`` logs (``(ts) iface ID#DATA``).

    Same result as ``FrameTable.from_messages(can.LogReader(path))`` (tested):
    3-digit IDs are standard, 8-digit extended; ``ID#R`` / ``ID#Rn`` remote;
    an ID with the error flag (0x20000000) is an error frame; ``ID##`` (CAN FD)
    raises ``FrameLengthError``. Blank and ``#`` comment lines are skipped; any
    other malformed line raises ``ValueError`` naming the line; a last line
    without its newline (the log was cut) raises ``LogTruncatedError``, a file
    whose first line is no candump line ``LogFileError``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"bus log not found: {path}")
    text = path.read_bytes()
    check_candump_head(text, path)
    truncated = candump_truncation(text, path)
    if truncated is not None:  # a cut last line would parse as a shorter frame
        raise truncated
    fast = _read_candump_vectorised(text, str(path))
    if fast is not None and (interface is None or fast.interfaces == (interface,)):
        return fast
    with path.open("r", encoding="ascii", errors="replace") as handle:
        return _parse_candump_lines(handle, path, interface)


def _parse_candump_lines(lines: Iterable[str], path: Path, interface: str | None,
                         first_lineno: int = 1, warn_interfaces: bool = True) -> FrameTable:
    """The line-by-line candump parser (any line the vectorised one does not
    take): ``lines`` numbered from ``first_lineno`` in the errors."""
    ts: list[float] = []
    ids: list[int] = []
    ext: list[bool] = []
    rtr: list[bool] = []
    dlcs: list[int] = []
    buf = bytearray()
    errors = 0
    seen: set[str] = set()
    fromhex = bytes.fromhex
    for lineno, line in enumerate(lines, first_lineno):
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        try:
            stamp, frame = fields[0], fields[2]
            if interface is not None and fields[1] != interface:
                continue
            seen.add(fields[1])
            if stamp[0] != "(" or stamp[-1] != ")":
                raise ValueError("timestamp not in parentheses")
            t = float(stamp[1:-1])
            ident, sep, rest = frame.partition("#")
            if not sep:
                raise ValueError("no '#' in frame")
            if rest.startswith("#"):
                raise FrameLengthError(f"{path}:{lineno}: CAN FD frame {frame!r}: only "
                                       "classical CAN is supported")
            arb = int(ident, 16)
            is_ext = len(ident) > 3
            if is_ext and arb & _CAN_ERR_FLAG:
                errors += 1
                continue
            if rest[:1] in ("R", "r"):
                n = int(rest[1:], 16) if len(rest) > 1 else 0
                payload = b""
                remote = True
            else:
                payload = fromhex(rest.replace(".", ""))
                n = len(payload)
                remote = False
            if n > 8:
                raise FrameLengthError(f"{path}:{lineno}: {n} data bytes: only classical "
                                       "CAN is supported")
        except (IndexError, ValueError) as exc:
            if isinstance(exc, FrameLengthError):
                raise
            raise ValueError(f"{path}:{lineno}: not a candump -L line ({exc}): "
                             f"{line.strip()[:80]!r}") from None
        ts.append(t)
        ids.append(arb & EXTENDED_ID_MAX)
        ext.append(is_ext)
        rtr.append(remote)
        dlcs.append(n)
        buf += payload
        buf += _PAD[len(payload)]
    table = FrameTable(np.asarray(ts, dtype=np.float64), np.asarray(ids, dtype=np.int64),
                       np.asarray(ext, dtype=bool), np.asarray(rtr, dtype=bool),
                       np.asarray(dlcs, dtype=np.int64),
                       np.frombuffer(bytes(buf), dtype=np.uint8).reshape(-1, 8),
                       error_frames=errors, source=str(path), interfaces=tuple(sorted(seen)))
    table.validate(warn_interfaces)
    return table


def load_frames(path: str | Path, fast: bool = True, interface: str | None = None) -> FrameTable:
    """``read_candump_log`` for ``.log`` files (if ``fast``), else ``read_log``.

    ``interface``: keep only the frames of this interface/channel name."""
    if fast and Path(path).suffix.lower() == ".log":
        return read_candump_log(path, interface)
    return read_log(path, interface)


# --------------------------------------------------------------------------- streamed analysis

STREAM_BLOCK_BYTES = 1 << 20  # candump text parsed at a time by iter_frame_blocks
STREAM_BLOCK_FRAMES = 1 << 16  # frames of another format's reader at a time
#: the message classes whose frame instants a streamed analysis keeps (the
#: report's inter-event figure and statistics): the command classes
EVENT_CLASSES = ("traction", "steering")


def iter_frame_blocks(path: str | Path, interface: str | None = None
                      ) -> Iterator[FrameTable]:
    """The frames of a log as consecutive :class:`FrameTable` blocks, the log
    read a block at a time: together the frames ``load_frames`` gives (the same
    checks first: a cut or foreign log raises the same error; a malformed line
    the same ValueError naming the line)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"bus log not found: {path}")
    if path.suffix.lower() != ".log":
        messages = iter_log(path)
        index = 0
        while True:
            block = list(itertools.islice(messages, STREAM_BLOCK_FRAMES))
            if not block:
                return
            yield FrameTable.from_messages(block, source=str(path), interface=interface,
                                           first_index=index, warn_interfaces=False)
            index += len(block)
    check_candump_complete(path)
    lineno = 1
    carry = b""
    with path.open("rb") as handle:
        while True:
            data = handle.read(STREAM_BLOCK_BYTES)
            text = carry + data
            if not data:
                cut = len(text)  # the last line (complete: checked above)
            else:
                cut = text.rfind(b"\n") + 1
                if cut == 0:  # a line longer than a block
                    carry = text
                    continue
            chunk, carry = text[:cut], text[cut:]
            if chunk:
                fast = _read_candump_vectorised(chunk, str(path))
                if fast is not None and (interface is None or fast.interfaces == (interface,)) \
                        and b"\r" not in chunk:
                    yield fast
                    lineno += chunk.count(b"\n")  # the block ends with its last newline
                else:  # lines numbered as a text file's (universal newlines)
                    lines = list(io.TextIOWrapper(io.BytesIO(chunk), encoding="ascii",
                                                  errors="replace"))
                    yield _parse_candump_lines(lines, path, interface, lineno,
                                               warn_interfaces=False)
                    lineno += len(lines)
            if not data:
                return


class _Windows:
    """Per-window frames and bits (total and by message class) of one window
    length, accumulated block by block, sparse: the windows with frames."""

    def __init__(self, width_s: float) -> None:
        self.width_s = width_s
        self.index: list[np.ndarray] = []
        self.frames: list[np.ndarray] = []
        self.bits: list[np.ndarray] = []
        self.cell_frames: list[np.ndarray] = []
        self.cell_bits: list[np.ndarray] = []

    def add(self, ts: np.ndarray, bits: np.ndarray, class_index: np.ndarray,
            origin: float) -> None:
        index = np.floor((ts - origin + BOUNDARY_EPS_S) / self.width_s).astype(np.int64)
        occupied, rel = np.unique(index, return_inverse=True)
        count, classes = occupied.size, len(MESSAGE_CLASSES)
        self.index.append(occupied)
        self.frames.append(np.bincount(rel, minlength=count).astype(np.int64))
        self.bits.append(np.bincount(rel, weights=bits, minlength=count).astype(np.int64))
        cell = rel * classes + class_index
        self.cell_frames.append(np.bincount(cell, minlength=count * classes).reshape(
            count, classes).astype(np.int64))
        self.cell_bits.append(np.bincount(cell, weights=bits, minlength=count * classes).reshape(
            count, classes).astype(np.int64))

    def totals(self) -> tuple[np.ndarray, ...]:
        """(occupied windows, frames, bits, class frames (k, C), class bits (k, C))."""
        if not self.index:
            classes = len(MESSAGE_CLASSES)
            return (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64),
                    np.zeros(0, dtype=np.int64), np.zeros((0, classes), dtype=np.int64),
                    np.zeros((0, classes), dtype=np.int64))
        index = np.concatenate(self.index)
        occupied, rel = np.unique(index, return_inverse=True)

        def summed(parts: list[np.ndarray]) -> np.ndarray:
            values = np.concatenate(parts)
            out = np.zeros((occupied.size, *values.shape[1:]), dtype=np.int64)
            np.add.at(out, rel, values)
            return out

        return (occupied, summed(self.frames), summed(self.bits), summed(self.cell_frames),
                summed(self.cell_bits))


def analyse_streamed(path: str | Path, bitrate: float, mode: str = "exact",
                     duration_s: float | None = None, windows: tuple[float, ...] = (0.1, 1.0),
                     classify: Classifier | None = None, origin_s: float | None = None,
                     interface: str | None = None,
                     sample_ids: Iterable[int] = (), sample_count: int = 200) -> Analysis:
    """:func:`analyse` of the log at ``path`` (``load_frames(path, interface=...)``)
    in one pass of its blocks (:func:`iter_frame_blocks`), in memory bounded
    by the windows with frames, the distinct IDs and the command frames: the
    same Analysis, number for number (the sums are of integers), except that
    ``event_times`` holds the classes of :data:`EVENT_CLASSES` only.
    ``sample_ids``: standard IDs whose first ``sample_count`` frames are kept
    in ``analysis.sample_frames`` (a FrameTable: e.g. the heartbeats the
    report reads the trigger mode from). A log whose first block does not hold
    its earliest frame (a clock glitch) is read twice: the windows start at the
    earliest frame."""
    if not (bitrate > 0 and math.isfinite(bitrate)):
        raise ValueError(f"bitrate must be a positive number of bit/s, got {bitrate!r}")
    if mode not in FRAME_LENGTH_MODES:
        raise ValueError(f"unknown mode {mode!r}; choose one of "
                         f"{', '.join(FRAME_LENGTH_MODES)}")
    if duration_s is not None and not (duration_s > 0 and math.isfinite(duration_s)):
        raise ValueError(f"duration must be positive seconds, got {duration_s!r}")
    origin = origin_s
    while True:
        result = _analyse_pass(Path(path), bitrate, mode, duration_s, windows, classify,
                               origin, origin_s is None, interface, set(sample_ids),
                               sample_count)
        if isinstance(result, Analysis):
            return result
        origin = result  # the earliest frame came later in the log: again from it


def _analyse_pass(path: Path, bitrate: float, mode: str, duration_s: float | None,
                  windows: tuple[float, ...], classify: Classifier | None,
                  origin: float | None, origin_is_first: bool, interface: str | None,
                  sample_ids: set[int], sample_count: int) -> Analysis | float:
    classifier = classify if isinstance(classify, CachedClassifier) else CachedClassifier(classify)
    codec = _codec_for_authentication() if classify is None else None
    n = 0
    total_bits = 0
    error_frames = 0
    first = last = None
    interfaces: set = set()
    id_frames: dict[int, int] = {}
    id_bits: dict[int, int] = {}
    id_class: dict[int, int] = {}
    class_frames = np.zeros(len(MESSAGE_CLASSES), dtype=np.int64)
    class_bits = np.zeros(len(MESSAGE_CLASSES), dtype=np.int64)
    events: dict[str, list[np.ndarray]] = {name: [] for name in EVENT_CLASSES}
    series = {float(w): _Windows(float(w)) for w in windows}
    auth_parts: list[dict[str, Any]] = []
    samples: list[FrameTable] = []
    sampled = 0
    source = str(path)
    for table in iter_frame_blocks(path, interface):
        source = table.source or source
        interfaces.update(table.interfaces)
        error_frames += table.error_frames
        m = len(table)
        if m == 0:
            continue
        ts = table.timestamp
        block_first, block_last = float(ts.min()), float(ts.max())
        if origin is None:
            origin = block_first
        if origin_is_first and block_first < origin:
            return block_first  # the windows start at the earliest frame: read again
        first = block_first if first is None else min(first, block_first)
        last = block_last if last is None else max(last, block_last)
        n += m
        bits = frame_lengths_array(table.arbitration_id, table.is_extended, table.is_remote,
                                   table.dlc, table.data, mode)
        total_bits += int(bits.sum())
        codes = table.arbitration_id | (table.is_extended.astype(np.int64) << 32)
        unique_codes, id_index = np.unique(codes, return_inverse=True)
        frames_k = np.bincount(id_index, minlength=unique_codes.size)
        bits_k = np.bincount(id_index, weights=bits, minlength=unique_codes.size).astype(np.int64)
        classes_k = np.empty(unique_codes.size, dtype=np.int64)
        for k, code in enumerate(unique_codes.tolist()):
            if code not in id_class:
                id_class[code] = MESSAGE_CLASSES.index(
                    classifier(code & 0xFFFFFFFF, bool(code >> 32)))
            classes_k[k] = id_class[code]
            id_frames[code] = id_frames.get(code, 0) + int(frames_k[k])
            id_bits[code] = id_bits.get(code, 0) + int(bits_k[k])
        class_index = classes_k[id_index]
        class_frames += np.bincount(class_index, minlength=len(MESSAGE_CLASSES)).astype(np.int64)
        class_bits += np.bincount(class_index, weights=bits,
                                  minlength=len(MESSAGE_CLASSES)).astype(np.int64)
        for name in EVENT_CLASSES:
            events[name].append(ts[class_index == MESSAGE_CLASSES.index(name)])
        for w in series.values():
            w.add(ts, bits, class_index, origin)
        if codec is not None:
            from .secoc_cost import authentication_cost

            part = authentication_cost(table, bits, mode, codec=codec)
            if part is not None:
                auth_parts.append(part)
        if sample_ids and sampled < sample_count:
            chosen = np.flatnonzero(np.isin(table.arbitration_id, list(sample_ids))
                                    & ~table.is_extended)[:sample_count - sampled]
            if chosen.size:
                samples.append(_rows(table, chosen))
                sampled += chosen.size
    if len(interfaces) > 1:
        warn_several_interfaces(source, tuple(sorted(str(c) for c in interfaces)))
    duration, duration_source = _log_duration(first, last, duration_s)
    by_id: dict[str, dict[str, Any]] = {}
    for code in sorted(id_frames):
        arb, ext = code & 0xFFFFFFFF, bool(code >> 32)
        by_id[id_key(arb, ext)] = {"frames": id_frames[code], "bits": id_bits[code],
                                   "load": None, "class": MESSAGE_CLASSES[id_class[code]]}
    window_series, jumps = _listed_windows(series, windows,
                                           origin if n and origin is not None else 0.0, n)
    analysis = Analysis(bitrate=bitrate, mode=mode, duration_s=duration,
                        duration_source=duration_source, first_s=first, last_s=last, frames=n,
                        bits=total_bits, error_frames=error_frames, by_id=by_id, by_class={},
                        windows=window_series, event_times={}, source=source)
    _record_jumps(analysis, jumps, source)
    for entry in by_id.values():
        entry["load"] = analysis.load(entry["bits"])
    for c, name in enumerate(MESSAGE_CLASSES):
        bits_c = int(class_bits[c])
        if name in events:
            parts = events[name]
            analysis.event_times[name] = np.sort(np.concatenate(parts)) if parts else \
                np.zeros(0)
        analysis.by_class[name] = {
            "frames": int(class_frames[c]), "bits": bits_c, "load": analysis.load(bits_c),
            "share_of_traffic": (bits_c / total_bits) if total_bits else None,
            "peak_load": {_wkey(w): analysis.peak_load(w, name) for w in window_series},
        }
    if classify is None:
        from .secoc_cost import merge_authentication

        analysis.authentication = merge_authentication(auth_parts, codec)
    analysis.sample_frames = _concatenate_tables(samples, source)
    return analysis


def _record_jumps(analysis: Analysis, jumps: list[dict[str, Any]], source: str | None
                  ) -> None:
    """The timestamp jumps into ``analysis`` (the longest first, at most
    MAX_JUMPS_LISTED listed, all counted) and one WARNING naming the longest:
    the whole-log and the streamed analysis say them alike."""
    jumps.sort(key=lambda j: j["from_s"] - j["to_s"])  # the longest first
    analysis.timestamp_jump_count = len(jumps)
    analysis.timestamp_jumps = jumps[:MAX_JUMPS_LISTED]
    if jumps:
        worst = jumps[0]
        logger.warning("%s: the timestamps jump %d time(s), the longest from %.6g s to %.6g s "
                       "without a frame (a clock glitch?): those windows are not listed, the "
                       "duration from the timestamps includes the jump (give --duration for "
                       "the mean load)", source or "log", len(jumps), worst["from_s"],
                       worst["to_s"])


def _log_duration(first: float | None, last: float | None, duration_s: float | None
                  ) -> tuple[float, str]:
    """The duration mean loads are taken over and where it came from: the
    explicit one, else the span of the timestamps (a warning if it is 0)."""
    if duration_s is None:
        duration = (last - first) if first is not None and last is not None else 0.0
        source = "timestamps"
    else:
        duration = float(duration_s)
        source = "explicit"
    if duration <= 0:
        logger.warning("log duration is 0 s (fewer than two distinct timestamps): mean loads "
                       "are undefined; pass an explicit duration")
    return duration, source


def _fill_silences(occupied: np.ndarray, n: int, origin: float, w: float
                   ) -> tuple[np.ndarray, list[dict[str, float]]]:
    """The windows listed: those with frames (``occupied``, sorted window
    numbers) and the silences between them up to MAX_GAP_WINDOWS in a row, the
    shortest first, within a budget proportional to the ``n`` frames; and each
    silence left out, as a timestamp jump (from, to, windows not listed)."""
    gaps = np.diff(occupied) - 1
    candidates = np.nonzero((gaps > 0) & (gaps <= MAX_GAP_WINDOWS))[0]
    order = candidates[np.argsort(gaps[candidates], kind="stable")]
    within = np.cumsum(gaps[order]) <= MAX_FILLED_PER_FRAME * n + MAX_GAP_WINDOWS
    fill = np.sort(order[within])
    unfilled = np.ones(gaps.size, dtype=bool)
    unfilled[fill] = False
    unfilled &= gaps > 0
    listed = occupied
    if fill.size:
        listed = np.union1d(occupied, np.concatenate(
            [np.arange(occupied[i] + 1, occupied[i + 1]) for i in fill.tolist()]))
    jumps = [{"from_s": float(origin + (occupied[i] + 1) * w),
              "to_s": float(origin + occupied[i + 1] * w),
              "windows_not_listed": int(gaps[i])} for i in np.nonzero(unfilled)[0].tolist()]
    return listed, jumps


def _listed_windows(series: dict[float, _Windows], windows: tuple[float, ...], origin: float,
                    n: int) -> tuple[dict[float, WindowSeries], list[dict[str, float]]]:
    """The windows :func:`analyse` lists (those with frames and the silences
    between them it fills, within its budget) from the sparse totals."""
    out: dict[float, WindowSeries] = {}
    jumps: list[dict[str, float]] = []
    for w in windows:
        occupied, frames, bits, cell_frames, cell_bits = series[float(w)].totals()
        if n:
            listed, unlisted = _fill_silences(occupied, n, origin, w)
            if w == windows[0]:
                jumps += unlisted
            starts = origin + listed * w
        else:
            listed = np.zeros(0, dtype=np.int64)
            starts = np.zeros(0)
        place = np.searchsorted(listed, occupied)
        count = listed.size

        def spread(values: np.ndarray, count: int = count,
                   place: np.ndarray = place) -> np.ndarray:
            full = np.zeros((count, *values.shape[1:]), dtype=np.int64)
            full[place] = values
            return full

        frames_w, bits_w = spread(frames), spread(bits)
        cells_f, cells_b = spread(cell_frames), spread(cell_bits)
        out[float(w)] = WindowSeries(
            float(w), starts, frames_w, bits_w,
            {name: cells_f[:, c].copy() for c, name in enumerate(MESSAGE_CLASSES)},
            {name: cells_b[:, c].copy() for c, name in enumerate(MESSAGE_CLASSES)})
    return out, jumps


def _rows(table: FrameTable, rows: np.ndarray) -> FrameTable:
    return FrameTable(table.timestamp[rows], table.arbitration_id[rows], table.is_extended[rows],
                      table.is_remote[rows], table.dlc[rows], table.data[rows],
                      source=table.source, interfaces=table.interfaces)


def _concatenate_tables(tables: list[FrameTable], source: str) -> FrameTable:
    if not tables:
        return FrameTable(np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool),
                          np.zeros(0, dtype=bool), np.zeros(0, dtype=np.int64),
                          np.zeros((0, 8), dtype=np.uint8), source=source)
    def joined(name: str) -> np.ndarray:
        return np.concatenate([getattr(t, name) for t in tables])

    return FrameTable(joined("timestamp"), joined("arbitration_id"), joined("is_extended"),
                      joined("is_remote"), joined("dlc"), joined("data"), source=source)


def _codec_for_authentication() -> Any:
    """The project's matrix for the SecOC cost (None: not available, said once)."""
    try:
        from hil.common.codec import Codec

        return Codec()
    except Exception as exc:  # noqa: BLE001 - a report without this section, not no report
        logger.warning("no authentication cost: CAN matrix not available (%s)", exc)
        return None
