"""Scenario files: built-ins, the writer round trip, --set overrides."""

from __future__ import annotations

import pytest
import sympy as sp

from mtnftc import (
    PeriodicSwitching,
    RandomSwitching,
    Scenario,
    ScenarioError,
    ScheduledSwitching,
    apply_overrides,
    builtin_scenarios,
    load_scenario,
    scenario_from_dict,
    scenario_to_dict,
    scenario_to_toml,
)
from mtnftc.scenario.files import read_scenario_dict

EXAMPLES = ("paper-example-1", "paper-example-2")


@pytest.mark.parametrize("name", EXAMPLES)
def test_builtins_load(name):
    assert name in builtin_scenarios()
    sc = load_scenario(name)
    assert isinstance(sc, Scenario)
    assert sc.name == name
    assert (sc.p, sc.s) == (2, 2)
    assert isinstance(sc.switching, PeriodicSwitching)
    # the same through the path
    assert scenario_to_dict(load_scenario(builtin_scenarios()[name])) == scenario_to_dict(sc)


def test_example1_content(example1):
    x1, x2, x3 = (sp.Symbol(f"x{i}", real=True) for i in (1, 2, 3))
    assert example1.n == 3
    assert example1.plant.modes[0].l[2] == sp.Float(0.2) * x2 * x3**2
    assert example1.plant.external_fault.E == x1 * x2 * x3
    assert example1.plant.external_fault.time == 25.0
    assert example1.controller.mu == (15.0, 8.0, 5.0)
    assert example1.breakpoints()[:4] == [4.0, 8.0, 12.0, 15.0]


@pytest.mark.parametrize("name", EXAMPLES)
def test_toml_round_trip(name, tmp_path):
    sc = load_scenario(name)
    text = scenario_to_toml(sc)
    path = tmp_path / "copy.toml"
    path.write_text(text, encoding="utf-8")
    back = load_scenario(path)
    assert scenario_to_dict(back) == scenario_to_dict(sc)
    assert back.derived() == sc.derived()


@pytest.mark.parametrize(
    "switching",
    [
        {"kind": "schedule", "times": [0.0, 3.5, 10.0], "modes": [2, 1, 2]},
        {"kind": "random", "min_dwell": 0.5, "max_dwell": 3.0, "seed": 7, "initial_mode": 2},
    ],
)
def test_round_trip_other_switching(switching, example1_dict, tmp_path):
    example1_dict["switching"] = switching
    example1_dict["controller"]["mtn"] = {"basis": "full", "order": 3, "inputs": "states"}
    example1_dict["simulation"]["settle_time"] = 7.0
    sc = scenario_from_dict(example1_dict)
    assert isinstance(sc.switching, (ScheduledSwitching, RandomSwitching))
    path = tmp_path / "sw.toml"
    path.write_text(scenario_to_toml(sc), encoding="utf-8")
    back = load_scenario(path)
    assert scenario_to_dict(back) == scenario_to_dict(sc)
    assert back.switching.segments(50.0) == sc.switching.segments(50.0)


def test_defaults_fill_in(example1_dict):
    del example1_dict["actuators"]["rho"]
    del example1_dict["controller"]["mtn"]
    for key in ("c", "Lambda", "c_F", "Lambda_F", "fault_aware", "betahat0", "betahat_F0"):
        del example1_dict["controller"][key]
    del example1_dict["simulation"]
    del example1_dict["switching"]["sequence"]
    sc = scenario_from_dict(example1_dict)
    assert sc.actuators.rho == (1.0, 1.0)
    assert sc.controller.c == (1.0, 1.0, 1.0)
    assert sc.controller.basis.kind == "pure" and sc.controller.basis.order == 2
    assert sc.controller.inputs == "errors"
    assert sc.switching.sequence == (1, 2)
    assert sc.simulation.t_final == 50.0


