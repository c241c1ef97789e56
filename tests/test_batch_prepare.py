"""prepare_many builds each variant's driver arrays bit for bit as packing it alone does.

The slow way, independent of the batch's own path: every variant built by plain
``dataclasses.replace`` at each level of its parameter paths (every object checked in
full, the scenario included), then packed alone through its Segment objects, as a
single compiled run packs it. A varied batch: random and state-dependent switching,
fault times, losses of effectiveness, lock values, a ramp, a stuck fault, biases,
floats, periodic faults, lock-estimate errors and detection delays, a sampled
controller, the PPC and PID baselines.
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

import mtnftc
from mtnftc.errors import ScenarioError
from mtnftc.scenario.files import scenario_from_dict, scenario_to_dict
from mtnftc.simulation import batch as B
from mtnftc.simulation.engines._packing import pack, resolve_method
from mtnftc.simulation.engines.closed_loop import ClosedLoop
from mtnftc.simulation.engines.compiled import load_compiled

N = 5  # variants per batch: the paths and kinds vary, not the count


def _example1(faults=None, t_final=6.0, **implementation) -> mtnftc.Scenario:
    data = scenario_to_dict(mtnftc.load_scenario("paper-example-1"))
    if faults is not None:
        data["actuators"]["faults"] = faults
    data["actuators"]["rho"] = [1.25, 0.8]
    data["simulation"]["t_final"] = t_final
    if implementation:
        data["implementation"] = implementation
    return scenario_from_dict(data)


RAMP = {"actuator": 1, "kind": "loss_of_effectiveness", "time": 1.5, "w": 0.35, "ramp": 2.0}
STUCK = [
    {"actuator": 2, "kind": "loss_of_effectiveness", "time": 0.5, "w": 0.6},
    {"actuator": 2, "kind": "stuck", "time": 2.0},
]
LOCKS = [
    {"actuator": 2, "kind": "lock_in_place", "time": 1.0, "value": 3.0, "until": 2.8},
    {"actuator": 1, "kind": "bias", "time": 2.0, "value": 0.5, "w": 0.7},
    {"actuator": 1, "kind": "float", "time": 3.0, "until": 4.0},
    {"actuator": 2, "kind": "loss_of_effectiveness", "time": 0.5, "w": 0.5, "until": 1.5}
    | {"period": 2.0, "repeat": 3},
]


def _sliding() -> mtnftc.Scenario:
    data = {
        "name": "sliding",
        "plant": {
            "x0": [0.1, 0.0],
            "modes": [
                {"h": ["1.0"], "l": ["4*x1", "0.5*x1"], "hbar": [1.0]},
                {"h": ["1.0"], "l": ["-4*x1", "-0.5*x1"], "hbar": [1.0]},
            ],
        },
        "actuators": {"rho": [1.0]},
        "reference": {"y_d": "0.5"},
        "funnel": {"xi_0": 2.0, "xi_inf": 0.1, "a": 1.0, "s_min": 1.0, "s_max": 1.0},
        "controller": {"q_m": 0.8, "mu": [3.0, 3.0]},
        "switching": {
            "kind": "state",
            "regions": [{"mode": 1, "when": "x1 < 0.5"}, {"mode": 2}],
            "hysteresis": 0.01,
        },
        "simulation": {"t_final": 2.0},
    }
    return scenario_from_dict(data)


def _u(lo: float, hi: float, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(lo, hi, N)


def _cases() -> dict:
    ex1 = mtnftc.load_scenario("paper-example-1")
    random = dataclasses.replace(ex1, switching=mtnftc.RandomSwitching(2.0, 6.0, seed=0))
    short = ex1.with_options(t_final=6.0)
    unaware = dataclasses.replace(
        short, controller=dataclasses.replace(short.controller, fault_aware=False)
    )
    return {
        "random switching": (
            random,
            {
                "switching.seed": np.arange(N) + 3,
                "actuators.faults[0].time": _u(5.0, 25.0, 1),
                "actuators.faults[1].time": _u(5.0, 25.0, 2),
                "actuators.faults[0].w": _u(0.3, 1.0, 3),
                "actuators.faults[1].value": _u(-10.0, 10.0, 4),
            },
        ),
        "controller, funnel, plant": (
            short,
            {
                "controller.mu[1]": _u(5.0, 10.0, 5),
                "funnel.a": _u(0.5, 2.0, 6),
                "plant.x0[1]": _u(-0.2, 0.2, 7),
                "simulation.rtol": _u(1e-7, 1e-5, 8),
                "switching.dwell": _u(0.5, 3.0, 9),
            },
        ),
        "fault unaware": (unaware, {"actuators.faults[1].value": _u(-5.0, 5.0, 10)}),
        "ramp and stuck": (
            _example1([RAMP, *STUCK]),
            {
                "actuators.faults[0].time": _u(0.5, 3.0, 11),
                "actuators.faults[0].w": _u(0.1, 0.9, 12),
                "actuators.faults[0].ramp": _u(0.5, 3.0, 13),
                "actuators.faults[2].time": _u(0.6, 5.0, 14),
                "implementation.detection_delay": _u(0.0, 1.0, 15),
            },
        ),
        "locks, biases, floats": (
            _example1(LOCKS, detection_delay=0.3, lock_estimate_error=[0.0, 0.7]),
            {
                "actuators.faults[0].value": _u(-5.0, 5.0, 16),
                "implementation.lock_estimate_error[1]": _u(-1.0, 1.0, 17),
                "actuators.faults[1].value": _u(-1.0, 1.0, 18),
                "actuators.faults[3].period": _u(1.1, 3.0, 19),
            },
        ),
        "sampled": (
            _example1([RAMP, *STUCK], sample_time=0.01, saturation=30.0),
            {
                "implementation.sample_time": _u(0.002, 0.02, 20),
                "implementation.saturation": _u(20.0, 40.0, 21),
                "actuators.faults[2].time": _u(0.6, 5.0, 22),
            },
        ),
        "PPC": (
            dataclasses.replace(short, controller=mtnftc.PPCController(k=(2.5, 3.5, 4.5))),
            {"controller.k[0]": _u(2.0, 3.0, 23), "actuators.faults[0].time": _u(1.0, 5.0, 24)},
        ),
        "PID": (
            dataclasses.replace(short, controller=mtnftc.PIDController(kp=20.0, ki=5.0, kd=1.0)),
            {"controller.kp": _u(10.0, 30.0, 25), "plant.x0[0]": _u(-0.1, 0.1, 26)},
        ),
        "state switching": (
            _sliding(),
            {"switching.hysteresis": _u(0.005, 0.05, 27), "plant.x0[0]": _u(0.0, 0.3, 28)},
        ),
        "hysteresis alone": (_sliding(), {"switching.hysteresis": _u(0.005, 0.05, 29)}),
    }


def _parts(path: str) -> list:
    return [int(p) if p.isdigit() else p for p in re.findall(r"\w+", path)]


def _replaced(obj, changes: dict):
    """Return ``obj`` with ``changes`` (head -> value, or head -> dict below it) made."""
    updates = {
        head: _replaced(obj[head] if isinstance(obj, tuple) else getattr(obj, head), value)
        if isinstance(value, dict)
        else value
        for head, value in changes.items()
    }
    if isinstance(obj, tuple):
        return tuple(updates.get(i, item) for i, item in enumerate(obj))
    return dataclasses.replace(obj, **updates)  # every object checked in full


def _slow_variant(base, params: dict, i: int):
    changes: dict = {}
    for path, values in params.items():
        node, parts = changes, _parts(path)
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = np.asarray(values).tolist()[i]
    try:
        return _replaced(base, changes)
    except ScenarioError as exc:
        return exc


def _slow_packed(variants: list) -> tuple:
    first = next(v for v in variants if isinstance(v, mtnftc.Scenario))
    tab, step = resolve_method(first)
    model = load_compiled(first).model
    packs = []
    for sc in variants:
        if isinstance(sc, mtnftc.Scenario):
            loop = ClosedLoop(sc)
            packs.append(pack(sc, tab, step, model, loop.segments(), loop))
    return B._stack(packs)


def _same_arrays(got: tuple, want: tuple) -> None:
    assert len(got) == len(want)
    for k, (a, b) in enumerate(zip(got, want, strict=True)):
        assert (a.dtype, a.shape) == (b.dtype, b.shape), k
        assert a.tobytes() == b.tobytes(), f"array {k} differs"


@pytest.mark.parametrize("case", list(_cases()))
def test_each_variant_is_packed_as_alone(case):
    base, params = _cases()[case]
    prepared = B.prepare_many(base, params)
    slow = [_slow_variant(base, params, i) for i in range(N)]
    assert [isinstance(v, mtnftc.Scenario) for v in prepared.variants] == [
        isinstance(v, mtnftc.Scenario) for v in slow
    ]
    assert prepared.variants == slow  # the same numbers in every part
    _same_arrays(prepared.packed, _slow_packed(slow))


def test_each_variant_is_packed_as_alone_without_a_shared_piece():
    # pack with and without `shared` (the batch's pieces kept over variants) agree
    base, params = _cases()["controller, funnel, plant"]
    prepared = B.prepare_many(base, params)
    tab, step = resolve_method(base)
    model = load_compiled(base).model
    alone = B._stack([pack(sc, tab, step, model) for sc in prepared.variants])
    _same_arrays(prepared.packed, alone)


@pytest.mark.parametrize("case", ["random switching", "ramp and stuck", "PID"])
def test_the_metrics_are_those_of_the_slow_packing(case):
    base, params = _cases()[case]
    base = base.with_options(t_final=1.0)
    prepared = B.prepare_many(base, params)
    slow = [_slow_variant(base, params, i) for i in range(N)]
    alone = dataclasses.replace(prepared, variants=slow, packed=_slow_packed(slow))
    got, want = B.run_prepared(prepared, 2), B.run_prepared(alone, 2)
    for name, column in want.metrics.items():
        assert repr(got[name].tolist()) == repr(column.tolist()), name


def _lock(actuator: int, time: float, **more) -> dict:
    return {"actuator": actuator, "kind": "lock_in_place", "time": time, "value": 3.0} | more


def _bad_cases() -> list:
    """Return batches whose second variant fails a check across parts, and that message.

    Each changes one part, which alone triggers the check (a batch reruns only the
    checks that read a changed part).
    """
    saturated = _example1([_lock(2, 1.0)], saturation=8.0)
    ex1 = mtnftc.load_scenario("paper-example-1")
    narrow = dataclasses.replace(ex1, funnel=dataclasses.replace(ex1.funnel, xi_inf=0.001))
    random = dataclasses.replace(ex1, switching=mtnftc.RandomSwitching(1e-4, 2e-4, seed=1))
    return [
        (saturated, {"actuators.faults[0].value": [3.0, 9.0]}, "implementation.saturation"),
        (saturated, {"implementation.saturation": [8.0, 1.0]}, "implementation.saturation"),
        (saturated, {"plant.modes[1].hbar[0]": [2.0, -3.0]}, "plant.modes[1].hbar"),
        (saturated, {"controller.q_m": [0.8, 5.0]}, "controller.q_m"),
        (narrow, {"funnel.xi_0": [3.0, 0.005]}, "plant.x0[0]"),
        (random, {"simulation.t_final": [1.0, 200.0]}, "switching.min_dwell"),
        (
            _example1([_lock(1, 1.0, until=2.0), _lock(2, 3.0)]),
            {"actuators.faults[1].time": [3.0, 1.5]},
            "actuators.faults",
        ),
        (
            _example1([], sample_time=0.01),
            {"simulation.t_final": [1.0, 0.005]},
            "implementation.sample_time",
        ),
        (
            dataclasses.replace(ex1, switching=mtnftc.RandomSwitching(2.0, 6.0, seed=0)),
            {"switching.s": [2, 3]},
            "switching",
        ),
        # the fault checks' one test over every phase fails: the loop names the failure
        (
            _example1([FLOAT | {"until": 1.5}, FLOAT | {"actuator": 2, "time": 2.0}]),
            {"actuators.faults[1].time": [2.0, 1.25]},
            "actuators.faults",
        ),
        (_example1([_lock(2, 1.5)]), {"actuators.faults[0].value": [-4.5, -1e308]}, _VALUE),
        (_example1([]), {"plant.modes[0].hbar[0]": [2.5, 1.5e308]}, "plant.modes[0].hbar"),
        (
            _example1([RAMP]),  # h' > 0 at the ramp's start, not at its end
            {"plant.modes[1].hbar[1]": [-2.0, -2.0], "actuators.faults[0].w": [0.7, 0.6]},
            "actuators.faults",
        ),
    ]


FLOAT = {"actuator": 1, "kind": "float", "time": 1.0}
_VALUE = "actuators.faults[0].value"


@pytest.mark.parametrize("case", range(len(_bad_cases())))
def test_a_bad_value_marks_its_variant_with_the_message_of_a_full_check(case):
    base, params, key = _bad_cases()[case]
    prepared = B.prepare_many(base, params)
    slow = [_slow_variant(base, params, i) for i in range(2)]
    assert isinstance(slow[1], ScenarioError) and slow[1].key == key
    assert prepared.variants[0] == slow[0] and prepared.valid == [0]
    assert str(prepared.variants[1]) == str(slow[1])


def test_the_messages_are_those_of_before():
    # as simulate_many wrote them before the batch checked only the changed parts
    base, params, _ = _bad_cases()[0]
    assert str(B.prepare_many(base, params).variants[1]) == (
        "implementation.saturation: actuator 2 is locked at 9 from t = 1, beyond its saturation 8"
    )
    base, params, _ = _bad_cases()[2]
    assert str(B.prepare_many(base, params).variants[1]) == (
        "plant.modes[1].hbar: h'_(n,2) = -2.95 <= 0 in fault phase 0 (from t = 0, at t = 0): "
        "the input cannot act on the plant"
    )
    base, params, _ = _bad_cases()[3]
    assert str(B.prepare_many(base, params).variants[1]) == (
        "controller.q_m: 5 exceeds h_{2,1} = 1 (Assumption 1: 0 < q_m <= h_{i,k})"
    )


def test_the_fault_checks_messages_named_by_the_loop():
    # the phases' one test passes where the loop finds nothing; where it fails the loop
    # names the first failure, as before
    expected = [
        "actuators.faults: every actuator is locked or floating from t = 1.25: the plant is "
        "not controllable",
        "actuators.faults[0].value: -1e+308 times hbar, summed over the actuators in the "
        "locked sum (8), would overflow",
        "plant.modes[0].hbar: h'_(n,1) = sum_j w_j hbar_(n_j,1) rho_j (8) overflows in fault "
        "phase 0",
        "actuators.faults: h'_(n,2) = -0.1 <= 0 in fault phase 1 (from t = 1.5, at t = 3.5)",
    ]
    for (base, params, _), want in zip(_bad_cases()[9:], expected, strict=True):
        assert str(B.prepare_many(base, params).variants[1]).startswith(want)


def test_a_field_no_constructor_takes_is_refused_as_replace_refuses_it():
    base = dataclasses.replace(
        mtnftc.load_scenario("paper-example-1"),
        switching=mtnftc.RandomSwitching(2.0, 6.0, seed=0),
    )
    try:
        dataclasses.replace(base.switching, _drawn=1.5)
    except ValueError as exc:
        reason = str(exc)
    got = B.prepare_many(base, {"switching._drawn": [1.5, 2.5]}).variants
    assert [str(v) for v in got] == [
        f"switching._drawn: cannot take {x!r} ({reason})" for x in (1.5, 2.5)
    ]


def test_the_phase_stack_holds_every_phases_numbers():
    # ActuatorFaults.phase_stack: the rows the phases' fields are views of
    for faults, ramp in (([RAMP, *STUCK], True), (LOCKS, False)):
        act = _example1(faults).actuators
        phases, stack = act.phases(), act.phase_stack()
        assert stack.start.tolist() == [ph.start for ph in phases]
        for name in ("gain", "offset", "stuck", "capture"):
            rows = np.array([getattr(ph, name) for ph in phases])
            got = getattr(stack, name)
            assert (got.dtype, got.tobytes()) == (rows.dtype, rows.tobytes()), name
        assert stack.has_ramp is any(ph.has_ramp for ph in phases) is ramp


def test_the_segment_groups_are_the_segments():
    # ClosedLoop.segment_groups: each segment's group holds its mode, phases and terms
    for sc in (_example1([RAMP, *STUCK]), _example1(LOCKS, detection_delay=0.3)):
        loop = ClosedLoop(sc)
        starts, ends, external, groups, index = loop.segment_groups()
        segments = loop.segments()
        assert len(segments) == len(starts) == len(index)
        for seg, start, end, ext, g in zip(segments, starts, ends, external, index, strict=True):
            mode, phase, known, terms = groups[g]
            fields = {"start": start, "end": end, "external": ext, "mode": mode}
            fields |= {"phase": phase, "known": known, **terms}
            assert dataclasses.asdict(seg) == fields


def test_replace_parts_copies_the_fields_and_refuses_an_unknown_one():
    from mtnftc.scenario.core import replace_parts

    sc = _example1(STUCK)
    switching = mtnftc.PeriodicSwitching(1.5)
    assert replace_parts(sc, switching=switching) == dataclasses.replace(sc, switching=switching)
    assert vars(replace_parts(sc)) == vars(sc)
    with pytest.raises(TypeError, match="Scenario has no field 'nope'"):
        replace_parts(sc, switching=switching, nope=1.5)
