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


def _phase_kinds() -> ActuatorFaults:
    from mtnftc import Bias, Floating, Stuck

    return ActuatorFaults(
        rho=(1.5, 0.5, 1.25),
        faults=(
            LossOfEffectiveness(1, 1.0, 0.4, ramp=2.0),
            LockInPlace(2, 1.5, -0.0, until=4.0),  # a lock at -0: a bit of its own
            Bias(3, 2.0, 0.75, w=0.6, until=3.0, period=2.5, repeat=2),
            Floating(2, 4.5),
            Stuck(3, 5.0),
        ),
    )


def test_phase_terms_are_each_phases_sums():
    act = _phase_kinds()
    hbars = ((2.5, 4.0, -0.5), (1.0, 0.0, 3.0))
    h_prime, locked = act.phase_terms(hbars)
    for q, phase in enumerate(act.phases()):
        for k, hbar in enumerate(hbars):
            assert (
                np.float64(h_prime[q][k]).tobytes()
                == np.float64(
                    float(
                        np.sum(phase.gain_at(phase.start) * np.asarray(hbar) * np.asarray(act.rho))
                    )
                ).tobytes()
            )
            assert locked[q][k] == phase.locked_sum(hbar)
            assert h_prime[q][k] == phase.h_prime(hbar, act.rho)


def test_sum_rows_is_np_sum_of_each_row():
    from mtnftc.system.faults import _sum_rows

    rng = np.random.default_rng(11)
    for p in range(1, 20):
        rows = rng.standard_normal((7, p)) * 10.0 ** rng.integers(-6, 6, (7, p))
        rows[rng.random((7, p)) < 0.3] = -0.0
        want = np.array([np.sum(row) for row in rows])
        assert _sum_rows(rows).tobytes() == want.tobytes(), p
        stacked = np.stack([rows, rows[::-1]], axis=1)  # (7, 2, p), as phase_terms forms
        assert _sum_rows(stacked)[:, 0].tobytes() == want.tobytes(), p


def test_phases_cached_properties_are_what_they_compute():
    # the phases come with gain, offset and has_ramp (ramping) filled in: the same
    # arrays and flags as a PhaseInputs of the same fields computes
    from dataclasses import fields

    from mtnftc.system.faults import PhaseInputs

    for phase in _phase_kinds().phases():
        fresh = PhaseInputs(*(getattr(phase, f.name) for f in fields(phase)))
        for name in ("gain", "offset"):
            mine, theirs = getattr(phase, name), getattr(fresh, name)
            assert (mine.dtype, mine.tobytes()) == (theirs.dtype, theirs.tobytes()), name
        assert (phase.has_ramp, phase.ramping) == (fresh.has_ramp, fresh.ramping)


def test_with_lock_error_keeps_the_phase_where_no_bit_changes():
    phases = _phase_kinds().phases()
    plain, locked_at_minus_zero = phases[0], phases[2]
    assert plain.with_lock_error(np.zeros(3)) is plain
    assert plain.with_lock_error(np.full(3, -0.0)) is plain
    moved = phases[3].with_lock_error(np.array([0.0, 0.25, 0.0]))
    assert moved is not phases[3] and moved.vbar[1] == phases[3].vbar[1] + 0.25
    zeroed = locked_at_minus_zero.with_lock_error(np.zeros(3))  # -0 + 0 is +0
    assert zeroed is not locked_at_minus_zero and not np.signbit(zeroed.vbar[1])
