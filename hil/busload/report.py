"""Bus-load report: Markdown page, PNG plots and JSON for one run or a comparison.

``write_report([analysis, ...], labels, out_dir)`` writes ``busload.md``,
``busload.json``, ``interevent.png`` (inter-event times of T and δ, like the
paper's Figures 5 and 12; in a run folder its one ``inter_event.png``) and
``load_over_time.png`` into ``out_dir``. TST and the stop frame are defined
once in :mod:`hil.common.transmissions`.
``write_run_report(run_dir, bitrate, compare_dir=None)`` is the entry point
for ``hil run``: it analyses ``run_dir/bus.log`` (and ``compare_dir/bus.log``,
the periodic baseline) and writes the report into ``run_dir``.
``write_compare_report(run_dirs, bitrate, out_dir)`` compares N ``hil run``
folders on one page (``busload_compare.md``, ``.json``, ``.png``): per run the
law and trigger mode (from its run.json), frames, bits and loads per message
class, the savings against the periodic run and the indices and chatter of its
metrics.json (``hil busload --compare``, ``hil run --compare-with``).
"""
from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hil.common.decimate import m4, save_figure
from hil.common.errors import InputError
from hil.common.transmissions import plot_inter_event as plot_transmissions
from hil.common.transmissions import read_transmissions

from .classes import MESSAGE_CLASSES, other
from .offline import (
    PAPER_TIME_TRIGGERED_TST,
    PAPER_TST,
    SAMPLE_PERIOD_S,
    Analysis,
    analyse_streamed,
    compare,
)

logger = logging.getLogger(__name__)

#: the inter-event figure of a run folder (one file: the run's TST, with its baseline)
RUN_INTEREVENT = "inter_event.png"
BUS_LOG_NAMES = ("bus.log", "bus.blf", "bus.asc", "bus.mf4")
# the title of each message class; those named in _TITLE_IDS also give their
# messages' IDs (from the DBC, in its order), after the prefix given there
_CLASS_NAMES = {"traction": "traction T", "steering": "steering δ",
                "heartbeat": "controller heartbeat", "state": "plant state",
                "status": "plant status", "authenticator": "state authenticator",
                "sync": "SecOC handshake", "other": "other IDs"}
_TITLE_IDS = {"traction": "", "steering": "", "authenticator": "SecOC, ", "sync": ""}


def class_titles() -> dict[str, str]:
    """Title per message class: "traction T (0x0C8)" (without the IDs if the
    CAN matrix cannot be loaded: a report does not need it)."""
    try:
        from hil.common.codec import Codec  # local import: the codec loads the DBC

        codec = Codec()
    except Exception as exc:  # noqa: BLE001 - a missing/broken DBC must not stop a report
        logger.warning("CAN matrix not available (%s): report titles without IDs", exc)
        return dict(_CLASS_NAMES)
    titles = dict(_CLASS_NAMES)
    for message_class, prefix in _TITLE_IDS.items():
        ids = ", ".join(f"0x{codec.frame_id(name):03X}"
                        for name in codec.messages_of_class(message_class))
        if ids:
            titles[message_class] = f"{_CLASS_NAMES[message_class]} ({prefix}{ids})"
    return titles


CLASS_TITLES = class_titles()


def _pct(value: float | None, digits: int = 3) -> str:
    return "n/a" if value is None else f"{100.0 * value:.{digits}f} %"


def _num(value: Any) -> str:
    return f"{value:,}" if isinstance(value, int) else str(value)


def _duration(a: Analysis) -> float:
    """The run's duration (run.json) when known, else the log's."""
    return a.duration_s if a.run_duration_s is None else a.run_duration_s


def _fixed(value: float | None, digits: int = 1) -> str:
    return "n/a" if value is None else f"{value:,.{digits}f}"


def _saving_cell(entry: dict[str, Any]) -> str:
    frac = entry["saved_fraction"]
    return f"{entry['saved']:,} ({'n/a' if frac is None else f'{100 * frac:.1f} %'})"


# --------------------------------------------------------------------------- figures


def plot_interevent(runs: Sequence[tuple[str, Analysis]], path: Path) -> Path:
    """Inter-event times of T and δ (:func:`hil.common.transmissions.plot_inter_event`):
    of the TST instants when the runs' triggers.csv is known, else of the
    command frames in the logs."""
    known = all(a.transmissions is not None for _, a in runs)
    what = "TST: the law's triggers" if known else "command frames on the bus"
    origin = 0.0 if known else min((a.first_s for _, a in runs if a.first_s is not None),
                                   default=0.0)
    return plot_transmissions(
        [(label, {c: a.command_instants(c) for c in ("traction", "steering")})
         for label, a in runs], path, what=what, origin_s=origin,
        time_label="t [s]" if known else "time since the log's first frame [s]")


