"""Parse can-utils ``canbusload`` output and compare it with this project's windows.

``canbusload -e vcan0@500000`` (``-e``: exact stuff bits, the same algorithm
as ``busload.framelen`` exact mode) prints, once a second (``alarm(1)``), one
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
from dataclasses import dataclass
from typing import Any, Sequence

_ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")
_HEADER = re.compile(r"^(\S+) (\d{4}-\d\d-\d\d \d\d:\d\d:\d\d)(?: \(([^)]*)\))?\s*$")
_LINE = re.compile(r"^\s*(?P<iface>[^\s@]+)@(?P<rate>[0-9kKM/,]+)\s+(?P<frames>\d+)\s+"
                   r"(?P<bits>\d+)\s+(?P<payload>\d+)(?:\s+(?P<dbits>\d+))?\s+(?P<pct>\d+)%")


class CanbusloadFormatError(ValueError):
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
    lines.append(" second  frames(cb) frames(ours)  bits(cb) bits(ours)  %cb  %ours")
    for p in report["pairs"]:
        lines.append(f" {p['canbusload_second']:6d} {p['frames_canbusload']:10d} "
                     f"{p['frames_ours']:12d} {p['bits_canbusload']:9d} {p['bits_ours']:10d} "
                     f"{p['percent_canbusload']:4d} {p['percent_ours']:6d}")
    lines += [f"warning: {w}" for w in report["warnings"]]
    return "\n".join(lines)
