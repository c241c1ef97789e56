"""A gradual loss of effectiveness (a ramp of w) and stuck actuators, in both engines.

Each is checked against an independent path: a ramp against staircases of plain
losses of effectiveness that converge to it, a stuck actuator against the lock-in-place
at the value it captured (the same equations, written with the paper's (4)).
"""

from __future__ import annotations

import numpy as np
import pytest
from test_compiled import _agree

import mtnftc
from mtnftc import ActuatorFaults, LossOfEffectiveness, ScenarioError, Stuck
from mtnftc.scenario.files import scenario_from_dict, scenario_to_dict, scenario_to_toml
from mtnftc.simulation.engines import _kernels
from mtnftc.simulation.engines._packing import actuator_table, pack, resolve_method
from mtnftc.simulation.engines.closed_loop import ClosedLoop

RHO = (1.5, 0.5)
HBAR = (2.5, 4.0)


def test_ramp_phases_by_hand():
    act = ActuatorFaults(rho=RHO, faults=(LossOfEffectiveness(1, 2.0, 0.4, ramp=3.0),))
    phases = act.phases()
    assert act.change_times == [2.0, 5.0]  # the ramp's end is a change time
    assert [p.start for p in phases] == [0.0, 2.0, 5.0]
    ramp = phases[1]
    assert ramp.ramping and not phases[2].ramping
    # w(t) = 1 + (0.4 - 1) (t - 2) / 3: 0.8 at t = 3, 0.5 at 4.5; h' = w 2.5 1.5 + 4 0.5
    np.testing.assert_allclose(ramp.gain_at(3.0), [0.8, 1.0], rtol=1e-15)
    np.testing.assert_allclose(ramp.gain_at(np.array([2.0, 4.5])), [[1.0, 0.5], [1.0, 1.0]])
    np.testing.assert_allclose(ramp.gain_rate(3.0), [-0.2, 0.0], rtol=1e-15)
    assert ramp.h_prime(HBAR, RHO, 4.5) == pytest.approx(0.5 * 3.75 + 2.0, rel=1e-15)
    assert ramp.h_prime_rate(HBAR, RHO, 4.5) == pytest.approx(-0.2 * 3.75, rel=1e-15)
    # the phase seen after the ramp's end keeps the final w (a controller that learns late)
    np.testing.assert_allclose(ramp.gain_at(7.0), [0.4, 1.0])
    assert ramp.gain_rate(7.0)[0] == 0.0
    assert phases[2].h_prime(HBAR, RHO) == pytest.approx(0.4 * 3.75 + 2.0, rel=1e-15)
    u = np.array([2.5, -1.25])
    np.testing.assert_allclose(ramp.outputs(u, 3.5), [0.7 * 2.5, -1.25], rtol=1e-15)


def test_ramp_cut_short_and_repeated():
    fault = LossOfEffectiveness(1, 1.0, 0.25, until=2.0, period=3.0, repeat=2, ramp=1.5)
    act = ActuatorFaults(rho=RHO, faults=(fault,))
    # each occurrence ramps again from 1; it ends (at 2, 5) before the ramp would (2.5, 5.5)
    assert act.change_times == [1.0, 2.0, 4.0, 5.0]
    phases = act.phases()
    np.testing.assert_allclose(phases[1].gain_at(1.75), [1 - 0.75 * 0.5, 1.0])
    np.testing.assert_allclose(phases[3].gain_at(4.75), [1 - 0.75 * 0.5, 1.0])
    assert phases[2].gain_at(2.5)[0] == 1.0  # healthy between the occurrences


def test_stuck_slots_and_captures():
    faults = (
        Stuck(2, 1.0, until=4.0),
        LossOfEffectiveness(2, 2.0, 0.6, until=3.0),  # overrides the stuck actuator, then ends
        Stuck(1, 2.5),
    )
    act = ActuatorFaults(rho=RHO, faults=faults)
    assert act.stuck_faults == [0, 2] and act.stuck_names() == ["v2_stuck", "v1_stuck"]
    phases = act.phases()
    assert [p.start for p in phases] == [0.0, 1.0, 2.0, 2.5, 3.0, 4.0]
    assert [tuple(p.stuck) for p in phases] == [
        (-1, -1), (-1, 0), (-1, -1), (1, -1), (1, 0), (1, -1)
    ]  # fmt: skip
    # slot 0 captures at 1 only: at 3 actuator 2 is stuck again at its value from 1
    assert [tuple(p.capture) for p in phases] == [
        (-1, -1), (-1, 0), (-1, -1), (1, -1), (-1, -1), (-1, -1)
    ]  # fmt: skip
    assert phases[4].locked_sum(HBAR) == 0.0  # the stuck values are states, not numbers
    np.testing.assert_allclose(
        phases[4].outputs(np.array([3.0, 5.0]), 3.5, [-0.5, 7.25]), [7.25, -0.5]
    )
    table = actuator_table(_example1([{"actuator": 2, "kind": "stuck", "time": 1.0}]))
    np.testing.assert_array_equal(table[:, 1, 7], [-1.0, 0.0])  # Act.SLOT
    np.testing.assert_array_equal(table[:, 1, 8], [-1.0, 0.0])  # Act.CAPTURE


