"""The short table a ``hil run`` ends with: the indices to 4 significant
digits, TST against the time-triggered count, and (with a periodic baseline)
the bits the commands saved on the bus.

Pure: dictionaries in (metrics.json, busload.json of the run folders), lines
out. TST and its baseline come from :mod:`hil.common.transmissions`, the same
definition metrics.json and busload.md use.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from hil.common.transmissions import saving, time_triggered_tst

#: (metrics.json key, row title)
INDEX_ROWS = (("mte_le_m", "MTE-L_e [m]"), ("mte_psi_rad", "MTE-ψ_e [rad]"),
              ("mci_t_n", "MCI-T [N]"), ("mci_delta_rad", "MCI-δ [rad]"))
TST_ROWS = (("tst_t", "traction", "TST-T"), ("tst_delta", "steering", "TST-δ"))


def sig4(value: Any, grouping: bool = True) -> str:
    """A number to 4 significant digits (an integer as it is, with thousands
    separators unless ``grouping=False``); '-' if absent."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return "-"
    if isinstance(value, int):
        return f"{value:,}" if grouping else str(value)
    return f"{value:.4g}" if math.isfinite(value) else str(value)


def percent(fraction: float | None) -> str:
    return "-" if fraction is None else f"{100.0 * fraction:+.1f} %".replace("-", "−")


def closing_table(metrics: Mapping[str, Any], busload: Mapping[str, Any] | None = None,
                  periodic_metrics: Mapping[str, Any] | None = None,
                  label: str = "this run") -> list[str]:
    """Lines of the table. ``busload``: the run's busload.json (its ``savings``
    are there when a periodic baseline was compared); ``periodic_metrics``: the
    baseline's metrics.json. Without a baseline, TST is compared with the
    time-triggered count of the run's duration (one frame per 10 ms sample)."""
    run = metrics.get("run") or {}
    duration = run.get("duration_s")
    baseline = "periodic" if periodic_metrics is not None else "time-triggered"
    rows: list[tuple[str, str, str, str]] = [("", label, baseline, "saving")]
    for key, title in INDEX_ROWS:
        rows.append((title, sig4(metrics.get(key)),
                     sig4(periodic_metrics.get(key)) if periodic_metrics else "", ""))
    for key, _command, title in TST_ROWS:
        value = metrics.get(key)
        if periodic_metrics is not None:
            other = periodic_metrics.get(key)
        elif isinstance(duration, (int, float)):
            other = time_triggered_tst(float(duration))
        else:
            other = None
        cut = (saving(value, other) if isinstance(value, int) and isinstance(other, int)
               else None)
        rows.append((title, sig4(value), sig4(other), percent(cut)))
    savings = (busload or {}).get("savings") if busload else None
    if savings:
        bits = savings.get("commands_bits") or {}
        cut = saving(bits.get("event", 0), bits.get("periodic", 0)) if bits else None
        rows.append(("command bits (T + δ)", sig4(bits.get("event")), sig4(bits.get("periodic")),
                     percent(cut)))
        total = savings.get("total") or {}
        load = total.get("load") or {}
        rows.append(("mean bus load", percent_plain(load.get("event")),
                     percent_plain(load.get("periodic")),
                     percent(saving(total["bits"]["event"], total["bits"]["periodic"])
                             if total.get("bits") else None)))
    elif busload:
        total = busload.get("total") or {}
        rows.append(("mean bus load", percent_plain(total.get("load")), "", ""))
    widths = [max(len(row[k]) for row in rows) for k in range(4)]
    lines = ["  ".join(cell.ljust(widths[0]) if k == 0 else cell.rjust(widths[k])
                       for k, cell in enumerate(row)).rstrip() for row in rows]
    if periodic_metrics is None:
        lines.append("(TST against one frame per 10 ms sample; --compare-periodic runs the "
                     "baseline and measures the bits)")
    return lines


def percent_plain(fraction: Any) -> str:
    if isinstance(fraction, bool) or not isinstance(fraction, (int, float)):
        return "-"
    return f"{100.0 * fraction:.3g} %"
