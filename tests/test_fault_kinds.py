"""Float, bias and intermittent faults: phases, (8) by hand, both engines, files."""

from __future__ import annotations

import numpy as np
import pytest
from test_compiled import _agree

import mtnftc
from mtnftc import ActuatorFaults, LockInPlace, LossOfEffectiveness, ScenarioError
from mtnftc.scenario.files import scenario_from_dict, scenario_to_dict, scenario_to_toml
from mtnftc.simulation.engines._packing import actuator_table
from mtnftc.simulation.engines.closed_loop import ClosedLoop
from mtnftc.system.faults import Bias, Floating

RHO = (2.0, 0.5, 1.5)
HBAR = (1.5, 4.0, 2.5)
FAULTS = (
    Bias(1, 2.0, 0.3, w=0.8, until=6.0),
    Floating(2, 4.0),
    LockInPlace(3, 5.0, -2.0, until=7.0),
    LossOfEffectiveness(3, 3.0, 0.4),
)


def test_phases_by_hand():
    act = ActuatorFaults(rho=RHO, faults=FAULTS)
    phases = act.phases()
    assert [p.start for p in phases] == [0.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]
    assert act.times == [2.0, 3.0, 4.0, 5.0]  # onsets only: the fault windows of the metrics
    # h' = sum W_j hbar_j rho_j with hbar rho = (3, 2, 3.75); sums = hbar . V
    expected = [
        (8.75, 0.0),  # healthy
        (0.8 * 3 + 2 + 3.75, 1.5 * 0.3),  # actuator 1 biased: w = 0.8, b = 0.3
        (2.4 + 2 + 0.4 * 3.75, 0.45),  # actuator 3 loses 60 %
        (2.4 + 1.5, 0.45),  # actuator 2 floats
        (2.4, 0.45 + 2.5 * -2.0),  # actuator 3 locks at -2 over its loss (latest wins)
        (3.0, -5.0),  # the bias ends: actuator 1 healthy again
        (3.0 + 1.5, 0.0),  # the lock ends: actuator 3's loss of effectiveness is back
    ]
    got = [(p.h_prime(HBAR, RHO), p.locked_sum(HBAR)) for p in phases]
    np.testing.assert_allclose(got, expected, rtol=1e-15, atol=1e-15)
    u = np.array([1.25, 2.0, 3.0])
    np.testing.assert_allclose(phases[4].outputs(u), [0.8 * 1.25 + 0.3, 0.0, -2.0])
    np.testing.assert_allclose(phases[6].outputs(u), [1.25, 0.0, 1.2])
    assert [act.phase_index(t) for t in (1.9, 2.0, 6.5, 7.0, 99.0)] == [0, 1, 5, 6, 6]


def test_listed_on_off_pattern_is_several_faults():
    on_off = (LockInPlace(1, 1.0, 4.0, until=2.0), LockInPlace(1, 3.0, 4.0, until=4.5))
    act = ActuatorFaults(rho=(1.0, 1.0), faults=on_off)
    locked = [bool(p.locked[0]) for p in act.phases()]
    assert [p.start for p in act.phases()] == [0.0, 1.0, 2.0, 3.0, 4.5]
    assert locked == [False, True, False, True, False]


def test_periodic_pattern():
    # locked at 4 on [1, 1.5), [3, 3.5), [5, 5.5), over a loss of effectiveness from 2 s
    pattern = LockInPlace(1, 1.0, 4.0, until=1.5, period=2.0, repeat=3)
    act = ActuatorFaults(rho=(1.0, 1.0), faults=(pattern, LossOfEffectiveness(1, 2.0, 0.35)))
    phases = act.phases()
    assert [p.start for p in phases] == [0.0, 1.0, 1.5, 2.0, 3.0, 3.5, 5.0, 5.5]
    assert [bool(p.locked[0]) for p in phases] == [0, 1, 0, 0, 1, 0, 1, 0]
    assert [float(p.w[0]) for p in phases if not p.locked[0]] == [1.0, 1.0, 0.35, 0.35, 0.35]
    assert act.times == [1.0, 2.0]


