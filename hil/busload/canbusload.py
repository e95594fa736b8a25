"""Parse can-utils ``canbusload`` output and compare it with this project's windows.

``canbusload -e vcan0@500000`` (``-e``: exact stuff bits, the same algorithm
as ``hil.common.framelen`` exact mode) prints, once a second (``alarm(1)``), one
line per interface and then a blank line; with ``-t`` a header line first::

    canbusload 2024-08-08 16:30:05 (exact bitstuffing)
     vcan0@500000   805   74491  36656  14% |XX..................|

Line fields (can-utils ``printstats()``): interface ``@`` bitrate, frames
received in the last second, bits total (frame lengths in the chosen mode),
payload bits (8 x DLC), [newer versions (2024+): bits sent at the CAN FD data
bitrate], integer percent = bits_total * 100 / bitrate (C integer division),
then optionally ``min/max/load`` statistics (``-s``) and a bargraph (``-b``).
Newer versions print the bitrate abbreviated (``500k``, ``1M``, ``500k/2M``).
Colour (``-c``) and redraw (``-r``) escape sequences are stripped. The first
and last seconds of a capture are partial (canbusload's second starts when
the program starts, not when the traffic does) and are not compared.
"""
from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from hil.common.errors import InputError

_ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")
_HEADER = re.compile(r"^(\S+) (\d{4}-\d\d-\d\d \d\d:\d\d:\d\d)(?: \(([^)]*)\))?\s*$")
_LINE = re.compile(r"^\s*(?P<iface>[^\s@]+)@(?P<rate>[0-9kKM/,]+)\s+(?P<frames>\d+)\s+"
                   r"(?P<bits>\d+)\s+(?P<payload>\d+)(?:\s+(?P<dbits>\d+))?\s+(?P<pct>\d+)%")


class CanbusloadFormatError(InputError):
    """Text that is not canbusload output."""


@dataclass(frozen=True)
class CanbusloadSample:
    index: int  # second number in the capture (0 = first block)
    interface: str
    bitrate: int  # arbitration bitrate, bit/s
    frames: int
    bits: int  # bits total in canbusload's mode
    payload_bits: int
    percent: int  # canbusload's integer percent
    time: str | None  # "YYYY-MM-DD HH:MM:SS" of the block (with -t), local time
    mode: str | None  # "exact bitstuffing" ... (with -t)


def _parse_rate(text: str) -> int:
    first = re.split(r"[/,]", text)[0]
    scale = 1
    if first[-1:] in ("k", "K"):
        scale, first = 1000, first[:-1]
    elif first[-1:] == "M":
        scale, first = 1_000_000, first[:-1]
    return int(first) * scale


def parse_canbusload(text: str) -> list[CanbusloadSample]:
    """Samples in output order. Raises ``CanbusloadFormatError`` on unknown lines."""
    samples: list[CanbusloadSample] = []
    block = 0
    in_block = False
    time_str: str | None = None
    mode: str | None = None
    for lineno, raw in enumerate(_ANSI.sub("", text).splitlines(), 1):
        line = raw.rstrip()
        if not line.strip():
            if in_block:
                block += 1
                in_block = False
            continue
        header = _HEADER.match(line)
        if header:
            if in_block:  # redraw mode has no blank lines between blocks
                block += 1
                in_block = False
            time_str, mode = header.group(2), header.group(3)
            continue
        match = _LINE.match(line)
        if not match:
            if set(line.strip()) <= set("X.|%0123456789 RT"):  # -v visualisation rows
                continue
            raise CanbusloadFormatError(f"line {lineno} is not canbusload output: {line[:80]!r}")
        in_block = True
        samples.append(CanbusloadSample(
            index=block, interface=match.group("iface"), bitrate=_parse_rate(match.group("rate")),
            frames=int(match.group("frames")), bits=int(match.group("bits")),
            payload_bits=int(match.group("payload")), percent=int(match.group("pct")),
            time=time_str, mode=mode))
    return samples


def _percent(bits: int, bitrate: int) -> int:
    return (bits * 100) // bitrate  # as canbusload: C unsigned integer division