@pytest.mark.parametrize(
    ("make", "key", "words"),
    [
        (lambda: LossOfEffectiveness(1, 2.0, 0.5, ramp=0.0), "ramp", "> 0"),
        (lambda: LossOfEffectiveness(1, 2.0, 0.5, ramp="1"), "ramp", "expected a number"),
        (lambda: Stuck(1, 0.0), "time", "must be positive"),
        (lambda: Stuck(1, 2.0, until=1.0), "until", "after the fault's time 2"),
    ],
)
def test_api_rejects(make, key, words):
    with pytest.raises(ScenarioError) as info:
        make()
    assert info.value.key == key and words in info.value.reason


def test_two_stuck_faults_at_one_onset_rejected():
    with pytest.raises(ScenarioError) as info:
        ActuatorFaults(
            rho=RHO, faults=(Stuck(1, 2.0), Stuck(1, 0.5, until=1.0, period=1.5, repeat=2))
        )
    assert (
        info.value.key == "faults[1].time"
        and "both stuck faults of actuator 1" in info.value.reason
    )


def _example1(faults: list[dict], t_final: float = 6.0, **implementation) -> mtnftc.Scenario:
    data = scenario_to_dict(mtnftc.load_scenario("paper-example-1"))
    data["actuators"]["faults"] = faults
    data["actuators"]["rho"] = [1.25, 0.8]
    data["simulation"]["t_final"] = t_final
    if implementation:
        data["implementation"] = implementation
    return scenario_from_dict(data)


RAMP = {"actuator": 1, "kind": "loss_of_effectiveness", "time": 1.5, "w": 0.35, "ramp": 2.0}
STUCK = [
    {"actuator": 2, "kind": "loss_of_effectiveness", "time": 0.5, "w": 0.6},  # v2 != u2 before
    {"actuator": 2, "kind": "stuck", "time": 2.0},
]


def test_file_round_trip_and_rejects(tmp_path):
    sc = _example1([RAMP, *STUCK])
    data = scenario_to_dict(sc)
    assert data["actuators"]["faults"][0] == RAMP and data["actuators"]["faults"][2] == STUCK[1]
    path = tmp_path / "kinds.toml"
    path.write_text(scenario_to_toml(sc), encoding="utf-8")
    back = mtnftc.load_scenario(path)
    assert back.actuators == sc.actuators and scenario_to_dict(back) == data
    bad = [
        ({**RAMP, "ramp": -1.0}, "actuators.faults[0].ramp", "> 0"),
        ({**STUCK[1], "value": 2.0}, "actuators.faults[0]", "unknown key 'value'"),
        ({**STUCK[1], "time": 0.0}, "actuators.faults[0].time", "must be positive"),
    ]
    for fault, key, words in bad:
        with pytest.raises(ScenarioError) as info:
            _example1([fault])
        assert info.value.key == key and words in info.value.reason, info.value
        assert "\n" not in str(info.value)


def test_ramp_h_prime_checked_at_both_ends():
    # mode 2 of Example 1 has hbar = (2, 1): a ramp of actuator 1 to w = 0.05 with actuator
    # 2 floating leaves h' = 2 * 0.05 * 1.25 > 0 at the ramp's end, fine; with actuator 2's
    # hbar negative the end would be <= 0 while the start is not.
    data = scenario_to_dict(mtnftc.load_scenario("paper-example-1"))
    data["plant"]["modes"][1]["hbar"] = [2.0, -0.5]
    data["actuators"]["faults"] = [{**RAMP, "w": 0.1}]
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data)
    assert info.value.key == "actuators.faults" and "at t = 3.5" in info.value.reason


