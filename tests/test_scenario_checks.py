"""replace_parts: a scenario's copy reruns the checks that read a replaced part, only.

Each check across parts declares the parts it reads (scenario._CROSS_CHECKS), and each
piece of the driver arrays a batch shares over its variants too (_packing.READS); a
scenario that records what is read of it shows that none reads more.
"""

from __future__ import annotations

import dataclasses
import types

import pytest

import mtnftc
from mtnftc.errors import ScenarioError
from mtnftc.scenario.core import _CROSS_CHECKS, _KINDS, Scenario, replace_parts
from mtnftc.scenario.files import scenario_from_dict, scenario_to_dict
from mtnftc.simulation.engines import _packing
from mtnftc.simulation.engines._tableau import tableau


class _Reading:
    """A scenario that notes which of its parts are read (properties and checks included)."""

    def __init__(self, sc: Scenario):
        self._sc, self.read = sc, set()

    def __getattr__(self, name: str):
        if name in _KINDS:
            self.read.add(name)
        attr = getattr(Scenario, name, None)
        if isinstance(attr, property):
            return attr.fget(self)
        if isinstance(attr, types.FunctionType):
            return types.MethodType(attr, self)
        return getattr(self._sc, name)


def _scenarios() -> list:
    ex1 = mtnftc.load_scenario("paper-example-1")
    data = scenario_to_dict(ex1)
    data["actuators"]["faults"] = [
        {"actuator": 1, "kind": "loss_of_effectiveness", "time": 1.5, "w": 0.35, "ramp": 2.0},
        {"actuator": 2, "kind": "stuck", "time": 2.0},
    ]
    data["implementation"] = {"sample_time": 0.01, "saturation": 30.0, "lock_estimate_error": 0.5}
    sampled = scenario_from_dict(data)
    data["switching"] = {
        "kind": "state",
        "regions": [{"mode": 2, "when": "x2 > 0.3"}, {"mode": 1}],
    }
    return [
        ex1,
        mtnftc.load_scenario("paper-example-2"),
        sampled,
        scenario_from_dict(data),
        dataclasses.replace(ex1, controller=mtnftc.PPCController(k=(2.5, 3.5, 4.5))),
        dataclasses.replace(ex1, controller=mtnftc.PIDController(kp=20.0, ki=5.0)),
        dataclasses.replace(ex1, switching=mtnftc.RandomSwitching(2.0, 6.0, seed=3)),
    ]


@pytest.mark.parametrize("check", [name for name, _ in _CROSS_CHECKS])
def test_each_check_reads_only_the_parts_it_declares(check):
    declared = dict(_CROSS_CHECKS)[check]
    for sc in _scenarios():
        reading = _Reading(sc)
        getattr(Scenario, check)(reading)
        assert reading.read and reading.read <= declared, (sc.name, reading.read - declared)


@pytest.mark.parametrize("piece", list(_packing.READS))
def test_each_shared_piece_reads_only_the_parts_it_declares(piece):
    make = {
        "numbers": lambda sc: _packing._controller_numbers(
            sc, sc.controller.compiled_numbers(sc, sc.controller.constants(sc))
        ),
        "options": lambda sc: _packing._options(sc, tableau("RK45"), 0.0),
        "ipar": lambda sc: _packing._method_ipar(sc, tableau("DOP853"), 0.01),
    }[piece]
    for sc in _scenarios():
        reading = _Reading(sc)
        make(reading)
        assert reading.read and reading.read <= set(_packing.READS[piece]), (sc.name, reading.read)


def test_replace_parts_is_replace():
    ex1 = mtnftc.load_scenario("paper-example-1")
    faults = (mtnftc.LossOfEffectiveness(1, 4.5, 0.25), ex1.actuators.faults[1])
    parts = {
        "actuators": dataclasses.replace(ex1.actuators, faults=faults),
        "switching": mtnftc.RandomSwitching(1.5, 2.5, seed=7),
    }
    assert replace_parts(ex1, **parts) == dataclasses.replace(ex1, **parts)
    assert replace_parts(ex1) == ex1 and replace_parts(ex1) is not ex1
    with pytest.raises(TypeError, match="no field 'nope'"):
        replace_parts(ex1, nope=1)


@pytest.mark.parametrize(
    ("part", "value"),
    [
        ("controller", "controller"),  # not a controller: the kind is checked
        ("funnel", None),
        ("switching", mtnftc.PeriodicSwitching(1.0, (1, 3))),  # names mode 3
    ],
)
def test_replace_parts_fails_as_replace_does(part, value):
    ex1 = mtnftc.load_scenario("paper-example-1")
    if value is None:
        value = dataclasses.replace(ex1.funnel, xi_inf=0.001, xi_0=0.005)  # x1(0) outside
    with pytest.raises(ScenarioError) as full:
        dataclasses.replace(ex1, **{part: value})
    with pytest.raises(ScenarioError) as partial:
        replace_parts(ex1, **{part: value})
    assert str(partial.value) == str(full.value)


def test_the_readings_are_checked_once_per_settings_and_bound(monkeypatch):
    """A batch's variants share their implementation: its readings check ran once."""
    from mtnftc.system.implementation import Implementation

    calls = []
    real = Implementation._readings_checked

    def counted(self, n, bound):
        calls.append((n, bound))
        real(self, n, bound)

    monkeypatch.setattr(Implementation, "_readings_checked", counted)
    imp = Implementation(sample_time=0.01, noise=0.002, noise_seed=4, quantisation=0.001)
    for _ in range(3):
        imp._check_readings(2, 1e6)
    imp._check_readings(2, 3e6)
    assert calls == [(2, 1e6), (2, 3e6)]
    bad = Implementation(sample_time=0.01, noise=1e308, noise_seed=4)
    for _ in range(2):  # a check that fails is not remembered as passed
        with pytest.raises(ScenarioError, match="noisy reading"):
            bad._check_readings(2, 1e6)
    assert calls[2:] == [(2, 1e6), (2, 1e6)]
