"""A PNG of the Foxglove layout's plots, drawn from an MCAP file.

    hil export runs/round --mcap runs/round/run.mcap --overview docs/watch-it.png
    hil export runs/round --mcap run.mcap --overview run.png

Reads the file back with the ``mcap`` package's reader (not the writer that
made it) and draws what the layout ``deploy/foxglove/hil-bench1.json``
shows: the trajectory (actual vs desired), L_e and ψ_e, T and δ as held on
the bus with the trigger events, the bus load per message class (1 s
windows), and the run's indices. A quick look without Foxglove, and the
picture of the README.
"""
from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Any

from .schemas import channel_topic

DPI = 110


def read_topics(path: str | Path, topics: set[str]) -> dict[str, list[tuple[float, Any]]]:
    """(log time [s], payload) of every message on ``topics``."""
    from mcap.reader import make_reader

    out: dict[str, list[tuple[float, Any]]] = defaultdict(list)
    with open(path, "rb") as handle:
        reader = make_reader(handle)
        for _, channel, message in reader.iter_messages(topics=sorted(topics)):
            out[channel.topic].append((message.log_time * 1e-9, json.loads(message.data)))
    return out


def plot_overview(mcap_path: str | Path, png_path: str | Path, *, prefix: str = "hil",
                  vehicle: str = "bench1") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def name(topic: str) -> str:
        return channel_topic(prefix, vehicle, topic)

    wanted = ("state", "controller/reference", "controller/internals", "command/traction",
              "command/steering", "controller/trigger", "busload", "run/metrics",
              "run/summary", "run/info")
    data = read_topics(mcap_path, {name(t) for t in wanted})
    if not data:
        raise ValueError(f"{mcap_path}: no channels under /{prefix}/{vehicle}/")
    starts = [series[0][0] for series in data.values() if series]
    t0 = min(starts)

    def series(topic: str, field: str, where: dict[str, Any] | None = None
               ) -> tuple[list[float], list[float]]:
        ts, values = [], []
        for t, payload in data.get(name(topic), []):
            if where and any(payload.get(k) != v for k, v in where.items()):
                continue
            value = payload
            for part in field.split("."):
                value = value.get(part) if isinstance(value, dict) else None
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                ts.append(t - t0)
                values.append(float(value))
        return ts, values

    fig, axes = plt.subplots(2, 3, figsize=(15, 8.4))
    ax = axes[0, 0]
    _, xd = series("controller/reference", "x_d_m")
    _, yd = series("controller/reference", "y_d_m")
    _, x = series("state", "x_m")
    _, y = series("state", "y_m")
    ax.plot(xd, yd, "k--", lw=1.4, label="desired (x_d, y_d)")
    ax.plot(x, y, color="tab:red", lw=1.2, label="actual (state frames)")
    ax.set(xlabel="x [m]", ylabel="y [m]", title="trajectory")
    ax.axis("equal")
    ax.legend(loc="best", fontsize=8)

    ax = axes[0, 1]
    ax.plot(*series("controller/internals", "distance_error_m"), lw=1.0, label="L_e [m]")
    ax2 = ax.twinx()
    ax2.plot(*series("controller/internals", "heading_error_rad"), color="tab:orange", lw=1.0,
             label="ψ_e [rad]")
    ax.set(xlabel="t [s]", ylabel="L_e [m]", title="tracking errors")
    ax2.set_ylabel("ψ_e [rad]")
    ax.legend(loc="upper right", fontsize=8)
    ax2.legend(loc="lower right", fontsize=8)

    for ax, command, topic, field, law, unit in (
            (axes[1, 0], "traction", "command/traction", "traction_n", "traction_law_n", "N"),
            (axes[1, 1], "steering", "command/steering", "steering_rad", "steering_law_rad",
             "rad")):
        ax.plot(*series("controller/internals", law), color="0.65", lw=0.8,
                label="law (every sample; view clipped to the bus range)")
        held_t, held = series(topic, field)
        ax.step(held_t, held, where="post", color="tab:blue", lw=1.1, label="held on the bus")
        if held:  # the view follows what the bus carried (the law may ask far more)
            low, high = min(held), max(held)
            pad = 0.15 * (high - low) or 1.0
            ax.set_ylim(low - pad, high + pad)
        events_t, events_v = series("controller/trigger", "value",
                                    {"command": command, "kind": "trigger"})
        ax.plot(events_t, events_v, "|", color="tab:red", ms=7,
                label=f"trigger events ({len(events_t)})")
        symbol = "T" if command == "traction" else "δ"
        ax.set(xlabel="t [s]", ylabel=f"{symbol} [{unit}]",
               title=f"{symbol}: {len(events_t)} events")
        ax.legend(loc="best", fontsize=8)

    ax = axes[0, 2]
    where = {"window_s": 1.0}
    for field, label in (("load", "total"), *((f"by_class.{message_class}.load", message_class)
                                                for message_class in ("state", "traction",
                                                                      "steering", "heartbeat",
                                                                      "status"))):
        t, v = series("busload", field, where)
        ax.step(t, [100 * x for x in v], where="pre", lw=1.4 if label == "total" else 1.0,
                color="k" if label == "total" else None, label=label)
    ax.set(xlabel="t [s]", ylabel="load [% of the bitrate]", title="bus load (1 s windows)")
    low, high = ax.get_ylim()
    ax.set_ylim(low, high + 0.35 * (high - low))  # room for the legend above the lines
    ax.legend(loc="upper right", fontsize=8, ncol=3)

    ax = axes[1, 2]
    ax.axis("off")
    lines = []
    info = data.get(name("run/info"))
    if info:
        run = info[-1][1]
        lines.append(f"{run.get('scenario')} / {run.get('controller')} / "
                     f"{run.get('trigger_mode')} ({run.get('mode')}, {run.get('clock')})")
    metrics = data.get(name("run/metrics"))
    if metrics:
        m = metrics[-1][1]
        for key, label in (("mte_le_m", "MTE-L_e [m]"), ("mte_psi_rad", "MTE-ψ_e [rad]"),
                           ("mci_t_n", "MCI-T [N]"), ("mci_delta_rad", "MCI-δ [rad]"),
                           ("tst_t", "TST-T"), ("tst_delta", "TST-δ")):
            value = m.get(key)
            if isinstance(value, (int, float)):
                lines.append(f"{label:14s} {value:.4g}")
    summary = data.get(name("run/summary"))
    if summary:
        s = summary[-1][1]
        lines.append(f"samples {s.get('samples')}, L_e rms {s.get('distance_error_rms_m'):.3f} m"
                     if isinstance(s.get("distance_error_rms_m"), float)
                     else f"samples {s.get('samples')}")
    lines.append("")
    lines.append(f"from {Path(mcap_path).name} (mcap reader)")
    ax.text(0.0, 1.0, "\n".join(lines), va="top", family="monospace", fontsize=10)
    ax.set_title("run")
    fig.suptitle(f"/{prefix}/{vehicle}: the Foxglove layout's panels")
    fig.tight_layout()
    png = Path(png_path)
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=DPI)
    plt.close(fig)
    return png
