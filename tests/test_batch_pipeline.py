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
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from types import SimpleNamespace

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


def test_the_pipelined_batch_is_the_prepared_batch(short, small_calls, count_calls):
    params = {
        "switching.dwell": [1.3, 0.7, -1.0, 0.45, 0.9],  # -1: an invalid variant
        "controller.mu[0]": [2.5, 7.5, 5.0, 11.0, 3.5],
        "actuators.faults[0].time": [0.4, 1.1, 0.8, 0.25, 0.6],
    }
    fake = count_calls()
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
    short, small_calls, count_calls
):
    fake = count_calls(stop_at=2)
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


def test_a_call_is_shared_out_a_piece_at_a_time():
    # a quarter of the rows left per thread, down to one: every row once, in order
    pieces = batch._Pieces(range(3, 259), 2)
    taken = list(iter(pieces.take, None))
    sizes = [s.stop - s.start for s in taken]
    assert sizes[:4] == [64, 48, 36, 27] and sizes[-1] == 1 and sum(sizes) == 256
    assert taken[0].start == 3 and all(a.stop == b.start for a, b in itertools.pairwise(taken))
    pieces = batch._Pieces(range(10), 3)
    pieces.take()
    pieces.halt()
    assert pieces.take() is None


class _MeetingDriver:
    """The compiled driver; its first two calls wait for each other (two threads, or none)."""

    def __init__(self):
        self.real, self.module = batch.driver(), self
        self.meeting, self.lock = threading.Barrier(2, timeout=60), threading.Lock()
        self.calls: list = []  # (thread, variants)

    def run_many(self, *args):
        with self.lock:
            self.calls.append((threading.current_thread(), args[0].shape[0]))
            first = len(self.calls) <= 2
        if first:  # one compiled call for the whole call (numba's own split) never meets
            self.meeting.wait()
        self.real.module.run_many(*args)


def test_the_threads_take_the_pieces_of_a_call(short, monkeypatch):
    params = {"controller.mu[0]": [2.5, 7.5, 5.0, 11.0, 3.5, 6.0, 4.0, 8.0]}
    whole = batch.run_prepared(batch.prepare_many(short, params), 1)
    fake = _MeetingDriver()
    monkeypatch.setattr(batch, "driver", lambda: fake)
    for run in (lambda: mtnftc.simulate_many(short, params, threads=2),
                lambda: batch.run_prepared(batch.prepare_many(short, params), 2)):  # fmt: skip
        fake.calls.clear()
        fake.meeting.reset()
        _same(run(), whole)
        assert len({thread for thread, _ in fake.calls}) == 2
        assert sum(size for _, size in fake.calls) == 8 and len(fake.calls) > 2


class _InterruptedPiece:
    """The compiled driver; a Ctrl-C from its second call, in whichever thread makes it."""

    def __init__(self):
        self.real, self.calls, self.module = batch.driver(), 0, self

    def run_many(self, *args):
        self.calls += 1
        if self.calls == 2:
            raise KeyboardInterrupt
        self.real.module.run_many(*args)


def test_a_ctrl_c_in_a_runner_stops_the_call(short, monkeypatch):
    fake = _InterruptedPiece()
    monkeypatch.setattr(batch, "driver", lambda: fake)
    res = mtnftc.simulate_many(short, {"controller.mu[0]": [2.5, 7.5, 5.0, 11.0, 3.5, 6.0]})
    assert res.interrupted and set(res["status"]) == {"interrupted"}  # one call: dropped
    calls = fake.calls
    batch._runners().submit(int).result()  # every runner is idle again: no piece left
    assert fake.calls == calls


def test_one_thread_helps_every_batch_of_a_thread(short, monkeypatch):
    # a thread started per batch cost a search of small batches a thread start each
    helpers, real = [], batch._records

    def records(*args):
        helpers.append(threading.current_thread())
        return real(*args)

    monkeypatch.setattr(batch, "_records", records)  # made by the helper, not this thread
    for _ in range(2):
        mtnftc.simulate_many(short, {"controller.mu[0]": [2.5, 7.5]}, threads=2)
    assert helpers[0] is helpers[1] and helpers[0] is not threading.current_thread()


def test_numba_threads_are_set_once_per_batch(short, small_calls, monkeypatch):
    # numba's calls for the count let go of the GIL: made between two compiled calls,
    # with the helper at work, each waited 5 ms for it back
    import numba

    asked = []
    for name in ("get_num_threads", "set_num_threads"):
        real = getattr(numba, name)

        def counted(*args, real=real, name=name):
            asked.append(name)
            return real(*args)

        monkeypatch.setattr(numba, name, counted)
    params = {"controller.mu[0]": [2.5, 7.5, 5.0, 11.0, 3.5, 6.0, 4.0, 8.0]}
    mtnftc.simulate_many(short, params, threads=2)  # four calls
    assert asked == ["get_num_threads", "set_num_threads", "set_num_threads"]  # and back


