"""A sweep's figures, Sobol indices and boundary search, against hand-made expectations."""

from __future__ import annotations

import numpy as np
import pytest

pd = pytest.importorskip("pandas")
pytest.importorskip("pyarrow")

import mtnftc  # noqa: E402
from mtnftc.cli import main  # noqa: E402
from mtnftc.studies.sweep.boundary import find_boundary  # noqa: E402
from mtnftc.studies.sweep.figures import (  # noqa: E402
    ecdf,
    figure_kinds,
    grid_of,
    heatmaps_figure,
    kept_spans,
    metrics_figure,
)
from mtnftc.studies.sweep.spec import plan_from_dict  # noqa: E402
from mtnftc.studies.sweep.variants import variants  # noqa: E402

BASE = {"scenario": "paper-example-1", "set": ["simulation.t_final=20"]}
XI = {"path": "funnel.xi_inf", "range": {"start": 0.005, "stop": 0.2, "num": 2}}


def _rows(**cols) -> pd.DataFrame:
    n = len(next(iter(cols.values())))
    filler = {
        "variant": np.arange(n),
        "min_funnel_margin": np.linspace(0, 1, n),
        "rms_tracking_error": np.ones(n),
        "max_abs_tracking_error": np.ones(n),
        "control_energy": np.ones(n),
        "max_abs_input_1": np.arange(n, dtype=float),
        "max_abs_input_2": -np.ones(n),
    }
    return pd.DataFrame({**filler, **cols})


def test_kept_spans_reach_halfway_to_the_neighbours():
    x = np.array([0.0, 1.0, 2.0, 4.0, 5.0])
    assert kept_spans(x, [False, True, True, False, True]) == [(0.5, 3.0), (4.5, 5.0)]
    assert kept_spans(x, [True] * 5) == [(0.0, 5.0)]
    assert kept_spans(x, [False] * 5) == []


def test_metrics_figure_shades_only_the_values_every_repetition_kept():
    df = _rows(a=[0.0, 0.0, 1.0, 1.0, 2.0, 2.0], funnel_kept=[True, True, True, False, True, True])
    fig = metrics_figure(df, "a")
    spans = sorted(p.get_x() for p in fig.axes[0].patches)  # one rectangle per kept run
    assert spans == [0.0, 1.5]
    peak = fig.axes[3].lines[0].get_ydata()  # peak input: the largest max_abs_input_j
    np.testing.assert_allclose(peak, [0.5, 2.5, 4.5])


def test_heatmap_boundary_lies_between_kept_and_lost_cells():
    x, y = np.meshgrid(np.arange(6.0), np.arange(5.0), indexing="ij")
    df = _rows(a=x.ravel(), b=y.ravel(), funnel_kept=(x + y < 4.5).ravel())
    _, _, z = grid_of(df.assign(k=df["funnel_kept"].astype(float)), "a", "b", "k")
    assert z.shape == (5, 6) and z[0, 5] == 0.0 and z[4, 0] == 1.0  # Z[i, j] at (xs[j], ys[i])
    fig = heatmaps_figure(df, "a", "b")
    contour = fig.axes[0].collections[-1]
    vertices = np.concatenate([p.vertices for p in contour.get_paths()])
    assert vertices.size and np.all(np.abs(vertices.sum(axis=1) - 4.5) <= 0.5 + 1e-9)


