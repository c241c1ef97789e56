"""Switching signals: periodic, scheduled, random with dwell time; sigma right-continuous."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from mtnftc import PeriodicSwitching, RandomSwitching, ScenarioError, ScheduledSwitching


def test_periodic_segments():
    sw = PeriodicSwitching(dwell=4.0, sequence=(1, 2))
    assert sw.segments(10.0) == [(0.0, 1), (4.0, 2), (8.0, 1)]
    assert sw.segments(8.0) == [(0.0, 1), (4.0, 2)]
    sw3 = PeriodicSwitching(dwell=1.0, sequence=(3, 1, 2))
    assert [m for _, m in sw3.segments(7.0)] == [3, 1, 2, 3, 1, 2, 3]
    assert sw3.modes_used() == {1, 2, 3}


def test_mode_at_right_continuous():
    sw = PeriodicSwitching(dwell=4.0, sequence=(1, 2))
    t = np.array([0.0, 3.999, 4.0, 4.001, 7.999, 8.0, 12.0])
    np.testing.assert_array_equal(sw.mode_at(t, 20.0), [1, 1, 2, 2, 2, 1, 2])
    assert int(sw.mode_at(4.0, 20.0)) == 2
    sched = ScheduledSwitching(times=(0.0, 1.5, 2.0), modes=(2, 1, 3))
    np.testing.assert_array_equal(
        sched.mode_at([0.0, 1.4999, 1.5, 1.9, 2.0, 100.0], 200.0), [2, 2, 1, 1, 3, 3]
    )


def test_schedule_segments():
    sched = ScheduledSwitching(times=(0, 1.5, 2.0), modes=(2, 1, 3))
    assert sched.segments(10.0) == [(0.0, 2), (1.5, 1), (2.0, 3)]
    assert sched.segments(1.8) == [(0.0, 2), (1.5, 1)]
    assert sched.modes_used() == {1, 2, 3}


def test_random_reproducible_and_dwell():
    a = RandomSwitching(min_dwell=0.5, max_dwell=2.0, seed=42, s=3)
    b = RandomSwitching(min_dwell=0.5, max_dwell=2.0, seed=42, s=3)
    c = RandomSwitching(min_dwell=0.5, max_dwell=2.0, seed=43, s=3)
    segs = a.segments(200.0)
    assert segs == b.segments(200.0)
    assert segs != c.segments(200.0)
    starts = np.array([t for t, _ in segs])
    modes = [m for _, m in segs]
    assert starts[0] == 0.0 and modes[0] == 1
    dwell = np.diff(starts)
    assert dwell.min() >= 0.5 and dwell.max() <= 2.0
    assert all(m1 != m2 for m1, m2 in itertools.pairwise(modes))
    assert set(modes) == {1, 2, 3}
    assert starts[-1] < 200.0 <= starts[-1] + 2.0
    # a prefix of the horizon gives a prefix of the segments
    assert a.segments(50.0) == [s for s in segs if s[0] < 50.0]


def test_random_single_mode_and_initial():
    sw = RandomSwitching(min_dwell=1.0, max_dwell=1.0, seed=0, s=1)
    assert {m for _, m in sw.segments(10.0)} == {1}
    sw2 = RandomSwitching(min_dwell=1.0, max_dwell=3.0, seed=5, s=2, initial_mode=2)
    assert sw2.segments(10.0)[0] == (0.0, 2)


@pytest.mark.parametrize(
    ("make", "key"),
    [
        (lambda: PeriodicSwitching(dwell=0.0), "dwell"),
        (lambda: PeriodicSwitching(dwell=-1.0), "dwell"),
        (lambda: PeriodicSwitching(dwell=float("nan")), "dwell"),
        (lambda: PeriodicSwitching(dwell=1.0, sequence=(1, 0)), "sequence[1]"),
        (lambda: PeriodicSwitching(dwell=1.0, sequence=()), "sequence"),
        (lambda: ScheduledSwitching(times=(1.0,), modes=(1,)), "times[0]"),
        (lambda: ScheduledSwitching(times=(0.0, 2.0, 1.0), modes=(1, 2, 1)), "times[2]"),
        (lambda: ScheduledSwitching(times=(0.0, 1.0), modes=(1,)), "modes"),
        (lambda: ScheduledSwitching(times=(0.0, -1.0), modes=(1, 2)), "times[1]"),
        (lambda: ScheduledSwitching(times=(), modes=()), "times"),
        (lambda: RandomSwitching(min_dwell=0.0, max_dwell=1.0, seed=1), "min_dwell"),
        (lambda: RandomSwitching(min_dwell=2.0, max_dwell=1.0, seed=1), "max_dwell"),
        (lambda: RandomSwitching(min_dwell=1.0, max_dwell=2.0, seed=-1), "seed"),
        (
            lambda: RandomSwitching(min_dwell=1.0, max_dwell=2.0, seed=1, initial_mode=3),
            "initial_mode",
        ),
    ],
)
def test_api_rejects(make, key):
    with pytest.raises(ScenarioError) as info:
        make()
    assert info.value.key == key


def test_too_many_switches():
    with pytest.raises(ScenarioError, match="switches"):
        PeriodicSwitching(dwell=1e-6).segments(10.0)
    with pytest.raises(ScenarioError, match="switches"):
        RandomSwitching(min_dwell=1e-6, max_dwell=1.0, seed=0).segments(10.0)


def test_many_switches_are_not_quadratic(example2):
    import time

    from mtnftc.simulation.engines.closed_loop import ClosedLoop

    sc = example2.with_options(t_final=50.0)
    sc = type(sc)(**{**sc.__dict__, "switching": PeriodicSwitching(dwell=0.005)})
    start = time.perf_counter()
    segs = ClosedLoop(sc).segments()
    assert len(segs) >= 10_000
    assert time.perf_counter() - start < 5.0  # was ~1 minute before the segments were cached
    assert [s.mode for s in segs[:4]] == [1, 2, 1, 2]


class _Unhashable(PeriodicSwitching):
    __hash__ = None


def test_unhashable_signal_still_works():
    sw = _Unhashable(dwell=1.0, sequence=(1, 2))
    np.testing.assert_array_equal(sw.mode_at([0.5, 1.5, 2.5], 5.0), [1, 2, 1])


def _one_dwell_at_a_time(sw: RandomSwitching, t_final: float) -> list:
    """The draw as RandomSwitching made it before: a uniform, then the next mode, in turn."""
    rng = np.random.default_rng(sw.seed)
    t, mode, out = 0.0, sw.initial_mode, []
    while t < t_final:
        out.append((t, mode))
        t += rng.uniform(sw.min_dwell, sw.max_dwell)
        if sw.s > 1:
            others = [k for k in range(1, sw.s + 1) if k != mode]
            mode = others[int(rng.integers(len(others)))]
    return out


@pytest.mark.parametrize("s", [1, 2, 3])
def test_random_draw_is_the_stream_drawn_one_dwell_at_a_time(s):
    # with one other mode a block of uniforms is drawn at once: the same stream
    rng = np.random.default_rng(5)
    for seed in (0, 1, 2**40 + 3, 987654321):
        lo = float(rng.uniform(0.01, 2.0))
        for hi, t_final in ((lo, 7.5), (lo + 3.0, 50.0), (lo + 0.1, 1234.5), (lo, 0.5 * lo)):
            sw = RandomSwitching(lo, hi, seed=seed, s=s, initial_mode=s)
            got = sw.segments(t_final)
            assert got == _one_dwell_at_a_time(sw, t_final), (seed, lo, hi, t_final)
            assert all(type(t) is float and type(m) is int for t, m in got)
