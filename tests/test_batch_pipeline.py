"""simulate_many runs each compiled call while a helper thread prepares the next one.

What it must keep from the batch prepared whole (:func:`mtnftc.simulation.batch.prepare_many`, then
:func:`mtnftc.simulation.batch.run_prepared`): every variant's metrics, bit for bit; the error the
whole batch raises, the first by the order of the checks and then of the variants,
wherever in the batch it lies; a Ctrl-C keeps the calls finished and gives every other
variant its status (``invalid`` where its values are bad, even if it was not built
yet); a Ctrl-C before the first call raises. The garbage collector, switched off while
batches are prepared, is back as it was however their blocks interleave.
"""

from __future__ import annotations

import gc
import itertools

import numpy as np
import pytest

import mtnftc
from mtnftc.errors import ScenarioError
from mtnftc.simulation import batch


@pytest.fixture(scope="module")
def short():
    return mtnftc.load_scenario("paper-example-1").with_options(t_final=1.5)


@pytest.fixture
def small_calls(monkeypatch):
    """Calls of 2 variants, the first included: a batch of a few variants has several."""
    monkeypatch.setattr(batch, "CHUNK", 2)
    monkeypatch.setattr(batch, "FIRST_CHUNK", 2)


class _CountingDriver:
    """The compiled driver, counting its calls; a Ctrl-C when call ``stop_at`` returns."""

    def __init__(self, stop_at: int = 0):
        self.real, self.calls, self.stop_at = batch.driver(), 0, stop_at
        self.module = self

    def run_many(self, *args):
        self.calls += 1
        self.real.module.run_many(*args)
        if self.calls == self.stop_at:
            raise KeyboardInterrupt


def test_the_calls_double_then_halve():
    sizes = [s.stop - s.start for s in batch._slices(1000, 256)]
    assert sizes == [16, 32, 64, 128, 256, 252, 126, 63, 32, 16, 15]
    assert [s.stop - s.start for s in batch._slices(5, 2)] == [2, 2, 1]
    assert [s.stop - s.start for s in batch._slices(3, 256)] == [3]
    for count in (1, 17, 300):
        slices = batch._slices(count, 64)
        assert slices[0].start == 0 and slices[-1].stop == count
        assert all(a.stop == b.start for a, b in itertools.pairwise(slices))


def _same(a: batch.BatchResult, b: batch.BatchResult) -> None:
    assert a.metrics.keys() == b.metrics.keys() and a.engine == b.engine
    for key, value in a.metrics.items():
        if value.dtype == object:
            assert value.tolist() == b.metrics[key].tolist(), key
        else:
            np.testing.assert_array_equal(value, b.metrics[key], err_msg=key)


def test_the_pipelined_batch_is_the_prepared_batch(short, small_calls, monkeypatch):
    params = {
        "switching.dwell": [1.3, 0.7, -1.0, 0.45, 0.9],  # -1: an invalid variant
        "controller.mu[0]": [2.5, 7.5, 5.0, 11.0, 3.5],
        "actuators.faults[0].time": [0.4, 1.1, 0.8, 0.25, 0.6],
    }
    fake = _CountingDriver()
    monkeypatch.setattr(batch, "driver", lambda: fake)
    piped = mtnftc.simulate_many(short, params, threads=2)
    assert fake.calls == 3  # 2, 2 and 1 variants, the invalid one not sent
    whole = batch.run_prepared(batch.prepare_many(short, params), 2)
    _same(piped, whole)
    assert piped["status"].tolist().count("invalid") == 1


def test_a_batch_raises_the_first_failure_of_the_checks_wherever_it_lies(short, small_calls):
    # variant 1 has another method (the third check), variant 5 another structure (the
    # first): checked whole, the batch names variant 5, so the pipeline must too
    params = {
        "simulation.method": ["RK45", "DOP853", "RK45", "RK45", "RK45", "RK45"],
        "reference.y_d": ["0.5*sin(t)"] * 5 + ["0.5*cos(t)"],
    }
    messages = []
    for run in (mtnftc.simulate_many, batch.prepare_many):
        with pytest.raises(ScenarioError, match="another structure") as info:
            run(short, params)
        messages.append(str(info.value))
    assert messages[0] == messages[1] and "variant 5" in messages[0]
    with pytest.raises(ScenarioError, match="variant 1 integrates with another method"):
        mtnftc.simulate_many(short, {k: v[:5] for k, v in params.items()})


def test_a_ctrl_c_keeps_the_calls_before_and_the_status_of_the_rest(
    short, small_calls, monkeypatch
):
    fake = _CountingDriver(stop_at=2)
    monkeypatch.setattr(batch, "driver", lambda: fake)
    mu = [2.5, 7.5, 5.0, 11.0, 3.5, 6.0, 4.0, 8.0, 9.0]
    dwell = [1.0] * 8 + [-1.0]  # the last variant invalid, in a call never prepared
    res = mtnftc.simulate_many(short, {"controller.mu[0]": mu, "switching.dwell": dwell})
    assert fake.calls == 2 and res.interrupted
    status = res["status"].tolist()
    assert status == ["completed"] * 2 + ["interrupted"] * 6 + ["invalid"]
    assert "switching" in res["message"][8]


def test_a_ctrl_c_before_the_first_call_raises(short, small_calls, monkeypatch):
    def interrupted(self, lo, hi):
        raise KeyboardInterrupt

    monkeypatch.setattr(batch._Variants, "build", interrupted)
    with pytest.raises(KeyboardInterrupt):
        mtnftc.simulate_many(short, {"controller.mu[0]": [2.5, 7.5, 5.0]})


def test_the_collector_is_back_however_the_blocks_interleave():
    assert gc.isenabled()
    first, second = batch._collecting(False), batch._collecting(False)
    first.__enter__()
    second.__enter__()  # another thread's batch
    first.__exit__(None, None, None)
    assert not gc.isenabled()  # the second block is still open
    second.__exit__(None, None, None)
    assert gc.isenabled()
