"""The figure set: pure functions of a result, Agg only, faults and partial runs marked."""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest
from matplotlib.figure import Figure

import mtnftc
from mtnftc.simulation.plotting import FIGURES, figure_title, plot_figure, plot_result, status_note

# Faults moved inside a 3 s horizon, so that every kind of event line is drawn.
EARLY_FAULTS = [
    "simulation.t_final=3",
    "actuators.faults[0].time=1",
    "actuators.faults[1].time=1",
    "plant.external_fault.time=2",
]
# Small gains and an initial error near the funnel's edge: it leaves at about 1.45 s.
LEAVES_FUNNEL = ["controller.mu=[0.01,0.01,0.01]", "plant.x0=[0.5,0.1,0.1]", "funnel.xi_0=0.6"]


@pytest.fixture(scope="module")
def result():
    return mtnftc.simulate(mtnftc.load_scenario("paper-example-1", EARLY_FAULTS))


@pytest.fixture(scope="module")
def partial():
    sc = mtnftc.load_scenario("paper-example-1", [*LEAVES_FUNNEL, "simulation.t_final=5"])
    out = mtnftc.simulate(sc)
    assert out.status == "funnel_violated"
    return out


@pytest.fixture(scope="module")
def example2():
    return mtnftc.simulate(mtnftc.load_scenario("paper-example-2", ["simulation.t_final=2"]))


def _vertical_lines(ax) -> list[float]:
    out = []
    for line in ax.get_lines():
        x = np.asarray(line.get_xdata(), dtype=float)
        if x.size == 2 and x[0] == x[1]:
            out.append(float(x[0]))
    return out


def _labels(ax) -> list[str]:
    legend = ax.get_legend()
    return [t.get_text() for t in legend.get_texts()] if legend else []


def test_plot_result_returns_every_figure(result):
    figs = plot_result(result)
    assert list(figs) == list(FIGURES)
    assert all(isinstance(f, Figure) for f in figs.values())
    assert len(figs["overview"].axes) == 6


def test_plot_result_which_and_result_plot(result):
    fig = result.plot("funnel")
    assert isinstance(fig, Figure)
    assert isinstance(plot_result(result, which="tracking"), Figure)
    assert set(result.plot()) == set(FIGURES)


def test_unknown_figure(result):
    with pytest.raises(ValueError, match="no figure 'nope'"):
        plot_result(result, which="nope")


def test_no_pyplot_figures_left_open(result):
    import matplotlib.pyplot as plt

    before = plt.get_fignums()
    plot_result(result)
    assert plt.get_fignums() == before


def test_funnel_draws_both_edges_and_gamma(result):
    ax = plot_figure(result, "funnel").axes[0]
    ydata = [np.asarray(line.get_ydata(), dtype=float) for line in ax.get_lines()]
    for name in ("funnel_lower", "funnel_upper", "gamma"):
        assert any(
            y.shape == result[name].shape and np.array_equal(y, result[name]) for y in ydata
        ), name
    labels = " ".join(_labels(ax))
    assert "varsigma_{max}" in labels and "varsigma_{min}" in labels


def test_series_plotted_as_is_with_duplicate_breakpoints(result):
    ax = plot_figure(result, "tracking").axes[0]
    x = np.asarray(ax.get_lines()[1].get_xdata(), dtype=float)
    assert np.array_equal(x, result.t)
    assert np.any(np.diff(result.t) == 0)  # the jump instants are kept


@pytest.mark.parametrize("name", [n for n in FIGURES if n != "overview"])
def test_each_figure_is_labelled_and_marks_faults(result, name):
    fig = plot_figure(result, name)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "time t [s]"
    assert ax.get_ylabel()
    assert result.scenario.name in ax.get_title()
    assert {1.0, 2.0} <= set(_vertical_lines(ax))
    labels = _labels(ax)
    assert any(lab.startswith("actuator fault (t = 1 s)") for lab in labels)
    assert any(lab.startswith("external fault (t = 2 s)") for lab in labels)


def test_overview_marks_faults_in_every_panel(result):
    fig = plot_figure(result, "overview")
    assert result.scenario.name in fig.get_suptitle()
    for ax in fig.axes[:6]:
        assert {1.0, 2.0} <= set(_vertical_lines(ax))


