"""The sweep's figures and summary from a synthetic point table."""
from __future__ import annotations

from hil.sweep.plots import pareto_front, write_plots
from hil.sweep.report import fmt, points_markdown
from hil.sweep.spec import expand, parse_spec

INDICES = ("mte_le_m", "mte_psi_rad", "mci_t_n", "mci_delta_rad", "tst_t", "tst_delta",
           "command_frames", "command_bits")


def test_pareto_front_is_the_non_dominated_set():
    xs = [10, 20, 30, 15, 25, 10]
    ys = [5.0, 3.0, 1.0, 6.0, 3.0, 4.0]
    # (10, 4) dominates (10, 5) and (15, 6); (25, 3) is dominated by (20, 3)
    assert pareto_front(xs, ys) == [5, 1, 2]
    assert pareto_front([1.0], [1.0]) == [0]


def synthetic_points(spec):
    points = []
    for run in expand(spec, "v"):
        if run.perturbation != 0:
            continue
        p = {"label": run.point.label, "scenario": run.point.scenario,
             "controller": run.point.controller, "nominal": run.point.nominal,
             "n_runs": 1, "n_ok": 1, "n_failed": 0, **run.point.values}
        a, b = run.point.values.get("law.a_r", 0.1), run.point.values.get("law.b_r", 0.1)
        for i, key in enumerate(INDICES):
            value = (i + 1) * (1.0 + a) / (0.5 + b) \
                + (0.01 * len(points) if run.point.nominal is False else 0)
            p.update({f"{key}_median": value, f"{key}_min": 0.9 * value, f"{key}_max": 1.1 * value})
        points.append(p)
    return points


def test_figures_for_grid_and_random_axes(tmp_path):
    spec = parse_spec({"scenarios": ["round"], "controllers": ["et-acc"],
                       "grid": {"law.a_r": [0.1, 0.2, 0.3], "law.b_r": [0.05, 0.1]},
                       "random": {"samples": 4, "include_nominal": True,
                                  "plant.mass_kg": {"scale_uniform": [0.8, 1.2]}}})
    written = write_plots(spec, synthetic_points(spec), tmp_path)
    names = sorted(p.name for p in written)
    assert names == ["box_round.png", "heatmap_round_et-acc.png", "pareto_round.png"]
    assert all(p.stat().st_size > 10_000 for p in written)


def test_line_plot_for_one_numeric_axis(tmp_path):
    spec = parse_spec({"scenarios": ["round"], "controllers": ["et-acc"],
                       "grid": {"link.drop_rate": [0.0, 0.1, 0.2],
                                "law.trigger_mode": ["event", "periodic"]}})
    names = sorted(p.name for p in write_plots(spec, synthetic_points(spec), tmp_path))
    assert names == ["lines_drop_rate_round.png", "pareto_round.png"]


def test_markdown_table():
    p = {"label": "a", "n_runs": 3, "n_failed": 1, "tst_t_median": 160, "tst_t_min": 149,
         "tst_t_max": 190, "mte_le_m_median": 0.0618, "mte_le_m_min": 0.06, "mte_le_m_max": 0.07}
    text = points_markdown([p], [("mte_le_m", "MTE"), ("tst_t", "TST-T")], ranges={"tst_t"})
    assert text.splitlines() == ["| point | MTE | TST-T |", "| --- | ---: | ---: |",
                                 "| a (1 of 3 failed) | 0.0618 | 160 [149, 190] |"]
    assert [fmt(v) for v in (0.10987, 886.3, 5000, None, 0.0)] == ["0.110", "886", "5000", "—", "0"]


def test_points_count_the_runs_that_lost_the_path():
    from hil.sweep.table import point_rows

    rows = [{"point_key": "p", "label": "a", "status": "ok", "error": "",
             "diverged_at_s": lost, "mte_le_m": 1.0} for lost in (None, 17.5, None)]
    rows.append({"point_key": "p", "label": "a", "status": "failed", "error": "diverged: x",
                 "diverged_at_s": 0.0, "mte_le_m": None})
    (point,) = point_rows(rows)
    assert (point["n_runs"], point["n_ok"], point["n_failed"], point["n_diverged"]) == (4, 3, 1, 1)
    text = points_markdown([point], [("mte_le_m", "MTE")])
    assert "| a (1 of 4 failed) (1 of 4 lost the path) |" in text