def compare_with_canbusload(text: str, our_windows: Sequence[dict[str, Any]],
                            interface: str | None = None, tolerance_points: int = 1,
                            min_pairs: int = 3) -> dict[str, Any]:
    """Pair canbusload's seconds with our 1 s windows and compare the percentages.

    ``our_windows``: 1 s window summaries (dicts with ``frames`` and ``bits``,
    e.g. ``BusLoadMeter`` or ``Analysis.window_summaries(1.0)``), in time
    order. The two window sequences are aligned by the lag that minimises the
    frame counts left unmatched over both sequences (paired seconds: the
    absolute difference; unpaired seconds: all their frames), with at least
    ``min_pairs`` pairs. Partial seconds are not compared: canbusload's first
    and last, and our first and last window. Our
    percent is computed as canbusload does: bits * 100 // bitrate.
    """
    samples = parse_canbusload(text)
    if interface is None and samples:
        interface = samples[0].interface
    mine = [s for s in samples if s.interface == interface]
    report: dict[str, Any] = {"interface": interface, "tolerance_points": tolerance_points,
                              "canbusload_seconds": len(mine), "our_windows": len(our_windows),
                              "pairs": [], "lag": None, "max_abs_diff_points": None,
                              "within_tolerance": False, "warnings": []}
    modes = {s.mode for s in mine if s.mode}
    if modes and modes != {"exact bitstuffing"}:
        report["warnings"].append(f"canbusload was not in exact mode (-e): {sorted(modes)}")
    inner = mine[1:-1]
    if len(inner) < 1 or not our_windows:
        report["warnings"].append("not enough complete seconds to compare")
        return report
    bitrate = inner[0].bitrate
    best = None
    needed = min(min_pairs, len(inner), len(our_windows))
    ours_frames = [int(w["frames"]) for w in our_windows]
    for lag in range(-len(inner) + 1, len(our_windows)):
        paired = [i + lag for i in range(len(inner)) if 0 <= i + lag < len(our_windows)]
        if len(paired) < needed:
            continue
        # frames that do not match over the union of both sequences: a wrong lag
        # leaves whole seconds of traffic unpaired, so steady traffic aligns too
        cost = sum(abs(c.frames - (ours_frames[i + lag] if 0 <= i + lag < len(our_windows)
                                   else 0)) for i, c in enumerate(inner))
        cost += sum(ours_frames) - sum(ours_frames[j] for j in paired)
        key = (cost, -len(paired))
        if best is None or key < best[0]:
            # our first and last windows are partial (the log starts and ends
            # inside them): aligned, but not compared
            best = (key, lag, [(inner[j - lag], our_windows[j]) for j in paired
                               if 0 < j < len(our_windows) - 1])
    if best is None or not best[2]:
        report["warnings"].append("no alignment with enough overlapping seconds")
        return report
    _, lag, pairs = best
    diffs = []
    for c, w in pairs:
        ours = _percent(int(w["bits"]), bitrate)
        diff = ours - c.percent
        diffs.append(abs(diff))
        report["pairs"].append({
            "canbusload_second": c.index, "our_start_s": w.get("start_s"),
            "frames_canbusload": c.frames, "frames_ours": int(w["frames"]),
            "bits_canbusload": c.bits, "bits_ours": int(w["bits"]),
            "percent_canbusload": c.percent, "percent_ours": ours, "diff_points": diff})
    report["lag"] = lag
    report["bitrate"] = bitrate
    report["max_abs_diff_points"] = max(diffs)
    report["within_tolerance"] = max(diffs) <= tolerance_points
    return report


def format_comparison(report: dict[str, Any]) -> str:
    """Human-readable table of ``compare_with_canbusload``'s report."""
    lines = [f"canbusload vs busload (exact) on {report['interface']}: "
             f"{len(report['pairs'])} seconds compared, max |diff| = "
             f"{report['max_abs_diff_points']} point(s), tolerance {report['tolerance_points']}: "
             f"{'AGREE' if report['within_tolerance'] else 'DISAGREE'}"]
    if report.get("phase_s") is not None:
        lines.append(f"our 1 s windows re-phased by {report['phase_s']:.3f} s to canbusload's")
    seq = report.get("sequence")
    if seq and seq["offset"] is not None:
        lines.append(f"bit-exact check (canbusload's seconds as runs of the log's frames, offset "
                     f"{seq['offset']}): {seq['bit_exact_seconds']}/{seq['seconds']} seconds "
                     f"with identical exact bits; frames canbusload {seq['frames_canbusload']}, "
                     f"log {seq['frames_log']}")
    lines.append(" second  frames(cb) frames(ours)  bits(cb) bits(ours)  %cb  %ours")
    for p in report["pairs"]:
        lines.append(f" {p['canbusload_second']:6d} {p['frames_canbusload']:10d} "
                     f"{p['frames_ours']:12d} {p['bits_canbusload']:9d} {p['bits_ours']:10d} "
                     f"{p['percent_canbusload']:4d} {p['percent_ours']:6d}")
    lines += [f"warning: {w}" for w in report["warnings"]]
    return "\n".join(lines)