def test_ecdf_and_which_figures_a_plan_gets():
    xs, cdf = ecdf(np.array([3.0, np.nan, 1.0, 2.0]))
    np.testing.assert_array_equal(xs, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(cdf, [1 / 3, 2 / 3, 1.0])
    axis = {"path": "a", "kind": "range", "args": [0, 1, 3, False]}
    draw = {"path": "b", "kind": "uniform", "args": [0, 1]}
    plan = {"combine": "product", "monte_carlo": 1, "axes": [axis]}
    assert figure_kinds(plan) == ["metrics"]
    assert figure_kinds({**plan, "axes": [axis, axis]}) == ["heatmaps"]
    assert figure_kinds({**plan, "axes": [draw]}) == ["distributions"]
    assert figure_kinds({**plan, "monte_carlo": 5}) == ["metrics", "distributions"]
    three = {**plan, "axes": [axis, axis, axis]}
    assert figure_kinds(three) == ["scatter"]
    assert figure_kinds({**plan, "axes": [axis, draw, draw]}) == ["metrics", "scatter",
                                                                  "distributions"]  # fmt: skip
    word = {"path": "c", "kind": "values", "args": ["a", "b"]}
    assert "scatter" not in figure_kinds({**plan, "axes": [axis, axis, word]})


def test_scatter_matrix_marks_the_lost_variants():
    from mtnftc.studies.sweep.figures import scatter_figure

    rng = np.random.default_rng(5)
    df = pd.DataFrame({p: rng.uniform(0.5, 2.5, 40) for p in ("a", "b", "c")})
    df["min_funnel_margin"] = 0.4 - 0.1 * df["a"]
    df["funnel_kept"] = df["a"] < 1.7
    fig = scatter_figure(df, ["a", "b", "c"])
    panels = fig.axes[:9]
    assert f"funnel lost in {int((~df.funnel_kept).sum())}" in fig._suptitle.get_text()
    crosses = [ln for ln in panels[1].get_lines() if ln.get_marker() == "x"]
    np.testing.assert_array_equal(crosses[0].get_xdata(), df["b"][~df.funnel_kept])
    np.testing.assert_array_equal(crosses[0].get_ydata(), df["a"][~df.funnel_kept])
    diagonal = next(ln for ln in panels[4].get_lines() if ln.get_marker() == ".")
    np.testing.assert_array_equal(diagonal.get_ydata(), df["min_funnel_margin"][df.funnel_kept])


def test_sobol_indices_of_a_known_function():
    pytest.importorskip("SALib")
    from mtnftc.studies.sweep.sensitivity import sensitivity

    spec = {
        **BASE,
        "combine": "saltelli",
        "samples": 512,
        "axis": [
            {"path": "controller.mu[0]", "uniform": [1.0, 3.0]},
            {"path": "funnel.xi_inf", "loguniform": [0.01, 0.1]},
        ],
    }
    plan = plan_from_dict(spec)
    assert plan.total == 512 * 4
    v = variants(plan, 0, plan.total)
    mu = np.asarray(v["values"]["controller.mu[0]"])
    xi = np.asarray(v["values"]["funnel.xi_inf"])
    assert 1.0 <= mu.min() and mu.max() <= 3.0 and 0.01 <= xi.min() and xi.max() <= 0.1
    df = pd.DataFrame({"variant": v["variant"], "controller.mu[0]": mu, "funnel.xi_inf": xi})
    df["rms_tracking_error"] = mu**2  # depends on mu only
    table = sensitivity(df, plan.describe(), metrics=["rms_tracking_error"])
    got = table.set_index("axis")
    assert got.loc["controller.mu[0]", "S1"] == pytest.approx(1.0, abs=0.05)
    assert got.loc["funnel.xi_inf", "ST"] == pytest.approx(0.0, abs=1e-9)
    # the same from plain random draws (first-order, RBD-FAST)
    drawn = plan_from_dict({**BASE, "axis": spec["axis"], "monte_carlo": 400})
    v = variants(drawn, 0, drawn.total)
    df = pd.DataFrame({"variant": v["variant"], **{k: v["values"][k] for k in v["values"]}})
    df["rms_tracking_error"] = np.asarray(df["funnel.xi_inf"]) * 10
    got = sensitivity(df, drawn.describe(), metrics=["rms_tracking_error"]).set_index("axis")
    assert got.loc["funnel.xi_inf", "S1"] > 0.9
    assert abs(got.loc["controller.mu[0]", "S1"]) < 0.1


def test_saltelli_sweep_writes_indices_and_figures(tmp_path):
    """A fault after t_final cannot change anything: its severity's total index is 0."""
    pytest.importorskip("SALib")
    spec = {
        "scenario": "paper-example-1",
        "set": ["simulation.t_final=5"],
        "combine": "saltelli",
        "samples": 16,
        "chunk": 64,
        "axis": [
            {"path": "controller.mu[0]", "uniform": [2.0, 20.0]},
            {"path": "actuators.faults[0].w", "uniform": [0.1, 1.0]},  # the fault is at 15 s
        ],
    }
    res = mtnftc.sweep(spec, tmp_path / "s", progress=False)
    assert res.status == "complete" and res.total == 16 * 4
    table = pd.read_csv(tmp_path / "s" / "sensitivity.csv")
    w = table[(table.axis == "actuators.faults[0].w") & (table.metric == "rms_tracking_error")]
    mu = table[(table.axis == "controller.mu[0]") & (table.metric == "rms_tracking_error")]
    assert float(w.ST.iloc[0]) == pytest.approx(0.0, abs=1e-12)
    assert float(mu.ST.iloc[0]) > 0.5
    assert (tmp_path / "s" / "figures" / "distributions.png").stat().st_size > 10_000
    (tmp_path / "s" / "figures" / "distributions.png").unlink()
    assert main(["sweep-plot", str(tmp_path / "s")]) == 0
    assert (tmp_path / "s" / "figures" / "distributions.png").is_file()


def test_boundary_bisection_brackets_the_first_lost_value(tmp_path):
    """With the paper's gains the funnel is lost for xi_inf at 0.01 and kept at 0.05."""
    plan = plan_from_dict({**BASE, "axis": [XI, {"path": "controller.mu[0]", "values": [15.0]}]})
    table = find_boundary(plan, "funnel.xi_inf", steps=8)
    row = table.iloc[0]
    assert row["found"] and not row["kept_at_start"] and row["kept_at_stop"]
    assert 0.01 < row["lower"] < row["upper"] < 0.05
    assert row["upper"] - row["lower"] == pytest.approx(0.195 / 2**8)
    sc = mtnftc.load_scenario("paper-example-1").with_options(t_final=20)
    check = mtnftc.simulate_many(sc, {"funnel.xi_inf": np.array([row["lower"], row["upper"]])})
    np.testing.assert_array_equal(check.metrics["funnel_kept"], [False, True])


def test_a_run_that_stops_early_is_not_kept_by_the_boundary_search():
    # A small divergence bound stops the run (diverged) with the error still in the
    # funnel: such a run has not held, so the bracket [1, 1e3] has a crossing.
    axis = {"path": "simulation.divergence_bound", "values": [1.5, 1.0e3]}
    plan = plan_from_dict({**BASE, "axis": [axis, {"path": "controller.mu[0]", "values": [15.0]}]})
    row = find_boundary(plan, "simulation.divergence_bound", steps=10).iloc[0]
    assert row["found"] and not row["kept_at_start"] and row["kept_at_stop"]
    sc = mtnftc.load_scenario("paper-example-1").with_options(t_final=20)
    check = mtnftc.simulate_many(
        sc, {"simulation.divergence_bound": np.array([row["lower"], row["upper"]])}
    )
    assert list(check["status"]) == ["diverged", "completed"]
    assert bool(check["funnel_kept"][0])  # kept while it ran: not what the search asks


def test_cli_boundary_writes_a_table(tmp_path):
    spec = tmp_path / "b.toml"
    spec.write_text(
        'scenario = "paper-example-1"\nset = ["simulation.t_final=20"]\n'
        '[[axis]]\npath = "funnel.xi_inf"\nrange = {start = 0.005, stop = 0.2, num = 3}\n'
        '[[axis]]\npath = "controller.mu[0]"\nvalues = [15.0, 20.0]\n',
        encoding="utf-8",
    )
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out), "--boundary", "funnel.xi_inf"]) == 0
    table = pd.read_csv(out / "boundary.csv")
    assert list(table["controller.mu[0]"]) == [15.0, 20.0] and table["found"].all()
    assert main(["sweep", str(spec), "--out", str(out), "--boundary", "funnel.a"]) == 2