@pytest.mark.parametrize(
    ("make", "key", "words"),
    [
        (lambda: Floating(1, 2.0, until=2.0), "until", "after the fault's time 2"),
        (lambda: Floating(1, 2.0, period=3.0, repeat=2), "period", "needs until"),
        (lambda: Floating(1, 2.0, until=3.5, period=1.5, repeat=2), "period", "= 1.5, got 1.5"),
        (lambda: Floating(1, 2.0, until=3.0, repeat=2), "repeat", "needs a period"),
        (lambda: Floating(1, 2.0, until=3.0, period=2.0, repeat=1001), "repeat", "<= 1000"),
        (lambda: Bias(1, 2.0, 0.5, w=0.0), "w", "(0, 1]"),
    ],
)
def test_api_rejects(make, key, words):
    with pytest.raises(ScenarioError) as info:
        make()
    assert info.value.key == key and words in info.value.reason


def _example1(faults: list[dict], t_final: float = 6.0, **implementation) -> mtnftc.Scenario:
    data = scenario_to_dict(mtnftc.load_scenario("paper-example-1"))
    data["actuators"]["faults"] = faults
    data["simulation"]["t_final"] = t_final
    if implementation:
        data["implementation"] = implementation
    return scenario_from_dict(data)


KINDS = {
    "bias": [{"actuator": 1, "kind": "bias", "time": 1.5, "value": 3.0, "w": 0.7}],
    "float": [{"actuator": 2, "kind": "float", "time": 1.5}],
    "periodic": [
        {
            "actuator": 1,
            "kind": "bias",
            "time": 1.0,
            "value": -2.0,
            "until": 1.5,
            "period": 1.25,
            "repeat": 3,
        },
    ],
    "intermittent": [
        {"actuator": 2, "kind": "lock_in_place", "time": 1.5, "value": 6.0, "until": 3.25},
        {"actuator": 1, "kind": "loss_of_effectiveness", "time": 2.0, "w": 0.4, "until": 4.5},
    ],
}


def test_segments_and_actuator_table():
    sc = _example1(KINDS["bias"] + KINDS["intermittent"])
    act = actuator_table(sc)
    # phases from 0, 1.5, 2, 3.25, 4.5; actuator 1 biased from 1.5, its loss over [2, 4.5)
    np.testing.assert_array_equal(act[:, 0, 1], [1.0, 0.7, 0.4, 0.4, 0.7])  # W_1
    np.testing.assert_array_equal(act[:, 0, 2], [0.0, 3.0, 0.0, 0.0, 3.0])  # V_1
    np.testing.assert_array_equal(act[:, 1, 2], [0.0, 6.0, 6.0, 0.0, 0.0])  # V_2
    seg = next(g for g in ClosedLoop(sc).segments() if g.start == 2.0)
    # mode 1 (hbar = 4, 2): h' = 0.4 * 4; sum = 2 * 6 (the bias is not in force under the loss)
    assert seg.mode == 1 and (seg.h_prime, seg.locked_sum) == (1.6, 12.0)
    assert (seg.ctrl_h_prime, seg.ctrl_locked_sum) == (1.6, 12.0)  # fault aware
    seg = next(g for g in ClosedLoop(sc).segments() if g.start == 4.5)
    assert seg.mode == 2 and (seg.h_prime, seg.locked_sum) == (0.7 * 2 + 1, 2 * 3.0)


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_engines_agree(kind):
    com, ref = _agree(_example1(KINDS[kind]))
    assert com.status == "completed"
    # the compiled engine's max |v_j| comes from its actuator table, the reference's from (5)
    np.testing.assert_allclose(
        com.metrics["max_abs_actuator_output"], ref.metrics["max_abs_actuator_output"], rtol=1e-4
    )
    inside = (ref.t > 1.6) & (ref.t < 3.2)
    if kind == "bias":
        np.testing.assert_allclose(ref["v1"][inside], 0.7 * ref["u1"][inside] + 3.0, rtol=1e-12)
    elif kind == "periodic":  # biased on [1, 1.5), [2.25, 2.75), [3.5, 4)
        phase = (ref.t - 1.0) % 1.25
        on = (phase < 0.5) & (ref.t >= 1.0) & (ref.t < 4.0)
        ends = np.isclose(phase, 0.0) | np.isclose(phase, 0.5) | np.isclose(phase, 1.25)
        np.testing.assert_allclose(ref["v1"][on & ~ends], ref["u1"][on & ~ends] - 2.0, rtol=1e-12)
        assert np.all(ref["v1"][~on & ~ends] == ref["u1"][~on & ~ends])
    elif kind == "float":
        assert np.all(ref["v2"][inside] == 0.0) and np.all(com["v2"][inside] == 0.0)
    else:
        assert np.all(ref["v2"][inside] == 6.0) and np.all(ref["v2"][ref.t > 3.3] != 6.0)