def test_content_of_each_panel(result):
    p = result.scenario.p
    inputs = plot_figure(result, "inputs").axes[0]
    assert sum("actuator" in lab and "output" in lab for lab in _labels(inputs)) == p
    states = plot_figure(result, "states").axes[0]
    assert [lab for lab in _labels(states) if lab.startswith("$x")] == ["$x_2$", "$x_3$"]
    switching = plot_figure(result, "switching").axes[0]
    sigma = switching.get_lines()[0]
    assert sigma.get_drawstyle() == "steps-post"
    assert list(switching.get_yticks()) == [1, 2]


def test_example2_states_shows_x2(example2):
    states = plot_figure(example2, "states").axes[0]
    assert [lab for lab in _labels(states) if lab.startswith("$x")] == ["$x_2$"]


def test_fault_times_beyond_the_run_are_not_drawn(example2):
    ax = plot_figure(example2, "funnel").axes[0]
    assert not [x for x in _vertical_lines(ax) if x > example2.t_end]


def test_partial_run_is_marked(partial):
    note = status_note(partial)
    assert note.startswith("PARTIAL: funnel_violated at t=")
    for name, fig in plot_result(partial).items():
        title = fig.get_suptitle() if name == "overview" else fig.axes[0].get_title()
        assert note in title, name
    ax = plot_figure(partial, "funnel").axes[0]
    assert partial.t_end in _vertical_lines(ax)
    assert any(lab == "run stopped: funnel_violated" for lab in _labels(ax))
    assert ax.get_xlim()[1] > partial.t_end  # the stop line is visible


def test_completed_title_has_no_note(result):
    assert status_note(result) == ""
    assert "PARTIAL" not in figure_title(result, "x")


def test_fault_lines_can_be_switched_off(result):
    ax = plot_figure(result, "tracking", fault_lines=False).axes[0]
    assert not _vertical_lines(ax)


@pytest.mark.parametrize("fmt", ["png", "svg"])
def test_figures_render(result, fmt):
    buf = io.BytesIO()
    plot_figure(result, "overview").savefig(buf, format=fmt, dpi=50)
    assert buf.getvalue()


# -- issue 11, item 7: zoomed overview, one events legend, switching, labels, style, clipping


@pytest.fixture(scope="module")
def switched():
    # Example 1 switches every 4 s (dwell 4, sequence [1, 2]): instants 4 and 8 in 9 s.
    return mtnftc.simulate(mtnftc.load_scenario("paper-example-1", ["simulation.t_final=9"]))


def test_overview_funnel_panel_is_zoomed(switched):
    funnel = plot_figure(switched, "overview").axes[1]
    assert "tracking error" in funnel.get_ylabel()
    (inset,) = funnel.child_axes
    lo, hi = inset.get_ylim()
    steady = switched.t >= inset.get_xlim()[0]
    # the inset spans the settled band, far narrower than the initial funnel
    assert hi - lo < 0.5 * (switched["funnel_upper"][0] - switched["funnel_lower"][0])
    assert (
        lo <= switched["funnel_lower"][steady].min()
        and hi >= switched["funnel_upper"][steady].max()
    )


def test_overview_has_one_legend_for_the_event_lines(result):
    fig = plot_figure(result, "overview")
    (legend,) = fig.legends
    labels = [t.get_text() for t in legend.get_texts()]
    assert labels == ["actuator fault (t = 1 s)", "external fault (t = 2 s)"]
    for ax in fig.axes[:6]:
        assert not [lab for lab in _labels(ax) if "fault" in lab]


def test_switching_instants_are_marked(switched):
    from mtnftc.simulation.plotting import switching_times

    assert list(switching_times(switched)) == [4.0, 8.0]
    for name in ("tracking", "inputs", "switching"):
        ax = plot_figure(switched, name).axes[0]
        assert {4.0, 8.0} <= set(_vertical_lines(ax)), name
        assert "switching instants (2)" in _labels(ax)
    fig = plot_figure(switched, "overview")
    assert "switching instants (2)" in [t.get_text() for t in fig.legends[0].get_texts()]


def test_y_labels_name_the_signal(result):
    expected = {
        "tracking": "output $y$, reference $y_d$",
        "funnel": r"tracking error $\gamma$",
        "inputs": "actuator output $v_j$",
        "v_F": "compensation $v_F$",
        "states": "states $x_2$, $x_3$",
        "switching": r"mode $\sigma(t)$",
    }
    for name, label in expected.items():
        assert plot_figure(result, name).axes[0].get_ylabel() == label


