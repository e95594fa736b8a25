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
    if report.get("phase_s") is not None:
        lines.append(f"our windows re-phased by {report['phase_s']:.6f} s; seconds with identical "
                     f"exact bits: {report.get('exact_bit_matches')}/{len(report['pairs'])}")
    lines.append(" second  frames(cb) frames(ours)  bits(cb) bits(ours)  %cb  %ours")
    for p in report["pairs"]:
        lines.append(f" {p['canbusload_second']:6d} {p['frames_canbusload']:10d} "
                     f"{p['frames_ours']:12d} {p['bits_canbusload']:9d} {p['bits_ours']:10d} "
                     f"{p['percent_canbusload']:4d} {p['percent_ours']:6d}")
    lines += [f"warning: {w}" for w in report["warnings"]]
    return "\n".join(lines)


def compare_log_with_canbusload(text: str, table, bitrate: int | None = None,
                                interface: str | None = None, tolerance_points: int = 1,
                                phase_steps: int = 100) -> dict[str, Any]:
    """``compare_with_canbusload`` with our 1 s windows re-phased to canbusload's.

    canbusload's seconds start when the program starts, not at a frame. This
    searches the window origin for the frames in ``table`` (a ``FrameTable``):
    ``phase_steps`` phases over one second ranked by unmatched frames, then,
    around the best few, every distinct phase (a window boundary between two
    consecutive frames) ranked by the difference in exact bits. With
    canbusload's phase found, the per-second bits agree exactly unless a frame
    sits right on a boundary (``exact_bit_matches`` counts the seconds).
    """
    import numpy as np

    from .offline import analyse

    samples = [s for s in parse_canbusload(text) if interface is None or s.interface == interface]
    if bitrate is None:
        bitrate = samples[0].bitrate if samples else 500_000

    def attempt(phase: float):
        windows = analyse(table, bitrate, windows=(1.0,), origin_s=first - phase,
                          classify=lambda _id: "other").window_summaries(1.0)
        report = compare_with_canbusload(text, windows, interface, tolerance_points)
        report["phase_s"] = phase
        frames_off = sum(abs(p["frames_canbusload"] - p["frames_ours"]) for p in report["pairs"])
        bits_off = sum(abs(p["bits_canbusload"] - p["bits_ours"]) for p in report["pairs"])
        return report, frames_off, bits_off

    if len(table) == 0:
        report = compare_with_canbusload(text, [], interface, tolerance_points)
        report["phase_s"] = None
        return report
    first = float(table.timestamp.min())
    coarse = []
    for step in range(phase_steps):
        report, frames_off, _ = attempt(step / phase_steps)
        if report["pairs"]:
            coarse.append((frames_off, -len(report["pairs"]), step / phase_steps))
    if not coarse:
        report = compare_with_canbusload(text, [], interface, tolerance_points)
        report["phase_s"] = None
        return report
    coarse.sort()
    # phases at which a boundary crosses a frame; midpoints are the distinct cases
    crossings = np.unique(np.round((first - table.timestamp) % 1.0, 9))
    mids = (crossings[:-1] + crossings[1:]) / 2 if crossings.size > 1 else crossings
    best = None
    for _, _, centre in coarse[:3]:
        lo, hi = centre - 1.0 / phase_steps, centre + 1.0 / phase_steps
        candidates = [m % 1.0 for m in mids if lo <= m <= hi or lo <= m - 1 <= hi
                      or lo <= m + 1 <= hi] or [centre]
        for phase in candidates:
            report, frames_off, bits_off = attempt(float(phase))
            if not report["pairs"]:
                continue
            key = (bits_off, frames_off, -len(report["pairs"]))
            if best is None or key < best[0]:
                best = (key, report)
    report = best[1] if best is not None else attempt(coarse[0][2])[0]
    report["exact_bit_matches"] = sum(p["bits_ours"] == p["bits_canbusload"]
                                      for p in report["pairs"])
    return report


def simulate_canbusload_output(messages, bitrate: int, phase_s: float, percent_bias: int = 0,
                               mode: str = "exact bitstuffing") -> str:
    """What ``canbusload -t -e`` would print for these frames if it had started
    ``phase_s`` before the first one (old output format; exact lengths from
    ``busload.framelen``). ``percent_bias`` falsifies the percent, for tests
    of the disagreement path. A test and demonstration aid, not a measurement."""
    from .framelen import message_length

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