def test_the_gil_is_handed_over_quickly_while_the_calls_run(short, monkeypatch):
    # a runner back from a piece waited the switch interval (5 ms) for the helper's GIL
    seen, real = [], batch.driver()

    def run_many(*args):
        seen.append(sys.getswitchinterval())
        real.module.run_many(*args)

    monkeypatch.setattr(batch, "driver", lambda: SimpleNamespace(module=SimpleNamespace(
        run_many=run_many)))  # fmt: skip
    before = sys.getswitchinterval()
    mtnftc.simulate_many(short, {"controller.mu[0]": [2.5, 7.5, 5.0, 11.0]}, threads=2)
    assert seen and max(seen) <= batch.SWITCH_INTERVAL < before
    assert sys.getswitchinterval() == before
    first, second = batch._handing_over(), batch._handing_over()
    first.__enter__()
    second.__enter__()  # another thread's batch
    first.__exit__(None, None, None)
    assert sys.getswitchinterval() == batch.SWITCH_INTERVAL  # the second block is open
    second.__exit__(None, None, None)
    assert sys.getswitchinterval() == before


def test_a_call_does_not_wait_for_runners_busy_elsewhere(short):
    # another thread's batch holds every runner: this call runs its pieces itself
    runners, free = batch._runners(), threading.Event()
    blockers = [runners.submit(free.wait, 60) for _ in range(runners._max_workers)]
    try:
        params = {"controller.mu[0]": [2.5, 7.5, 5.0, 11.0]}
        res = batch.run_prepared(batch.prepare_many(short, params), 2)
        assert not any(b.done() for b in blockers)  # returned while they still block
    finally:
        free.set()
    assert set(res["status"]) == {"completed"}
    _same(res, batch.run_prepared(batch.prepare_many(short, params), 1))


def test_batches_of_two_threads_at_once(short):
    params = {"controller.mu[0]": [2.5, 7.5, 5.0, 11.0, 3.5, 6.0]}
    alone = mtnftc.simulate_many(short, params, threads=2)
    with ThreadPoolExecutor(2) as pool:
        both = list(pool.map(lambda _: mtnftc.simulate_many(short, params, threads=2), (0, 1)))
    for res in both:
        _same(res, alone)


_WORKQUEUE_BATCH = """
import json, multiprocessing
import numba, numpy as np, mtnftc
sc = mtnftc.load_scenario("paper-example-1").with_options(t_final=1.5)
P = {"actuators.faults[0].w": np.linspace(0.35, 0.85, 6)}
def margins(_=None):
    b = mtnftc.simulate_many(sc, P, threads=2)
    return [float(v) for v in b["min_funnel_margin"]]
if __name__ == "__main__":
    here = margins()
    with multiprocessing.get_context("fork").Pool(1) as pool:  # after a batch here
        child = pool.map_async(margins, [0]).get(timeout=120)[0]
    print(json.dumps([numba.threading_layer(), here, child]))
"""


def test_a_threading_layer_that_takes_one_caller_runs_the_batch_as_one_call(short, tmp_path):
    # numba's own workqueue layer (where neither OpenMP nor TBB is installed) ends the
    # process when two threads launch parallel calls at once: a batch's call is not
    # shared out in pieces there, but split by numba, with the same metrics
    import json
    import os
    import subprocess

    # (a process forked after a batch, which that layer allows, gets threads of its own:
    # the copies of the parent's runners and helper would never run its work)
    script = tmp_path / "batch.py"
    script.write_text(_WORKQUEUE_BATCH, encoding="utf-8")
    env = dict(os.environ, NUMBA_THREADING_LAYER="workqueue")
    run = subprocess.run(
        [sys.executable, str(script)], env=env, capture_output=True, text=True, timeout=240
    )
    assert run.returncode == 0, run.stderr[-2000:]
    layer, there, child = json.loads(run.stdout.strip().splitlines()[-1])
    assert layer == "workqueue"
    here = mtnftc.simulate_many(
        short, {"actuators.faults[0].w": np.linspace(0.35, 0.85, 6)}, threads=2
    )
    assert there == child == [float(v) for v in here["min_funnel_margin"]]


def test_the_calling_thread_keeps_numba_s_split_where_calls_cannot_be_shared(monkeypatch):
    monkeypatch.setattr(batch, "_concurrent_calls", lambda: False)
    assert batch._sharing(2) == (2, 1)
    assert batch._sharing(1) == (1, 1)
    monkeypatch.setattr(batch, "_concurrent_calls", lambda: True)
    assert batch._sharing(2) == (1, 2)