def test_paper_style_size_fonts_and_no_title(result):
    fig = plot_figure(result, "tracking", style="paper")
    assert fig.get_size_inches()[0] == pytest.approx(3.5)
    ax = fig.axes[0]
    assert ax.get_title() == ""  # the caption is the paper's
    assert ax.xaxis.label.get_fontsize() == 8
    assert all(t.get_fontsize() <= 6 for t in ax.get_legend().get_texts())
    assert ax.get_legend().get_bbox_to_anchor().bounds == ax.bbox.bounds  # inside the axes
    with pytest.raises(ValueError, match="style must be one of screen, paper"):
        plot_figure(result, "tracking", style="poster")


def test_paper_figure_numbers_in_file_names():
    from mtnftc.simulation._plot_style import figure_stem

    ex1 = [figure_stem("paper-example-1", n, "paper") for n in FIGURES]
    ex2 = [figure_stem("paper-example-2", n, "paper") for n in FIGURES]
    assert ex1 == [
        "fig2-tracking", "fig3-funnel", "fig4-inputs", "fig5-v_F", "fig6-states",
        "fig7-switching", "overview",
    ]  # fmt: skip
    assert ex2[0] == "fig8-tracking" and ex2[5] == "fig13-switching"
    assert figure_stem("paper-example-1", "funnel") == "funnel"  # screen style
    assert figure_stem("my-system", "funnel", "paper") == "funnel"


def test_failed_run_axes_show_the_part_before_the_blow_up(partial):
    from mtnftc.simulation.plotting import blow_up_time

    t_blow = blow_up_time(partial)
    assert 1.3 < t_blow <= partial.t_end
    before = partial.t <= t_blow
    for name in ("inputs", "v_F"):
        ax = plot_figure(partial, name).axes[0]
        series = partial["v1"] if name == "inputs" else partial["v_F"]
        assert np.max(np.abs(series)) > 1e6  # the blow-up itself
        hi = ax.get_ylim()[1]
        assert hi < 10 * np.max(np.abs(series[before])) + 10
        assert any("clipped" in t.get_text() for t in ax.texts)
    # a completed run is never clipped
    assert (
        blow_up_time(mtnftc.simulate(mtnftc.load_scenario("paper-example-1", EARLY_FAULTS))) == 3.0
    )


def test_write_run_paper_style_names_and_run_record(result, tmp_path):
    from PIL import Image

    from mtnftc.output import is_run_record, write_run

    folder = write_run(result, tmp_path / "ex1", style="paper")
    names = sorted(p.name for p in folder.glob("*.png"))
    expected = "fig2-tracking fig3-funnel fig4-inputs fig5-v_F fig6-states fig7-switching overview"
    assert names == sorted(f"{stem}.png" for stem in expected.split())
    with Image.open(folder / "fig3-funnel.png") as im:
        assert im.size[0] == pytest.approx(3.5 * 150, abs=2)  # 3.5 in at the run's 150 dpi
    assert is_run_record(folder, "paper-example-1")  # reproduce may replace it


def test_cli_style_paper_names_example_2_figures(tmp_path, capsys):
    from mtnftc.cli import main

    out = tmp_path / "ex2"
    args = ["run", "paper-example-2", "--set", "simulation.t_final=1", "--out", str(out)]
    assert main([*args, "--style", "paper"]) == 0
    stems = sorted(p.stem for p in out.glob("*.png"))
    assert stems == sorted(
        [
            "fig8-tracking",
            "fig9-funnel",
            "fig10-inputs",
            "fig11-v_F",
            "fig12-states",
            "fig13-switching",
            "overview",
        ]
    )
    assert main(["reproduce", "--style", "poster"]) == 2
    assert "'poster' is not one of 'screen', 'paper'" in capsys.readouterr().err


@pytest.mark.filterwarnings("ignore::mtnftc.errors.SampleTimeWarning")  # 20 Hz, on purpose
def test_sampled_outputs_are_drawn_as_held_steps():
    sc = mtnftc.load_scenario("paper-example-1", ["simulation.t_final=0.3"])
    sampled = mtnftc.simulate(
        mtnftc.load_scenario(
            sc.name, ["simulation.t_final=0.3", "implementation.sample_time=0.05"]
        )
    )
    continuous = mtnftc.simulate(sc)
    for r, style in ((sampled, "steps-post"), (continuous, "default")):
        ax = plot_figure(r, "inputs").axes[0]
        lines = [ln for ln in ax.get_lines() if ln.get_label().startswith("$v_")]
        assert len(lines) == 2 and all(ln.get_drawstyle() == style for ln in lines)