def test_heatmap_colours_of_a_constant_and_of_a_narrow_map():
    from matplotlib.colors import LogNorm

    from mtnftc.studies.sweep.figures import colour_scale

    norm, note = colour_scale(np.array([[0.35, 0.35 + 3e-8], [0.35, np.nan]]))
    assert (norm.vmin, norm.vmax) == pytest.approx((0.3465, 0.3535))  # 1 % either side
    assert note == " = 0.35 everywhere (spread 3e-08)"
    norm, note = colour_scale(np.array([2.0, 2.002, 2.004]))
    assert norm is None and note == " (spread 0.2 %)"  # 0.004 of 2.004
    norm, note = colour_scale(np.array([0.5, 80.0]))
    assert isinstance(norm, LogNorm) and note == ""
    assert colour_scale(np.array([1.0, 3.0])) == (None, "")


def test_heatmap_titles_say_when_every_variant_kept_the_funnel():
    x, y = np.meshgrid(np.arange(3.0), np.arange(2.0), indexing="ij")
    df = _rows(a=x.ravel(), b=y.ravel(), funnel_kept=[True] * 6)
    df["min_funnel_margin"] = 0.25
    fig = heatmaps_figure(df, "a", "b")
    assert fig.get_suptitle() == "funnel kept in every variant (all 6)"
    assert fig.axes[0].get_title().startswith("min funnel margin = 0.25 everywhere")
    lost = heatmaps_figure(df.assign(funnel_kept=[True, False] * 3), "a", "b")
    assert "funnel kept in 50% of variants" in lost.get_suptitle()