def test_segments_carry_the_ramp():
    loop = ClosedLoop(_example1([RAMP]))
    seg = next(g for g in loop.segments() if g.start <= 2.5 < g.end)
    w = 1 + (0.35 - 1) * (seg.start - 1.5) / 2.0
    hbar = loop.scenario.plant.modes[seg.mode - 1].hbar
    assert seg.h_prime == pytest.approx(w * hbar[0] * 1.25 + hbar[1] * 0.8, rel=1e-14)
    assert seg.h_prime_rate == pytest.approx(-0.65 / 2.0 * hbar[0] * 1.25, rel=1e-14)
    assert (seg.ctrl_h_prime, seg.ctrl_h_prime_rate) == (seg.h_prime, seg.h_prime_rate)


def test_late_detection_of_a_ramp_keeps_its_final_w():
    # learnt 1 s late: on [3.5, 4.5) the controller knows of the ramp's onset only; the
    # ramp ended at 3.5, so it uses the final w, not the ramp continued past its end
    loop = ClosedLoop(_example1([RAMP], detection_delay=1.0))
    seg = next(g for g in loop.segments() if g.start == 3.5)
    assert seg.known == 1 and seg.phase == 2
    assert (seg.ctrl_h_prime, seg.ctrl_h_prime_rate) == (seg.h_prime, 0.0)
    before = next(g for g in loop.segments() if g.start == 1.5)
    assert before.known == 0 and before.ctrl_h_prime_rate == 0.0 and before.h_prime_rate < 0
    seg = next(g for g in loop.segments() if g.start == 2.5)  # learnt: on the ramp now
    assert seg.known == 1 and seg.ctrl_h_prime == seg.h_prime < before.ctrl_h_prime
    assert seg.ctrl_h_prime_rate == seg.h_prime_rate < 0


@pytest.mark.parametrize("implementation", [{}, {"saturation": 20.0}, {"sample_time": 0.002}])
def test_engines_agree(implementation):
    sc = _example1([RAMP, *STUCK], **implementation)
    com, ref = _agree(sc)
    assert com.status == "completed"
    np.testing.assert_allclose(com["v2_stuck"][-1], ref["v2_stuck"][-1], rtol=1e-6)
    np.testing.assert_allclose(
        com.metrics["max_abs_actuator_output"], ref.metrics["max_abs_actuator_output"], rtol=1e-4
    )
    for r in (com, ref):
        ramp = (r.t > 1.55) & (r.t < 3.45)
        w = 1 + (0.35 - 1) * (r.t[ramp] - 1.5) / 2.0
        level = implementation.get("saturation", np.inf)
        np.testing.assert_allclose(
            r["v1"][ramp], np.clip(w * r["u1"][ramp], -level, level), rtol=1e-12
        )
        after = r.t > 3.55
        np.testing.assert_allclose(
            r["v1"][after], np.clip(0.35 * r["u1"][after], -level, level), rtol=1e-12
        )


def _captured(result, t_fault: float) -> tuple[float, float]:
    """Return the stuck value and what actuator 2 delivered at the fault's left end."""
    k = np.flatnonzero(result.t == t_fault)
    return float(result["v2_stuck"][k[-1]]), float(result["v2"][k[0]])


@pytest.mark.parametrize("implementation", [{}, {"sample_time": 0.002}])
def test_stuck_equals_lock_at_the_captured_value(implementation):
    # the stuck value is one more state (of zero rate): it enters the solvers' error norm,
    # so the two runs agree to a tight tolerance's accuracy, not step for step
    sc = _example1(STUCK, t_final=4.0, **implementation)
    tight = {"rtol": 1e-10, "atol": 1e-12}
    stuck = mtnftc.simulate(sc, engine="compiled", **tight)
    value, before = _captured(stuck, 2.0)
    u_before = stuck["u2"][np.flatnonzero(stuck.t == 2.0)[0]]
    assert value == before == pytest.approx(0.6 * u_before, rel=1e-15) and value != u_before
    after = stuck.t > 2.0
    assert np.all(stuck["v2"][after] == value)
    lock = [STUCK[0], {"actuator": 2, "kind": "lock_in_place", "time": 2.0, "value": value}]
    locked = mtnftc.simulate(
        _example1(lock, t_final=4.0, **implementation), engine="compiled", **tight
    )
    np.testing.assert_allclose(stuck["y"], locked["y"], rtol=0, atol=1e-8)
    np.testing.assert_allclose(stuck["betahat"], locked["betahat"], rtol=1e-8)
    np.testing.assert_allclose(stuck["u1"], locked["u1"], rtol=1e-6, atol=1e-6)