def _lab(colour) -> np.ndarray:
    """CIELAB of a colour (D65), written out here to check the style's choice independently."""
    from matplotlib.colors import to_rgb

    rgb = np.asarray(to_rgb(colour))
    lin = np.where(rgb > 0.04045, ((rgb + 0.055) / 1.055) ** 2.4, rgb / 12.92)
    m = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
    xyz = m @ lin / np.array([0.9505, 1.0, 1.089])
    f = np.where(xyz > 0.008856, np.cbrt(xyz), 7.787 * xyz + 16 / 116)
    return np.array([116 * f[1] - 16, 500 * (f[0] - f[1]), 200 * (f[1] - f[2])])


def test_event_lines_use_colours_no_signal_uses(switched):
    from matplotlib.colors import to_hex

    # Every figure (the overview's six panels too): the colours of the data lines and of
    # the event lines (2 points at one time) are apart, by at least 30 in CIELAB.
    early = mtnftc.simulate(
        mtnftc.load_scenario("paper-example-1", [*EARLY_FAULTS, "simulation.t_final=5"])
    )
    for r in (switched, early):
        for name in FIGURES:
            fig = plot_figure(r, name)
            data, events = set(), set()
            for ax in fig.axes:
                for line in ax.get_lines():
                    x = np.asarray(line.get_xdata(), dtype=float)
                    vertical = x.size == 2 and x[0] == x[1]
                    (events if vertical else data).add(to_hex(line.get_color()))
            assert events, name
            for e in events:
                for d in data:
                    assert np.linalg.norm(_lab(e) - _lab(d)) > 30, (name, e, d)
    # and against the whole colour cycle of the styles, whatever a figure draws
    from mtnftc.simulation._plot_style import EVENT_COLOURS, SIGNAL_COLOURS

    for e in EVENT_COLOURS.values():
        assert min(np.linalg.norm(_lab(e) - _lab(c)) for c in (*SIGNAL_COLOURS, "k")) > 30, e


@pytest.fixture(scope="module")
def spike():
    # x3(0) = -30 (the settled x3 swings within +-2.1): the states panel would be squashed
    sets = ["plant.x0=[0.01,0.1,-30]", "simulation.t_final=10"]
    return mtnftc.simulate(mtnftc.load_scenario("paper-example-1", sets))


def test_an_initial_transient_is_cut_off_the_y_axis_and_said(spike):
    from mtnftc.simulation.metrics import settle_time

    start = settle_time(spike)
    late = spike.t >= start
    for fig in (plot_figure(spike, "states"), plot_figure(spike, "overview")):
        ax = fig.axes[0] if len(fig.axes) == 1 else fig.axes[4]
        lo, hi = ax.get_ylim()
        assert lo > -5 and hi < 8  # not -30..4
        for i in (2, 3):  # every value after the transient stays in view
            assert lo <= spike[f"x{i}"][late].min() and spike[f"x{i}"][late].max() <= hi
        notes = [t.get_text() for t in ax.texts]
        assert notes == [
            f"y axis clipped to t >= {start:.3g} s: the initial transient reaches -30 at t = 0 s"
        ]
    # a panel the transient does not squash is left as it was (v1, v2 settle to +-12, peak 25)
    assert not plot_figure(spike, "inputs").axes[0].texts
    assert not plot_figure(spike, "funnel").axes[0].texts  # the funnel has its zoom
    # a run hardly longer than its transient: what follows cannot stand for it, no cut
    short = mtnftc.simulate(
        mtnftc.load_scenario(
            "paper-example-1", ["plant.x0=[0.01,0.1,-30]", "simulation.t_final=8"]
        )
    )
    assert plot_figure(short, "states").axes[0].get_ylim()[0] < -30


def test_a_blow_up_after_the_transient_stays_in_view(partial):
    # The run leaves the funnel at about 1.45 s, inside the 4.6 s transient: no cut of a
    # transient hides it, only the blow-up rule applies (see the test above it).
    for name in ("inputs", "states", "v_F"):
        ax = plot_figure(partial, name).axes[0]
        assert all("initial transient" not in t.get_text() for t in ax.texts), name