def plot_load_over_time(runs: Sequence[tuple[str, Analysis]], path: Path) -> Path:
    """Bus load per window over time, all runs on one plot (total and commands)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_total, ax_cmd) = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True,
                                           constrained_layout=True)
    for k, (label, analysis) in enumerate(runs):
        color = f"C{k}"
        t0 = analysis.first_s or 0.0
        short = analysis.windows.get(0.1)
        longw = analysis.windows.get(1.0)
        if short is not None and short.start_s.size:
            # a long run's windows as the figure shows them (every extreme kept)
            ax_total.plot(*m4(short.start_s - t0 + 0.05, 100 * short.load(analysis.bitrate)),
                          color=color, lw=0.6, alpha=0.6, label=f"{label}, 100 ms windows")
            cmd = (short.class_bits["traction"] + short.class_bits["steering"]) / (
                analysis.bitrate * 0.1)
            ax_cmd.plot(*m4(short.start_s - t0 + 0.05, 100 * cmd), color=color, lw=0.8,
                        label=f"{label}, T + δ, 100 ms windows")
        if longw is not None and longw.start_s.size:
            # the log ends inside the last 1 s window: not drawn (it would look like a drop)
            full = longw.start_s + 1.0 <= (analysis.last_s or 0.0) + 1e-9
            starts, loads = longw.start_s[full], 100 * longw.load(analysis.bitrate)[full]
            if starts.size:
                ax_total.step(*m4(np.append(starts - t0, starts[-1] - t0 + 1.0),
                                  np.append(loads, loads[-1])), where="post", color=color,
                              lw=2.0, label=f"{label}, 1 s windows")
    ax_total.set_ylabel("bus load [% of bitrate]")
    ax_total.set_title(f"bus load over time ({runs[0][1].mode} frame lengths, "
                       f"{runs[0][1].bitrate / 1000:g} kbit/s)")
    ax_total.set_ylim(bottom=0)
    ax_total.legend(fontsize=8, loc="lower right", ncol=2)
    ax_cmd.set_ylabel("command load [% of bitrate]")
    ax_cmd.set_xlabel("time since first frame of each run [s]")
    ax_cmd.set_title("controller-to-actuator traffic (TractionCommand + SteeringCommand)")
    ax_cmd.set_ylim(bottom=0)
    ax_cmd.legend(fontsize=8, loc="upper right")
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------- markdown


def render_markdown(runs: Sequence[tuple[str, Analysis]], comparison: dict[str, Any] | None,
                    figures: dict[str, str]) -> str:
    first = runs[0][1]
    lines = ["# Bus-load report", ""]
    lines.append(f"Bitrate {first.bitrate:,.0f} bit/s; frame lengths in **{first.mode}** mode "
                 "(see *Definitions* below).")
    lines.append("")
    lines += ["| run | log | duration [s] | frames | bits | mean load | peak 100 ms | peak 1 s "
              "| error frames |", "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for label, a in runs:
        lines.append(f"| {label} | `{a.source}` | {a.duration_s:.3f} | {a.frames:,} | "
                     f"{a.bits:,} | {_pct(a.load(a.bits))} | {_pct(a.peak_load(0.1))} | "
                     f"{_pct(a.peak_load(1.0))} | {a.error_frames} |")
    lines.append("")
    for label, a in runs:
        if a.timestamp_jump_count:
            worst = a.timestamp_jumps[0]
            lines += [f"**{label}: the timestamps jump {a.timestamp_jump_count} time(s)**, the "
                      f"longest from {worst['from_s']:.6g} s to {worst['to_s']:.6g} s without a "
                      "frame (a clock glitch?): those windows are not listed, and the duration "
                      "from the timestamps includes the jump (`hil busload --duration` gives "
                      "the mean load over the real length).", ""]

    lines += ["## Per message class", ""]
    for message_class in MESSAGE_CLASSES:
        if not any(a.by_class[message_class]["frames"] for _, a in runs):
            continue
        lines += [f"### {CLASS_TITLES[message_class]}", "",
                  "| run | frames | bits | mean load | peak load 100 ms | peak load 1 s "
                  "| share of the traffic |", "|---|---:|---:|---:|---:|---:|---:|"]
        for label, a in runs:
            c = a.by_class[message_class]
            share = c["share_of_traffic"]
            lines.append(f"| {label} | {c['frames']:,} | {c['bits']:,} | {_pct(c['load'])} | "
                         f"{_pct(a.peak_load(0.1, message_class))} | "
                         f"{_pct(a.peak_load(1.0, message_class))}"
                         f" | {'n/a' if share is None else f'{100 * share:.1f} %'} |")
        lines.append("")

    lines += ["## Per CAN ID", ""]
    for label, a in runs:
        lines += [f"**{label}**", "", "| ID | class | frames | bits | mean load |",
                  "|---|---|---:|---:|---:|"]
        for key, entry in a.by_id.items():
            lines.append(f"| {key} | {entry['class']} | {entry['frames']:,} | "
                         f"{entry['bits']:,} | {_pct(entry['load'])} |")
        lines.append("")

    if comparison is not None:
        ev, pe = runs[0][0], runs[1][0]
        lines += [f"## Savings: {ev} against {pe}", "",
                  f"saved = {pe} − {ev}; the fraction is of the {pe} figure.", "",
                  f"| class | frames {ev} | frames {pe} | frames saved | bits {ev} | "
                  f"bits {pe} | bits saved |", "|---|---:|---:|---:|---:|---:|---:|"]
        rows = [("**total**", comparison["total"]["frames"], comparison["total"]["bits"])]
        rows += [(ch, comparison["by_class"][ch]["frames"], comparison["by_class"][ch]["bits"])
                 for ch in MESSAGE_CLASSES if comparison["by_class"][ch]["frames"]["periodic"]
                 or comparison["by_class"][ch]["frames"]["event"]]
        for name, frames, bits in rows:
            lines.append(f"| {name} | {frames['event']:,} | {frames['periodic']:,} | "
                         f"{_saving_cell(frames)} | {bits['event']:,} | {bits['periodic']:,} | "
                         f"{_saving_cell(bits)} |")
        cmd = comparison["commands_bits"]
        lines += ["", f"Commands (T + δ) bits: {cmd['event']:,} against {cmd['periodic']:,}, "
                  f"saved {_saving_cell(cmd)}.", ""]

    lines += _authentication_lines(runs, comparison)

    lines += ["## Transmissions of the commands (paper Table 3)", ""]
    known = all(a.transmissions is not None for _, a in runs)
    if known:
        lines += ["TST = the law's transmissions (triggers.csv kind `trigger`; the same as "
                  "metrics.json `tst_t`/`tst_delta`). The bus also carries the *stop frame* "
                  "(the neutral T = 0 N that ends a run, kind `neutral`) and arming re-sends "
                  "(kind `arming`): they count in the bits above, not in TST. "
                  "Time-triggered = one transmission per "
                  f"{SAMPLE_PERIOD_S * 1000:.0f} ms sample over the run's duration.", "",
                  "| | duration [s] | TST-T | TST-δ | command frames T / δ | of which stop "
                  "frames T / δ | arming re-sends T / δ |", "|---|---:|---:|---:|---:|---:|---:|"]
        for label, a in runs:
            tr = a.transmissions
            assert tr is not None, "known: every run has them"
            lines.append(f"| {label} | {_duration(a):.2f} | {a.tst('traction'):,} | "
                         f"{a.tst('steering'):,} | {a.by_class['traction']['frames']:,} / "
                         f"{a.by_class['steering']['frames']:,} | "
                         f"{tr.stop_frames('traction')} / {tr.stop_frames('steering')} | "
                         f"{tr.arming_frames('traction')} / {tr.arming_frames('steering')} |")
    else:
        lines += ["TST = command frames in the log (no triggers.csv beside it: a run's stop "
                  "frame and any arming re-sends are included; inside a run folder the "
                  "report tells them apart). Time-triggered = one frame per "
                  f"{SAMPLE_PERIOD_S * 1000:.0f} ms sample over the same duration.", "",
                  "| | duration [s] | TST-T | TST-δ |", "|---|---:|---:|---:|"]
        for label, a in runs:
            lines.append(f"| {label} (this log) | {_duration(a):.2f} | {a.tst('traction'):,} | "
                         f"{a.tst('steering'):,} |")
    blank = " | | |" if known else ""
    lines.append(f"| time-triggered, same duration as {runs[0][0]} | {_duration(first):.2f} | "
                 f"{first.time_triggered_count():,} | {first.time_triggered_count():,} |{blank}")
    lines.append(f"| paper, ET-ACC | 50 | {PAPER_TST['traction']} | {PAPER_TST['steering']} |"
                 f"{blank}")
    lines.append(f"| paper, time-triggered | 50 | {PAPER_TIME_TRIGGERED_TST:,} | "
                 f"{PAPER_TIME_TRIGGERED_TST:,} |{blank}")
    lines.append("")

    lines += ["## Inter-event times", "",
              ("Between consecutive TST instants (the law's triggers)." if known else
               "Between consecutive command frames in the log."), "",
              "| run | command | intervals | min [s] | median [s] | mean [s] | max [s] |",
              "|---|---|---:|---:|---:|---:|---:|"]
    for label, a in runs:
        for command in ("traction", "steering"):
            dt = a.interevent_s(command)
            if dt.size == 0:
                lines.append(f"| {label} | {command} | 0 | | | | |")
                continue
            lines.append(f"| {label} | {command} | {dt.size:,} | {dt.min():.4f} | "
                         f"{np.median(dt):.4f} | {dt.mean():.4f} | {dt.max():.4f} |")
    lines.append("")
    if "interevent" in figures:
        lines += [f"![inter-event times]({figures['interevent']})", ""]
    if "load_over_time" in figures:
        lines += ["## Load over time", "", f"![bus load over time]({figures['load_over_time']})",
                  ""]

    lines += ["## Definitions", "",
              "* **exact** frame length: SOF..CRC bit image with CRC-15 (0x4599), stuff bits "
              "after 5 equal bits (the stuff bit starts the next run), plus the 13-bit trailer; "
              "**worst**: 55 + 10n (standard) / 80 + 10n (extended) bits; **nostuff**: "
              "47 + 8n / 67 + 8n. Same as can-utils `canframelen` / `canbusload -e`.",
              "* **duration**: last minus first frame timestamp of the log (or `--duration`).",
              "* **mean load** = bits / (bitrate × duration); **peak load** = the largest "
              "bits / (bitrate × w) over windows of w = 100 ms and 1 s starting at the first "
              "frame; **share of the traffic** = the class's bits / all bits.",
              "* Message classes from the DBC (`hil.common.codec.Codec().message_class`); unknown "
              "and extended IDs are *other*.", ""]
    return "\n".join(lines)


def _authentication_lines(runs: Sequence[tuple[str, Analysis]],
                          comparison: dict[str, Any] | None) -> list[str]:
    """What SecOC cost in each run, beside what event triggering saved."""
    present = [(label, a) for label, a in runs if a.authentication is not None]
    if not present:
        return []
    lines = ["## What authentication costs (SecOC)", "",
             "Bits of the SecOC freshness and MACs (secured frames against the same frames "
             "without them, CRC recomputed) and of the frames that exist only for SecOC "
             "(the state authenticator, the handshake); exact bit counts of the logged "
             "frames.", "",
             "| run | message | frames | bits | bits without SecOC | SecOC bits | SecOC load |",
             "|---|---|---:|---:|---:|---:|---:|"]
    for label, a in present:
        auth = a.authentication
        if auth is None:  # (filtered above)
            continue
        for name, row in auth["by_message"].items():
            lines.append(f"| {label} | {name} ({row['id']}) | {row['frames']:,} | "
                         f"{row['bits']:,} | {row['bits_without_secoc']:,} | "
                         f"{row['secoc_bits']:,} | {_pct(a.load(row['secoc_bits']))} |")
        total = auth["total"]
        share = total["secoc_bits"] / a.bits if a.bits else None
        lines.append(f"| {label} | **total** | {total['frames']:,} | {total['bits']:,} | "
                     f"{total['bits_without_secoc']:,} | **{total['secoc_bits']:,}** "
                     f"({'n/a' if share is None else f'{100 * share:.1f} %'} of the traffic) | "
                     f"**{_pct(a.load(total['secoc_bits']))}** |")
    lines.append("")
    if comparison is not None:
        ev = runs[0][1].authentication
        saved = comparison["total"]["bits"]["saved"]
        lines += [f"Event triggering saved {saved:,} bits against the periodic baseline; "
                  + (f"authentication cost {ev['total']['secoc_bits']:,} bits in the "
                     f"{runs[0][0]} run." if ev is not None else ""), ""]
    return lines


# --------------------------------------------------------------------------- writers


def _write_json(path: Path, doc: Any) -> None:
    """``json.dumps(doc, indent=1)`` written as it is encoded: a long run's window
    lists never become one string (nor the encoder's list of its pieces)."""
    with open(path, "w") as handle:
        json.dump(doc, handle, indent=1)


def report_json(runs: Sequence[tuple[str, Analysis]],
                comparison: dict[str, Any] | None) -> dict[str, Any]:
    """JSON of the first run (the ``--json`` schema) plus the others and the savings."""
    doc = runs[0][1].to_json()
    doc["label"] = runs[0][0]
    if len(runs) > 1:
        doc["compare"] = {label: a.to_json() for label, a in runs[1:]}
        doc["savings"] = comparison
    return doc


def write_report(analyses: Sequence[Analysis], labels: Sequence[str], out_dir: str | Path,
                 plots: bool = True, interevent: str = "interevent.png",
                 draw_interevent: bool = True) -> Path:
    """Write busload.md, busload.json and the PNGs into ``out_dir``; return the .md path.

    ``interevent``: the inter-event figure's file name; ``draw_interevent=False``
    links an existing one (a run folder's ``inter_event.png``) without drawing it."""
    if not analyses:
        raise ValueError("no analysis to report")
    if len(labels) < len(analyses):
        raise ValueError(f"need {len(analyses)} labels, got {list(labels)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs = list(zip(labels, analyses))
    comparison = compare(analyses[0], analyses[1]) if len(analyses) > 1 else None
    figures: dict[str, str] = {}
    if plots:
        if draw_interevent:
            plot_interevent(runs, out / interevent)
        if (out / interevent).is_file():
            figures["interevent"] = interevent
        figures["load_over_time"] = plot_load_over_time(runs, out / "load_over_time.png").name
    _write_json(out / "busload.json", report_json(runs, comparison))
    md = out / "busload.md"
    md.write_text(render_markdown(runs, comparison, figures))
    logger.info("bus-load report written to %s", md)
    return md


def find_bus_log(run_dir: str | Path) -> Path:
    run_dir = Path(run_dir)
    for name in BUS_LOG_NAMES:
        if (run_dir / name).is_file():
            return run_dir / name
    raise FileNotFoundError(f"no bus log ({', '.join(BUS_LOG_NAMES)}) in {run_dir}")


def detect_trigger_mode(table) -> str | None:
    """The controller's trigger mode ("event" / "periodic") as its heartbeats on
    the bus say (majority of the decodable ``ControllerHeartbeat`` frames), or None."""
    try:
        import can

        from hil.common.codec import Codec, ControllerHeartbeat, FrameError

        codec = Codec()
        heartbeat_id = codec.frame_id("ControllerHeartbeat")
    except Exception:  # noqa: BLE001 - no codec / DBC: no label from the bus
        return None
    votes = {"event": 0, "periodic": 0}
    for k in np.flatnonzero((table.arbitration_id == heartbeat_id) & ~table.is_extended)[:200]:
        msg = can.Message(arbitration_id=heartbeat_id, is_extended_id=False,
                          data=bytes(table.data[k, :int(table.dlc[k])]))
        try:
            frame = codec.decode(msg)
        except FrameError:
            continue
        if isinstance(frame, ControllerHeartbeat) and frame.trigger_mode in votes:
            votes[frame.trigger_mode] += 1
    if not any(votes.values()):
        return None
    return max(votes, key=lambda mode: votes[mode])


def write_run_report(run_dir: str | Path, bitrate: int, compare_dir: str | Path | None = None,
                     labels: Sequence[str] | None = None, mode: str = "exact",
                     plots: bool = True) -> Path:
    """Report for a ``hil run`` folder: analyses ``run_dir/bus.log`` (and the baseline
    ``compare_dir/bus.log``) and writes ``run_dir/busload.md`` (+ .json, PNGs).

    ``labels=None``: each run is labelled by the trigger mode its controller
    heartbeats carry ("event" / "periodic"), else "run" / "baseline"."""
    logs = [find_bus_log(run_dir)] + ([find_bus_log(compare_dir)] if compare_dir is not None
                                      else [])
    # each log in one streamed pass (its memory bounded by its windows and command frames)
    analyses = [analyse_streamed(log, bitrate, mode=mode, sample_ids=_heartbeat_ids())
                for log in logs]
    if labels is None:
        labels = []
        for analysis, fallback in zip(analyses, ("run", "baseline")):
            label = detect_trigger_mode(analysis.sample_frames) or fallback
            labels.append(label if label not in labels else f"{label} ({fallback})")
    analyses = [analysis.with_run(*run_transmissions(folder))
                for analysis, folder in zip(analyses, [run_dir, compare_dir])]
    # the run folder's one inter-event figure (hil.runner.finalize draws the run's own;
    # with a baseline it is drawn again, both runs on it)
    figure = Path(run_dir) / RUN_INTEREVENT
    return write_report(analyses, list(labels)[:len(analyses)], run_dir, plots=plots,
                        interevent=RUN_INTEREVENT,
                        draw_interevent=compare_dir is not None or not figure.is_file())


def run_transmissions(run_dir: str | Path | None) -> tuple[Any, float | None]:
    """(CommandTransmissions, duration_s) of a run folder from its triggers.csv and
    run.json; (None, None) for what is not a run folder (a bare log's folder).
    A triggers.csv that does not read raises ValueError naming it."""
    if run_dir is None or not (Path(run_dir) / "triggers.csv").is_file():
        return None, None
    run_dir = Path(run_dir)
    duration = None
    try:
        info = json.loads((run_dir / "run.json").read_text())
        value = info.get("duration_s")
        duration = float(value) if isinstance(value, (int, float)) else None
    except (OSError, ValueError, AttributeError):
        pass
    return read_transmissions(run_dir), duration


def _heartbeat_ids() -> tuple[int, ...]:
    """The controller heartbeat's ID (the frames :func:`detect_trigger_mode` reads)."""
    try:
        from hil.common.codec import Codec

        return (Codec().frame_id("ControllerHeartbeat"),)
    except Exception:  # noqa: BLE001 - no codec / DBC: no label from the bus
        return ()


def write_car_bus_report(run_dir: str | Path, bitrate: int, logs: Sequence[tuple[str, Path]],
                         names: dict[int, str] | None = None, title: str = "the car") -> Path:
    """What a chain's car buses carry (``car_busload.md`` and ``.json`` in
    ``run_dir``): per bus the load, per ID the frames, frames per second, bits
    and the mean period. Every ID is 'other' here (the car's IDs are not the
    project DBC's; ``names``: address -> message name from the car's DBC)."""
    names = names or {}
    run_dir = Path(run_dir)
    buses = []
    lines = [f"# Car bus load: {title}", "",
             f"Bitrate {bitrate:,} bit/s, frame lengths in exact mode (stuff bits counted). "
             "The car's ECUs need these frames at a fixed cadence whatever the link's "
             "triggers do: the saving of event triggering is on the link (busload.md).", ""]
    for label, path in logs:
        analysis = analyse_streamed(path, bitrate, mode="exact", classify=other)
        duration = analysis.duration_s
        ids = []
        for key, entry in sorted(analysis.by_id.items()):
            standard = len(key) <= 5  # "0x%03X" (extended IDs: "0x%08X")
            frames = entry["frames"]
            ids.append({"id": key, "name": names.get(int(key, 16), "") if standard else "",
                        "frames": frames, "bits": entry["bits"],
                        "frames_per_s": frames / duration if duration > 0 else None,
                        "mean_period_ms": 1000.0 * duration / (frames - 1)
                        if frames > 1 and duration > 0 else None})
        buses.append({"bus": label, "log": path.name, "duration_s": duration,
                      "frames": analysis.frames, "bits": analysis.bits,
                      "mean_load": analysis.load(analysis.bits),
                      "peak_load_100ms": analysis.peak_load(0.1), "ids": ids})
        lines += [f"## {label} (`{path.name}`)", "",
                  f"{analysis.frames:,} frames in {duration:.3f} s, mean load "
                  f"{_pct(analysis.load(analysis.bits))}, peak 100 ms "
                  f"{_pct(analysis.peak_load(0.1))}.", "",
                  "| ID | message | frames | frames/s | mean period [ms] | bits |",
                  "|---|---|---:|---:|---:|---:|"]
        for entry in ids:
            lines.append(f"| {entry['id']} | {entry['name']} | {entry['frames']:,} | "
                         f"{_fixed(entry['frames_per_s'])} | {_fixed(entry['mean_period_ms'])} | "
                         f"{entry['bits']:,} |")
        lines.append("")
    _write_json(run_dir / "car_busload.json",
                {"schema_version": 1, "bitrate": bitrate, "title": title, "buses": buses})
    md = run_dir / "car_busload.md"
    md.write_text("\n".join(lines))
    return md


# --------------------------------------------------------------------------- N runs, one page

#: file stem of the page comparing several run folders (``.md``, ``.json``, ``.png``)
COMPARE_PAGE = "busload_compare"
COMPARE_SCHEMA_VERSION = 1  # of busload_compare.json (docs/busload.md)
#: metrics.json keys on the page: (key, row title, digits)
COMPARE_METRICS = (("tst_t", "TST-T (triggers, metrics.json)", None),
                   ("tst_delta", "TST-δ (triggers, metrics.json)", None),
                   ("mte_le_m", "MTE-L_e [m]", 4), ("mte_psi_rad", "MTE-ψ_e [rad]", 4),
                   ("cross_track_mean_m", "cross-track mean from 5 s [m]", 4),
                   ("cross_track_max_m", "cross-track max from 5 s [m]", 4),
                   ("along_track_mean_m", "along-track mean (absolute) from 5 s [m]", 4),
                   ("along_track_bias_m", "along-track bias (− behind) [m]", 4),
                   ("heading_path_mean_rad", "heading to the path tangent, mean [rad]", 4),
                   ("diverged_at_s", "diverged (lost the path) at [s]", 2),
                   ("delta_chatter_rad", "δ chatter: largest 1 s peak-to-peak from 20 s [rad]", 4),
                   ("delta_max_step_rad", "largest δ step from 10 s [rad]", 4))
#: the same against a re-timed reference: rows only when a run has one
COMPARE_RETIMED_METRICS = (
    ("mte_le_retimed_m", "MTE-L_e, re-timed reference [m]", 4),
    ("mte_psi_retimed_rad", "MTE-ψ_e, re-timed reference [rad]", 4),
    ("cross_track_mean_retimed_m", "cross-track mean, re-timed reference [m]", 4),
    ("cross_track_max_retimed_m", "cross-track max, re-timed reference [m]", 4),
    ("along_track_mean_retimed_m", "along-track mean, re-timed reference [m]", 4),
    ("heading_path_mean_retimed_rad", "heading to the tangent, re-timed reference [rad]", 4))
#: a chain run's car-port clamps (metrics.json ``car_clamps``): (frames key, clamped key, title)
COMPARE_CLAMPS = (("steering_frames", "steering_clamped", "car port: steering frames clamped"),
                  ("accel_frames", "accel_clamped", "car port: acceleration frames clamped"))


class RunFolderError(InputError):
    """A folder that is not a readable ``hil run`` folder; the message is one line
    that names it."""


def _run_info(run_dir: Path) -> dict[str, Any]:
    if not run_dir.is_dir():
        raise RunFolderError(f"{run_dir}: no such run folder")
    info_path = run_dir / "run.json"
    if not info_path.is_file():
        raise RunFolderError(f"{run_dir}: not a hil run folder (no run.json)")
    try:
        info = json.loads(info_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RunFolderError(f"{info_path}: unreadable ({exc})") from None
    if not isinstance(info, dict) or not all(
            isinstance(info.get(key), str) for key in ("controller", "trigger_mode", "scenario")):
        raise RunFolderError(f"{info_path}: not a hil run's run.json (needs the strings "
                             "controller, trigger_mode and scenario)")
    return info


def _run_metrics(run_dir: Path) -> dict[str, Any]:
    path = run_dir / "metrics.json"
    try:
        metrics = json.loads(path.read_text())
    except FileNotFoundError:
        raise RunFolderError(f"{run_dir}: no metrics.json (the run did not finish)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RunFolderError(f"{path}: unreadable ({exc})") from None
    if not isinstance(metrics, dict):
        raise RunFolderError(f"{path}: not a hil run's metrics.json (not an object)")
    return metrics


def _load_compared_run(run_dir: Path, bitrate: float, mode: str,
                       duration_s: float | None) -> dict[str, Any]:
    """One run folder: run.json, metrics.json and the analysis of its bus log."""
    from hil.common.framelen import FrameLengthError

    from .logfile import LogFileError

    info = _run_info(run_dir)
    metrics = _run_metrics(run_dir)
    try:
        log = find_bus_log(run_dir)
    except FileNotFoundError as exc:
        raise RunFolderError(str(exc)) from None
    try:
        analysis = analyse_streamed(log, bitrate, mode=mode, duration_s=duration_s,
                                    sample_ids=_heartbeat_ids())
    except (LogFileError, FrameLengthError, OSError, ValueError) as exc:
        text = str(exc)
        raise RunFolderError(text if text.startswith(str(log)) else f"{log}: {text}") from None
    on_bus = detect_trigger_mode(analysis.sample_frames)
    if on_bus is not None and on_bus != info["trigger_mode"]:
        # run.json and the bus log are of different runs (copied together by hand?)
        raise RunFolderError(f"{run_dir}: run.json says trigger mode {info['trigger_mode']!r}, "
                             f"the controller heartbeats in {log.name} say {on_bus!r}")
    return {"dir": run_dir, "log": log, "info": info, "metrics": metrics, "analysis": analysis}


def _busload_summary(a: Analysis) -> dict[str, Any]:
    return {"duration_s": a.duration_s, "frames": a.frames, "bits": a.bits,
            "load": a.load(a.bits),
            "peak_load": {"0.1s": a.peak_load(0.1), "1s": a.peak_load(1.0)},
            "commands_load": a.load(a.by_class["traction"]["bits"]
                                    + a.by_class["steering"]["bits"]),
            "by_class": {name: {key: a.by_class[name][key]
                                for key in ("frames", "bits", "load", "peak_load")}
                         for name in MESSAGE_CLASSES}}


def compare_runs(run_dirs: Sequence[str | Path], bitrate: float, mode: str = "exact",
                 duration_s: float | None = None) -> dict[str, Any]:
    """The N-run comparison (the ``busload_compare.json`` document) of ``hil run``
    folders of one scenario. Labels are "controller (trigger mode)" from each
    run.json (the folder name added where two would be equal); the baseline of the
    savings is the first run whose trigger mode is periodic (none: no savings).
    Raises :class:`RunFolderError` (one line) for a missing or foreign folder, or
    folders of different scenarios."""
    if not run_dirs:
        raise RunFolderError("no run folder to compare")
    runs = [_load_compared_run(Path(d), bitrate, mode, duration_s) for d in run_dirs]
    scenarios = {r["info"]["scenario"] for r in runs}
    if len(scenarios) > 1:
        named = ", ".join(f"{r['info']['scenario']} in {r['dir']}" for r in runs)
        raise RunFolderError(f"the runs are of different scenarios ({named}); compare runs of "
                             "one scenario")
    bases = [f"{r['info']['controller']} ({r['info']['trigger_mode']})" for r in runs]
    resolved = [r["dir"].resolve() for r in runs]
    twice = next((r["dir"] for k, r in enumerate(runs) if resolved[k] in resolved[:k]), None)
    if twice is not None:
        raise RunFolderError(f"{twice}: given twice")
    labels = [base if bases.count(base) == 1
              else f"{r['info']['controller']} ({r['info']['trigger_mode']}, {r['dir'].name})"
              for base, r in zip(bases, runs)]
    # folders of one name in different places: their paths tell them apart
    labels = [label if labels.count(label) == 1
              else f"{r['info']['controller']} ({r['info']['trigger_mode']}, {r['dir']})"
              for label, r in zip(labels, runs)]
    baseline = next((k for k, r in enumerate(runs) if r["info"]["trigger_mode"] == "periodic"),
                    None)
    doc: dict[str, Any] = {
        "schema_version": COMPARE_SCHEMA_VERSION, "bitrate": bitrate, "mode": mode,
        "scenario": runs[0]["info"]["scenario"],
        "baseline": None if baseline is None else labels[baseline], "runs": []}
    for label, run in zip(labels, runs):
        info, metrics, analysis = run["info"], run["metrics"], run["analysis"]
        doc["runs"].append({
            "label": label, "dir": str(run["dir"]), "log": str(run["log"]),
            "controller": info["controller"], "trigger_mode": info["trigger_mode"],
            "scenario": info["scenario"], "run_duration_s": info.get("duration_s"),
            "interrupted": bool(info.get("interrupted", False)),
            "fault": metrics.get("fault"), "metrics_error": metrics.get("error"),
            "busload": _busload_summary(analysis),
            "savings": None if baseline is None
            else compare(analysis, runs[baseline]["analysis"]),
            "metrics": {key: metrics.get(key) for key, _, _ in COMPARE_METRICS},
            "retimed_metrics": {key: metrics.get(key) for key, _, _ in COMPARE_RETIMED_METRICS
                                if key in metrics},
            "car": info.get("car"),
            "car_clamps": metrics.get("car_clamps"),
            # a folder of before the verdict (no ``divergence``) has no verdict to show
            "verdict": metrics.get("divergence") is not None})
    return doc


def _saving_short(entry: dict[str, Any] | None) -> str:
    if entry is None:
        return "n/a"
    return _saving_cell(entry)


def _metric_cell(value: Any, digits: int | None) -> str:
    if value is None:
        return "n/a"
    if digits is None:
        return _num(value)
    return f"{value:.{digits}f}"


def _verdict_cell(run: dict[str, Any]) -> str:
    at = run["metrics"].get("diverged_at_s")
    if at is not None:
        return f"**{at:.2f}**"
    return "no" if run.get("verdict", True) else "n/a"


def _clamp_cell(clamps: dict[str, Any] | None, frames_key: str, clamped_key: str) -> str:
    if not clamps or clamps.get(frames_key) is None:
        return "n/a"
    frames, clamped = int(clamps[frames_key]), int(clamps.get(clamped_key) or 0)
    share = f" ({100.0 * clamped / frames:.1f} %)" if frames else ""
    return f"{clamped:,} of {frames:,}{share}"


def render_compare_markdown(doc: dict[str, Any], figure: str | None = None,
                            command: str | None = None,
                            extra_figures: Sequence[str] = ()) -> str:
    """The page: one table, a column per run (law, trigger mode, frames and bits
    per message class, loads, savings against the periodic run, the indices and
    the chatter), then the figure."""
    runs = doc["runs"]
    lines = [f"# Bus load and chatter: {len(runs)} runs of the {doc['scenario']} scenario", ""]
    if command:
        lines += [f"`{command}`", ""]
    lines += [f"Bitrate {doc['bitrate']:,.0f} bit/s, frame lengths in **{doc['mode']}** mode "
              "(as busload.md). Savings = baseline − run, as a fraction of the baseline "
              f"(baseline: **{doc['baseline'] or 'none, no periodic run'}**).", ""]
    durations = {round(r["busload"]["duration_s"], 6) for r in runs}
    if len(durations) > 1:
        lines += ["**The runs span different durations**: counts are compared as they are.", ""]
    lines += ["| | " + " | ".join(r["label"] for r in runs) + " |",
              "|---|" + "---:|" * len(runs)]

    def row(title: str, cells: Sequence[str]) -> None:
        lines.append(f"| {title} | " + " | ".join(cells) + " |")

    row("law", [r["controller"] for r in runs])
    row("trigger mode", [r["trigger_mode"] for r in runs])
    row("folder", [f"`{r['dir']}`" for r in runs])
    row("log duration [s]", [f"{r['busload']['duration_s']:.3f}" for r in runs])
    present = [c for c in MESSAGE_CLASSES
               if any(r["busload"]["by_class"][c]["frames"] for r in runs)]
    for c in present:
        row(f"frames {CLASS_TITLES[c]}", [f"{r['busload']['by_class'][c]['frames']:,}"
                                          for r in runs])
    row("**frames, all**", [f"**{r['busload']['frames']:,}**" for r in runs])
    for c in present:
        row(f"bits {CLASS_TITLES[c]}", [f"{r['busload']['by_class'][c]['bits']:,}"
                                        for r in runs])
    row("**bits, all**", [f"**{r['busload']['bits']:,}**" for r in runs])
    row("mean load", [_pct(r["busload"]["load"]) for r in runs])
    row("peak load, 100 ms windows", [_pct(r["busload"]["peak_load"]["0.1s"]) for r in runs])
    row("peak load, 1 s windows", [_pct(r["busload"]["peak_load"]["1s"]) for r in runs])
    row("mean load of T + δ", [_pct(r["busload"]["commands_load"]) for r in runs])

    def saved(path: Sequence[str]) -> list[str]:
        cells = []
        for r in runs:
            entry = r["savings"]
            for key in path:
                entry = None if entry is None else entry[key]
            cells.append("baseline" if r["label"] == doc["baseline"] else _saving_short(entry))
        return cells

    row("T frames saved", saved(("by_class", "traction", "frames")))
    row("δ frames saved", saved(("by_class", "steering", "frames")))
    row("T + δ bits saved", saved(("commands_bits",)))
    row("all frames saved", saved(("total", "frames")))
    row("all bits saved", saved(("total", "bits")))
    for key, title, digits in COMPARE_METRICS:
        row(title, [_metric_cell(r["metrics"].get(key), digits) if key != "diverged_at_s"
                    else _verdict_cell(r) for r in runs])
    for key, title, digits in COMPARE_RETIMED_METRICS:
        if any(key in r.get("retimed_metrics", {}) for r in runs):
            row(title, [_metric_cell(r.get("retimed_metrics", {}).get(key), digits)
                        for r in runs])
    if any(r.get("car_clamps") for r in runs):
        row("car", [r.get("car") or "—" for r in runs])
        for frames_key, clamped_key, title in COMPARE_CLAMPS:
            row(title, [_clamp_cell(r.get("car_clamps"), frames_key, clamped_key)
                        for r in runs])
    notes = [f"{r['label']}: {what}" for r in runs for what in (
        f"controller fault {r['fault']}" if r["fault"] else None,
        "interrupted" if r["interrupted"] else None,
        f"no indices ({r['metrics_error']})" if r["metrics_error"] else None) if what]
    lines.append("")
    if notes:
        lines += ["Notes: " + "; ".join(notes) + ".", ""]
    if figure:
        lines += [f"![frames, bits and load per message class, and the δ chatter, per run]"
                  f"({figure})", ""]
    for extra in extra_figures:
        lines += [f"![the runs' paths and path-frame errors side by side]({extra})", ""]
    lines += ["Frames and bits are counted in each run's bus log (`hil busload LOG` gives the "
              "same numbers); TST-T/TST-δ are the law's triggers from metrics.json (the bus "
              "also carries the controller's stop sequence, a neutral T frame). The tracking "
              "indices are those of metrics.json (a car run's on the car's ground truth; "
              "cross-track, along-track and heading against the reference's tangent, "
              "docs/simulation.md); `diverged` is the run's verdict (`diverged_at_s`). The "
              "car port's clamps count the car's command frames the port changed (its "
              "limits). δ chatter (`delta_chatter_rad`) and the largest step "
              "(`delta_max_step_rad`) are of the δ the link held (what a plant applies); "
              "n/a when the run has no sample from 20 s (10 s) on.", ""]
    return "\n".join(lines)


def plot_compare(doc: dict[str, Any], path: Path) -> Path:
    """Bars per run: frames and bits per message class, mean/peak load, δ chatter."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = doc["runs"]
    present = [c for c in MESSAGE_CLASSES
               if any(r["busload"]["by_class"][c]["frames"] for r in runs)] or ["other"]
    width = 0.8 / len(runs)
    fig, axes = plt.subplots(2, 2, figsize=(12, 7.5), constrained_layout=True)
    x = np.arange(len(present))
    for panel, (key, scale, title, unit) in zip(
            (axes[0, 0], axes[0, 1]),
            (("frames", 1.0, "frames per message class", "frames"),
             ("bits", 1e-3, "bits per message class", "kbit"))):
        for k, r in enumerate(runs):
            values = [r["busload"]["by_class"][c][key] * scale for c in present]
            bars = panel.bar(x + (k - (len(runs) - 1) / 2) * width, values, width,
                             color=f"C{k}", label=r["label"])
            panel.bar_label(bars, labels=[f"{v:,.0f}" for v in values], fontsize=7,
                            rotation=90, padding=2)
        panel.set_xticks(x, [c if c not in ("traction", "steering") else
                             f"{c} ({'T' if c == 'traction' else 'δ'})" for c in present])
        panel.set_title(f"{title} ({doc['scenario']})")
        panel.set_ylabel(unit)
        panel.margins(y=0.25)
        panel.legend(fontsize=8)
    ax_load = axes[1, 0]
    load_keys = (("mean", lambda b: b["load"]), ("peak 100 ms", lambda b: b["peak_load"]["0.1s"]),
                 ("peak 1 s", lambda b: b["peak_load"]["1s"]),
                 ("mean T + δ", lambda b: b["commands_load"]))
    x = np.arange(len(load_keys))
    for k, r in enumerate(runs):
        values = [100 * (get(r["busload"]) or 0.0) for _, get in load_keys]
        bars = ax_load.bar(x + (k - (len(runs) - 1) / 2) * width, values, width,
                           color=f"C{k}", label=r["label"])
        ax_load.bar_label(bars, labels=[f"{v:.2f}" for v in values], fontsize=7, padding=2)
    ax_load.set_xticks(x, [name for name, _ in load_keys])
    ax_load.set_ylabel(f"bus load [% of {doc['bitrate'] / 1000:g} kbit/s]")
    ax_load.set_title("bus load")
    ax_load.margins(y=0.2)
    ax_load.legend(fontsize=8)
    ax_chatter = axes[1, 1]
    chatter_keys = (("delta_chatter_rad", "1 s peak-to-peak from 20 s"),
                    ("delta_max_step_rad", "largest step from 10 s"))
    x = np.arange(len(chatter_keys))
    for k, r in enumerate(runs):
        raw = [r["metrics"][key] for key, _ in chatter_keys]
        values = [0.0 if v is None else float(v) for v in raw]
        bars = ax_chatter.bar(x + (k - (len(runs) - 1) / 2) * width, values, width,
                              color=f"C{k}", label=r["label"])
        ax_chatter.bar_label(bars, labels=["n/a" if v is None else f"{v:.4f}" for v in raw],
                             fontsize=7, padding=2)
    ax_chatter.set_xticks(x, [title for _, title in chatter_keys])
    ax_chatter.set_ylabel("applied δ [rad]")
    ax_chatter.set_title("steering chatter (metrics.json)")
    ax_chatter.margins(y=0.2)
    ax_chatter.set_ylim(bottom=0)
    ax_chatter.legend(fontsize=8)
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def write_compare_report(run_dirs: Sequence[str | Path], bitrate: float, out_dir: str | Path,
                         mode: str = "exact", duration_s: float | None = None,
                         plots: bool = True, command: str | None = None,
                         extra_figures: Sequence[str] = ()) -> Path:
    """Write ``busload_compare.md``, ``.json`` and ``.png`` (unless ``plots=False``)
    for the run folders into ``out_dir``; return the path of the .md.
    ``extra_figures``: more figures in ``out_dir`` the page links (by name)."""
    doc = compare_runs(run_dirs, bitrate, mode=mode, duration_s=duration_s)
    return write_compare_page(doc, out_dir, plots=plots, command=command,
                              extra_figures=extra_figures)


def write_compare_page(doc: dict[str, Any], out_dir: str | Path, plots: bool = True,
                       command: str | None = None, extra_figures: Sequence[str] = ()) -> Path:
    """Write the page of a :func:`compare_runs` document into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figure = plot_compare(doc, out / f"{COMPARE_PAGE}.png").name if plots else None
    (out / f"{COMPARE_PAGE}.json").write_text(json.dumps(doc, indent=1) + "\n")
    md = out / f"{COMPARE_PAGE}.md"
    md.write_text(render_compare_markdown(doc, figure, command=command,
                                          extra_figures=extra_figures))
    logger.info("bus-load comparison of %d runs written to %s", len(doc["runs"]), md)
    return md