def _staircase(steps: int) -> list[dict]:
    """The ramp as ``steps`` plain losses of effectiveness, each w at its step's midpoint."""
    a, b = RAMP["time"], RAMP["time"] + RAMP["ramp"]
    edges = np.linspace(a, b, steps + 1)
    mids = 1 + (RAMP["w"] - 1) * ((edges[:-1] + edges[1:]) / 2 - a) / (b - a)
    faults = [
        {"actuator": 1, "kind": "loss_of_effectiveness", "time": float(t0), "w": float(w),
         "until": float(t1)}
        for t0, t1, w in zip(edges[:-1], edges[1:], mids, strict=True)
    ]  # fmt: skip
    return [*faults, {"actuator": 1, "kind": "loss_of_effectiveness", "time": b, "w": RAMP["w"]}]


def test_ramp_is_the_limit_of_staircases():
    # a controller unaware of faults does not compensate the loss: the state feels w(t)
    def unaware(faults):
        data = scenario_to_dict(_example1(faults, t_final=4.0))
        data["controller"]["fault_aware"] = False
        return scenario_from_dict(data)

    opts = {"rtol": 1e-10, "atol": 1e-12}
    ramp = mtnftc.simulate(unaware([RAMP]), engine="compiled", **opts)
    errors = []
    for steps in (8, 32):
        stairs = mtnftc.simulate(unaware(_staircase(steps)), engine="compiled", **opts)
        errors.append(abs(stairs["x3"][-1] - ramp["x3"][-1]))
    # midpoint staircases converge as 1 / steps^2 (measured: 1.8e-3, then 1.8e-5)
    assert errors[1] < errors[0] / 8 and errors[1] < 1e-4, errors


def test_compiled_rhs_is_the_numpy_rhs():
    # a ramp, two stuck faults (one overriding the ramp), learnt 0.4 s late: on every
    # segment the driver's (8) with h'(t) and the stuck states equals ClosedLoop.rhs
    faults = [RAMP, *STUCK, {"actuator": 1, "kind": "stuck", "time": 1.75, "until": 1.9}]
    sc = _example1(faults, detection_delay=0.4)
    loaded = _kernels.load_model(sc)
    loop = ClosedLoop(sc)
    segments = loop.segments()
    packed = pack(sc, *resolve_method(sc), loaded.model, segments, loop)
    rhs_at = _kernels.driver().module.rhs_at
    assert loop.dim == 3 + 4 + 2 and loop.state_names[-2:] == ["v2_stuck", "v1_stuck"]
    rng = np.random.default_rng(7)
    ramping = 0
    for s, seg in enumerate(segments):
        ramping += seg.h_prime_rate != 0.0 or seg.ctrl_h_prime_rate != 0.0
        t = rng.uniform(seg.start, seg.end)
        y = loop.initial_state() + rng.normal(scale=0.05, size=loop.dim)
        y[3:7] = rng.uniform(0.1, 2.0, size=4)  # estimates > 0
        y[7:] = rng.uniform(-3.0, 5.0, size=2)  # stuck values
        y[0] = float(sc.reference.evaluate(t)) + 0.3 * sc.funnel.xi(t) * rng.uniform(-1, 1)
        dy = np.empty((1, y.size))
        p = packed
        rhs_at(t, y, p.fpar, p.gains, p.ipar, p.segs, p.act, s, p.mpar, loaded.address, dy)
        np.testing.assert_allclose(dy[0], loop.rhs(t, y, seg), rtol=1e-12, atol=1e-12)
    assert ramping >= 3  # the plant's ramp, and the controller's learnt late


@pytest.mark.parametrize("implementation", [{}, {"sample_time": 0.002}])
def test_with_state_dependent_switching(implementation):
    # the stuck value is captured in the mode the region puts in force at the onset
    data = scenario_to_dict(_example1([RAMP, *STUCK], t_final=4.0, **implementation))
    data["switching"] = {
        "kind": "state",
        "regions": [{"mode": 2, "when": "x2 > 0.3"}, {"mode": 1}],
        "hysteresis": 0.02,
    }
    com, ref = _agree(scenario_from_dict(data))
    assert com.status == "completed" and len(np.unique(ref["sigma"])) == 2
    np.testing.assert_allclose(com["v2_stuck"][-1], ref["v2_stuck"][-1], rtol=1e-6)
    value, before = _captured(ref, 2.0)
    assert value == before != 0.0