def compare_log_with_canbusload(text: str, table, bitrate: int | None = None,
                                interface: str | None = None, tolerance_points: int = 1,
                                phase_steps: int = 50) -> dict[str, Any]:
    """The canbusload cross-check for a log of the same interface (``FrameTable``).

    1. Percent check: ``compare_with_canbusload`` with our 1 s windows re-phased
       to canbusload's seconds (``phase_steps`` window origins over one second,
       the one leaving the fewest frames unmatched); ``within_tolerance`` means
       |our integer percent - canbusload's| <= ``tolerance_points`` every second.
    2. Bit-exact check: ``report["sequence"] = match_frame_sequence(...)``:
       canbusload's seconds matched to consecutive runs of the log's frames,
       ``bit_exact_seconds`` of ``seconds`` with identical exact bits.
    """
    from .offline import analyse

    samples = [s for s in parse_canbusload(text) if interface is None or s.interface == interface]
    if bitrate is None:
        bitrate = samples[0].bitrate if samples else 500_000
    best = None
    if len(table):
        first = float(table.timestamp.min())
        for step in range(phase_steps):
            phase = step / phase_steps
            windows = analyse(table, bitrate, windows=(1.0,), origin_s=first - phase,
                              classify=lambda _id: "other").window_summaries(1.0)
            report = compare_with_canbusload(text, windows, interface, tolerance_points)
            if not report["pairs"]:
                continue
            unmatched = sum(abs(p["frames_canbusload"] - p["frames_ours"])
                            for p in report["pairs"])
            key = (unmatched, -len(report["pairs"]))
            if best is None or key < best[0]:
                report["phase_s"] = phase
                best = (key, report)
    if best is None:
        report = compare_with_canbusload(text, [], interface, tolerance_points)
        report["phase_s"] = None
    else:
        report = best[1]
    report["exact_bit_matches"] = sum(p["bits_ours"] == p["bits_canbusload"]
                                      for p in report["pairs"])
    report["sequence"] = match_frame_sequence(text, table, interface)
    return report


def simulate_canbusload_output(messages, bitrate: int, phase_s: float, percent_bias: int = 0,
                               mode: str = "exact bitstuffing") -> str:
    """What ``canbusload -t -e`` would print for these frames if it had started
    ``phase_s`` before the first one (old output format; exact lengths from
    ``hil.common.framelen``). ``percent_bias`` falsifies the percent, for tests
    of the disagreement path. A test and demonstration aid, not a measurement."""
    from hil.common.framelen import message_length

    start = messages[0].timestamp - phase_s
    blocks: dict[int, list] = {}
    for m in messages:
        blocks.setdefault(int((m.timestamp - start) // 1.0), []).append(m)
    out = []
    for k in range(max(blocks) + 2):  # canbusload keeps printing (an empty second at the end)
        frames = blocks.get(k, [])
        bits = sum(message_length(m) for m in frames)
        payload = sum(8 * m.dlc for m in frames)
        pct = bits * 100 // bitrate + percent_bias
        out.append(f"canbusload 2026-12-13 03:10:{k:02d} ({mode})")
        out.append(f" vcan0@{bitrate} {len(frames):5d} {bits:7d} {payload:6d} {pct:3d}%")
        out.append("")
    return "\n".join(out) + "\n"


def match_frame_sequence(text: str, table, interface: str | None = None,
                         max_offset: int | None = None) -> dict[str, Any]:
    """Bit-exact cross-check that needs no clock: canbusload's seconds cover
    consecutive runs of the frames it received, in order. If it saw the same
    frames as the log (candump on the same interface), second k covers frames
    ``[s + N_0 + ... + N_{k-1}, s + N_0 + ... + N_k)`` of the log for one start
    offset ``s``. Find the ``s`` that makes the most seconds agree bit for bit
    (exact lengths from ``hil.common.framelen``) and report every second.

    canbusload's alarm(1) seconds drift against any fixed 1 s grid (they are
    re-armed after printing), so this is the exact comparison; the percent
    comparison (``compare_log_with_canbusload``) is the tolerance check.
    """
    import numpy as np

    from hil.common.framelen import frame_lengths_array

    samples = [s for s in parse_canbusload(text) if interface is None or s.interface == interface]
    result: dict[str, Any] = {"offset": None, "seconds": 0, "bit_exact_seconds": 0,
                              "frames_canbusload": sum(s.frames for s in samples),
                              "frames_log": len(table), "pairs": []}
    counts = np.array([s.frames for s in samples], dtype=np.int64)
    if counts.sum() == 0 or len(table) == 0:
        return result
    bits = frame_lengths_array(table.arbitration_id, table.is_extended, table.is_remote,
                               table.dlc, table.data)
    cum = np.concatenate([[0], np.cumsum(bits)])
    bounds = np.concatenate([[0], np.cumsum(counts)])
    cb_bits = np.array([s.bits for s in samples], dtype=np.int64)
    busy = counts > 0
    limit = len(table) if max_offset is None else min(len(table), max_offset)
    best = None
    for offset in range(-int(bounds[-1]) + 1, limit):
        lo = np.clip(offset + bounds[:-1], 0, len(table))
        hi = np.clip(offset + bounds[1:], 0, len(table))
        inside = busy & (offset + bounds[:-1] >= 0) & (offset + bounds[1:] <= len(table))
        if not inside.any():
            continue
        ours = cum[hi] - cum[lo]
        exact = int(np.sum(inside & (ours == cb_bits)))
        key = (exact, int(inside.sum()))
        if best is None or key > best[0]:
            best = (key, offset, inside, ours)
    if best is None:
        return result
    (exact, seconds), offset, inside, ours = best
    result.update(offset=offset, seconds=seconds, bit_exact_seconds=exact)
    for k in np.flatnonzero(inside).tolist():
        result["pairs"].append({"canbusload_second": samples[k].index,
                                "frames": int(counts[k]), "bits_canbusload": int(cb_bits[k]),
                                "bits_ours": int(ours[k])})
    return result