def test_round_trip(tmp_path):
    faults = [
        *KINDS["intermittent"],
        {"actuator": 1, "kind": "bias", "time": 4.0, "value": -1.25},
        {"actuator": 1, "kind": "bias", "time": 4.5, "value": 2.5, "w": 0.3, "until": 5.0},
        {"actuator": 2, "kind": "float", "time": 5.0, "until": 5.5},
        {
            "actuator": 2,
            "kind": "bias",
            "time": 0.5,
            "value": 1.0,
            "until": 0.75,
            "period": 2.5,
            "repeat": 2,
        },
    ]
    sc = _example1(faults, detection_delay=0.35, lock_estimate_error=[0.5, -1.5])
    data = scenario_to_dict(sc)
    assert data["actuators"]["faults"][2] == faults[2]  # a bias's w = 1 is left out
    assert data["implementation"] == {"detection_delay": 0.35, "lock_estimate_error": [0.5, -1.5]}
    path = tmp_path / "kinds.toml"
    path.write_text(scenario_to_toml(sc), encoding="utf-8")
    back = mtnftc.load_scenario(path)
    assert back.actuators == sc.actuators and back.implementation == sc.implementation
    assert scenario_to_dict(back) == data and back.derived() == sc.derived()
    assert "implementation" not in scenario_to_dict(_example1(faults))  # default: not written


@pytest.mark.parametrize(
    ("fault", "key", "words"),
    [
        ({"kind": "float", "time": 2.0, "until": 2.0}, "until", "after the fault's time 2"),
        ({"kind": "float", "time": 2.0, "period": 2.0}, "period", "needs until"),
        ({"kind": "float", "time": 2.0, "until": "inf"}, "until", "expected a number"),
        ({"kind": "bias", "time": 2.0}, "value", "missing required key"),
        ({"kind": "bias", "time": 2.0, "value": 1.0, "w": 1.5}, "w", "(0, 1]"),
        ({"kind": "float", "time": 2.0, "value": 1.0}, "", "unknown key 'value'"),
        ({"kind": "jammed", "time": 2.0}, "kind", "stuck, float, bias, got 'jammed'"),
    ],
)
def test_file_rejects(fault, key, words):
    with pytest.raises(ScenarioError) as info:
        _example1([{"actuator": 1, **fault}])
    where = "actuators.faults[0]" + (f".{key}" if key else "")
    assert info.value.key == where and words in info.value.reason
    assert "\n" not in str(info.value)


def test_every_actuator_floating_or_locked_is_rejected():
    with pytest.raises(ScenarioError, match="locked or floating from t = 3: the plant"):
        _example1(
            [
                {"actuator": 1, "kind": "float", "time": 3.0, "until": 4.0},
                {"actuator": 2, "kind": "lock_in_place", "time": 1.0, "value": 2.0},
            ]
        )
