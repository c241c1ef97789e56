"""Names and units in every table a user reads: summary.txt, show, the notebook, compare, Bokeh.

Example 2 (n = 2, p = 2, s = 2) with every label given against the same run without:
the text names and units the numbers where given, and is as before where not.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import pytest
from test_names_units import LABELS  # every label given, as the names' own tests give them

import mtnftc
from mtnftc.cli import main
from mtnftc.output import summary_text
from mtnftc.simulation._frames import result_html

SHORT = ["simulation.t_final=2"]


@pytest.fixture(scope="module")
def runs():
    plain = mtnftc.simulate(mtnftc.load_scenario("paper-example-2", SHORT))
    named = mtnftc.simulate(mtnftc.load_scenario("paper-example-2", [*SHORT, *LABELS]))
    return plain, named


def test_summary_and_notebook_name_the_inputs(runs):
    plain, named = runs
    a, b = plain.metrics["max_abs_input"]
    assert list(named.metrics["max_abs_input"]) == [a, b]  # the same numbers
    assert f"  max |u_j| {a:.4g}, {b:.4g}; control energy" in summary_text(plain)
    text = summary_text(named)
    assert f"  max |u_j| coolant {a:.4g} K/s, heater {b:.4g} K/s; control energy" in text
    assert f"<td style='text-align:left'>{a:.4g}, {b:.4g}</td>" in result_html(plain)
    assert f"coolant {a:.4g} K/s, heater {b:.4g} K/s</td>" in result_html(named)


def test_a_partial_run_s_stop_line_names_the_inputs():
    sc = mtnftc.load_scenario("paper-example-2", [*SHORT, *LABELS, "simulation.max_steps=20"])
    res = mtnftc.simulate(sc)
    assert res.status != "completed"
    stop = [ln for ln in summary_text(res).splitlines() if "at the stop" in ln or "last out" in ln]
    assert stop and "u_j coolant " in stop[0] and " K/s, heater " in stop[0]


def test_show_s_mode_column_uses_the_mode_names(capsys):
    assert main(["show", "paper-example-2"]) == 0
    plain = capsys.readouterr().out
    assert "#  phase  from t [s]  mode    h'_{n,k}  locked sum" in plain
    assert "#      0           0     1           4           0" in plain
    assert main(["show", "paper-example-2", "--set", LABELS[-1]]) == 0
    named = capsys.readouterr().out
    assert "#  phase  from t [s]        mode    h'_{n,k}  locked sum" in named
    assert "#      0           0  feed A (1)           4           0" in named
    assert "#      0           0  feed B (2)" in named


def test_compare_s_input_panels_name_the_inputs():
    from mtnftc.studies.compare import compare, figures

    plain = mtnftc.load_scenario("paper-example-2", SHORT)
    named = mtnftc.load_scenario("paper-example-2", [*SHORT, *LABELS])
    ylabels = {}
    for key, sc in (("plain", plain), ("named", named)):
        figs = figures(compare(sc, ["mtn-ftc"], timing=False, progress=False))
        ylabels[key] = [
            ax.get_ylabel() for k in ("tracking", "funnel", "inputs") for ax in figs[k].axes
        ]
    assert ylabels["plain"] == [
        "output y",
        "tracking error gamma",
        "command $u_{1}$",
        "command $u_{2}$",
    ]
    assert ylabels["named"] == [
        "output y [mol/l]",
        "tracking error gamma [mol/l]",
        "coolant command $u_{1}$ [K/s]",
        "heater command $u_{2}$ [K/s]",
    ]


def _legends_and_axes(grid) -> tuple[list[str], list[str], dict]:
    from bokeh.models import Legend

    figs = [child[0] for child in grid.children]
    legends = [item.label.value for f in figs for lg in f.select(Legend) for item in lg.items]
    axes = [f.yaxis[0].axis_label for f in figs]
    ticks = dict(figs[-1].yaxis[0].major_label_overrides)
    return legends, axes, ticks


def test_the_interactive_figures_name_lines_axes_and_modes(runs):
    pytest.importorskip("bokeh")
    from mtnftc.simulation.interactive import (
        figure_labels,
        result_data,
        result_labels,
        run_figures,
    )

    plain, named = runs
    assert figure_labels() == {} and result_labels(plain) == {}
    legends, axes, ticks = _legends_and_axes(run_figures(*result_data(plain)))
    assert "output y = x1" in legends and "v1 (actuator 1)" in legends and "x2" in legends
    assert axes == ["y, y_d", "gamma", "v_j", "x_i", "mode sigma"] and ticks == {}
    grid = run_figures(*result_data(named), labels=result_labels(named))
    legends, axes, ticks = _legends_and_axes(grid)
    assert "output y = x1 (concentration)" in legends
    assert "v1 (coolant)" in legends and "v2 (heater)" in legends
    assert "x2: temperature" in legends
    assert axes == ["y, y_d [mol/l]", "gamma [mol/l]", "v_j [K/s]", "x_i [K]", "mode sigma"]
    assert ticks == {1: "feed A (1)", 2: "feed B (2)"}


def test_interactive_units_apart_go_in_each_legend():
    from mtnftc.simulation.interactive import figure_labels

    labels = figure_labels(input_units=["N", "N m"], units=["m", "m/s", "m/s"])
    assert (labels["v1"], labels["v2"]) == ("v1 (actuator 1) [N]", "v2 (actuator 2) [N m]")
    assert "inputs" not in labels and labels["states"] == "x_i [m/s]"
    labels = figure_labels(units=["", "m/s", ""])
    assert labels == {"x2": "x2 [m/s]"}
