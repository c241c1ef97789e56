"""Names and units of states, inputs and modes: the scenario keys, their checks, where shown."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")


import re

import numpy as np
import pytest

import mtnftc
from mtnftc.cli import main
from mtnftc.scenario.files import scenario_to_toml
from mtnftc.simulation.plotting import plot_figure

# Example 2 (n = 2, p = 2, s = 2) with every label given, over a short horizon.
LABELS = [
    'plant.names=["concentration", "temperature"]',
    'plant.units=["mol/l", "K"]',
    'plant.input_names=["coolant", "heater"]',
    'plant.input_units=["K/s", "K/s"]',
    'plant.mode_names=["feed A", "feed B"]',
]
SHORT = ["simulation.t_final=5"]


@pytest.fixture(scope="module")
def named():
    return mtnftc.load_scenario("paper-example-2", [*SHORT, *LABELS])


@pytest.fixture(scope="module")
def runs(named):
    plain = mtnftc.simulate(mtnftc.load_scenario("paper-example-2", SHORT))
    return plain, mtnftc.simulate(named)


def test_the_keys_are_read_and_written_back(named, tmp_path):
    pl = named.plant
    assert pl.names == ("concentration", "temperature") and pl.units == ("mol/l", "K")
    assert pl.input_names == ("coolant", "heater") and pl.input_units == ("K/s", "K/s")
    assert pl.mode_names == ("feed A", "feed B")
    assert (pl.state_name(2), pl.input_unit(1), pl.mode_name(2)) == (
        "temperature",
        "K/s",
        "feed B",
    )
    text = scenario_to_toml(named)
    assert 'names = ["concentration", "temperature"]' in text
    assert 'mode_names = ["feed A", "feed B"]' in text
    path = tmp_path / "resolved.toml"
    path.write_text(text)
    again = mtnftc.load_scenario(path)
    assert again.plant == named.plant and scenario_to_toml(again) == text


def test_without_labels_nothing_changes():
    sc = mtnftc.load_scenario("paper-example-1")
    pl = sc.plant
    assert pl.names == pl.units == pl.input_names == pl.input_units == pl.mode_names == ()
    assert (pl.state_name(3), pl.input_name(2), pl.mode_name(1), pl.state_unit(1)) == (
        "x3",
        "u2",
        "1",
        "",
    )
    text = scenario_to_toml(sc)
    assert "names" not in text and "units" not in text


def test_show_prints_the_labels(capsys):
    assert main(["show", "paper-example-2", "--set", LABELS[0], "--set", LABELS[4]]) == 0
    out = capsys.readouterr().out
    assert 'names = ["concentration", "temperature"]' in out
    assert 'mode_names = ["feed A", "feed B"]' in out


@pytest.mark.parametrize(
    ("setting", "message"),
    [
        ('plant.names=["c"]', "plant.names: expected n = 2 state names, got 1"),
        ('plant.units="K"', "plant.units: expected a list of n = 2 state units, got str"),
        ('plant.input_names=["a", 2]', "plant.input_names[1]: expected a string, got int"),
        (
            'plant.input_units=["K", "K", "K"]',
            "plant.input_units: expected p = 2 input units, got 3",
        ),
        ('plant.mode_names=["a", " "]', "plant.mode_names[1]: must not be blank"),
        ('plant.names=["a", "b\\nc"]', "plant.names[1]: must be one line of printable text"),
        ("plant.mode_names=[1.5, 2.5]", "plant.mode_names[0]: expected a string, got float"),
    ],
)
def test_a_wrong_label_is_one_line_naming_the_key(setting, message, capsys):
    assert main(["validate", "paper-example-2", "--set", setting]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err


def test_an_empty_unit_is_allowed_an_empty_name_is_not():
    sc = mtnftc.load_scenario("paper-example-2", ['plant.units=["", "K"]'])
    assert sc.plant.state_unit(1) == "" and sc.plant.state_unit(2) == "K"
    with pytest.raises(mtnftc.ScenarioError, match=r"plant\.names\[0\]: must not be blank"):
        mtnftc.load_scenario("paper-example-2", ['plant.names=["", "T"]'])


def test_results_are_bit_for_bit_those_without_labels(runs, tmp_path):
    plain, named = runs
    assert plain.names == named.names  # the series keep x1, u1 ...
    for name in plain.names:
        np.testing.assert_array_equal(plain[name], named[name])
    assert plain.metrics_json() == named.metrics_json()
    head = named.to_csv(tmp_path / "n.csv").read_text().splitlines()[0]
    assert head == plain.to_csv(tmp_path / "p.csv").read_text().splitlines()[0]
    assert head.startswith("t,y,y_d,gamma,funnel_lower,funnel_upper,sigma,x1,x2,u1,u2")


def test_labels_name_the_series_in_tables(runs):
    plain, named = runs
    assert plain.labels == {name: name for name in plain.names}
    labels = named.labels
    assert labels["x1"] == "x1: concentration [mol/l]"
    assert labels["x2"] == "x2: temperature [K]"
    assert labels["u2"] == "u2: heater [K/s]" and labels["v1"] == "v1: coolant [K/s]"
    assert labels["gamma"] == "gamma [mol/l]" and labels["v_F"] == "v_F"
    pd = pytest.importorskip("pandas")
    frame = named.to_pandas(labelled=True)
    assert isinstance(frame, pd.DataFrame)
    assert list(frame.columns) == [labels[n] for n in named.names]
    assert list(named.to_pandas().columns) == named.names


def test_figures_use_the_names_and_units(runs):
    _, r = runs
    tracking = plot_figure(r, "tracking").axes[0]
    assert tracking.get_ylabel() == "output $y$ (concentration), reference $y_d$ [mol/l]"
    assert "output $y = x_1$ (concentration)" in [
        t.get_text() for t in tracking.get_legend().texts
    ]
    assert plot_figure(r, "funnel").axes[0].get_ylabel() == r"tracking error $\gamma$ [mol/l]"
    inputs = plot_figure(r, "inputs").axes[0]
    assert inputs.get_ylabel() == "actuator output $v_j$ [K/s]"
    legend = [t.get_text() for t in inputs.get_legend().texts]
    assert legend[:2] == ["$v_1$ (coolant)", "$v_2$ (heater)"]
    assert plot_figure(r, "v_F").axes[0].get_ylabel() == "compensation $v_F$ [K/s]"
    states = plot_figure(r, "states").axes[0]
    assert states.get_ylabel() == "state temperature $x_2$ [K]"
    assert "temperature $x_2$ [K]" in [t.get_text() for t in states.get_legend().texts]
    switching = plot_figure(r, "switching").axes[0]
    assert [t.get_text() for t in switching.get_yticklabels()] == ["feed A (1)", "feed B (2)"]
    overview = plot_figure(r, "overview")
    assert overview.axes[4].get_ylabel() == "state temperature $x_2$ [K]"


def test_units_that_differ_go_in_each_legend_entry_and_a_dollar_is_text(tmp_path):
    sc = mtnftc.load_scenario(
        "paper-example-2",
        [*SHORT, 'plant.input_names=["cost $", "b"]', 'plant.input_units=["$/h", "W"]'],
    )
    r = mtnftc.simulate(sc)
    inputs = plot_figure(r, "inputs")
    ax = inputs.axes[0]
    assert ax.get_ylabel() == "actuator output $v_j$"  # no unit they share
    legend = [t.get_text() for t in ax.get_legend().texts]
    assert legend[:2] == [r"$v_1$ (cost \$) [\$/h]", "$v_2$ (b) [W]"]
    inputs.savefig(tmp_path / "inputs.png")  # a lone $ would fail here as mathtext
    assert (tmp_path / "inputs.png").stat().st_size > 10_000


def test_the_starter_file_lists_the_keys_commented(tmp_path):
    from mtnftc.scenario.starter import default_starter, starter_toml

    text = starter_toml(default_starter())
    assert '# names = ["state 1", "state 2"]' in text
    assert '# mode_names = ["mode 1", "mode 2"]' in text
    path = tmp_path / "s.toml"
    path.write_text(text.replace("# names = ", "names = "))
    assert mtnftc.load_scenario(path).plant.names == ("state 1", "state 2")


def test_repr_lists_the_labels(named):
    text = repr(named)
    assert "labels     states concentration [mol/l], temperature [K]; inputs coolant [K/s]" in text
    assert "modes feed A, feed B" in text
    assert "labels" not in repr(mtnftc.load_scenario("paper-example-2"))


def test_the_api_takes_the_labels_and_checks_them():
    sc = mtnftc.load_scenario("paper-example-2")
    modes, x0 = sc.plant.modes, sc.plant.x0
    plant = mtnftc.Plant(modes=modes, x0=x0, names=("c", "T"), mode_names=None)
    assert plant.names == ("c", "T") and plant.mode_names == ()
    with pytest.raises(mtnftc.ScenarioError, match=r"input_units: expected p = 2 input units"):
        mtnftc.Plant(modes=modes, x0=x0, input_units=["K/s"])


def test_the_report_names_the_inputs_and_gives_the_units(runs, tmp_path):
    from mtnftc.output import write_run
    from mtnftc.studies.report import report_html

    plain, named = runs
    write_run(plain, tmp_path / "plain", figures="none")
    write_run(named, tmp_path / "named", figures="none")
    rows = {}
    for which in ("plain", "named"):
        page = report_html(tmp_path / which)
        rows[which] = dict(
            re.findall(r"<tr><td>([^<]*)</td><td class=\"num\">[^<]*</td><td>([^<]*)</td>", page)
        )
    assert rows["plain"]["rms tracking error, funnel settled"] == "y&#x27;s unit"
    assert rows["named"]["rms tracking error, funnel settled"] == "mol/l"  # the output's
    assert rows["named"]["max |u_j| (commands, per actuator): coolant, heater"] == "K/s"
    assert rows["named"]["control energy, integral of sum u_j^2"] == "(K/s)^2 s"
    assert rows["named"]["max |x_i| (plant states)"] == "x&#x27;s unit"  # mol/l and K differ
