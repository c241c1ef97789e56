"""Actuator faults (3)-(8): h'_{n,k} and the locked sums per mode and fault phase."""

from __future__ import annotations

import numpy as np
import pytest

from mtnftc import ActuatorFaults, LockInPlace, LossOfEffectiveness, ScenarioError


def _table(sc):
    return {(r["phase"], r["mode"]): (r["h_prime"], r["locked_sum"]) for r in sc.derived()}


def test_example1_derived(example1):
    # NOTES.md: healthy h' = 6 (mode 1), 3 (mode 2); after 15 s h' = 2 and 1, locked 20 and 10.
    table = _table(example1)
    assert table == {
        (0, 1): (6.0, 0.0),
        (0, 2): (3.0, 0.0),
        (1, 1): (2.0, 20.0),
        (1, 2): (1.0, 10.0),
    }
    assert [p.start for p in example1.actuators.phases()] == [0.0, 15.0]


def test_example2_derived(example2):
    # NOTES.md erratum 5: healthy 4 and 2; after 15 s h' = 1 and 0.5, locked -10 and -5.
    table = _table(example2)
    assert table == {
        (0, 1): (4.0, 0.0),
        (0, 2): (2.0, 0.0),
        (1, 1): (1.0, -10.0),
        (1, 2): (0.5, -5.0),
    }


def test_h_prime_with_rho():
    act = ActuatorFaults(rho=(2.0, 0.5, 1.0), faults=(LossOfEffectiveness(3, 1.0, 0.25),))
    healthy, faulty = act.phases()
    hbar = (1.0, 4.0, 8.0)
    assert healthy.h_prime(hbar, act.rho) == pytest.approx(2 * 1 + 0.5 * 4 + 1 * 8)
    assert faulty.h_prime(hbar, act.rho) == pytest.approx(2 * 1 + 0.5 * 4 + 0.25 * 8)
    assert faulty.locked_sum(hbar) == 0.0


def test_latest_fault_wins_on_one_actuator():
    faults = (
        LossOfEffectiveness(1, 5.0, 0.5),
        LockInPlace(1, 10.0, 3.0),
        LossOfEffectiveness(1, 20.0, 0.25),
    )
    act = ActuatorFaults(rho=(1.0, 1.0), faults=faults)
    phases = act.phases()
    assert [p.start for p in phases] == [0.0, 5.0, 10.0, 20.0]
    hbar = (2.0, 1.0)
    got = [(p.h_prime(hbar, act.rho), p.locked_sum(hbar)) for p in phases]
    assert got == [(3.0, 0.0), (2.0, 0.0), (1.0, 6.0), (1.5, 0.0)]
    assert [act.phase_index(t) for t in (0.0, 4.9, 5.0, 9.0, 10.0, 19.99, 20.0, 99.0)] == [
        0,
        0,
        1,
        1,
        2,
        2,
        3,
        3,
    ]


def test_same_time_order_in_list_wins():
    act = ActuatorFaults(
        rho=(1.0, 1.0), faults=(LockInPlace(1, 3.0, 7.0), LossOfEffectiveness(1, 3.0, 0.5))
    )
    _, phase = act.phases()
    assert not phase.locked[0] and phase.w[0] == 0.5


def test_fault_at_time_zero_changes_phase_zero():
    act = ActuatorFaults(rho=(1.0, 1.0), faults=(LossOfEffectiveness(2, 0.0, 0.5),))
    phases = act.phases()
    assert len(phases) == 1
    assert phases[0].h_prime((1.0, 1.0), act.rho) == 1.5


def test_several_phases_and_outputs():
    act = ActuatorFaults(
        rho=(1.0, 1.0, 1.0),
        faults=(LockInPlace(2, 4.0, -1.0), LossOfEffectiveness(3, 8.0, 0.1)),
    )
    phases = act.phases()
    assert len(phases) == 3
    u = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    np.testing.assert_allclose(phases[0].outputs(u), u)
    np.testing.assert_allclose(phases[1].outputs(u), [[1, 2], [-1, -1], [5, 6]])
    np.testing.assert_allclose(phases[2].outputs(u), [[1, 2], [-1, -1], [0.5, 0.6]])
    hbar = (1.0, 2.0, 3.0)
    assert phases[2].h_prime(hbar, act.rho) == pytest.approx(1 + 0.3)
    assert phases[2].locked_sum(hbar) == pytest.approx(-2.0)


@pytest.mark.parametrize(
    ("make", "key"),
    [
        (lambda: LossOfEffectiveness(0, 1.0, 0.5), "actuator"),
        (lambda: LossOfEffectiveness(1.5, 1.0, 0.5), "actuator"),
        (lambda: LossOfEffectiveness(1, -1.0, 0.5), "time"),
        (lambda: LossOfEffectiveness(1, float("nan"), 0.5), "time"),
        (lambda: LossOfEffectiveness(1, 1.0, 0.0), "w"),
        (lambda: LossOfEffectiveness(1, 1.0, 1.01), "w"),
        (lambda: LossOfEffectiveness(1, 1.0, -0.5), "w"),
        (lambda: LockInPlace(1, 1.0, float("inf")), "value"),
        (lambda: LockInPlace(True, 1.0, 1.0), "actuator"),
        (lambda: ActuatorFaults(rho=(1.0, 0.0)), "rho[1]"),
        (lambda: ActuatorFaults(rho=()), "rho"),
        (
            lambda: ActuatorFaults(rho=(1.0,), faults=(LockInPlace(2, 1.0, 1.0),)),
            "faults[0].actuator",
        ),
        (lambda: ActuatorFaults(rho=(1.0,), faults=("lock",)), "faults[0]"),
    ],
)
def test_api_rejects(make, key):
    with pytest.raises(ScenarioError) as info:
        make()
    assert info.value.key == key
    assert "\n" not in str(info.value)