def test_histogram_count_axes_have_integer_ticks():
    from mtnftc.studies.sweep.figures import distributions_figure

    # 35 variants, 29 of them in one bin: a count axis Matplotlib would tick 0, 2.5 .. 30
    rng = np.random.default_rng(3)
    margin = np.concatenate([np.full(29, 0.3), rng.uniform(0.1, 0.5, 6)])
    df = _rows(min_funnel_margin=margin, funnel_kept=[True] * 35)
    fig = distributions_figure(df)
    for ax in fig.axes[:3]:  # the histograms; the CDFs below are fractions
        ticks = ax.get_yticks()
        assert ticks.size >= 3 and np.all(ticks == np.round(ticks)), ticks


def test_sweep_plot_draws_any_metric_column_and_names_the_valid_ones(tmp_path, capsys):
    # A fixed-seed grid where the fault is known: the tracking is the same in every
    # variant, only the commands (and so the control energy) change with the lock value.
    spec = {
        **BASE,
        "set": ["simulation.t_final=3", "actuators.faults[1].time=1"],
        "axis": [
            {"path": "actuators.faults[1].value", "values": [10.0, 60.0]},
            {"path": "controller.mu[0]", "values": [55.0, 60.0]},
        ],
    }
    folder = tmp_path / "s"
    mtnftc.sweep(spec, folder, progress=False)
    assert main(["sweep-plot", str(folder), "--metrics", "control_energy,n_steps"]) == 0
    assert (folder / "figures" / "heatmaps.png").stat().st_size > 5_000
    df = mtnftc.read_sweep(folder)
    fig = heatmaps_figure(
        df, "actuators.faults[1].value", "controller.mu[0]", ("control_energy", "peak_input")
    )
    titles = [ax.get_title() for ax in fig.axes[:2]]  # the maps (their colour bars follow)
    assert titles[0].startswith("control energy") and titles[1].startswith("peak input")
    capsys.readouterr()
    before = (folder / "figures" / "heatmaps.png").read_bytes()
    assert main(["sweep-plot", str(folder), "--metrics", "energy"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--metrics: no metric 'energy'" in err
    assert "control_energy" in err and "peak_input" in err and "variant," not in err
    assert (folder / "figures" / "heatmaps.png").read_bytes() == before  # nothing redrawn