def test_overrides(example1_dict):
    data = apply_overrides(
        example1_dict,
        [
            "funnel.a=0.5",
            "controller.mu=[20, 10, 6]",
            "controller.c[1]=2.5",
            "actuators.faults[1].value=-3",
            "plant.modes[0].l[0]=0.3*x1*cos(x1)",
            'reference.y_d="sin(t)"',
            "controller.fault_aware=false",
            "controller.mtn.inputs=states",
            "simulation.t_final = 10",
            "name=quick",
            "simulation.max_step=0.1",
        ],
    )
    assert example1_dict["funnel"]["a"] == 1.0  # the input is not modified
    sc = scenario_from_dict(data)
    x1 = sp.Symbol("x1", real=True)
    t = sp.Symbol("t", real=True)
    assert sc.funnel.a == 0.5
    assert sc.controller.mu == (20.0, 10.0, 6.0)
    assert sc.controller.c == (1.0, 2.5, 1.0)
    assert sc.actuators.faults[1].value == -3.0
    assert sc.plant.modes[0].l[0] == sp.Float(0.3) * x1 * sp.cos(x1)
    assert sc.reference.y_d == sp.sin(t)
    assert sc.controller.fault_aware is False
    assert sc.controller.inputs == "states"
    assert sc.simulation.t_final == 10.0
    assert sc.simulation.max_step == 0.1
    assert sc.name == "quick"


def test_override_appends_and_creates(example1_dict):
    data = apply_overrides(
        example1_dict,
        [
            "actuators.faults[2]={actuator = 1, kind = 'loss_of_effectiveness', time = 30.0,"
            " w = 0.8}",
            "simulation.settle_time=8",
        ],
    )
    sc = scenario_from_dict(data)
    assert len(sc.actuators.faults) == 3
    assert len(sc.actuators.phases()) == 3
    assert sc.simulation.settle_time == 8.0
    del example1_dict["simulation"]
    data = apply_overrides(example1_dict, ["simulation.t_final=3"])
    assert scenario_from_dict(data).simulation.t_final == 3.0


def test_load_with_overrides_names_set():
    sc = load_scenario("paper-example-2", ["funnel.xi_0=2.5"])
    assert sc.funnel.xi_0 == 2.5
    with pytest.raises(ScenarioError) as info:
        load_scenario("paper-example-2", ["funnel.xi_0=0.1"])
    message = str(info.value)
    assert "paper-example-2.toml" in message and "--set" in message
    assert "funnel.xi_0" in message


def test_read_scenario_dict(tmp_path, example1_text):
    path = tmp_path / "a.toml"
    path.write_text(example1_text, encoding="utf-8")
    data, source = read_scenario_dict(path)
    assert source == str(path)
    assert data["funnel"]["xi_0"] == 3.0
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf" + example1_text.encode())
    assert read_scenario_dict(bom)[0] == data


@pytest.mark.parametrize("l1", ["0.0", "-0.0", "0.0*x1 + 0.0", "0.1 + 0.2 - 0.3", "sin(0.0*x1)"])
def test_an_l_equal_to_zero_at_the_origin_is_accepted(l1, tmp_path):
    """``l = [..., "0.0"]`` is l_i(0) = 0: a Float zero (or rounding of one) passes."""
    text = (builtin_scenarios()["paper-example-2"]).read_text()
    path = tmp_path / "s.toml"
    path.write_text(text.replace('l = ["-0.1*x1", "0"]', f'l = ["-0.1*x1", "{l1}"]'))
    sc = load_scenario(path)
    l_ = sc.plant.modes[0].l[1]
    assert abs(float(l_.subs(dict.fromkeys(l_.free_symbols, 0)))) < 1e-15


@pytest.mark.parametrize("l1", ["0.5", "1e-9", "0.0 + cos(x1)"])
def test_an_l_not_zero_at_the_origin_is_still_refused(l1, tmp_path):
    text = (builtin_scenarios()["paper-example-2"]).read_text()
    path = tmp_path / "s.toml"
    path.write_text(text.replace('l = ["-0.1*x1", "0"]', f'l = ["-0.1*x1", "{l1}"]'))
    with pytest.raises(ScenarioError, match=r"plant\.modes\[0\]\.l\[1\].*needs l_i\(0\) = 0, got"):
        load_scenario(path)
