"""The figures of a sweep, from the point table (medians and ranges over the
ψ(0) perturbations of each point), as PNGs next to the table:

``pareto_<scenario>.png``
    bus load (command bits on the wire) against MTE-L_e and MTE-ψ_e, one dot
    per point (bars: the range over its perturbations), coloured by a
    parameter; the line is the Pareto front (no other point has both less
    load and less error).
``heatmap_<scenario>_<controller>[...].png``
    two grid axes (Remark 2's a_r/b_r): median MTE-L_e, MTE-ψ_e, TST-δ, MCI-δ.
``lines_<param>_<scenario>.png``
    every index against one axis (drop rate, delay), one line per other
    setting (e.g. trigger mode), band = range over the perturbations.
``box_<scenario>.png``
    robustness: the spread of each index over the randomly perturbed plants
    (each plant's median over its ψ(0) runs), the nominal plant marked.
``supervision_<param>_<scenario>.png``
    bus engine: what the plant's supervision made of the command stream
    against one axis: frames the injection dropped and the plant counted
    lost (E2E counter gaps), frames the E2E check refused or the plant
    rejected, safe-state entries.

A one-way axis (``[oneway]``) gets its own ``lines_`` (and ``supervision_``)
figure, drawn from the points that vary it.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

LABELS = {
    "mte_le_m": "MTE-L$_e$ [m]", "mte_psi_rad": "MTE-ψ$_e$ [rad]", "mci_t_n": "MCI-T [N]",
    "mci_delta_rad": "MCI-δ [rad]", "tst_t": "TST-T [frames]", "tst_delta": "TST-δ [frames]",
    "command_bits": "command bits on the wire", "command_frames": "command frames",
}
INDICES = ("mte_le_m", "mte_psi_rad", "mci_t_n", "mci_delta_rad", "tst_t", "tst_delta")
ENGINE_STYLES = ("o-", "s--", "^:")  # line styles of the engines, in the spec's order


def _ok(points: list[dict]) -> list[dict]:
    return [p for p in points if p["n_ok"] > 0]


def _numeric(points: list[dict], name: str) -> bool:
    values = [p.get(name) for p in points]
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values) \
        and len(set(values)) > 1


def _short(name: str) -> str:
    return name.split(".", 1)[1] if "." in name else name


def pareto_front(xs: list[float], ys: list[float]) -> list[int]:
    """Indices of the points no other point dominates (less or equal in both,
    less in one), minimising both; sorted by x."""
    order = sorted(range(len(xs)), key=lambda i: (xs[i], ys[i]))
    front, best_y = [], math.inf
    for i in order:
        if ys[i] < best_y:
            front.append(i)
            best_y = ys[i]
    return front


MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")  # one per law on the Pareto plots


def _colours(points: list[dict], name: str | None):
    """(values for scatter, colour map or None, legend entries) for a parameter."""
    if name is None:
        return ["C0"] * len(points), None, []
    values: list[Any] = [p.get(name) for p in points]  # numbers if _numeric
    if _numeric(points, name):
        return [float(v) for v in values], "viridis", []
    levels = list(dict.fromkeys(str(v) for v in values))
    colour = {level: f"C{i % 10}" for i, level in enumerate(levels)}
    return [colour[str(v)] for v in values], None, [(level, colour[level]) for level in levels]


def plot_pareto(points: list[dict], colour_by: str | None, path: Path, title: str,
                x_key: str = "command_bits") -> Path | None:
    points = [p for p in _ok(points) if p.get(f"{x_key}_median") is not None]
    if not points:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(12, 5), constrained_layout=True)
    colours, cmap, legend = _colours(points, colour_by)
    xs = [p[f"{x_key}_median"] for p in points]
    scatter = None
    # several laws: one marker shape each (the colour stays the swept parameter's)
    laws = list(dict.fromkeys(p.get("controller") for p in points))
    shapes = {law: MARKERS[i % len(MARKERS)] for i, law in enumerate(laws)}
    for ax, y_key in zip(axes, ("mte_le_m", "mte_psi_rad")):
        ys = [p[f"{y_key}_median"] for p in points]
        low = [p[f"{y_key}_median"] - p[f"{y_key}_min"] for p in points]
        high = [p[f"{y_key}_max"] - p[f"{y_key}_median"] for p in points]
        ax.errorbar(xs, ys, yerr=[low, high], fmt="none", ecolor="0.7", elinewidth=0.8, zorder=1)
        for law in laws:
            mine = [i for i, p in enumerate(points) if p.get("controller") == law]
            scatter = ax.scatter([xs[i] for i in mine], [ys[i] for i in mine],
                                 c=[colours[i] for i in mine], cmap=cmap, s=36,
                                 marker=shapes[law], edgecolors="k", linewidths=0.4, zorder=2,
                                 **({"vmin": min(colours), "vmax": max(colours)}
                                    if cmap is not None else {}))
        front = pareto_front(xs, ys)
        ax.step([xs[i] for i in front], [ys[i] for i in front], where="post", color="crimson",
                lw=1.2, zorder=3, label="Pareto front")
        several = len({p.get("engine") for p in points}) > 1
        for i in front:  # name the points worth choosing from
            name = ((f"{points[i]['controller']} " if len(laws) > 1 else "")
                    + (f"{points[i]['engine']}: " if several else "") + points[i]["label"])
            ax.annotate(name, (xs[i], ys[i]), xytext=(4, 4),
                        textcoords="offset points", fontsize=6.5, color="crimson")
        if min(xs) > 0 and max(xs) / min(xs) > 10:
            ax.set_xscale("log")  # event-triggered and periodic points together
        ax.set_xlabel(LABELS[x_key])
        ax.set_ylabel(LABELS[y_key])
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    law_colour = dict(legend) if colour_by == "controller" else {}
    shape_handles = [plt.Line2D([], [], marker=shapes[law], ls="",
                                color=law_colour.get(str(law), "0.6"), markeredgecolor="k",
                                label=str(law)) for law in laws] if len(laws) > 1 else []
    if cmap is not None and scatter is not None:
        fig.colorbar(scatter, ax=axes, label=_short(colour_by or ""), shrink=0.9)
        if shape_handles:
            axes[0].legend(handles=[*shape_handles,
                                    plt.Line2D([], [], color="crimson", label="Pareto front")],
                           title="law", fontsize=8, loc="best")
    elif legend or shape_handles:
        handles = [plt.Line2D([], [], marker="o", ls="", color=c, markeredgecolor="k",
                              label=level) for level, c in legend if colour_by != "controller"]
        handles += shape_handles
        axes[1].legend(handles=[*handles,
                                plt.Line2D([], [], color="crimson", label="Pareto front")],
                       title=_short(colour_by) if colour_by and colour_by != "controller"
                       else ("law" if shape_handles else None), fontsize=8,
                       loc="best")
    fig.suptitle(f"{title}: bus load vs tracking error (median over ψ(0) perturbations, "
                 "bars: range)", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


MAX_ANNOTATED_CELLS = 10  # cells per heat-map axis up to which each shows its value
MAX_TICKS = 7  # tick labels per heat-map axis


def _tick_positions(n: int) -> list[int]:
    step = max(1, -(-n // MAX_TICKS))
    return list(range(0, n, step))


def plot_heatmap(points: list[dict], axes_names: tuple[str, str], path: Path,
                 title: str) -> Path | None:
    points = _ok(points)
    px, py = axes_names
    xs = sorted({p[px] for p in points})
    ys = sorted({p[py] for p in points})
    if len(xs) < 2 or len(ys) < 2:
        return None
    fig, axes = plt.subplots(2, 2, figsize=(11, 8.5), constrained_layout=True)
    for ax, key in zip(axes.flat, ("mte_le_m", "mte_psi_rad", "tst_delta", "mci_delta_rad")):
        cells: dict[tuple[int, int], list[float]] = {}
        for p in points:  # several points in a cell (a random sample too): their median
            value = p.get(f"{key}_median")
            if value is not None:
                cells.setdefault((ys.index(p[py]), xs.index(p[px])), []).append(value)
        grid = np.full((len(ys), len(xs)), np.nan)
        for (j, i), values in cells.items():
            grid[j, i] = float(np.median(values))
        image = ax.imshow(grid, origin="lower", cmap="magma_r", aspect="auto")
        # a dense grid (the 25 × 25 of remark2-round-10k): every few ticks, no numbers
        xt, yt = _tick_positions(len(xs)), _tick_positions(len(ys))
        ax.set_xticks(xt, [f"{xs[i]:.3g}" for i in xt])
        ax.set_yticks(yt, [f"{ys[j]:.3g}" for j in yt])
        ax.set_xlabel(_short(px))
        ax.set_ylabel(_short(py))
        ax.set_title(LABELS[key], fontsize=10)
        finite = grid[np.isfinite(grid)]
        middle = (finite.min() + finite.max()) / 2 if finite.size else 0.0
        annotate = len(xs) <= MAX_ANNOTATED_CELLS and len(ys) <= MAX_ANNOTATED_CELLS
        for (j, i), value in np.ndenumerate(grid):
            if annotate and np.isfinite(value):
                text = f"{value:.0f}" if abs(value) >= 100 else f"{value:.3g}"
                ax.text(i, j, text, ha="center", va="center", fontsize=7,
                        color="white" if value > middle else "black")
        fig.colorbar(image, ax=ax, shrink=0.85)
    fig.suptitle(f"{title} (median over ψ(0) perturbations)", fontsize=11)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_lines(points: list[dict], x_name: str, group_names: list[str], path: Path,
               title: str) -> Path | None:
    points = _ok(points)
    if not points:
        return None
    groups: dict[tuple, list[dict]] = {}
    for p in points:
        groups.setdefault(tuple(p.get(g) for g in group_names), []).append(p)
    keys = (*INDICES, "command_bits")
    # engines told apart by the line style, the other settings by the colour
    by_engine = "engine" in group_names
    where = group_names.index("engine") if by_engine else -1
    colours: dict[tuple, str] = {}
    engines: dict[Any, str] = {}
    for group in groups:
        rest = tuple(v for j, v in enumerate(group) if j != where)
        colours.setdefault(rest, f"C{len(colours) % 10}")
        if by_engine:
            engines.setdefault(group[where], ENGINE_STYLES[len(engines) % len(ENGINE_STYLES)])
    fig, axes = plt.subplots(2, 4, figsize=(16, 7), constrained_layout=True)
    for ax, key in zip(axes.flat, keys):
        for group, members in groups.items():
            label = ", ".join(f"{_short(g)}={v}" for g, v in zip(group_names, group)) or None
            rest = tuple(v for j, v in enumerate(group) if j != where)
            _median_line(ax, members, x_name, key, colours[rest], label,
                         engines[group[where]] if by_engine else "o-")
        ax.set_xlabel(_short(x_name))
        ax.set_ylabel(LABELS[key])
        ax.grid(alpha=0.3)
        medians = [p[f"{key}_median"] for p in points if p.get(f"{key}_median")]
        if medians and min(medians) > 0 and max(medians) / min(medians) > 10:
            ax.set_yscale("log")  # e.g. event-triggered vs periodic frame counts
    panels = fig.axes
    if any(panels[0].get_legend_handles_labels()[1]):
        panels[0].legend(fontsize=8)
    panels[-1].axis("off")
    fig.suptitle(f"{title}: median over ψ(0) perturbations, band = range", fontsize=11)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _median_line(ax, members: list[dict], x_name: str, key: str, colour: str,
                 label: str | None, style: str = "o-") -> None:
    """The median of ``key`` against ``x_name``, band = its range."""
    by_x: dict[Any, list[dict]] = {}
    for p in members:  # several points at one x (a random sample too): pooled
        if p.get(f"{key}_median") is not None:
            by_x.setdefault(p[x_name], []).append(p)
    x = sorted(by_x)
    if not x:
        return
    med = [float(np.median([p[f"{key}_median"] for p in by_x[v]])) for v in x]
    ax.plot(x, med, style, color=colour, ms=4, label=label)
    ax.fill_between(x, [min(p[f"{key}_min"] for p in by_x[v]) for v in x],
                    [max(p[f"{key}_max"] for p in by_x[v]) for v in x],
                    color=colour, alpha=0.15)


SUPERVISION_PANELS = (
    ("T frames lost", (("traction_frames_dropped", "dropped by the injection", "o-"),
                       ("traction_lost_e2e", "counted lost by the plant (E2E gaps)", "s--"))),
    ("δ frames lost", (("steering_frames_dropped", "dropped by the injection", "o-"),
                       ("steering_lost_e2e", "counted lost by the plant (E2E gaps)", "s--"))),
    ("command frames refused", (("e2e_wrong_sequence", "E2E wrong sequence", "o-"),
                                ("e2e_repeated", "E2E repeated", "s--"),
                                ("plant_rejected", "rejected by the plant", "^:"))),
    ("plant safe-state entries", (("safe_state_entries", "before the controller's stop",
                                   "o-"),)),
)


def plot_supervision(points: list[dict], x_name: str, group_names: list[str], path: Path,
                     title: str) -> Path | None:
    """Bus points: what the plant's supervision made of the command stream."""
    points = [p for p in points if p.get("engine") == "bus"
              and p.get("traction_lost_e2e_median") is not None]
    if not points:
        return None
    groups: dict[tuple, list[dict]] = {}
    for p in points:
        groups.setdefault(tuple(p.get(g) for g in group_names), []).append(p)
    fig, axes = plt.subplots(1, len(SUPERVISION_PANELS), figsize=(4.2 * len(SUPERVISION_PANELS),
                                                                  4.2), constrained_layout=True)
    for ax, (panel, curves) in zip(axes, SUPERVISION_PANELS):
        for i, (group, members) in enumerate(groups.items()):
            name = ", ".join(f"{_short(g)}={v}" for g, v in zip(group_names, group))
            for key, what, style in curves:
                label = f"{name}: {what}" if name else what
                _median_line(ax, members, x_name, key, f"C{i}", label, style)
        ax.set_xlabel(_short(x_name))
        ax.set_title(panel, fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6.5, loc="upper left")
    fig.suptitle(f"{title}: the plant's view of the command stream on the bus (median over "
                 "the runs, band = range)", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_box(points: list[dict], group_names: list[str], path: Path, title: str) -> Path | None:
    points = _ok(points)
    samples = [p for p in points if not p.get("nominal")]
    if not samples:
        return None
    groups: dict[tuple, list[dict]] = {}
    for p in samples:
        groups.setdefault(tuple(p.get(g) for g in group_names), []).append(p)
    nominal = {tuple(p.get(g) for g in group_names): p for p in points if p.get("nominal")}
    fig, axes = plt.subplots(1, len(INDICES), figsize=(3 * len(INDICES), 4.8),
                             constrained_layout=True)
    names = [", ".join(str(v) for v in group) or "all" for group in groups]
    for ax, key in zip(axes, INDICES):
        data = [[p[f"{key}_median"] for p in members if p.get(f"{key}_median") is not None]
                for members in groups.values()]
        ax.boxplot(data, showmeans=False, widths=0.6)
        for i, group in enumerate(groups, 1):
            if group in nominal:
                ax.plot(i, nominal[group][f"{key}_median"], "D", color="crimson", ms=6,
                        label="nominal plant" if i == 1 else None)
        ax.set_xticks(range(1, len(names) + 1), names, rotation=30, ha="right", fontsize=8)
        ax.set_title(LABELS[key], fontsize=10)
        ax.grid(alpha=0.3, axis="y")
    if nominal:
        axes[0].legend(fontsize=8)
    n = len(samples) // max(1, len(groups))
    fig.suptitle(f"{title}: spread over {n} perturbed plants per box (each plant: median over "
                 "its ψ(0) runs)", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _safe(text: Any) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in str(text))


def write_plots(spec, points: list[dict[str, Any]], out_dir: Path) -> list[Path]:
    """Every figure that fits the sweep's axes (or the spec's [plots] choices)."""
    written: list[Path | None] = []  # None: a plot with nothing to show
    swept = list(spec.swept)
    numeric_grid = [n for n in spec.grid if _numeric(points, n)]
    random_names = [a.name for a in spec.random_axes]
    colour_by = spec.plots.get("colour")
    if colour_by is None:  # a parameter every point sets (a case's is unset elsewhere)
        every = [n for n in swept if n in spec.grid or n in random_names]
        numeric = [n for n in every if _numeric(points, n)]
        categorical = [n for n in every if n not in numeric]
        colour_by = (numeric or categorical or [None])[0]
        if colour_by is None and len(spec.controllers) > 1:
            colour_by = "controller"
    heatmap = spec.plots.get("heatmap") or (numeric_grid if len(numeric_grid) == 2 else None)
    oneway = list(spec.oneway)
    x_name = spec.plots.get("x") or (numeric_grid[0] if len(numeric_grid) == 1 and not oneway
                                     else None)
    x_names = [x_name] if x_name else oneway
    box = spec.plots.get("box", bool(random_names))
    # what tells points apart besides the axes: the other parameters, engine, controller
    lead = [name for name, many in (("controller", len(spec.controllers) > 1),
                                    ("engine", len(spec.engines) > 1)) if many]
    for scenario in spec.scenarios:
        mine = [p for p in points if p["scenario"] == scenario]
        title = f"{spec.name} — {scenario}"
        written.append(plot_pareto(mine, colour_by, out_dir / f"pareto_{_safe(scenario)}.png",
                                   title))
        if heatmap:
            others = [n for n in swept if n not in heatmap and n not in random_names
                      and n not in oneway]
            groups: dict[tuple, list[dict]] = {}
            for p in mine:
                groups.setdefault((p["controller"], *(p.get(n) for n in others)), []).append(p)
            for group, members in groups.items():
                suffix = "_".join(_safe(v) for v in group)
                label = ", ".join([group[0], *(f"{_short(n)}={v}"
                                               for n, v in zip(others, group[1:]))])
                written.append(plot_heatmap(members, tuple(heatmap),
                                            out_dir / f"heatmap_{_safe(scenario)}_{suffix}.png",
                                            f"{title}, {label}"))
        for x in x_names:
            along = [p for p in mine if p.get("oneway") == x] if x in oneway else mine
            group_names = lead + [n for n in swept if n != x and n not in random_names
                                  and n not in oneway]
            stem = f"{_safe(_short(x))}_{_safe(scenario)}.png"
            written.append(plot_lines(along, x, group_names, out_dir / f"lines_{stem}", title))
            if "bus" in spec.engines:
                written.append(plot_supervision(
                    along, x, [g for g in group_names if g != "engine"],
                    out_dir / f"supervision_{stem}", title))
        if box:
            group_names = lead + [n for n in swept if n not in random_names]
            written.append(plot_box(mine, group_names, out_dir / f"box_{_safe(scenario)}.png",
                                    title))
    return [p for p in written if p is not None]
